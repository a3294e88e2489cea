//! Concave creases: where two objects standing against each other meet, their surfaces form a
//! valley that no single convex object has. Depth there is continuous (the objects touch), so
//! the components of step 3 would join them; a pixel in such a valley is taken out of the
//! object points so that they part.
//!
//! The test, per object pixel and per image direction (row, column and both diagonals): the
//! points `crease_arm_px` pixels to either side, `L` and `R`, reached over object points
//! whose depths stay within two continuity steps of the pixel's, and the pixel's own point
//! `C`, all from smoothed depth (Kinect noise would otherwise make every surface look
//! creased).
//! `C` is in a valley when it lies behind the chord `LR` (away from the camera) by more than
//! `crease_depth` times half the chord: for two planes meeting at an angle, a turn of about
//! 2·atan(crease_depth) between them. Convex edges (a box's corners) lie in front of their
//! chord, and a smooth concave surface (a bowl's inside) bends too little over an arm.

use rayon::prelude::*;

use crate::{DepthFrame, DetectParams};

/// How far in depth an arm may reach from its pixel, in continuity steps.
const ARM_REACH: f64 = 2.0;

/// Per pixel: whether it lies in a concave crease between object points (`above`).
///
/// The test runs on 2 x 2 blocks (a quarter of the work; a crease is two pixels wide): a
/// block's depth is its object points' mean when they are one surface, then smoothed over
/// its 3 x 3 neighbourhood of depth-continuous blocks (6 x 6 pixels).
pub fn creases(f: &DepthFrame, above: &[Option<[f32; 3]>], p: &DetectParams) -> Vec<bool> {
    let (w, h) = (f.width as usize, f.height as usize);
    let arm = (p.crease_arm_px / 2) as isize;
    if arm == 0 || w < 2 || h < 2 {
        return vec![false; w * h];
    }
    let (bw, bh) = (w / 2, h / 2);
    let block: Vec<Option<f32>> = (0..bw * bh)
        .into_par_iter()
        .with_min_len(1024)
        .map(|b| {
            let (x, y) = (2 * (b % bw), 2 * (b / bw));
            let zs = [
                y * w + x,
                y * w + x + 1,
                (y + 1) * w + x,
                (y + 1) * w + x + 1,
            ]
            .map(|i| above[i].map(|q| q[2]));
            let (mut lo, mut hi, mut sum, mut n) = (f32::MAX, f32::MIN, 0.0, 0);
            for z in zs.into_iter().flatten() {
                (lo, hi, sum, n) = (lo.min(z), hi.max(z), sum + z, n + 1);
            }
            (n > 0 && p.continuous(lo, hi)).then(|| sum / n as f32)
        })
        .collect();
    let smooth: Vec<Option<f32>> = (0..bw * bh)
        .into_par_iter()
        .with_min_len(1024)
        .map(|b| {
            let centre = block[b]?;
            let (x, y) = (b % bw, b / bw);
            let (mut sum, mut n) = (0.0, 0);
            for r in y.saturating_sub(1)..(y + 2).min(bh) {
                for c in x.saturating_sub(1)..(x + 2).min(bw) {
                    if let Some(z) = block[r * bw + c].filter(|&z| p.continuous(z, centre)) {
                        (sum, n) = (sum + z, n + 1);
                    }
                }
            }
            Some(sum / n as f32)
        })
        .collect();
    // A block's point: its depth at the block's centre pixel.
    let point = |b: usize| {
        smooth[b].map(|d| {
            let (x, y) = (2 * (b % bw) as u32, 2 * (b / bw) as u32);
            f.intrinsics.unproject(x as f32 + 0.5, y as f32 + 0.5, d)
        })
    };
    // The block `arm` steps from (x, y) along (dx, dy), if every block on the way has depth
    // within `ARM_REACH` continuity steps of the centre's: an arm across an occluding edge
    // tests nothing, one down a side seen at a grazing angle (steps beyond the continuity
    // rule, into the valley at its foot) still does.
    let walk = |x: usize, y: usize, dx: isize, dy: isize| -> Option<usize> {
        let (mut cx, mut cy) = (x as isize, y as isize);
        let centre = smooth[y * bw + x]?;
        for _ in 0..arm {
            (cx, cy) = (cx + dx, cy + dy);
            if cx < 0 || cy < 0 || cx >= bw as isize || cy >= bh as isize {
                return None;
            }
            let d = smooth[cy as usize * bw + cx as usize]?;
            let step = p.continuity_step_m(d as f64);
            if ((d - centre).abs() as f64) > ARM_REACH * step {
                return None;
            }
        }
        Some(cy as usize * bw + cx as usize)
    };
    let creased: Vec<bool> = (0..bw * bh)
        .into_par_iter()
        .with_min_len(1024)
        .map(|b| {
            let Some(c) = point(b) else { return false };
            let (x, y) = (b % bw, b / bw);
            [(1, 0), (0, 1), (1, 1), (1, -1)].iter().any(|&(dx, dy)| {
                match (walk(x, y, -dx, -dy), walk(x, y, dx, dy)) {
                    (Some(l), Some(r)) => match (point(l), point(r)) {
                        (Some(l), Some(r)) => in_valley(l, c, r, p.crease_depth),
                        _ => false,
                    },
                    _ => false,
                }
            })
        })
        .collect();
    (0..w * h)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let (bx, by) = ((i % w) / 2, (i / w) / 2);
            above[i].is_some() && bx < bw && by < bh && creased[by * bw + bx]
        })
        .collect()
}

/// Whether `c` lies behind the chord `l`-`r`, seen from the camera at the origin, by more
/// than `depth` times half the chord.
fn in_valley(l: [f32; 3], c: [f32; 3], r: [f32; 3], depth: f64) -> bool {
    let sub = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let chord = sub(r, l);
    let len2 = dot(chord, chord);
    if len2 <= 0.0 {
        return false;
    }
    let mid = [
        0.5 * (l[0] + r[0]),
        0.5 * (l[1] + r[1]),
        0.5 * (l[2] + r[2]),
    ];
    let v = sub(c, mid);
    let along = dot(v, chord) / len2;
    let off = [
        v[0] - along * chord[0],
        v[1] - along * chord[1],
        v[2] - along * chord[2],
    ];
    // Behind: the offset points away from the camera (along the ray through `c`).
    dot(off, c) > 0.0 && (dot(off, off) as f64) > depth * depth * 0.25 * len2 as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_valley_is_behind_its_chord_and_a_ridge_is_not() {
        // Seen from the origin along +z: a V opening towards the camera, 90 degrees.
        let (l, c, r) = ([-0.01, 0.0, 0.99], [0.0, 0.0, 1.0], [0.01, 0.0, 0.99]);
        assert!(in_valley(l, c, r, 0.5));
        // The same V pointing at the camera: a box's edge.
        let (l, c, r) = ([-0.01, 0.0, 1.01], [0.0, 0.0, 1.0], [0.01, 0.0, 1.01]);
        assert!(!in_valley(l, c, r, 0.5));
        // A shallow valley (a bowl's inside): 0.5 mm over 1 cm arms.
        let (l, c, r) = ([-0.01, 0.0, 0.9995], [0.0, 0.0, 1.0], [0.01, 0.0, 0.9995]);
        assert!(!in_valley(l, c, r, 0.5));
    }
}
