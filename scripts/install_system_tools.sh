#!/usr/bin/env bash
# System tools the test suite needs: podman (the Docker image test) and Chromium (the page test).
# Tests that need them fail, never skip, when they are missing, so CI installs them first.
set -euo pipefail
need=()
command -v podman >/dev/null || need+=(podman runc debootstrap)
command -v chromium >/dev/null || need+=(chromium chromium-driver)
command -v debootstrap >/dev/null || need+=(debootstrap)
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
echo "system tools ready: $(podman --version), $(chromium --version 2>/dev/null | head -1)"
