//! Correspondences in feature (FPFH) space: exact nearest neighbour each way, optional mutual
//! filter. At 33 dimensions a k-d tree prunes little, so the search is an exact brute force over
//! `|a|² + |b|² - 2 a·b` in one pass that yields both directions, on 4-wide lanes, parallel over
//! blocks of query rows. `examples/bench_matching.rs` measured it against a kiddo k-d tree over
//! the same FPFH rows: one-way on the paper's crop sizes (634 x 1248 rows) 7 ms brute force vs
//! 6 ms for the tree, on the whole scene (634 x 23358) 164 vs 100 ms; the mutual filter needs
//! both directions, which this pass yields at once while a tree needs a second build and
//! query set, so brute force is the pick. Ties go to the lowest index, so results do not depend on threads.

use posepipe_cloud::Descriptors;
use rayon::prelude::*;

/// A source-target index pair.
pub type Pair = [u32; 2];

/// Rows copied to a stride that is a multiple of 4, zero padded, so the dot-product loop runs on
/// 4-wide vector lanes; with their squared norms.
struct Padded {
    stride: usize,
    data: Vec<f32>,
    norms: Vec<f32>,
}

impl Padded {
    fn new(d: &Descriptors) -> Self {
        let stride = d.dim.div_ceil(4) * 4;
        let mut data = vec![0f32; d.rows() * stride];
        for (dst, src) in data
            .chunks_exact_mut(stride)
            .zip(d.values.chunks_exact(d.dim))
        {
            dst[..d.dim].copy_from_slice(src);
        }
        let norms = data
            .chunks_exact(stride)
            .map(|r| r.iter().map(|v| v * v).sum())
            .collect();
        Padded {
            stride,
            data,
            norms,
        }
    }

    fn rows(&self) -> usize {
        self.norms.len()
    }

    #[inline]
    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.stride..(i + 1) * self.stride]
    }
}

#[inline]
fn dot4(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 4];
    for (x, y) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Query rows per parallel task.
const BLOCK: usize = 64;

/// One pass over the distance matrix: for each query row its nearest reference row, and for
/// each reference row its nearest query row. Ties go to the lowest index.
fn nearest_both_ways(query: &Descriptors, reference: &Descriptors) -> (Vec<u32>, Vec<u32>) {
    if reference.rows() == 0 || query.rows() == 0 || reference.dim != query.dim || query.dim == 0 {
        return (Vec::new(), Vec::new());
    }
    let (q, r) = (Padded::new(query), Padded::new(reference));
    let blocks: Vec<(Vec<u32>, Vec<(f32, u32)>)> = (0..q.rows())
        .collect::<Vec<_>>()
        .par_chunks(BLOCK)
        .map(|rows| {
            let mut col = vec![(f32::INFINITY, u32::MAX); r.rows()];
            let row_best = rows
                .iter()
                .map(|&i| {
                    let qi = q.row(i);
                    let mut best = (f32::INFINITY, 0u32);
                    for (j, c) in col.iter_mut().enumerate() {
                        let d = q.norms[i] + r.norms[j] - 2.0 * dot4(qi, r.row(j));
                        if d < best.0 {
                            best = (d, j as u32);
                        }
                        if d < c.0 {
                            *c = (d, i as u32);
                        }
                    }
                    best.1
                })
                .collect();
            (row_best, col)
        })
        .collect();
    let mut q2r = Vec::with_capacity(q.rows());
    let mut r2q = vec![(f32::INFINITY, 0u32); r.rows()];
    for (rows, col) in blocks {
        q2r.extend(rows);
        for (acc, c) in r2q.iter_mut().zip(col) {
            if c.0 < acc.0 {
                *acc = c;
            }
        }
    }
    (q2r, r2q.into_iter().map(|c| c.1).collect())
}

/// For every row of `query`, the index of the nearest row of `reference` (squared Euclidean).
/// Returns an empty vector when either is empty or the dimensions differ.
pub fn nearest_rows(query: &Descriptors, reference: &Descriptors) -> Vec<u32> {
    nearest_both_ways(query, reference).0
}

/// Source->target correspondences: each source row with its nearest target row; with `mutual`,
/// only pairs that are also each other's nearest the other way.
pub fn match_features(source: &Descriptors, target: &Descriptors, mutual: bool) -> Vec<Pair> {
    let (s2t, t2s) = nearest_both_ways(source, target);
    s2t.iter()
        .enumerate()
        .filter(|(i, &j)| !mutual || t2s[j as usize] == *i as u32)
        .map(|(i, &j)| [i as u32, j])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn desc(rows: &[[f32; 2]]) -> Descriptors {
        Descriptors {
            name: "t".into(),
            dim: 2,
            values: rows.iter().flatten().copied().collect(),
        }
    }

    #[test]
    fn nearest_and_mutual() {
        let s = desc(&[[0.0, 0.0], [10.0, 0.0], [5.1, 0.0]]);
        let t = desc(&[[0.1, 0.0], [9.0, 0.0], [5.0, 0.0]]);
        assert_eq!(nearest_rows(&s, &t), vec![0, 1, 2]);
        assert_eq!(match_features(&s, &t, true), vec![[0, 0], [1, 1], [2, 2]]);
        let t2 = desc(&[[0.1, 0.0], [5.0, 0.0]]);
        // Source 1 (10,0) picks target 1 (5,0), whose nearest source is 2 (5.1,0): not mutual.
        assert_eq!(match_features(&s, &t2, true), vec![[0, 0], [2, 1]]);
        assert_eq!(match_features(&s, &t2, false).len(), 3);
        assert!(nearest_rows(&s, &desc(&[])).is_empty());
    }
}
