#!/usr/bin/env bash
# The equal-budget comparison (configs/compare.toml, docs/training.md "The comparison at equal
# budget"): train each recipe in turn, one at a time, then `python -m bench.compare`.
#   scripts/comparison.sh                 every recipe still missing its model.pt, then the table
#   scripts/comparison.sh RECIPE...       only these (e.g. maskgrasp maskgrasp_no_cor), no table
# A finished recipe (runs/<name>/model.pt) is skipped; a stopped one resumes from its last.pt,
# so the same command spreads the ~4 hours over sessions. Training runs at the lowest CPU
# priority; bench.compare times models, so it runs only when every recipe is done and should
# find the machine otherwise quiet. A row whose runs/ did not outlast its machine need not be
# retrained for the table: bench.compare carries it from its record in results/ while that was
# scored with the current code and test sets (bench/compare_records.py), so on a fresh machine
# `scripts/comparison.sh RECIPE` for the rows to redo, then `python -m bench.compare --readme
# README.md`, is enough.
set -euo pipefail
cd "$(dirname "$0")/.."
# The project environment (scripts/setup_dev.sh), also when started detached (setsid nohup).
[ -n "${VIRTUAL_ENV:-}" ] || . .venv/bin/activate
# maskgrasp first: the ablations start from its segmentation stage (train.extractor_from).
order=(maskgrasp maskgrasp_no_cor maskgrasp_no_seg baseline_ggcnn_text baseline_clip_fusion
  baseline_grconvnet_text)
if [ $# -gt 0 ]; then recipes=("$@"); else recipes=("${order[@]}"); fi
scripts/benchmark_data.sh
for recipe in "${recipes[@]}"; do
  config="configs/$recipe.toml"
  [ -f "$config" ] || { echo "no recipe $config" >&2; exit 2; }
  out=$(python -c 'import sys, tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["run"]["out_dir"])' "$config")
  if [ -f "$out/model.pt" ]; then
    echo "$recipe: done ($out/model.pt)"
    continue
  fi
  mkdir -p "$out"
  echo "$recipe: training (log: $out/train.log)"
  nice -n 19 python -m maskgrasp.train --config "$config" >> "$out/train.log" 2>&1
done
if [ $# -eq 0 ]; then
  python -m bench.compare --readme README.md
fi
