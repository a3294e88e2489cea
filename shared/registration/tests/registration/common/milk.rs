//! Real-data scenario shared by the global-registration tests and `examples/bench_global.rs`:
//! `milk.pcd` is a subset of the Kinect scene at the identity pose, so any rigid move of it has
//! a known ground truth. Included by path from both places.

#![allow(dead_code)]

use posepipe_cloud::{pcd, shared_data, PointCloud};
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::normals::{estimate_normals, NormalParams};
use posepipe_registration::pipeline::Coarse;
use posepipe_registration::transform::{self, Transform};
use posepipe_registration::NeighborIndex;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub struct Data {
    /// The model, with normals estimated where it was captured (facing the sensor).
    pub milk: PointCloud,
    /// The 30 cm cube of the scene around the carton.
    pub crop: PointCloud,
    /// The whole scene, finite points only.
    pub scene: PointCloud,
}

/// `None` (with a message) where the shared data folder is absent.
pub fn load() -> Option<Data> {
    let dir = shared_data::file("pcl")?;
    let mut milk = pcd::read_pcd(dir.join("milk.pcd")).unwrap().0;
    let idx = NeighborIndex::new(&milk.points);
    milk.normals =
        Some(estimate_normals(&milk.points, &idx, &milk.points, &NormalParams::default()).normals);
    let scene = pcd::read_pcd(dir.join("milk_cartoon_all_small_clorox.pcd"))
        .unwrap()
        .0
        .finite_only();
    let c = centre(&milk);
    let ids: Vec<usize> = (0..scene.len())
        .filter(|&i| (0..3).all(|k| (scene.points[i][k] as f64 - c[k]).abs() <= 0.15))
        .collect();
    let crop = scene.select(&ids);
    Some(Data { milk, crop, scene })
}

fn centre(c: &PointCloud) -> [f64; 3] {
    let b = c.bounding_box().unwrap();
    [0, 1, 2].map(|k| (b.min[k] + b.max[k]) as f64 / 2.0)
}

/// A random unit vector in `dims` dimensions.
pub fn unit(rng: &mut ChaCha8Rng, dims: usize) -> Vec<f64> {
    loop {
        let v: Vec<f64> = (0..dims).map(|_| rng.random_range(-1.0..1.0)).collect();
        let n = v.iter().map(|x| x * x).sum::<f64>();
        if n > 1e-6 && n <= 1.0 {
            return v.iter().map(|x| x / n.sqrt()).collect();
        }
    }
}

/// A uniformly random rotation and a translation of up to `max_shift_m` in a random direction.
pub fn random_move(rng: &mut ChaCha8Rng, max_shift_m: f64) -> Transform {
    let q = unit(rng, 4);
    let r = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let d = unit(rng, 3);
    let len = rng.random_range(0.0..max_shift_m);
    transform::from_parts(
        r.to_rotation_matrix().matrix(),
        [d[0] * len, d[1] * len, d[2] * len],
    )
}

/// The half of the model seen from a random direction (cut through its centre).
pub fn half_view(milk: &PointCloud, rng: &mut ChaCha8Rng) -> PointCloud {
    let d = unit(rng, 3);
    let c = centre(milk);
    let keep: Vec<usize> = (0..milk.len())
        .filter(|&i| {
            (0..3)
                .map(|k| (milk.points[i][k] as f64 - c[k]) * d[k])
                .sum::<f64>()
                > 0.0
        })
        .collect();
    milk.select(&keep)
}

/// A half view with Gaussian noise of 1 to 2 mm (sigma drawn per view) on every coordinate.
pub fn partial_noisy(milk: &PointCloud, rng: &mut ChaCha8Rng) -> PointCloud {
    let mut part = half_view(milk, rng);
    let sigma = rng.random_range(0.001..0.002f32);
    for p in &mut part.points {
        for v in p.iter_mut() {
            // Box-Muller.
            let u1: f32 = rng.random_range(f32::EPSILON..1.0);
            let u2: f32 = rng.random_range(0.0..1.0);
            *v += sigma * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos();
        }
    }
    part
}

/// The coarse method by name (`ransac`, else FGR), seeded, with default parameters.
pub fn coarse(name: &str, seed: u64) -> Coarse {
    match name {
        "ransac" => Coarse::Ransac(RansacParams {
            seed,
            ..Default::default()
        }),
        _ => Coarse::Fgr(FgrParams {
            seed,
            ..Default::default()
        }),
    }
}
