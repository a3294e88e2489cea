"""Open3D 0.20's segment_plane + cluster_dbscan on the frames bench_proposals used, and the
agreement of its clusters with posepipe's proposals (benchmarks only).

Usage: bench_proposals_reference.py FRAMES.json LABELS_DIR
FRAMES.json is bench_proposals' output (depth paths, intrinsics, scales); LABELS_DIR holds its
per-pixel labels. Open3D gets the same sampling: the plane from every 4th pixel (1 cm, 3
points, 200 iterations), then the points more than 1 cm above it on every 2nd pixel clustered by
DBSCAN (eps 2 cm, 10 points), the time covering both. Agreement on the every-2nd-pixel grid:
for each posepipe proposal, the best pixel IoU with an Open3D cluster. Prints JSON.
"""
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d
from PIL import Image

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
frames = json.load(open(sys.argv[1]))["frames"]
labels_dir = sys.argv[2]
rows = []
for f in frames:
    depth = np.asarray(Image.open(f["depth"]), dtype=np.float64) * f["scale"]
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    xyz = np.stack([(u - f["cx"]) * depth / f["fx"], (v - f["cy"]) * depth / f["fy"], depth], -1)
    valid = depth > 0

    def run():
        s4 = np.zeros_like(valid)
        s4[::4, ::4] = True
        sample = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[valid & s4]))
        plane, _ = sample.segment_plane(0.01, 3, 200)
        n, d = np.array(plane[:3]), plane[3]
        if d < 0:
            n, d = -n, -d
        s2 = np.zeros_like(valid)
        s2[::2, ::2] = True
        keep = valid & s2 & ((xyz @ n + d) > 0.01)
        idx = np.flatnonzero(keep)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.reshape(-1, 3)[idx]))
        lab = np.asarray(pc.cluster_dbscan(eps=0.02, min_points=10))
        return idx, lab

    times = []
    for _ in range(3):
        t = time.perf_counter()
        idx, lab = run()
        times.append((time.perf_counter() - t) * 1e3)
    ours = np.fromfile(f"{labels_dir}/{f['name']}.u16", dtype="<u2")
    ours_on_grid = ours[idx]
    ious = []
    for k in range(1, int(ours.max()) + 1):
        mine = ours_on_grid == k
        if not mine.any():
            continue
        best = 0.0
        for c in np.unique(lab[mine]):
            if c < 0:
                continue
            theirs = lab == c
            best = max(best, (mine & theirs).sum() / (mine | theirs).sum())
        ious.append(best)
    rows.append({
        "name": f["name"],
        "open3d_ms": statistics.median(times),
        "posepipe_ms": f["ms"],
        "open3d_clusters": int(lab.max() + 1),
        "posepipe_proposals": f["proposals"],
        "mean_best_iou": float(np.mean(ious)) if ious else None,
        "proposals_matched_iou50": int(sum(i >= 0.5 for i in ious)),
    })
print(json.dumps({"frames": rows,
                  "median_ratio": statistics.median(r["posepipe_ms"] / r["open3d_ms"] for r in rows)},
                 indent=1))
