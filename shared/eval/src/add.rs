//! Pose-error metrics on model points: ADD (mean distance of corresponding model points under
//! the two poses) and ADD-S (mean distance to the closest point, for symmetric objects).

use posepipe_registration::NeighborIndex;
use posepipe_registration::transform::{apply, Transform};

/// Mean distance (metres) between model points moved by `estimate` and by `truth`.
pub fn add(model: &[[f32; 3]], estimate: &Transform, truth: &Transform) -> f64 {
    if model.is_empty() {
        return 0.0;
    }
    let sum: f64 = model
        .iter()
        .map(|p| {
            let (a, b) = (apply(estimate, p), apply(truth, p));
            (0..3)
                .map(|k| ((a[k] - b[k]) as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    sum / model.len() as f64
}

/// Mean distance (metres) from each model point moved by `estimate` to the nearest model point
/// moved by `truth`.
pub fn add_s(model: &[[f32; 3]], estimate: &Transform, truth: &Transform) -> f64 {
    if model.is_empty() {
        return 0.0;
    }
    let posed: Vec<[f32; 3]> = model.iter().map(|p| apply(truth, p)).collect();
    let idx = NeighborIndex::new(&posed);
    let sum: f64 = model
        .iter()
        .map(|p| {
            idx.nearest(&apply(estimate, p))
                .map_or(0.0, |n| (n.dist2 as f64).sqrt())
        })
        .sum();
    sum / model.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_registration::transform::from_axis_angle;

    #[test]
    fn known_errors() {
        let model = [
            [0.1f32, 0.0, 0.0],
            [-0.1, 0.0, 0.0],
            [0.0, 0.1, 0.0],
            [0.0, -0.1, 0.0],
        ];
        let id = Transform::identity();
        let shift = from_axis_angle([0.0, 0.0, 1.0], 0.0, [0.0, 0.0, 0.01]);
        assert!((add(&model, &shift, &id) - 0.01).abs() < 1e-7);
        // A quarter turn maps the symmetric point set onto itself: ADD-S is zero, ADD is not.
        let quarter = from_axis_angle([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2, [0.0; 3]);
        assert!(add_s(&model, &quarter, &id) < 1e-6);
        assert!((add(&model, &quarter, &id) - 0.1 * 2f64.sqrt()).abs() < 1e-6);
    }
}
