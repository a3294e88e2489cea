#!/usr/bin/env bash
# posepipe vs Open3D 0.20 reading the 640x480 binary_compressed Kinect scene, in the same run.
# Prints both medians and the ratio posepipe / Open3D (below 1 means posepipe is faster).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_env.sh
data="${POSEPIPE_SHARED_DATA:-../shared/data}"
scene="$data/pcl/milk_cartoon_all_small_clorox.pcd"
ours_ns=$(cargo bench -q -p posepipe-bench --bench read_pcd -- --output-format bencher pcd_read_scene 2>/dev/null \
  | awk '/pcd_read_scene_binary_compressed/ {gsub(",", "", $5); print $5}')
o3d_ns=$("$PY" - "$scene" <<'PYEOF'
import sys, time, statistics
import open3d as o3d
path = sys.argv[1]
o3d.io.read_point_cloud(path)
t = []
for _ in range(30):
    s = time.perf_counter_ns(); pc = o3d.io.read_point_cloud(path); t.append(time.perf_counter_ns() - s)
print(int(statistics.median(t)))
PYEOF
)
echo "read $scene"
printf "posepipe  %8.3f ms\nopen3d    %8.3f ms\nratio posepipe/open3d = %.3f\n" \
  "$(echo "$ours_ns/1000000" | bc -l)" "$(echo "$o3d_ns/1000000" | bc -l)" "$(echo "$ours_ns/$o3d_ns" | bc -l)"
