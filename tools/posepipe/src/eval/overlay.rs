//! Estimated poses drawn over the RGB frame, like the paper's qualitative figures: per object
//! the ground-truth model's 3-D box (blue), and for an estimate the predicted model's points
//! and 3-D box under it (green when the pose passes ADD(-S) < 10% of the diameter with the
//! right instance, red otherwise), labelled `truth -> predicted`.

use std::path::Path;

use anyhow::{anyhow, Context};
use nalgebra::{Matrix4, Vector4};
use plotters::prelude::*;
use posepipe_cloud::rgbd::{Intrinsics, RgbImage};

/// A model box (`min`, `size`, model frame, metres) under a `camera_from_model` pose.
pub type PosedBox = (Matrix4<f64>, [f64; 3], [f64; 3]);

/// One object to draw.
pub struct Drawn {
    /// The ground-truth model's box under the true pose.
    pub truth: Option<PosedBox>,
    /// The predicted model under the estimate: its box and (sub-sampled) points.
    pub estimate: Option<(PosedBox, Vec<[f32; 3]>)>,
    pub good: bool,
    pub label: String,
}

fn project(k: &Intrinsics, m: &Matrix4<f64>, p: [f64; 3]) -> Option<(i32, i32)> {
    let v = m * Vector4::new(p[0], p[1], p[2], 1.0);
    k.project([v[0] as f32, v[1] as f32, v[2] as f32])
        .map(|[u, v]| (u.round() as i32, v.round() as i32))
}

/// The 12 edges of a box as projected pixel segments (edges behind the camera dropped).
fn box_edges(
    k: &Intrinsics,
    m: &Matrix4<f64>,
    min: [f64; 3],
    size: [f64; 3],
) -> Vec<Vec<(i32, i32)>> {
    let corner = |i: usize| [0, 1, 2].map(|a| min[a] + if i >> a & 1 == 1 { size[a] } else { 0.0 });
    let mut out = Vec::new();
    for i in 0..8usize {
        for a in 0..3 {
            let j = i | 1 << a;
            if j != i {
                if let (Some(p), Some(q)) = (project(k, m, corner(i)), project(k, m, corner(j))) {
                    out.push(vec![p, q]);
                }
            }
        }
    }
    out
}

/// Draws `objects` over `rgb` and writes the PNG.
pub fn write(path: &Path, rgb: &RgbImage, k: &Intrinsics, objects: &[Drawn]) -> anyhow::Result<()> {
    let text = super::plots::font().is_ok();
    let (w, h) = (rgb.width, rgb.height);
    let mut buf = rgb.data.as_flattened().to_vec();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| anyhow!("{e}");
        let blue = RGBColor(40, 120, 255);
        for o in objects {
            if let Some((m, min, size)) = &o.truth {
                for seg in box_edges(k, m, *min, *size) {
                    root.draw(&PathElement::new(seg, blue.stroke_width(2)))
                        .map_err(e)?;
                }
            }
            let color = if o.good {
                RGBColor(40, 230, 60)
            } else {
                RGBColor(255, 50, 40)
            };
            let mut anchor = None;
            if let Some(((m, min, size), points)) = &o.estimate {
                for p in points {
                    if let Some(px) = project(k, m, [p[0] as f64, p[1] as f64, p[2] as f64]) {
                        root.draw_pixel(px, &color).map_err(e)?;
                    }
                }
                for seg in box_edges(k, m, *min, *size) {
                    anchor = anchor.or(Some(seg[0]));
                    root.draw(&PathElement::new(seg, color.stroke_width(2)))
                        .map_err(e)?;
                }
            }
            if text {
                let at = anchor
                    .or_else(|| o.truth.as_ref().and_then(|(m, min, _)| project(k, m, *min)))
                    .unwrap_or((4, 4));
                let at = (
                    at.0.clamp(0, w as i32 - 90),
                    (at.1 - 16).clamp(0, h as i32 - 16),
                );
                root.draw(&Text::new(
                    o.label.clone(),
                    at,
                    ("sans-serif", 15).into_font().color(&color),
                ))
                .map_err(e)?;
            }
        }
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    image::RgbImage::from_raw(w, h, buf)
        .context("frame size")?
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}
