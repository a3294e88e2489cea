//! A uniform grid for the fixed-radius neighbourhoods normals ask for at every point. A query
//! scans the 27 cells around it (cell = radius), so it touches only points within about two
//! radii, with no tree descent (faster than the k-d tree for normals' neighbourhoods: see
//! scripts/BENCHMARKS.md). It does not pay where the hybrid's count limit binds far inside the radius (FPFH's 100 within 5 cm on a
//! dense cloud scans thousands of candidates): use the tree there. It answers `Search::Radius` and `Search::Hybrid` with a
//! radius up to its cell size and gives the same neighbours as [`NeighborIndex`] (distances are
//! computed the same way, in f32); equidistant points are ordered by index.

use posepipe_cloud::cloud::is_finite;

use crate::neighbors::{by_dist, Locality, Neighbor, NeighborIndex, Neighborhoods, Search};

/// Grid cells are addressed densely over the bounding box; past this many cells the grid
/// falls back to the k-d tree rather than allocate.
const MAX_CELLS: usize = 1 << 24;

/// Neighbour search for one cloud: a grid where the radius allows, else a k-d tree.
pub enum RadiusIndex {
    Grid(Grid),
    Tree(NeighborIndex),
}

/// See the module docs.
pub struct Grid {
    cell_m: f32,
    origin: [f32; 3],
    dims: [usize; 3],
    /// `starts[c]..starts[c + 1]` are the entries of cell `c` in `ids`.
    starts: Vec<u32>,
    ids: Vec<u32>,
    /// Positions in cell order (a copy, so a cell's points are contiguous in memory).
    points: Vec<[f32; 3]>,
}

impl RadiusIndex {
    /// An index for searches of radius up to `radius_m` over `points` (non-finite ones are
    /// left out).
    pub fn new(points: &[[f32; 3]], radius_m: f32) -> RadiusIndex {
        match Grid::new(points, radius_m) {
            Some(g) => RadiusIndex::Grid(g),
            None => RadiusIndex::Tree(NeighborIndex::new(points)),
        }
    }

    /// Neighbours of `q`, nearest first (see [`NeighborIndex::search`]).
    pub fn search(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        match self {
            RadiusIndex::Grid(g) => g.search(q, search, true, out),
            RadiusIndex::Tree(t) => t.search(q, search, out),
        }
    }
}

impl Neighborhoods for RadiusIndex {
    fn neighbors(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        self.search(q, search, out)
    }

    fn neighbors_nearest_first(
        &self,
        q: &[f32; 3],
        search: Search,
        locality: &mut Locality,
        out: &mut Vec<Neighbor>,
    ) {
        match self {
            RadiusIndex::Grid(g) => g.search(q, search, false, out),
            RadiusIndex::Tree(t) => t.neighbors_nearest_first(q, search, locality, out),
        }
    }

    fn order_depends_on_history(&self) -> bool {
        matches!(self, RadiusIndex::Tree(_))
    }
}

impl Grid {
    fn new(points: &[[f32; 3]], cell_m: f32) -> Option<Grid> {
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return None;
        }
        let finite: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| is_finite(&points[i as usize]))
            .collect();
        let first = points.get(*finite.first()? as usize)?;
        let (mut lo, mut hi) = (*first, *first);
        for &i in &finite {
            for k in 0..3 {
                lo[k] = lo[k].min(points[i as usize][k]);
                hi[k] = hi[k].max(points[i as usize][k]);
            }
        }
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell_m).floor() as usize + 1);
        let cells = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if cells > MAX_CELLS {
            return None;
        }
        let cell_of = |p: &[f32; 3]| {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell_m) as usize).min(dims[k] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        // Counting sort of the points by cell.
        let mut starts = vec![0u32; cells + 1];
        for &i in &finite {
            starts[cell_of(&points[i as usize]) + 1] += 1;
        }
        for c in 0..cells {
            starts[c + 1] += starts[c];
        }
        let mut fill = starts.clone();
        let mut ids = vec![0u32; finite.len()];
        for &i in &finite {
            let c = cell_of(&points[i as usize]);
            ids[fill[c] as usize] = i;
            fill[c] += 1;
        }
        let sorted = ids.iter().map(|&i| points[i as usize]).collect();
        Some(Grid {
            cell_m,
            origin: lo,
            dims,
            starts,
            ids,
            points: sorted,
        })
    }

    /// The neighbours, all sorted (`sorted`) or only the nearest first.
    fn search(&self, q: &[f32; 3], search: Search, sorted: bool, out: &mut Vec<Neighbor>) {
        out.clear();
        let (radius, max_nn) = match search {
            Search::Radius(r) => (r, usize::MAX),
            Search::Hybrid { radius_m, max_nn } => (radius_m, max_nn),
            Search::Knn(_) => (f32::INFINITY, 0),
        };
        if !(radius <= self.cell_m) || max_nn == 0 || !is_finite(q) {
            // Outside what the grid can answer: scan everything (correct, not fast).
            if max_nn > 0 || matches!(search, Search::Knn(_)) {
                self.scan_all(q, search, out);
            }
            return;
        }
        let r2 = radius * radius;
        let c = [0, 1, 2].map(|k| ((q[k] - self.origin[k]) / self.cell_m).floor() as i64);
        let range = |k: usize| (c[k] - 1).max(0)..=(c[k] + 1).min(self.dims[k] as i64 - 1);
        for z in range(2) {
            for y in range(1) {
                let row = (z as usize * self.dims[1] + y as usize) * self.dims[0];
                let (x0, x1) = (
                    (c[0] - 1).max(0) as usize,
                    (c[0] + 1).min(self.dims[0] as i64 - 1),
                );
                if x1 < x0 as i64 {
                    continue;
                }
                // Cells x0..=x1 of a row are contiguous in the sorted arrays.
                let (s, e) = (
                    self.starts[row + x0] as usize,
                    self.starts[row + x1 as usize + 1] as usize,
                );
                for (p, &id) in self.points[s..e].iter().zip(&self.ids[s..e]) {
                    let d = (p[0] - q[0]) * (p[0] - q[0])
                        + (p[1] - q[1]) * (p[1] - q[1])
                        + (p[2] - q[2]) * (p[2] - q[2]);
                    if d < r2 {
                        out.push(Neighbor {
                            index: id,
                            dist2: d,
                        });
                    }
                }
            }
        }
        if out.len() > max_nn {
            out.select_nth_unstable_by(max_nn - 1, by_dist);
            out.truncate(max_nn);
        }
        if sorted {
            out.sort_unstable_by(by_dist);
        } else if let Some(first) = (0..out.len()).min_by(|&a, &b| by_dist(&out[a], &out[b])) {
            out.swap(0, first);
        }
    }

    fn scan_all(&self, q: &[f32; 3], search: Search, out: &mut Vec<Neighbor>) {
        let (r2, k) = match search {
            Search::Radius(r) => (r * r, usize::MAX),
            Search::Hybrid { radius_m, max_nn } => (radius_m * radius_m, max_nn),
            Search::Knn(k) => (f32::INFINITY, k),
        };
        out.extend(self.points.iter().zip(&self.ids).filter_map(|(p, &id)| {
            let d = (p[0] - q[0]) * (p[0] - q[0])
                + (p[1] - q[1]) * (p[1] - q[1])
                + (p[2] - q[2]) * (p[2] - q[2]);
            (d < r2).then_some(Neighbor {
                index: id,
                dist2: d,
            })
        }));
        out.sort_unstable_by(by_dist);
        out.truncate(k);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_matches_the_tree() {
        let mut s = 5u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut pts: Vec<[f32; 3]> = (0..5000)
            .map(|_| [rnd() * 0.3, rnd() * 0.2, 1.0 + rnd() * 0.1])
            .collect();
        pts[3] = [f32::NAN; 3];
        let tree = NeighborIndex::new(&pts);
        let grid = RadiusIndex::new(&pts, 0.02);
        assert!(matches!(grid, RadiusIndex::Grid(_)));
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, q) in pts.iter().enumerate().step_by(7) {
            if i == 3 {
                continue;
            }
            for s in [
                Search::Hybrid {
                    radius_m: 0.02,
                    max_nn: 30,
                },
                Search::Radius(0.015),
                Search::Knn(5),
            ] {
                tree.search(q, s, &mut a);
                grid.neighbors_nearest_first(q, s, &mut Locality::default(), &mut b);
                assert_eq!(a.first(), b.first(), "{s:?} at {i}");
                grid.search(q, s, &mut b);
                let ids = |v: &Vec<Neighbor>| {
                    let mut x: Vec<u32> = v.iter().map(|n| n.index).collect();
                    x.sort_unstable();
                    x
                };
                assert_eq!(ids(&a), ids(&b), "{s:?} at {i}");
                assert!(b.windows(2).all(|w| w[0].dist2 <= w[1].dist2));
            }
        }
    }
}
