//! Neighbour search over a point set, on kiddo's immutable k-d tree, with Open3D's three
//! search rules: k nearest, all within a radius, and the k nearest within a radius (hybrid).
//! Radii are exclusive (`distance < r`) as in Open3D (nanoflann). Results are sorted by
//! distance; the order of exactly equidistant points is the tree's and may differ from Open3D's.

use std::num::NonZeroUsize;
use std::sync::OnceLock;

use kiddo::kd_tree::KdTree;
use kiddo::leaf_strategies::FlatVec;
use kiddo::{Eytzinger, SquaredEuclidean};
use posepipe_cloud::cloud::is_finite;
use rayon::prelude::*;

use crate::nearest::{Hint, NearestTree};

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

/// What a run of nearby queries carries from one to the next: the radius at which the last
/// hybrid query's count limit bound, and the points around the last gathering centre. Only
/// speeds searches up: neighbour sets never depend on it (their order may, see
/// [`Neighborhoods::order_depends_on_history`]). Pass one along a sequence of nearby queries
/// (scan order, or the order of a voxel grid's output).
#[derive(Debug, Clone, Default)]
pub struct Locality {
    /// Squared distance of the last count-limited neighbourhood's farthest member (m²); 0
    /// before the first query.
    limit_dist2: f32,
    /// Every indexed point closer than `reach_m` to `centre` is in `cand_*` (0: none).
    centre: [f32; 3],
    reach_m: f32,
    cand_x: Vec<f32>,
    cand_y: Vec<f32>,
    cand_z: Vec<f32>,
    /// Indices (in the indexed slice) of the candidates.
    cand_index: Vec<u32>,
    /// Candidates that pass, as sort keys (see `take_nearest`).
    keys: Vec<u64>,
}

/// Something that answers neighbourhood queries over a point slice (indices refer to it):
/// the k-d tree [`NeighborIndex`], or the fixed-radius [`crate::grid::RadiusIndex`].
pub trait Neighborhoods: Sync {
    /// The neighbours of `q` under `search`, nearest first, written into `out` (cleared first).
    fn neighbors(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>);

    /// The same set as [`neighbors`](Self::neighbors) with only the nearest guaranteed first,
    /// for users that need the set, not the order (FPFH). Equidistant points at the count
    /// limit are taken by index. `locality` carries what one query learnt to the next: pass
    /// the same one along a sequence of nearby queries. The order after the first entry may
    /// depend on those earlier queries (see [`order_depends_on_history`]): sort where
    /// rounding must not.
    ///
    /// [`order_depends_on_history`]: Self::order_depends_on_history
    fn neighbors_nearest_first(
        &self,
        q: &[f32; 3],
        search: Search,
        _locality: &mut Locality,
        out: &mut Vec<Neighbor>,
    ) {
        self.neighbors(q, search, out)
    }

    /// Whether the order [`neighbors_nearest_first`](Self::neighbors_nearest_first) gives
    /// after its first entry can depend on the earlier queries made with the same locality.
    fn order_depends_on_history(&self) -> bool {
        false
    }
}

/// Total order of neighbours: by distance, then index.
#[inline]
pub(crate) fn by_dist(a: &Neighbor, b: &Neighbor) -> std::cmp::Ordering {
    a.dist2.total_cmp(&b.dist2).then(a.index.cmp(&b.index))
}

impl Neighborhoods for NeighborIndex {
    fn neighbors(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        self.search(q, search, out)
    }

    /// Yes: which gathering a query is answered from decides the order of its candidates.
    fn order_depends_on_history(&self) -> bool {
        true
    }

    /// A hybrid neighbourhood whose count limit binds lies within a smaller radius, and the
    /// next query of a scan lies close by. So one radius query gathers every point within
    /// the last limit radius plus a margin (`GATHER_MARGIN`) around a centre, and the queries
    /// that follow are answered from those candidates while that is provably exact: for a
    /// query `delta` from the centre, every point closer than `reach - delta` is a
    /// candidate, and when at least `max_nn` candidates lie that close, every point left
    /// out is farther than all of them (or `reach - delta` covers the whole radius).
    /// Otherwise the query gathers afresh, growing the radius until the count is met or
    /// the search's own radius is reached. Measured on the Kinect scene (100 within 5 cm, in
    /// scan order, one thread): 2.0 us per neighbourhood, against 5.0 us for kiddo's
    /// bounded-heap k-nearest search without its sort and 6.2 us with it.
    fn neighbors_nearest_first(
        &self,
        q: &[f32; 3],
        search: Search,
        locality: &mut Locality,
        out: &mut Vec<Neighbor>,
    ) {
        let Search::Hybrid { radius_m, max_nn } = search else {
            return self.search(q, search, out);
        };
        out.clear();
        let Some(t) = self.tree() else { return };
        // Nothing lies closer than a non-positive (or NaN) radius.
        if max_nn == 0 || !is_finite(q) || !(radius_m > 0.0) {
            return;
        }
        let l = locality;
        if l.reach_m > 0.0 {
            let delta = ((q[0] - l.centre[0]).powi(2)
                + (q[1] - l.centre[1]).powi(2)
                + (q[2] - l.centre[2]).powi(2))
            .sqrt();
            // Slack for the f32 rounding of delta and of the distances.
            let known = (l.reach_m - delta) * (1.0 - 1e-5) - 1e-7;
            if known > 0.0 && self.take_nearest(q, known.min(radius_m), max_nn, l)
                || known >= radius_m
            {
                return self.finish(max_nn, radius_m, l, out);
            }
        }
        let mut gather = if l.limit_dist2 > 0.0 {
            // The next queries of a scan are a few point spacings away.
            (l.limit_dist2.sqrt() * (1.0 + GATHER_MARGIN)).min(radius_m)
        } else {
            radius_m
        };
        loop {
            l.cand_x.clear();
            l.cand_y.clear();
            l.cand_z.clear();
            l.cand_index.clear();
            for r in t
                .query(q)
                .within::<SquaredEuclidean<f32>>(gather * gather)
                .exclusive_boundaries()
                .unsorted()
                .execute()
            {
                let p = &self.points[r.item as usize];
                l.cand_x.push(p[0]);
                l.cand_y.push(p[1]);
                l.cand_z.push(p[2]);
                l.cand_index.push(self.map(r.item));
            }
            l.centre = *q;
            l.reach_m = gather;
            let within = gather.min(radius_m);
            if self.take_nearest(q, within, max_nn, l) || gather >= radius_m {
                return self.finish(max_nn, radius_m, l, out);
            }
            // Counts grow with the area on a surface: aim 20% past the limit.
            let scale = if l.keys.is_empty() {
                f32::INFINITY
            } else {
                (1.2 * max_nn as f32 / l.keys.len() as f32).sqrt()
            };
            gather = (gather * scale).min(radius_m);
        }
    }
}

/// The gathering radius of [`NeighborIndex::neighbors_nearest_first`] exceeds the last limit
/// radius by this fraction of it, for the queries that follow (measured on the Kinect scene:
/// 0.1 gathers at 90% of queries, 0.5 at 30%, and is fastest; 0.8 holds too many candidates).
const GATHER_MARGIN: f32 = 0.5;

impl NeighborIndex {
    /// The candidates closer than `within_m` to `q`, as keys (squared distance bits, then
    /// index: ordered like [`by_dist`], as non-negative floats order like their bits); true
    /// if there are at least `max_nn`. Branch-free: which candidates pass is unpredictable.
    fn take_nearest(&self, q: &[f32; 3], within_m: f32, max_nn: usize, l: &mut Locality) -> bool {
        let lim2 = within_m * within_m;
        let n = l.cand_x.len();
        l.keys.clear();
        l.keys.resize(n, 0);
        let mut len = 0;
        for i in 0..n {
            let (x, y, z) = (l.cand_x[i] - q[0], l.cand_y[i] - q[1], l.cand_z[i] - q[2]);
            let d2 = x * x + y * y + z * z;
            l.keys[len] = (u64::from(d2.to_bits()) << 32) | u64::from(l.cand_index[i]);
            len += (d2 < lim2) as usize;
        }
        l.keys.truncate(len);
        len >= max_nn
    }

    /// Keeps the `max_nn` nearest keys, the nearest first, in `out`, and notes the limit
    /// radius.
    fn finish(&self, max_nn: usize, radius_m: f32, l: &mut Locality, out: &mut Vec<Neighbor>) {
        if l.keys.len() >= max_nn {
            l.keys.select_nth_unstable(max_nn - 1);
            l.keys.truncate(max_nn);
            l.limit_dist2 = f32::from_bits((l.keys[max_nn - 1] >> 32) as u32);
        } else {
            l.limit_dist2 = radius_m * radius_m;
        }
        if let Some(first) = (0..l.keys.len()).min_by_key(|&i| l.keys[i]) {
            l.keys.swap(0, first);
        }
        out.clear();
        out.extend(l.keys.iter().map(|k| Neighbor {
            index: *k as u32,
            dist2: f32::from_bits((k >> 32) as u32),
        }));
    }
}

/// kiddo's immutable layout with flat leaves of 32: on 271k-point Kinect frames nearest
/// queries take 274 ns instead of 297 ns with the default arena leaves (other bucket sizes
/// and the Donnelly stem order measured no faster).
type Tree = KdTree<f32, u32, Eytzinger, FlatVec<f32, u32, 3, 32>, 3, 32>;

/// Neighbour search over the finite points of a slice; indices refer to that slice. Two
/// structures, each built on first use: kiddo's k-d tree for the k-nearest, radius and hybrid
/// rules, and [`NearestTree`] for single nearest points (ICP's correspondences), which it
/// answers in about two thirds of kiddo's time.
pub struct NeighborIndex {
    /// Tree item -> index in the original slice (non-finite points are left out of the tree).
    original: Vec<u32>,
    /// Positions by tree item.
    points: Vec<[f32; 3]>,
    tree: OnceLock<Option<Tree>>,
    nearest: OnceLock<NearestTree>,
}

impl NeighborIndex {
    /// Builds the index. Non-finite points are skipped, so they are never returned.
    pub fn new(points: &[[f32; 3]]) -> Self {
        let (points, original) = if points.par_iter().all(is_finite) {
            (points.to_vec(), Vec::new())
        } else {
            points
                .iter()
                .enumerate()
                .filter(|(_, p)| is_finite(p))
                .map(|(i, p)| (*p, i as u32))
                .unzip()
        };
        NeighborIndex {
            original,
            points,
            tree: OnceLock::new(),
            nearest: OnceLock::new(),
        }
    }

    /// kiddo's tree, built on first use.
    fn tree(&self) -> Option<&Tree> {
        self.tree
            .get_or_init(|| {
                // Only fails when indices overflow u32, which the point type cannot reach.
                (!self.points.is_empty())
                    .then(|| Tree::new_from_slice(&self.points).ok())
                    .flatten()
            })
            .as_ref()
    }

    /// The single-nearest tree, built on first use.
    fn nearest_tree(&self) -> &NearestTree {
        self.nearest.get_or_init(|| NearestTree::new(&self.points))
    }

    /// Number of indexed (finite) points.
    pub fn len(&self) -> usize {
        self.points.len()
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
        self.nearest_within(q, f32::INFINITY, &mut Hint::default())
    }

    /// The nearest indexed point closer than `sqrt(bound2)`. `hint` (updated) says where the
    /// search starts: pass the one of the last query nearby (see [`NearestTree`]).
    #[inline]
    pub fn nearest_within(&self, q: &[f32; 3], bound2: f32, hint: &mut Hint) -> Option<Neighbor> {
        let (item, dist2) = self.nearest_tree().nearest_within(q, bound2, hint)?;
        Some(Neighbor {
            index: self.map(item),
            dist2,
        })
    }

    /// As [`nearest_within`](Self::nearest_within), with the squared distance of the second
    /// nearest point, or `bound2` when no other is that close (a lower bound on every other
    /// point's distance either way).
    #[inline]
    pub fn nearest_two_within(
        &self,
        q: &[f32; 3],
        bound2: f32,
        hint: &mut Hint,
    ) -> Option<(Neighbor, f32)> {
        let (item, dist2, second2) = self.nearest_tree().nearest_two_within(q, bound2, hint)?;
        Some((
            Neighbor {
                index: self.map(item),
                dist2,
            },
            second2,
        ))
    }

    /// The neighbours of `q` under `search`, nearest first, written into `out` (cleared first).
    pub fn search(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        out.clear();
        let Some(t) = self.tree() else { return };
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
        // Nearest-first hybrid: the same set, the nearest first, whatever the locality
        // carried over (dense and sparse halves, so the count limit binds in one and the
        // radius in the other; the hint is too large, too small and missing in turn).
        let mixed: Vec<[f32; 3]> = (0..3000)
            .map(|i| {
                let (x, y, z) = (rnd(), rnd(), rnd());
                if i % 3 == 0 {
                    [x + 2.0, y, z]
                } else {
                    [x * 0.2, y * 0.2, z * 0.2]
                }
            })
            .collect();
        let idx = NeighborIndex::new(&mixed);
        let mut sorted = Vec::new();
        for (radius_m, max_nn) in [(0.2, 30), (0.05, 10), (0.3, 1), (1.0, 200)] {
            let search = Search::Hybrid { radius_m, max_nn };
            let mut locality = Locality::default();
            for q in mixed.iter().step_by(7) {
                idx.search(q, search, &mut sorted);
                idx.neighbors_nearest_first(q, search, &mut locality, &mut out);
                assert_eq!(out[0], sorted[0]);
                let mut a: Vec<u32> = out.iter().map(|n| n.index).collect();
                let mut b: Vec<u32> = sorted.iter().map(|n| n.index).collect();
                a.sort();
                b.sort();
                assert_eq!(a, b, "{search:?} at {q:?}");
            }
        }
        // A radius nothing lies within gives nothing, whatever the locality holds.
        let mut locality = Locality::default();
        let dense = Search::Hybrid {
            radius_m: 0.2,
            max_nn: 5,
        };
        idx.neighbors_nearest_first(&mixed[1], dense, &mut locality, &mut out);
        assert_eq!(out.len(), 5);
        for radius_m in [0.0, -1.0, f32::NAN] {
            let none = Search::Hybrid {
                radius_m,
                max_nn: 5,
            };
            idx.neighbors_nearest_first(&mixed[1], none, &mut locality, &mut out);
            assert!(out.is_empty(), "radius {radius_m}");
        }
    }
}
