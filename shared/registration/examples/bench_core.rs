//! Timings of the registration core on the shared real data, for `scripts/bench_core.sh`,
//! which runs Open3D and small_gicp on the same inputs in the same run and prints ratios.
//!
//! Usage: bench_core THREADS REPEATS OUT_DIR. Prints one JSON object of median milliseconds per
//! stage and writes the scene keypoint indices to OUT_DIR/keypoints.txt for the reference run.

use std::time::Instant;

use posepipe_cloud::{pcd, shared_data, PointCloud};
use posepipe_registration::downsample::{uniform_sampling, voxel_down_sample};
use posepipe_registration::fpfh::{compute_fpfh, FpfhParams};
use posepipe_registration::grid::RadiusIndex;
use posepipe_registration::icp::{icp, IcpMethod, IcpParams};
use posepipe_registration::normals::{estimate_normals, NormalParams};
use posepipe_registration::transform::Transform;
use posepipe_registration::NeighborIndex;

fn median_ms(repeats: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn read(rel: &str) -> PointCloud {
    let p = shared_data::file(rel).expect("shared data folder");
    pcd::read_pcd(p).expect("readable fixture").0
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let out = std::path::PathBuf::from(
        args.get(3)
            .cloned()
            .unwrap_or_else(|| "target/bench".into()),
    );
    std::fs::create_dir_all(&out).expect("output folder");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut res = serde_json::Map::new();
        let mut put = |k: &str, v: f64| {
            res.insert(k.into(), v.into());
        };
        let np = NormalParams::default();

        let scene = read("pcl/milk_cartoon_all_small_clorox.pcd");
        put(
            "voxel_scene_5mm",
            median_ms(repeats, || drop(voxel_down_sample(&scene, 0.005))),
        );
        let vox = voxel_down_sample(&scene, 0.005);
        put(
            "normals_scene_5mm",
            median_ms(repeats, || {
                let idx = RadiusIndex::new(&vox.points, 0.02);
                drop(estimate_normals(&vox.points, &idx, &vox.points, &np));
            }),
        );

        let milk = read("open3d-fixtures/milk_v5mm_normals_fpfh.pcd");
        let milk_n = milk.normals.clone().unwrap();
        put(
            "fpfh_milk_5mm",
            median_ms(repeats, || {
                let idx = NeighborIndex::new(&milk.points);
                drop(compute_fpfh(
                    &milk.points,
                    &milk_n,
                    &idx,
                    None,
                    &FpfhParams::default(),
                ));
            }),
        );

        let full = scene.finite_only();
        let full_idx = NeighborIndex::new(&full.points);
        let full_n = estimate_normals(&full.points, &full_idx, &full.points, &np).normals;
        let keys = uniform_sampling(&full.points, 0.01);
        let text: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
        std::fs::write(out.join("keypoints.txt"), text.join("\n")).unwrap();
        put("scene_keypoints", keys.len() as f64);
        put(
            "fpfh_scene_keypoints_1cm",
            median_ms(repeats, || {
                let idx = NeighborIndex::new(&full.points);
                drop(compute_fpfh(
                    &full.points,
                    &full_n,
                    &idx,
                    Some(&keys),
                    &FpfhParams::default(),
                ));
            }),
        );

        let src = read("open3d-fixtures/icp_source.pcd");
        let tgt = read("open3d-fixtures/icp_target.pcd");
        let fixture_params = IcpParams {
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.02,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
            max_iterations: 50,
            ..Default::default()
        };
        let f1 = read("pcl/frame_20121214T142255.814212.pcd").finite_only();
        let f2 = read("pcl/frame_20121214T142256.068683.pcd").finite_only();
        let n2 =
            estimate_normals(&f2.points, &NeighborIndex::new(&f2.points), &f2.points, &np).normals;
        let frame_params = IcpParams {
            max_correspondence_m: 0.02,
            max_iterations: 30,
            ..fixture_params
        };
        // small_gicp's stopping rule (update below 0.1 degree and 1 mm), for the comparison
        // with small_gicp on equal terms.
        let sg = |p: IcpParams| IcpParams {
            update_rotation_rad: 0.1f64.to_radians(),
            update_translation_m: 1e-3,
            ..p
        };
        let pairs: [(&str, &[[f32; 3]], &[[f32; 3]], &[[f32; 3]], IcpParams); 2] = [
            (
                "fixture",
                &src.points,
                &tgt.points,
                tgt.normals.as_deref().expect("fixture normals"),
                fixture_params,
            ),
            ("frames", &f1.points, &f2.points, &n2, frame_params),
        ];
        for (name, source, target, normals, params) in pairs {
            let tree = NeighborIndex::new(target);
            for (suffix, p) in [("", params), ("_sg_rule", sg(params))] {
                let mut iters = 0;
                let ms = median_ms(repeats, || {
                    iters = icp(
                        source,
                        target,
                        Some(normals),
                        &tree,
                        &Transform::identity(),
                        &p,
                    )
                    .unwrap()
                    .iterations;
                });
                put(&format!("icp_{name}{suffix}"), ms);
                put(&format!("icp_{name}{suffix}_iterations"), iters as f64);
            }
            // Open3D builds its tree inside registration_icp: time ours with the build too.
            let with_tree = median_ms(repeats, || {
                drop(icp(
                    source,
                    target,
                    Some(normals),
                    &NeighborIndex::new(target),
                    &Transform::identity(),
                    &params,
                ));
            });
            put(&format!("icp_{name}_with_tree"), with_tree);
        }
        println!("{}", serde_json::Value::Object(res));
    });
}
