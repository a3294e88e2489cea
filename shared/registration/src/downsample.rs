//! Downsampling. `uniform_sampling` follows PCL's UniformSampling (the kept point of each voxel
//! is the input point nearest the voxel centre, so keypoints stay measured points);
//! `voxel_down_sample` follows Open3D (the average of each voxel's points and channels).
//! Output order is deterministic (by input index for uniform sampling, by voxel for the grid).

use posepipe_cloud::cloud::is_finite;
use posepipe_cloud::PointCloud;
use rayon::prelude::*;
// Voxel keys are small integer triples: FxHash is several times faster than SipHash here.
use rustc_hash::FxHashMap as HashMap;

/// Indices of the kept points, ascending. Non-finite points are skipped. Voxels are the cells
/// `floor(p / leaf_m)` as in PCL. A non-positive or non-finite leaf keeps every finite point.
pub fn uniform_sampling(points: &[[f32; 3]], leaf_m: f32) -> Vec<usize> {
    if !(leaf_m.is_finite() && leaf_m > 0.0) {
        return (0..points.len())
            .filter(|&i| is_finite(&points[i]))
            .collect();
    }
    let inv = 1.0 / leaf_m;
    let mut best: HashMap<[i32; 3], (usize, f32)> = HashMap::default();
    for (i, p) in points.iter().enumerate() {
        if !is_finite(p) {
            continue;
        }
        let ijk = p.map(|v| (v * inv).floor() as i32);
        let mut d2 = 0.0;
        for k in 0..3 {
            let c = (ijk[k] as f32 + 0.5) * leaf_m;
            d2 += (p[k] - c) * (p[k] - c);
        }
        best.entry(ijk)
            .and_modify(|e| {
                if d2 < e.1 {
                    *e = (i, d2)
                }
            })
            .or_insert((i, d2));
    }
    let mut out: Vec<usize> = best.into_values().map(|(i, _)| i).collect();
    out.sort_unstable();
    out
}

/// Open3D's voxel grid: voxels of `voxel_m` anchored at (min bound - voxel/2); each voxel's
/// points, normals (re-normalized) and colours averaged. Non-finite points are skipped.
/// Descriptors and curvature are dropped (they do not average meaningfully).
pub fn voxel_down_sample(cloud: &PointCloud, voxel_m: f64) -> PointCloud {
    let Some(b) = cloud.bounding_box() else {
        return PointCloud::default();
    };
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return cloud.finite_only();
    }
    let origin: [f64; 3] = b.min.map(|v| v as f64 - voxel_m * 0.5);
    // Every finite point lies at least half a voxel above the origin, so truncation is the
    // floor (and, unlike libm's floor on baseline x86-64, inlined).
    let voxel = |p: &[f32; 3]| [0, 1, 2].map(|k| ((p[k] as f64 - origin[k]) / voxel_m) as i64);
    let top = voxel(&b.max);
    let cells = if top.iter().all(|&v| v < PACKED_LIMIT) {
        // One u64 per key: hashing and comparing it is several times cheaper than a triple,
        // and its order is the triple's lexicographic order.
        cell_index(&cloud.points, |p| {
            let v = voxel(p);
            ((v[0] as u64) << 42) | ((v[1] as u64) << 21) | v[2] as u64
        })
    } else {
        cell_index(&cloud.points, voxel)
    };
    average(cloud, &cells)
}

/// Keys up to this (exclusive) per axis pack into a u64: 10 km at 5 mm.
const PACKED_LIMIT: i64 = 1 << 21;

/// Each point's cell (`u32::MAX` for non-finite points), and the cell ids in key order.
struct Cells {
    cell_of: Vec<u32>,
    n_cells: usize,
    order: Vec<u32>,
}

/// Groups the finite points by `key` (computed in parallel). Scan-ordered (organized) clouds
/// put runs of consecutive points in one voxel, so the previous key is checked before the
/// hash map.
fn cell_index<K, F>(points: &[[f32; 3]], key: F) -> Cells
where
    K: Copy + Eq + std::hash::Hash + Ord + Send + Default,
    F: Fn(&[f32; 3]) -> K + Sync,
{
    let keys: Vec<K> = points
        .par_iter()
        .map(|p| if is_finite(p) { key(p) } else { K::default() })
        .collect();
    let mut ids: HashMap<K, u32> = HashMap::default();
    ids.reserve(keys.len() / 8);
    let mut cell_keys: Vec<K> = Vec::new();
    let mut cell_of = vec![u32::MAX; keys.len()];
    let mut last: Option<(K, u32)> = None;
    for (i, &key) in keys.iter().enumerate() {
        if !is_finite(&points[i]) {
            continue;
        }
        cell_of[i] = match last {
            Some((k, c)) if k == key => c,
            _ => {
                let c = *ids.entry(key).or_insert_with(|| {
                    cell_keys.push(key);
                    (cell_keys.len() - 1) as u32
                });
                last = Some((key, c));
                c
            }
        };
    }
    let mut order: Vec<(K, u32)> = cell_keys.iter().copied().zip(0..).collect();
    order.sort_unstable();
    Cells {
        cell_of,
        n_cells: cell_keys.len(),
        order: order.into_iter().map(|(_, c)| c).collect(),
    }
}

/// Per-cell averages of the points and their normals (re-normalized) and colours, in one
/// pass, in cell key order.
fn average(cloud: &PointCloud, cells: &Cells) -> PointCloud {
    let n = cells.n_cells;
    let mut count = vec![0u32; n];
    let mut psum = vec![[0.0f64; 3]; n];
    let mut nsum = cloud.normals.as_ref().map(|_| vec![[0.0f64; 3]; n]);
    let mut csum = cloud.colors.as_ref().map(|_| vec![[0.0f64; 3]; n]);
    for (i, &c) in cells.cell_of.iter().enumerate() {
        if c == u32::MAX {
            continue;
        }
        let c = c as usize;
        count[c] += 1;
        let p = &cloud.points[i];
        for k in 0..3 {
            psum[c][k] += p[k] as f64;
        }
        if let (Some(acc), Some(v)) = (nsum.as_mut(), cloud.normals.as_ref()) {
            for k in 0..3 {
                acc[c][k] += v[i][k] as f64;
            }
        }
        if let (Some(acc), Some(v)) = (csum.as_mut(), cloud.colors.as_ref()) {
            for k in 0..3 {
                acc[c][k] += v[i][k] as f64;
            }
        }
    }
    let order = &cells.order;
    let mut out = PointCloud::from_points(
        order
            .iter()
            .map(|&c| psum[c as usize].map(|v| (v / count[c as usize] as f64) as f32))
            .collect(),
    );
    out.normals = nsum.map(|ns| {
        order
            .iter()
            .map(|&c| {
                let a = ns[c as usize];
                let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
                if l > 0.0 {
                    a.map(|v| (v / l) as f32)
                } else {
                    [0.0; 3]
                }
            })
            .collect()
    });
    out.colors = csum.map(|cs| {
        order
            .iter()
            // Rounding half up by truncation (libm's round is a call on baseline x86-64): the
            // same as round() for averages of integers, which are never within 1e-6 of a half
            // without being one.
            .map(|&c| cs[c as usize].map(|v| (v / count[c as usize] as f64 + 0.5) as u8))
            .collect()
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_keeps_the_point_nearest_each_voxel_centre() {
        let pts = vec![
            [0.001, 0.001, 0.001],
            [0.0051, 0.0049, 0.005],
            [0.009, 0.009, 0.009],
            [0.015, 0.005, 0.005],
            [f32::NAN, 0.0, 0.0],
        ];
        assert_eq!(uniform_sampling(&pts, 0.01), vec![1, 3]);
    }

    #[test]
    fn packed_and_wide_keys_give_the_same_cells() {
        let mut pts: Vec<[f32; 3]> = (0..2000)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 0.1, t.cos() * 0.05, 1.0 + (t * 0.7).sin() * 0.02]
            })
            .collect();
        pts[17] = [f32::NAN; 3];
        let wide = |p: &[f32; 3]| p.map(|v| ((v + 0.2) / 0.003) as i64);
        let packed = |p: &[f32; 3]| {
            let v = wide(p);
            ((v[0] as u64) << 42) | ((v[1] as u64) << 21) | v[2] as u64
        };
        let (a, b) = (cell_index(&pts, wide), cell_index(&pts, packed));
        assert!(a.n_cells > 100 && a.cell_of[17] == u32::MAX);
        assert_eq!(
            (a.cell_of, a.n_cells, a.order),
            (b.cell_of, b.n_cells, b.order)
        );
        // A cloud too wide to pack still grids (the far point is a voxel of its own).
        let mut far = pts.clone();
        far.push([-20_000.0, 0.0, 1.0]);
        let d = voxel_down_sample(&PointCloud::from_points(far), 0.01);
        assert_eq!(d.points[0], [-20_000.0, 0.0, 1.0]);
    }

    #[test]
    fn voxel_grid_averages() {
        let mut c =
            PointCloud::from_points(vec![[0.0, 0.0, 0.0], [0.004, 0.0, 0.0], [0.02, 0.0, 0.0]]);
        c.colors = Some(vec![[0, 0, 0], [100, 50, 10], [9, 9, 9]]);
        let d = voxel_down_sample(&c, 0.01);
        assert_eq!(d.len(), 2);
        assert_eq!(d.points[0], [0.002, 0.0, 0.0]);
        assert_eq!(d.colors.unwrap()[0], [50, 25, 5]);
    }
}
