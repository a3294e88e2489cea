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
//! - **Start**: the newest `camera_from_model` known, moved by the last frame-to-frame motion
//!   once per frame since, when poses of two consecutive frames are known and within the jump
//!   bounds of each other (constant velocity in the camera frame: objects stand still, the
//!   camera moves smoothly; a coarse pose that disagrees with the followed one is no motion). Through the
//!   processes the newest pose may be a frame or two old: the refiner's feedback arrives
//!   after the classifier planned the next frame.
//! - **Coarse**: a new track; a track last coarse-checked `check_every_n_frames` frames ago
//!   (or, where the runner gives the frames' capture times, `check_every_s` seconds ago, the
//!   checks of a scene's tracks at least `check_every_s / tracks` apart); a
//!   tracked ICP that lost it: fitness under `min_fitness`, inlier RMSE over `max_rmse_m`, or
//!   the pose moved from the start by more than `max_jump_m` / `max_jump_deg`. A loss that
//!   coarse recovers counts as a recovery; one it cannot is reported not found (`lost`) and
//!   its reason says so. A new track's later sightings wait (`awaiting_track`) until
//!   its first coarse result is known (never in one process, where it is at once); through
//!   the processes the classifier then carries that late pose to the newest frame
//!   ([`crate::catch_up`]).
//! - **Retry**: a coarse registration that finds nothing, or a loss since the last tracked ICP
//!   that held, makes the track wait 1, 2, 4, ... frames (at most `max_retry_wait_n_frames`)
//!   before coarse tries again, as for a new track; meanwhile its sightings are reported not
//!   found (`deferred`, or `suspended` for the loss that started the wait), and a new stage-1
//!   label retries at once. Either doubts the box's label ([`Labels`]).
//! - **Check**: a periodic check keeps the followed pose (`confirmed`) unless coarse + ICP
//!   fits clearly better (`check_margin`; [`crate::refine::refine_coarse`]). Live through
//!   the processes it runs beside the frame's follow and its answer corrects the track
//!   later ([`Tracker::correct`]).
//! - **Stage 1** ([`Labels`]): a box that continues one of the frame before keeps its
//!   instance for `reclassify_every_n_frames` frames without running the CNN; at most
//!   `classify_per_frame` boxes a frame run it (new boxes first), the rest are reported
//!   `unclassified` and wait for the next frames.

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use posepipe_detect::box_iou;
use posepipe_ipc::msg::Detection;
pub use posepipe_ipc::msg::Tracked;
use posepipe_registration::transform::pose_error;

use crate::crop::JOB_STRIDE;
use posepipe_config::TrackParams;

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
    /// Unique within the tracker's life (never 0).
    pub id: u64,
    pub obj_id: u32,
    pub gt_obj_id: u32,
    /// The last sighting's box and centroid.
    pub bbox: [i32; 4],
    pub centroid: [f64; 3],
    /// The newest pose and the frame it belongs to; `None` while the first coarse
    /// registration is under way.
    pub pose: Option<(u64, Matrix4<f64>)>,
    /// The pose of the frame just before `pose`'s, when known (the velocity).
    pub previous: Option<Matrix4<f64>>,
    /// The stored view the coarse stage chose (ICP follows it).
    pub view: u32,
    /// The last frame it was sighted in.
    pub last_seq: u64,
    /// The last frame a coarse registration was asked for, and its capture time when known.
    pub last_coarse_seq: u64,
    pub last_coarse_s: Option<f64>,
    /// Coarse failures since the last tracked ICP that held (a miss, a loss).
    pub failures: u32,
    /// After a failure: the frame whose sighting registers it again (sooner when its label
    /// changes).
    pub retry_seq: Option<u64>,
    /// A sighting of this frame continues it already.
    taken: bool,
    /// Its newest poses by frame (at most [`HISTORY`]), for a check answered late.
    history: std::collections::VecDeque<(u64, Matrix4<f64>)>,
}

/// Poses a track remembers for a check answered late ([`Tracker::correct`]).
const HISTORY: usize = 64;

impl Track {
    /// The start for frame `seq`: the newest pose moved by the last frame-to-frame motion
    /// once per frame since (constant velocity in the camera frame), or as it is without a
    /// velocity.
    pub fn predict(&self, seq: u64) -> Option<Matrix4<f64>> {
        let (at, pose) = self.pose?;
        let previous = self.previous.as_ref().map(|p| (p, 1));
        Some(constant_velocity(&pose, previous, seq.saturating_sub(at)))
    }
}

/// `pose` moved `frames` times by the motion a frame from `previous` (`gap` frames before
/// it) to it, in the camera frame; as it is without a previous pose. Over a gap the motion
/// a frame is interpolated (translation and rotation by `1 / gap`).
pub fn constant_velocity(
    pose: &Matrix4<f64>,
    previous: Option<(&Matrix4<f64>, u64)>,
    frames: u64,
) -> Matrix4<f64> {
    let Some((prev, gap)) = previous else {
        return *pose;
    };
    let mut motion = pose * prev.try_inverse().unwrap_or_else(Matrix4::identity);
    if gap > 1 {
        let rotation = nalgebra::Rotation3::from_matrix(&motion.fixed_view::<3, 3>(0, 0).into());
        let iso = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(motion[(0, 3)], motion[(1, 3)], motion[(2, 3)]),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
        );
        // A half turn between the poses has no one interpolation: no motion then.
        motion = nalgebra::Isometry3::identity()
            .try_lerp_slerp(&iso, 1.0 / gap as f64, 1e-9)
            .map_or_else(Matrix4::identity, |m| m.to_homogeneous());
    }
    let mut start = *pose;
    for _ in 0..frames {
        start = motion * start;
    }
    start
}

/// What to do with a sighting.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// ICP of the track's view from `start`.
    Follow {
        track: u64,
        view: u32,
        start: Matrix4<f64>,
    },
    /// Coarse registration, then ICP. A periodic check carries the track's `prior` (its
    /// view and prediction): the refiner keeps it unless coarse fits clearly better.
    Coarse {
        track: u64,
        why: Why,
        prior: Option<(u32, Matrix4<f64>)>,
    },
    /// The track's first coarse registration has not returned (only when it runs elsewhere:
    /// through the processes).
    Awaiting { track: u64 },
    /// Coarse failed on the track lately: no registration before frame `retry_seq`.
    Deferred { track: u64, retry_seq: u64 },
}

impl Step {
    /// The track it is a step of.
    pub fn track(&self) -> u64 {
        match *self {
            Step::Follow { track, .. }
            | Step::Coarse { track, .. }
            | Step::Awaiting { track }
            | Step::Deferred { track, .. } => track,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Why {
    New,
    Check,
    /// The tracked ICP lost it (a recovery attempt).
    Lost,
}

impl Why {
    /// What a coarse result for this reason reports when it finds the object.
    pub fn tracked(self) -> Tracked {
        match self {
            Why::New => Tracked::New,
            Why::Check => Tracked::Check,
            Why::Lost => Tracked::Recovered,
        }
    }
}

/// The report of a tracked coarse result: `requested` is the job's [`Why::tracked`]; a
/// recovery that found nothing is `lost`.
pub fn coarse_outcome(requested: Tracked, found: bool) -> Tracked {
    match (requested, found) {
        (Tracked::Recovered, false) => Tracked::Lost,
        (t, _) => t,
    }
}

/// The tracks of one sequence. A pure state machine fed sightings in frame order and poses
/// in any order (a pose older than a track's newest is ignored), so its owner may hear the
/// poses late, as the classifier does from the refiner.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    pub params: TrackParams,
    pub tracks: Vec<Track>,
    scene: Option<u32>,
    next_id: u64,
    /// The capture time of the frame begun, when its runner gives it ([`Tracker::set_frame_time`]).
    now_s: Option<f64>,
    /// When the last periodic check by capture time was asked for.
    last_check_s: Option<f64>,
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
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
            self.last_check_s = None;
        }
        let max = self.params.max_missed_frames;
        self.tracks
            .retain(|t| seq.saturating_sub(t.last_seq) <= max + 1);
        for t in &mut self.tracks {
            t.taken = false;
        }
        self.now_s = None;
    }

    /// The frame begun was captured at `at_s` (seconds, any fixed origin): with
    /// `check_every_s`, its periodic checks are due by capture time rather than by frames.
    /// A live run through the processes gives it; one process and `wait_for_poses` do not
    /// (their decisions stay the frames', whatever the machine's speed).
    pub fn set_frame_time(&mut self, at_s: f64) {
        self.now_s = at_s.is_finite().then_some(at_s);
    }

    pub fn get(&self, id: u64) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }

    /// The index of the track a sighting continues, if any (see the module's association
    /// rule).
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
                    box_iou(&self.tracks[i].bbox, &s.bbox),
                    distance(self.tracks[i].centroid, s.centroid),
                )
            })
            .filter(|&(_, o, d)| o >= self.params.match_iou || d <= self.params.match_distance_m)
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.2.total_cmp(&a.2)))
            .map(|(i, _, _)| i)
    }

    /// What to do with a sighting in frame `seq`: the track it continues is taken for the
    /// frame and moves to the sighting; a sighting that continues none starts a track whose
    /// pose the first coarse registration gives.
    pub fn step(&mut self, s: &Sighting, seq: u64) -> Step {
        let Some(i) = self.associate(s) else {
            self.next_id += 1;
            let id = self.next_id;
            self.tracks.push(Track {
                id,
                obj_id: s.obj_id,
                gt_obj_id: s.gt_obj_id,
                bbox: s.bbox,
                centroid: s.centroid,
                pose: None,
                previous: None,
                view: 0,
                last_seq: seq,
                last_coarse_seq: seq,
                last_coarse_s: self.now_s,
                failures: 0,
                retry_seq: None,
                taken: true,
                history: Default::default(),
            });
            return Step::Coarse {
                track: id,
                why: Why::New,
                prior: None,
            };
        };
        let (check_every, check_every_s, now_s) = (
            self.params.check_every_n_frames,
            self.params.check_every_s,
            self.now_s,
        );
        // By capture time, checks are spread over the period (tracks begun together would
        // be due together, and their checks would take the workers from the follows at once).
        let spacing_s = check_every_s / self.tracks.len().max(1) as f64;
        let spread = match (now_s, self.last_check_s) {
            (Some(now), Some(last)) => now - last >= spacing_s,
            _ => true,
        };
        let t = &mut self.tracks[i];
        t.taken = true;
        t.bbox = s.bbox;
        t.centroid = s.centroid;
        let relabelled = t.obj_id != s.obj_id;
        t.obj_id = s.obj_id;
        t.last_seq = seq;
        if let Some(retry) = t.retry_seq {
            if seq < retry && !relabelled {
                return Step::Deferred {
                    track: t.id,
                    retry_seq: retry,
                };
            }
            t.retry_seq = None;
            (t.last_coarse_seq, t.last_coarse_s) = (seq, now_s);
            return Step::Coarse {
                track: t.id,
                why: Why::New,
                prior: None,
            };
        }
        let Some(start) = t.predict(seq) else {
            return Step::Awaiting { track: t.id };
        };
        // Seconds since its last coarse registration, where both captures are known.
        let elapsed_s = match (now_s, t.last_coarse_s) {
            (Some(now), Some(last)) if check_every_s > 0.0 => Some(now - last),
            _ => None,
        };
        let due = match elapsed_s {
            Some(elapsed) => elapsed >= check_every_s && spread,
            None => seq.saturating_sub(t.last_coarse_seq) >= check_every,
        };
        if due {
            (t.last_coarse_seq, t.last_coarse_s) = (seq, now_s);
            if elapsed_s.is_some() {
                self.last_check_s = now_s;
            }
            return Step::Coarse {
                track: t.id,
                why: Why::Check,
                prior: Some((t.view, start)),
            };
        }
        Step::Follow {
            track: t.id,
            view: t.view,
            start,
        }
    }

    /// Records a pose of track `id` in frame `seq` (from coarse registration when `coarse`:
    /// its view becomes the one followed). A pose older than the track's newest only changes
    /// the view; an unknown track (ended meanwhile) is ignored.
    pub fn record(
        &mut self,
        id: u64,
        seq: u64,
        camera_from_model: Matrix4<f64>,
        view: u32,
        coarse: bool,
    ) {
        let Some(t) = self.tracks.iter_mut().find(|t| t.id == id) else {
            return;
        };
        if coarse {
            t.view = view;
            t.last_coarse_seq = t.last_coarse_seq.max(seq);
        }
        if !coarse {
            t.failures = 0;
        }
        match t.pose {
            Some((at, _)) if at >= seq => return,
            Some((at, pose)) => {
                // A velocity only from a smooth step: a coarse pose that disagrees with the
                // followed one (a symmetric turn, a recovery) is no camera motion.
                let (dr, dt) = pose_error(&pose, &camera_from_model);
                let smooth = dt <= self.params.max_jump_m && dr <= self.params.max_jump_deg;
                t.previous = (at + 1 == seq && smooth).then_some(pose);
                t.pose = Some((seq, camera_from_model));
            }
            None => t.pose = Some((seq, camera_from_model)),
        }
        if t.history.len() == HISTORY {
            t.history.pop_front();
        }
        t.history.push_back((seq, camera_from_model));
    }

    /// A periodic check of frame `seq` answered `camera_from_model` (the followed pose kept
    /// and refined, or coarse's) after the track had followed on (live, through the
    /// processes: the check runs beside the follows). The track moves by the check's
    /// correction in the model frame, from its pose of that frame to the check's, and takes
    /// the check's view; a check of a frame it no longer remembers changes only the view.
    pub fn correct(&mut self, id: u64, seq: u64, camera_from_model: Matrix4<f64>, view: u32) {
        let Some(t) = self.tracks.iter_mut().find(|t| t.id == id) else {
            return;
        };
        t.view = view;
        t.last_coarse_seq = t.last_coarse_seq.max(seq);
        let Some(&(_, then)) = t.history.iter().find(|(at, _)| *at == seq) else {
            return;
        };
        let Some(inverse) = then.try_inverse() else {
            return;
        };
        let correction = inverse * camera_from_model;
        if let Some((_, pose)) = &mut t.pose {
            *pose *= correction;
        }
        if let Some(previous) = &mut t.previous {
            *previous *= correction;
        }
        for (_, pose) in t.history.iter_mut().filter(|(at, _)| *at >= seq) {
            *pose *= correction;
        }
    }

    /// Ends a track (its job failed).
    pub fn end(&mut self, id: u64) {
        self.tracks.retain(|t| t.id != id);
    }

    /// Coarse registration of track `id` in frame `seq` found nothing: the track forgets its
    /// pose and waits for its retry, the longer the more failures in a row (1, 2, 4, ...
    /// frames, at most `max_retry_wait_n_frames`), so an object no stored model fits (often
    /// a wrong stage-1 instance) costs no coarse registration a frame. The track, when known.
    pub fn fail(&mut self, id: u64, seq: u64) -> Option<&Track> {
        let max_wait = self.params.max_retry_wait_n_frames.max(1);
        let t = self.tracks.iter_mut().find(|t| t.id == id)?;
        t.failures += 1;
        let wait = 1u64
            .checked_shl(t.failures - 1)
            .unwrap_or(u64::MAX)
            .min(max_wait);
        t.retry_seq = Some(seq + wait);
        (t.pose, t.previous) = (None, None);
        Some(t)
    }

    /// The tracked ICP of track `id` lost its object in frame `seq`: true when coarse should
    /// recover it now; false when it failed since its last ICP that held (a recovery that
    /// would not hold), and then it waits as after [`Tracker::fail`].
    pub fn lose(&mut self, id: u64, seq: u64) -> bool {
        let Some(t) = self.tracks.iter_mut().find(|t| t.id == id) else {
            return false;
        };
        if t.failures == 0 {
            t.failures = 1;
            return true;
        }
        self.fail(id, seq);
        false
    }
}

/// What stage 1 does for a box ([`Labels::recall`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recall {
    /// It continues a labelled box: this instance, without the CNN.
    Kept((u32, f32)),
    /// Its reclassification is due: classified when the frame's stage-1 budget allows,
    /// otherwise it keeps this instance another frame.
    Due((u32, f32)),
    /// No label: classified when the budget allows, otherwise unclassified this frame.
    New,
}

/// Stage 1's answers for the boxes of a sequence, so that a box continuing one of the frame
/// before (the same annotated object; a proposal: the best overlap, IoU >= `match_iou`)
/// takes its instance without the CNN, and is classified again once
/// `reclassify_every_n_frames` frames old (one such box a frame, the others wait their turn;
/// it yields to new boxes when `classify_per_frame` is spent).
/// Cleared on a new scene; a box unseen for more than `max_missed_frames` frames is forgotten.
/// A label whose track lost its object or whose coarse registration found nothing is doubted:
/// classified again at the next turn (a wrong instance's model fits nothing, so it would
/// otherwise cost a coarse registration a frame until its reclassification came due).
#[derive(Debug, Clone, Default)]
pub struct Labels {
    params: TrackParams,
    scene: Option<u32>,
    entries: Vec<Label>,
}

#[derive(Debug, Clone)]
struct Label {
    gt_obj_id: u32,
    bbox: [i32; 4],
    prediction: (u32, f32),
    classified_seq: u64,
    last_seq: u64,
    taken: bool,
    doubted: bool,
    /// This frame's reclassification is this box's.
    turn: bool,
}

impl Labels {
    pub fn new(params: TrackParams) -> Labels {
        Labels {
            params,
            ..Default::default()
        }
    }

    /// Boxes stage 1 may run on in a frame (`classify_per_frame`; 0: no limit).
    pub fn budget(&self) -> usize {
        self.params.classify_per_frame.unwrap_or(0)
    }

    /// Frames a label is kept before it is due again (`reclassify_every_n_frames`).
    pub fn every_n_frames(&self) -> u64 {
        self.params
            .reclassify_every_n_frames
            .unwrap_or(RECLASSIFY_EVERY_TRACKED)
    }

    pub fn begin_frame(&mut self, scene_id: u32, seq: u64) {
        if self.scene != Some(scene_id) {
            self.entries.clear();
            self.scene = Some(scene_id);
        }
        let max = self.params.max_missed_frames;
        self.entries
            .retain(|l| seq.saturating_sub(l.last_seq) <= max + 1);
        for l in &mut self.entries {
            l.taken = false;
            l.turn = false;
        }
        // One reclassification a frame at most (boxes labelled together come due together,
        // and a frame that ran the CNN on all of them would stall the ones behind it): the
        // due label classified longest ago, so none waits behind boxes that come first.
        let every = self.every_n_frames();
        if let Some(l) = self
            .entries
            .iter_mut()
            .filter(|l| l.doubted || seq.saturating_sub(l.classified_seq) >= every)
            .min_by_key(|l| l.classified_seq)
        {
            l.turn = true;
        }
    }

    /// What stage 1 does for a box of frame `seq` (see [`Recall`]); a continued label is taken
    /// by this box for the frame.
    pub fn recall(&mut self, gt_obj_id: u32, bbox: [i32; 4], seq: u64) -> Recall {
        let Some(i) = self.find(gt_obj_id, bbox, true) else {
            return Recall::New;
        };
        let l = &mut self.entries[i];
        (l.taken, l.bbox, l.last_seq) = (true, bbox, seq);
        if l.turn {
            Recall::Due(l.prediction)
        } else {
            Recall::Kept(l.prediction)
        }
    }

    /// Records stage 1's answer for a box classified in frame `seq` (a due label is renewed).
    pub fn remember(&mut self, gt_obj_id: u32, bbox: [i32; 4], prediction: (u32, f32), seq: u64) {
        let renewed = self
            .entries
            .iter_mut()
            .find(|l| l.turn && l.last_seq == seq && l.gt_obj_id == gt_obj_id && l.bbox == bbox);
        let label = Label {
            gt_obj_id,
            bbox,
            prediction,
            classified_seq: seq,
            last_seq: seq,
            taken: true,
            doubted: false,
            turn: false,
        };
        match renewed {
            Some(l) => *l = label,
            None => self.entries.push(label),
        }
    }

    /// Doubts the label of `track`'s box (see the type's doc).
    pub fn doubt(&mut self, track: &Track) {
        if let Some(i) = self.find(track.gt_obj_id, track.bbox, false) {
            self.entries[i].doubted = true;
        }
    }

    /// The label of a box: the same annotated object, else (a proposal) the best overlap of at
    /// least `match_iou`; with `free`, only among labels no box of this frame took yet.
    fn find(&self, gt_obj_id: u32, bbox: [i32; 4], free: bool) -> Option<usize> {
        let candidates = self
            .entries
            .iter()
            .enumerate()
            .filter(|(_, l)| !(free && l.taken));
        if gt_obj_id != 0 {
            return candidates
                .filter(|(_, l)| l.gt_obj_id == gt_obj_id)
                .map(|(i, _)| i)
                .next();
        }
        candidates
            .map(|(i, l)| (i, box_iou(&l.bbox, &bbox)))
            .filter(|&(_, o)| o >= self.params.match_iou)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }
}

/// Doubts the stage-1 label of `track`'s box, where labels are kept and the track is known.
pub fn doubt(labels: Option<&mut Labels>, track: Option<&Track>) {
    if let (Some(labels), Some(track)) = (labels, track) {
        labels.doubt(track);
    }
}

/// What a followed track's loss leads to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AfterLoss {
    /// Its points go to coarse registration now.
    Recover,
    /// Recoveries are spent for now: it waits, retried at `retry_seq`.
    Suspended { retry_seq: u64 },
}

/// The tracks' reactions to each outcome, written once for the in-process runner and the
/// classifier process (the tracks' owner there). A loss or a coarse miss doubts the box's
/// stage-1 label.
pub mod react {
    use super::*;

    /// Followed: the track moves to `camera_from_model`.
    pub fn followed(
        t: &mut Tracker,
        track: u64,
        seq: u64,
        camera_from_model: Matrix4<f64>,
        view: u32,
    ) {
        t.record(track, seq, camera_from_model, view, false);
    }

    /// Lost while followed.
    pub fn lost(t: &mut Tracker, labels: Option<&mut Labels>, track: u64, seq: u64) -> AfterLoss {
        doubt(labels, t.get(track));
        if t.lose(track, seq) {
            AfterLoss::Recover
        } else {
            let retry_seq = t.get(track).and_then(|t| t.retry_seq).unwrap_or(seq);
            AfterLoss::Suspended { retry_seq }
        }
    }

    /// Coarse registration answered for the track: its pose and view, or `None` (not found).
    pub fn coarse(
        t: &mut Tracker,
        labels: Option<&mut Labels>,
        track: u64,
        seq: u64,
        found: Option<(Matrix4<f64>, u32)>,
    ) {
        match found {
            Some((pose, view)) => t.record(track, seq, pose, view, true),
            None => doubt(labels, t.fail(track, seq)),
        }
    }

    /// A periodic check answered after the track followed on ([`Tracker::correct`]).
    pub fn checked(
        t: &mut Tracker,
        track: u64,
        seq: u64,
        camera_from_model: Matrix4<f64>,
        view: u32,
    ) {
        t.correct(track, seq, camera_from_model, view);
    }

    /// Deferred (waiting, its label stays in doubt: a new one retries at once).
    pub fn deferred(t: &Tracker, labels: Option<&mut Labels>, track: u64) {
        doubt(labels, t.get(track));
    }
}

/// `reclassify_every_n_frames` unset with tracking.
const RECLASSIFY_EVERY_TRACKED: u64 = 30;

/// The config's tracker, and its stage-1 labels (with their unset budgets resolved) when
/// tracking or target mode is on, unless `reclassify_every_n_frames = 0`; `target` is the
/// resolved target instance. In target mode every box but the target's is only classified,
/// so without labels stage 1 runs on every box of every frame to find the one to register
/// (six boxes: 80 of a frame's 87 ms on one core, the demo's sequence). Untracked, a new box
/// is classified at once (images that are not a sequence lose nothing), tracked one a frame
/// (a new scene's frame would stall the tracks behind it).
pub fn of(cfg: &posepipe_config::Config, target: Option<u32>) -> (Tracker, Option<Labels>) {
    let t = &cfg.track;
    let kept = t.reclassify_every_n_frames != Some(0);
    let labels = (kept && (t.enabled || target.is_some())).then(|| {
        let mut params = t.clone();
        let unset = usize::from(target.is_some() && t.enabled);
        params.classify_per_frame = Some(t.classify_per_frame.unwrap_or(unset));
        let every = if t.enabled {
            RECLASSIFY_EVERY_TRACKED
        } else {
            1
        };
        params.reclassify_every_n_frames = Some(t.reclassify_every_n_frames.unwrap_or(every));
        Labels::new(params)
    });
    (Tracker::new(cfg.track.clone()), labels)
}

/// The tracker's view of a dispatched object: its instance, annotation, box and the mean of
/// its scene points.
pub fn sighting(obj_id: u32, det: &Detection, points: &[f32]) -> Sighting {
    let n = (points.len() / JOB_STRIDE).max(1) as f64;
    let mut centroid = [0.0f64; 3];
    for p in points.chunks_exact(JOB_STRIDE) {
        for k in 0..3 {
            centroid[k] += p[k] as f64 / n;
        }
    }
    Sighting {
        obj_id,
        gt_obj_id: det.gt.obj_id,
        bbox: det.bbox,
        centroid,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use posepipe_registration::icp::RegistrationResult;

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

    fn close(a: &Matrix4<f64>, b: &Matrix4<f64>) -> bool {
        let (dr, dt) = pose_error(a, b);
        dt < 1e-9 && dr < 1e-6
    }

    #[test]
    fn a_check_answered_late_moves_the_track_by_its_correction_in_the_model_frame() {
        let mut tr = Tracker::new(TrackParams::default());
        tr.begin_frame(0, 0);
        let Step::Coarse { track, .. } = tr.step(&sighting(4, 0, 100), 0) else {
            panic!("a new track");
        };
        for seq in 0..4 {
            tr.record(track, seq, pose(0.01 * seq as f64, 0.0), 0, seq == 0);
        }
        // The check of frame 1 found the object turned by 0.5 rad about its own z there.
        let turned = pose(0.01, 0.0) * pose(0.0, 0.0).try_inverse().unwrap() * pose(0.0, 0.5);
        tr.correct(track, 1, turned, 3);
        let t = tr.get(track).unwrap();
        assert_eq!(t.view, 3);
        let (at, newest) = t.pose.unwrap();
        let turn = pose(0.0, 0.0).try_inverse().unwrap() * pose(0.0, 0.5);
        let expected = pose(0.03, 0.0) * turn;
        assert_eq!(at, 3);
        assert!(close(&newest, &expected), "{newest}");
        // Its velocity is the same camera motion (1 cm a frame).
        assert!(close(&t.predict(4).unwrap(), &(pose(0.04, 0.0) * turn)));
        // A check of a frame it does not remember changes only the view.
        tr.correct(track, 99, pose(1.0, 1.0), 5);
        let t = tr.get(track).unwrap();
        assert!(t.view == 5 && close(&t.pose.unwrap().1, &expected));
    }

    #[test]
    fn given_capture_times_a_check_is_due_by_seconds_not_frames() {
        let mut tr = Tracker::new(TrackParams {
            check_every_n_frames: 3,
            check_every_s: 1.0,
            ..Default::default()
        });
        // Two objects (annotated: gt ids 1 and 2) seen from frame 0 on.
        let sightings = [sighting(4, 1, 100), sighting(5, 2, 300)];
        let mut coarse = Vec::new();
        // 100 Hz: frames 0-250 are 2.5 s. Each track is checked 1 s after its last coarse
        // registration, not every 3 frames, and the two checks half a period apart (the
        // second waits for the spacing), not in one frame.
        for seq in 0..=250u64 {
            tr.begin_frame(0, seq);
            tr.set_frame_time(10.0 + seq as f64 * 0.01);
            for s in &sightings {
                let step = tr.step(s, seq);
                let is_coarse = matches!(step, Step::Coarse { .. });
                if is_coarse {
                    coarse.push((seq, s.gt_obj_id));
                }
                tr.record(step.track(), seq, pose(0.0, 0.0), 0, is_coarse);
            }
        }
        assert_eq!(
            coarse,
            [(0, 1), (0, 2), (100, 1), (150, 2), (200, 1), (250, 2)],
            "new, new, then the checks"
        );
        let s = sightings[0].clone();
        // Without a capture time (one process) the frames' period holds.
        tr.begin_frame(0, 251);
        tr.begin_frame(0, 252);
        tr.begin_frame(0, 253);
        assert!(matches!(
            tr.step(&s, 253),
            Step::Coarse {
                why: Why::Check,
                ..
            }
        ));
    }

    #[test]
    fn new_then_followed_with_constant_velocity_then_checked() {
        let mut tr = Tracker::new(TrackParams {
            check_every_n_frames: 3,
            ..Default::default()
        });
        let s = sighting(4, 0, 100);
        tr.begin_frame(0, 0);
        let Step::Coarse {
            track,
            why: Why::New,
            prior: None,
        } = tr.step(&s, 0)
        else {
            panic!("a new track")
        };
        tr.record(track, 0, pose(0.0, 0.0), 2, true);
        tr.begin_frame(0, 1);
        let Step::Follow { start, view, .. } = tr.step(&sighting(4, 0, 105), 1) else {
            panic!("followed")
        };
        assert_eq!((start, view), (pose(0.0, 0.0), 2), "no velocity yet");
        tr.record(track, 1, pose(0.01, 0.02), 2, false);
        tr.begin_frame(0, 2);
        let Step::Follow { start, .. } = tr.step(&s, 2) else {
            panic!("followed")
        };
        // The same camera motion again: T1 T0^-1 applied to T1.
        let motion = pose(0.01, 0.02) * pose(0.0, 0.0).try_inverse().unwrap();
        assert!(close(&start, &(motion * pose(0.01, 0.02))));
        tr.record(track, 2, start, 2, false);
        tr.begin_frame(0, 3);
        // The check carries the followed view and the prediction.
        let predicted = tr.tracks[0].predict(3).unwrap();
        assert_eq!(
            tr.step(&s, 3),
            Step::Coarse {
                track,
                why: Why::Check,
                prior: Some((2, predicted)),
            }
        );
        // A new scene starts over.
        tr.begin_frame(1, 4);
        assert!(tr.tracks.is_empty());
    }

    #[test]
    fn poses_heard_late_predict_over_the_gap_and_stale_ones_are_ignored() {
        let mut tr = Tracker::new(TrackParams::default());
        let s = sighting(4, 7, 100);
        tr.begin_frame(0, 0);
        let Step::Coarse { track, .. } = tr.step(&s, 0) else {
            panic!("new")
        };
        // Frame 1 comes before frame 0's coarse result: the track waits.
        tr.begin_frame(0, 1);
        assert_eq!(tr.step(&s, 1), Step::Awaiting { track });
        tr.record(track, 0, pose(0.0, 0.0), 1, true);
        tr.record(track, 1, pose(0.01, 0.0), 1, false);
        // Frame 3 with the newest pose from frame 1: the motion is applied twice.
        tr.begin_frame(0, 3);
        let Step::Follow { start, .. } = tr.step(&s, 3) else {
            panic!("followed")
        };
        assert!(close(&start, &pose(0.03, 0.0)), "{start}");
        // A late check of frame 0 changes the view, not the newer pose.
        tr.record(track, 0, pose(0.5, 0.0), 3, true);
        let t = tr.get(track).unwrap();
        assert_eq!((t.view, t.pose.unwrap().0), (3, 1));
        tr.end(track);
        tr.record(track, 4, pose(0.0, 0.0), 1, false);
        assert!(tr.tracks.is_empty(), "an ended track stays ended");
    }

    #[test]
    fn proposals_associate_by_overlap_or_distance_and_one_track_per_frame() {
        let mut tr = Tracker::new(TrackParams::default());
        tr.begin_frame(0, 0);
        for (x, m) in [(100, 0.0), (400, 0.3)] {
            let Step::Coarse { track, .. } = tr.step(&sighting(4, 0, x), 0) else {
                panic!("new")
            };
            tr.record(track, 0, pose(m, 0.0), 0, true);
        }
        tr.begin_frame(0, 1);
        assert_eq!(tr.associate(&sighting(4, 0, 390)), Some(1));
        assert_eq!(tr.associate(&sighting(5, 0, 390)), None, "another instance");
        assert!(matches!(
            tr.step(&sighting(4, 0, 110), 1),
            Step::Follow { track: 1, .. }
        ));
        // Track 1 is taken this frame: a second sighting there starts a new track.
        assert_eq!(tr.associate(&sighting(4, 0, 105)), None);
        // Unseen for too long: dropped.
        tr.begin_frame(0, 20);
        assert!(tr.tracks.is_empty());
    }

    #[test]
    fn losses_name_their_reason() {
        let p = TrackParams::default();
        let start = pose(0.0, 0.0);
        assert_eq!(p.lost(&start, &fit(pose(0.001, 0.01), 0.8, 0.002)), None);
        assert!(p
            .lost(&start, &fit(start, 0.1, 0.002))
            .unwrap()
            .contains("fitness"));
        assert!(p
            .lost(&start, &fit(start, 0.8, 0.02))
            .unwrap()
            .contains("RMSE"));
        assert!(p
            .lost(&start, &fit(pose(0.1, 0.0), 0.8, 0.002))
            .unwrap()
            .contains("jumped"));
        assert!(p
            .lost(&start, &fit(pose(0.0, 1.0), 0.8, 0.002))
            .unwrap()
            .contains("jumped"));
        assert_eq!(coarse_outcome(Why::Lost.tracked(), false), Tracked::Lost);
        assert_eq!(
            coarse_outcome(Why::Lost.tracked(), true),
            Tracked::Recovered
        );
        assert_eq!(coarse_outcome(Why::Check.tracked(), false), Tracked::Check);
    }

    #[test]
    fn target_mode_keeps_labels_without_tracking_and_spends_a_box_a_frame_in_turn() {
        let mut cfg = posepipe_config::Config::default();
        let budget = |l: &Labels| (l.budget(), l.every_n_frames());
        // Neither tracking nor a target: stage 1 on every box, no labels.
        assert!(of(&cfg, None).1.is_none());
        // Target mode: new boxes at once, then one box a frame, the one classified longest ago.
        assert_eq!(of(&cfg, Some(3)).1.as_ref().map(budget), Some((0, 1)));
        // `reclassify_every_n_frames = 0`: every box of every frame again, tracked or not.
        cfg.track.reclassify_every_n_frames = Some(0);
        assert!(of(&cfg, Some(3)).1.is_none());
        cfg.track.enabled = true;
        assert!(of(&cfg, Some(3)).1.is_none());
        cfg.track.reclassify_every_n_frames = None;
        // Tracking: labels renewed every 30 frames; no limit but in target mode.
        cfg.track = TrackParams {
            enabled: true,
            ..Default::default()
        };
        assert_eq!(of(&cfg, None).1.as_ref().map(budget), Some((0, 30)));
        assert_eq!(of(&cfg, Some(3)).1.as_ref().map(budget), Some((1, 30)));
        // A key set is the key used.
        cfg.track.enabled = false;
        cfg.track.reclassify_every_n_frames = Some(4);
        cfg.track.classify_per_frame = Some(2);
        assert_eq!(of(&cfg, Some(3)).1.as_ref().map(budget), Some((2, 4)));
    }

    #[test]
    fn labels_are_kept_for_continuing_boxes_and_renewed_when_due() {
        use Recall::*;
        let mut l = Labels::new(TrackParams {
            reclassify_every_n_frames: Some(3),
            ..Default::default()
        });
        l.begin_frame(0, 0);
        assert_eq!(l.recall(0, [100, 100, 50, 50], 0), New);
        l.remember(0, [100, 100, 50, 50], (4, 0.9), 0);
        l.remember(9, [300, 100, 50, 50], (5, 0.8), 0);
        l.begin_frame(0, 1);
        assert_eq!(l.recall(0, [105, 100, 50, 50], 1), Kept((4, 0.9)));
        assert_eq!(l.recall(0, [106, 100, 50, 50], 1), New, "taken this frame");
        assert_eq!(
            l.recall(9, [0, 0, 10, 10], 1),
            Kept((5, 0.8)),
            "by annotation"
        );
        assert_eq!(l.recall(0, [400, 400, 50, 50], 1), New, "no overlap");
        l.begin_frame(0, 3);
        assert_eq!(l.recall(0, [110, 100, 50, 50], 3), Due((4, 0.9)));
        assert_eq!(
            l.recall(9, [300, 100, 50, 50], 3),
            Kept((5, 0.8)),
            "one a frame"
        );
        l.remember(0, [110, 100, 50, 50], (4, 0.7), 3);
        l.begin_frame(0, 4);
        assert_eq!(
            l.recall(9, [300, 100, 50, 50], 4),
            Due((5, 0.8)),
            "its turn"
        );
        assert_eq!(
            l.recall(0, [110, 100, 50, 50], 4),
            Kept((4, 0.7)),
            "renewed"
        );
        // Not classified (the budget went elsewhere): it keeps its label and stays due.
        l.begin_frame(0, 5);
        assert_eq!(l.recall(9, [300, 100, 50, 50], 5), Due((5, 0.8)));
        l.begin_frame(1, 5);
        assert_eq!(l.recall(9, [300, 100, 50, 50], 5), New, "a new scene");
    }

    #[test]
    fn failures_back_off_and_a_new_label_retries_at_once() {
        let mut tr = Tracker::new(TrackParams {
            max_retry_wait_n_frames: 4,
            ..Default::default()
        });
        let s = sighting(4, 7, 100);
        tr.begin_frame(0, 0);
        let Step::Coarse { track, .. } = tr.step(&s, 0) else {
            panic!("new")
        };
        // Found, followed once (holds), then lost: recovered at once.
        tr.record(track, 0, pose(0.0, 0.0), 1, true);
        tr.begin_frame(0, 1);
        assert!(matches!(tr.step(&s, 1), Step::Follow { .. }));
        tr.record(track, 1, pose(0.0, 0.0), 1, false);
        tr.begin_frame(0, 2);
        assert!(matches!(tr.step(&s, 2), Step::Follow { .. }));
        assert!(tr.lose(track, 2), "the first loss is recovered");
        // The recovery holds no better: lost again, so no recovery and a wait of 2.
        tr.record(track, 2, pose(0.0, 0.0), 1, true);
        tr.begin_frame(0, 3);
        assert!(matches!(tr.step(&s, 3), Step::Follow { .. }));
        assert!(!tr.lose(track, 3));
        tr.begin_frame(0, 4);
        assert_eq!(
            tr.step(&s, 4),
            Step::Deferred {
                track,
                retry_seq: 5
            }
        );
        tr.begin_frame(0, 5);
        assert!(matches!(
            tr.step(&s, 5),
            Step::Coarse {
                why: Why::New,
                prior: None,
                ..
            }
        ));
        // Coarse finds nothing: 4 frames (the cap), unless stage 1 says another instance.
        assert_eq!(tr.fail(track, 5).map(|t| t.retry_seq), Some(Some(9)));
        tr.begin_frame(0, 6);
        assert!(matches!(
            tr.step(&s, 6),
            Step::Deferred { retry_seq: 9, .. }
        ));
        tr.begin_frame(0, 7);
        assert!(matches!(
            tr.step(&sighting(5, 7, 100), 7),
            Step::Coarse { why: Why::New, .. }
        ));
        // A tracked ICP that holds clears the failures: the next loss is recovered.
        tr.record(track, 7, pose(0.0, 0.0), 1, true);
        tr.begin_frame(0, 8);
        tr.step(&sighting(5, 7, 100), 8);
        tr.record(track, 8, pose(0.0, 0.0), 1, false);
        assert!(tr.lose(track, 9));
    }

    #[test]
    fn a_doubted_label_is_classified_again_at_the_next_turn() {
        let mut l = Labels::new(TrackParams::default());
        let mut tr = Tracker::new(TrackParams::default());
        l.begin_frame(0, 0);
        tr.begin_frame(0, 0);
        for gt in [3, 9] {
            l.remember(gt, [100, 100, 50, 50], (gt, 0.9), 0);
            tr.step(&sighting(gt, gt, 100), 0);
        }
        for t in tr.tracks.clone() {
            l.doubt(&t);
        }
        // Both doubted, one a frame: the one classified longest ago (a tie: the first).
        l.begin_frame(0, 1);
        use Recall::*;
        assert_eq!(l.recall(9, [0, 0, 1, 1], 1), Kept((9, 0.9)), "not its turn");
        assert_eq!(l.recall(3, [0, 0, 1, 1], 1), Due((3, 0.9)));
        l.remember(3, [0, 0, 1, 1], (3, 0.9), 1);
        l.begin_frame(0, 2);
        assert_eq!(l.recall(3, [0, 0, 1, 1], 2), Kept((3, 0.9)), "renewed");
        assert_eq!(l.recall(9, [0, 0, 1, 1], 2), Due((9, 0.9)), "its turn");
    }
}
