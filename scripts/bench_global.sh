#!/usr/bin/env bash
# Global registration: posepipe vs Open3D 0.20 on the same real inputs, same run, same thread
# count (THREADS, default 2; each side pinned to that many cores). Success = within 2 degrees and 1 cm after ICP; times are medians.
# Targets: success >= Open3D's everywhere; ten views vs one crop <= 0.3x Open3D's time with FGR
# and <= 0.1x with RANSAC. Open3D RANSAC criteria: (RANSAC_MAX_ITERATION, 0.999).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_env.sh
export POSEPIPE_SHARED_DATA="$(cd "${POSEPIPE_SHARED_DATA:-../shared/data}" && pwd)"
trials="${TRIALS:-20}"
threads="${THREADS:-2}"
max_it="${RANSAC_MAX_ITERATION:-100000}"
cargo build -q --release -p posepipe-registration --example bench_global
out=target/bench/global
ours=$(RAYON_NUM_THREADS=$threads pin "$threads" target/release/examples/bench_global "$out" "$trials")
ref=$(OMP_NUM_THREADS=$threads pin "$threads" "$PY" scripts/bench_global_reference.py "$out" "$trials" "$max_it" | tail -n 1)
"$PY" - "$ours" "$ref" "$trials" "$threads" "$max_it" <<'PYEOF'
import json, sys
o, r, n, th, it = json.loads(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
print(f"{n} trials, {th} threads, Open3D RANSAC max_iteration {it}")
print(f"{'case':22} {'posepipe ok':>11} {'open3d ok':>9} {'posepipe ms':>12} {'open3d ms':>10} {'ratio':>6}")
for m in ["ransac", "fgr"]:
    for case, key in [("crop", "match_coarse_ms_median"), ("scene", "match_coarse_ms_median"), ("views10", "ms_median")]:
        a, b = o[f"{m}_{case}_{key}"], r[f"{m}_{case}_{key}"]
        print(f"{m + ' ' + case:22} {o[f'{m}_{case}_success']:>11} {r[f'{m}_{case}_success']:>9} {a:12.2f} {b:10.2f} {a / b:6.3f}")
    for tol in ["tight", "loose"]:
        print(f"{m + ' partial ' + tol:22} {o[f'{m}_partial_{tol}_success']:>11} {r[f'{m}_partial_{tol}_success']:>9}")
print("crop/scene: matching + coarse per view; views10: ten views matched and registered, best refined by ICP")
print("partial: half view + 1-2 mm noise vs the crop; tight = (5 deg, 1 cm), loose = (10 deg, 2 cm)")
print(f"paper (Ryzen 7 2700X, ten views): RANSAC 768.8 ms, FGR 58.0 ms")
PYEOF
