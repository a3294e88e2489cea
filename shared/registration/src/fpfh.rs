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

use crate::neighbors::{Neighborhoods, Search};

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

/// The Darboux-frame pair feature (alpha as atan2 angle, phi, theta... in Open3D's order:
/// [atan2(w·n2, u·n2), v·n2, n1·d/|d|]); zero for coincident points or parallel d and n.
#[inline]
fn pair_feature(p1: [f64; 3], n1: [f64; 3], p2: [f64; 3], n2: [f64; 3]) -> [f64; 3] {
    let d = sub(p2, p1);
    let len2 = dot(d, d);
    if len2 == 0.0 {
        return [0.0; 3];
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
        return [0.0; 3];
    }
    // v and w = a x v stay unnormalized; one reciprocal scales both projections (the values
    // differ from normalizing first only by rounding).
    let inv_vn = 1.0 / vn2.sqrt();
    let w = cross(a, v);
    [
        (dot(w, b) * inv_vn).atan2(dot(a, b)),
        dot(v, b) * inv_vn,
        f2,
    ]
}

#[inline]
fn bin(x: f64) -> usize {
    (x.floor().max(0.0) as usize).min(10)
}

/// SPFH of point `i` given its neighbour list (nearest first; entry 0 is the point itself).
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
    for &j in &nb[1..] {
        let j = j as usize;
        let f = pair_feature(p, n, v3(&points[j]), v3(&normals[j]));
        out[bin(11.0 * (f[0] + PI) / (2.0 * PI))] += incr;
        out[11 + bin(11.0 * (f[1] + 1.0) * 0.5)] += incr;
        out[22 + bin(11.0 * (f[2] + 1.0) * 0.5)] += incr;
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
        .map_init(Vec::new, |nb, &q| {
            if !is_finite(&points[q]) {
                return Vec::new();
            }
            index.neighbors(&points[q], params.search, nb);
            nb.iter().map(|x| x.index).collect()
        })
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
            || (Vec::new(), Vec::new()),
            |(found, ids): &mut (Vec<_>, Vec<u32>), &i| {
                let list: &[u32] = match query_pos[i] {
                    u32::MAX => {
                        index.neighbors(&points[i], params.search, found);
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
