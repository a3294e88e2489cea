//! Stage 2 + 3 on real data with ground truth: `milk.pcd` is a subset of the Kinect scene at
//! the identity pose. The model is moved by seeded random rigid transforms and registered back.

use posepipe_cloud::{pcd, shared_data, PointCloud};
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::icp::{IcpMethod, IcpParams};
use posepipe_registration::normals::{estimate_normals, NormalParams};
use posepipe_registration::pipeline::{
    prepare, register_views, Coarse, PrepareParams, RegisterParams,
};
use posepipe_registration::transform::{self, pose_error, Transform};
use posepipe_registration::NeighborIndex;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct Data {
    pub milk: PointCloud,
    pub crop: PointCloud,
    pub scene: PointCloud,
}

/// The milk model with normals estimated where it was captured (facing the sensor), the 30 cm
/// cube of the scene around it, and the whole scene.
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
    let b = milk.bounding_box().unwrap();
    let c: Vec<f32> = (0..3).map(|k| (b.min[k] + b.max[k]) / 2.0).collect();
    let ids: Vec<usize> = (0..scene.len())
        .filter(|&i| (0..3).all(|k| (scene.points[i][k] - c[k]).abs() <= 0.15))
        .collect();
    let crop = scene.select(&ids);
    Some(Data { milk, crop, scene })
}

/// A uniformly random rotation and a translation of up to `max_shift_m`.
pub fn random_move(rng: &mut ChaCha8Rng, max_shift_m: f64) -> Transform {
    // Uniform rotation from a random unit quaternion.
    let q: [f64; 4] = loop {
        let v = [0; 4].map(|_| rng.random_range(-1.0..1.0f64));
        let n = v.iter().map(|x| x * x).sum::<f64>();
        if n > 1e-6 && n <= 1.0 {
            break v.map(|x| x / n.sqrt());
        }
    };
    let r = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let dir = loop {
        let v = [0; 3].map(|_| rng.random_range(-1.0..1.0f64));
        if v.iter().map(|x| x * x).sum::<f64>() <= 1.0 {
            break v;
        }
    };
    transform::from_parts(
        r.to_rotation_matrix().matrix(),
        dir.map(|v| v * max_shift_m),
    )
}

fn params(coarse: Coarse) -> RegisterParams {
    RegisterParams {
        coarse,
        icp: Some(IcpParams {
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.01,
            ..Default::default()
        }),
        mutual: true,
    }
}

/// Successes out of `trials` at (2 degrees, 1 cm) after ICP.
fn success_rate(
    data: &Data,
    target: &PointCloud,
    coarse: &dyn Fn(u64) -> Coarse,
    trials: u64,
) -> (usize, Vec<(f64, f64)>) {
    let scene = prepare(target, &PrepareParams::default()).unwrap();
    let mut ok = 0;
    let mut errors = Vec::new();
    for trial in 0..trials {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + trial);
        let mv = random_move(&mut rng, 0.3);
        let source = transform::transform_cloud(&data.milk, &mv);
        let view = prepare(&source, &PrepareParams::default()).unwrap();
        let r = register_views(&[view], &scene, &params(coarse(trial))).unwrap();
        let truth = mv.try_inverse().unwrap();
        let (deg, m) = pose_error(&truth, &r.views[0].target_from_source);
        errors.push((deg, m));
        if r.best_view == Some(0) && deg < 2.0 && m < 0.01 {
            ok += 1;
        }
    }
    (ok, errors)
}

#[test]
fn milk_in_its_neighbourhood_ransac_and_fgr() {
    let Some(data) = load() else { return };
    let ransac = |seed| {
        Coarse::Ransac(RansacParams {
            seed,
            ..Default::default()
        })
    };
    let fgr = |seed| {
        Coarse::Fgr(FgrParams {
            seed,
            ..Default::default()
        })
    };
    for (name, c) in [("ransac", &ransac as &dyn Fn(u64) -> Coarse), ("fgr", &fgr)] {
        let (ok, errors) = success_rate(&data, &data.crop, c, 20);
        eprintln!(
            "{name}: {ok}/20 within 2 deg / 1 cm in the 30 cm neighbourhood; errors {errors:.2?}"
        );
        assert!(ok >= 19, "{name}: {ok}/20");
    }
}

#[test]
fn milk_in_the_whole_scene_is_reported() {
    let Some(data) = load() else { return };
    let ransac = |seed| {
        Coarse::Ransac(RansacParams {
            seed,
            ..Default::default()
        })
    };
    let fgr = |seed| {
        Coarse::Fgr(FgrParams {
            seed,
            ..Default::default()
        })
    };
    for (name, c) in [("ransac", &ransac as &dyn Fn(u64) -> Coarse), ("fgr", &fgr)] {
        let (ok, _) = success_rate(&data, &data.scene, c, 10);
        eprintln!("{name}: {ok}/10 within 2 deg / 1 cm against the whole scene");
    }
}

/// The model cut to the half seen from a random direction, with Gaussian noise of 1 to 2 mm.
pub fn partial_noisy(milk: &PointCloud, rng: &mut ChaCha8Rng) -> PointCloud {
    let d = loop {
        let v = [0; 3].map(|_| rng.random_range(-1.0..1.0f32));
        let n = v.iter().map(|x| x * x).sum::<f32>();
        if n > 1e-4 && n <= 1.0 {
            break v.map(|x| x / n.sqrt());
        }
    };
    let b = milk.bounding_box().unwrap();
    let c: Vec<f32> = (0..3).map(|k| (b.min[k] + b.max[k]) / 2.0).collect();
    let keep: Vec<usize> = (0..milk.len())
        .filter(|&i| {
            (0..3)
                .map(|k| (milk.points[i][k] - c[k]) * d[k])
                .sum::<f32>()
                > 0.0
        })
        .collect();
    let mut part = milk.select(&keep);
    let sigma = rng.random_range(0.001..0.002f32);
    let normal = rand_distr_normal(rng);
    for p in &mut part.points {
        for v in p.iter_mut() {
            *v += sigma * normal(rng);
        }
    }
    part
}

/// Standard normal samples by Box-Muller (keeps the test free of extra crates).
fn rand_distr_normal(_: &mut ChaCha8Rng) -> impl Fn(&mut ChaCha8Rng) -> f32 {
    |rng: &mut ChaCha8Rng| {
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    }
}

#[test]
fn partial_noisy_views_are_reported() {
    let Some(data) = load() else { return };
    let scene = prepare(&data.crop, &PrepareParams::default()).unwrap();
    for name in ["ransac", "fgr"] {
        let (mut tight, mut loose) = (0, 0);
        let trials = 20;
        for trial in 0..trials {
            let mut rng = ChaCha8Rng::seed_from_u64(5000 + trial);
            let part = partial_noisy(&data.milk, &mut rng);
            let mv = random_move(&mut rng, 0.3);
            let view = prepare(
                &transform::transform_cloud(&part, &mv),
                &PrepareParams::default(),
            )
            .unwrap();
            let coarse = if name == "ransac" {
                Coarse::Ransac(RansacParams {
                    seed: trial,
                    ..Default::default()
                })
            } else {
                Coarse::Fgr(FgrParams {
                    seed: trial,
                    ..Default::default()
                })
            };
            let r = register_views(&[view], &scene, &params(coarse)).unwrap();
            let (deg, m) = pose_error(&mv.try_inverse().unwrap(), &r.views[0].target_from_source);
            let found = r.best_view.is_some();
            tight += (found && deg < 5.0 && m < 0.01) as usize;
            loose += (found && deg < 10.0 && m < 0.02) as usize;
        }
        eprintln!("{name}: partial noisy views {tight}/{trials} at (5 deg, 1 cm), {loose}/{trials} at (10 deg, 2 cm)");
        assert!(loose * 2 >= trials as usize, "{name}: {loose}/{trials}");
    }
}
