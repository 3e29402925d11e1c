#!/usr/bin/env bash
# Build the runtime Docker image with podman and run it (no Docker engine needed).
#
#   scripts/container.sh build [cluster]  # image maskgrasp:latest from ./Dockerfile (or the
#                                         # `cluster` target, Ray Serve, as maskgrasp:cluster)
#   scripts/container.sh run [PORT] [cluster] [-e MASKGRASP_X=...] [-v DIR:/models:ro]
#                                         # detached container on 127.0.0.1:PORT (default 8000);
#                                         # prints the container name, waits for /healthz
#   scripts/container.sh stop NAME        # stop and remove it
#   scripts/container.sh size [cluster]   # image size in bytes
#   MASKGRASP_ONNXRUNTIME=onnxruntime-gpu scripts/container.sh build   # the GPU build argument
#
# Offline machines: there is no registry, so the FROM image (python:3.11-slim) is made locally
# with debootstrap (Debian bookworm, Python 3.11) when podman does not have it, and Python
# packages come from a wheelhouse downloaded on the host (pip download) that the build installs
# with --no-index (build arg WHEELHOUSE=1). With network access a plain
# `docker build -t maskgrasp .` does the same from Docker Hub and PyPI.
# In this sandbox podman needs the runc runtime and explicit ulimits (docs in platform notes).
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE="${MASKGRASP_IMAGE:-maskgrasp:latest}"
CLUSTER_IMAGE="${MASKGRASP_CLUSTER_IMAGE:-maskgrasp:cluster}"
ONNXRUNTIME="${MASKGRASP_ONNXRUNTIME:-onnxruntime}"
TARGET=""
BASE_IMAGE="python:3.11-slim"
PODMAN_FLAGS=(--runtime runc)
LIMITS=(--ulimit nofile=1024:1024 --ulimit nproc=1024:1024)
PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] && PYTHON=.venv/bin/python

command -v podman >/dev/null || { echo "podman is not installed (apt-get install podman runc debootstrap)" >&2; exit 1; }

have_registry() {
  timeout 5 "$PYTHON" -c "import urllib.request; urllib.request.urlopen('https://registry-1.docker.io/v2/', timeout=4)" 2>/dev/null
}

ensure_base_image() {
  podman image exists "$BASE_IMAGE" && return 0
  if have_registry; then podman pull "docker.io/library/$BASE_IMAGE" && return 0; fi
  command -v debootstrap >/dev/null || { echo "debootstrap is needed to make $BASE_IMAGE offline" >&2; exit 1; }
  local rootfs
  rootfs="$(mktemp -d /tmp/maskgrasp-rootfs.XXXXXX)"
  echo "making $BASE_IMAGE with debootstrap (Debian bookworm, python3.11)" >&2
  debootstrap --variant=minbase --include=python3,python3-venv bookworm "$rootfs" >/dev/null
  # Debian names it python3; the official image also has `python`.
  ln -sf /usr/bin/python3 "$rootfs/usr/bin/python"
  rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
  tar -C "$rootfs" -c . | podman import - "$BASE_IMAGE" >/dev/null
  rm -rf "$rootfs"
}

ensure_wheelhouse() {
  # Wheels for the serving extras (no torch; Ray only for the cluster target), for the image's
  # Python 3.11 on x86_64. The requirement list is read from pyproject.toml, so it never drifts.
  mkdir -p wheelhouse
  mapfile -t requirements < <(TARGET="$TARGET" ONNXRUNTIME="$ONNXRUNTIME" "$PYTHON" - <<'PY'
import os
import tomllib
project = tomllib.load(open("pyproject.toml", "rb"))["project"]
extras = project["optional-dependencies"]
wanted = project["dependencies"] + extras["serve"]
if os.environ["TARGET"] == "cluster":
    wanted += extras["cluster"]
if os.environ["ONNXRUNTIME"] != "onnxruntime":
    pin = next(r for r in extras["serve"] if r.startswith("onnxruntime=="))
    wanted.append(pin.replace("onnxruntime", os.environ["ONNXRUNTIME"], 1))
print("\n".join(wanted))
PY
)
  "$PYTHON" -m pip download -q -d wheelhouse --only-binary=:all: \
    --python-version 3.11 --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 \
    --platform manylinux_2_17_x86_64 --platform linux_x86_64 \
    "setuptools>=68" wheel "${requirements[@]}" >&2
  ls wheelhouse/onnxruntime-*.whl >/dev/null
}

case "${1:-}" in
  build)
    [ "${2:-}" = cluster ] && TARGET=cluster
    ensure_base_image
    build_args=(--build-arg "ONNXRUNTIME=$ONNXRUNTIME")
    if ! have_registry; then
      ensure_wheelhouse
      build_args+=(--build-arg WHEELHOUSE=1)
    fi
    if [ "$TARGET" = cluster ]; then
      build_args+=(--target cluster)
      IMAGE="$CLUSTER_IMAGE"
    fi
    podman build --format docker "${PODMAN_FLAGS[@]}" "${LIMITS[@]}" "${build_args[@]}" -t "$IMAGE" -f Dockerfile .
    # Each rebuild leaves the previous image untagged; on a machine that builds often those
    # filled the disk. Dangling images only: the current images' layers stay as the build cache.
    # Housekeeping, not the build: podman refuses the whole prune when a dangling image is held
    # by a buildah working container (one a killed build leaves behind; `podman ps -a
    # --external` lists them), and that must not fail a build that succeeded.
    if ! pruned=$(podman image prune -f 2>&1 >/dev/null); then
      echo "note: podman image prune skipped: $pruned" >&2
    fi
    ;;
  run)
    port="${2:-8000}"
    shift $(( $# < 2 ? $# : 2 ))
    extra=()
    if [ "${1:-}" = cluster ]; then
      # Ray keeps its object store in /dev/shm: podman's default 64 MB is too small.
      IMAGE="$CLUSTER_IMAGE"; extra=(--shm-size 1g); shift
    fi
    name="maskgrasp-$$-$port"
    podman run "${PODMAN_FLAGS[@]}" "${LIMITS[@]}" -d --name "$name" -p "127.0.0.1:$port:8000" \
      "${extra[@]}" "$@" "$IMAGE" >/dev/null
    for _ in $(seq 1 360); do
      if "$PYTHON" -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:$port/healthz', timeout=1)" 2>/dev/null; then
        echo "$name"
        exit 0
      fi
      sleep 0.5
    done
    podman logs "$name" >&2 || true
    echo "container $name never answered /healthz" >&2
    exit 1
    ;;
  stop)
    podman rm -f "${2:?container name}" >/dev/null
    ;;
  size)
    [ "${2:-}" = cluster ] && IMAGE="$CLUSTER_IMAGE"
    podman image inspect "$IMAGE" --format '{{.Size}}'
    ;;
  *)
    sed -n '2,20p' "$0"
    exit 2
    ;;
esac
