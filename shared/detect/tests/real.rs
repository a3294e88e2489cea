//! Proposals on real UW RGB-D Scenes frames and on generated BOP scenes, against their
//! ground-truth boxes (a proposal matches a box at IoU >= 0.5, one to one).

use posepipe_cloud::rgbd::{self, Intrinsics};
use posepipe_cloud::shared_data;
use posepipe_datasets::crops;
use posepipe_detect::{propose, DepthFrame, DetectParams};

fn iou(a: &[i32; 4], b: &[i32; 4]) -> f64 {
    let (x0, y0) = (a[0].max(b[0]), a[1].max(b[1]));
    let (x1, y1) = ((a[0] + a[2]).min(b[0] + b[2]), (a[1] + a[3]).min(b[1] + b[3]));
    let inter = ((x1 - x0).max(0) * (y1 - y0).max(0)) as f64;
    inter / ((a[2] * a[3] + b[2] * b[3]) as f64 - inter)
}

/// Ground-truth boxes matched one to one (greedy by IoU).
fn matched(found: &[[i32; 4]], truth: &[[i32; 4]]) -> usize {
    let mut pairs: Vec<(f64, usize, usize)> = found
        .iter()
        .enumerate()
        .flat_map(|(i, f)| truth.iter().enumerate().map(move |(j, t)| (iou(f, t), i, j)))
        .filter(|p| p.0 >= 0.5)
        .collect();
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut uf, mut ut, mut n) = (vec![false; found.len()], vec![false; truth.len()], 0);
    for (_, i, j) in pairs {
        if !uf[i] && !ut[j] {
            (uf[i], ut[j], n) = (true, true, n + 1);
        }
    }
    n
}

#[test]
fn most_uw_table_objects_are_proposed() {
    let table = shared_data::file("uw/rgbd-scenes/table").expect("the shared data folder");
    let listing = crops::list(
        &table,
        crops::Format::UwScenes,
        &crops::Selection {
            split: String::new(),
            frames: None,
        },
    )
    .unwrap();
    let (mut hits, mut truths) = (0, 0);
    for img in &listing.images {
        let path = img.rgb.with_file_name(format!(
            "{}_depth.png",
            img.rgb.file_stem().unwrap().to_string_lossy()
        ));
        let depth = rgbd::load_depth_png(&path).unwrap();
        let det = propose(
            &DepthFrame {
                width: depth.width,
                height: depth.height,
                depth: &depth.data,
                depth_scale_m: 0.001,
                intrinsics: Intrinsics::UW_KINECT,
            },
            &DetectParams::default(),
        );
        let truth: Vec<[i32; 4]> = img.boxes.iter().filter_map(|b| b.xywh).collect();
        let found: Vec<[i32; 4]> = det.proposals.iter().map(|p| p.bbox).collect();
        hits += matched(&found, &truth);
        truths += truth.len();
    }
    assert!(truths >= 20, "{truths} labelled boxes");
    let recall = hits as f64 / truths as f64;
    assert!(recall >= 0.75, "recall {recall} ({hits}/{truths})");
}

#[test]
fn generated_table_tops_are_found_whole() {
    let dir = tempfile::tempdir().unwrap();
    posepipe_datasets::synth::generate(
        dir.path(),
        &posepipe_datasets::synth::SynthParams {
            seed: 11,
            train_views: 1,
            test_scenes: 2,
            frames_per_scene: 2,
            noise: true,
        },
    )
    .unwrap();
    let ds = posepipe_datasets::bop::Dataset::open(dir.path()).unwrap();
    let (mut hits, mut truths, mut proposals) = (0, 0, 0);
    for sid in ds.scene_ids("test").unwrap() {
        let scene = ds.scene("test", sid).unwrap();
        for (im, f) in &scene.frames {
            let depth = rgbd::load_depth_png(scene.depth_path(*im)).unwrap();
            let det = propose(
                &DepthFrame {
                    width: depth.width,
                    height: depth.height,
                    depth: &depth.data,
                    depth_scale_m: f.depth_scale_m,
                    intrinsics: f.intrinsics,
                },
                &DetectParams::default(),
            );
            let truth: Vec<[i32; 4]> = f
                .objects
                .iter()
                .filter(|o| o.visib_fract >= 0.5)
                .filter_map(|o| o.bbox_visib)
                .collect();
            let found: Vec<[i32; 4]> = det.proposals.iter().map(|p| p.bbox).collect();
            hits += matched(&found, &truth);
            truths += truth.len();
            proposals += found.len();
        }
    }
    let (recall, precision) = (hits as f64 / truths as f64, hits as f64 / proposals as f64);
    assert!(recall >= 0.85 && precision >= 0.75, "recall {recall}, precision {precision}");
}
