//! Pose-error metrics on model points: ADD (mean distance of corresponding model points under
//! the two poses) and ADD-S (mean distance to the closest point, for symmetric objects).

use posepipe_registration::transform::{apply, Transform};
use posepipe_registration::NeighborIndex;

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

/// Mean distance (metres) from each model point moved by `truth` to the nearest model point
/// moved by `estimate` (Hinterstoisser et al.; the BOP toolkit's direction).
pub fn add_s(model: &[[f32; 3]], estimate: &Transform, truth: &Transform) -> f64 {
    if model.is_empty() {
        return 0.0;
    }
    let posed: Vec<[f32; 3]> = model.iter().map(|p| apply(estimate, p)).collect();
    let idx = NeighborIndex::new(&posed);
    let sum: f64 = model
        .iter()
        .map(|p| {
            idx.nearest(&apply(truth, p))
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

    #[test]
    fn add_s_runs_from_the_truth_to_the_estimate() {
        // An uneven point set and a pose far off: the two directions differ.
        let model: Vec<[f32; 3]> = (0..40)
            .map(|i| {
                let t = i as f32 / 40.0;
                [t * t * 0.2, (t * 7.0).sin() * 0.05, t * 0.03]
            })
            .collect();
        let truth = Transform::identity();
        let est = from_axis_angle([0.3, 1.0, 0.2], 0.9, [0.02, -0.01, 0.03]);
        let nearest_mean = |from: &Transform, to: &Transform| {
            model
                .iter()
                .map(|p| {
                    let a = apply(from, p);
                    model
                        .iter()
                        .map(|q| {
                            let b = apply(to, q);
                            (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>()
                        })
                        .fold(f64::INFINITY, f64::min)
                        .sqrt()
                })
                .sum::<f64>()
                / model.len() as f64
        };
        let standard = nearest_mean(&truth, &est);
        let reverse = nearest_mean(&est, &truth);
        assert!((standard - reverse).abs() > 1e-4, "{standard} {reverse}");
        assert!((add_s(&model, &est, &truth) - standard).abs() < 1e-6);
    }
}
