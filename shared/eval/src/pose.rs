//! BOP pose errors (Hodan et al.): MSSD, the maximum symmetry-aware surface distance, and
//! MSPD, the maximum symmetry-aware projection distance, each the minimum over the object's
//! symmetry transforms (identity included) of the maximum over model vertices.

use nalgebra::{Matrix4, Vector4};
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
}
