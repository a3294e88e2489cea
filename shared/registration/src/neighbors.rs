//! Neighbour search over a point set, on kiddo's immutable k-d tree, with Open3D's three
//! search rules: k nearest, all within a radius, and the k nearest within a radius (hybrid).
//! Radii are exclusive (`distance < r`) as in Open3D (nanoflann). Results are sorted by
//! distance; the order of exactly equidistant points is the tree's and may differ from Open3D's.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use posepipe_cloud::cloud::is_finite;

/// A neighbourhood rule (Open3D's KDTreeSearchParamKNN / Radius / Hybrid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Search {
    /// The `k` nearest points.
    Knn(usize),
    /// Every point closer than `radius_m`.
    Radius(f32),
    /// The `max_nn` nearest points closer than `radius_m`.
    Hybrid { radius_m: f32, max_nn: usize },
}

/// One neighbour: its index in the indexed point slice and its squared distance (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbor {
    pub index: u32,
    pub dist2: f32,
}

/// Something that answers neighbourhood queries over a point slice (indices refer to it):
/// the k-d tree [`NeighborIndex`], or the fixed-radius [`crate::grid::RadiusIndex`].
pub trait Neighborhoods: Sync {
    /// The neighbours of `q` under `search`, nearest first, written into `out` (cleared first).
    fn neighbors(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>);

    /// The same set as [`neighbors`](Self::neighbors) (up to ties at the count limit) with
    /// only the nearest guaranteed first; for users that need the set, not the order (FPFH).
    fn neighbors_nearest_first(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        self.neighbors(q, search, out)
    }
}

impl Neighborhoods for NeighborIndex {
    fn neighbors(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        self.search(q, search, out)
    }

    fn neighbors_nearest_first(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        let Search::Hybrid { radius_m, max_nn } = search else {
            return self.search(q, search, out);
        };
        out.clear();
        let Some(t) = &self.tree else { return };
        let Some(k) = NonZeroUsize::new(max_nn) else {
            return;
        };
        // The bounded-heap search without its final sort.
        out.extend(
            t.query(q)
                .nearest_n::<SquaredEuclidean<f32>>(k)
                .within(radius_m * radius_m)
                .exclusive_boundaries()
                .unsorted()
                .execute()
                .into_iter()
                .map(|r| Neighbor {
                    index: self.map(r.item),
                    dist2: r.distance,
                }),
        );
        let by_dist =
            |a: &Neighbor, b: &Neighbor| a.dist2.total_cmp(&b.dist2).then(a.index.cmp(&b.index));
        if let Some(first) = (0..out.len()).min_by(|&a, &b| by_dist(&out[a], &out[b])) {
            out.swap(0, first);
        }
    }
}

/// A k-d tree over the finite points of a slice; indices refer to that slice.
pub struct NeighborIndex {
    tree: Option<ImmutableKdTree<f32, 3>>,
    /// Tree item -> index in the original slice (non-finite points are left out of the tree).
    original: Vec<u32>,
}

impl NeighborIndex {
    /// Builds the index. Non-finite points are skipped, so they are never returned.
    pub fn new(points: &[[f32; 3]]) -> Self {
        let all_finite = points.iter().all(is_finite);
        let (finite, original): (Vec<[f32; 3]>, Vec<u32>) = if all_finite {
            (Vec::new(), Vec::new())
        } else {
            points
                .iter()
                .enumerate()
                .filter(|(_, p)| is_finite(p))
                .map(|(i, p)| (*p, i as u32))
                .unzip()
        };
        let source = if all_finite { points } else { &finite };
        let tree = if source.is_empty() {
            None
        } else {
            // Only fails when indices overflow u32, which the point type cannot reach here.
            ImmutableKdTree::new_from_slice(source).ok()
        };
        NeighborIndex { tree, original }
    }

    /// Number of indexed (finite) points.
    pub fn len(&self) -> usize {
        self.tree.as_ref().map_or(0, |t| t.size())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    fn map(&self, item: u32) -> u32 {
        if self.original.is_empty() {
            item
        } else {
            self.original[item as usize]
        }
    }

    /// The nearest indexed point, if any.
    #[inline]
    pub fn nearest(&self, q: &[f32; 3]) -> Option<Neighbor> {
        let t = self.tree.as_ref()?;
        let r = t.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some(Neighbor {
            index: self.map(r.item),
            dist2: r.distance,
        })
    }

    /// The nearest indexed point and the squared distance of the second nearest (infinite
    /// with a single point).
    #[inline]
    pub fn nearest_two(&self, q: &[f32; 3]) -> Option<(Neighbor, f32)> {
        let t = self.tree.as_ref()?;
        let two = NonZeroUsize::new(2).expect("2 > 0");
        let r = t.query(q).nearest_n::<SquaredEuclidean<f32>>(two).execute();
        let first = r.first()?;
        Some((
            Neighbor {
                index: self.map(first.item),
                dist2: first.distance,
            },
            r.get(1).map_or(f32::INFINITY, |s| s.distance),
        ))
    }

    /// The neighbours of `q` under `search`, nearest first, written into `out` (cleared first).
    pub fn search(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        out.clear();
        let Some(t) = &self.tree else { return };
        let results = match search {
            Search::Knn(k) => match NonZeroUsize::new(k) {
                Some(k) => t.query(q).nearest_n::<SquaredEuclidean<f32>>(k).execute(),
                None => return,
            },
            Search::Radius(r) => t
                .query(q)
                .within::<SquaredEuclidean<f32>>(r * r)
                .exclusive_boundaries()
                .execute(),
            Search::Hybrid { radius_m, max_nn } => match NonZeroUsize::new(max_nn) {
                Some(k) => t
                    .query(q)
                    .nearest_n::<SquaredEuclidean<f32>>(k)
                    .within(radius_m * radius_m)
                    .exclusive_boundaries()
                    .execute(),
                None => return,
            },
        };
        out.extend(results.into_iter().map(|r| Neighbor {
            index: self.map(r.item),
            dist2: r.distance,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(points: &[[f32; 3]], q: &[f32; 3]) -> Vec<(u32, f32)> {
        let mut v: Vec<(u32, f32)> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| is_finite(p))
            .map(|(i, p)| {
                let d = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>();
                (i as u32, d)
            })
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1));
        v
    }

    #[test]
    fn matches_brute_force_for_each_rule() {
        let mut s = 1u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut pts: Vec<[f32; 3]> = (0..2000).map(|_| [rnd(), rnd(), rnd()]).collect();
        pts[7] = [f32::NAN; 3];
        let idx = NeighborIndex::new(&pts);
        assert_eq!(idx.len(), 1999);
        let mut out = Vec::new();
        for qi in [0usize, 100, 1999] {
            let q = pts[qi];
            let b = brute(&pts, &q);
            idx.search(&q, Search::Knn(10), &mut out);
            assert_eq!(
                out.iter().map(|n| n.index).collect::<Vec<_>>(),
                b[..10].iter().map(|x| x.0).collect::<Vec<_>>()
            );
            idx.search(&q, Search::Radius(0.1), &mut out);
            assert_eq!(out.len(), b.iter().filter(|x| x.1 < 0.01).count());
            idx.search(
                &q,
                Search::Hybrid {
                    radius_m: 0.1,
                    max_nn: 5,
                },
                &mut out,
            );
            assert_eq!(out.len(), 5.min(b.iter().filter(|x| x.1 < 0.01).count()));
            assert!(out.windows(2).all(|w| w[0].dist2 <= w[1].dist2));
            assert_eq!(idx.nearest(&q).unwrap().index, qi as u32);
        }
        assert!(NeighborIndex::new(&[]).nearest(&[0.0; 3]).is_none());
        // Nearest-first hybrid: the same set, the nearest first.
        let mut sorted = Vec::new();
        for qi in [0usize, 100, 1999] {
            let search = Search::Hybrid {
                radius_m: 0.2,
                max_nn: 30,
            };
            idx.search(&pts[qi], search, &mut sorted);
            idx.neighbors_nearest_first(&pts[qi], search, &mut out);
            assert_eq!(out[0], sorted[0]);
            let mut a: Vec<u32> = out.iter().map(|n| n.index).collect();
            let mut b: Vec<u32> = sorted.iter().map(|n| n.index).collect();
            a.sort();
            b.sort();
            assert_eq!(a, b);
        }
    }
}
