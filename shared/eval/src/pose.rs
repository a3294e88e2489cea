//! BOP pose errors (Hodan et al.): MSSD, the maximum symmetry-aware surface distance, and
//! MSPD, the maximum symmetry-aware projection distance, each the minimum over the object's
//! symmetry transforms (identity included) of the maximum over model vertices; and the plain
//! rotation and translation errors.

use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3, Vector4};
use posepipe_cloud::rgbd::Intrinsics;

fn apply(t: &Matrix4<f64>, p: &[f32; 3]) -> [f64; 3] {
    let v = t * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
    [v[0], v[1], v[2]]
}

/// MSSD in metres. `symmetries` are `model_from_model` transforms; the identity is always
/// included.
pub fn mssd(
    model: &[[f32; 3]],
    estimate: &Matrix4<f64>,
    truth: &Matrix4<f64>,
    symmetries: &[Matrix4<f64>],
) -> f64 {
    let sym = std::iter::once(Matrix4::identity()).chain(symmetries.iter().copied());
    sym.map(|s| {
        let ts = truth * s;
        model
            .iter()
            .map(|p| {
                let (a, b) = (apply(estimate, p), apply(&ts, p));
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .fold(0.0, f64::max)
    })
    .fold(f64::INFINITY, f64::min)
}

/// MSPD in pixels (points behind the camera count as infinitely far).
pub fn mspd(
    model: &[[f32; 3]],
    k: &Intrinsics,
    estimate: &Matrix4<f64>,
    truth: &Matrix4<f64>,
    symmetries: &[Matrix4<f64>],
) -> f64 {
    let proj = |p: [f64; 3]| k.project([p[0] as f32, p[1] as f32, p[2] as f32]);
    let sym = std::iter::once(Matrix4::identity()).chain(symmetries.iter().copied());
    sym.map(|s| {
        let ts = truth * s;
        model
            .iter()
            .map(|p| match (proj(apply(estimate, p)), proj(apply(&ts, p))) {
                (Some(a), Some(b)) => {
                    (((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) as f64).sqrt()
                }
                _ => f64::INFINITY,
            })
            .fold(0.0, f64::max)
    })
    .fold(f64::INFINITY, f64::min)
}

/// Angle (radians) of the rotation taking the estimate's rotation to the truth's.
pub fn rotation_error_rad(estimate: &Matrix4<f64>, truth: &Matrix4<f64>) -> f64 {
    let re: Matrix3<f64> = estimate.fixed_view::<3, 3>(0, 0).into_owned();
    let rt: Matrix3<f64> = truth.fixed_view::<3, 3>(0, 0).into_owned();
    let c = (((re.transpose() * rt).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos()
}

/// [`rotation_error_rad`] to the nearest symmetric equivalent of the truth (`truth * S` for
/// each of the object's symmetry transforms, the identity always included).
pub fn rotation_error_sym_rad(
    estimate: &Matrix4<f64>,
    truth: &Matrix4<f64>,
    symmetries: &[Matrix4<f64>],
) -> f64 {
    symmetries
        .iter()
        .map(|s| rotation_error_rad(estimate, &(truth * s)))
        .fold(rotation_error_rad(estimate, truth), f64::min)
}

/// Distance (metres) between the estimated and true translations.
pub fn translation_error_m(estimate: &Matrix4<f64>, truth: &Matrix4<f64>) -> f64 {
    (estimate.fixed_view::<3, 1>(0, 3) - truth.fixed_view::<3, 1>(0, 3)).norm()
}

/// Steps per continuous symmetry: BOP's `ceil(pi / max_sym_disc_step)` with its default step
/// 0.01, i.e. 315 rotations 1.14 degrees apart.
pub const CONTINUOUS_STEPS: usize = 315;

/// An object's symmetry transforms (`model_from_model`) for [`mssd`] and [`mspd`], as BOP
/// builds them: each discrete symmetry (and the identity) composed with each of
/// [`CONTINUOUS_STEPS`] rotations about every continuous axis through its offset.
pub fn symmetry_transforms(
    discrete: &[Matrix4<f64>],
    continuous: &[([f64; 3], [f64; 3])],
) -> Vec<Matrix4<f64>> {
    let disc: Vec<Matrix4<f64>> = std::iter::once(Matrix4::identity())
        .chain(discrete.iter().copied())
        .collect();
    let mut cont = vec![Matrix4::identity()];
    for (axis, offset) in continuous {
        let Some(a) = Unit::try_new(Vector3::from(*axis), 1e-12) else {
            continue;
        };
        let o = Vector3::from(*offset);
        let step = 2.0 * std::f64::consts::PI / CONTINUOUS_STEPS as f64;
        for i in 1..CONTINUOUS_STEPS {
            let r = Rotation3::from_axis_angle(&a, i as f64 * step).into_inner();
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(o - r * o));
            cont.push(m);
        }
    }
    let mut out: Vec<Matrix4<f64>> = cont
        .iter()
        .flat_map(|c| disc.iter().map(move |d| c * d))
        .collect();
    out.remove(0); // the identity: the error functions always include it
    out
}

/// BOP's recall over thresholds: the fraction of (error, threshold) pairs with error below the
/// threshold, averaged over the thresholds.
pub fn average_recall(errors: &[f64], thresholds: &[f64]) -> f64 {
    if errors.is_empty() || thresholds.is_empty() {
        return 0.0;
    }
    let per: f64 = thresholds
        .iter()
        .map(|t| errors.iter().filter(|e| **e < *t).count() as f64 / errors.len() as f64)
        .sum();
    per / thresholds.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shift(x: f64, y: f64, z: f64) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m[(0, 3)] = x;
        m[(1, 3)] = y;
        m[(2, 3)] = z;
        m
    }

    #[test]
    fn hand_computed_errors() {
        let model = [[0.05f32, 0.0, 0.0], [-0.05, 0.0, 0.0]];
        let truth = shift(0.0, 0.0, 1.0);
        let est = shift(0.01, 0.0, 1.0);
        assert!((mssd(&model, &est, &truth, &[]) - 0.01).abs() < 1e-9);
        // 1 cm at 1 m with f = 500 px: 5 px.
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
        };
        assert!((mspd(&model, &k, &est, &truth, &[]) - 5.0).abs() < 1e-3);
        // A half turn about z maps the model onto itself: with that symmetry, a flipped
        // estimate has zero error.
        let mut flip = Matrix4::identity();
        flip[(0, 0)] = -1.0;
        flip[(1, 1)] = -1.0;
        let flipped = truth * flip;
        assert!(mssd(&model, &flipped, &truth, &[]) > 0.09);
        assert!(mssd(&model, &flipped, &truth, &[flip]) < 1e-12);
        assert!((average_recall(&[0.5, 1.5, 2.5], &[1.0, 2.0, 3.0]) - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn rotation_and_translation_errors_by_hand() {
        let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3).to_homogeneous();
        let truth = shift(0.0, 0.0, 1.0);
        let est = shift(0.003, 0.004, 1.0) * turn;
        assert!((rotation_error_rad(&est, &truth) - 0.3).abs() < 1e-12);
        assert!((translation_error_m(&est, &truth) - 0.005).abs() < 1e-12);
    }

    #[test]
    fn a_continuous_symmetry_forgives_a_turn_about_its_axis() {
        // A ring of points about the z axis through (0, 0.01, 0).
        let model: Vec<[f32; 3]> = (0..36)
            .map(|i| {
                let a = i as f32 * 10f32.to_radians();
                [0.05 * a.cos(), 0.01 + 0.05 * a.sin(), 0.02]
            })
            .collect();
        let axis_turn = shift(0.0, 0.01, 0.0)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), 1.0).to_homogeneous()
            * shift(0.0, -0.01, 0.0);
        let truth = shift(0.0, 0.0, 1.0);
        let est = truth * axis_turn;
        let syms = symmetry_transforms(&[], &[([0.0, 0.0, 1.0], [0.0, 0.01, 0.0])]);
        assert_eq!(syms.len(), CONTINUOUS_STEPS - 1);
        assert!(mssd(&model, &est, &truth, &[]) > 0.04);
        // Within half a step of 1.14 degrees on a 5 cm radius: under 0.6 mm.
        assert!(mssd(&model, &est, &truth, &syms) < 6e-4);
        let flip =
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI).to_homogeneous();
        assert_eq!(symmetry_transforms(&[flip], &[]).len(), 1);
        assert_eq!(
            symmetry_transforms(&[flip], &[([0.0, 0.0, 1.0], [0.0; 3])]).len(),
            2 * CONTINUOUS_STEPS - 1
        );
    }
}
