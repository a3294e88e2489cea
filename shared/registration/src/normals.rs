//! Normals by PCA of each point's neighbourhood (Open3D's EstimateNormals), oriented towards a
//! viewpoint (Open3D's orient_normals_towards_camera_location), with curvature
//! λ_min / (λ0 + λ1 + λ2).

use nalgebra::{Matrix3, SymmetricEigen};
use posepipe_cloud::cloud::is_finite;
use rayon::prelude::*;

use crate::neighbors::{Locality, Neighborhoods, Search};

/// Normal estimation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalParams {
    /// Neighbourhood rule. Default: the 30 nearest within 2 cm (the parity fixtures' setting).
    pub search: Search,
    /// Normals are flipped to face this point (camera frame: the sensor origin).
    pub viewpoint: [f32; 3],
}

impl Default for NormalParams {
    fn default() -> Self {
        NormalParams {
            search: Search::Hybrid {
                radius_m: 0.02,
                max_nn: 30,
            },
            viewpoint: [0.0; 3],
        }
    }
}

/// Normals and curvature, one per input point.
#[derive(Debug, Clone, PartialEq)]
pub struct Normals {
    pub normals: Vec<[f32; 3]>,
    pub curvature: Vec<f32>,
}

/// Estimates a normal for every point of `points` from neighbours in `index` (built over the
/// same or another cloud). Points with fewer than 3 neighbours get the unit vector towards the
/// viewpoint and curvature 0, as Open3D does; non-finite points get NaN.
pub fn estimate_normals(
    points: &[[f32; 3]],
    index: &impl Neighborhoods,
    support: &[[f32; 3]],
    params: &NormalParams,
) -> Normals {
    let (normals, curvature) = points
        .par_iter()
        .map_init(
            || (Vec::new(), Locality::default()),
            |(nb, locality), p| {
                if !is_finite(p) {
                    return ([f32::NAN; 3], f32::NAN);
                }
                // The covariance needs the set, not the distance order; index order keeps
                // its rounding independent of the earlier queries (and so of threads).
                index.neighbors_nearest_first(p, params.search, locality, nb);
                if index.order_depends_on_history() {
                    nb.sort_unstable_by_key(|n| n.index);
                }
                let (n, curv) = if nb.len() >= 3 {
                    let cov = covariance(nb.iter().map(|n| &support[n.index as usize]));
                    smallest_eigen(&cov)
                } else {
                    ([0.0; 3], 0.0)
                };
                (orient(n, p, &params.viewpoint), curv as f32)
            },
        )
        .unzip();
    Normals { normals, curvature }
}

/// Covariance of a point set, in double precision, centred in two passes.
pub(crate) fn covariance<'a>(pts: impl Iterator<Item = &'a [f32; 3]> + Clone) -> Matrix3<f64> {
    let mut mean = [0.0f64; 3];
    let mut n = 0usize;
    for p in pts.clone() {
        for k in 0..3 {
            mean[k] += p[k] as f64;
        }
        n += 1;
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mut c = [0.0f64; 6];
    for p in pts {
        let d = [
            p[0] as f64 - mean[0],
            p[1] as f64 - mean[1],
            p[2] as f64 - mean[2],
        ];
        c[0] += d[0] * d[0];
        c[1] += d[0] * d[1];
        c[2] += d[0] * d[2];
        c[3] += d[1] * d[1];
        c[4] += d[1] * d[2];
        c[5] += d[2] * d[2];
    }
    let s = 1.0 / n as f64;
    Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]) * s
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix, and the curvature.
/// Closed form (trigonometric eigenvalues, eigenvector from the best cross product of two rows of
/// A - λI); falls back to an iterative solver when the smallest eigenvalue is not isolated.
pub fn smallest_eigen(a: &Matrix3<f64>) -> ([f32; 3], f64) {
    let scale = a.abs().max();
    if scale == 0.0 || !scale.is_finite() {
        return ([0.0; 3], 0.0);
    }
    let m = a / scale;
    let p1 = m[(0, 1)].powi(2) + m[(0, 2)].powi(2) + m[(1, 2)].powi(2);
    let q = m.trace() / 3.0;
    let (l_min, sum) = if p1 == 0.0 {
        let d = [m[(0, 0)], m[(1, 1)], m[(2, 2)]];
        let k = (0..3).min_by(|&i, &j| d[i].total_cmp(&d[j])).unwrap();
        let mut n = [0.0f32; 3];
        n[k] = 1.0;
        let s = d[0] + d[1] + d[2];
        return (n, if s > 0.0 { d[k] / s } else { 0.0 });
    } else {
        let p2 =
            (m[(0, 0)] - q).powi(2) + (m[(1, 1)] - q).powi(2) + (m[(2, 2)] - q).powi(2) + 2.0 * p1;
        let p = (p2 / 6.0).sqrt();
        let b = (m - Matrix3::identity() * q) / p;
        let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
        (l_min, 3.0 * q)
    };
    let curvature = if sum > 0.0 {
        (l_min / sum).max(0.0)
    } else {
        0.0
    };
    let s = m - Matrix3::identity() * l_min;
    let (r0, r1, r2) = (
        s.row(0).transpose(),
        s.row(1).transpose(),
        s.row(2).transpose(),
    );
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = cands
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))
        .unwrap();
    let len2 = best.norm_squared();
    // Rows of A - λI are O(1) after scaling: a tiny cross product means λ_min is (nearly)
    // repeated and the cross product direction is unreliable.
    if len2 > 1e-18 {
        let v = best / len2.sqrt();
        return ([v[0] as f32, v[1] as f32, v[2] as f32], curvature);
    }
    let e = SymmetricEigen::new(m);
    let k = e.eigenvalues.imin();
    let v = e.eigenvectors.column(k);
    ([v[0] as f32, v[1] as f32, v[2] as f32], curvature)
}

/// Flips `n` to face `viewpoint` from `p`; a zero normal becomes the unit vector towards it.
pub(crate) fn orient(n: [f32; 3], p: &[f32; 3], viewpoint: &[f32; 3]) -> [f32; 3] {
    let to_view = [
        viewpoint[0] - p[0],
        viewpoint[1] - p[1],
        viewpoint[2] - p[2],
    ];
    let dot = n[0] * to_view[0] + n[1] * to_view[1] + n[2] * to_view[2];
    if n == [0.0; 3] {
        let l = (to_view[0].powi(2) + to_view[1].powi(2) + to_view[2].powi(2)).sqrt();
        return if l > 0.0 {
            to_view.map(|v| v / l)
        } else {
            [0.0, 0.0, 1.0]
        };
    }
    if dot < 0.0 {
        n.map(|v| -v)
    } else {
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neighbors::NeighborIndex;

    #[test]
    fn closed_form_matches_iterative_solver() {
        let mut s = 7u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            (s >> 33) as f64 / (1u64 << 31) as f64 - 0.5
        };
        for _ in 0..500 {
            let b = Matrix3::from_fn(|_, _| rnd());
            let a =
                b * b.transpose() + Matrix3::from_diagonal(&nalgebra::Vector3::new(0.0, 0.0, 1e-4));
            let (n, _) = smallest_eigen(&a);
            let e = SymmetricEigen::new(a);
            let v = e.eigenvectors.column(e.eigenvalues.imin());
            let dot = (n[0] as f64 * v[0] + n[1] as f64 * v[1] + n[2] as f64 * v[2]).abs();
            assert!(dot > 1.0 - 1e-6, "{dot}");
        }
    }

    #[test]
    fn plane_normals_face_the_viewpoint() {
        let pts: Vec<[f32; 3]> = (0..400)
            .map(|i| [(i % 20) as f32 * 0.002, (i / 20) as f32 * 0.002, 1.0])
            .collect();
        let idx = NeighborIndex::new(&pts);
        let n = estimate_normals(&pts, &idx, &pts, &NormalParams::default());
        for (v, c) in n.normals.iter().zip(&n.curvature) {
            assert!((v[2] + 1.0).abs() < 1e-5, "{v:?}");
            assert!(c.abs() < 1e-6);
        }
    }
}
