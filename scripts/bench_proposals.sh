#!/usr/bin/env bash
# Depth proposals: posepipe-detect against Open3D 0.20's segment_plane + cluster_dbscan on the
# real UW RGB-D Scenes frames (and the test frames of a BOP dataset, default the demo's),
# both pinned to the same THREADS cores (default 2): time per frame, ratio, cluster agreement.
# Benchmark, not a test.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_env.sh
"$PY" -c "import PIL" 2>/dev/null || "$venv/bin/pip" install -q pillow
threads="${THREADS:-2}"
bop="${1:-target/demo/synth}"
out="target/bench-proposals"
mkdir -p "$out"
cargo build -q --release -p posepipe-detect --example bench_proposals
RAYON_NUM_THREADS=$threads pin "$threads" target/release/examples/bench_proposals --labels "$out/labels" "$bop" > "$out/posepipe.json"
OMP_NUM_THREADS=$threads pin "$threads" "$PY" scripts/bench_proposals_reference.py "$out/posepipe.json" "$out/labels" > "$out/open3d.json"
"$PY" - "$out" <<'PY'
import json, sys
d = sys.argv[1]
ours = json.load(open(f"{d}/posepipe.json"))
ref = json.load(open(f"{d}/open3d.json"))
for r in ref["frames"]:
    print(f"{r['name']:>14}: posepipe {r['posepipe_ms']:6.1f} ms, {r['posepipe_proposals']:2} proposals; "
          f"Open3D {r['open3d_ms']:7.1f} ms, {r['open3d_clusters']:3} clusters; "
          f"best IoU {r['mean_best_iou'] if r['mean_best_iou'] is None else round(r['mean_best_iou'], 2)}, "
          f"{r['proposals_matched_iou50']} matched at IoU 0.5")
print(f"median time ratio posepipe / Open3D: {ref['median_ratio']:.3f}; posepipe median {ours['median_ms']:.1f} ms per frame")
print("detection against the ground-truth boxes (IoU >= 0.5):", json.dumps(ours["detection"]))
PY
