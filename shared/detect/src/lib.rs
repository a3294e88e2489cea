//! posepipe-detect: object proposals from depth alone, for frames without annotated boxes.
//!
//! On an organized depth image (one depth per pixel, OpenCV camera):
//! 1. **The supporting surface.** A seeded RANSAC plane fit on every `sample_stride`-th pixel's
//!    point, refit by least squares to its inliers. Rule for "the dominant plane under the
//!    objects": the plane with the most inliers whose normal, turned to face the camera, is
//!    within `max_tilt_deg` (default 60) of the camera's up axis (-y): a table seen from the
//!    side or obliquely from above; not a wall facing the camera (nor a table seen straight
//!    from above: raise the limit to 90 for a top-down camera). "Above" is the camera's side.
//! 2. **Object points.** Every pixel whose point lies more than `margin_m` above the plane,
//!    less than `max_height_m`, and over the plane's extent (inside the bounding rectangle of
//!    the plane's inliers in plane coordinates, grown by `extent_margin_m`).
//! 3. **Clusters.** Connected components of object pixels on the image grid (4-neighbours),
//!    two neighbours joined when their depths differ by less than `continuity_m` (plus
//!    `continuity_rel` of the depth: Kinect noise grows with range). Components are kept with
//!    at least `min_points` points and a metric size (largest side of their 3-D box) between
//!    `min_size_m` and `max_size_m`.
//!
//! Each [`Proposal`] has its 2-D box, its pixel mask and its points. A frame without valid
//! depth, without a plane or with nothing on it gives no proposals and says why
//! ([`Empty`]).

pub mod plane;

use std::collections::HashMap;

use posepipe_cloud::rgbd::Intrinsics;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use plane::Plane;

/// Intersection over union of two pixel boxes `[x, y, w, h]` (0 when both are empty), the one
/// 2-D overlap the tracker, the labels and the detection metrics use.
pub fn box_iou(a: &[i32; 4], b: &[i32; 4]) -> f64 {
    let (x0, y0) = (a[0].max(b[0]), a[1].max(b[1]));
    let (x1, y1) = (
        (a[0] + a[2]).min(b[0] + b[2]),
        (a[1] + a[3]).min(b[1] + b[3]),
    );
    let inter = ((x1 - x0).max(0) as f64) * ((y1 - y0).max(0) as f64);
    let union = (a[2] as f64 * a[3] as f64) + (b[2] as f64 * b[3] as f64) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Proposal parameters; the defaults suit a table-top at 0.5 to 2 m seen by a Kinect-class
/// camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectParams {
    /// Pixels sampled for the plane fit: every n-th row and column.
    pub sample_stride: usize,
    /// RANSAC plane hypotheses.
    pub plane_iterations: usize,
    /// Inlier distance of the plane fit (metres).
    pub plane_distance_m: f64,
    /// Largest angle between the plane's normal and the camera's up axis (degrees).
    pub max_tilt_deg: f64,
    /// Object points lie at least this far above the plane (metres).
    pub margin_m: f64,
    /// ... and at most this far (metres).
    pub max_height_m: f64,
    /// The plane's extent is grown by this much before points are kept over it (metres).
    pub extent_margin_m: f64,
    /// Depth continuity between neighbouring pixels: an absolute part (metres) ...
    pub continuity_m: f64,
    /// ... plus this fraction of the depth.
    pub continuity_rel: f64,
    /// Fewest points of a proposal.
    pub min_points: usize,
    /// Smallest and largest side of a proposal's 3-D box (metres).
    pub min_size_m: f64,
    pub max_size_m: f64,
    pub seed: u64,
}

impl Default for DetectParams {
    fn default() -> Self {
        DetectParams {
            sample_stride: 4,
            plane_iterations: 200,
            plane_distance_m: 0.01,
            max_tilt_deg: 60.0,
            margin_m: 0.01,
            max_height_m: 0.5,
            extent_margin_m: 0.02,
            continuity_m: 0.01,
            continuity_rel: 0.01,
            min_points: 300,
            min_size_m: 0.03,
            max_size_m: 0.5,
            seed: 0,
        }
    }
}

/// An organized depth frame.
#[derive(Debug, Clone, Copy)]
pub struct DepthFrame<'a> {
    pub width: u32,
    pub height: u32,
    /// One depth per pixel, row-major, in units of `depth_scale_m`; 0: no measurement.
    pub depth: &'a [u16],
    pub depth_scale_m: f32,
    pub intrinsics: Intrinsics,
}

/// One object proposal.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// `[x, y, w, h]` pixels.
    pub bbox: [i32; 4],
    /// Row-major pixel indices of its points, ascending.
    pub pixels: Vec<u32>,
    /// Its points (camera frame, metres), in `pixels` order.
    pub points: Vec<[f32; 3]>,
    /// Largest side of its 3-D box (metres).
    pub size_m: f64,
}

/// Why a frame gave no proposals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Empty {
    /// Fewer than three pixels with depth (or the image does not match its size).
    NoValidDepth,
    /// No plane facing up within the tilt limit.
    NoPlane,
    /// Nothing above the plane passed the filters.
    NothingOnSurface,
}

/// What [`propose`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub plane: Option<Plane>,
    /// Largest first.
    pub proposals: Vec<Proposal>,
    /// Why there are none (set exactly when `proposals` is empty).
    pub empty: Option<Empty>,
}

impl Detection {
    fn empty(plane: Option<Plane>, why: Empty) -> Detection {
        Detection {
            plane,
            proposals: Vec::new(),
            empty: Some(why),
        }
    }
}

/// The point of pixel `i`, if it has depth.
#[inline]
fn point(f: &DepthFrame, i: usize) -> Option<[f32; 3]> {
    let d = f.depth[i];
    (d != 0).then(|| {
        let w = f.width as usize;
        f.intrinsics
            .unproject((i % w) as f32, (i / w) as f32, d as f32 * f.depth_scale_m)
    })
}

/// Object proposals of one frame (see the crate docs for the rules).
pub fn propose(f: &DepthFrame, p: &DetectParams) -> Detection {
    let (w, h) = (f.width as usize, f.height as usize);
    if f.depth.len() != w * h || w == 0 || h == 0 {
        return Detection::empty(None, Empty::NoValidDepth);
    }
    let stride = p.sample_stride.max(1);
    let samples: Vec<[f32; 3]> = (0..h)
        .step_by(stride)
        .flat_map(|r| (0..w).step_by(stride).map(move |c| r * w + c))
        .filter_map(|i| point(f, i))
        .collect();
    if samples.len() < 3 {
        return Detection::empty(None, Empty::NoValidDepth);
    }
    let Some(plane) = plane::fit(&samples, p) else {
        return Detection::empty(None, Empty::NoPlane);
    };
    // Per pixel: its point when above the plane and over its extent.
    let above: Vec<Option<[f32; 3]>> = (0..w * h)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            point(f, i).filter(|q| {
                let d = plane.distance(q);
                d > p.margin_m && d < p.max_height_m && plane.over(q, p.extent_margin_m)
            })
        })
        .collect();
    let labels = components(&above, w, h, p);
    let mut groups: HashMap<u32, Vec<u32>> = HashMap::new();
    for (i, l) in labels.iter().enumerate() {
        if *l != u32::MAX {
            groups.entry(*l).or_default().push(i as u32);
        }
    }
    let mut proposals: Vec<Proposal> = groups
        .into_values()
        .filter(|px| px.len() >= p.min_points)
        .filter_map(|pixels| {
            let points: Vec<[f32; 3]> = pixels
                .iter()
                .map(|&i| above[i as usize].expect("labelled pixels are object points"))
                .collect();
            let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
            for q in &points {
                for k in 0..3 {
                    lo[k] = lo[k].min(q[k]);
                    hi[k] = hi[k].max(q[k]);
                }
            }
            let size_m = (0..3).map(|k| (hi[k] - lo[k]) as f64).fold(0.0, f64::max);
            if size_m < p.min_size_m || size_m > p.max_size_m {
                return None;
            }
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for &i in &pixels {
                let (x, y) = (i as usize % w, i as usize / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
            Some(Proposal {
                bbox: [
                    x0 as i32,
                    y0 as i32,
                    (x1 - x0 + 1) as i32,
                    (y1 - y0 + 1) as i32,
                ],
                pixels,
                points,
                size_m,
            })
        })
        .collect();
    // Largest first; ties by position, so the order never depends on hashing.
    proposals.sort_by(|a, b| {
        b.pixels
            .len()
            .cmp(&a.pixels.len())
            .then(a.pixels[0].cmp(&b.pixels[0]))
    });
    if proposals.is_empty() {
        return Detection::empty(Some(plane), Empty::NothingOnSurface);
    }
    Detection {
        plane: Some(plane),
        proposals,
        empty: None,
    }
}

/// Connected components of the object pixels (label per pixel, `u32::MAX` for none): union
/// of 4-neighbours whose depths agree within the continuity threshold.
fn components(above: &[Option<[f32; 3]>], w: usize, h: usize, p: &DetectParams) -> Vec<u32> {
    let mut parent: Vec<u32> = (0..(w * h) as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    let joined = |a: &[f32; 3], b: &[f32; 3]| {
        let z = a[2].max(b[2]) as f64;
        ((a[2] - b[2]).abs() as f64) < p.continuity_m + p.continuity_rel * z
    };
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let Some(a) = above[i] else { continue };
            for j in [(c + 1 < w).then(|| i + 1), (r + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
            {
                if let Some(b) = above[j] {
                    if joined(&a, &b) {
                        let (ra, rb) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                        if ra != rb {
                            // The smaller root wins: labels do not depend on visiting order.
                            let (lo, hi) = (ra.min(rb), ra.max(rb));
                            parent[hi as usize] = lo;
                        }
                    }
                }
            }
        }
    }
    (0..w * h)
        .map(|i| {
            if above[i].is_some() {
                find(&mut parent, i as u32)
            } else {
                u32::MAX
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_iou_by_hand() {
        assert_eq!(box_iou(&[0, 0, 10, 10], &[0, 0, 10, 10]), 1.0);
        assert!((box_iou(&[0, 0, 10, 10], &[5, 0, 10, 10]) - 50.0 / 150.0).abs() < 1e-12);
        assert_eq!(box_iou(&[0, 0, 10, 10], &[20, 20, 5, 5]), 0.0);
        assert_eq!(box_iou(&[0, 0, 0, 0], &[0, 0, 0, 0]), 0.0);
    }

    const K: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    /// A ray-cast depth image (mm): a table `table_y` below the camera (OpenCV: +y is down),
    /// optionally a wall at `wall_z`, and axis-aligned boxes (min, max corners) on it.
    fn render(
        table_y: Option<f64>,
        wall_z: Option<f64>,
        boxes: &[([f64; 3], [f64; 3])],
    ) -> Vec<u16> {
        let mut depth = vec![0u16; 640 * 480];
        for v in 0..480 {
            for u in 0..640 {
                let dir = [(u as f64 - 319.5) / 525.0, (v as f64 - 239.5) / 525.0, 1.0];
                let mut t = f64::INFINITY;
                if let Some(y) = table_y {
                    if dir[1] > 1e-9 {
                        let s = y / dir[1];
                        if (0.3..3.0).contains(&(s * dir[2])) {
                            t = t.min(s);
                        }
                    }
                }
                if let Some(z) = wall_z {
                    t = t.min(z);
                }
                for (lo, hi) in boxes {
                    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                    for k in 0..3 {
                        let (a, b) = (lo[k] / dir[k], hi[k] / dir[k]);
                        t0 = t0.max(a.min(b));
                        t1 = t1.min(a.max(b));
                    }
                    if t0 <= t1 && t0 > 0.0 {
                        t = t.min(t0);
                    }
                }
                if t.is_finite() {
                    depth[v * 640 + u] = (t * dir[2] * 1000.0).round() as u16;
                }
            }
        }
        depth
    }

    fn frame(depth: &[u16]) -> DepthFrame<'_> {
        DepthFrame {
            width: 640,
            height: 480,
            depth,
            depth_scale_m: 0.001,
            intrinsics: K,
        }
    }

    #[test]
    fn two_boxes_on_a_table_are_two_proposals() {
        let boxes = [
            ([-0.2, 0.2, 1.0], [-0.1, 0.3, 1.1]),
            ([0.05, 0.15, 1.2], [0.15, 0.3, 1.3]),
        ];
        let depth = render(Some(0.3), None, &boxes);
        let det = propose(&frame(&depth), &DetectParams::default());
        assert_eq!(det.empty, None);
        let plane = det.plane.unwrap();
        assert!(
            plane.tilt_deg() < 1.0 && (plane.offset - 0.3).abs() < 0.005,
            "{plane:?}"
        );
        assert_eq!(
            det.proposals.len(),
            2,
            "{:?}",
            det.proposals.iter().map(|p| p.bbox).collect::<Vec<_>>()
        );
        for p in &det.proposals {
            // Every point lies on a box, and the box's projection matches the 2-D box.
            assert!(p.points.iter().all(|q| q[1] < 0.3 - 0.009));
            assert!(p.size_m > 0.09 && p.size_m < 0.16, "{}", p.size_m);
            assert_eq!(p.pixels.len(), p.points.len());
        }
        // The near box starts at its front left edge (x = -0.2 m at z = 1 m).
        let near = det.proposals.iter().find(|p| p.points[0][0] < 0.0).unwrap();
        let [x, _, w, _] = near.bbox;
        let left = (-0.2f64 / 1.0 * 525.0 + 319.5).round() as i32;
        assert!((x - left).abs() <= 3 && w > 40, "{:?}", near.bbox);
        // Seeded: the same frame gives the same proposals.
        assert_eq!(det, propose(&frame(&depth), &DetectParams::default()));
    }

    #[test]
    fn frames_without_objects_say_why() {
        let none = vec![0u16; 640 * 480];
        assert_eq!(
            propose(&frame(&none), &Default::default()).empty,
            Some(Empty::NoValidDepth)
        );
        let bare = render(Some(0.3), None, &[]);
        let det = propose(&frame(&bare), &Default::default());
        assert_eq!(det.empty, Some(Empty::NothingOnSurface));
        assert!(det.plane.is_some() && det.proposals.is_empty());
        // A wall facing the camera is not a table.
        let wall = render(None, Some(1.5), &[]);
        assert_eq!(
            propose(&frame(&wall), &Default::default()).empty,
            Some(Empty::NoPlane)
        );
        // A size mismatch is no depth, not a panic.
        let short = DepthFrame {
            depth: &none[..10],
            ..frame(&none)
        };
        assert_eq!(
            propose(&short, &Default::default()).empty,
            Some(Empty::NoValidDepth)
        );
    }
}
