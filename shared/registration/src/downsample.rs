//! Downsampling. `uniform_sampling` follows PCL's UniformSampling (the kept point of each voxel
//! is the input point nearest the voxel centre, so keypoints stay measured points);
//! `voxel_down_sample` follows Open3D (the average of each voxel's points and channels).
//! Output order is deterministic (by input index for uniform sampling, by voxel for the grid).

use std::collections::HashMap;

use posepipe_cloud::cloud::is_finite;
use posepipe_cloud::PointCloud;

/// Indices of the kept points, ascending. Non-finite points are skipped. Voxels are the cells
/// `floor(p / leaf_m)` as in PCL. A non-positive or non-finite leaf keeps every finite point.
pub fn uniform_sampling(points: &[[f32; 3]], leaf_m: f32) -> Vec<usize> {
    if !(leaf_m.is_finite() && leaf_m > 0.0) {
        return (0..points.len())
            .filter(|&i| is_finite(&points[i]))
            .collect();
    }
    let inv = 1.0 / leaf_m;
    let mut best: HashMap<[i32; 3], (usize, f32)> = HashMap::new();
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
    struct Acc {
        p: [f64; 3],
        n: [f64; 3],
        c: [f64; 3],
        count: usize,
    }
    let mut voxels: HashMap<[i64; 3], Acc> = HashMap::new();
    for (i, p) in cloud.points.iter().enumerate() {
        if !is_finite(p) {
            continue;
        }
        let key = [0, 1, 2].map(|k| ((p[k] as f64 - origin[k]) / voxel_m).floor() as i64);
        let a = voxels.entry(key).or_insert(Acc {
            p: [0.0; 3],
            n: [0.0; 3],
            c: [0.0; 3],
            count: 0,
        });
        for k in 0..3 {
            a.p[k] += p[k] as f64;
            if let Some(n) = &cloud.normals {
                a.n[k] += n[i][k] as f64;
            }
            if let Some(c) = &cloud.colors {
                a.c[k] += c[i][k] as f64;
            }
        }
        a.count += 1;
    }
    let mut cells: Vec<([i64; 3], Acc)> = voxels.into_iter().collect();
    cells.sort_unstable_by_key(|(k, _)| *k);
    let mut out = PointCloud::from_points(
        cells
            .iter()
            .map(|(_, a)| a.p.map(|v| (v / a.count as f64) as f32))
            .collect(),
    );
    if cloud.normals.is_some() {
        out.normals = Some(
            cells
                .iter()
                .map(|(_, a)| {
                    let l = (a.n[0] * a.n[0] + a.n[1] * a.n[1] + a.n[2] * a.n[2]).sqrt();
                    if l > 0.0 {
                        a.n.map(|v| (v / l) as f32)
                    } else {
                        [0.0; 3]
                    }
                })
                .collect(),
        );
    }
    if cloud.colors.is_some() {
        out.colors = Some(
            cells
                .iter()
                .map(|(_, a)| a.c.map(|v| (v / a.count as f64).round() as u8))
                .collect(),
        );
    }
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
