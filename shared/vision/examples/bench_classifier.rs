//! Stage-1 speed: per-frame latency and crops/s for 1, 4 and 8 boxes of a real 640x480 UW
//! RGB-D Scenes frame, at 1 and 2 ONNX Runtime threads, for each exported backbone, with the
//! default batch ([`MAX_BATCH`] boxes an ONNX Runtime call) and with all the boxes in one call,
//! frame by frame in turn. The time is crop + resize + normalize + inference + logistic
//! regression (a 12-class model on the same features), the image already decoded (a frame
//! source hands over decoded frames).
//!
//!     cargo run --release -p posepipe-vision --example bench_classifier [FRAMES]

use std::time::Instant;

use posepipe_datasets::uw;
use posepipe_vision::backbone::MAX_BATCH;
use posepipe_vision::classifier::{backbone_ref, ClassifierModel};
use posepipe_vision::logreg::LogRegParams;
use posepipe_vision::{Backbone, PixelBox};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(100);
    let data = posepipe_cloud::shared_data::dir().ok_or("no shared data (../shared/data)")?;
    let table = data.join("uw/rgbd-scenes/table");
    let labels = uw::read_scene_labels(table.join("table_1.mat"))?;
    let (rgb_path, _) = uw::scene_frame_paths(table.join("table_1"), 5);
    let image = posepipe_cloud::rgbd::load_color(&rgb_path)?;
    let real: Vec<PixelBox> = labels[4]
        .iter()
        .map(|b| {
            let [x, y, w, h] = b.xywh();
            PixelBox::new(x as i64, y as i64, w as i64, h as i64)
        })
        .collect();
    println!(
        "frame {} ({}x{}), {} labelled boxes, {frames} frames per case",
        rgb_path.display(),
        image.width,
        image.height,
        real.len()
    );
    println!(
        "{:20} {:>7} {:>5} {:>5} {:>9} {:>9} {:>9} {:>9}",
        "backbone", "threads", "boxes", "batch", "p50 ms", "p95 ms", "frames/s", "crops/s"
    );
    for name in ["lite0", "mobilenetv2"] {
        for threads in [1, 2] {
            let mut backbone = Backbone::from_name(name, threads)?;
            // A classifier over the same features, so the timed path ends in class scores.
            backbone.features(&image, &real[..1])?;
            let reference = backbone_ref(name, &backbone).ok_or("no feature size")?;
            let feats: Vec<f32> = (0..12 * reference.feature_dim)
                .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
                .collect();
            let labels: Vec<String> = (0..12).map(|i| format!("c{i}")).collect();
            let (model, _) = ClassifierModel::train(
                &feats,
                &labels,
                reference,
                "bench",
                &LogRegParams::default(),
            )?;
            for n in [1usize, 4, 8] {
                let boxes: Vec<PixelBox> = (0..n).map(|i| real[i % real.len()]).collect();
                // The two batch sizes frame by frame in turn, so a slower moment of the
                // machine falls on both.
                let batches: Vec<usize> = if n > MAX_BATCH {
                    vec![MAX_BATCH, n]
                } else {
                    vec![n]
                };
                for _ in 0..5 {
                    backbone.features(&image, &boxes)?;
                }
                let mut ms = vec![Vec::with_capacity(frames); batches.len()];
                for _ in 0..frames {
                    for (k, &b) in batches.iter().enumerate() {
                        backbone.set_max_batch(b);
                        let t = Instant::now();
                        for f in backbone.features(&image, &boxes)? {
                            std::hint::black_box(model.predict(&f?));
                        }
                        ms[k].push(t.elapsed().as_secs_f64() * 1e3);
                    }
                }
                backbone.set_max_batch(MAX_BATCH);
                for (ms, b) in ms.iter_mut().zip(&batches) {
                    ms.sort_by(f64::total_cmp);
                    let p50 = percentile(ms, 0.5);
                    println!(
                        "{:20} {:>7} {:>5} {:>5} {:>9.2} {:>9.2} {:>9.1} {:>9.1}",
                        backbone.config().name,
                        threads,
                        n,
                        b,
                        p50,
                        percentile(ms, 0.95),
                        1e3 / p50,
                        n as f64 * 1e3 / p50
                    );
                }
            }
        }
    }
    println!("paper (RTX 2070 Super, Python): colour-only pipeline 89 FPS");
    Ok(())
}
