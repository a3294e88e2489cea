//! The nearest point within a bound, for ICP's correspondences and pose metrics: a k-d tree
//! searched bottom-up from a hint. ICP asks where each source point's nearest target point is,
//! pass after pass, for points that barely moved and lie next to the previous query; a search
//! from the root redoes the whole descent each time. Here a query starts at the leaf that
//! answered the last one (the hint), climbs to the first cell that contains it, searches that
//! subtree, then climbs on, searching each sibling the ball around the query still reaches,
//! until the ball of the best distance lies inside the current cell (every point outside is
//! then no closer). Exact, and faster than a search from the root on ICP's query sequences
//! (scripts/BENCHMARKS.md).
//!
//! Cells are closed boxes: points equal to a split value may sit on either side, so the far
//! side is entered whenever it may hold a point as near as the best; equidistant points are
//! returned in an unspecified order.

use posepipe_cloud::cloud::is_finite;

/// Points per leaf at most (24 measured fastest among 8 to 32 on Kinect frames).
const LEAF: usize = 24;

/// A node: an inner node splits along `dim` at `split`, its left child at the next index and
/// the right one at `right`; a leaf (`dim == LEAF_DIM`) holds points `start..end`.
#[derive(Clone, Copy)]
struct Node {
    dim: u32,
    split: f32,
    /// Inner: the right child. Leaf: the first point.
    right_or_start: u32,
    /// Leaf: one past the last point.
    end: u32,
}

const LEAF_DIM: u32 = 3;

/// Where a query starts: the leaf of an earlier answer nearby. [`Hint::ROOT`] (the default)
/// starts at the root.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Hint(u32);

impl Hint {
    pub const ROOT: Hint = Hint(0);
}

/// See the module docs. Indices refer to the slice the tree was built from.
pub struct NearestTree {
    nodes: Vec<Node>,
    parent: Vec<u32>,
    /// Each node's cell (closed box; the root's is unbounded).
    cell_lo: Vec<[f32; 3]>,
    cell_hi: Vec<[f32; 3]>,
    /// Points in leaf order and their indices in the original slice.
    points: Vec<[f32; 3]>,
    ids: Vec<u32>,
}

/// The best one or two of a search (squared distances; slots in leaf order).
struct Best {
    d1: f32,
    slot: u32,
    leaf: u32,
    /// The second best (tracked only by two-nearest searches).
    d2: f32,
}

impl NearestTree {
    /// Builds the tree over the finite points of `points` (the others are never returned).
    pub fn new(points: &[[f32; 3]]) -> NearestTree {
        let mut ids: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| is_finite(&points[i as usize]))
            .collect();
        let mut built = vec![Built::default(); subtree_nodes(ids.len())];
        if !ids.is_empty() {
            let inf = f32::INFINITY;
            build(
                points,
                &mut ids,
                0,
                0,
                u32::MAX,
                [-inf; 3],
                [inf; 3],
                &mut built,
            );
        }
        NearestTree {
            nodes: built.iter().map(|b| b.node).collect(),
            parent: built.iter().map(|b| b.parent).collect(),
            cell_lo: built.iter().map(|b| b.lo).collect(),
            cell_hi: built.iter().map(|b| b.hi).collect(),
            points: ids.iter().map(|&i| points[i as usize]).collect(),
            ids,
        }
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// The nearest point closer than `sqrt(bound2)`: its index and squared distance. `hint`
    /// is where to start and is updated to this answer's leaf.
    #[inline]
    pub fn nearest_within(&self, q: &[f32; 3], bound2: f32, hint: &mut Hint) -> Option<(u32, f32)> {
        let best = self.search::<false>(q, bound2, hint)?;
        Some((self.ids[best.slot as usize], best.d1))
    }

    /// As [`nearest_within`](Self::nearest_within), with the squared distance of the second
    /// nearest point, or `bound2` when no other point is that close (a lower bound on the
    /// distance of every other point either way).
    #[inline]
    pub fn nearest_two_within(
        &self,
        q: &[f32; 3],
        bound2: f32,
        hint: &mut Hint,
    ) -> Option<(u32, f32, f32)> {
        let best = self.search::<true>(q, bound2, hint)?;
        Some((self.ids[best.slot as usize], best.d1, best.d2))
    }

    fn search<const TWO: bool>(&self, q: &[f32; 3], bound2: f32, hint: &mut Hint) -> Option<Best> {
        if self.nodes.is_empty() || !is_finite(q) {
            return None;
        }
        let mut node = (hint.0 as usize).min(self.nodes.len() - 1);
        while node != 0 && !self.contains(node, q) {
            node = self.parent[node] as usize;
        }
        let mut best = Best {
            d1: bound2,
            slot: u32::MAX,
            leaf: 0,
            d2: bound2,
        };
        self.descend::<TWO>(node, q, 0.0, &mut [0.0; 3], &mut best);
        let reach = |b: &Best| if TWO { b.d2 } else { b.d1 };
        while node != 0 && !self.ball_inside(node, q, reach(&best)) {
            let up = self.parent[node] as usize;
            let n = self.nodes[up];
            let sibling = if node == up + 1 {
                n.right_or_start as usize
            } else {
                up + 1
            };
            // q lies in `up`'s cell, so only the split separates it from the sibling's.
            let gap = q[n.dim as usize] - n.split;
            let cut = gap * gap;
            if cut < reach(&best) {
                let mut off = [0.0; 3];
                off[n.dim as usize] = cut;
                self.descend::<TWO>(sibling, q, cut, &mut off, &mut best);
            }
            node = up;
        }
        if best.slot == u32::MAX {
            return None;
        }
        *hint = Hint(best.leaf);
        Some(best)
    }

    #[inline]
    fn contains(&self, node: usize, q: &[f32; 3]) -> bool {
        let (lo, hi) = (&self.cell_lo[node], &self.cell_hi[node]);
        (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k])
    }

    /// Whether the ball of squared radius `r2` around `q` (inside the cell) stays inside it.
    #[inline]
    fn ball_inside(&self, node: usize, q: &[f32; 3], r2: f32) -> bool {
        let (lo, hi) = (&self.cell_lo[node], &self.cell_hi[node]);
        (0..3).all(|k| {
            let (a, b) = (q[k] - lo[k], hi[k] - q[k]);
            a * a >= r2 && b * b >= r2
        })
    }

    /// Searches the subtree at `node`, whose cell lies `min2` away from `q` (`off[d]`: the
    /// part along dimension d), entering a far side only if it may beat the best (nanoflann's
    /// incremental bound).
    fn descend<const TWO: bool>(
        &self,
        node: usize,
        q: &[f32; 3],
        min2: f32,
        off: &mut [f32; 3],
        best: &mut Best,
    ) {
        let n = self.nodes[node];
        if n.dim == LEAF_DIM {
            self.scan_leaf::<TWO>(node, n, q, best);
            return;
        }
        let dim = n.dim as usize;
        let diff = q[dim] - n.split;
        let (near, far) = if diff < 0.0 {
            (node + 1, n.right_or_start as usize)
        } else {
            (n.right_or_start as usize, node + 1)
        };
        self.descend::<TWO>(near, q, min2, off, best);
        let cut = diff * diff;
        let far_min2 = min2 - off[dim] + cut;
        if far_min2 < if TWO { best.d2 } else { best.d1 } {
            let saved = off[dim];
            off[dim] = cut;
            self.descend::<TWO>(far, q, far_min2, off, best);
            off[dim] = saved;
        }
    }

    #[inline]
    fn scan_leaf<const TWO: bool>(&self, node: usize, n: Node, q: &[f32; 3], best: &mut Best) {
        let (start, end) = (n.right_or_start as usize, n.end as usize);
        if TWO {
            for s in start..end {
                let d = dist2(&self.points[s], q);
                if d < best.d1 {
                    best.d2 = best.d1;
                    (best.d1, best.slot, best.leaf) = (d, s as u32, node as u32);
                } else if d < best.d2 {
                    best.d2 = d;
                }
            }
        } else {
            // Selects, not branches: which point of a leaf is nearest is unpredictable.
            let (mut d1, mut slot) = (best.d1, best.slot);
            for s in start..end {
                let d = dist2(&self.points[s], q);
                let better = d < d1;
                d1 = if better { d } else { d1 };
                slot = if better { s as u32 } else { slot };
            }
            if slot != best.slot {
                (best.d1, best.slot, best.leaf) = (d1, slot, node as u32);
            }
        }
    }
}

/// A node as built, before its parts go to separate arrays for the search.
#[derive(Clone, Copy)]
struct Built {
    node: Node,
    parent: u32,
    lo: [f32; 3],
    hi: [f32; 3],
}

impl Default for Built {
    fn default() -> Self {
        Built {
            node: Node {
                dim: LEAF_DIM,
                split: 0.0,
                right_or_start: 0,
                end: 0,
            },
            parent: u32::MAX,
            lo: [0.0; 3],
            hi: [0.0; 3],
        }
    }
}

/// Subtrees this large are built in parallel (rayon::join) with their siblings.
const PARALLEL_BUILD: usize = 1024;

/// Nodes of the tree over `n` points: median splits make every level's subtrees of two
/// sizes, `a` and `a + 1`, so count level by level.
fn subtree_nodes(n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    let (mut total, mut a, mut count_a, mut count_b) = (0, n, 1usize, 0usize);
    loop {
        total += count_a + count_b;
        let lo = a / 2;
        let (mut next_a, mut next_b) = (0, 0);
        for (size, count) in [(a, count_a), (a + 1, count_b)] {
            if count == 0 || size <= LEAF {
                continue;
            }
            for half in [size / 2, size - size / 2] {
                if half == lo {
                    next_a += count;
                } else {
                    next_b += count;
                }
            }
        }
        if next_a + next_b == 0 {
            return total;
        }
        (a, count_a, count_b) = (lo, next_a, next_b);
    }
}

/// Builds the subtree over `ids` (reordered in place into leaf order; its points will sit
/// at `offset..`) with cell `lo..hi` into `out`, whose first entry is node `at`. Children
/// land in preorder: left at `at + 1`, right after the left subtree.
#[allow(clippy::too_many_arguments)]
fn build(
    points: &[[f32; 3]],
    ids: &mut [u32],
    offset: usize,
    at: usize,
    parent: u32,
    lo: [f32; 3],
    hi: [f32; 3],
    out: &mut [Built],
) {
    debug_assert_eq!(out.len(), subtree_nodes(ids.len()));
    out[0] = Built {
        node: Node {
            dim: LEAF_DIM,
            split: 0.0,
            right_or_start: offset as u32,
            end: (offset + ids.len()) as u32,
        },
        parent,
        lo,
        hi,
    };
    if ids.len() <= LEAF {
        return;
    }
    // Split the points' widest extent at the median.
    let (mut min, mut max) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for &i in ids.iter() {
        let p = &points[i as usize];
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let dim = (0..3)
        .max_by(|&a, &b| (max[a] - min[a]).total_cmp(&(max[b] - min[b])))
        .unwrap_or(0);
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |&a, &b| {
        points[a as usize][dim].total_cmp(&points[b as usize][dim])
    });
    let split = points[ids[mid] as usize][dim];
    let left_nodes = subtree_nodes(mid);
    out[0].node = Node {
        dim: dim as u32,
        split,
        right_or_start: (at + 1 + left_nodes) as u32,
        end: 0,
    };
    let (left_ids, right_ids) = ids.split_at_mut(mid);
    let (left_out, right_out) = out[1..].split_at_mut(left_nodes);
    let (mut left_hi, mut right_lo) = (hi, lo);
    left_hi[dim] = split;
    right_lo[dim] = split;
    let me = at as u32;
    let mut left = || build(points, left_ids, offset, at + 1, me, lo, left_hi, left_out);
    let mut right = || {
        let right_at = at + 1 + left_nodes;
        build(
            points,
            right_ids,
            offset + mid,
            right_at,
            me,
            right_lo,
            hi,
            right_out,
        )
    };
    if mid >= PARALLEL_BUILD {
        rayon::join(left, right);
    } else {
        left();
        right();
    }
}

#[inline(always)]
fn dist2(p: &[f32; 3], q: &[f32; 3]) -> f32 {
    (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) + (p[2] - q[2]) * (p[2] - q[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn node_counts_match_the_recursion() {
        fn nodes(n: usize) -> usize {
            match n {
                0 => 0,
                n if n <= LEAF => 1,
                n => 1 + nodes(n / 2) + nodes(n - n / 2),
            }
        }
        for n in (0..3000).chain([65_536, 271_395, 1_000_003]) {
            assert_eq!(subtree_nodes(n), nodes(n), "{n} points");
        }
    }

    fn cloud(rng: &mut impl Rng) -> Vec<[f32; 3]> {
        let mut rnd = || rng.random::<f32>();
        // A wavy surface (as a scan is), with duplicates, equal coordinates along the split
        // axes and a non-finite point.
        let mut pts: Vec<[f32; 3]> = (0..5000)
            .map(|i| {
                let (x, y) = (rnd(), rnd());
                let x = if i % 50 == 0 { 0.5 } else { x };
                [x, y, 0.1 * (x * 7.0).sin() + 0.01 * rnd()]
            })
            .collect();
        pts[10] = pts[11];
        pts[20] = [f32::NAN; 3];
        pts
    }

    #[test]
    fn matches_brute_force_from_any_hint() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let pts = cloud(&mut rng);
        let tree = NearestTree::new(&pts);
        assert_eq!(tree.len(), 4999);
        let mut rnd = || rng.random::<f32>();
        // Hints: carried from the last query (nearby or not), stale, and out of range.
        let mut hint = Hint::default();
        for k in 0..3000 {
            let q = if k % 7 == 0 {
                pts[(k * 13) % 5000]
            } else {
                [rnd() * 1.2 - 0.1, rnd() * 1.2 - 0.1, rnd() * 0.3 - 0.1]
            };
            if !is_finite(&q) {
                continue;
            }
            if k % 100 == 0 {
                hint = Hint(u32::MAX);
            }
            let mut d: Vec<f32> = pts
                .iter()
                .filter(|p| is_finite(p))
                .map(|p| dist2(p, &q))
                .collect();
            d.sort_by(f32::total_cmp);
            for bound2 in [f32::INFINITY, 0.01, 1e-4] {
                let one = tree.nearest_within(&q, bound2, &mut hint);
                let two = tree.nearest_two_within(&q, bound2, &mut hint);
                if d[0] < bound2 {
                    let (i, d1) = one.unwrap();
                    assert_eq!(d1, d[0]);
                    assert_eq!(dist2(&pts[i as usize], &q), d1);
                    let (_, d1b, second) = two.unwrap();
                    assert_eq!((d1b, second), (d[0], d[1].min(bound2)));
                } else {
                    assert!(one.is_none() && two.is_none());
                }
            }
        }
        let empty = NearestTree::new(&[]);
        assert!(empty.nearest_within(&[0.0; 3], 1.0, &mut hint).is_none());
        assert!(tree
            .nearest_within(&[f32::NAN; 3], 1.0, &mut Hint::default())
            .is_none());
    }
}
