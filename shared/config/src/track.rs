//! `[track]`: following objects frame to frame (the tracker itself is `posepipe_stages::track`).

use nalgebra::Matrix4;
use posepipe_registration::icp::RegistrationResult;
use posepipe_registration::transform::pose_error;
use serde::{Deserialize, Serialize};

/// `[track]` of the config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackParams {
    pub enabled: bool,
    /// A track's periodic check is due this many frames after its last coarse registration
    /// (where frames carry no capture time the tracker uses: one process, `wait_for_poses`).
    pub check_every_n_frames: u64,
    /// Live through the processes (`coarse_off_frame`): the check is due this many seconds
    /// of capture time after the last instead (a check pays about 1 s apart: at 0.5 s it
    /// costs more CPU than it corrects, at 3 s tracks drift; frames would give a different
    /// period at every source rate). 0: `check_every_n_frames` there too.
    pub check_every_s: f64,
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
    /// A followed view is registered on a grid this coarse (metres), cached per view: the
    /// stored fine cloud (half the keypoint spacing) has ~4x the points a follow from a
    /// prediction a frame old needs, and ICP's nearest-point searches go with them. 0: the
    /// stored fine cloud as it is.
    pub follow_voxel_m: f64,
    /// A follow's scene crop takes its normals from this radius (metres; at most 30
    /// neighbours) instead of `prepare`'s: ICP from a prediction a frame old needs only the
    /// local plane, and the normals were a third of preparing the crop. 0: `prepare`'s.
    pub follow_normal_radius_m: f32,
    /// How a follow pairs the model with its scene crop: `nearest` (the crop prepared: a voxel
    /// grid of the keypoint spacing, normals from `follow_normal_radius_m`, a k-d tree,
    /// nearest-point ICP) or `projective` (the crop back on its pixel grid, each model point
    /// paired with the nearest scene point around where it projects, normals fitted on the
    /// grid where paired: `posepipe_registration::projective`; point-to-plane or
    /// point-to-point only). `projective` gave a lower p99 on a clean 30 Hz sequence but held
    /// wrong poses longer on a noisy one (scripts/BENCHMARKS.md): not the default.
    pub follow_association: FollowAssociation,
    /// A box that continues one of the frame before keeps its stage-1 instance this many
    /// frames before it is classified again (one such box a frame). Unset: 30 with tracking;
    /// 1 in target mode without it (each frame the box classified longest ago, so a box's
    /// label is as old as the frame has boxes). 0: no labels, every box classified in every
    /// frame.
    pub reclassify_every_n_frames: Option<u64>,
    /// At most this many boxes go through stage 1 in a frame (0: no limit): new boxes first
    /// (in frame order), then a due reclassification; the others wait for later frames
    /// (`unclassified`), so a scene's first frame costs no more than the ones after it.
    /// Unset: 1 in target mode with tracking (the other boxes are only classified), else no
    /// limit.
    pub classify_per_frame: Option<usize>,
    /// Through the processes: the classifier plans a frame only once every track's answer for
    /// the frames before is in (the same decisions as in one process, for evaluating a
    /// recording); off, it never waits (a live camera: a pose heard late starts a later
    /// frame), and no frame waits for coarse registration ([`TrackParams::coarse_off_frame`]).
    pub wait_for_poses: bool,
    /// The longest wait, in frames, before coarse registration retries a track it failed on.
    pub max_retry_wait_n_frames: u64,
    /// On a periodic check, coarse + ICP replaces the followed pose only when its score
    /// (fitness x colour agreement) beats ICP from the track's prediction by more than this
    /// fraction.
    pub check_margin: f64,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            enabled: false,
            check_every_n_frames: 15,
            check_every_s: 1.0,
            min_fitness: 0.3,
            max_rmse_m: 0.006,
            max_jump_m: 0.02,
            max_jump_deg: 10.0,
            match_iou: 0.3,
            match_distance_m: 0.05,
            max_missed_frames: 5,
            icp_damping: 1e-3,
            merged_views: false,
            follow_voxel_m: 0.0075,
            follow_normal_radius_m: 0.012,
            follow_association: FollowAssociation::Nearest,
            reclassify_every_n_frames: None,
            classify_per_frame: None,
            wait_for_poses: false,
            max_retry_wait_n_frames: 8,
            check_margin: 0.1,
        }
    }
}

/// `track.follow_association`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FollowAssociation {
    Projective,
    Nearest,
}

impl TrackParams {
    /// Through the processes, live (`wait_for_poses` off): a track's coarse registration (a
    /// new track, a retry, a recovery, a check) answers the track, not its frame. The frame
    /// is told at once (`awaiting_track`; a check's frame by its follow, the check beside
    /// it) and the pose reaches the later frames (`posepipe_stages::catch_up`, `Tracker::correct`),
    /// so no frame waits for coarse registration.
    pub fn coarse_off_frame(&self) -> bool {
        self.enabled && !self.wait_for_poses
    }

    /// Why a tracked ICP result from `start` lost its object, or `None` when it holds.
    pub fn lost(&self, start: &Matrix4<f64>, r: &RegistrationResult) -> Option<String> {
        let (dr, dt) = pose_error(start, &r.target_from_source);
        if r.fitness < self.min_fitness {
            Some(format!(
                "track lost: ICP fitness {:.2} < {:.2}",
                r.fitness, self.min_fitness
            ))
        } else if r.inlier_rmse > self.max_rmse_m {
            Some(format!(
                "track lost: ICP RMSE {:.1} mm > {:.1} mm",
                r.inlier_rmse * 1e3,
                self.max_rmse_m * 1e3
            ))
        } else if dt > self.max_jump_m || dr > self.max_jump_deg {
            Some(format!(
                "track lost: jumped {:.0} mm / {:.0} deg from its prediction",
                dt * 1e3,
                dr
            ))
        } else {
            None
        }
    }
}
