//! Detected boxes against the annotated ones. A run with `detector.kind = "depth"` has one
//! record per proposal; here each frame's proposals are matched to its annotated visible boxes
//! (IoU >= 0.5, one to one, greedy by stage-1 score, ties to the earlier proposal), and the
//! records are rewritten as one per annotated object, so [`crate::evaluate`] scores them as a
//! ground-truth-box run: a matched object carries its proposal's class and pose, an unmatched
//! one is `undetected` (a miss everywhere). Objects less visible than `min_visib` neither
//! count nor penalize: a proposal on one is neither right nor wrong.

use std::collections::BTreeMap;
use std::path::Path;

use posepipe_config::record::ObjectRecord;
use posepipe_datasets::bop::Dataset;
use posepipe_detect::box_iou;
use posepipe_ipc::msg::ObjectState;
use posepipe_registration::transform::to_row_major;
use serde::{Deserialize, Serialize};

use crate::evaluate::EvalError;

/// Detection precision and recall over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionScores {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Proposals that count (not on an ignored object).
    pub proposals: usize,
    pub matched: usize,
    /// Annotated objects that count.
    pub truth: usize,
}

impl DetectionScores {
    /// The scores of `matched` of `proposals` against `truth` boxes.
    pub fn of(matched: usize, proposals: usize, truth: usize) -> DetectionScores {
        let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        let (precision, recall) = (ratio(matched, proposals), ratio(matched, truth));
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        DetectionScores {
            precision,
            recall,
            f1,
            proposals,
            matched,
            truth,
        }
    }
}

/// One frame's matching: `proposals` (boxes, best score first) each take the free `truth` box
/// they overlap most at IoU >= 0.5 (ties to the earlier truth box). Per truth box, the index
/// of the proposal that took it.
pub fn owners(proposals: &[[i32; 4]], truth: &[[i32; 4]]) -> Vec<Option<usize>> {
    let mut owner = vec![None; truth.len()];
    for (i, p) in proposals.iter().enumerate() {
        let best = truth
            .iter()
            .enumerate()
            .filter(|(j, _)| owner[*j].is_none())
            .map(|(j, t)| (j, box_iou(p, t)))
            .filter(|(_, iou)| *iou >= 0.5)
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
        if let Some((j, _)) = best {
            owner[j] = Some(i);
        }
    }
    owner
}

/// The first `frames` frames of `split` in replay order are the run's; `records` are its
/// proposals. Returns one record per annotated visible object and the detection scores.
pub fn match_proposals(
    records: &[ObjectRecord],
    dataset: &Path,
    split: &str,
    frames: usize,
    min_visib: f32,
) -> Result<(Vec<ObjectRecord>, DetectionScores), EvalError> {
    let ds = Dataset::open(dataset)?;
    let mut by_frame: BTreeMap<(u32, u32), Vec<&ObjectRecord>> = BTreeMap::new();
    for r in records {
        by_frame.entry((r.scene_id, r.im_id)).or_default().push(r);
    }
    let (mut out, mut matched, mut counted_props, mut truth) = (Vec::new(), 0, 0, 0);
    let mut seq = 0u64;
    'scenes: for sid in ds.scene_ids(split)? {
        let scene = ds.scene(split, sid)?;
        for (&im, frame) in &scene.frames {
            if seq as usize >= frames {
                break 'scenes;
            }
            let annotated: Vec<_> = frame
                .objects
                .iter()
                .filter(|o| o.bbox_visib.is_some())
                .collect();
            let mut props = by_frame.remove(&(sid, im)).unwrap_or_default();
            props.sort_by(|a, b| {
                b.score
                    .total_cmp(&a.score)
                    .then(a.obj_index.cmp(&b.obj_index))
            });
            // Stage 1's time is the frame's: an undetected object's row takes it too.
            let (classify_ms, boxes_classified) = props
                .first()
                .map_or((0.0, 0), |r| (r.classify_ms, r.boxes_classified));
            let boxes: Vec<[i32; 4]> = props.iter().map(|p| p.bbox).collect();
            let truth_boxes: Vec<[i32; 4]> = annotated
                .iter()
                .map(|o| o.bbox_visib.expect("filtered"))
                .collect();
            let owner: Vec<Option<&ObjectRecord>> = owners(&boxes, &truth_boxes)
                .into_iter()
                .map(|i| i.map(|i| props[i]))
                .collect();
            // A proposal on an object too little visible to count neither counts nor misses.
            let on_ignored = owner
                .iter()
                .zip(&annotated)
                .filter(|(p, o)| p.is_some() && (o.visib_fract as f32) < min_visib)
                .count();
            counted_props += props.len() - on_ignored;
            for (j, o) in annotated.iter().enumerate() {
                let counts = o.visib_fract as f32 >= min_visib;
                truth += counts as usize;
                let mut rec = match owner[j] {
                    Some(p) => {
                        matched += counts as usize;
                        p.clone()
                    }
                    None => ObjectRecord {
                        seq,
                        scene_id: sid,
                        im_id: im,
                        obj_index: 0,
                        obj_id: 0,
                        score: 0.0,
                        stage1: None,
                        gt_obj_id: 0,
                        gt_visib_fract: 0.0,
                        gt_bbox: [0; 4],
                        bbox: [0; 4],
                        gt_camera_from_model: Vec::new(),
                        state: ObjectState::Undetected,
                        classify_ms,
                        boxes_classified,
                        trace: BTreeMap::new(),
                        result: None,
                    },
                };
                rec.seq = seq;
                rec.obj_index = j as u32;
                rec.gt_obj_id = o.obj_id;
                rec.gt_visib_fract = o.visib_fract as f32;
                rec.gt_bbox = o.bbox_visib.expect("filtered");
                rec.gt_camera_from_model = to_row_major(&o.camera_from_model).to_vec();
                out.push(rec);
            }
            seq += 1;
        }
    }
    Ok((out, DetectionScores::of(matched, counted_props, truth)))
}
