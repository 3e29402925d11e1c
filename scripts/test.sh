#!/usr/bin/env bash
# Set up everything and run the whole test suite (what CI runs): lint, types, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install_system_tools.sh
[ -x .venv/bin/python ] || scripts/setup_dev.sh
. .venv/bin/activate
ruff check .
ruff format --check .
mypy maskgrasp service export bench maskgrasp_client
python -m pytest -q "$@"
