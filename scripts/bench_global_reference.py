"""Open3D 0.20 on the inputs examples/bench_global.rs wrote (benchmarks only).

Usage: bench_global_reference.py DIR TRIALS RANSAC_MAX_ITERATION
Same parameters as posepipe: voxel 1 cm, normals (2 cm, 30), FPFH (5 cm, 100), mutual filter,
1 cm inlier distance, RANSAC checkers (edge length 0.9, distance 1 cm), FGR in metric units
(use_absolute_scale) with the other options at Open3D's defaults, then point-to-plane ICP (1 cm).
Success: within 2 degrees and 1 cm of the truth. Prints one JSON object.
"""
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

d, trials, max_it = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
reg = o3d.pipelines.registration
VOXEL, MAXC = 0.01, 0.01


def prep(pc):
    down = pc.voxel_down_sample(VOXEL)
    had = down.has_normals()
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.02, max_nn=30))
    if not had:
        down.orient_normals_towards_camera_location(np.zeros(3))
    f = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=100))
    return down, f


def coarse(method, s, sf, t, tf, seed):
    o3d.utility.random.seed(seed)
    if method == "ransac":
        return reg.registration_ransac_based_on_feature_matching(
            s, t, sf, tf, True, MAXC, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(MAXC)],
            reg.RANSACConvergenceCriteria(max_it, 0.999))
    opt = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=MAXC, use_absolute_scale=True)
    return reg.registration_fgr_based_on_feature_matching(s, t, sf, tf, opt)


def refine(s, t, T):
    return reg.registration_icp(s, t, MAXC, T, reg.TransformationEstimationPointToPlane()).transformation


def ok(T, truth):
    dT = np.linalg.inv(truth) @ T
    ang = np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1)))
    return ang < 2.0 and np.linalg.norm(dT[:3, 3]) < 0.01


def truth(name):
    return np.array([float(x) for x in open(f"{d}/{name}").read().split()]).reshape(4, 4)


res = {}
t0 = time.perf_counter()
crop = prep(o3d.io.read_point_cloud(f"{d}/crop.pcd"))
res["crop_prepare_ms"] = (time.perf_counter() - t0) * 1e3
scene = prep(o3d.io.read_point_cloud(f"{d}/scene.pcd"))
for method in ["ransac", "fgr"]:
    for case, (t, tf) in [("crop", crop), ("scene", scene)]:
        good, times = 0, []
        for k in range(trials):
            s, sf = prep(o3d.io.read_point_cloud(f"{d}/source_{k}.pcd"))
            t1 = time.perf_counter()
            r = coarse(method, s, sf, t, tf, k)
            times.append((time.perf_counter() - t1) * 1e3)
            good += int(ok(refine(s, t, r.transformation), truth(f"source_{k}_truth.txt")))
        res[f"{method}_{case}_success"] = good
        res[f"{method}_{case}_match_coarse_ms_median"] = statistics.median(times)
    tight = loose = 0
    ct, ctf = crop
    for k in range(trials):
        s, sf = prep(o3d.io.read_point_cloud(f"{d}/partial_{k}.pcd"))
        r = coarse(method, s, sf, ct, ctf, k)
        T = refine(s, ct, r.transformation)
        dT = np.linalg.inv(truth(f"partial_{k}_truth.txt")) @ T
        ang = np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1)))
        dist = np.linalg.norm(dT[:3, 3])
        tight += int(ang < 5 and dist < 0.01)
        loose += int(ang < 10 and dist < 0.02)
    res[f"{method}_partial_tight_success"] = tight
    res[f"{method}_partial_loose_success"] = loose
    good, times = 0, []
    for k in range(trials):
        views = [prep(o3d.io.read_point_cloud(f"{d}/view_{k}_{v}.pcd")) for v in range(10)]
        t1 = time.perf_counter()
        rs = [coarse(method, s, sf, ct, ctf, k * 10 + v) for v, (s, sf) in enumerate(views)]
        best = max(range(10), key=lambda v: len(rs[v].correspondence_set))
        T = refine(views[best][0], ct, rs[best].transformation)
        times.append((time.perf_counter() - t1) * 1e3)
        good += int(ok(T, truth(f"view_{k}_truth.txt")))
    res[f"{method}_views10_success"] = good
    res[f"{method}_views10_ms_median"] = statistics.median(times)
print(json.dumps(res))
