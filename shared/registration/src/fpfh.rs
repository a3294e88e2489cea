//! Fast Point Feature Histograms (Rusu, Blodow, Beetz 2009), 33 bins (3 x 11), with Open3D's
//! conventions so results match `compute_fpfh_feature`: the pair feature of Open3D's
//! ComputePairFeatures, SPFH bins of 100 / (neighbours - 1) each, and the neighbour weight
//! 1 / squared distance (Open3D weights by the squared distance, not the distance).
//!
//! Features can be computed for a keypoint subset while the neighbourhoods come from the full
//! (support) cloud, as the paper does (keypoints from 1 cm uniform sampling, radius 5 cm).

use std::f64::consts::PI;

use posepipe_cloud::cloud::is_finite;
use posepipe_cloud::Descriptors;
use rayon::prelude::*;

use crate::neighbors::{Locality, Neighborhoods, Search};

/// Histogram length.
pub const FPFH_DIM: usize = 33;

/// FPFH settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FpfhParams {
    /// Neighbourhood rule. Default: the 100 nearest within 5 cm (the paper's radius).
    pub search: Search,
}

impl Default for FpfhParams {
    fn default() -> Self {
        FpfhParams {
            search: Search::Hybrid {
                radius_m: 0.05,
                max_nn: 100,
            },
        }
    }
}

#[inline]
fn v3(p: &[f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}
#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The Darboux-frame pair feature before the arc tangent: `[w·n2, u·n2, v·n2, n1·d/|d|]`
/// (alpha is atan2 of the first two; Open3D's order is [alpha, v·n2, n1·d/|d|]), with `w`
/// and `v` scaled by the same positive factor; `None` for coincident points or parallel d
/// and n (Open3D's zero feature).
#[inline]
fn pair_terms(p1: [f64; 3], n1: [f64; 3], p2: [f64; 3], n2: [f64; 3]) -> Option<[f64; 4]> {
    let d = sub(p2, p1);
    let len2 = dot(d, d);
    if len2 == 0.0 {
        return None;
    }
    let len = len2.sqrt();
    // Open3D compares acos(|n1·d|/|d|) > acos(|n2·d|/|d|): acos decreases and |d| is common,
    // so compare the dot products directly.
    let (dn1, dn2) = (dot(n1, d), dot(n2, d));
    let (a, b, d, f2) = if dn1.abs() < dn2.abs() {
        (n2, n1, d.map(|x| -x), -dn2 / len)
    } else {
        (n1, n2, d, dn1 / len)
    };
    let v = cross(d, a);
    let vn2 = dot(v, v);
    if vn2 == 0.0 {
        return None;
    }
    // v and w = a x v stay unnormalized; one reciprocal scales both projections (the values
    // differ from normalizing first only by rounding).
    let inv_vn = 1.0 / vn2.sqrt();
    let w = cross(a, v);
    Some([dot(w, b) * inv_vn, dot(a, b), dot(v, b) * inv_vn, f2])
}

/// The pair feature `[alpha, v·n2, n1·d/|d|]`, zero where [`pair_terms`] is `None`.
#[cfg(test)]
fn pair_feature(p1: [f64; 3], n1: [f64; 3], p2: [f64; 3], n2: [f64; 3]) -> [f64; 3] {
    match pair_terms(p1, n1, p2, n2) {
        Some([y, x, phi, theta]) => [y.atan2(x), phi, theta],
        None => [0.0; 3],
    }
}

#[inline]
fn bin(x: f64) -> usize {
    // Truncation is floor for x >= 0; NaN maps to 0 as before.
    (x.max(0.0) as usize).min(10)
}

/// A value increasing with `atan2(y, x)` over (-pi, pi], without the arc tangent: in [0, 2]
/// for y >= 0 and in (-2, 0) below.
#[inline]
fn pseudo_angle(y: f64, x: f64) -> f64 {
    let p = 1.0 - x / (x.abs() + y.abs());
    if y >= 0.0 {
        p
    } else {
        -p
    }
}

/// Pseudo-angles of the 10 inner edges of the 11 alpha bins, `-pi + 2 pi k / 11`.
fn alpha_edges() -> &'static [f64; 10] {
    static EDGES: std::sync::OnceLock<[f64; 10]> = std::sync::OnceLock::new();
    EDGES.get_or_init(|| {
        std::array::from_fn(|i| {
            let a = -PI + 2.0 * PI * (i + 1) as f64 / 11.0;
            pseudo_angle(a.sin(), a.cos())
        })
    })
}

/// The alpha bin of `atan2(y, x)` (as `bin(11 (alpha + pi) / 2 pi)`) by comparing
/// pseudo-angles with the bin edges: the same bin except within rounding of an edge. The
/// origin keeps atan2 for its signed-zero cases.
#[inline]
fn alpha_bin(y: f64, x: f64, edges: &[f64; 10]) -> usize {
    if x == 0.0 && y == 0.0 {
        return bin(11.0 * (y.atan2(x) + PI) / (2.0 * PI));
    }
    let p = pseudo_angle(y, x);
    edges.iter().map(|e| (p >= *e) as usize).sum()
}

/// SPFH of point `i` given its neighbour list (entry 0 is the point itself, the nearest; the
/// rest in any order).
fn spfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    i: usize,
    nb: &[u32],
    out: &mut [f64; FPFH_DIM],
) {
    *out = [0.0; FPFH_DIM];
    if nb.len() <= 1 {
        return;
    }
    let incr = 100.0 / (nb.len() - 1) as f64;
    let (p, n) = (v3(&points[i]), v3(&normals[i]));
    let edges = alpha_edges();
    // The bins of Open3D's zero feature [0, 0, 0], binned as any feature.
    let zero_bins = (
        bin(11.0 * PI / (2.0 * PI)),
        bin(11.0 * 0.5),
        bin(11.0 * 0.5),
    );
    for &j in &nb[1..] {
        let j = j as usize;
        let (a, b, c) = match pair_terms(p, n, v3(&points[j]), v3(&normals[j])) {
            Some([y, x, phi, theta]) => (
                alpha_bin(y, x, edges),
                bin(11.0 * (phi + 1.0) * 0.5),
                bin(11.0 * (theta + 1.0) * 0.5),
            ),
            None => zero_bins,
        };
        out[a] += incr;
        out[11 + b] += incr;
        out[22 + c] += incr;
    }
}

/// FPFH rows for `queries` (indices into `points`; `None` = every point), with neighbourhoods
/// from `index`, which must index `points` (the support cloud, with its `normals`).
/// Rows of non-finite points, and of points without neighbours, are zero.
pub fn compute_fpfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    index: &impl Neighborhoods,
    queries: Option<&[usize]>,
    params: &FpfhParams,
) -> Descriptors {
    let n = points.len();
    let all: Vec<usize>;
    let queries = match queries {
        Some(q) => q,
        None => {
            all = (0..n).collect();
            &all
        }
    };
    // Neighbour lists of the queries, kept for the final pass.
    let lists: Vec<Vec<u32>> = queries
        .par_iter()
        .map_init(
            || (Vec::new(), Locality::default()),
            |(nb, locality), &q| {
                if !is_finite(&points[q]) {
                    return Vec::new();
                }
                index.neighbors_nearest_first(&points[q], params.search, locality, nb);
                let mut ids: Vec<u32> = nb.iter().map(|x| x.index).collect();
                // The weighted sum runs in list order: index order keeps its rounding
                // independent of the earlier queries (and so of threads). SPFH bins are
                // counts, whatever the order.
                if ids.len() > 1 && index.order_depends_on_history() {
                    ids[1..].sort_unstable();
                }
                ids
            },
        )
        .collect();
    // Which support points need an SPFH: the queries and all their neighbours.
    let mut query_pos = vec![u32::MAX; n];
    for (k, &q) in queries.iter().enumerate() {
        query_pos[q] = k as u32;
    }
    let mut needed = vec![false; n];
    for (l, &q) in lists.iter().zip(queries) {
        needed[q] = !l.is_empty();
        for &i in l {
            needed[i as usize] = true;
        }
    }
    let needed_ids: Vec<usize> = (0..n).filter(|&i| needed[i]).collect();
    // Dense slot per needed point so the SPFH table holds only what is used.
    let mut slot = vec![u32::MAX; n];
    for (s, &i) in needed_ids.iter().enumerate() {
        slot[i] = s as u32;
    }
    let spfh_table: Vec<[f64; FPFH_DIM]> = needed_ids
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new(), Locality::default()),
            |(found, ids, locality): &mut (Vec<_>, Vec<u32>, Locality), &i| {
                let list: &[u32] = match query_pos[i] {
                    u32::MAX => {
                        index.neighbors_nearest_first(&points[i], params.search, locality, found);
                        ids.clear();
                        ids.extend(found.iter().map(|x| x.index));
                        ids
                    }
                    k => &lists[k as usize],
                };
                let mut h = [0.0; FPFH_DIM];
                spfh(points, normals, i, list, &mut h);
                h
            },
        )
        .collect();
    let rows: Vec<[f32; FPFH_DIM]> = queries
        .par_iter()
        .zip(&lists)
        .map(|(&q, nb)| {
            let mut out = [0f32; FPFH_DIM];
            if nb.len() <= 1 {
                return out;
            }
            let mut acc = [0.0f64; FPFH_DIM];
            let mut sum = [0.0f64; 3];
            let pq = v3(&points[q]);
            for &j in &nb[1..] {
                let j = j as usize;
                let d = sub(v3(&points[j]), pq);
                let dist2 = dot(d, d);
                if dist2 == 0.0 {
                    continue;
                }
                let h = &spfh_table[slot[j] as usize];
                // One division per neighbour instead of 33 (values differ from Open3D's
                // per-bin division by at most an ulp).
                let w = 1.0 / dist2;
                for k in 0..FPFH_DIM {
                    acc[k] += h[k] * w;
                }
            }
            for k in 0..FPFH_DIM {
                sum[k / 11] += acc[k];
            }
            let own = &spfh_table[slot[q] as usize];
            for k in 0..FPFH_DIM {
                let s = if sum[k / 11] != 0.0 {
                    100.0 / sum[k / 11]
                } else {
                    0.0
                };
                out[k] = (acc[k] * s + own[k]) as f32;
            }
            out
        })
        .collect();
    Descriptors {
        name: "fpfh".into(),
        dim: FPFH_DIM,
        values: rows.into_iter().flatten().collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neighbors::NeighborIndex;

    #[test]
    fn pair_feature_of_a_known_configuration() {
        // Two points along x with normals along z and y: alpha = atan2(w·n2, u·n2).
        let f = pair_feature([0.0; 3], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        // d = x, u = n1 = z, v = d x u = x x z = -y, w = u x v = z x -y = x.
        assert!((f[1] + 1.0).abs() < 1e-12); // v·n2 = -1
        assert!(f[2].abs() < 1e-12); // n1·d = 0
        assert!((f[0] - 0.0f64.atan2(0.0)).abs() < 1e-12);
        assert_eq!(
            pair_feature([0.0; 3], [0.0, 0.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0]),
            [0.0; 3]
        );
    }

    #[test]
    fn alpha_bins_without_atan2_match_atan2() {
        let edges = alpha_edges();
        let mut state = 7u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..200_000 {
            let (y, x) = (rnd(), rnd());
            assert_eq!(
                alpha_bin(y, x, edges),
                bin(11.0 * (y.atan2(x) + PI) / (2.0 * PI)),
                "{y} {x}"
            );
        }
        // Axes, the bin edges themselves nudged either side, and the signed-zero origin.
        for k in 0..=11 {
            let a = -PI + 2.0 * PI * k as f64 / 11.0;
            for da in [-1e-9, 1e-9] {
                let (y, x) = ((a + da).sin(), (a + da).cos());
                assert_eq!(
                    alpha_bin(y, x, edges),
                    bin(11.0 * (y.atan2(x) + PI) / (2.0 * PI))
                );
            }
        }
        for (y, x) in [
            (0.0, 1.0),
            (0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (0.0, 0.0),
            (-0.0, -0.0),
            (0.0, -0.0),
        ] {
            assert_eq!(
                alpha_bin(y, x, edges),
                bin(11.0 * (f64::atan2(y, x) + PI) / (2.0 * PI)),
                "{y} {x}"
            );
        }
    }

    #[test]
    fn each_histogram_sums_to_two_hundred() {
        let pts: Vec<[f32; 3]> = (0..900)
            .map(|i| {
                let (x, y) = ((i % 30) as f32 * 0.003, (i / 30) as f32 * 0.003);
                [x, y, 1.0 + 0.5 * (x * x + y * y)]
            })
            .collect();
        let idx = NeighborIndex::new(&pts);
        let nrm = crate::normals::estimate_normals(&pts, &idx, &pts, &Default::default()).normals;
        let d = compute_fpfh(
            &pts,
            &nrm,
            &idx,
            Some(&[0, 450, 899]),
            &FpfhParams::default(),
        );
        assert_eq!(d.rows(), 3);
        let full = compute_fpfh(&pts, &nrm, &idx, None, &FpfhParams::default());
        for (r, q) in [0usize, 450, 899].iter().enumerate() {
            for part in d.row(r).chunks(11) {
                assert!((part.iter().sum::<f32>() - 200.0).abs() < 1e-3);
            }
            assert_eq!(d.row(r), full.row(*q));
        }
    }
}
