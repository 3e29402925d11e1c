#!/usr/bin/env bash
# Every figure of the shipped model that docs/results.md carries besides bench.compare's tables:
# benchmark v1 and v2 on their full test sets (bench.shipped), sampling robustness of camera
# frames (bench.sampling) and the real-frame check set (bench.realframes). Run it on a quiet
# machine after scripts/ship_default_model.sh.
#   scripts/shipped_figures.sh [MODEL_DIR]      (default models/default)
set -euo pipefail
cd "$(dirname "$0")/.."
# The project environment (scripts/setup_dev.sh), also when started detached (setsid nohup).
[ -n "${VIRTUAL_ENV:-}" ] || . .venv/bin/activate
model="${1:-models/default}"
scripts/benchmark_data.sh
for name in v1 v2; do
  python -m bench.shipped --model "$model" --data "data/bench_$name" --name "$name" \
    --json "results/shipped_$name.json" --markdown docs/results.md > /dev/null
done
python -m bench.sampling --model "$model" --data data/bench_v1/test \
  --json results/sampling.json --markdown docs/results.md
python -m bench.realframes --model "$model" --json results/realframes.json --markdown docs/results.md
