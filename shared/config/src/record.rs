//! What the sink writes, typed: one line of `results.jsonl` per object of a frame (its ground
//! truth, what stage 1 predicted, what the plan decided, and the pose result when it was
//! registered) and `summary.json`. The sink writes these from the messages it receives and the
//! in-process runner builds them from the same messages, so the evaluation reads one format
//! whichever way the pipeline ran.

use std::collections::BTreeMap;
use std::path::Path;

use posepipe_ipc::msg::{Detection, Detections, JobStatus, ObjectState, Point, PoseResult, Trace};
use posepipe_ipc::published::{ObjectResult, ResultStatus};
use posepipe_registration::transform::from_row_major;
use serde::{Deserialize, Serialize};

/// How a registered object ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Found,
    NotFound,
    Failed,
    /// No result reached the sink before it stopped.
    Lost,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Found => "found",
            Status::NotFound => "not_found",
            Status::Failed => "failed",
            Status::Lost => "lost",
        }
    }
}

/// An object of a frame, as the sink accounts for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    /// Index of the object in the frame: among its annotated visible objects, or its proposals.
    pub obj_index: u32,
    /// Predicted instance (the ground-truth one when the classifier is disabled; 0: none).
    pub obj_id: u32,
    /// Classifier probability of the predicted instance.
    pub score: f32,
    /// Stage 1's own answer (instance, probability) where stage 2 registered its runners-up
    /// and kept another instance (`posepipe_stages::verify`); `obj_id` and `score` are then
    /// the kept one's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage1: Option<(u32, f32)>,
    pub gt_obj_id: u32,
    pub gt_visib_fract: f32,
    /// `[x, y, w, h]` pixels of the annotated visible part.
    pub gt_bbox: [i32; 4],
    /// `[x, y, w, h]` pixels of the box the stages used (the annotated one, or a proposal's).
    #[serde(default)]
    pub bbox: [i32; 4],
    /// Row-major 4x4, metres.
    pub gt_camera_from_model: Vec<f64>,
    /// What the plan decided for it.
    pub state: ObjectState,
    /// Stage 1 of the whole frame (all its boxes).
    pub classify_ms: f64,
    /// The frame's boxes stage 1 ran on (with tracking, the others kept their label).
    #[serde(default)]
    pub boxes_classified: u64,
    /// Monotonic ns at each trace point reached.
    pub trace: BTreeMap<String, u64>,
    /// The pose result, for registered objects (and `lost` ones).
    #[serde(flatten)]
    pub result: Option<ResultFields>,
}

/// The fields a pose result adds to its object's line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultFields {
    pub status: Status,
    pub reason: String,
    #[serde(default)]
    pub worker: u32,
    #[serde(default)]
    pub attempt: u32,
    /// The chosen stored view.
    #[serde(default)]
    pub view: u32,
    /// Feature correspondences within the inlier distance after the coarse pose.
    #[serde(default)]
    pub inliers: u32,
    /// Feature correspondences considered.
    #[serde(default)]
    pub correspondences: u32,
    /// RMS distance of those correspondences (metres).
    #[serde(default)]
    pub coarse_rmse_m: f32,
    /// Open3D's fitness of the coarse pose (what its RANSAC and FGR return): the chosen view's
    /// keypoints with a scene keypoint within the inlier distance, over the view's keypoints.
    #[serde(default)]
    pub coarse_fitness: f32,
    /// Open3D's inlier RMSE of those pairs (metres).
    #[serde(default)]
    pub coarse_inlier_rmse_m: f32,
    /// The chosen view's colour agreement at its coarse pose (what weighed its inliers), where
    /// colour had a say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_agreement: Option<f32>,
    /// Keypoints of the prepared scene crop.
    #[serde(default)]
    pub scene_keypoints: u32,
    /// Coarse candidate poses stage 3 started from.
    #[serde(default)]
    pub candidates: u32,
    #[serde(default)]
    pub refined: bool,
    /// The candidate the refined pose came from.
    #[serde(default)]
    pub icp_start: u32,
    #[serde(default)]
    pub icp_fitness: f32,
    #[serde(default)]
    pub icp_rmse_m: f32,
    #[serde(default)]
    pub prepare_ms: f64,
    #[serde(default)]
    pub coarse_ms: f64,
    #[serde(default)]
    pub icp_ms: f64,
    /// Row-major 4x4, metres (empty when lost).
    #[serde(default)]
    pub camera_from_model: Vec<f64>,
    /// With tracking: where the pose came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking: Option<Tracked>,
    /// With tracking: the object's track.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<u64>,
    /// The coarse candidate poses of the chosen view stage 3 started from (row-major 4x4,
    /// metres, best first), for looking at a run (`--rerun`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub coarse_candidates: Vec<Vec<f64>>,
}

pub use posepipe_ipc::msg::Tracked;

/// Why `results.jsonl` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} line {line}: not a posepipe result line: {source}")]
    Line {
        path: std::path::PathBuf,
        line: usize,
        source: serde_json::Error,
    },
}

/// The trace points reached, by name.
pub fn trace_map(t: &Trace) -> BTreeMap<String, u64> {
    Point::ALL
        .iter()
        .filter_map(|&p| t.at(p).map(|ns| (p.name().to_string(), ns)))
        .collect()
}

impl ObjectRecord {
    /// The line of one object of a frame's detections; `trace` is the frame's.
    pub fn detection(d: &Detections, det: &Detection, trace: &Trace) -> ObjectRecord {
        ObjectRecord {
            seq: d.seq,
            scene_id: d.scene_id,
            im_id: d.im_id,
            obj_index: det.obj_index,
            obj_id: det.obj_id,
            score: det.score,
            stage1: None,
            gt_obj_id: det.gt.obj_id,
            gt_visib_fract: det.gt.visib_fract,
            gt_bbox: det.gt.bbox,
            bbox: det.bbox,
            gt_camera_from_model: det.gt.camera_from_model.to_vec(),
            // The plan only writes known states; an unknown number reads as a bad box.
            state: ObjectState::from_u32(det.state).unwrap_or(ObjectState::BadBox),
            classify_ms: d.classify_ns as f64 / 1e6,
            boxes_classified: d.classified,
            trace: trace_map(trace),
            result: None,
        }
    }

    /// Adds a pose result; its trace (which carries the frame's points too) replaces the
    /// frame's.
    pub fn set_result(&mut self, r: &PoseResult, trace: &Trace) {
        self.trace = trace_map(trace);
        if r.obj_id != 0 && r.obj_id != self.obj_id && r.job_status() == Some(JobStatus::Found) {
            self.stage1 = Some((self.obj_id, self.score));
            (self.obj_id, self.score) = (r.obj_id, r.score);
        }
        self.result = Some(ResultFields {
            status: match JobStatus::from_u32(r.status) {
                Some(JobStatus::Found) => Status::Found,
                Some(JobStatus::NotFound) => Status::NotFound,
                // A result no stage finished is a failure.
                Some(JobStatus::Failed) | None => Status::Failed,
            },
            reason: r.reason().to_string(),
            worker: r.worker,
            attempt: r.attempt,
            view: r.view,
            inliers: r.inliers,
            correspondences: r.correspondences,
            coarse_rmse_m: r.coarse_rmse,
            coarse_fitness: r.coarse_fitness,
            coarse_inlier_rmse_m: r.coarse_dense_rmse,
            color_agreement: (r.color_agreement >= 0.0).then_some(r.color_agreement),
            scene_keypoints: r.scene_keypoints,
            candidates: r.candidate_count,
            refined: r.refined == 1,
            icp_start: r.icp_start,
            icp_fitness: r.icp_fitness,
            icp_rmse_m: r.icp_rmse,
            prepare_ms: r.prepare_ns as f64 / 1e6,
            coarse_ms: r.coarse_ns as f64 / 1e6,
            icp_ms: r.icp_ns as f64 / 1e6,
            camera_from_model: r.camera_from_model.to_vec(),
            tracking: Tracked::from_u32(r.tracking),
            track_id: (r.track_id != 0).then_some(r.track_id),
            coarse_candidates: r.candidates().iter().map(|c| c.to_vec()).collect(),
        });
    }

    /// Marks a dispatched object whose result never arrived, saying why it stopped waiting.
    pub fn set_lost(&mut self, reason: &str) {
        self.result = Some(ResultFields {
            status: Status::Lost,
            reason: reason.into(),
            worker: 0,
            attempt: 0,
            view: 0,
            inliers: 0,
            correspondences: 0,
            coarse_rmse_m: 0.0,
            coarse_fitness: 0.0,
            coarse_inlier_rmse_m: 0.0,
            color_agreement: None,
            scene_keypoints: 0,
            candidates: 0,
            refined: false,
            icp_start: 0,
            icp_fitness: 0.0,
            icp_rmse_m: 0.0,
            prepare_ms: 0.0,
            coarse_ms: 0.0,
            icp_ms: 0.0,
            camera_from_model: Vec::new(),
            tracking: None,
            track_id: None,
            coarse_candidates: Vec::new(),
        });
    }

    /// found / not_found / failed / lost for registered objects, else the plan's state.
    pub fn outcome(&self) -> &'static str {
        match &self.result {
            Some(r) => r.status.name(),
            None => self.state.name(),
        }
    }

    /// The object as the run publishes it ([`posepipe_ipc::published`]).
    pub fn published(&self) -> ObjectResult {
        let mut o = ObjectResult {
            obj_index: self.obj_index,
            obj_id: self.obj_id,
            score: self.score,
            state: self.state as u32,
            bbox: self.bbox,
            ..Default::default()
        };
        if let Some(r) = &self.result {
            let ns = |ms: f64| (ms * 1e6).round() as u64;
            o.status = match r.status {
                Status::Found => ResultStatus::Found,
                Status::NotFound => ResultStatus::NotFound,
                Status::Failed => ResultStatus::Failed,
                Status::Lost => ResultStatus::Lost,
            } as u32;
            if let Ok(m) = <[f64; 16]>::try_from(r.camera_from_model.as_slice()) {
                o.camera_from_model = m;
            }
            o.prepare_ns = ns(r.prepare_ms);
            o.coarse_ns = ns(r.coarse_ms);
            o.icp_ns = ns(r.icp_ms);
            o.view = r.view;
            o.inliers = r.inliers;
            o.fitness = r.icp_fitness;
            o.rmse_m = r.icp_rmse_m;
            o.refined = r.refined as u32;
        }
        o
    }

    /// The estimated pose, when one was found.
    pub fn found_pose(&self) -> Option<nalgebra::Matrix4<f64>> {
        let r = self.result.as_ref()?;
        (r.status == Status::Found).then(|| pose(&r.camera_from_model))?
    }

    pub fn gt_pose(&self) -> Option<nalgebra::Matrix4<f64>> {
        pose(&self.gt_camera_from_model)
    }

    /// BOP's results line (scene_id,im_id,obj_id,score,R,t,time; R row-major, t in mm, time in
    /// s from capture to `end_point`) for a found pose.
    pub fn bop_line(&self) -> Option<String> {
        let r = self.result.as_ref()?;
        if r.status != Status::Found || r.camera_from_model.len() != 16 {
            return None;
        }
        let m = &r.camera_from_model;
        let rot: Vec<String> = [0, 1, 2, 4, 5, 6, 8, 9, 10]
            .iter()
            .map(|&i| format!("{:.6}", m[i]))
            .collect();
        let t: Vec<String> = [3, 7, 11]
            .iter()
            .map(|&i| format!("{:.3}", m[i] * 1000.0))
            .collect();
        let secs = match (
            self.trace.get(Point::Capture.name()),
            self.trace.get(Point::SinkIn.name()),
        ) {
            (Some(a), Some(b)) => b.saturating_sub(*a) as f64 / 1e9,
            _ => -1.0,
        };
        Some(format!(
            "{},{},{},{},{},{},{secs:.6}",
            self.scene_id,
            self.im_id,
            self.obj_id,
            self.score,
            rot.join(" "),
            t.join(" ")
        ))
    }
}

fn pose(row_major: &[f64]) -> Option<nalgebra::Matrix4<f64>> {
    <&[f64; 16]>::try_from(row_major).ok().map(from_row_major)
}

/// `summary.json`: what the sink accounted for.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    pub run: String,
    /// classify / coarse / refine, or the ground-truth instances note.
    pub stages_ran: Vec<String>,
    /// From the frame-source's stream end (`None`: it never arrived).
    pub frames_sent: Option<u64>,
    /// Frames the source could not read, skipped before sending.
    pub frames_skipped_at_source: u64,
    /// The same by reason (unreadable, colour_and_depth_sizes_differ, not_the_stream_size).
    #[serde(default)]
    pub frames_skipped_by_reason: BTreeMap<String, u64>,
    pub frames_received: u64,
    pub frames_dropped: FramesDropped,
    /// Frames the depth detector found nothing in, by reason (no_valid_depth, no_plane,
    /// nothing_on_surface).
    #[serde(default)]
    pub frames_without_objects: BTreeMap<String, u64>,
    /// Objects accounted for (one record each).
    pub objects: u64,
    /// Visible objects beyond the per-frame message limit, not carried.
    pub objects_over_message_limit: u64,
    /// Records by outcome (found, not_found, failed, lost, or the plan's state).
    pub outcomes: BTreeMap<String, u64>,
    pub lost: u64,
    /// Messages heard twice (must be 0).
    pub duplicates: u64,
    /// Jobs answered twice, no message heard twice: both attempts of a retried job (its
    /// first worker's result was on its way when the worker looked gone), or a worker's
    /// result and the dispatcher giving the job up. The first answer is the record.
    #[serde(default)]
    pub second_answers: u64,
    /// Results for a frame the sink had already closed (past `sink.max_open_frames`):
    /// counted, not written.
    #[serde(default)]
    pub late_results: u64,
    /// Frames closed by the watermark with objects still missing (those objects are `lost`).
    #[serde(default)]
    pub frames_closed_by_watermark: u64,
    /// Messages a stage's input refused on receipt, `"<process>: <topic>: <reason>"`; the
    /// message was skipped and the stage went on.
    #[serde(default)]
    pub refused_messages: BTreeMap<String, u64>,
    /// Results for no object the classifier announced as dispatched (a frame never
    /// announced, an object not dispatched, or past the bound on results held for frames not
    /// yet announced): counted, not written.
    pub results_without_detection: u64,
    pub interrupted: bool,
    /// First frame to the end, seconds.
    pub elapsed_s: f64,
    pub fps: f64,
    pub wall_s: f64,
    /// From each frame's capture (a camera's own timestamp, on the trace clock) to its
    /// result published on `posepipe/<run>/results`, over the frames published.
    #[serde(default)]
    pub capture_to_result: Option<crate::latency::Percentiles>,
    /// What a camera source saw of its camera (`source.format = "camera"`).
    #[serde(default)]
    pub camera: Option<CameraSeen>,
}

/// What a camera source saw of its camera: the frames it took, the camera's settings and its
/// rate.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraSeen {
    /// Frames taken from the camera service (sent on, or skipped).
    pub frames_taken: u64,
    /// The camera's settings as they came, each with the frames that had them, in the order
    /// first seen (a camera that changes mode shows more than one), at most
    /// [`CameraSeen::MAX_SETTINGS`]; `settings_not_kept` counts frames of further ones.
    pub settings: Vec<CameraSettings>,
    #[serde(default)]
    pub settings_not_kept: u64,
    /// Frames the camera published per second of its own capture clock (taken or replaced
    /// in the queue: its `seq` span over its `capture_ns` span); `None` before two frames.
    pub published_hz: Option<f64>,
}

/// One camera mode: its frame size, pinhole intrinsics (pixels), depth scale (metres a
/// unit), colour order and capture clock.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraSettings {
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy.
    pub intrinsics: [f32; 4],
    pub depth_scale_m: f32,
    /// `rgb8` or `bgr8`.
    pub color: String,
    /// `monotonic`, `realtime` or `device`.
    pub clock: String,
    pub frames: u64,
}

impl CameraSeen {
    pub const MAX_SETTINGS: usize = 8;
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FramesDropped {
    /// Sequence gaps seen by the classifier (its input queue dropped the oldest).
    pub classifier_input_queue: u64,
    /// Frames the classifier skipped unprocessed for a newer one (`source.overload =
    /// "newest"`).
    #[serde(default)]
    pub stale: u64,
    /// Sequence gaps the sink saw on its detections input beyond those the classifier
    /// reported (a drop-oldest detections queue).
    #[serde(default)]
    pub detections_queue: u64,
    /// Sent and neither received nor seen dropped.
    pub unaccounted: Option<u64>,
}

impl Summary {
    /// Reads a sink's `summary.json`.
    pub fn read(path: &Path) -> Result<Summary, ReadError> {
        let text = std::fs::read_to_string(path).map_err(|source| ReadError::Io {
            path: path.to_owned(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| ReadError::Line {
            path: path.to_owned(),
            line: 1,
            source,
        })
    }
}

/// Reads a sink's `results.jsonl` (blank lines skipped).
pub fn read_results(path: &Path) -> Result<Vec<ObjectRecord>, ReadError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| ReadError::Line {
                path: path.to_owned(),
                line: i + 1,
                source,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_ipc::msg::GtObject;
    use posepipe_registration::transform::to_row_major;

    fn record() -> ObjectRecord {
        let d = Detections {
            seq: 4,
            scene_id: 2,
            im_id: 7,
            classify_ns: 3_000_000,
            ..Default::default()
        };
        let det = Detection {
            obj_index: 1,
            obj_id: 5,
            score: 0.75,
            state: ObjectState::Dispatched as u32,
            bbox: [1, 2, 3, 4],
            gt: GtObject {
                obj_id: 5,
                visib_fract: 0.9,
                bbox: [1, 2, 3, 4],
                camera_from_model: to_row_major(&nalgebra::Matrix4::identity()),
            },
        };
        ObjectRecord::detection(&d, &det, &Trace::default())
    }

    #[test]
    fn a_line_reads_back_equal_with_and_without_a_result() {
        let mut rec = record();
        let back: ObjectRecord =
            serde_json::from_str(&serde_json::to_string(&rec).unwrap()).unwrap();
        assert_eq!(back, rec);
        assert_eq!(back.outcome(), "dispatched");
        let mut r = PoseResult {
            status: JobStatus::Found as u32,
            inliers: 12,
            camera_from_model: to_row_major(&nalgebra::Matrix4::new_translation(
                &nalgebra::Vector3::new(0.1, 0.2, 1.0 / 3.0),
            )),
            ..Default::default()
        };
        r.set_reason("");
        rec.set_result(&r, &Trace::default());
        let text = serde_json::to_string(&rec).unwrap();
        assert!(text.contains("\"status\":\"found\""), "{text}");
        let back: ObjectRecord = serde_json::from_str(&text).unwrap();
        assert_eq!(back, rec);
        assert_eq!(back.found_pose().unwrap()[(2, 3)], 1.0 / 3.0);
        let bop = back.bop_line().unwrap();
        assert!(bop.starts_with("2,7,5,0.75,1.000000 0.000000"), "{bop}");
        assert!(bop.contains("100.000 200.000 333.333"), "{bop}");
        assert_eq!(back.stage1, None);
        // Stage 2 kept another instance than stage 1's: the line says both.
        let mut rec = record();
        rec.set_result(
            &PoseResult {
                obj_id: 9,
                score: 0.2,
                ..r
            },
            &Trace::default(),
        );
        assert_eq!(
            (rec.obj_id, rec.score, rec.stage1),
            (9, 0.2, Some((5, 0.75)))
        );
        let back: ObjectRecord =
            serde_json::from_str(&serde_json::to_string(&rec).unwrap()).unwrap();
        assert_eq!(back, rec);
    }

    #[test]
    fn a_bad_line_is_named() {
        let dir = std::env::temp_dir().join(format!("pp-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("results.jsonl");
        let good = serde_json::to_string(&record()).unwrap();
        std::fs::write(&path, format!("{good}\n\n{{\"seq\": 1}}\n")).unwrap();
        let err = read_results(&path).unwrap_err().to_string();
        assert!(err.contains("line 3"), "{err}");
        std::fs::write(&path, format!("{good}\n")).unwrap();
        assert_eq!(read_results(&path).unwrap().len(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }
}
