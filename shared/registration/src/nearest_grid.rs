//! The nearest point of a small fixed cloud (an object's surface) by table look-up: a dense
//! voxel grid over the cloud's box and a margin holds, per voxel, the cloud point nearest its
//! centre; a query starts there and walks to nearer points over each point's nearest cloud
//! neighbours until none is nearer. The turn search asks for thousands of nearest points a
//! pose, all within a few centimetres of one small surface: a look-up and a step or two of the
//! walk cost less than a tree search. The walk ends at a point no neighbour of which is nearer:
//! on a surface sampled as evenly as a [`crate::downsample::uniform_sampling`] of views, the
//! nearest point or one as near to within a fraction of the spacing.

use posepipe_cloud::cloud::is_finite;

use crate::nearest::Hint;
use crate::neighbors::{NeighborIndex, Search};

/// Cloud neighbours each point keeps for the walk.
const WALK_NEIGHBOURS: usize = 8;

/// No cloud point within the grid's margin of anywhere in the voxel.
const NONE: u32 = u32::MAX;

/// Voxels a grid holds at most (8 MB): a larger object gets larger voxels (and longer walks).
const MAX_VOXELS: usize = 2_000_000;

/// See the module docs.
pub struct NearestGrid {
    origin: [f32; 3],
    voxel_m: f32,
    dims: [usize; 3],
    /// Per voxel (x fastest), the cloud point nearest its centre, or [`NONE`].
    start: Vec<u32>,
    /// Per cloud point, its nearest other cloud points ([`NONE`] past the last).
    neighbours: Vec<[u32; WALK_NEIGHBOURS]>,
    /// Queries farther than this from every cloud point find none (metres).
    margin_m: f32,
}

impl NearestGrid {
    /// The grid of `points` (finite), indexed by `index`, with voxels of `voxel_m` over their
    /// box grown by `margin_m`: every query within `margin_m` of a point is answered.
    pub fn new(points: &[[f32; 3]], index: &NeighborIndex, voxel_m: f32, margin_m: f32) -> Self {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in points.iter().filter(|p| is_finite(p)) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let side = [0, 1, 2].map(|k| hi[k] - lo[k] + 2.0 * margin_m);
        // No finite point, or a box past f32's range: an empty grid, which answers nothing.
        if !side.iter().all(|s| s.is_finite() && *s >= 0.0) || voxel_m.is_nan() || voxel_m <= 0.0 {
            return NearestGrid {
                origin: [0.0; 3],
                voxel_m: 1.0,
                dims: [0; 3],
                start: Vec::new(),
                neighbours: Vec::new(),
                margin_m,
            };
        }
        let origin = lo.map(|l| l - margin_m);
        let dims_of =
            |voxel_m: f32| side.map(|s| ((s / voxel_m).ceil() as usize).saturating_add(1));
        let voxels = |d: [usize; 3]| d.iter().fold(1usize, |a, &n| a.saturating_mul(n));
        let mut voxel_m = voxel_m;
        while voxels(dims_of(voxel_m)) > MAX_VOXELS {
            voxel_m *= 1.1;
        }
        let dims = dims_of(voxel_m);
        // A voxel whose centre is farther than this from every point has none within the
        // margin of any of its points.
        let half_diagonal = voxel_m * 3f32.sqrt() / 2.0;
        let bound2 = (margin_m + half_diagonal).powi(2);
        let mut start = vec![NONE; dims[0] * dims[1] * dims[2]];
        let mut hint = Hint::default();
        let mut i = 0;
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let c = [x, y, z].map(|v| v as f32 + 0.5);
                    let c = [0, 1, 2].map(|k| origin[k] + c[k] * voxel_m);
                    if let Some(n) = index.nearest_within(&c, bound2, &mut hint) {
                        start[i] = n.index;
                    }
                    i += 1;
                }
            }
        }
        let mut hits = Vec::new();
        let neighbours = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                index.search(p, Search::Knn(WALK_NEIGHBOURS + 1), &mut hits);
                let mut out = [NONE; WALK_NEIGHBOURS];
                let others = hits.iter().filter(|h| h.index as usize != i);
                for (o, h) in out.iter_mut().zip(others) {
                    *o = h.index;
                }
                out
            })
            .collect();
        NearestGrid {
            origin,
            voxel_m,
            dims,
            start,
            neighbours,
            margin_m,
        }
    }

    /// The margin the grid answers within (metres).
    pub fn margin_m(&self) -> f32 {
        self.margin_m
    }

    /// The cloud point nearest `q` (see the module docs) and its squared distance, where that
    /// is at most `bound2` (which must not pass the margin's square).
    #[inline]
    pub fn nearest_within(
        &self,
        points: &[[f32; 3]],
        q: &[f32; 3],
        bound2: f32,
    ) -> Option<(u32, f32)> {
        let mut cell = [0usize; 3];
        for k in 0..3 {
            let v = (q[k] - self.origin[k]) / self.voxel_m;
            // Also false for NaN.
            if !(v >= 0.0 && v < self.dims[k] as f32) {
                return None;
            }
            cell[k] = v as usize;
        }
        let at = cell[0] + self.dims[0] * (cell[1] + self.dims[1] * cell[2]);
        let mut best = self.start[at];
        if best == NONE {
            return None;
        }
        let d2 = |j: u32| {
            let p = &points[j as usize];
            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
        };
        let mut best_d2 = d2(best);
        loop {
            let mut moved = false;
            for &n in &self.neighbours[best as usize] {
                if n == NONE {
                    break;
                }
                let dn = d2(n);
                if dn < best_d2 {
                    (best, best_d2, moved) = (n, dn, true);
                }
            }
            if !moved {
                break;
            }
        }
        (best_d2 <= bound2).then_some((best, best_d2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a sphere of radius 5 cm, about 5 mm apart, and queries around it.
    fn sphere() -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        let (r, step) = (0.05f32, 0.005f32);
        let rings = (std::f32::consts::PI * r / step) as usize;
        for i in 0..=rings {
            let theta = std::f32::consts::PI * i as f32 / rings as f32;
            let around = ((2.0 * std::f32::consts::PI * r * theta.sin() / step) as usize).max(1);
            for j in 0..around {
                let phi = 2.0 * std::f32::consts::PI * j as f32 / around as f32;
                out.push([
                    r * theta.sin() * phi.cos(),
                    r * theta.sin() * phi.sin(),
                    r * theta.cos(),
                ]);
            }
        }
        out
    }

    #[test]
    fn non_finite_and_far_flung_points_give_a_grid_that_still_answers() {
        let mut points = sphere();
        points.push([f32::NAN, 0.0, 0.0]);
        let index = NeighborIndex::new(&points);
        let grid = NearestGrid::new(&points, &index, 0.005, 0.03);
        let (j, _) = grid
            .nearest_within(&points, &[0.0, 0.0, 0.052], 1e-4)
            .unwrap();
        assert!(points[j as usize][2] > 0.049);
        assert!(grid.nearest_within(&points, &[f32::NAN; 3], 1e-4).is_none());
        // Two points 1e30 m apart: voxels as large as they must be, no overflow.
        let far = [[0.0, 0.0, 0.0], [1e30, 1e30, 1e30]];
        let grid = NearestGrid::new(&far, &NeighborIndex::new(&far), 0.005, 0.03);
        assert!(grid.start.len() <= MAX_VOXELS);
        let none: [[f32; 3]; 1] = [[f32::INFINITY, 0.0, 0.0]];
        let grid = NearestGrid::new(&none, &NeighborIndex::new(&none), 0.005, 0.03);
        assert!(grid.nearest_within(&none, &[0.0; 3], 1.0).is_none());
    }

    #[test]
    fn a_large_cloud_gets_larger_voxels() {
        // A 2 m square of points 5 cm apart: 5 mm voxels would be 58 million.
        let points: Vec<[f32; 3]> = (0..41 * 41)
            .map(|i| [(i % 41) as f32 * 0.05, (i / 41) as f32 * 0.05, 0.0])
            .collect();
        let index = NeighborIndex::new(&points);
        let grid = NearestGrid::new(&points, &index, 0.005, 0.03);
        assert!(grid.start.len() <= MAX_VOXELS, "{}", grid.start.len());
        let q = [1.012, 0.988, 0.01];
        let (j, d2) = grid.nearest_within(&points, &q, 0.03f32.powi(2)).unwrap();
        assert_eq!(points[j as usize], [1.0, 1.0, 0.0]);
        assert!(
            (d2 - (2.0 * 0.012f32.powi(2) + 0.0001)).abs() < 1e-6,
            "{d2}"
        );
    }

    #[test]
    fn walks_to_the_nearest_point_and_finds_none_past_the_margin() {
        let points = sphere();
        let index = NeighborIndex::new(&points);
        let grid = NearestGrid::new(&points, &index, 0.005, 0.03);
        let mut hint = Hint::default();
        let (mut exact, mut n, mut worst) = (0, 0, 0f32);
        // A lattice of queries from the centre to 4 cm beyond the sphere.
        for i in 0..30 {
            for j in 0..30 {
                for k in 0..30 {
                    let q = [i, j, k].map(|v| -0.09 + 0.18 * v as f32 / 29.0 + 0.0007);
                    let truth = index.nearest_within(&q, 0.03f32.powi(2), &mut hint);
                    let got = grid.nearest_within(&points, &q, 0.03f32.powi(2));
                    match (truth, got) {
                        (None, None) => {}
                        (Some(t), Some((_, d2))) => {
                            n += 1;
                            exact += (d2 <= t.dist2) as usize;
                            worst = worst.max(d2.sqrt() - t.dist2.sqrt());
                        }
                        // Only at the bound, by the walk's slack.
                        (Some(t), None) => assert!(t.dist2.sqrt() > 0.029, "{q:?}"),
                        (None, Some((_, d2))) => panic!("{q:?} found at {}", d2.sqrt()),
                    }
                }
            }
        }
        assert!(n > 5000, "{n}");
        assert!(exact as f64 >= 0.99 * n as f64, "{exact} of {n}");
        assert!(worst < 0.001, "{worst}");
    }
}
