//! Correspondences in feature (FPFH) space: exact nearest neighbour each way, optional mutual
//! filter. At 33 dimensions a k-d tree prunes little, so the search is an exact brute force over
//! `|a|² + |b|² - 2 a·b` in one pass that yields both directions, 8 reference rows per vector
//! operation (AVX2 where the CPU has it), parallel over blocks of query rows.
//! `examples/bench_matching.rs` measures it against a kiddo k-d tree over the same FPFH rows
//! (faster at these sizes: scripts/BENCHMARKS.md), and this pass also yields the reverse
//! direction the mutual filter needs, which a tree would query separately.
//! Ties go to the lowest index, so results do not depend on threads.

use posepipe_cloud::Descriptors;
use rayon::prelude::*;

/// A source-target index pair.
pub type Pair = [u32; 2];

/// Reference rows in blocks of 8, transposed (`data[(block * dim + k) * 8 + lane]`, zero padded),
/// so one query value times 8 contiguous reference values is one vector operation and 8 dot
/// products build up in 8 lanes with no horizontal sums; with squared row norms.
struct Blocked {
    dim: usize,
    rows: usize,
    data: Vec<f32>,
    norms: Vec<f32>,
}

impl Blocked {
    fn new(d: &Descriptors) -> Self {
        let (dim, rows) = (d.dim, d.rows());
        let mut data = vec![0f32; rows.div_ceil(8) * dim * 8];
        for (j, row) in d.values.chunks_exact(dim).enumerate() {
            let (b, lane) = (j / 8, j % 8);
            for (k, v) in row.iter().enumerate() {
                data[(b * dim + k) * 8 + lane] = *v;
            }
        }
        let norms = d
            .values
            .chunks_exact(dim)
            .map(|r| r.iter().map(|v| v * v).sum())
            .collect();
        Blocked {
            dim,
            rows,
            data,
            norms,
        }
    }

    /// Dot products of `q` with the 8 rows of block `b`.
    #[inline(always)]
    fn dots(&self, q: &[f32], b: usize) -> [f32; 8] {
        let mut acc = [0f32; 8];
        let block = &self.data[b * self.dim * 8..(b + 1) * self.dim * 8];
        for (qk, lanes) in q.iter().zip(block.chunks_exact(8)) {
            for l in 0..8 {
                acc[l] += qk * lanes[l];
            }
        }
        acc
    }
}

/// Query rows per parallel task.
const BLOCK: usize = 64;

/// Per block: nearest reference of each query row, and each reference row's (distance, query).
type BlockResult = (Vec<u32>, Vec<(f32, u32)>);

/// Nearest reference row of each query row in `rows`, and each reference row's nearest among them.
fn block(q: &Descriptors, r: &Blocked, rows: &[usize]) -> BlockResult {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports the feature the function is compiled for (checked above).
        return unsafe { block_avx2(q, r, rows) };
    }
    block_body(q, r, rows)
}

/// The same loop compiled for AVX2 (8-wide lanes): the same operations in the same order, so
/// the same results as the portable build.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_avx2(q: &Descriptors, r: &Blocked, rows: &[usize]) -> BlockResult {
    block_body(q, r, rows)
}

#[inline(always)]
fn block_body(q: &Descriptors, r: &Blocked, rows: &[usize]) -> BlockResult {
    let mut col = vec![(f32::INFINITY, u32::MAX); r.rows];
    let row_best = rows
        .iter()
        .map(|&i| {
            let qi = q.row(i);
            let qn: f32 = qi.iter().map(|v| v * v).sum();
            let mut best = (f32::INFINITY, 0u32);
            for b in 0..r.rows.div_ceil(8) {
                let dots = r.dots(qi, b);
                for (l, dot) in dots.iter().enumerate() {
                    let j = b * 8 + l;
                    if j >= r.rows {
                        break;
                    }
                    let d = qn + r.norms[j] - 2.0 * dot;
                    if d < best.0 {
                        best = (d, j as u32);
                    }
                    if d < col[j].0 {
                        col[j] = (d, i as u32);
                    }
                }
            }
            best.1
        })
        .collect();
    (row_best, col)
}

/// One pass over the distance matrix: for each query row its nearest reference row, and for
/// each reference row its nearest query row. Ties go to the lowest index.
fn nearest_both_ways(query: &Descriptors, reference: &Descriptors) -> (Vec<u32>, Vec<u32>) {
    if reference.rows() == 0 || query.rows() == 0 || reference.dim != query.dim || query.dim == 0 {
        return (Vec::new(), Vec::new());
    }
    let r = Blocked::new(reference);
    let blocks: Vec<BlockResult> = (0..query.rows())
        .collect::<Vec<_>>()
        .par_chunks(BLOCK)
        .map(|rows| block(query, &r, rows))
        .collect();
    let mut q2r = Vec::with_capacity(query.rows());
    let mut r2q = vec![(f32::INFINITY, 0u32); r.rows];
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
