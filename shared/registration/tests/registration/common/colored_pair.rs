//! The coloured pair of the coloured-ICP parity test and benchmark, built as
//! scripts/colored_icp_reference.py builds it: target = the Kinect scene within 15 cm (per
//! axis) of the milk carton's box centre, voxel 5 mm, normals (hybrid 2 cm / 30, towards the
//! camera); source = the scene's points inside the carton's box (2 mm margin), voxel 5 mm.

use posepipe_cloud::{pcd, shared_data, PointCloud};
use posepipe_registration::downsample::voxel_down_sample;
use posepipe_registration::pipeline::{prepare_fine, PrepareParams};

/// (source, target); `None` where the shared data folder is absent.
pub fn pair() -> Option<(PointCloud, PointCloud)> {
    let dir = shared_data::file("pcl")?;
    let scene = pcd::read_pcd(dir.join("milk_cartoon_all_small_clorox.pcd"))
        .unwrap()
        .0
        .finite_only();
    let milk = pcd::read_pcd(dir.join("milk.pcd")).unwrap().0;
    let b = milk.bounding_box().unwrap();
    let (lo, hi) = (b.min.map(f64::from), b.max.map(f64::from));
    let centre: Vec<f64> = (0..3).map(|k| (lo[k] + hi[k]) / 2.0).collect();
    let pick = |keep: &dyn Fn(&[f32; 3]) -> bool| {
        let ids: Vec<usize> = (0..scene.len())
            .filter(|&i| keep(&scene.points[i]))
            .collect();
        scene.select(&ids)
    };
    let cube = pick(&|p| (0..3).all(|k| (p[k] as f64 - centre[k]).abs() <= 0.15));
    let in_box =
        pick(&|p| (0..3).all(|k| p[k] as f64 >= lo[k] - 0.002 && p[k] as f64 <= hi[k] + 0.002));
    // prepare_fine: voxel 5 mm and Open3D's normals (hybrid 2 cm / 30, towards the camera).
    let (target, _) = prepare_fine(&cube, &PrepareParams::default()).unwrap();
    Some((voxel_down_sample(&in_box, 0.005), target))
}
