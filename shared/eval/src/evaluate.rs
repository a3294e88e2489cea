//! Metrics of a run's records against a BOP dataset's ground truth: the paper's protocol
//! (instance accuracy per scene, the 3-D box detection test and its precision-recall curve over
//! the minimum number of consistent correspondences, the coarse method's inlier ratio and RMSE,
//! FPS and the per-stage times) and the pose errors it could not compute (rotation and
//! translation errors, ADD(-S) recall at 10% of the diameter, BOP's MSSD and MSPD recall).
//!
//! The records are the sink's `results.jsonl` lines or an in-process run's: the same function
//! scores both, so the two runs give the same numbers (timing aside) for the same poses.
//!
//! Rules, so the numbers can be checked:
//! - Evaluated objects: records with a ground-truth instance and `gt_visib_fract >=
//!   min_visib_fract`. Each counts once in every recall's denominator.
//! - A pose counts only when its instance was predicted right; a wrong instance, no pose or a
//!   failed job is a miss (error infinite) and has no rotation/translation error.
//! - Detection, the paper's test: `BB_Est`, the robust 3-D box (2%-98% per axis) of the chosen
//!   stored view moved by the estimate, against `BB_GT`, the box of every depth pixel in the
//!   object's annotated 2-D box, untrimmed (the paper's "3D projection of the 2D bounding box":
//!   table, background and occluders included); a true positive when the instance is right and IoU >= 0.25 or
//!   MIR = `BB_GT ∩ BB_Est / BB_Est` >= 0.90. Beside it, where the dataset has visible masks
//!   (`mask_visib`), the stricter truth of the pixels under the mask alone (`*_visible`).
//!   `objects.jsonl` carries the boxes (`box_est`, `box_gt`, `box_gt_visible`). Curve points:
//!   minimum inliers from 3 up; beside the trapezoid AUC, the step-wise average precision (`ap`).
//! - Inlier ratio and RMSE, the paper's (Open3D's `fitness` and `inlier_rmse` of the coarse
//!   pose, as its RANSAC and FGR return them): the chosen view's keypoints with a scene keypoint
//!   within the coarse inlier distance, over the view's keypoints, and their RMS distance.
//!   posepipe's own beside them: `keypoint_inlier_ratio` (feature inliers over the scene crop's
//!   keypoints), `feature_inlier_ratio` (over the feature correspondences considered) and
//!   `feature_rmse` (RMS distance of the feature inliers). All means over found poses.
//! - ADD(-S): ADD-S for objects with symmetries in `models_info.json`, ADD otherwise; ADD-S from
//!   each truth-posed model point to the nearest estimate-posed one. MSSD thresholds 5%..50% of
//!   the diameter, MSPD 5..50 px scaled by width / 640 (BOP 2019+). The rotation error is the
//!   smallest over the object's symmetries.
//! - Times: stage 1 per box (the frame's time / its boxes), preparation, coarse and ICP per
//!   registered object; FPS per stage is 1000 / its mean, `one_target` 1000 / the sum of the
//!   means (the paper's figure for one target), `frames` frames over the run's wall time.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use nalgebra::Matrix4;
use posepipe_cloud::rgbd::{self, Intrinsics};
use posepipe_config::record::{ObjectRecord, Status, Tracked};
use posepipe_datasets::bop::{Dataset, ModelInfo, Scene};
use posepipe_ipc::msg::Point;
use posepipe_modeldb::PreparedViews;
use posepipe_pipeline::frame_source::frame_message;
use posepipe_registration::transform;
use posepipe_stages::crop::{box_points, pixel_points};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::add::{add, add_s};
use crate::classification::{Accuracy, Classified, Count};
use crate::pr::{auc, average_precision, pr_curve, PrPoint};
use crate::stats::{median, Stats};
use crate::{boxes, pose};

/// Why records could not be scored.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] posepipe_datasets::bop::BopError),
    /// A frame of the dataset could not be read again.
    #[error(transparent)]
    Frame(#[from] posepipe_pipeline::StageError),
    /// Records and dataset do not fit together.
    #[error("evaluation: {0}")]
    Mismatch(String),
}

/// What is evaluated and how strictly.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// Objects less visible than this are left out (default 0.5).
    pub min_visib_fract: f32,
    /// Quantile cut per axis of the robust 3-D boxes (default 0.02).
    pub box_quantile: f64,
    /// Fewest consistent correspondences of a detection (the curve starts here; default 3).
    pub min_inliers: u32,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            min_visib_fract: 0.5,
            box_quantile: 0.02,
            min_inliers: 3,
        }
    }
}

/// How the run was made, for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// `in-process` or `processes`.
    pub mode: String,
    /// `posepipe` (its defaults or a config's) or `paper` (`Config::paper_protocol`).
    #[serde(default = "posepipe_protocol")]
    pub protocol: String,
    /// Threads stages 2 and 3 ran on in one process (0: the processes, or not known).
    #[serde(default)]
    pub threads: usize,
    pub method: String,
    pub icp: bool,
    /// point-to-plane, point-to-point or colored (when `icp`).
    #[serde(default)]
    pub icp_method: String,
    /// Where the boxes came from: `gt` or `detected`.
    #[serde(default)]
    pub boxes: String,
    pub classifier: bool,
    pub frames: usize,
    pub wall_s: f64,
    /// Objects followed by ICP between coarse registrations (`--track`).
    #[serde(default)]
    pub tracked: bool,
    /// Target mode: the one instance registered.
    #[serde(default)]
    pub target: Option<u32>,
}

fn posepipe_protocol() -> String {
    "posepipe".into()
}

/// One evaluated object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectEval {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_index: u32,
    pub gt_obj_id: u32,
    pub predicted: u32,
    pub outcome: String,
    pub view: Option<u32>,
    pub inliers: u32,
    /// The paper's inlier ratio: Open3D's fitness of the coarse pose.
    pub inlier_ratio: Option<f64>,
    /// The paper's RMSE: Open3D's inlier RMSE of the coarse pose (metres).
    #[serde(default)]
    pub inlier_rmse_m: Option<f64>,
    /// Coarse feature inliers over the scene crop's keypoints.
    #[serde(default)]
    pub keypoint_inlier_ratio: Option<f64>,
    /// Coarse feature inliers over the feature correspondences considered.
    pub feature_inlier_ratio: Option<f64>,
    /// RMS distance of the coarse feature inliers (metres).
    #[serde(default)]
    pub feature_rmse_m: Option<f64>,
    /// The paper's 3-D box test: `BB_Est`, `BB_GT` (every depth pixel in the 2-D box), IoU and
    /// MIR over `BB_Est`.
    #[serde(default)]
    pub box_est: Option<boxes::Box3>,
    #[serde(default)]
    pub box_gt: Option<boxes::Box3>,
    pub iou: Option<f64>,
    pub mir: Option<f64>,
    pub true_positive: bool,
    /// The same test against the pixels under the visible mask (where the dataset has masks).
    #[serde(default)]
    pub box_gt_visible: Option<boxes::Box3>,
    #[serde(default)]
    pub iou_visible: Option<f64>,
    #[serde(default)]
    pub mir_visible: Option<f64>,
    #[serde(default)]
    pub true_positive_visible: bool,
    pub diameter_m: f64,
    pub add_m: Option<f64>,
    pub adds_m: Option<f64>,
    pub mssd_m: Option<f64>,
    pub mspd_px: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    pub translation_error_mm: Option<f64>,
    /// Right instance and ADD(-S) under 10% of the diameter.
    pub add_ok: bool,
    /// Right instance and ADD-S under 10% of the diameter.
    #[serde(default)]
    pub adds_ok: bool,
    /// With tracking: tracked, new, check, recovered or lost.
    #[serde(default)]
    pub tracking: Option<Tracked>,
    /// The estimate, row-major, metres (for overlays).
    pub camera_from_model: Option<Vec<f64>>,
    pub gt_camera_from_model: Vec<f64>,
}

/// Stage 1's accuracy before stage 2 changed some of its answers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage1Accuracy {
    pub count: Count,
    /// Answers stage 2 replaced.
    pub changed: usize,
}

/// `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub dataset: String,
    pub run: RunInfo,
    pub objects: usize,
    /// Instance classification accuracy over the evaluated objects.
    pub accuracy: f64,
    pub classification: Accuracy,
    /// Stage 1's own answers where stage 2 kept another instance for some
    /// (`ObjectRecord::stage1`): their accuracy, and how many answers changed (`None`: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage1_accuracy: Option<Stage1Accuracy>,
    /// Instance id -> name, where the dataset names them (`object_names.json`).
    #[serde(default)]
    pub instance_names: BTreeMap<String, String>,
    /// Objects with a pose (any instance).
    pub found: usize,
    /// The paper's 3-D box test (truth: every depth pixel in the 2-D box).
    pub true_positives: usize,
    /// Area under the precision-recall curve over the minimum inlier count (the paper's test).
    pub auc: Option<f64>,
    /// Step-wise average precision of the same curve.
    pub ap: Option<f64>,
    pub pr_curve: Vec<PrPoint>,
    /// The same test against the visible masks (`None` without masks).
    #[serde(default)]
    pub true_positives_visible: Option<usize>,
    #[serde(default)]
    pub auc_visible: Option<f64>,
    #[serde(default)]
    pub ap_visible: Option<f64>,
    /// The paper's inlier ratio: Open3D's fitness of the coarse pose, mean over found poses.
    pub inlier_ratio: Option<f64>,
    /// The paper's RMSE: Open3D's inlier RMSE of the coarse pose, mean, metres.
    pub rmse: Option<f64>,
    /// Coarse feature inliers over the scene crop's keypoints, mean over found poses.
    #[serde(default)]
    pub keypoint_inlier_ratio: Option<f64>,
    /// Coarse feature inliers over the feature correspondences, mean over found poses.
    pub feature_inlier_ratio: Option<f64>,
    /// RMS distance of the coarse feature inliers, mean, metres.
    #[serde(default)]
    pub feature_rmse: Option<f64>,
    /// Mean ICP inlier RMSE, metres (when ICP ran).
    pub icp_rmse: Option<f64>,
    pub add_recall: Option<f64>,
    /// ADD-S for every object (the geometry cannot tell a textured can's turns apart).
    pub adds_recall: Option<f64>,
    pub mssd_recall: Option<f64>,
    pub mspd_recall: Option<f64>,
    pub rotation_error_deg_median: Option<f64>,
    pub translation_error_mm_median: Option<f64>,
    /// Per stage (1000 / its mean ms: classify per box, prepare, coarse, icp per object), then
    /// coarse_icp (stages 2 + 3 per object), one_target (all stages, one object) and frames
    /// (frames over the run's wall time).
    pub fps: BTreeMap<String, f64>,
    /// Frames over the run's wall time, measured (every stage, every object, one process or
    /// all of them), not a sum of stage means.
    #[serde(default)]
    pub fps_end_to_end: Option<f64>,
    /// With tracking: how often coarse registration ran and tracks were lost.
    #[serde(default)]
    pub tracking: Option<TrackingMetrics>,
    /// Target mode: the target's own recall.
    #[serde(default)]
    pub target: Option<TargetMetrics>,
    /// With detected boxes: proposals matched to the annotated boxes (IoU >= 0.5, one to one).
    #[serde(default)]
    pub detection_precision: Option<f64>,
    #[serde(default)]
    pub detection_recall: Option<f64>,
    #[serde(default)]
    pub detection_f1: Option<f64>,
    /// classify (per box), prepare, coarse, icp, object (prepare+coarse+icp), latency (capture
    /// to sink, registered objects).
    pub stage_ms: BTreeMap<String, Stats>,
    pub notes: Vec<String>,
}

/// How a tracked run scheduled coarse registration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingMetrics {
    /// Registered object-frames (tracked or coarse).
    pub object_frames: usize,
    pub tracked: usize,
    pub coarse_calls: usize,
    pub coarse_calls_per_object_frame: f64,
    /// Object-frames with no registration while their track waited for a coarse retry
    /// (`deferred`, and the `suspended` losses that started a wait).
    pub deferred: usize,
    /// Tracked ICP results that lost their object (recovered or not).
    pub track_losses: usize,
    /// Losses coarse registration found again in the same frame.
    pub recoveries: usize,
}

/// The target's objects in target mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetMetrics {
    pub obj_id: u32,
    pub objects: usize,
    pub add_recall: Option<f64>,
    pub adds_recall: Option<f64>,
}

/// Metrics and the per-object rows behind them.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub metrics: Metrics,
    pub objects: Vec<ObjectEval>,
}

/// The scene points of one annotated object: every depth pixel in its 2-D box (the paper's
/// truth) and, where the dataset has a visible mask, those under it.
struct ObjectPoints {
    in_box: Vec<[f32; 3]>,
    visible: Option<Vec<[f32; 3]>>,
}

/// A frame's intrinsics, width and each ground-truth object's scene points (by index).
type FrameTruth = (Intrinsics, u32, HashMap<u32, ObjectPoints>);

struct ModelData {
    vertices: Vec<[f32; 3]>,
    info: ModelInfo,
    symmetries: Vec<Matrix4<f64>>,
}

/// The dataset's truth the records are scored against, loaded once each on demand: models,
/// scenes, and per frame its intrinsics and the scene points in each annotated box.
struct Truth<'a> {
    ds: &'a Dataset,
    dataset: &'a Path,
    split: &'a str,
    info: BTreeMap<u32, ModelInfo>,
    models: HashMap<u32, ModelData>,
    scenes: HashMap<u32, Scene>,
    frames: HashMap<(u32, u32), FrameTruth>,
    /// Objects whose visible mask could not be read (their test has the box's pixels alone).
    missing_masks: usize,
}

impl Truth<'_> {
    fn load_model(&mut self, id: u32) -> Result<(), EvalError> {
        if self.models.contains_key(&id) {
            return Ok(());
        }
        let i = self.info.get(&id).cloned().ok_or_else(|| {
            EvalError::Mismatch(format!(
                "{}: object {id} is not in models_info.json",
                self.dataset.display()
            ))
        })?;
        let symmetries =
            pose::symmetry_transforms(&i.symmetries_discrete, &i.symmetries_continuous);
        let mesh = self.ds.load_model(id)?;
        self.models.insert(
            id,
            ModelData {
                vertices: mesh.vertices.points,
                info: i,
                symmetries,
            },
        );
        Ok(())
    }

    /// The frame's truth, loaded on first use (the detection test needs the scene points in
    /// each box).
    fn load_frame(&mut self, scene_id: u32, im_id: u32) -> Result<(), EvalError> {
        let key = (scene_id, im_id);
        if self.frames.contains_key(&key) {
            return Ok(());
        }
        if !self.scenes.contains_key(&scene_id) {
            let s = self.ds.scene(self.split, scene_id)?;
            self.scenes.insert(scene_id, s);
        }
        let scene = &self.scenes[&scene_id];
        let frame = scene.frames.get(&im_id).ok_or_else(|| {
            EvalError::Mismatch(format!(
                "scene {scene_id} has no image {im_id} (do the results belong to this dataset?)"
            ))
        })?;
        let mut payload = Vec::new();
        let h = frame_message(0, scene, im_id, frame, &mut payload)?;
        let mut boxes_pts = HashMap::new();
        if let Some(h) = &h {
            let depth = &payload[h.width as usize * h.height as usize * 3..];
            // Carried objects are the annotations with a visible box, in order.
            let annotated = frame
                .objects
                .iter()
                .enumerate()
                .filter(|(_, o)| o.bbox_visib.is_some())
                .map(|(gt_index, _)| gt_index);
            for ((i, g), gt_index) in h.objects().iter().enumerate().zip(annotated) {
                let mask = scene.mask_visib_path(im_id, gt_index);
                let triples = |xyz: Vec<f32>| -> Vec<[f32; 3]> {
                    xyz.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
                };
                let visible = match rgbd::load_rgb(&mask) {
                    Ok(m) if (m.width, m.height) == (h.width, h.height) => {
                        Some(triples(pixel_points(h, depth, g.bbox, |i| {
                            m.data[i] != [0, 0, 0]
                        })))
                    }
                    _ => {
                        self.missing_masks += 1;
                        None
                    }
                };
                let in_box = triples(box_points(h, depth, g.bbox));
                boxes_pts.insert(i as u32, ObjectPoints { in_box, visible });
            }
        }
        self.frames.insert(
            key,
            (frame.intrinsics, h.map_or(640, |h| h.width), boxes_pts),
        );
        Ok(())
    }
}

/// What the metrics are summed from, one method per part of a record.
#[derive(Default)]
struct Tally {
    classified: Vec<Classified>,
    stage1: Count,
    /// Records whose instance differs from stage 1's (registration kept a runner-up).
    changed: usize,
    classify_ms: Vec<f64>,
    prepare_ms: Vec<f64>,
    coarse_ms: Vec<f64>,
    icp_ms: Vec<f64>,
    object_ms: Vec<f64>,
    latency_ms: Vec<f64>,
    ratios: Vec<f64>,
    rmses: Vec<f64>,
    keypoint_ratios: Vec<f64>,
    feature_ratios: Vec<f64>,
    feature_rmses: Vec<f64>,
    icp_rmses: Vec<f64>,
    /// (inliers, true positive) of each registration with enough inliers, the paper's truth
    /// and the visible masks'.
    detections: Vec<(f64, bool)>,
    detections_visible: Vec<(f64, bool)>,
    add_ok: usize,
    adds_ok: usize,
    mssd_rel: Vec<f64>,
    mspd_rel: Vec<f64>,
    re_deg: Vec<f64>,
    te_mm: Vec<f64>,
}

impl Tally {
    /// Stage 1's answer and its time (a frame's classify time shared by its objects).
    fn classification(&mut self, rec: &ObjectRecord, objects_in_frame: usize) {
        self.classified.push(Classified {
            scene: rec.scene_id.to_string(),
            truth: rec.gt_obj_id.to_string(),
            predicted: (rec.obj_id != 0).then(|| rec.obj_id.to_string()),
        });
        self.changed += rec.stage1.is_some() as usize;
        self.stage1
            .add(rec.stage1.map_or(rec.obj_id, |s| s.0) == rec.gt_obj_id);
        self.classify_ms
            .push(rec.classify_ms / objects_in_frame.max(1) as f64);
    }

    /// Stage 2 and 3 times of a result that reached the sink, and its latency.
    fn timings(&mut self, rec: &ObjectRecord, icp: bool) {
        let Some(r) = rec.result.as_ref().filter(|r| r.status != Status::Lost) else {
            return;
        };
        self.prepare_ms.push(r.prepare_ms);
        self.coarse_ms.push(r.coarse_ms);
        if icp {
            self.icp_ms.push(r.icp_ms);
        }
        self.object_ms.push(r.prepare_ms + r.coarse_ms + r.icp_ms);
        if let (Some(a), Some(b)) = (
            rec.trace.get(Point::Capture.name()),
            rec.trace.get(Point::SinkIn.name()),
        ) {
            self.latency_ms.push(b.saturating_sub(*a) as f64 / 1e6);
        }
    }

    /// A found pose's registration figures (inlier ratios, RMSEs).
    fn registration(&mut self, row: &ObjectEval, icp_rmse_m: Option<f64>) {
        self.ratios.extend(row.inlier_ratio);
        self.rmses.extend(row.inlier_rmse_m);
        self.keypoint_ratios.extend(row.keypoint_inlier_ratio);
        self.feature_ratios.extend(row.feature_inlier_ratio);
        self.feature_rmses.extend(row.feature_rmse_m);
        self.icp_rmses.extend(icp_rmse_m);
    }

    /// A pose of the right instance: its errors (relative to the model's diameter and to a
    /// 640-pixel-wide image for BOP's recalls).
    fn pose_errors(&mut self, row: &ObjectEval, width: u32) {
        let d = row.diameter_m;
        self.add_ok += row.add_ok as usize;
        self.adds_ok += row.adds_ok as usize;
        self.mssd_rel.extend(row.mssd_m.map(|m| m / d));
        self.mspd_rel
            .extend(row.mspd_px.map(|p| p * 640.0 / width as f64));
        self.re_deg.extend(row.rotation_error_deg);
        self.te_mm.extend(row.translation_error_mm);
    }
}

/// Scores `records` of `split` of the BOP dataset at `dataset`, with the views of `views`.
pub fn evaluate(
    records: &[ObjectRecord],
    dataset: &Path,
    split: &str,
    views: Option<&PreparedViews>,
    run: RunInfo,
    opts: &Options,
) -> Result<Evaluation, EvalError> {
    let ds = Dataset::open(dataset)?;
    let mut truth = Truth {
        ds: &ds,
        dataset,
        split,
        info: ds.models_info()?,
        models: HashMap::new(),
        scenes: HashMap::new(),
        frames: HashMap::new(),
        missing_masks: 0,
    };
    let per_frame: HashMap<u64, usize> = records.iter().fold(HashMap::new(), |mut m, r| {
        *m.entry(r.seq).or_default() += 1;
        m
    });
    let mut tally = Tally::default();
    let mut out = Vec::new();
    // Replay order, whatever order the sink heard results in: rows and sums are then the
    // same for every run of the same poses.
    let mut selected: Vec<&ObjectRecord> = records
        .iter()
        .filter(|r| r.gt_obj_id != 0 && r.gt_visib_fract >= opts.min_visib_fract)
        .collect();
    selected.sort_by_key(|r| (r.seq, r.scene_id, r.im_id, r.obj_index));
    for rec in selected {
        tally.classification(rec, per_frame[&rec.seq]);
        tally.timings(rec, run.icp);
        out.push(score(rec, &mut truth, views, opts, &mut tally)?);
    }
    Ok(Evaluation {
        metrics: metrics(&truth, views, run, opts, tally, &out),
        objects: out,
    })
}

/// One record's row: the registration figures, the paper's 3-D box test and, for the right
/// instance, the pose errors; its parts go into `tally`.
fn score(
    rec: &ObjectRecord,
    truth: &mut Truth,
    views: Option<&PreparedViews>,
    opts: &Options,
    tally: &mut Tally,
) -> Result<ObjectEval, EvalError> {
    truth.load_model(rec.gt_obj_id)?;
    let correct = rec.obj_id == rec.gt_obj_id;
    let mut row = ObjectEval {
        scene_id: rec.scene_id,
        im_id: rec.im_id,
        obj_index: rec.obj_index,
        gt_obj_id: rec.gt_obj_id,
        predicted: rec.obj_id,
        outcome: rec.outcome().to_string(),
        view: None,
        inliers: 0,
        inlier_ratio: None,
        inlier_rmse_m: None,
        keypoint_inlier_ratio: None,
        feature_inlier_ratio: None,
        feature_rmse_m: None,
        box_est: None,
        box_gt: None,
        iou: None,
        mir: None,
        true_positive: false,
        box_gt_visible: None,
        iou_visible: None,
        mir_visible: None,
        true_positive_visible: false,
        diameter_m: truth.models[&rec.gt_obj_id].info.diameter_m,
        add_m: None,
        adds_m: None,
        mssd_m: None,
        mspd_px: None,
        rotation_error_deg: None,
        translation_error_mm: None,
        add_ok: false,
        adds_ok: false,
        tracking: rec.result.as_ref().and_then(|r| r.tracking),
        camera_from_model: None,
        gt_camera_from_model: rec.gt_camera_from_model.clone(),
    };
    let (Some(est), Some(gt), Some(r)) = (rec.found_pose(), rec.gt_pose(), &rec.result) else {
        return Ok(row);
    };
    row.view = Some(r.view);
    row.inliers = r.inliers;
    row.camera_from_model = Some(r.camera_from_model.clone());
    // A tracked pose has no coarse registration of its own: no coarse figures.
    if r.tracking != Some(Tracked::Tracked) {
        row.inlier_ratio = Some(r.coarse_fitness as f64);
        row.inlier_rmse_m = Some(r.coarse_inlier_rmse_m as f64);
        row.feature_inlier_ratio = Some(r.inliers as f64 / r.correspondences.max(1) as f64);
        if r.scene_keypoints > 0 {
            row.keypoint_inlier_ratio = Some(r.inliers as f64 / r.scene_keypoints as f64);
        }
        row.feature_rmse_m = Some(r.coarse_rmse_m as f64);
    }
    tally.registration(&row, r.refined.then_some(r.icp_rmse_m as f64));
    truth.load_frame(rec.scene_id, rec.im_id)?;
    let (k, width, box_pts) = &truth.frames[&(rec.scene_id, rec.im_id)];
    let view_pts = views
        .and_then(|v| v.view(rec.obj_id, r.view as usize))
        .map(|v| {
            v.fine
                .points
                .iter()
                .map(|p| transform::apply(&est, p))
                .collect::<Vec<_>>()
        });
    let est_box = view_pts.and_then(|v| boxes::robust_box(&v, opts.box_quantile));
    if let (Some(truth_pts), Some(eb)) = (box_pts.get(&rec.obj_index), est_box) {
        row.box_est = Some(eb);
        // The paper's BB_GT: every point of the box, untrimmed (its background can only
        // widen it, which MIR over BB_Est forgives).
        row.box_gt = boxes::robust_box(&truth_pts.in_box, 0.0);
        if let Some(tb) = &row.box_gt {
            row.iou = Some(boxes::iou(&eb, tb));
            row.mir = Some(boxes::mir(&eb, tb));
            row.true_positive = correct && boxes::is_true_positive(&eb, tb);
        }
        row.box_gt_visible = truth_pts
            .visible
            .as_ref()
            .and_then(|v| boxes::robust_box(v, opts.box_quantile));
        if let Some(tb) = &row.box_gt_visible {
            row.iou_visible = Some(boxes::iou(&eb, tb));
            row.mir_visible = Some(boxes::mir(&eb, tb));
            row.true_positive_visible = correct && boxes::is_true_positive(&eb, tb);
        }
    }
    if r.inliers >= opts.min_inliers {
        tally.detections.push((r.inliers as f64, row.true_positive));
        if row.box_gt_visible.is_some() {
            tally
                .detections_visible
                .push((r.inliers as f64, row.true_positive_visible));
        }
    }
    if correct {
        let model = &truth.models[&rec.gt_obj_id];
        let v = &model.vertices;
        let d = model.info.diameter_m;
        let (a, s) = (add(v, &est, &gt), add_s(v, &est, &gt));
        let symmetric = !model.symmetries.is_empty();
        row.add_ok = (if symmetric { s } else { a }) < 0.1 * d;
        row.adds_ok = s < 0.1 * d;
        let m = pose::mssd(v, &est, &gt, &model.symmetries);
        let p = pose::mspd(v, k, &est, &gt, &model.symmetries);
        let re = pose::rotation_error_sym_rad(&est, &gt, &model.symmetries).to_degrees();
        let te = pose::translation_error_m(&est, &gt) * 1000.0;
        (row.add_m, row.adds_m, row.mssd_m, row.mspd_px) = (Some(a), Some(s), Some(m), Some(p));
        (row.rotation_error_deg, row.translation_error_mm) = (Some(re), Some(te));
        tally.pose_errors(&row, *width);
    }
    Ok(row)
}

/// The run's metrics from its tally and rows.
fn metrics(
    truth: &Truth,
    views: Option<&PreparedViews>,
    run: RunInfo,
    opts: &Options,
    tally: Tally,
    out: &[ObjectEval],
) -> Metrics {
    let (ds, dataset, missing_masks) = (truth.ds, truth.dataset, truth.missing_masks);
    let Tally {
        classified,
        stage1,
        changed,
        classify_ms,
        prepare_ms,
        coarse_ms,
        icp_ms,
        object_ms,
        latency_ms,
        ratios,
        rmses,
        keypoint_ratios,
        feature_ratios,
        feature_rmses,
        icp_rmses,
        detections,
        detections_visible,
        add_ok,
        adds_ok,
        mut mssd_rel,
        mut mspd_rel,
        re_deg,
        te_mm,
    } = tally;
    let n = out.len();
    // Misses count with an infinite error in BOP's recalls.
    mssd_rel.resize(n, f64::INFINITY);
    mspd_rel.resize(n, f64::INFINITY);
    let accuracy = Accuracy::of(&classified);
    // A tracked pose comes from ICP following the object, not from a coarse registration's
    // inliers: a curve over the minimum inlier count says nothing of it.
    let curve_of = |d: &[(f64, bool)]| {
        if run.tracked {
            Vec::new()
        } else {
            pr_curve(d, n, opts.min_inliers as f64)
        }
    };
    let curve = curve_of(&detections);
    let scores_curve = !run.tracked;
    // The visible masks' test only where every scored object had a mask.
    let visible = missing_masks == 0 && out.iter().any(|o| o.box_gt_visible.is_some());
    let curve_visible = curve_of(&detections_visible);
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let has_poses = run.frames > 0 && out.iter().any(|o| o.outcome != "classified_only");
    let frac = |k: usize| (n > 0 && has_poses).then(|| k as f64 / n as f64);
    let mut stage_ms = BTreeMap::new();
    for (name, v) in [
        ("classify", &classify_ms),
        ("prepare", &prepare_ms),
        ("coarse", &coarse_ms),
        ("icp", &icp_ms),
        ("object", &object_ms),
        ("latency", &latency_ms),
    ] {
        if let Some(s) = Stats::of(v) {
            stage_ms.insert(name.to_string(), s);
        }
    }
    let mut fps = BTreeMap::new();
    let m = |k: &str| stage_ms.get(k).map(|s: &Stats| s.mean);
    for k in ["classify", "prepare", "coarse", "icp"] {
        if let Some(v) = m(k).filter(|v| *v > 0.0) {
            fps.insert(k.into(), 1000.0 / v);
        }
    }
    if let Some(o) = m("object").filter(|o| *o > 0.0) {
        fps.insert("coarse_icp".into(), 1000.0 / o);
        fps.insert(
            "one_target".into(),
            1000.0 / (o + m("classify").unwrap_or(0.0)),
        );
    }
    if run.wall_s > 0.0 {
        fps.insert("frames".into(), run.frames as f64 / run.wall_s);
    }
    let mut notes = vec![
        format!(
            "{n} objects: ground-truth boxes with visible fraction >= {}",
            opts.min_visib_fract
        ),
        "a wrong instance, no pose or a failed job counts as a miss in every recall".into(),
        "ADD(-S): ADD-S for objects with symmetries in models_info.json, ADD otherwise".into(),
    ];
    if !has_poses {
        notes.push("no stage 2 ran: no detection or pose metrics".into());
    }
    notes.push("3-D box test (the paper's): BB_GT from every depth pixel in the annotated 2-D box, MIR = BB_GT ∩ BB_Est / BB_Est; `*_visible`: the pixels under the visible mask instead".into());
    if missing_masks > 0 {
        notes.push(format!(
            "{missing_masks} objects without a readable visible mask: no `*_visible` test"
        ));
    }
    if views.is_none() {
        notes.push("no model database given: no 3-D box test (IoU/MIR, AUC)".into());
    }
    if run.tracked {
        notes.push("tracked run: the 3-D box test counts true positives (IoU/MIR) but gives no precision-recall curve over the minimum inlier count, no AUC and no AP: a tracked pose comes from ICP following the object, with no coarse inlier count".into());
    }
    let tracking = run.tracked.then(|| {
        let events: Vec<Tracked> = out.iter().filter_map(|o| o.tracking).collect();
        let count = |of: &[Tracked]| events.iter().filter(|e| of.contains(e)).count();
        let object_frames = events.len();
        let tracked = count(&[Tracked::Tracked]);
        let deferred = count(&[Tracked::Deferred, Tracked::Suspended]);
        let coarse_calls = object_frames - tracked - deferred;
        TrackingMetrics {
            object_frames,
            tracked,
            coarse_calls,
            coarse_calls_per_object_frame: coarse_calls as f64 / object_frames.max(1) as f64,
            deferred,
            track_losses: count(&[Tracked::Recovered, Tracked::Lost, Tracked::Suspended]),
            recoveries: count(&[Tracked::Recovered]),
        }
    });
    let target = run.target.map(|id| {
        let rows: Vec<&ObjectEval> = out.iter().filter(|o| o.gt_obj_id == id).collect();
        let k = rows.len();
        let frac = |ok: usize| (k > 0 && has_poses).then(|| ok as f64 / k as f64);
        TargetMetrics {
            obj_id: id,
            objects: k,
            add_recall: frac(rows.iter().filter(|o| o.add_ok).count()),
            adds_recall: frac(rows.iter().filter(|o| o.adds_ok).count()),
        }
    });
    let fps_end_to_end = (run.wall_s > 0.0).then(|| run.frames as f64 / run.wall_s);
    Metrics {
        dataset: dataset.display().to_string(),
        fps_end_to_end,
        tracking,
        target,
        run,
        objects: n,
        accuracy: accuracy.overall.accuracy,
        classification: accuracy,
        stage1_accuracy: (changed > 0).then_some(Stage1Accuracy {
            count: stage1,
            changed,
        }),
        instance_names: ds
            .object_names()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        found: out.iter().filter(|o| o.outcome == "found").count(),
        true_positives: out.iter().filter(|o| o.true_positive).count(),
        auc: (scores_curve && has_poses && views.is_some()).then(|| auc(&curve)),
        ap: (scores_curve && has_poses && views.is_some()).then(|| average_precision(&curve)),
        pr_curve: curve,
        true_positives_visible: visible
            .then(|| out.iter().filter(|o| o.true_positive_visible).count()),
        auc_visible: (visible && scores_curve && has_poses && views.is_some())
            .then(|| auc(&curve_visible)),
        ap_visible: (visible && scores_curve && has_poses && views.is_some())
            .then(|| average_precision(&curve_visible)),
        inlier_ratio: mean(&ratios),
        rmse: mean(&rmses),
        keypoint_inlier_ratio: mean(&keypoint_ratios),
        feature_inlier_ratio: mean(&feature_ratios),
        feature_rmse: mean(&feature_rmses),
        icp_rmse: mean(&icp_rmses),
        add_recall: frac(add_ok),
        adds_recall: frac(adds_ok),
        mssd_recall: (has_poses && n > 0)
            .then(|| pose::average_recall(&mssd_rel, &thresholds(0.05))),
        mspd_recall: (has_poses && n > 0)
            .then(|| pose::average_recall(&mspd_rel, &thresholds(5.0))),
        rotation_error_deg_median: (!re_deg.is_empty()).then(|| median(&re_deg)),
        translation_error_mm_median: (!te_mm.is_empty()).then(|| median(&te_mm)),
        fps,
        detection_precision: None,
        detection_recall: None,
        detection_f1: None,
        stage_ms,
        notes,
    }
}

/// BOP's ten thresholds `step, 2 step, ..., 10 step`.
fn thresholds(step: f64) -> Vec<f64> {
    (1..=10).map(|i| i as f64 * step).collect()
}
