#!/usr/bin/env bash
# Write the benchmark folders of docs/data.md that are missing (v1: test_seen, test_unseen, val;
# v2 beside it) and link data/bench_vN/test/{seen,unseen} to them. The generators are frozen, so
# a folder written here holds the same bytes as anywhere else (tests/test_data_frozen.py). ~2.5
# minutes on this machine, ~5 GB.
#   scripts/benchmark_data.sh
set -euo pipefail
cd "$(dirname "$0")/.."
write() {  # OUT SCENES SEED SPLIT GENERATOR
  [ -f "$1/benchmark.json" ] && return 0
  rm -rf "$1"
  python -m maskgrasp.data.synth --out "$1" --scenes "$2" --seed "$3" --split "$4" \
    --generator "$5" --workers 1
}
write data/bench_v1/test_seen 500 1001 seen 1.1.0
write data/bench_v1/test_unseen 850 2001 unseen 1.1.0
write data/bench_v1/val 300 3001 all 1.1.0
write data/bench_v2/test_seen 600 1201 seen 2.0.0
write data/bench_v2/test_unseen 1000 2201 unseen 2.0.0
write data/bench_v2/val 300 3201 all 2.0.0
for version in v1 v2; do
  mkdir -p "data/bench_$version/test"
  ln -sfn ../test_seen "data/bench_$version/test/seen"
  ln -sfn ../test_unseen "data/bench_$version/test/unseen"
done
