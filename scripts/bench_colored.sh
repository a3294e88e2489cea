#!/usr/bin/env bash
# Coloured ICP: posepipe against Open3D 0.20's registration_colored_icp on the same real
# coloured pair (scripts/colored_icp_reference.py), each pinned to the same 1 and 2 cores;
# median of REPEATS runs (gradients and tree included on both sides). Benchmark, not a test.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_env.sh
data="${POSEPIPE_SHARED_DATA:-../shared/data}"
repeats="${REPEATS:-10}"
cargo build -q --release -p posepipe-registration --example bench_colored_icp
field() { "$PY" -c "import json,sys; print(json.load(sys.stdin)['$1'])"; }
for t in 1 2; do
  ours=$(RAYON_NUM_THREADS=$t pin "$t" target/release/examples/bench_colored_icp "$repeats" | field colored_ms)
  ref=$(OMP_NUM_THREADS=$t pin "$t" "$PY" scripts/colored_icp_reference.py "$data" "$repeats" | field colored_ms)
  "$PY" -c "print(f'coloured ICP, {$t} thread(s): posepipe {$ours:.1f} ms, Open3D {$ref:.1f} ms, ratio {$ours/$ref:.2}')"
done
