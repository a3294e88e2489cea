//! PNG plots of an evaluation with plotters: the precision-recall curve over the minimum
//! number of consistent correspondences, per-stage time bars (mean with p95 whisker), each
//! object's pose error over the frames, and (`posepipe profile`) a latency histogram per hop.
//! Text needs a TrueType font: `POSEPIPE_FONT`, else DejaVu Sans from the usual system paths
//! (Debian's fonts-dejavu-core) or `.posepipe/fonts` (deploy/setup.sh puts it there when the
//! system has none); without one the plots are skipped with a message.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{anyhow, Context};
use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;
use posepipe_eval::pr::PrPoint;
use posepipe_eval::stats::Stats;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers the font once; the error says where it looked.
pub fn font() -> anyhow::Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("POSEPIPE_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(FONT_PATHS.iter().map(PathBuf::from))
            .chain([posepipe_vision::home::home().join("fonts/DejaVuSans.ttf")])
            .collect();
        let path = candidates.iter().find(|p| p.exists()).ok_or_else(|| {
            format!(
                "no TrueType font for plot text: set POSEPIPE_FONT or install fonts-dejavu-core (looked in {})",
                candidates
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into()))
            .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// Draws on a white RGB canvas and writes it as PNG.
fn png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    font()?;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    image::RgbImage::from_raw(w, h, buf)
        .context("canvas size")?
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}

/// Precision against recall, one line per labelled curve.
pub fn pr_curves(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<PrPoint>)],
) -> anyhow::Result<()> {
    png(path, (640, 480), |root| {
        let e = |e: DrawingAreaErrorKind<_>| anyhow!("{e}");
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("recall")
            .y_desc("precision")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        for (i, (label, curve)) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let mut pts: Vec<(f64, f64)> = curve.iter().map(|p| (p.recall, p.precision)).collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(e)?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(e)?;
        Ok(())
    })
}

/// Each object's pose error over the frames: one colour per labelled series of (frame, error)
/// points, a line through consecutive frames (a frame without a pose leaves a gap), and the
/// threshold as a dashed line.
pub fn error_over_frames(
    path: &Path,
    title: &str,
    y_desc: &str,
    threshold: f64,
    series: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<()> {
    let x_max = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.0))
        .fold(1.0, f64::max);
    let y_max = (threshold * 3.0).max(1e-6);
    png(path, (900, 480), |root| {
        let e = |e: DrawingAreaErrorKind<_>| anyhow!("{e}");
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc(y_desc)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        let dash: Vec<(f64, f64)> = (0..=60)
            .map(|i| (x_max * i as f64 / 60.0, threshold))
            .collect();
        chart
            .draw_series(dash.chunks(2).map(|c| PathElement::new(c.to_vec(), BLACK)))
            .map_err(e)?;
        for (i, (label, points)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            // Errors past the top are drawn at it.
            let clamp = |&(x, y): &(f64, f64)| (x, y.min(y_max));
            let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
            for p in points {
                match runs.last_mut() {
                    Some(run) if run.last().is_some_and(|q| p.0 - q.0 <= 1.0) => run.push(clamp(p)),
                    _ => runs.push(vec![clamp(p)]),
                }
            }
            for (k, run) in runs.into_iter().enumerate() {
                let drawn = chart
                    .draw_series(LineSeries::new(run, color.stroke_width(2)))
                    .map_err(e)?;
                if k == 0 {
                    drawn
                        .label(label.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(e)?;
        Ok(())
    })
}

/// One bar per stage: mean milliseconds, with a whisker to p95.
pub fn stage_bars(path: &Path, title: &str, stage_ms: &[(String, Stats)]) -> anyhow::Result<()> {
    let names: Vec<&String> = stage_ms.iter().map(|(k, _)| k).collect();
    let top = stage_ms.iter().map(|(_, s)| s.p95).fold(1e-3, f64::max) * 1.15;
    png(path, (720, 420), |root| {
        let e = |e: DrawingAreaErrorKind<_>| anyhow!("{e}");
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((0..names.len() as i32 - 1).into_segmented(), 0f64..top)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .y_desc("ms (bar: mean, whisker: p95)")
            .x_label_formatter(&|v| match v {
                SegmentValue::CenterOf(i) => names
                    .get(*i as usize)
                    .map_or(String::new(), |s| s.to_string()),
                _ => String::new(),
            })
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        for (i, (_, s)) in stage_ms.iter().enumerate() {
            let i = i as i32;
            let color = Palette99::pick(i as usize).to_rgba();
            chart
                .draw_series([Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), s.mean),
                    ],
                    color.filled(),
                )])
                .map_err(e)?;
            chart
                .draw_series([PathElement::new(
                    vec![
                        (SegmentValue::CenterOf(i), s.mean),
                        (SegmentValue::CenterOf(i), s.p95),
                    ],
                    BLACK.stroke_width(2),
                )])
                .map_err(e)?;
            chart
                .draw_series([Text::new(
                    format!("{:.1}", s.mean),
                    (SegmentValue::CenterOf(i), s.p95.max(s.mean) + top * 0.02),
                    ("sans-serif", 14),
                )])
                .map_err(e)?;
        }
        Ok(())
    })
}

/// One latency histogram per span of `posepipe profile` (hops and stages), in a grid: 30
/// bins from 0 to the span's p99 (the samples above fall in the last bin, whose count says
/// so), with p50 and p99 marked.
pub fn latency_histograms(
    path: &Path,
    spans: &[posepipe_eval::profile::Span],
) -> anyhow::Result<()> {
    let spans: Vec<_> = spans.iter().filter(|s| !s.ms.is_empty()).collect();
    anyhow::ensure!(!spans.is_empty(), "no traces to draw");
    let cols = 3usize;
    let rows = spans.len().div_ceil(cols);
    png(path, (400 * cols as u32, 260 * rows as u32), |root| {
        let e = |e: DrawingAreaErrorKind<_>| anyhow!("{e}");
        for (area, span) in root.split_evenly((rows, cols)).iter().zip(&spans) {
            let (p50, p99) = (span.percentile(50.0), span.percentile(99.0));
            let top = (p99 * 1.05).max(1e-3);
            const BINS: usize = 30;
            let width = top / BINS as f64;
            let mut counts = [0u32; BINS];
            for &ms in &span.ms {
                counts[((ms / width) as usize).min(BINS - 1)] += 1;
            }
            let peak = counts.iter().copied().max().unwrap_or(1).max(1);
            let kind = if span.hop { "hop" } else { "stage" };
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{} ({kind}, n = {})", span.name, span.ms.len()),
                    ("sans-serif", 13),
                )
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(40)
                .build_cartesian_2d(0f64..top, 0u32..peak + peak / 8 + 1)
                .map_err(e)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .light_line_style(WHITE)
                .x_desc("ms")
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(e)?;
            let color = if span.hop { BLUE } else { GREEN };
            chart
                .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                    let x0 = i as f64 * width;
                    Rectangle::new([(x0, 0), (x0 + width, c)], color.mix(0.6).filled())
                }))
                .map_err(e)?;
            for (v, label, at) in [(p50, "p50", peak), (p99, "p99", peak * 4 / 5)] {
                let text = if v < 1.0 {
                    format!("{label} {v:.4}")
                } else {
                    format!("{label} {v:.1}")
                };
                chart
                    .draw_series([PathElement::new(
                        vec![(v, 0), (v, peak)],
                        RED.stroke_width(1),
                    )])
                    .map_err(e)?;
                chart
                    .draw_series([Text::new(text, (v, at), ("sans-serif", 11))])
                    .map_err(e)?;
            }
        }
        Ok(())
    })
}
