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
//!    `continuity_rel` of the depth: Kinect noise grows with range). Objects standing
//!    against each other are depth-continuous where they touch; the valley their surfaces
//!    form there (a concave crease, which no convex object has) is taken out of the object
//!    pixels first so that they part (`crease_arm_px`, `crease_depth`; [`crease`]). Where
//!    the crease was found in part, its gaps leave the two joined by strips a few pixels
//!    wide; near a crease, strips narrower than twice `bridge_px` join nothing (an opening
//!    of the mask there, every pixel then grown back to the part it continues; two parts so
//!    parted are one again when one of them is not resting on the surface as step 5 says
//!    or together they are within `merge_growth` of the larger; [`bridge`]). Two touching
//!    faces that are level with each other (two boxes side by side, flush) show no crease
//!    and stay one.
//! 4. **Fragments joined.** Missing depth (a can's specular side, a dark label) splits one
//!    object into pieces, and so does a surface seen at a grazing angle (a flat box's top
//!    face parts from its front face: neighbouring pixels there differ in depth as at an
//!    occluding edge). Two components are one object when either their 3-D boxes are within
//!    `merge_gap_m` (pieces of one surface), they overlap in the image (by at least
//!    `merge_overlap` of the smaller box) and together are at most `merge_growth` times the
//!    larger's size (the diagonal of the 3-D box: two objects at right angles share a
//!    largest side), unless both rest on the surface and meet across a depth jump at their
//!    sides (one stands in front of the other: a turned object's 3-D box can hold a smaller
//!    one's before it); or the upper one in the image is a top face of the lower: within
//!    `top_face_gap_m` of it in 3-D, sitting on it (columns shared by half the narrower, rows
//!    touching), level (its heights above the plane within `top_face_m` of each other) and
//!    as high as the lower one's top (within `top_face_m`). An object beside, behind or in
//!    front of another fails these. Then, once those are whole, a part held off the surface
//!    (its lowest points `attached_above_m` above it: a mug's handle, parted from the body
//!    by the hole) joins a part at least three times its size that it touches (3-D boxes
//!    within `merge_gap_m`, 2-D boxes within 2 pixels) and barely enlarges (`merge_growth`).
//! 5. **Resting on the surface.** An object stands on the plane: its lowest points (the 5th
//!    percentile of heights) within `support_m` of it, unless its bottom edge is hidden by a
//!    nearer object point just below it in the image (an object behind another). A piece of
//!    furniture, a window sill or shelf above the table's level is not an object on it.
//! 6. Components are kept with at least `min_points` points and a metric size (largest side
//!    of their 3-D box) between `min_size_m` and `max_size_m`.
//! 7. **Down to the surface.** Below each kept object's bottom edge, the pixels between
//!    `margin_m` and 2 mm above the plane that continue it in depth are its lowest
//!    millimetres: they join its points and its box (an annotated box reaches the table).
//!
//! Each [`Proposal`] has its 2-D box, its pixel mask and its points. A frame without valid
//! depth, without a plane or with nothing on it gives no proposals and says why
//! ([`Empty`]).

pub mod bridge;
pub mod crease;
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
    /// Fragments: the overlap of their 2-D boxes (of the smaller's area), ...
    pub merge_overlap: f64,
    /// ... the largest gap between their 3-D boxes (metres), ...
    pub merge_gap_m: f64,
    /// ... and how much larger than the larger fragment the whole may be (3-D box diagonal).
    pub merge_growth: f64,
    /// A top face seen at a grazing angle: level, and as high as its object, within this
    /// (metres), ...
    pub top_face_m: f64,
    /// ... and this near it (the gap between their 3-D boxes, metres).
    pub top_face_gap_m: f64,
    /// An object's lowest points lie within this height of the plane (metres).
    pub support_m: f64,
    /// A part whose lowest points (1st percentile) are this far above the plane, touching
    /// another part, is attached to it (a handle) when the whole stays within `merge_growth`
    /// (metres).
    pub attached_above_m: f64,
    /// Concave creases (objects standing against each other): the arm of the test, pixels
    /// to either side (even; below 2: no crease test) ...
    pub crease_arm_px: usize,
    /// ... and how far behind the arms' chord a pixel lies, over half the chord, to be in a
    /// crease (0.4: surfaces turning by about 44 degrees).
    pub crease_depth: f64,
    /// Near a crease, strips this narrow (pixels on either side of their middle; 0: none)
    /// join nothing to anything: the bridges a crease found with gaps leaves.
    pub bridge_px: usize,
    pub seed: u64,
}

impl DetectParams {
    /// The largest depth difference (metres) of two neighbouring points of one surface at
    /// depth `z_m`: the continuity rule of step 3.
    pub fn continuity_step_m(&self, z_m: f64) -> f64 {
        self.continuity_m + self.continuity_rel * z_m
    }

    /// Whether two depths (metres) are one surface under the continuity rule.
    pub(crate) fn continuous(&self, a: f32, b: f32) -> bool {
        ((a - b).abs() as f64) < self.continuity_step_m(a.max(b) as f64)
    }
}

impl Default for DetectParams {
    fn default() -> Self {
        DetectParams {
            sample_stride: 4,
            plane_iterations: 200,
            plane_distance_m: 0.01,
            max_tilt_deg: 60.0,
            margin_m: 0.006,
            max_height_m: 0.5,
            extent_margin_m: 0.02,
            continuity_m: 0.01,
            continuity_rel: 0.01,
            min_points: 300,
            min_size_m: 0.03,
            max_size_m: 0.5,
            merge_overlap: 0.25,
            merge_gap_m: 0.01,
            merge_growth: 1.25,
            top_face_m: 0.02,
            top_face_gap_m: 0.03,
            support_m: 0.04,
            attached_above_m: 0.015,
            crease_arm_px: 6,
            crease_depth: 0.4,
            bridge_px: 2,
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

impl<'a> DepthFrame<'a> {
    /// A loaded depth image with its scale and camera.
    pub fn of(
        depth: &'a posepipe_cloud::rgbd::DepthImage,
        depth_scale_m: f32,
        intrinsics: Intrinsics,
    ) -> DepthFrame<'a> {
        DepthFrame {
            width: depth.width,
            height: depth.height,
            depth: &depth.data,
            depth_scale_m,
            intrinsics,
        }
    }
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
    // Pixels in a crease between touching objects are not object points: the objects part.
    let creased = crease::creases(f, &above, p);
    let above: Vec<Option<[f32; 3]>> = above
        .into_iter()
        .zip(&creased)
        .map(|(q, &c)| q.filter(|_| !c))
        .collect();
    let (labels, parted) = bridge::labels(&above, &creased, w, h, p);
    let mut groups: HashMap<u32, Vec<u32>> = HashMap::new();
    for (i, l) in labels.iter().enumerate() {
        if *l != u32::MAX {
            groups.entry(*l).or_default().push(i as u32);
        }
    }
    // Pieces too small to matter alone or as a fragment are left out before the pairwise
    // merge (a frame has thousands of specks).
    let mut parts: Vec<(u32, Part)> = groups
        .into_iter()
        .filter(|(_, px)| px.len() >= p.min_points / 8)
        .map(|(l, pixels)| (l, Part::new(pixels, &above, w, &plane)))
        .collect();
    // Ascending first pixel: the merge order, and so its outcome, never depends on hashing.
    parts.sort_by_key(|(_, part)| part.pixels[0]);
    let mut parts = bridge::rejoin(parts, &parted, p, |part| {
        supported(part, &plane, &above, &labels, w, h, p)
    });
    let outlines = Outlines::of(&mut parts, &above, w, p);
    let parts = merge_fragments(parts, p, &outlines);
    let mut proposals: Vec<Proposal> = parts
        .into_iter()
        .filter(|part| part.pixels.len() >= p.min_points)
        .filter(|part| part.size_m() >= p.min_size_m && part.size_m() <= p.max_size_m)
        .filter(|part| supported(part, &plane, &above, &labels, w, h, p))
        .map(|mut part| {
            let size_m = part.size_m();
            down_to_surface(&mut part, f, &plane, &labels, p);
            let mut pixels = part.pixels;
            pixels.sort_unstable();
            let points = pixels
                .iter()
                .map(|&i| point(f, i as usize).expect("a proposal's pixels have depth"))
                .collect();
            Proposal {
                bbox: part.bbox,
                pixels,
                points,
                size_m,
            }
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

/// A component on its way to a proposal.
struct Part {
    pixels: Vec<u32>,
    /// 3-D box corners (metres).
    lo: [f32; 3],
    hi: [f32; 3],
    /// `[x, y, w, h]` pixels.
    bbox: [i32; 4],
    /// 5th and 95th percentile of its heights above the plane (metres).
    low_m: f64,
    high_m: f64,
    /// 1st percentile of its heights: how near it reaches the surface (metres).
    bottom_m: f64,
    /// The frame's parts (before the fragments are joined) it is made of: see [`Outlines`].
    ids: Vec<u32>,
}

impl Part {
    fn new(pixels: Vec<u32>, above: &[Option<[f32; 3]>], w: usize, plane: &Plane) -> Part {
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        let mut heights = Vec::with_capacity(pixels.len());
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for &i in &pixels {
            let q = above[i as usize].expect("labelled pixels are object points");
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
            heights.push(plane.distance(&q));
            let (x, y) = (i as usize % w, i as usize / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        let n = heights.len();
        let bottom_m = *heights.select_nth_unstable_by(n / 100, f64::total_cmp).1;
        let low_m = *heights.select_nth_unstable_by(n / 20, f64::total_cmp).1;
        let high_m = *heights
            .select_nth_unstable_by((n * 19 / 20).min(n - 1), f64::total_cmp)
            .1;
        Part {
            pixels,
            lo,
            hi,
            bbox: [
                x0 as i32,
                y0 as i32,
                (x1 - x0 + 1) as i32,
                (y1 - y0 + 1) as i32,
            ],
            low_m,
            high_m,
            bottom_m,
            ids: Vec::new(),
        }
    }

    /// Largest side of the 3-D box (metres).
    fn size_m(&self) -> f64 {
        (0..3)
            .map(|k| (self.hi[k] - self.lo[k]) as f64)
            .fold(0.0, f64::max)
    }

    /// Diagonal of the 3-D box (metres).
    fn diagonal_m(&self) -> f64 {
        (0..3)
            .map(|k| ((self.hi[k] - self.lo[k]) as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Largest side and diagonal of the 3-D box of both.
    fn union_m(&self, o: &Part) -> (f64, f64) {
        let sides = (0..3).map(|k| (self.hi[k].max(o.hi[k]) - self.lo[k].min(o.lo[k])) as f64);
        let (max, sq) = sides.fold((0.0, 0.0), |(m, s), d| (f64::max(m, d), s + d * d));
        (max, sq.sqrt())
    }

    /// The gap between the 3-D boxes (metres; 0 when they overlap).
    fn gap_m(&self, o: &Part) -> f64 {
        (0..3)
            .map(|k| {
                let g = (o.lo[k] - self.hi[k]).max(self.lo[k] - o.hi[k]).max(0.0) as f64;
                g * g
            })
            .sum::<f64>()
            .sqrt()
    }

    /// Whether one 2-D box sits on the other: they share columns over half the narrower
    /// one's width, and their rows touch (within 2 pixels).
    fn stacked(&self, o: &Part) -> bool {
        let [a, b] = [self.bbox, o.bbox];
        let shared = ((a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0])).max(0);
        let row_gap = (a[1].max(b[1]) - (a[1] + a[3]).min(b[1] + b[3])).max(0);
        shared * 2 >= a[2].min(b[2]) && row_gap <= 2
    }

    /// Whether the 2-D boxes overlap or are at most `px` pixels apart.
    fn adjacent(&self, o: &Part, px: i32) -> bool {
        let [a, b] = [self.bbox, o.bbox];
        let gap_x = (a[0].max(b[0]) - (a[0] + a[2]).min(b[0] + b[2])).max(0);
        let gap_y = (a[1].max(b[1]) - (a[1] + a[3]).min(b[1] + b[3])).max(0);
        gap_x <= px && gap_y <= px
    }

    /// Area of the 2-D boxes' intersection over the smaller box's.
    fn overlap(&self, o: &Part) -> f64 {
        let [a, b] = [self.bbox, o.bbox];
        let iw = ((a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0])).max(0) as f64;
        let ih = ((a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1])).max(0) as f64;
        let smaller = (a[2] as f64 * a[3] as f64).min(b[2] as f64 * b[3] as f64);
        if smaller > 0.0 {
            iw * ih / smaller
        } else {
            0.0
        }
    }

    fn absorb(&mut self, o: Part) {
        for k in 0..3 {
            self.lo[k] = self.lo[k].min(o.lo[k]);
            self.hi[k] = self.hi[k].max(o.hi[k]);
        }
        let (x0, y0) = (self.bbox[0].min(o.bbox[0]), self.bbox[1].min(o.bbox[1]));
        let x1 = (self.bbox[0] + self.bbox[2]).max(o.bbox[0] + o.bbox[2]);
        let y1 = (self.bbox[1] + self.bbox[3]).max(o.bbox[1] + o.bbox[3]);
        self.bbox = [x0, y0, x1 - x0, y1 - y0];
        // Percentiles of the whole without a pass over its points: close enough for the
        // next merge and the support test (which looks at the points again).
        self.low_m = self.low_m.min(o.low_m);
        self.high_m = self.high_m.max(o.high_m);
        self.bottom_m = self.bottom_m.min(o.bottom_m);
        self.pixels.extend(o.pixels);
        self.ids.extend(o.ids);
    }
}

/// The largest share of its body's pixels an attached part has (a handle is a small part of
/// its mug; an object half hidden behind another is not).
const ATTACHED_SHARE: f64 = 0.35;

/// How long a stretch of outline two parts meet along across a depth jump, in the smaller
/// one's sides (the square root of its pixels), makes one stand in front of the other.
const OCCLUDING_SHARE: f64 = 0.2;

/// Where the frame's parts meet in the image across a depth jump at their sides: an object
/// standing in front of another meets it so down both its sides, where the pieces of one
/// object parted by missing depth meet across pixels with no depth, and a part of an object
/// seen over another part of it (a bowl's front rim over its inside, a cap's crown over its
/// brim) meets it along the top of its outline.
struct Outlines {
    /// Per pair of part ids (ascending): pixels side by side in a row, one in each, whose
    /// depths jump.
    jumps: HashMap<(u32, u32), u32>,
}

impl Outlines {
    /// Numbers `parts` (their `ids`) and counts their jumps.
    fn of(parts: &mut [Part], above: &[Option<[f32; 3]>], w: usize, p: &DetectParams) -> Outlines {
        let mut owner = vec![u32::MAX; above.len()];
        for (k, part) in parts.iter_mut().enumerate() {
            part.ids = vec![k as u32];
            for &i in &part.pixels {
                owner[i as usize] = k as u32;
            }
        }
        let mut jumps: HashMap<(u32, u32), u32> = HashMap::new();
        for part in parts.iter() {
            for &i in &part.pixels {
                let i = i as usize;
                if i % w + 1 == w {
                    continue;
                }
                let (a, b) = (owner[i], owner[i + 1]);
                if b == u32::MAX || b == a {
                    continue;
                }
                let z = above[i].expect("a part's pixels are object points")[2];
                if above[i + 1].is_some_and(|q| !p.continuous(z, q[2])) {
                    *jumps.entry((a.min(b), a.max(b))).or_default() += 1;
                }
            }
        }
        Outlines { jumps }
    }

    /// Whether one of `a` and `b` stands in front of the other: they meet across a depth jump
    /// at their sides along more than `OCCLUDING_SHARE` of the smaller one's side.
    fn occluding(&self, a: &Part, b: &Part) -> bool {
        let n: u32 = a
            .ids
            .iter()
            .flat_map(|&x| b.ids.iter().map(move |&y| (x.min(y), x.max(y))))
            .filter_map(|k| self.jumps.get(&k))
            .sum();
        let side = (a.pixels.len().min(b.pixels.len()) as f64).sqrt();
        n as f64 > OCCLUDING_SHARE * side
    }
}

/// Joins the fragments of one object (see the crate docs, step 4) until no pair qualifies.
fn merge_fragments(parts: Vec<Part>, p: &DetectParams, outlines: &Outlines) -> Vec<Part> {
    let top_face_of = |top: &Part, body: &Part| {
        top.gap_m(body) <= p.top_face_gap_m
            && top.bbox[1] < body.bbox[1]
            && top.stacked(body)
            && top.high_m - top.low_m <= p.top_face_m
            && (top.high_m - body.high_m).abs() <= p.top_face_m
    };
    let fragments = |a: &Part, b: &Part| {
        let (side, diagonal) = a.union_m(b);
        let pieces = a.gap_m(b) <= p.merge_gap_m
            && a.overlap(b) >= p.merge_overlap
            && diagonal <= p.merge_growth * a.diagonal_m().max(b.diagonal_m())
            // Two objects both standing on the surface, one in front of the other, are two
            // even where the turned one's 3-D box holds the other's.
            && !(outlines.occluding(a, b) && a.low_m <= p.support_m && b.low_m <= p.support_m);
        side <= p.max_size_m && (pieces || top_face_of(a, b) || top_face_of(b, a))
    };
    // A part held off the surface (a mug's handle, parted from its body by the hole) beside
    // a much larger part it touches and barely enlarges. Joined only once the fragments are
    // whole: a body grown by its handle must not then reach a neighbour.
    let attached_to = |part: &Part, body: &Part| {
        let (side, diagonal) = part.union_m(body);
        part.bottom_m > p.attached_above_m
            && (part.pixels.len() as f64) <= ATTACHED_SHARE * body.pixels.len() as f64
            && part.gap_m(body) <= p.merge_gap_m
            && part.adjacent(body, 2)
            && side <= p.max_size_m
            && diagonal <= p.merge_growth * body.diagonal_m()
    };
    let parts = merge_while(parts, fragments);
    merge_while(parts, |a, b| attached_to(a, b) || attached_to(b, a))
}

/// Joins pairs of `parts` for which `one_object` holds until no pair does (the first pair in
/// order each time, so the outcome depends only on the parts' order).
fn merge_while(mut parts: Vec<Part>, one_object: impl Fn(&Part, &Part) -> bool) -> Vec<Part> {
    let mut merged = true;
    while merged {
        merged = false;
        'pairs: for i in 0..parts.len() {
            for j in i + 1..parts.len() {
                if one_object(&parts[i], &parts[j]) {
                    let b = parts.swap_remove(j);
                    parts[i].absorb(b);
                    merged = true;
                    break 'pairs;
                }
            }
        }
    }
    parts
}

/// Whether `part` rests on the plane (see the crate docs, step 5): its 5th-percentile height
/// within `support_m`, or a third of its bottom edge's columns hidden by a nearer object
/// point within 4 pixels below.
fn supported(
    part: &Part,
    plane: &Plane,
    above: &[Option<[f32; 3]>],
    labels: &[u32],
    w: usize,
    h: usize,
    p: &DetectParams,
) -> bool {
    let mut heights: Vec<f64> = part
        .pixels
        .iter()
        .filter_map(|&i| above[i as usize])
        .map(|q| plane.distance(&q))
        .collect();
    let k = heights.len() / 20;
    if *heights.select_nth_unstable_by(k, f64::total_cmp).1 <= p.support_m {
        return true;
    }
    let own: std::collections::HashSet<u32> =
        part.pixels.iter().map(|&i| labels[i as usize]).collect();
    let (x0, cols) = (part.bbox[0] as usize, part.bbox[2] as usize);
    // Per column: the lowest pixel in the image and its depth.
    let mut bottom: Vec<Option<(usize, f32)>> = vec![None; cols];
    for &i in &part.pixels {
        let (x, y) = (i as usize % w, i as usize / w);
        let z = above[i as usize].map_or(0.0, |q| q[2]);
        let slot = &mut bottom[x - x0];
        if slot.is_none_or(|(by, _)| y > by) {
            *slot = Some((y, z));
        }
    }
    let hidden = bottom
        .iter()
        .enumerate()
        .filter_map(|(c, b)| b.map(|(y, z)| (x0 + c, y, z)))
        .filter(|&(x, y, z)| {
            let step = p.continuity_step_m(z as f64);
            (y + 1..(y + 5).min(h)).any(|r| {
                let j = r * w + x;
                !own.contains(&labels[j]) && above[j].is_some_and(|q| ((z - q[2]) as f64) > step)
            })
        })
        .count();
    hidden * 3 > cols
}

/// Rows below an object's bottom edge searched for the rest of it, down to the surface.
const RIM_ROWS: usize = 12;

/// Adds to `part` the pixels under its bottom edge, column by column, that lead down to the
/// surface (between `margin_m` and 2 mm above it, depth-continuous, no other object's): the
/// object's lowest millimetres, which the margin left out of its points and its box.
fn down_to_surface(
    part: &mut Part,
    f: &DepthFrame,
    plane: &Plane,
    labels: &[u32],
    p: &DetectParams,
) {
    let (w, h) = (f.width as usize, f.height as usize);
    let (x0, cols) = (part.bbox[0] as usize, part.bbox[2] as usize);
    let mut bottom: Vec<Option<usize>> = vec![None; cols];
    for &i in &part.pixels {
        let (x, y) = (i as usize % w, i as usize / w);
        let slot = &mut bottom[x - x0];
        if slot.is_none_or(|by| y > by) {
            *slot = Some(y);
        }
    }
    let mut added = Vec::new();
    for (c, y) in bottom.iter().enumerate() {
        let Some(y) = *y else { continue };
        let x = x0 + c;
        let Some(mut last) = point(f, y * w + x) else {
            continue;
        };
        for r in y + 1..(y + 1 + RIM_ROWS).min(h) {
            let j = r * w + x;
            let Some(q) = point(f, j) else { break };
            let d = plane.distance(&q);
            let step = p.continuity_step_m(q[2] as f64);
            if labels[j] != u32::MAX
                || d > p.margin_m
                || d < 0.002
                || ((q[2] - last[2]).abs() as f64) > step
            {
                break;
            }
            added.push(j as u32);
            last = q;
        }
    }
    for &j in &added {
        let (x, y) = ((j as usize % w) as i32, (j as usize / w) as i32);
        let [bx, by, bw, bh] = part.bbox;
        let (x1, y1) = ((bx + bw).max(x + 1), (by + bh).max(y + 1));
        let (nx, ny) = (bx.min(x), by.min(y));
        part.bbox = [nx, ny, x1 - nx, y1 - ny];
    }
    part.pixels.extend(added);
}

/// Connected components of the object pixels that `include` keeps (label per pixel,
/// `u32::MAX` for none): union of 4-neighbours whose depths agree within the continuity
/// threshold. With each label (a pixel index), its component's size (by pixel index).
fn components(
    above: &[Option<[f32; 3]>],
    w: usize,
    h: usize,
    p: &DetectParams,
    include: impl Fn(usize) -> bool,
) -> (Vec<u32>, Vec<u32>) {
    let point = |i: usize| above[i].filter(|_| include(i));
    let mut parent: Vec<u32> = (0..(w * h) as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    let joined = |a: &[f32; 3], b: &[f32; 3]| p.continuous(a[2], b[2]);
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let Some(a) = point(i) else { continue };
            for j in [(c + 1 < w).then(|| i + 1), (r + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
            {
                if let Some(b) = point(j) {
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
    let mut sizes = vec![0u32; w * h];
    let labels = (0..w * h)
        .map(|i| {
            if point(i).is_some() {
                let l = find(&mut parent, i as u32);
                sizes[l as usize] += 1;
                l
            } else {
                u32::MAX
            }
        })
        .collect();
    (labels, sizes)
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
            // Every point lies on a box (down to 2 mm above the table), and the box's
            // projection matches the 2-D box.
            assert!(p.points.iter().all(|q| q[1] < 0.3 - 0.0015));
            assert!(p.size_m > 0.09 && p.size_m < 0.16, "{}", p.size_m);
            assert_eq!(p.pixels.len(), p.points.len());
        }
        // The near box starts at its front left edge (x = -0.2 m at z = 1 m).
        let near = det.proposals.iter().find(|p| p.points[0][0] < 0.0).unwrap();
        let [x, y, w, h] = near.bbox;
        let left = (-0.2f64 / 1.0 * 525.0 + 319.5).round() as i32;
        assert!((x - left).abs() <= 3 && w > 40, "{:?}", near.bbox);
        // ... and reaches down to where it stands on the table (y = 0.3 m at z = 1 m), not
        // only to the margin above it.
        let contact = (0.3f64 / 1.0 * 525.0 + 239.5).round() as i32;
        // It ends at 2 mm above the table, row 395; the margin alone would stop it at 6 mm,
        // row 393.
        assert!(
            (y + h - 1 - contact).abs() <= 2,
            "{:?} vs row {contact}",
            near.bbox
        );
        // Seeded: the same frame gives the same proposals.
        assert_eq!(det, propose(&frame(&depth), &DetectParams::default()));
    }

    fn boxes_of(det: &Detection) -> Vec<[i32; 4]> {
        det.proposals.iter().map(|p| p.bbox).collect()
    }

    #[test]
    fn an_object_split_by_missing_depth_is_one_proposal() {
        // A box crossed by a slanted band without depth (a specular highlight): two pieces
        // whose boxes overlap, one object.
        let mut depth = render(Some(0.3), None, &[([-0.1, 0.1, 1.0], [0.0, 0.3, 1.1])]);
        for v in 0..480 {
            let u0 = 270 + (v as i32 - 290) / 3;
            for u in u0..u0 + 4 {
                if (0..640).contains(&u) {
                    depth[v * 640 + u as usize] = 0;
                }
            }
        }
        let det = propose(&frame(&depth), &DetectParams::default());
        let found = boxes_of(&det);
        assert_eq!(found.len(), 1, "{found:?}");
        // The whole front face: x from -0.1 to 0 m at 1 m (columns 267 to 319).
        let [x, _, w, _] = found[0];
        assert!(x <= 268 && x + w >= 318, "{found:?}");
        // Without the merge the pieces stay apart.
        let apart = DetectParams {
            merge_overlap: 2.0,
            ..Default::default()
        };
        assert_eq!(propose(&frame(&depth), &apart).proposals.len(), 2);
    }

    #[test]
    fn only_objects_resting_on_the_surface_are_proposed() {
        // A box on the table, one floating 15 cm above it (a shelf's contents), and one on the
        // table behind a taller box in front of it, which hides its bottom.
        let boxes = [
            ([-0.3, 0.2, 1.0], [-0.2, 0.3, 1.1]),
            ([0.1, 0.05, 1.2], [0.2, 0.15, 1.3]),
            ([-0.05, 0.1, 1.0], [0.05, 0.3, 1.05]),
            ([-0.05, 0.0, 1.3], [0.05, 0.3, 1.4]),
        ];
        let depth = render(Some(0.3), None, &boxes);
        let det = propose(&frame(&depth), &DetectParams::default());
        let found = boxes_of(&det);
        let column = |x: f64, z: f64| (x / z * 525.0 + 319.5).round() as i32;
        let has = |x0: f64, z: f64| found.iter().any(|b| (b[0] - column(x0, z)).abs() <= 3);
        assert!(has(-0.3, 1.0), "on the table: {found:?}");
        assert!(!has(0.1, 1.2), "floating: {found:?}");
        assert!(has(-0.05, 1.0), "in front: {found:?}");
        // The one behind shows above the front box only, its bottom hidden: kept.
        assert_eq!(found.len(), 3, "{found:?}");
    }

    #[test]
    fn a_top_face_joins_its_object_but_an_object_behind_does_not() {
        let plane = Plane::horizontal(0.3);
        // Heights above the plane from y (OpenCV: +y down; the table at y = 0.3).
        let part = |bbox: [i32; 4], lo: [f32; 3], hi: [f32; 3]| Part {
            pixels: vec![0],
            lo,
            hi,
            bbox,
            low_m: plane.distance(&[0.0, hi[1], 1.0]),
            high_m: plane.distance(&[0.0, lo[1], 1.0]),
            bottom_m: plane.distance(&[0.0, hi[1], 1.0]),
            ids: vec![bbox[1] as u32],
        };
        let p = DetectParams::default();
        // A flat box's front face (5 cm high) and its top face seen at a grazing angle: the
        // top face level at the front face's top, 2 cm behind it.
        let front = part([100, 220, 80, 25], [0.0, 0.25, 1.2], [0.16, 0.3, 1.21]);
        let top = part([100, 210, 80, 10], [0.0, 0.245, 1.23], [0.16, 0.255, 1.4]);
        let none = Outlines {
            jumps: HashMap::new(),
        };
        assert_eq!(merge_fragments(vec![front, top], &p, &none).len(), 1);
        // A tall thin object just behind the same front face: not level, not merged.
        let front = part([100, 220, 80, 25], [0.0, 0.25, 1.2], [0.16, 0.3, 1.21]);
        let tall = part([130, 120, 20, 100], [0.05, 0.12, 1.22], [0.08, 0.3, 1.25]);
        assert_eq!(merge_fragments(vec![front, tall], &p, &none).len(), 2);
    }

    #[test]
    fn an_object_in_front_of_a_turned_one_is_not_its_fragment() {
        // A face turned away (1.19 m at its left, 1.35 m at its right) standing on a table,
        // and a smaller one standing 5 cm in front of its middle: the turned one's 3-D box
        // holds the other's, so by boxes alone they are pieces of one object.
        let (w, h) = (120, 80);
        let plane = Plane::horizontal(0.08);
        let at = |x: usize, y: usize, z: f32| {
            let z = z as f64;
            Some([
                ((x as f64 - 60.0) / 500.0 * z) as f32,
                ((y as f64 - 40.0) / 500.0 * z) as f32,
                z as f32,
            ])
        };
        let turned = |x: usize| 1.19 + (x as f32 - 10.0) / 100.0 * 0.16;
        let in_front = |x: usize, y: usize| (50..70).contains(&x) && (40..70).contains(&y);
        let scene = |gap_instead: bool| {
            let mut above = vec![None; w * h];
            let (mut back, mut front) = (Vec::new(), Vec::new());
            for y in 10..70 {
                for x in 10..110 {
                    let i = y * w + x;
                    if in_front(x, y) {
                        // Or a piece of the turned face itself, parted by missing depth.
                        above[i] = at(x, y, if gap_instead { turned(x) } else { 1.22 });
                        front.push(i as u32);
                    } else if !(gap_instead && (x == 49 || x == 70) && y >= 40) {
                        above[i] = at(x, y, turned(x));
                        back.push(i as u32);
                    }
                }
            }
            let mut parts = vec![
                Part::new(back, &above, w, &plane),
                Part::new(front, &above, w, &plane),
            ];
            let p = DetectParams::default();
            let outlines = Outlines::of(&mut parts, &above, w, &p);
            merge_fragments(parts, &p, &outlines).len()
        };
        assert_eq!(scene(false), 2);
        assert_eq!(scene(true), 1);
    }

    #[test]
    fn objects_standing_against_each_other_part_at_their_crease() {
        // Two boxes side by side, touching: the right one 1.5 cm further back (a step in depth
        // the continuity rule joins) and 5 cm lower (its top face meets the left's front).
        let boxes = [
            ([-0.1, 0.1, 1.0], [0.0, 0.3, 1.1]),
            ([0.0, 0.15, 1.015], [0.1, 0.3, 1.1]),
        ];
        let depth = render(Some(0.3), None, &boxes);
        let det = propose(&frame(&depth), &DetectParams::default());
        let found = boxes_of(&det);
        assert_eq!(found.len(), 2, "{found:?}");
        // Each about its own box: the left one ends, the right one starts, at the column of
        // x = 0 (319.5).
        let (left, right) = if found[0][0] < found[1][0] {
            (found[0], found[1])
        } else {
            (found[1], found[0])
        };
        assert!((left[0] + left[2] - 320).abs() <= 3, "{found:?}");
        assert!((right[0] - 320).abs() <= 3, "{found:?}");
        // Without the crease test they are one.
        let no_creases = DetectParams {
            crease_arm_px: 0,
            ..DetectParams::default()
        };
        assert_eq!(propose(&frame(&depth), &no_creases).proposals.len(), 1);
    }

    #[test]
    fn a_handle_off_the_table_joins_its_body_but_an_object_beside_does_not() {
        // A body and, beside it and 4 cm behind its front, a small part 2 cm above the table
        // (a handle: its hole parts it from the body in depth).
        let body = ([-0.1, 0.1, 1.0], [0.0, 0.3, 1.1]);
        let handle = ([0.0, 0.2, 1.04], [0.03, 0.28, 1.06]);
        let depth = render(Some(0.3), None, &[body, handle]);
        let found = boxes_of(&propose(&frame(&depth), &DetectParams::default()));
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0][0] + found[0][2] > 330, "{found:?}");
        let apart = DetectParams {
            attached_above_m: f64::INFINITY,
            ..DetectParams::default()
        };
        assert_eq!(propose(&frame(&depth), &apart).proposals.len(), 2);
        // The same part standing on the table is an object of its own.
        let beside = ([0.0, 0.2, 1.04], [0.03, 0.3, 1.06]);
        let depth = render(Some(0.3), None, &[body, beside]);
        let found = boxes_of(&propose(&frame(&depth), &DetectParams::default()));
        assert_eq!(found.len(), 2, "{found:?}");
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
