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
    // Voxel keys in parallel (None for non-finite points). Every finite point lies at least
    // half a voxel above the origin, so truncation is the floor (and, unlike libm's floor on
    // baseline x86-64, inlined).
    let keys: Vec<Option<[i64; 3]>> = cloud
        .points
        .par_iter()
        .map(|p| {
            is_finite(p).then(|| [0, 1, 2].map(|k| ((p[k] as f64 - origin[k]) / voxel_m) as i64))
        })
        .collect();
    // Key -> dense cell id. Scan-ordered (organized) clouds put runs of consecutive points in
    // one voxel, so the previous key is checked before the hash map.
    let mut ids: HashMap<[i64; 3], u32> = HashMap::default();
    let mut cell_keys: Vec<[i64; 3]> = Vec::new();
    let mut cell_of = vec![u32::MAX; keys.len()];
    let mut last: Option<([i64; 3], u32)> = None;
    for (i, key) in keys.iter().enumerate() {
        let Some(key) = *key else { continue };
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
    let n_cells = cell_keys.len();
    let mut count = vec![0u32; n_cells];
    let mut psum = vec![[0.0f64; 3]; n_cells];
    for (i, &c) in cell_of.iter().enumerate() {
        if c != u32::MAX {
            let (c, p) = (c as usize, &cloud.points[i]);
            count[c] += 1;
            for k in 0..3 {
                psum[c][k] += p[k] as f64;
            }
        }
    }
    let sum3 = |channel: &dyn Fn(usize) -> [f64; 3]| {
        let mut acc = vec![[0.0f64; 3]; n_cells];
        for (i, &c) in cell_of.iter().enumerate() {
            if c != u32::MAX {
                let v = channel(i);
                for k in 0..3 {
                    acc[c as usize][k] += v[k];
                }
            }
        }
        acc
    };
    let nsum = cloud
        .normals
        .as_ref()
        .map(|n| sum3(&|i| n[i].map(f64::from)));
    let csum = cloud
        .colors
        .as_ref()
        .map(|c| sum3(&|i| c[i].map(f64::from)));
    // Output ordered by voxel key.
    let order = key_order(&cell_keys);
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
            .map(|&c| cs[c as usize].map(|v| (v / count[c as usize] as f64).round() as u8))
            .collect()
    });
    out
}

/// Cell ids in lexicographic order of their (non-negative) keys. Keys below 2^21 per axis
/// (10 km at 5 mm) pack into one u64 with the same order, which sorts several times faster.
fn key_order(cell_keys: &[[i64; 3]]) -> Vec<u32> {
    const LIMIT: i64 = 1 << 21;
    if cell_keys
        .iter()
        .all(|k| k.iter().all(|&v| (0..LIMIT).contains(&v)))
    {
        let mut packed: Vec<(u64, u32)> = cell_keys
            .iter()
            .enumerate()
            .map(|(c, k)| {
                (
                    ((k[0] as u64) << 42) | ((k[1] as u64) << 21) | k[2] as u64,
                    c as u32,
                )
            })
            .collect();
        packed.sort_unstable();
        packed.into_iter().map(|(_, c)| c).collect()
    } else {
        let mut order: Vec<u32> = (0..cell_keys.len() as u32).collect();
        order.sort_unstable_by_key(|&c| cell_keys[c as usize]);
        order
    }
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
    fn packed_key_order_is_the_lexicographic_order() {
        let keys = vec![
            [3, 0, 0],
            [0, 5, 1],
            [0, 5, 0],
            [2, 1 << 20, 7],
            [0, 0, (1 << 21) - 1],
        ];
        let mut wide = keys.clone();
        wide.push([1 << 22, 0, 0]);
        for k in [keys, wide] {
            let mut expected: Vec<u32> = (0..k.len() as u32).collect();
            expected.sort_by_key(|&c| k[c as usize]);
            assert_eq!(key_order(&k), expected);
        }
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
