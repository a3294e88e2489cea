"""Open3D 0.20 and small_gicp on the same inputs as examples/bench_core.rs (benchmarks only).

Usage: bench_core_reference.py DATA_DIR KEYPOINTS_FILE THREADS REPEATS
Thread count: OMP_NUM_THREADS must be set by the caller for Open3D, and the process pinned to
that many cores (Open3D's TBB threads ignore OMP_NUM_THREADS); small_gicp takes it as an
argument. Prints one JSON object of median milliseconds per stage.
"""
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
import small_gicp

data, keyfile, threads, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
reg = o3d.pipelines.registration
res = {}


def median_ms(f):
    f()
    t = []
    for _ in range(repeats):
        s = time.perf_counter()
        f()
        t.append((time.perf_counter() - s) * 1e3)
    return statistics.median(t)


def read(rel):
    pc = o3d.io.read_point_cloud(f"{data}/{rel}")
    pc.remove_non_finite_points()
    return pc


hybrid_n = o3d.geometry.KDTreeSearchParamHybrid(radius=0.02, max_nn=30)
hybrid_f = o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=100)

scene = read("pcl/milk_cartoon_all_small_clorox.pcd")
res["voxel_scene_5mm"] = median_ms(lambda: scene.voxel_down_sample(0.005))
vox = scene.voxel_down_sample(0.005)


def normals():
    v = o3d.geometry.PointCloud(vox.points)
    v.estimate_normals(hybrid_n)
    v.orient_normals_towards_camera_location(np.zeros(3))


res["normals_scene_5mm"] = median_ms(normals)

milk = o3d.io.read_point_cloud(f"{data}/open3d-fixtures/milk_v5mm_normals_fpfh.pcd")
res["fpfh_milk_5mm"] = median_ms(lambda: reg.compute_fpfh_feature(milk, hybrid_f))

full = o3d.geometry.PointCloud(scene.points)
full.estimate_normals(hybrid_n)
full.orient_normals_towards_camera_location(np.zeros(3))
keys = [int(x) for x in open(keyfile).read().split()]
res["scene_keypoints"] = len(keys)
res["fpfh_scene_keypoints_1cm"] = median_ms(lambda: reg.compute_fpfh_feature(full, hybrid_f, keys))

src = o3d.io.read_point_cloud(f"{data}/open3d-fixtures/icp_source.pcd")
tgt = o3d.io.read_point_cloud(f"{data}/open3d-fixtures/icp_target.pcd")
crit = reg.ICPConvergenceCriteria(1e-6, 1e-6, 50)
p2l = reg.TransformationEstimationPointToPlane()
out = {}


def o3d_icp(s, t, d, c, key):
    out[key] = reg.registration_icp(s, t, d, np.eye(4), p2l, c)


res["icp_fixture_with_tree"] = median_ms(lambda: o3d_icp(src, tgt, 0.02, crit, "f"))
res["icp_fixture_iterations"] = None

f1 = read("pcl/frame_20121214T142255.814212.pcd")
f2 = read("pcl/frame_20121214T142256.068683.pcd")
f2.estimate_normals(hybrid_n)
f2.orient_normals_towards_camera_location(np.zeros(3))
crit30 = reg.ICPConvergenceCriteria(1e-6, 1e-6, 30)
res["icp_frames_with_tree"] = median_ms(lambda: o3d_icp(f1, f2, 0.02, crit30, "g"))

# small_gicp: point-to-plane ICP on prebuilt trees and normals (only the alignment is timed).
def sg_prepare(pts_src, pts_tgt):
    s = small_gicp.PointCloud(np.asarray(pts_src))
    t = small_gicp.PointCloud(np.asarray(pts_tgt))
    tree = small_gicp.KdTree(t, num_threads=threads)
    small_gicp.estimate_normals(t, tree, num_neighbors=20, num_threads=threads)
    return s, t, tree


for key, (a, b, iters) in {"fixture": (src.points, tgt.points, 50), "frames": (f1.points, f2.points, 30)}.items():
    s, t, tree = sg_prepare(a, b)
    last = {}

    def run():
        last["r"] = small_gicp.align(t, s, tree, registration_type="PLANE_ICP",
                                     max_correspondence_distance=0.02, num_threads=threads,
                                     max_iterations=iters)

    res[f"small_gicp_icp_{key}"] = median_ms(run)
    res[f"small_gicp_icp_{key}_iterations"] = last["r"].iterations
print(json.dumps(res))
