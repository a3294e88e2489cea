//! The fused model drawn from three sides (front: the first frame's side, seen level; side:
//! a quarter turn about the up axis; top: looking down the up axis), orthographic, nearest
//! point wins, one PNG: what the recording covered and what it missed at a glance.

use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use posepipe_cloud::PointCloud;

/// Pixels of one panel's side.
pub const PANEL: u32 = 320;

/// Draws `cloud` (with its colours; grey without; points about `spacing_m` apart) from three
/// sides into an image `3 * PANEL` wide. `up` is the table's up axis and `front` the
/// direction from the object towards the first camera, both in the cloud's frame.
pub fn three_sides(cloud: &PointCloud, spacing_m: f64, up: [f64; 3], front: [f64; 3]) -> RgbImage {
    let up = Vector3::from(up).normalize();
    let f = Vector3::from(front);
    let f = (f - up * f.dot(&up))
        .try_normalize(1e-9)
        .unwrap_or_else(|| {
            // Seen from straight above: any level direction will do.
            up.cross(&Vector3::x())
                .try_normalize(1e-9)
                .unwrap_or_else(|| up.cross(&Vector3::y()).normalize())
        });
    let side = up.cross(&f);
    // (right, up, towards the viewer) per panel.
    let panels = [(side, up, f), (-f, up, side), (side, -f, up)];
    let mut img = RgbImage::from_pixel(3 * PANEL, PANEL, Rgb([40, 40, 40]));
    if cloud.is_empty() {
        return img;
    }
    let c = cloud.points.iter().fold(Vector3::zeros(), |s, p| {
        s + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }) / cloud.len() as f64;
    let radius = cloud
        .points
        .iter()
        .map(|p| (Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c).norm())
        .fold(1e-6, f64::max);
    let scale = 0.45 * PANEL as f64 / radius;
    // Each point a square as wide as the spacing, so a surface has no holes.
    let half = ((spacing_m * scale / 2.0).ceil() as i64).clamp(1, 8);
    for (k, (right, upward, toward)) in panels.iter().enumerate() {
        let mut depth = vec![f64::NEG_INFINITY; (PANEL * PANEL) as usize];
        for (i, p) in cloud.points.iter().enumerate() {
            let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c;
            let (x, y, z) = (v.dot(right), v.dot(upward), v.dot(toward));
            let col = cloud.colors.as_ref().map_or([180, 180, 180], |cs| cs[i]);
            let (u, w) = (
                (PANEL as f64 / 2.0 + x * scale) as i64,
                (PANEL as f64 / 2.0 - y * scale) as i64,
            );
            for du in -half..=half {
                for dw in -half..=half {
                    let (a, b) = (u + du, w + dw);
                    if a < 0 || b < 0 || a >= PANEL as i64 || b >= PANEL as i64 {
                        continue;
                    }
                    let at = (b as u32 * PANEL + a as u32) as usize;
                    if z > depth[at] {
                        depth[at] = z;
                        img.put_pixel(k as u32 * PANEL + a as u32, b as u32, Rgb(col));
                    }
                }
            }
        }
    }
    img
}

/// Writes [`three_sides`] as a PNG.
pub fn save_three_sides(
    path: &Path,
    cloud: &PointCloud,
    spacing_m: f64,
    up: [f64; 3],
    front: [f64; 3],
) -> Result<(), image::ImageError> {
    three_sides(cloud, spacing_m, up, front).save(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_fills_each_panel_at_its_centre() {
        let cloud = posepipe_cloud::synthetic::box_surface([0.0, 0.0, 0.0], [0.1, 0.1, 0.2], 0.004);
        let img = three_sides(&cloud, 0.004, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]);
        for k in 0..3 {
            let p = img.get_pixel(k * PANEL + PANEL / 2, PANEL / 2);
            assert_ne!(p.0, [40, 40, 40], "panel {k}");
            assert_eq!(
                img.get_pixel(k * PANEL + 2, 2).0,
                [40, 40, 40],
                "panel {k} corner"
            );
        }
        // Tall in front, square from the top.
        let tall = |k: u32| {
            (0..PANEL)
                .filter(|&y| img.get_pixel(k * PANEL + PANEL / 2, y).0 != [40, 40, 40])
                .count()
        };
        assert!(tall(0) > tall(2) * 3 / 2, "{} {}", tall(0), tall(2));
    }
}
