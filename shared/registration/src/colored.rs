//! The colour side of coloured ICP (Park, Zhou and Koltun, "Colored Point Cloud Registration
//! Revisited", ICCV 2017), as Open3D's `registration_colored_icp` defines it: a point's
//! intensity is the mean of its R, G, B in [0, 1]; each target point gets the gradient of the
//! intensity on its tangent plane, fitted by least squares to its neighbours' intensity
//! differences (projected onto the plane), with the gradient held orthogonal to the normal by
//! one extra row weighted by the neighbour count. A point with fewer than 3 neighbours keeps a
//! zero gradient. [`crate::icp`] then adds, per correspondence, the photometric residual
//! (source intensity against the target's intensity extrapolated along the gradient to the
//! source point's projection) to the point-to-plane residual, weighted `1 - lambda` and
//! `lambda`.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::neighbors::{Neighbor, NeighborIndex, Search};

/// Intensity of an RGB8 colour, in [0, 1].
#[inline]
pub fn intensity(c: &[u8; 3]) -> f64 {
    (c[0] as f64 + c[1] as f64 + c[2] as f64) / (3.0 * 255.0)
}

/// Per-point intensity gradients of a cloud with normals and colours, from each point's
/// `max_nn` nearest neighbours within `radius_m` (Open3D: twice the correspondence distance,
/// 30 neighbours). `index` must index `points`.
pub fn color_gradients(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    colors: &[[u8; 3]],
    index: &NeighborIndex,
    radius_m: f32,
    max_nn: usize,
) -> Vec<[f64; 3]> {
    (0..points.len())
        .into_par_iter()
        .with_min_len(256)
        .map_init(Vec::<Neighbor>::new, |nb, k| {
            index.search(&points[k], Search::Hybrid { radius_m, max_nn }, nb);
            // Open3D needs 4 points (the point itself among them).
            if nb.len() < 4 {
                return [0.0; 3];
            }
            let p = Vector3::from(points[k].map(f64::from));
            let n = Vector3::from(normals[k].map(f64::from));
            let i0 = intensity(&colors[k]);
            let (mut ata, mut atb) = (Matrix3::zeros(), Vector3::zeros());
            let mut others = 0usize;
            for q in nb.iter().filter(|q| q.index as usize != k) {
                let j = q.index as usize;
                let v = Vector3::from(points[j].map(f64::from));
                let proj = v - (v - p).dot(&n) * n;
                let a = proj - p;
                ata += a * a.transpose();
                atb += a * (intensity(&colors[j]) - i0);
                others += 1;
            }
            // The orthogonality row: (nn - 1) n . d = 0.
            let w = others as f64;
            ata += (w * n) * (w * n).transpose();
            match ata.cholesky() {
                Some(c) => {
                    let d = c.solve(&atb);
                    [d[0], d[1], d[2]]
                }
                None => [0.0; 3],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat patch whose intensity rises along x: the gradient is that slope, in the plane.
    #[test]
    fn a_linear_ramp_has_its_slope_as_gradient() {
        let mut points = Vec::new();
        let mut colors = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (i as f32 * 0.002, j as f32 * 0.002);
                points.push([x, y, 0.5]);
                // Intensity 0.2 + 10 x (per metre), as one grey level.
                let g = ((0.2 + 10.0 * x as f64) * 255.0).round() as u8;
                colors.push([g, g, g]);
            }
        }
        let normals = vec![[0.0, 0.0, 1.0]; points.len()];
        let index = NeighborIndex::new(&points);
        let g = color_gradients(&points, &normals, &colors, &index, 0.02, 30);
        let mid = 10 * 20 + 10;
        assert!((g[mid][0] - 10.0).abs() < 0.5, "{:?}", g[mid]);
        assert!(
            g[mid][1].abs() < 0.5 && g[mid][2].abs() < 1e-6,
            "{:?}",
            g[mid]
        );
        // Too few neighbours: no gradient.
        let lone = color_gradients(
            &points[..2],
            &normals[..2],
            &colors[..2],
            &NeighborIndex::new(&points[..2]),
            0.02,
            30,
        );
        assert_eq!(lone[0], [0.0; 3]);
    }
}
