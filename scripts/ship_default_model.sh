#!/usr/bin/env bash
# Turn the trained MaskGrasp run into the shipped models/default: calibrate on the held-out
# validation split, evaluate on benchmark v1 (Seen / Unseen / H, absent targets), export to ONNX
# with the int8 text encoder and the int8 image encoder each only where it keeps the rule for
# quantised artifacts (targets.md) against its fp32 reference.
#   scripts/ship_default_model.sh [RUN_DIR]     (default runs/maskgrasp_long, the shipped run)
# Then scripts/shipped_figures.sh measures what docs/results.md reports of the shipped model.
# ANTIALIAS (default 0.5) is the prefilter the model is calibrated, evaluated and served with
# (maskgrasp.preprocess.prefilter, card preprocess.antialias): the shipped weights trained without
# one, and serving with it steadies camera frames at no accuracy cost (docs/results.md).
# Writes the benchmark folders of docs/data.md first where they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
# The project environment (scripts/setup_dev.sh), also when started detached (setsid nohup).
[ -n "${VIRTUAL_ENV:-}" ] || . .venv/bin/activate
run="${1:-runs/maskgrasp_long}"
antialias="${ANTIALIAS:-0.5}"
mkdir -p results docs/figures
scripts/benchmark_data.sh
python -m maskgrasp.calibration --checkpoint "$run/model.pt" --data data/bench_v1/val \
  --test-data data/bench_v1/test --limit "${CALIBRATION_LIMIT:-400}" \
  --out results/calibration.json --plot docs/figures/reliability.png --antialias "$antialias"
python -m maskgrasp.evaluate --data data/bench_v1/test --checkpoint "$run/model.pt" --split all \
  --calibration results/calibration.json --json results/maskgrasp_default_eval.json \
  --antialias "$antialias"
export_default() {
  python -m export --checkpoint "$run/model.pt" --out models/default "$@" \
    --metrics results/maskgrasp_default_eval.json --calibration results/calibration.json \
    --antialias "$antialias"
}
# Does a quantised artifact keep targets.md's rule (H loss <= 0.01, same top-1 >= 97%) on the
# test sets? bench.quantization --require-rule exits 0 (holds) or 3 (misses); anything else
# stops the script.
keeps_rule() {
  local verdict=0
  python -m bench.quantization --data data/bench_v1/test --require-rule "$@" || verdict=$?
  case "$verdict" in
    0) return 0 ;;
    3) return 1 ;;
    *) exit "$verdict" ;;
  esac
}
# int8 text encoder, shipped only if it keeps the rule on the full test sets (a 400-prompt
# sample once read 96.9% where all 3,467 prompts read 97.8%); else fp32 text.
export_default --quantize-text int8
if ! keeps_rule --checkpoint "$run/model.pt" --model models/default \
  ${QUANTIZATION_LIMIT:+--limit "$QUANTIZATION_LIMIT"} --json results/quantization.json; then
  echo "int8 text encoder misses the rule (results/quantization.json): shipping fp32 text"
  export_default
fi
# int8 image encoder (export.image_int8, calibrated on the validation split): quantised into
# build/, shipped only if it keeps the rule against the fp32 image encoder.
python -m export.image_int8 --model models/default --calibration-data data/bench_v1/val \
  --out build/default_int8
if keeps_rule --reference-model models/default --model build/default_int8 \
  ${IMAGE_INT8_LIMIT:+--limit "$IMAGE_INT8_LIMIT"} --json results/image_int8.json; then
  cp build/default_int8/image_encoder_int8.onnx build/default_int8/card.json models/default/
else
  echo "int8 image encoder misses the rule (results/image_int8.json): models/default keeps fp32"
fi
