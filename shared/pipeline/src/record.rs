//! One line of the sink's `results.jsonl`: an object of a frame with its ground truth, what
//! stage 1 predicted, and the pose result when it was registered. The sink writes these from
//! the messages it receives and the in-process runner builds them from the same messages, so
//! the evaluation reads one format whichever way the pipeline ran.

use std::collections::BTreeMap;
use std::path::Path;

use posepipe_ipc::msg::{Detection, Detections, JobStatus, ObjectState, Point, PoseResult, Trace};
use serde::{Deserialize, Serialize};

/// An object of a frame, as the sink accounts for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    /// Index of the object in the frame's ground-truth list.
    pub obj_index: u32,
    /// Predicted instance (the ground-truth one when the classifier is disabled; 0: none).
    pub obj_id: u32,
    /// Classifier probability of the predicted instance.
    pub score: f32,
    pub gt_obj_id: u32,
    pub gt_visib_fract: f32,
    /// `[x, y, w, h]` pixels of the visible part: the box the stages used.
    pub gt_bbox: [i32; 4],
    /// Row-major 4x4, metres.
    pub gt_camera_from_model: Vec<f64>,
    /// What the classifier did with it ([`ObjectState::name`]).
    pub state: String,
    /// Stage 1 of the whole frame (all its boxes).
    pub classify_ms: f64,
    /// Monotonic ns at each trace point reached.
    pub trace: BTreeMap<String, u64>,
    /// The pose result, for registered objects (and `lost` ones).
    #[serde(flatten)]
    pub result: Option<ResultFields>,
}

/// The fields a pose result adds to its object's line.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ResultFields {
    /// found, not_found, failed, or lost (no result reached the sink).
    pub status: String,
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
    #[serde(default)]
    pub coarse_rmse_m: f32,
    #[serde(default)]
    pub refined: bool,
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
}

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
            gt_obj_id: det.gt.obj_id,
            gt_visib_fract: det.gt.visib_fract,
            gt_bbox: det.gt.bbox,
            gt_camera_from_model: det.gt.camera_from_model.to_vec(),
            state: ObjectState::from_u32(det.state)
                .map(|s| s.name())
                .unwrap_or("unknown")
                .to_string(),
            classify_ms: d.classify_ns as f64 / 1e6,
            trace: trace_map(trace),
            result: None,
        }
    }

    /// Adds a pose result; its trace (which carries the frame's points too) replaces the
    /// frame's.
    pub fn set_result(&mut self, r: &PoseResult, trace: &Trace) {
        self.trace = trace_map(trace);
        self.result = Some(ResultFields {
            status: match JobStatus::from_u32(r.status) {
                Some(JobStatus::Found) => "found",
                Some(JobStatus::NotFound) => "not_found",
                Some(JobStatus::Failed) => "failed",
                None => "unknown",
            }
            .to_string(),
            reason: r.reason().to_string(),
            worker: r.worker,
            attempt: r.attempt,
            view: r.view,
            inliers: r.inliers,
            correspondences: r.correspondences,
            coarse_rmse_m: r.coarse_rmse,
            refined: r.refined == 1,
            icp_fitness: r.icp_fitness,
            icp_rmse_m: r.icp_rmse,
            prepare_ms: r.prepare_ns as f64 / 1e6,
            coarse_ms: r.coarse_ns as f64 / 1e6,
            icp_ms: r.icp_ns as f64 / 1e6,
            camera_from_model: r.camera_from_model.to_vec(),
        });
    }

    /// Marks a dispatched object whose result never arrived.
    pub fn set_lost(&mut self) {
        self.result = Some(ResultFields {
            status: "lost".into(),
            reason: "no result reached the sink before it stopped".into(),
            ..Default::default()
        });
    }

    /// found / not_found / failed / lost for registered objects, else the classifier's state.
    pub fn outcome(&self) -> &str {
        match &self.result {
            Some(r) => &r.status,
            None => &self.state,
        }
    }

    /// The estimated pose, when one was found.
    pub fn found_pose(&self) -> Option<nalgebra::Matrix4<f64>> {
        let r = self.result.as_ref()?;
        (r.status == "found" && r.camera_from_model.len() == 16)
            .then(|| nalgebra::Matrix4::from_row_slice(&r.camera_from_model))
    }

    pub fn gt_pose(&self) -> Option<nalgebra::Matrix4<f64>> {
        (self.gt_camera_from_model.len() == 16)
            .then(|| nalgebra::Matrix4::from_row_slice(&self.gt_camera_from_model))
    }

    /// BOP's results line (scene_id,im_id,obj_id,score,R,t,time; R row-major, t in mm, time in
    /// s from capture to `end_point`) for a found pose.
    pub fn bop_line(&self) -> Option<String> {
        let r = self.result.as_ref()?;
        if r.status != "found" || r.camera_from_model.len() != 16 {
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
            gt: GtObject {
                obj_id: 5,
                visib_fract: 0.9,
                bbox: [1, 2, 3, 4],
                camera_from_model: crate::to_array(&nalgebra::Matrix4::identity()),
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
            camera_from_model: crate::to_array(&nalgebra::Matrix4::new_translation(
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
