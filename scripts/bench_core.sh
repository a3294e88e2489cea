#!/usr/bin/env bash
# Registration core: posepipe vs Open3D 0.20 and small_gicp on the same inputs, same run, same
# thread counts (1 and 2), each side pinned to that many cores (see pin in bench_env.sh).
# Prints medians (ms) and ratios posepipe / reference (< 1: faster).
# Targets: every stage <= 0.5x Open3D; ICP <= 1.5x small_gicp.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_env.sh
data="$(cd "${POSEPIPE_SHARED_DATA:-../shared/data}" && pwd)"
export POSEPIPE_SHARED_DATA="$data"
repeats="${REPEATS:-5}"
# Rounds alternate posepipe and the references, so a slow spell of a shared machine falls on
# both; each side reports the median over rounds of its per-round medians.
rounds="${ROUNDS:-3}"
cargo build -q --release -p posepipe-registration --example bench_core
mkdir -p target/bench
for t in 1 2; do
  ours="" ref=""
  for _ in $(seq "$rounds"); do
    ours+="$(pin "$t" target/release/examples/bench_core "$t" "$repeats" target/bench)"$'\n'
    ref+="$(OMP_NUM_THREADS=$t pin "$t" "$PY" scripts/bench_core_reference.py "$data" target/bench/keypoints.txt "$t" "$repeats")"$'\n'
  done
  "$PY" - "$t" "$ours" "$ref" "$rounds" <<'PYEOF'
import json, statistics, sys
def merged(text):
    runs = [json.loads(line) for line in text.splitlines() if line.strip()]
    return {k: (statistics.median(r[k] for r in runs) if isinstance(runs[0][k], (int, float)) else runs[0][k]) for k in runs[0]}
t, ours, ref = sys.argv[1], merged(sys.argv[2]), merged(sys.argv[3])
print(f"\n== {t} thread(s); scene keypoints {int(ours['scene_keypoints'])}; median of {sys.argv[4]} alternating rounds")
print(f"{'stage':28} {'posepipe ms':>12} {'reference ms':>13} {'ratio':>7}  reference")
rows = [
    ("voxel_scene_5mm", "voxel_scene_5mm", "open3d"),
    ("normals_scene_5mm", "normals_scene_5mm", "open3d"),
    ("fpfh_milk_5mm", "fpfh_milk_5mm", "open3d"),
    ("fpfh_scene_keypoints_1cm", "fpfh_scene_keypoints_1cm", "open3d"),
    ("icp_fixture_with_tree", "icp_fixture_with_tree", "open3d"),
    ("icp_frames_with_tree", "icp_frames_with_tree", "open3d"),
    ("icp_fixture_sg_rule", "small_gicp_icp_fixture", "small_gicp"),
    ("icp_frames_sg_rule", "small_gicp_icp_frames", "small_gicp"),
]
for a, b, who in rows:
    print(f"{a:28} {ours[a]:12.2f} {ref[b]:13.2f} {ours[a] / ref[b]:7.3f}  {who}")
print("ICP vs Open3D: Open3D's stopping rule (relative fitness/RMSE 1e-6); vs small_gicp: its rule (update < 0.1 deg, 1 mm)")
print(f"iterations: posepipe (Open3D rule) fixture {int(ours['icp_fixture_iterations'])}, frames {int(ours['icp_frames_iterations'])}; "
      f"posepipe (small_gicp rule) fixture {int(ours['icp_fixture_sg_rule_iterations'])}, frames {int(ours['icp_frames_sg_rule_iterations'])}; "
      f"small_gicp fixture {ref['small_gicp_icp_fixture_iterations']}, frames {ref['small_gicp_icp_frames_iterations']}")
PYEOF
done
