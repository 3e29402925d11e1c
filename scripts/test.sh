#!/usr/bin/env bash
# Set up everything and run the whole test suite (what CI runs): lint, types, tests.
# The tests run in two phases: first everything that only computes, on two pytest-xdist
# workers (one test file per worker at a time: module fixtures are built once; each worker's
# torch gets its share of the cores, tests/conftest.py), then the
# files that start servers, a Ray cluster, containers or a browser (the `serial` marker,
# tests/conftest.py), alone. Extra arguments go to both phases; a phase they leave empty passes.
# Each phase ends with its 25 slowest tests, to keep CI's duration in view.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install_system_tools.sh
[ -x .venv/bin/python ] || scripts/setup_dev.sh
. .venv/bin/activate
echo "disk: $(df -h --output=avail . | tail -1 | tr -d ' ') free here, $(df -h --output=avail /tmp | tail -1 | tr -d ' ') in /tmp"
ruff check .
ruff format --check .
mypy maskgrasp service export bench maskgrasp_client
phase() { python -m pytest -q --durations=25 "$@" || [ $? -eq 5 ]; }  # 5: nothing selected
phase -n 2 --dist loadfile -m "not serial" "$@"
phase -m serial "$@"
