//! The pose graph (Choi, Zhou and Koltun, "Robust Reconstruction of Indoor Scenes", 2015, as
//! Open3D's multiway registration sets it up): one node per frame, its pose
//! `root_from_node`; one edge per pairwise registration, `target_from_source` with the
//! information matrix of its correspondences. Odometry edges (the spanning tree the starting
//! poses come from) are trusted; every other edge is a loop closure weighted by a line process
//! `l = (mu / (mu + e))^2` of its error `e`, so a wrong registration fades out instead of
//! bending the graph, and one whose weight falls under [`PRUNE_BELOW`] is dropped before a last
//! solve. Levenberg-Marquardt on a dense system: enrollment graphs have tens of nodes, where a
//! dense 6N solve takes well under a millisecond per step.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use posepipe_registration::transform::{from_parts, rigid_inverse, Transform};

/// A loop closure weighted below this after the first solve is pruned (Open3D's
/// `edge_prune_threshold`).
pub const PRUNE_BELOW: f64 = 0.25;

/// One pairwise registration.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub source: usize,
    pub target: usize,
    /// Maps source-frame points into the target frame.
    pub target_from_source: Transform,
    /// Sum over the correspondences (target-frame points `q`) of `G^T G`, `G = [-[q]x | I]`: the
    /// cost of a small motion `[w, t]` of the target frame's points (Open3D's
    /// `get_information_matrix_from_point_clouds`).
    pub information: Matrix6<f64>,
    /// False for an odometry edge (always trusted).
    pub uncertain: bool,
}

/// The information matrix of correspondences given as target-frame points.
pub fn information(points: impl Iterator<Item = [f64; 3]>) -> Matrix6<f64> {
    let mut h = Matrix6::zeros();
    for q in points {
        // Rows of G: motion of q under [w, t] is w x q + t.
        let g = nalgebra::Matrix3x6::new(
            0.0, q[2], -q[1], 1.0, 0.0, 0.0, //
            -q[2], 0.0, q[0], 0.0, 1.0, 0.0, //
            q[1], -q[0], 0.0, 0.0, 0.0, 1.0,
        );
        h += g.transpose() * g;
    }
    h
}

/// The 6-vector `[w, t]` of a rigid transform near identity (rotation vector, translation).
fn log(t: &Transform) -> Vector6<f64> {
    let r: Matrix3<f64> = t.fixed_view::<3, 3>(0, 0).into_owned();
    let w = Rotation3::from_matrix(&r).scaled_axis();
    Vector6::new(w[0], w[1], w[2], t[(0, 3)], t[(1, 3)], t[(2, 3)])
}

fn exp(x: &Vector6<f64>) -> Transform {
    let r = Rotation3::new(Vector3::new(x[0], x[1], x[2]));
    from_parts(r.matrix(), [x[3], x[4], x[5]])
}

/// The residual of an edge: how far the nodes' poses move the edge's target-frame points
/// from where the measurement puts them, as `[w, t]`.
fn residual(edge: &Edge, poses: &[Transform]) -> Vector6<f64> {
    let predicted = rigid_inverse(&poses[edge.target]) * poses[edge.source];
    log(&(predicted * rigid_inverse(&edge.target_from_source)))
}

/// An edge's error `r^T Lambda r` (squared metres, summed over its correspondences).
pub fn edge_error(edge: &Edge, poses: &[Transform]) -> f64 {
    let r = residual(edge, poses);
    (r.transpose() * edge.information * r)[0]
}

/// The outcome of [`optimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct Optimized {
    /// `root_from_node`, node 0 fixed at its start.
    pub poses: Vec<Transform>,
    /// Per edge, its final line-process weight (1 for odometry, 0 when pruned).
    pub weights: Vec<f64>,
    pub iterations: usize,
}

/// Optimizes the poses (node 0 held fixed) over the edges. `mu` is the line process's scale
/// (Open3D: the squared correspondence distance times the edges' mean correspondence count).
pub fn optimize(start: &[Transform], edges: &[Edge], mu: f64) -> Optimized {
    let mut poses = start.to_vec();
    let mut weights: Vec<f64> = edges.iter().map(|_| 1.0).collect();
    let mut iterations = solve(&mut poses, edges, &mut weights, mu, 100);
    // Prune the closures the line process turned down, then solve once more without them.
    for (w, e) in weights.iter_mut().zip(edges) {
        if e.uncertain && *w < PRUNE_BELOW {
            *w = 0.0;
        }
    }
    iterations += solve(&mut poses, edges, &mut weights, mu, 100);
    Optimized {
        poses,
        weights,
        iterations,
    }
}

/// Levenberg-Marquardt with the line-process weights updated after every accepted step; a
/// weight set to 0 stays 0.
fn solve(
    poses: &mut [Transform],
    edges: &[Edge],
    weights: &mut [f64],
    mu: f64,
    max_iter: usize,
) -> usize {
    let n = poses.len();
    if n < 2 || edges.is_empty() {
        return 0;
    }
    let update_weights = |poses: &[Transform], weights: &mut [f64]| {
        for (w, e) in weights.iter_mut().zip(edges) {
            if e.uncertain && *w > 0.0 {
                let err = edge_error(e, poses);
                *w = (mu / (mu + err)).powi(2);
            }
        }
    };
    // Whitened cost (line-process penalty included, as in Choi et al.).
    let cost = |poses: &[Transform], weights: &[f64]| -> f64 {
        edges
            .iter()
            .zip(weights)
            .map(|(e, &w)| {
                if w == 0.0 {
                    0.0
                } else if e.uncertain {
                    w * edge_error(e, poses) + mu * (w.sqrt() - 1.0).powi(2)
                } else {
                    edge_error(e, poses)
                }
            })
            .sum()
    };
    update_weights(poses, weights);
    let dim = 6 * (n - 1);
    let mut lambda = 1e-4;
    let mut current = cost(poses, weights);
    let mut it = 0;
    while it < max_iter {
        it += 1;
        let mut h = DMatrix::<f64>::zeros(dim, dim);
        let mut g = DVector::<f64>::zeros(dim);
        for (e, &w) in edges.iter().zip(weights.iter()) {
            if w == 0.0 || e.source == e.target {
                continue;
            }
            let r = residual(e, poses);
            // Numerical Jacobians of r with respect to a left perturbation of each node.
            let mut jac = [
                (e.source, nalgebra::Matrix6::<f64>::zeros()),
                (e.target, Matrix6::zeros()),
            ];
            for (node, j) in jac.iter_mut() {
                if *node == 0 {
                    continue;
                }
                for k in 0..6 {
                    let mut d = Vector6::zeros();
                    d[k] = 1e-6;
                    let mut p = poses.to_vec();
                    p[*node] = exp(&d) * poses[*node];
                    let rp = residual(e, &p);
                    p[*node] = exp(&-d) * poses[*node];
                    let rm = residual(e, &p);
                    j.set_column(k, &((rp - rm) / 2e-6));
                }
            }
            let info = e.information * w;
            for (a, ja) in &jac {
                if *a == 0 {
                    continue;
                }
                let ia = 6 * (a - 1);
                let jt_info = ja.transpose() * info;
                let ga = jt_info * r;
                for k in 0..6 {
                    g[ia + k] += ga[k];
                }
                for (b, jb) in &jac {
                    if *b == 0 {
                        continue;
                    }
                    let ib = 6 * (b - 1);
                    let hab = jt_info * jb;
                    for r_ in 0..6 {
                        for c in 0..6 {
                            h[(ia + r_, ib + c)] += hab[(r_, c)];
                        }
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = h.clone();
            for k in 0..dim {
                a[(k, k)] += lambda * (h[(k, k)] + 1e-9);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let trial: Vec<Transform> = (0..n)
                .map(|k| {
                    if k == 0 {
                        poses[0]
                    } else {
                        exp(&step.fixed_rows::<6>(6 * (k - 1)).into_owned()) * poses[k]
                    }
                })
                .collect();
            let mut trial_w = weights.to_vec();
            update_weights(&trial, &mut trial_w);
            let c = cost(&trial, &trial_w);
            if c < current {
                poses.copy_from_slice(&trial);
                weights.copy_from_slice(&trial_w);
                let gain = current - c;
                current = c;
                lambda = (lambda / 10.0).max(1e-9);
                improved = gain > 1e-12 * current.max(1e-12) && step.amax() > 1e-9;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    it
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_registration::transform::{from_axis_angle, pose_error};

    fn ring(n: usize) -> Vec<Transform> {
        // Cameras on a circle of 0.5 m around an object, each turned to face it.
        (0..n)
            .map(|k| {
                let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                from_axis_angle(
                    [0.0, 1.0, 0.0],
                    a,
                    [0.5 * a.sin(), 0.0, 0.5 - 0.5 * a.cos()],
                )
            })
            .collect()
    }

    fn cloud_info() -> Matrix6<f64> {
        let pts = (0..200).map(|i| {
            let f = i as f64;
            [
                0.05 * (f * 0.37).sin(),
                0.05 * (f * 0.73).cos(),
                0.5 + 0.03 * (f * 0.11).sin(),
            ]
        });
        information(pts)
    }

    fn edge(truth: &[Transform], s: usize, t: usize, noise: Transform, uncertain: bool) -> Edge {
        Edge {
            source: s,
            target: t,
            target_from_source: noise * rigid_inverse(&truth[t]) * truth[s],
            information: cloud_info(),
            uncertain,
        }
    }

    #[test]
    fn loop_closures_remove_drift_and_a_wrong_closure_is_pruned() {
        let truth = ring(8);
        // About what pairwise ICP leaves per edge: a third of a degree and 1.5 mm.
        let drift = from_axis_angle([0.0, 1.0, 0.0], 0.006, [0.0015, 0.0, 0.0]);
        let mut edges: Vec<Edge> = (1..8)
            .map(|k| edge(&truth, k, k - 1, drift, false))
            .collect();
        // Closures two apart and around the ring, exact; one badly wrong (a flipped match).
        for k in 2..8 {
            edges.push(edge(&truth, k, k - 2, Transform::identity(), true));
        }
        edges.push(edge(&truth, 0, 7, Transform::identity(), true));
        let flip = from_axis_angle([0.0, 1.0, 0.0], std::f64::consts::PI, [0.0, 0.0, 0.0]);
        edges.push(edge(&truth, 4, 0, flip, true));
        // Starting poses chained from the odometry: drift grows along the ring.
        let mut start = vec![truth[0]];
        for k in 1..8 {
            let prev = start[k - 1];
            start.push(prev * edges[k - 1].target_from_source);
        }
        let before = pose_error(&start[7], &truth[7]);
        let mu = 0.01f64.powi(2) * 200.0;
        let out = optimize(&start, &edges, mu);
        let after = pose_error(&out.poses[7], &truth[7]);
        assert!(before.0 > 2.0 && before.1 > 0.008, "drift {before:?}");
        // Biased odometry against exact closures: least squares splits the difference.
        assert!(
            after.0 < before.0 / 1.5 && after.1 < before.1 / 1.5,
            "after {after:?} (before {before:?})"
        );
        assert_eq!(
            *out.weights.last().unwrap(),
            0.0,
            "the flipped closure is pruned"
        );
        assert!(out.weights[7..out.weights.len() - 1]
            .iter()
            .all(|&w| w > 0.5));
    }

    #[test]
    fn exact_edges_bring_a_drifted_start_to_the_truth() {
        let truth = ring(8);
        let mut edges: Vec<Edge> = (1..8)
            .map(|k| edge(&truth, k, k - 1, Transform::identity(), false))
            .collect();
        edges.push(edge(&truth, 0, 7, Transform::identity(), true));
        let wobble = from_axis_angle([0.3, 1.0, 0.2], 0.01, [0.002, -0.001, 0.001]);
        let start: Vec<Transform> = truth
            .iter()
            .enumerate()
            .map(|(k, t)| if k == 0 { *t } else { wobble * t })
            .collect();
        let out = optimize(&start, &edges, 0.01f64.powi(2) * 200.0);
        for (p, t) in out.poses.iter().zip(&truth) {
            let (r, d) = pose_error(p, t);
            assert!(r < 0.01 && d < 1e-4, "{r} deg {d} m");
        }
        assert!(out.weights[7] > 0.99, "{:?}", out.weights);
    }

    #[test]
    fn exact_edges_keep_the_truth() {
        let truth = ring(5);
        let edges: Vec<Edge> = (1..5)
            .map(|k| edge(&truth, k, k - 1, Transform::identity(), false))
            .collect();
        let out = optimize(&truth, &edges, 1.0);
        for (p, t) in out.poses.iter().zip(&truth) {
            let (r, d) = pose_error(p, t);
            assert!(r < 1e-6 && d < 1e-9, "{r} {d}");
        }
    }
}
