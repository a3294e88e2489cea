//! Tracking: register an object once, then follow it frame to frame by ICP from its last pose,
//! and run coarse registration again only for a new object, on loss, and as a periodic check
//! (the paper's scheduled execution).
//!
//! Rules:
//! - **Tracks** belong to one scene (a sequence): a frame of another scene starts over. A track
//!   unseen for more than `max_missed_frames` frames is dropped.
//! - **Association**: with annotated boxes, the annotated object (same ground-truth id); with
//!   proposals, a track of the same predicted instance whose last box overlaps (IoU >=
//!   `match_iou`) or whose last 3-D centroid is within `match_distance_m`, the best overlap
//!   first. One track per object and frame.
//! - **Start**: the last `camera_from_model`, moved by the last frame-to-frame motion when the
//!   track was seen in the two frames before (constant velocity in the camera frame: objects
//!   stand still, the camera moves smoothly).
//! - **Coarse**: a new track; a track last coarse-checked `check_every_n_frames` frames ago; a
//!   tracked ICP that lost it: fitness under `min_fitness`, inlier RMSE over `max_rmse_m`, or
//!   the pose moved from the start by more than `max_jump_m` / `max_jump_deg`. A loss that
//!   coarse recovers counts as a recovery; one it cannot is reported not found, the track
//!   ends and its reason says so.

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use posepipe_registration::icp::RegistrationResult;

/// `[track]` of the config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackParams {
    pub enabled: bool,
    pub check_every_n_frames: u64,
    pub min_fitness: f64,
    pub max_rmse_m: f64,
    pub max_jump_m: f64,
    pub max_jump_deg: f64,
    pub match_iou: f64,
    pub match_distance_m: f64,
    pub max_missed_frames: u64,
    /// Levenberg-Marquardt damping of the tracked ICP (`IcpParams::damping`): from a start a
    /// centimetre off, a can's or a flashlight's free direction otherwise throws it metres off.
    pub icp_damping: f64,
    /// Follow the instance's stored views merged in the model frame (the whole model) instead
    /// of the one view coarse chose.
    pub merged_views: bool,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            enabled: false,
            check_every_n_frames: 15,
            min_fitness: 0.3,
            max_rmse_m: 0.006,
            max_jump_m: 0.02,
            max_jump_deg: 10.0,
            match_iou: 0.3,
            match_distance_m: 0.05,
            max_missed_frames: 5,
            icp_damping: 1e-3,
            merged_views: false,
        }
    }
}

/// An object of a frame as the tracker sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sighting {
    /// Predicted instance.
    pub obj_id: u32,
    /// The annotated object (0: a proposal).
    pub gt_obj_id: u32,
    /// `[x, y, w, h]` pixels.
    pub bbox: [i32; 4],
    /// Mean of its scene points (camera frame, metres).
    pub centroid: [f64; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub obj_id: u32,
    pub gt_obj_id: u32,
    pub bbox: [i32; 4],
    pub centroid: [f64; 3],
    pub camera_from_model: Matrix4<f64>,
    /// The pose one frame before `camera_from_model`, when the track was seen then.
    pub previous: Option<Matrix4<f64>>,
    /// The stored view the coarse stage chose (ICP follows it).
    pub view: u32,
    pub last_seq: u64,
    pub last_coarse_seq: u64,
    /// A sighting of this frame continues it already.
    taken: bool,
}

/// What to do with a sighting.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// ICP of the track's view from `start`.
    Follow { track: usize, start: Matrix4<f64> },
    /// Coarse registration, then ICP.
    Coarse { track: Option<usize>, why: Why },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Why {
    New,
    Check,
    /// The tracked ICP lost it (a recovery attempt).
    Lost,
}

/// The tracks of one sequence.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    pub params: TrackParams,
    pub tracks: Vec<Track>,
    scene: Option<u32>,
}

fn iou(a: [i32; 4], b: [i32; 4]) -> f64 {
    let (ax1, ay1, ax2, ay2) = (a[0], a[1], a[0] + a[2], a[1] + a[3]);
    let (bx1, by1, bx2, by2) = (b[0], b[1], b[0] + b[2], b[1] + b[3]);
    let w = (ax2.min(bx2) - ax1.max(bx1)).max(0) as f64;
    let h = (ay2.min(by2) - ay1.max(by1)).max(0) as f64;
    let inter = w * h;
    let union = (a[2] * a[3] + b[2] * b[3]) as f64 - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Translation (m) and rotation (deg) between two poses.
pub fn pose_change(a: &Matrix4<f64>, b: &Matrix4<f64>) -> (f64, f64) {
    let t = (b.fixed_view::<3, 1>(0, 3) - a.fixed_view::<3, 1>(0, 3)).norm();
    let r = a.fixed_view::<3, 3>(0, 0).transpose() * b.fixed_view::<3, 3>(0, 0);
    let cos = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (t, cos.acos().to_degrees())
}

impl Tracker {
    pub fn new(params: TrackParams) -> Tracker {
        Tracker {
            params,
            ..Default::default()
        }
    }

    /// Starts a frame: a new scene drops every track, and tracks unseen too long end.
    pub fn begin_frame(&mut self, scene_id: u32, seq: u64) {
        if self.scene != Some(scene_id) {
            self.tracks.clear();
            self.scene = Some(scene_id);
        }
        let max = self.params.max_missed_frames;
        self.tracks
            .retain(|t| seq.saturating_sub(t.last_seq) <= max + 1);
        for t in &mut self.tracks {
            t.taken = false;
        }
    }

    /// The track a sighting continues, if any (see the module's association rule).
    pub fn associate(&self, s: &Sighting) -> Option<usize> {
        let free = |i: usize| !self.tracks[i].taken;
        if s.gt_obj_id != 0 {
            return (0..self.tracks.len())
                .find(|&i| free(i) && self.tracks[i].gt_obj_id == s.gt_obj_id);
        }
        (0..self.tracks.len())
            .filter(|&i| free(i) && self.tracks[i].obj_id == s.obj_id)
            .map(|i| {
                (
                    i,
                    iou(self.tracks[i].bbox, s.bbox),
                    distance(self.tracks[i].centroid, s.centroid),
                )
            })
            .filter(|&(_, o, d)| o >= self.params.match_iou || d <= self.params.match_distance_m)
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.2.total_cmp(&a.2)))
            .map(|(i, _, _)| i)
    }

    /// What to do with a sighting in frame `seq`; the track it continues is taken for the
    /// frame.
    pub fn step(&mut self, s: &Sighting, seq: u64) -> Step {
        let Some(i) = self.associate(s) else {
            return Step::Coarse {
                track: None,
                why: Why::New,
            };
        };
        self.tracks[i].taken = true;
        let t = &self.tracks[i];
        if seq.saturating_sub(t.last_coarse_seq) >= self.params.check_every_n_frames {
            return Step::Coarse {
                track: Some(i),
                why: Why::Check,
            };
        }
        let start = match t.previous {
            Some(prev) if t.last_seq + 1 == seq => {
                let motion =
                    t.camera_from_model * prev.try_inverse().unwrap_or_else(Matrix4::identity);
                motion * t.camera_from_model
            }
            _ => t.camera_from_model,
        };
        Step::Follow { track: i, start }
    }

    /// Why a tracked ICP result lost its object, or `None` when it holds.
    pub fn lost(&self, start: &Matrix4<f64>, r: &RegistrationResult) -> Option<String> {
        let p = &self.params;
        let (dt, dr) = pose_change(start, &r.target_from_source);
        if r.fitness < p.min_fitness {
            Some(format!(
                "track lost: ICP fitness {:.2} < {:.2}",
                r.fitness, p.min_fitness
            ))
        } else if r.inlier_rmse > p.max_rmse_m {
            Some(format!(
                "track lost: ICP RMSE {:.1} mm > {:.1} mm",
                r.inlier_rmse * 1e3,
                p.max_rmse_m * 1e3
            ))
        } else if dt > p.max_jump_m || dr > p.max_jump_deg {
            Some(format!(
                "track lost: jumped {:.0} mm / {:.0} deg from its prediction",
                dt * 1e3,
                dr
            ))
        } else {
            None
        }
    }

    /// Records a pose for a sighting in frame `seq` (from coarse when `coarse`), continuing
    /// `track` or starting one.
    pub fn update(
        &mut self,
        track: Option<usize>,
        s: &Sighting,
        camera_from_model: Matrix4<f64>,
        view: u32,
        seq: u64,
        coarse: bool,
    ) {
        match track.and_then(|i| self.tracks.get_mut(i)) {
            Some(t) => {
                t.previous = (t.last_seq + 1 == seq).then_some(t.camera_from_model);
                t.camera_from_model = camera_from_model;
                t.bbox = s.bbox;
                t.centroid = s.centroid;
                t.obj_id = s.obj_id;
                t.last_seq = seq;
                if coarse {
                    t.view = view;
                    t.last_coarse_seq = seq;
                }
            }
            None => {
                self.tracks.push(Track {
                    obj_id: s.obj_id,
                    gt_obj_id: s.gt_obj_id,
                    bbox: s.bbox,
                    centroid: s.centroid,
                    camera_from_model,
                    previous: None,
                    view,
                    last_seq: seq,
                    last_coarse_seq: seq,
                    taken: true,
                });
            }
        }
    }

    /// Ends a track coarse could not recover.
    pub fn end(&mut self, track: usize) {
        if track < self.tracks.len() {
            self.tracks.remove(track);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn pose(x: f64, yaw: f64) -> Matrix4<f64> {
        let mut m = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).to_homogeneous();
        m[(0, 3)] = x;
        m[(2, 3)] = 1.0;
        m
    }

    fn sighting(obj_id: u32, gt: u32, x: i32) -> Sighting {
        Sighting {
            obj_id,
            gt_obj_id: gt,
            bbox: [x, 100, 50, 50],
            centroid: [x as f64 / 1000.0, 0.0, 1.0],
        }
    }

    fn fit(t: Matrix4<f64>, fitness: f64, rmse: f64) -> RegistrationResult {
        RegistrationResult {
            target_from_source: t,
            fitness,
            inlier_rmse: rmse,
            correspondences: 100,
            iterations: 5,
        }
    }

    #[test]
    fn new_then_followed_with_constant_velocity_then_checked() {
        let mut tr = Tracker::new(TrackParams {
            check_every_n_frames: 3,
            ..Default::default()
        });
        let s = sighting(4, 0, 100);
        tr.begin_frame(0, 0);
        assert_eq!(
            tr.step(&s, 0),
            Step::Coarse {
                track: None,
                why: Why::New
            }
        );
        tr.update(None, &s, pose(0.0, 0.0), 2, 0, true);
        tr.begin_frame(0, 1);
        let Step::Follow { track, start } = tr.step(&sighting(4, 0, 105), 1) else {
            panic!("followed")
        };
        assert_eq!(start, pose(0.0, 0.0), "no velocity yet");
        tr.update(Some(track), &s, pose(0.01, 0.02), 2, 1, false);
        tr.begin_frame(0, 2);
        let Step::Follow { start, .. } = tr.step(&s, 2) else {
            panic!("followed")
        };
        // The same camera motion again: T1 T0^-1 applied to T1.
        let motion = pose(0.01, 0.02) * pose(0.0, 0.0).try_inverse().unwrap();
        let (dt, dr) = pose_change(&start, &(motion * pose(0.01, 0.02)));
        assert!(dt < 1e-9 && dr < 1e-6, "constant velocity: {dt} {dr}");
        tr.update(Some(0), &s, start, 2, 2, false);
        tr.begin_frame(0, 3);
        assert_eq!(
            tr.step(&s, 3),
            Step::Coarse {
                track: Some(0),
                why: Why::Check
            }
        );
        // A new scene starts over.
        tr.begin_frame(1, 4);
        assert!(tr.tracks.is_empty());
    }

    #[test]
    fn proposals_associate_by_overlap_or_distance_and_one_track_per_frame() {
        let mut tr = Tracker::new(TrackParams::default());
        tr.begin_frame(0, 0);
        tr.update(None, &sighting(4, 0, 100), pose(0.0, 0.0), 0, 0, true);
        tr.update(None, &sighting(4, 0, 400), pose(0.3, 0.0), 0, 0, true);
        tr.begin_frame(0, 1);
        assert_eq!(tr.associate(&sighting(4, 0, 390)), Some(1));
        assert_eq!(tr.associate(&sighting(5, 0, 390)), None, "another instance");
        assert!(matches!(
            tr.step(&sighting(4, 0, 110), 1),
            Step::Follow { track: 0, .. }
        ));
        // Track 0 is taken this frame: a second sighting there starts a new track.
        assert_eq!(tr.associate(&sighting(4, 0, 105)), None);
        // Unseen for too long: dropped.
        tr.begin_frame(0, 20);
        assert!(tr.tracks.is_empty());
    }

    #[test]
    fn losses_name_their_reason() {
        let tr = Tracker::new(TrackParams::default());
        let start = pose(0.0, 0.0);
        assert_eq!(tr.lost(&start, &fit(pose(0.001, 0.01), 0.8, 0.002)), None);
        assert!(tr
            .lost(&start, &fit(start, 0.1, 0.002))
            .unwrap()
            .contains("fitness"));
        assert!(tr
            .lost(&start, &fit(start, 0.8, 0.02))
            .unwrap()
            .contains("RMSE"));
        assert!(tr
            .lost(&start, &fit(pose(0.1, 0.0), 0.8, 0.002))
            .unwrap()
            .contains("jumped"));
        assert!(tr
            .lost(&start, &fit(pose(0.0, 1.0), 0.8, 0.002))
            .unwrap()
            .contains("jumped"));
    }
}
