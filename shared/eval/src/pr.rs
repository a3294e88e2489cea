//! Precision-recall over a score threshold (the paper: the minimum number of consistent
//! correspondences, from 3 up) and the area under the curve.

/// One point of the curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PrPoint {
    pub threshold: f64,
    pub precision: f64,
    pub recall: f64,
}

/// Detections as (score, true positive) against `positives` ground-truth objects: one curve
/// point per distinct score at or above `min_threshold`, a detection counting when its score is
/// at least the threshold. Precision is 1 where nothing is detected.
pub fn pr_curve(detections: &[(f64, bool)], positives: usize, min_threshold: f64) -> Vec<PrPoint> {
    let mut thresholds: Vec<f64> = detections
        .iter()
        .map(|d| d.0)
        .filter(|s| *s >= min_threshold)
        .collect();
    thresholds.sort_by(f64::total_cmp);
    thresholds.dedup();
    thresholds
        .into_iter()
        .map(|t| {
            let kept: Vec<&(f64, bool)> = detections.iter().filter(|d| d.0 >= t).collect();
            let tp = kept.iter().filter(|d| d.1).count() as f64;
            PrPoint {
                threshold: t,
                precision: if kept.is_empty() {
                    1.0
                } else {
                    tp / kept.len() as f64
                },
                recall: if positives > 0 {
                    tp / positives as f64
                } else {
                    0.0
                },
            }
        })
        .collect()
}

/// Area under a precision-recall curve by the trapezoid rule over recall, the curve extended
/// flat to recall 0 at the precision of its lowest-recall point.
pub fn auc(curve: &[PrPoint]) -> f64 {
    let mut pts: Vec<(f64, f64)> = curve.iter().map(|p| (p.recall, p.precision)).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
    let Some(&(r0, p0)) = pts.first() else {
        return 0.0;
    };
    let mut area = r0 * p0;
    for w in pts.windows(2) {
        area += (w[1].0 - w[0].0) * (w[0].1 + w[1].1) / 2.0;
    }
    area
}

/// Step-wise average precision: the sum over the curve's recall steps of the step times the
/// precision reached at it (no interpolation between points), recall ascending from 0.
pub fn average_precision(curve: &[PrPoint]) -> f64 {
    let mut pts: Vec<(f64, f64)> = curve.iter().map(|p| (p.recall, p.precision)).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
    let mut last = 0.0;
    let mut ap = 0.0;
    for (r, p) in pts {
        if r > last {
            ap += (r - last) * p;
            last = r;
        }
    }
    ap
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_curve_and_area() {
        // Scores 10 (TP), 8 (TP), 5 (FP), 3 (TP); 4 objects in all.
        let d = [(10.0, true), (8.0, true), (5.0, false), (3.0, true)];
        let c = pr_curve(&d, 4, 3.0);
        let pr: Vec<(f64, f64)> = c.iter().map(|p| (p.precision, p.recall)).collect();
        assert_eq!(
            pr,
            vec![(0.75, 0.75), (2.0 / 3.0, 0.5), (1.0, 0.5), (1.0, 0.25)]
        );
        // Sorted by recall: (0.25, 1), (0.5, 1), (0.5, 2/3), (0.75, 0.75).
        // Area = 0.25*1 + 0.25*(1+1)/2 + 0 + 0.25*(2/3+0.75)/2.
        let want = 0.25 + 0.25 + 0.25 * (2.0 / 3.0 + 0.75) / 2.0;
        assert!((auc(&c) - want).abs() < 1e-12, "{}", auc(&c));
        assert_eq!(auc(&[]), 0.0);
        // A perfect detector: area 1.
        let perfect = pr_curve(&[(5.0, true), (4.0, true)], 2, 3.0);
        assert!((auc(&perfect) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn step_average_precision_by_hand() {
        let pt = |recall, precision| PrPoint {
            threshold: 0.0,
            precision,
            recall,
        };
        // Steps 0 -> 0.25 at precision 1, 0.25 -> 0.5 at 0.5 (the better point at 0.25 wins).
        let c = [pt(0.5, 0.5), pt(0.25, 1.0), pt(0.25, 0.8)];
        assert!((average_precision(&c) - (0.25 + 0.125)).abs() < 1e-12);
        assert_eq!(average_precision(&[]), 0.0);
        // The trapezoid AUC of the same curve is larger: it interpolates.
        assert!(auc(&c) > average_precision(&c));
    }
}
