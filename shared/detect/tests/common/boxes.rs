//! Shared by the proposal tests and the proposal benchmark: the labelled UW RGB-D Scenes frames
//! of the shared data folder, and one-to-one box matching.

use std::path::PathBuf;

use posepipe_cloud::shared_data;
use posepipe_datasets::crops;

/// (name, depth PNG, labelled boxes) of every UW RGB-D Scenes table frame with an image.
pub fn uw_frames() -> Vec<(String, PathBuf, Vec<[i32; 4]>)> {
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
    listing
        .images
        .iter()
        .map(|img| {
            let depth = img.rgb.with_file_name(format!(
                "{}_depth.png",
                img.rgb.file_stem().unwrap().to_string_lossy()
            ));
            (
                format!("uw_{}_{}", img.group, img.frame),
                depth,
                img.boxes.iter().filter_map(|b| b.xywh).collect(),
            )
        })
        .collect()
}

/// Boxes of `truth` matched one to one by `found` at IoU >= 0.5 (greedy by IoU).
pub fn matched(found: &[[i32; 4]], truth: &[[i32; 4]]) -> usize {
    let mut pairs: Vec<(f64, usize, usize)> = found
        .iter()
        .enumerate()
        .flat_map(|(i, f)| {
            truth
                .iter()
                .enumerate()
                .map(move |(j, t)| (posepipe_detect::box_iou(f, t), i, j))
        })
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
