//! Procedural clouds with exact geometry, for tests that need known ground truth
//! without reading files. Deterministic: no randomness.

use crate::cloud::PointCloud;

/// Surface of an axis-aligned box centred at `centre` with edge lengths `size` (metres), sampled
/// on a grid of `spacing_m` per face, with outward normals and a colour pattern of stripes that
/// differs per face (so colour and geometry both identify the faces).
pub fn box_surface(centre: [f32; 3], size: [f32; 3], spacing_m: f32) -> PointCloud {
    let mut points = Vec::new();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let nu = (size[u] / spacing_m).round().max(1.0) as usize;
        let nv = (size[v] / spacing_m).round().max(1.0) as usize;
        for side in [-1.0f32, 1.0] {
            for i in 0..=nu {
                for j in 0..=nv {
                    // Skip edge samples shared with the neighbouring face pair already emitted.
                    let on_edge_u = i == 0 || i == nu;
                    let on_edge_v = j == 0 || j == nv;
                    if (axis > 0 && on_edge_v) || (axis > 1 && on_edge_u) {
                        continue;
                    }
                    let mut p = centre;
                    p[axis] += side * size[axis] / 2.0;
                    p[u] += (i as f32 / nu as f32 - 0.5) * size[u];
                    p[v] += (j as f32 / nv as f32 - 0.5) * size[v];
                    let mut n = [0.0; 3];
                    n[axis] = side;
                    let stripe = ((i / 5 + j / 9) % 2) as u8;
                    let face = (axis * 2 + (side > 0.0) as usize) as u8;
                    points.push(p);
                    normals.push(n);
                    colors.push([40 + 30 * face, 200 - 150 * stripe, 60 + 25 * face]);
                }
            }
        }
    }
    let mut c = PointCloud::from_points(points);
    c.normals = Some(normals);
    c.colors = Some(colors);
    c
}

/// A horizontal plane patch (normal -y, OpenCV "up") at height `y`, `size_m` square around
/// `(x, z)`, sampled every `spacing_m`.
pub fn floor_patch(x: f32, y: f32, z: f32, size_m: f32, spacing_m: f32) -> PointCloud {
    let n = (size_m / spacing_m).round() as usize;
    let mut points = Vec::with_capacity((n + 1) * (n + 1));
    for i in 0..=n {
        for j in 0..=n {
            points.push([
                x + (i as f32 / n as f32 - 0.5) * size_m,
                y,
                z + (j as f32 / n as f32 - 0.5) * size_m,
            ]);
        }
    }
    let len = points.len();
    let mut c = PointCloud::from_points(points);
    c.normals = Some(vec![[0.0, -1.0, 0.0]; len]);
    c.colors = Some(vec![[120, 80, 50]; len]);
    c
}

/// Concatenates unorganized clouds; a channel survives only when every part has it.
pub fn concat(parts: &[PointCloud]) -> PointCloud {
    let all = |f: &dyn Fn(&PointCloud) -> bool| parts.iter().all(f);
    let mut out = PointCloud::from_points(
        parts
            .iter()
            .flat_map(|p| p.points.iter().copied())
            .collect(),
    );
    if all(&|p| p.normals.is_some()) {
        out.normals = Some(
            parts
                .iter()
                .flat_map(|p| p.normals.clone().unwrap())
                .collect(),
        );
    }
    if all(&|p| p.colors.is_some()) {
        out.colors = Some(
            parts
                .iter()
                .flat_map(|p| p.colors.clone().unwrap())
                .collect(),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_surface_lies_on_the_box_and_has_no_duplicates() {
        let c = box_surface([0.0, 0.0, 1.0], [0.07, 0.2, 0.07], 0.005);
        assert!(c.check_consistent().is_ok());
        let b = c.bounding_box().unwrap();
        assert!((b.extent()[1] - 0.2).abs() < 1e-6);
        for p in &c.points {
            let on_face = (p[0].abs() - 0.035).abs() < 1e-6
                || (p[1].abs() - 0.1).abs() < 1e-6
                || ((p[2] - 1.0).abs() - 0.035).abs() < 1e-6;
            assert!(on_face, "{p:?}");
        }
        let mut keys: Vec<[i32; 3]> = c
            .points
            .iter()
            .map(|p| p.map(|v| (v * 1e5).round() as i32))
            .collect();
        keys.sort_unstable();
        let n = keys.len();
        keys.dedup();
        assert_eq!(keys.len(), n);
    }
}

/// What a depth camera at the origin measures of a densely sampled surface `cloud` (camera
/// frame) through `k`: in each pixel a sample falls in, the nearest sample's depth on that
/// pixel's ray, with its colour, in row-major pixel order (a cloud as a crop of a depth frame).
pub fn as_seen(cloud: &PointCloud, k: &crate::rgbd::Intrinsics) -> PointCloud {
    let mut nearest = std::collections::BTreeMap::<(i64, i64), (f32, usize)>::new();
    for (i, p) in cloud.points.iter().enumerate() {
        let Some([u, v]) = k.project(*p) else {
            continue;
        };
        let key = (v.round() as i64, u.round() as i64);
        let e = nearest.entry(key).or_insert((p[2], i));
        if p[2] < e.0 {
            *e = (p[2], i);
        }
    }
    let mut out = PointCloud::from_points(
        nearest
            .iter()
            .map(|(&(v, u), &(z, _))| k.unproject(u as f32, v as f32, z))
            .collect(),
    );
    if let Some(c) = &cloud.colors {
        out.colors = Some(nearest.values().map(|&(_, i)| c[i]).collect());
    }
    out
}
