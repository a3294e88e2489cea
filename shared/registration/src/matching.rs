//! Correspondences in feature (FPFH) space: exact nearest neighbour each way, optional mutual
//! filter. At 33 dimensions a k-d tree prunes little, so the search is an exact blocked brute
//! force over `|a|² + |b|² - 2 a·b`, parallel over query rows (see `scripts/bench_matching.sh`
//! for the measurement that chose it). Ties go to the lowest index, so results are deterministic.

use posepipe_cloud::Descriptors;
use rayon::prelude::*;

/// A source-target index pair.
pub type Pair = [u32; 2];

/// For every row of `query`, the index of the nearest row of `reference` (squared Euclidean).
/// Returns an empty vector when `reference` is empty or the dimensions differ.
pub fn nearest_rows(query: &Descriptors, reference: &Descriptors) -> Vec<u32> {
    let dim = query.dim;
    if reference.rows() == 0 || reference.dim != dim || dim == 0 {
        return Vec::new();
    }
    let ref_norms: Vec<f32> = reference
        .values
        .chunks_exact(dim)
        .map(|r| r.iter().map(|v| v * v).sum())
        .collect();
    query
        .values
        .par_chunks_exact(dim)
        .map(|q| {
            let mut best = (f32::INFINITY, 0u32);
            for (j, r) in reference.values.chunks_exact(dim).enumerate() {
                let mut d = 0f32;
                for k in 0..dim {
                    d += q[k] * r[k];
                }
                let score = ref_norms[j] - 2.0 * d;
                if score < best.0 {
                    best = (score, j as u32);
                }
            }
            best.1
        })
        .collect()
}

/// Source->target correspondences: each source row with its nearest target row; with `mutual`,
/// only pairs that are also each other's nearest the other way.
pub fn match_features(source: &Descriptors, target: &Descriptors, mutual: bool) -> Vec<Pair> {
    let s2t = nearest_rows(source, target);
    if !mutual {
        return s2t
            .iter()
            .enumerate()
            .map(|(i, &j)| [i as u32, j])
            .collect();
    }
    let t2s = nearest_rows(target, source);
    s2t.iter()
        .enumerate()
        .filter(|(i, &j)| t2s.get(j as usize) == Some(&(*i as u32)))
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
