#!/usr/bin/env bash
# Set up a torch-free serving environment (.venv-serve, the [serve] extras only) and start the
# grasp service on the shipped model (models/default) at http://HOST:PORT (default 127.0.0.1:8000).
#   scripts/serve.sh [HOST] [PORT]        environment variables MASKGRASP_* configure the service
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv-serve/bin/python ]; then
  python3 -m venv .venv-serve
  .venv-serve/bin/python -m pip install -q --upgrade pip
  .venv-serve/bin/python -m pip install -q ".[serve]"
fi
exec .venv-serve/bin/python -m service --host "${1:-127.0.0.1}" --port "${2:-8000}"
