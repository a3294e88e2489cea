//! Depth proposals on real UW RGB-D Scenes frames (and any BOP dataset's test frames given):
//! milliseconds per frame (median of repeats) and the proposals found; with `--labels DIR`
//! each frame's pixel labels (u16 per pixel, 0: none, k: proposal k) go to DIR/<name>.u16 for
//! `scripts/bench_proposals.sh` to compare with Open3D's segment_plane + cluster_dbscan.
//!
//!     cargo run --release -p posepipe-detect --example bench_proposals -- [--labels DIR] [BOP_DIR]

use std::path::PathBuf;
use std::time::Instant;

use posepipe_cloud::rgbd::{self, Intrinsics};
#[path = "../tests/common/boxes.rs"]
mod boxes;
use boxes::{matched, uw_frames};
use posepipe_detect::{propose, DepthFrame, DetectParams};

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let labels = args.iter().position(|a| a == "--labels").map(|i| {
        let dir = PathBuf::from(args.remove(i + 1));
        args.remove(i);
        dir
    });
    // (name, depth PNG, intrinsics, metres per unit, ground-truth boxes)
    let mut frames: Vec<(String, PathBuf, Intrinsics, f32, Vec<[i32; 4]>)> = Vec::new();
    for (name, depth, truth) in uw_frames() {
        frames.push((name, depth, Intrinsics::UW_KINECT, 0.001, truth));
    }
    if let Some(bop) = args.first() {
        let ds = posepipe_datasets::bop::Dataset::open(bop).expect("a BOP dataset");
        for sid in ds.scene_ids("test").unwrap() {
            let scene = ds.scene("test", sid).unwrap();
            for (im, f) in &scene.frames {
                frames.push((
                    format!("bop_{sid}_{im}"),
                    scene.depth_path(*im),
                    f.intrinsics,
                    f.depth_scale_m,
                    f.objects
                        .iter()
                        .filter(|o| o.visib_fract >= 0.5)
                        .filter_map(|o| o.bbox_visib)
                        .collect(),
                ));
            }
        }
    }
    if let Some(dir) = &labels {
        std::fs::create_dir_all(dir).unwrap();
    }
    let params = DetectParams::default();
    let mut all_ms = Vec::new();
    println!("{{\"frames\": [");
    // Per source (uw, bop): matched, proposals, ground-truth boxes.
    let mut tally: std::collections::BTreeMap<String, [usize; 3]> = Default::default();
    for (k, (name, path, intrinsics, scale, truth)) in frames.iter().enumerate() {
        let depth = rgbd::load_depth_png(path).unwrap();
        let frame = DepthFrame::of(&depth, *scale, *intrinsics);
        let det = propose(&frame, &params);
        let mut ms: Vec<f64> = (0..7)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(propose(&frame, &params));
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        all_ms.push(ms[3]);
        if let Some(dir) = &labels {
            let mut lab = vec![0u16; depth.data.len()];
            for (j, p) in det.proposals.iter().enumerate() {
                for &i in &p.pixels {
                    lab[i as usize] = j as u16 + 1;
                }
            }
            let bytes: Vec<u8> = lab.iter().flat_map(|v| v.to_le_bytes()).collect();
            std::fs::write(dir.join(format!("{name}.u16")), bytes).unwrap();
        }
        let boxes: Vec<String> = det
            .proposals
            .iter()
            .map(|p| format!("{:?}", p.bbox))
            .collect();
        let found: Vec<[i32; 4]> = det.proposals.iter().map(|p| p.bbox).collect();
        let matched = matched(&found, truth);
        let t = tally
            .entry(name.split('_').next().unwrap().to_string())
            .or_default();
        t[0] += matched;
        t[1] += found.len();
        t[2] += truth.len();
        println!(
            "  {{\"name\": \"{name}\", \"depth\": \"{}\", \"fx\": {}, \"fy\": {}, \"cx\": {}, \"cy\": {}, \"scale\": {scale}, \"ms\": {:.3}, \"proposals\": {}, \"tilt_deg\": {:.1}, \"empty\": \"{:?}\", \"boxes\": \"{}\"}}{}",
            path.display(),
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx,
            intrinsics.cy,
            ms[3],
            det.proposals.len(),
            det.plane.map_or(f64::NAN, |p| p.tilt_deg()),
            det.empty,
            boxes.join(" "),
            if k + 1 < frames.len() { "," } else { "" }
        );
    }
    all_ms.sort_by(f64::total_cmp);
    println!("], \"median_ms\": {:.3},", all_ms[all_ms.len() / 2]);
    let rows: Vec<String> = tally
        .iter()
        .map(|(k, [m, f, t])| {
            format!(
                "\"{k}\": {{\"precision\": {:.3}, \"recall\": {:.3}, \"matched\": {m}, \"proposals\": {f}, \"truth\": {t}}}",
                *m as f64 / (*f).max(1) as f64,
                *m as f64 / (*t).max(1) as f64
            )
        })
        .collect();
    println!("\"detection\": {{{}}}}}", rows.join(", "));
}
