//! Proposals on real UW RGB-D Scenes frames and on generated BOP scenes, against their
//! ground-truth boxes (a proposal matches a box at IoU >= 0.5, one to one).

use posepipe_cloud::rgbd::{self, Intrinsics};
use posepipe_detect::{propose, DepthFrame, DetectParams};

#[path = "common/boxes.rs"]
mod boxes;
use boxes::{matched, uw_frames};

#[test]
fn most_uw_table_objects_are_proposed() {
    let (mut hits, mut truths, mut proposals) = (0, 0, 0);
    for (_, path, truth) in uw_frames() {
        let depth = rgbd::load_depth_png(&path).unwrap();
        let det = propose(
            &DepthFrame::of(&depth, 0.001, Intrinsics::UW_KINECT),
            &DetectParams::default(),
        );
        let found: Vec<[i32; 4]> = det.proposals.iter().map(|p| p.bbox).collect();
        hits += matched(&found, &truth);
        truths += truth.len();
        proposals += found.len();
    }
    assert!(truths >= 20, "{truths} labelled boxes");
    let (recall, precision) = (hits as f64 / truths as f64, hits as f64 / proposals as f64);
    // Measured: 22 of 25 at 0.54 precision (the unlabelled proposals are mostly real things
    // on the table: a robot arm's parts, cables; off-table and floating parts are dropped).
    assert!(recall >= 0.8, "recall {recall} ({hits}/{truths})");
    assert!(
        precision >= 0.5,
        "precision {precision} ({hits}/{proposals})"
    );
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
            sequence: false,
            touching: false,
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
                &DepthFrame::of(&depth, f.depth_scale_m, f.intrinsics),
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
    assert!(
        recall >= 0.9 && precision >= 0.85,
        "recall {recall}, precision {precision}"
    );
}
