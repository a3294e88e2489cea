//! The object in each frame of a recording: the depth proposals, the first frame's choice
//! (the proposal overlapping the user's box most, or the one nearest the image centre), then
//! in each later frame the proposal nearest the previous choice among those of about the
//! first's size (a hand-held recording moves the object across the image slowly; a
//! turntable's stays put).

use posepipe_cloud::PointCloud;
use posepipe_detect::{box_iou, propose, DepthFrame, DetectParams, Proposal};
use rayon::prelude::*;

use posepipe_cloud::rgbd;

use crate::{EnrollError, Frame};

/// A later frame's object is at most this much larger or smaller than the first's (3-D size):
/// a turning object's box changes with its side, a neighbouring object's rarely this little.
pub const SIZE_RATIO: f64 = 1.6;

/// The object as found in one frame.
#[derive(Debug, Clone)]
pub struct Found {
    pub bbox: [i32; 4],
    /// Its points (camera frame) with their colours.
    pub cloud: PointCloud,
    pub size_m: f64,
    /// The object with what surrounds it within `context_m` (the table under and around it),
    /// camera frame, with colours: what the frames are registered by.
    pub context: PointCloud,
    /// The supporting plane's normal (camera frame, pointing up).
    pub up: [f64; 3],
}

fn centre(b: &[i32; 4]) -> (f64, f64) {
    (
        b[0] as f64 + b[2] as f64 / 2.0,
        b[1] as f64 + b[3] as f64 / 2.0,
    )
}

fn dist2(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)
}

/// Each frame's proposals, or why it has none.
type Proposed<'a> = Result<
    (
        Vec<Proposal>,
        [f64; 3],
        posepipe_cloud::rgbd::RgbImage,
        posepipe_cloud::rgbd::DepthImage,
        &'a Frame,
    ),
    String,
>;

/// The object in every frame (or why not); an error when the first frame has none to choose.
pub fn objects(
    frames: &[&Frame],
    detect: &DetectParams,
    first_box: Option<[i32; 4]>,
    context_m: f64,
) -> Result<Vec<Result<Found, String>>, EnrollError> {
    let proposed: Vec<Proposed> = frames
        .par_iter()
        .map(|f| {
            let (rgb, depth) = load(f)?;
            let d = propose(
                &DepthFrame::of(&depth, f.depth_scale_m, f.intrinsics),
                detect,
            );
            match (d.plane, d.empty) {
                (Some(plane), None) => Ok((d.proposals, plane.normal, rgb, depth, *f)),
                (_, why) => Err(format!("no object proposals ({why:?})")),
            }
        })
        .collect();
    let mut out = Vec::with_capacity(frames.len());
    let mut previous: Option<([i32; 4], f64)> = None;
    let mut first_size = None;
    for (k, p) in proposed.into_iter().enumerate() {
        let chosen = p.and_then(|(props, up, rgb, depth, frame)| {
            let (w, h) = (depth.width, depth.height);
            let pick = match (k, first_box) {
                (0, Some(b)) => props
                    .iter()
                    .enumerate()
                    .map(|(i, q)| (i, box_iou(&q.bbox, &b)))
                    .filter(|(_, iou)| *iou > 0.1)
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(i, _)| i)
                    .ok_or_else(|| format!("no proposal overlaps the box {b:?}"))?,
                (0, None) => nearest(&props, (w as f64 / 2.0, h as f64 / 2.0), None)
                    .ok_or("no object proposals")?,
                _ => {
                    let (prev, _) = previous.expect("set by the first frame");
                    nearest(&props, centre(&prev), first_size)
                        .ok_or("no proposal of the object's size")?
                }
            };
            let q = &props[pick];
            let mut cloud = PointCloud::from_points(q.points.clone());
            cloud.colors = Some(q.pixels.iter().map(|&i| rgb.data[i as usize]).collect());
            let context = surroundings(q, &cloud, &rgb, &depth, frame, context_m);
            Ok(Found {
                bbox: q.bbox,
                cloud,
                size_m: q.size_m,
                context,
                up,
            })
        });
        if k == 0 {
            let f = chosen.as_ref().map_err(|reason| EnrollError::FirstFrame {
                label: frames[0].label.clone(),
                reason: reason.clone(),
            })?;
            first_size = Some(f.size_m);
        }
        if let Ok(f) = &chosen {
            previous = Some((f.bbox, f.size_m));
        }
        out.push(chosen);
    }
    Ok(out)
}

/// The object's points with every pixel's point within `context_m` of the ball around it
/// (the object alone when 0).
fn surroundings(
    q: &Proposal,
    object: &PointCloud,
    rgb: &posepipe_cloud::rgbd::RgbImage,
    depth: &posepipe_cloud::rgbd::DepthImage,
    f: &Frame,
    context_m: f64,
) -> PointCloud {
    if context_m <= 0.0 || q.points.is_empty() {
        return object.clone();
    }
    let n = q.points.len() as f64;
    let c = q.points.iter().fold([0.0f64; 3], |s, p| {
        [
            s[0] + p[0] as f64 / n,
            s[1] + p[1] as f64 / n,
            s[2] + p[2] as f64 / n,
        ]
    });
    let d2 = |p: &[f32; 3]| (0..3).map(|k| (p[k] as f64 - c[k]).powi(2)).sum::<f64>();
    let r = q.points.iter().map(d2).fold(0.0, f64::max).sqrt() + context_m;
    // The pixels that can hold such points: the box grown by the context's size on the image.
    let z = c[2].max(0.1);
    let grow = (r * f.intrinsics.fx as f64 / z).ceil() as i64;
    let [bx, by, bw, bh] = q.bbox.map(|v| v as i64);
    let (w, h) = (depth.width as i64, depth.height as i64);
    let (x0, x1) = ((bx + bw / 2 - grow).max(0), (bx + bw / 2 + grow).min(w - 1));
    let (y0, y1) = ((by + bh / 2 - grow).max(0), (by + bh / 2 + grow).min(h - 1));
    let (mut pts, mut cols) = (Vec::new(), Vec::new());
    for y in y0..=y1 {
        for x in x0..=x1 {
            let i = (y * w + x) as usize;
            let d = depth.data[i];
            if d == 0 {
                continue;
            }
            let p = f
                .intrinsics
                .unproject(x as f32, y as f32, d as f32 * f.depth_scale_m);
            if d2(&p) <= r * r {
                pts.push(p);
                cols.push(rgb.data[i]);
            }
        }
    }
    let mut out = PointCloud::from_points(pts);
    out.colors = Some(cols);
    out
}

/// Reads the colour and depth of a frame, named in the error.
fn load(f: &Frame) -> Result<(rgbd::RgbImage, rgbd::DepthImage), String> {
    let rgb = rgbd::load_color(&f.rgb).map_err(|e| e.to_string())?;
    let depth = rgbd::load_depth_png(&f.depth).map_err(|e| e.to_string())?;
    if (rgb.width, rgb.height) != (depth.width, depth.height) {
        return Err(format!(
            "{}: colour {}x{} but depth {}x{}",
            f.label, rgb.width, rgb.height, depth.width, depth.height
        ));
    }
    Ok((rgb, depth))
}

/// The proposal whose box centre is nearest `to`, among those within [`SIZE_RATIO`] of
/// `size_m` when given.
fn nearest(props: &[Proposal], to: (f64, f64), size_m: Option<f64>) -> Option<usize> {
    props
        .iter()
        .enumerate()
        .filter(|(_, q)| {
            size_m.is_none_or(|s| q.size_m <= s * SIZE_RATIO && q.size_m * SIZE_RATIO >= s)
        })
        .min_by(|a, b| dist2(centre(&a.1.bbox), to).total_cmp(&dist2(centre(&b.1.bbox), to)))
        .map(|(i, _)| i)
}

/// The table's up axis seen from a frame's camera (the camera's up, -y, when not found).
pub fn up_axis(found: &Result<Found, String>) -> [f64; 3] {
    found.as_ref().map_or([0.0, -1.0, 0.0], |f| f.up)
}
