//! Stage-1 speed: per-frame latency and crops/s for 1, 4 and 8 boxes of a real 640x480 UW
//! RGB-D Scenes frame, at 1 and 2 ONNX Runtime threads, for each exported backbone (Lite0 in
//! fp32 and int8, MobileNetV2), with the default batch ([`MAX_BATCH`] boxes an ONNX Runtime
//! call) and with all the boxes in one call, every backbone and batch frame by frame in turn. The time is crop + resize + normalize + inference + logistic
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
        "{:24} {:>7} {:>5} {:>5} {:>9} {:>9} {:>9} {:>9}",
        "backbone", "threads", "boxes", "batch", "p50 ms", "p95 ms", "frames/s", "crops/s"
    );
    // Every backbone and batch size frame by frame in turn, so a slower moment of the machine
    // falls on all of them.
    let names = ["lite0", "lite0-int8", "mobilenetv2"];
    for threads in [1, 2] {
        let mut nets = Vec::new();
        for name in names {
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
            nets.push((backbone, model));
        }
        for n in [1usize, 4, 8] {
            let boxes: Vec<PixelBox> = (0..n).map(|i| real[i % real.len()]).collect();
            let batches: Vec<usize> = if n > MAX_BATCH {
                vec![MAX_BATCH, n]
            } else {
                vec![n]
            };
            let cases: Vec<(usize, usize)> = (0..nets.len())
                .flat_map(|k| batches.iter().map(move |&b| (k, b)))
                .collect();
            for (backbone, _) in &mut nets {
                for _ in 0..5 {
                    backbone.features(&image, &boxes)?;
                }
            }
            let mut ms = vec![Vec::with_capacity(frames); cases.len()];
            for _ in 0..frames {
                for (c, &(k, b)) in cases.iter().enumerate() {
                    let (backbone, model) = &mut nets[k];
                    backbone.set_max_batch(b);
                    let t = Instant::now();
                    for f in backbone.features(&image, &boxes)? {
                        std::hint::black_box(model.predict(&f?));
                    }
                    ms[c].push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            let mut p50s = Vec::new();
            for (ms, &(k, b)) in ms.iter_mut().zip(&cases) {
                let backbone = &mut nets[k].0;
                backbone.set_max_batch(MAX_BATCH);
                ms.sort_by(f64::total_cmp);
                let p50 = percentile(ms, 0.5);
                p50s.push(p50);
                println!(
                    "{:24} {:>7} {:>5} {:>5} {:>9.2} {:>9.2} {:>9.1} {:>9.1}",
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
            // lite0-int8 against lite0 at the pipeline's batch (each backbone's first case).
            let first = |k: usize| cases.iter().position(|&(j, _)| j == k).unwrap();
            println!(
                "  int8 / fp32 crops/s at batch {}: {:.2}x",
                batches[0],
                p50s[first(0)] / p50s[first(1)]
            );
        }
    }
    println!("paper (RTX 2070 Super, Python): colour-only pipeline 89 FPS");
    Ok(())
}
