"""Open3D 0.20's coloured ICP on a real coloured pair (reference for the parity test and the
benchmark; never a dependency of posepipe itself).

Usage: colored_icp_reference.py DATA_DIR [REPEATS]
The pair, built the same way by shared/registration/tests/colored_icp.rs and
examples/bench_colored_icp.rs: target = the Kinect scene within 15 cm (per axis) of the milk
carton's box centre, voxel 5 mm, normals (hybrid 2 cm / 30, towards the camera); source = the
scene's points inside the milk carton's box (2 mm margin), voxel 5 mm, with their colours.
The start is a known small move; the truth is the identity (milk.pcd is a subset of the scene).
Prints one JSON object: the start; Open3D's coloured ICP after 1 and 30 iterations at
correspondence distances of 1 and 2 cm (`colored["0.01"]["1"]`, ...: on this pair Open3D's
coloured ICP converges at 2 cm and wanders off at 1 cm, its first steps being large); its
point-to-plane result; and the median milliseconds of coloured ICP (2 cm, 30 iterations) over
REPEATS runs (default 0: no timing).
"""
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
reg = o3d.pipelines.registration
data = sys.argv[1]
repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 0

scene = o3d.io.read_point_cloud(f"{data}/pcl/milk_cartoon_all_small_clorox.pcd")
scene.remove_non_finite_points()
milk = o3d.io.read_point_cloud(f"{data}/pcl/milk.pcd")
lo, hi = milk.get_min_bound(), milk.get_max_bound()
centre = (lo + hi) / 2
pts = np.asarray(scene.points)
in_cube = np.all(np.abs(pts - centre) <= 0.15, axis=1)
in_box = np.all((pts >= lo - 0.002) & (pts <= hi + 0.002), axis=1)
target = scene.select_by_index(np.nonzero(in_cube)[0]).voxel_down_sample(0.005)
target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.02, max_nn=30))
target.orient_normals_towards_camera_location(np.zeros(3))
source = scene.select_by_index(np.nonzero(in_box)[0]).voxel_down_sample(0.005)

# The start: 3 degrees about a tilted axis through the origin, then 8 mm.
axis = np.array([0.3, 1.0, 0.2])
axis /= np.linalg.norm(axis)
start = np.eye(4)
start[:3, :3] = o3d.geometry.get_rotation_matrix_from_axis_angle(axis * np.radians(3.0))
start[:3, 3] = [0.006, -0.004, 0.003]



def colored(max_d, iterations):
    return reg.registration_colored_icp(
        source, target, max_d, start,
        reg.TransformationEstimationForColoredICP(lambda_geometric=0.968),
        reg.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iterations
        ),
    )


def result(r):
    return {
        "transformation": np.asarray(r.transformation).tolist(),
        "fitness": r.fitness,
        "inlier_rmse": r.inlier_rmse,
    }


out = {
    "note": "see scripts/colored_icp_reference.py for how the pair and the start are made",
    "source_points": len(source.points),
    "target_points": len(target.points),
    "lambda_geometric": 0.968,
    "start": start.tolist(),
    "colored": {
        str(d): {str(n): result(colored(d, n)) for n in (1, 30)} for d in (0.01, 0.02)
    },
    "point_to_plane": result(
        reg.registration_icp(
            source, target, 0.01, start,
            reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30
            ),
        )
    ),
}
if repeats:
    t = []
    for _ in range(repeats):
        s = time.perf_counter()
        colored(0.02, 30)
        t.append((time.perf_counter() - s) * 1e3)
    out["colored_ms"] = statistics.median(t)
print(json.dumps(out, indent=1))
