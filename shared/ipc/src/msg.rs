//! Process messages. Fixed-size `#[repr(C)]` structs (the user headers of slice services, or
//! whole payloads), so they live in shared memory as they are. Sequence numbers are carried
//! everywhere: a dropped sample shows as a gap, never silently.
//!
//! Flow: frame-source --[`FrameHeader`] + RGB8/depth bytes--> classifier --[`Detections`]-->
//! sink; classifier --[`JobHeader`] + scene points--> one worker --[`PoseResult`] + prepared
//! scene crop--> refiner --[`PoseResult`]--> sink. Workers announce themselves with
//! [`Heartbeat`]s; the refiner reports each coarse result it took with a [`JobDone`]; the
//! frame-source ends a run with [`StreamEnd`]. The services are listed in [`crate::topics`].

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Most coarse candidate poses a result carries to stage 3.
pub const MAX_CANDIDATES: usize = 8;
/// Floats a point of a job's payload: x, y, z (m), colour `0xRRGGBB`.
pub const JOB_STRIDE: usize = 4;
/// Floats a point of a coarse result's payload: x, y, z, nx, ny, nz, colour.
pub const COARSE_STRIDE: usize = 7;
/// Stage 1's runners-up a job carries (`JobHeader::runners_up`).
pub const RUNNERS_UP: usize = 2;

/// Most objects per frame a message carries; more are counted (`FrameHeader::overflow`,
/// `Detections::overflow`) and not carried.
pub const MAX_OBJECTS: usize = 16;

/// Where a trace time was taken, in pipeline order.
#[repr(usize)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Point {
    /// The frame was read (the capture time of a replayed frame).
    Capture = 0,
    SourceSent,
    ClassifierIn,
    ClassifierOut,
    WorkerIn,
    WorkerOut,
    RefinerIn,
    RefinerOut,
    SinkIn,
}

pub const POINTS: usize = 9;

impl Point {
    pub const ALL: [Point; POINTS] = [
        Point::Capture,
        Point::SourceSent,
        Point::ClassifierIn,
        Point::ClassifierOut,
        Point::WorkerIn,
        Point::WorkerOut,
        Point::RefinerIn,
        Point::RefinerOut,
        Point::SinkIn,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Point::Capture => "capture",
            Point::SourceSent => "source_sent",
            Point::ClassifierIn => "classifier_in",
            Point::ClassifierOut => "classifier_out",
            Point::WorkerIn => "worker_in",
            Point::WorkerOut => "worker_out",
            Point::RefinerIn => "refiner_in",
            Point::RefinerOut => "refiner_out",
            Point::SinkIn => "sink_in",
        }
    }
}

/// Monotonic nanoseconds ([`crate::clock::now_ns`]) at each [`Point`]; 0 = not passed.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
pub struct Trace {
    pub t_ns: [u64; POINTS],
}

impl Trace {
    pub fn mark(&mut self, p: Point) {
        self.set(p, crate::clock::now_ns());
    }

    /// Point `p` passed at `t_ns` (a time taken earlier).
    pub fn set(&mut self, p: Point, t_ns: u64) {
        self.t_ns[p as usize] = t_ns;
    }

    pub fn at(&self, p: Point) -> Option<u64> {
        Some(self.t_ns[p as usize]).filter(|t| *t != 0)
    }
}

/// A ground-truth object of a replayed frame (obj_id 0: empty slot).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct GtObject {
    pub obj_id: u32,
    pub visib_fract: f32,
    /// `[x, y, w, h]` of the visible part, pixels.
    pub bbox: [i32; 4],
    /// Row-major 4x4, metres.
    pub camera_from_model: [f64; 16],
}

/// User header of a frame; the payload is `width*height*3` RGB8 bytes then `width*height`
/// little-endian u16 depth values.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct FrameHeader {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f32; 4],
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    pub gt_count: u32,
    /// Visible objects beyond [`MAX_OBJECTS`], not carried.
    pub overflow: u32,
    pub gt: [GtObject; MAX_OBJECTS],
    pub trace: Trace,
}

impl FrameHeader {
    pub fn payload_len(&self) -> usize {
        self.width as usize * self.height as usize * 5
    }

    /// The carried objects (a count past [`MAX_OBJECTS`] is clamped, never trusted).
    pub fn objects(&self) -> &[GtObject] {
        &self.gt[..(self.gt_count as usize).min(MAX_OBJECTS)]
    }
}

/// What happened to one object after classification.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectState {
    /// Sent to a worker; a [`PoseResult`] follows.
    Dispatched = 1,
    /// Not registered this frame: the instance was registered too recently (cadence).
    SkippedCadence = 2,
    /// Too few scene points in the box to register.
    NoPoints = 3,
    /// The classifier could not use the box (outside the image, no area).
    BadBox = 4,
    /// Coarse registration is disabled: classification is the result.
    ClassifiedOnly = 5,
    /// The predicted instance is not in the model database.
    NotInDatabase = 6,
    /// Stage 1's top probability is under `classifier.min_score`: not registered.
    Unknown = 7,
    /// An annotated object no proposal matched (written by the evaluation of detected boxes,
    /// never by a stage).
    Undetected = 8,
    /// Tracking: its new track's first coarse registration is still under way (through the
    /// processes only; the frame after it returns is followed).
    AwaitingTrack = 9,
    /// Tracking: stage 1's per-frame budget went to other boxes; classified in a later frame.
    Unclassified = 10,
}

impl ObjectState {
    pub fn from_u32(v: u32) -> Option<ObjectState> {
        use ObjectState::*;
        [
            Dispatched,
            SkippedCadence,
            NoPoints,
            BadBox,
            ClassifiedOnly,
            NotInDatabase,
            Unknown,
            Undetected,
            AwaitingTrack,
            Unclassified,
        ]
        .into_iter()
        .find(|s| *s as u32 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            ObjectState::Dispatched => "dispatched",
            ObjectState::SkippedCadence => "skipped_cadence",
            ObjectState::NoPoints => "no_points",
            ObjectState::BadBox => "bad_box",
            ObjectState::ClassifiedOnly => "classified_only",
            ObjectState::NotInDatabase => "not_in_database",
            ObjectState::Unknown => "unknown",
            ObjectState::Undetected => "undetected",
            ObjectState::AwaitingTrack => "awaiting_track",
            ObjectState::Unclassified => "unclassified",
        }
    }
}

/// One classified object box.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct Detection {
    pub obj_index: u32,
    /// Predicted instance (0: none).
    pub obj_id: u32,
    pub score: f32,
    /// An [`ObjectState`].
    pub state: u32,
    /// `[x, y, w, h]` pixels of the box the stages used: the ground-truth visible box, or a
    /// depth proposal's box.
    pub bbox: [i32; 4],
    /// The annotated object (with ground-truth boxes; empty, obj_id 0, for proposals).
    pub gt: GtObject,
}

impl Detection {
    /// `state` as an [`ObjectState`] (`None`: a value no stage writes).
    pub fn state(&self) -> Option<ObjectState> {
        ObjectState::from_u32(self.state)
    }
}

/// Bit of a stage in `Detections::stages` (the stages that ran for this frame).
pub mod stage {
    pub const CLASSIFY: u32 = 1;
    pub const COARSE: u32 = 2;
    pub const REFINE: u32 = 4;
}

/// Why a frame has no objects (`Detections::empty`, `FrameResult::empty`); 0: it has some,
/// or had none to give (annotated boxes).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmptyFrame {
    /// Too few pixels with depth.
    NoValidDepth = 1,
    /// No supporting plane facing up.
    NoPlane = 2,
    /// Nothing above the plane passed the filters.
    NothingOnSurface = 3,
}

impl EmptyFrame {
    pub fn from_u32(v: u32) -> Option<EmptyFrame> {
        use EmptyFrame::*;
        [NoValidDepth, NoPlane, NothingOnSurface]
            .into_iter()
            .find(|e| *e as u32 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            EmptyFrame::NoValidDepth => "no_valid_depth",
            EmptyFrame::NoPlane => "no_plane",
            EmptyFrame::NothingOnSurface => "nothing_on_surface",
        }
    }
}

/// Every object of one frame, as the classifier saw it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct Detections {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    pub count: u32,
    /// Objects beyond [`MAX_OBJECTS`], not carried.
    pub overflow: u32,
    /// [`stage`] bits.
    pub stages: u32,
    /// An [`EmptyFrame`] when the detector found nothing (0 otherwise).
    pub empty: u32,
    /// Frames lost before this one on the classifier's input (sequence gap), less those below.
    pub frames_dropped_before: u64,
    /// Frames before this one the classifier skipped unprocessed for this newer one
    /// (`source.overload = "newest"`).
    pub frames_stale_before: u64,
    /// Classification time of the frame, ns (crop, CNN, regression).
    pub classify_ns: u64,
    /// Boxes stage 1 ran on (with tracking, the others kept a continuing box's label).
    pub classified: u64,
    pub objects: [Detection; MAX_OBJECTS],
    pub trace: Trace,
}

impl Detections {
    /// The carried objects (a count past [`MAX_OBJECTS`] is clamped, never trusted).
    pub fn objects(&self) -> &[Detection] {
        &self.objects[..(self.count as usize).min(MAX_OBJECTS)]
    }
}

/// User header of a registration job; the payload is the scene points inside the box
/// (x, y, z in metres, camera frame) back to back.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct JobHeader {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub job_id: u64,
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_index: u32,
    pub obj_id: u32,
    pub score: f32,
    /// 1 on first dispatch, 2 when retried after its worker died.
    pub attempt: u32,
    /// Stage 1's next likeliest instances after `obj_id` (0: none) and their probabilities:
    /// where stage 1 is unsure, stage 2 registers them too and keeps the best fit.
    pub runners_up: [u32; RUNNERS_UP],
    pub runner_up_scores: [f32; RUNNERS_UP],
    /// With tracking: the object's track (0: none) and why this job runs (a [`Tracked`]:
    /// `tracked` for an ICP follow, else the coarse registration's reason; 0: untracked).
    pub track_id: u64,
    pub tracking: u32,
    /// A follow's (or a periodic check's) stored view and start pose (row-major, metres).
    pub view: u32,
    /// The frame's `fx fy cx cy` (pixels): a follow puts the crop back on its pixel grid.
    pub intrinsics: [f32; 4],
    pub start: [f64; 16],
    pub trace: Trace,
}

impl JobHeader {
    /// `tracking` as a [`Tracked`] (`None`: untracked).
    pub fn tracked(&self) -> Option<Tracked> {
        Tracked::from_u32(self.tracking)
    }
}

/// How a tracked run got an object's pose (`PoseResult::tracking`, `JobHeader::tracking`).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tracked {
    /// ICP from the track's prediction (no coarse registration).
    Tracked = 1,
    /// Coarse: a new track.
    New = 2,
    /// Coarse: the periodic check of a track.
    Check = 3,
    /// The tracked ICP lost it; coarse found it again.
    Recovered = 4,
    /// The tracked ICP lost it and coarse did not find it: the track waits for a retry.
    Lost = 5,
    /// Coarse: a periodic check that kept the followed pose (coarse + ICP fitted it no
    /// better, or found nothing).
    Confirmed = 6,
    /// The tracked ICP lost it again since the last ICP that held: no recovery now, the
    /// track waits for a retry.
    Suspended = 7,
    /// No registration: coarse failed on the track lately and it waits for its retry.
    Deferred = 8,
    /// A follow job through a frame already reported (`awaiting_track`): a late coarse pose
    /// carried forward to the newest frame; its pose goes to the track only, never the sink.
    CatchUp = 9,
}

impl Tracked {
    /// Its name in records (`results.jsonl`'s `tracking`).
    pub fn name(self) -> &'static str {
        match self {
            Tracked::Tracked => "tracked",
            Tracked::New => "new",
            Tracked::Check => "check",
            Tracked::Recovered => "recovered",
            Tracked::Lost => "lost",
            Tracked::Confirmed => "confirmed",
            Tracked::Suspended => "suspended",
            Tracked::Deferred => "deferred",
            Tracked::CatchUp => "catch_up",
        }
    }

    pub fn from_u32(v: u32) -> Option<Tracked> {
        [
            Self::Tracked,
            Self::New,
            Self::Check,
            Self::Recovered,
            Self::Lost,
            Self::Confirmed,
            Self::Suspended,
            Self::Deferred,
            Self::CatchUp,
        ]
        .into_iter()
        .find(|t| *t as u32 == v)
    }
}

/// What the refiner learnt of a track, refiner -> classifier (the tracks' owner): the one
/// message that flows backwards, so the next frame starts from the newest pose.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct TrackUpdate {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub track_id: u64,
    /// The job it answers.
    pub job_id: u64,
    /// The frame the pose belongs to.
    pub seq: u64,
    /// A [`TrackOutcome`].
    pub outcome: u32,
    /// The stored view the pose was found with.
    pub view: u32,
    /// Row-major 4x4, metres (outcomes `followed` and `coarse_found`).
    pub camera_from_model: [f64; 16],
}

#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackOutcome {
    /// The tracked ICP held.
    Followed = 1,
    /// The tracked ICP lost it: the classifier registers the same points coarsely.
    Lost = 2,
    /// A coarse registration of the track found it (the refined pose).
    CoarseFound = 3,
    /// A coarse registration of the track found nothing: the track ends.
    CoarseNotFound = 4,
}

impl TrackOutcome {
    pub fn from_u32(v: u32) -> Option<TrackOutcome> {
        use TrackOutcome::*;
        [Followed, Lost, CoarseFound, CoarseNotFound]
            .into_iter()
            .find(|t| *t as u32 == v)
    }
}

/// How a job ended.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    Found = 1,
    /// No view reached the minimum of consistent correspondences.
    NotFound = 2,
    /// The job could not be done (the reason says why).
    Failed = 3,
}

impl JobStatus {
    pub fn from_u32(v: u32) -> Option<JobStatus> {
        [JobStatus::Found, JobStatus::NotFound, JobStatus::Failed]
            .into_iter()
            .find(|s| *s as u32 == v)
    }
}

/// A registration result: coarse from a worker, refined from the refiner. As the user header
/// of the worker's output the payload is the scene crop as the worker prepared it (fine
/// points with normals, six floats a point), so the refiner does not prepare it again; the
/// refiner's output has no payload.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
pub struct PoseResult {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub job_id: u64,
    pub seq: u64,
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_index: u32,
    pub obj_id: u32,
    pub score: f32,
    /// A [`JobStatus`].
    pub status: u32,
    pub worker: u32,
    pub attempt: u32,
    /// The chosen stored view.
    pub view: u32,
    pub inliers: u32,
    pub correspondences: u32,
    pub coarse_rmse: f32,
    /// Open3D's fitness and inlier RMSE of the coarse pose: the chosen view's keypoints against
    /// the scene crop's, dense nearest neighbours within the coarse inlier distance.
    pub coarse_fitness: f32,
    pub coarse_dense_rmse: f32,
    /// The chosen view's colour agreement at its coarse pose (the share of its points that
    /// land on a scene point of its colour; what weighs its inliers when the view is chosen),
    /// or -1 where either has no colours.
    pub color_agreement: f32,
    /// Zero (keeps `candidates` 8-byte aligned without padding).
    pub reserved: u32,
    /// Keypoints of the prepared scene crop (the paper's inlier ratio is inliers over these).
    pub scene_keypoints: u32,
    pub candidate_count: u32,
    /// Coarse candidate poses of the chosen view (row-major, metres), best first; stage 3
    /// refines from each and keeps the best.
    pub candidates: [[f64; 16]; MAX_CANDIDATES],
    /// 1 when ICP refined the pose.
    pub refined: u32,
    /// The candidate ICP's result came from.
    pub icp_start: u32,
    pub icp_fitness: f32,
    pub icp_rmse: f32,
    /// Scene-crop preparation (downsampling, normals, FPFH) in the worker.
    pub prepare_ns: u64,
    /// Registration of the stored views, after preparation.
    pub coarse_ns: u64,
    pub icp_ns: u64,
    /// Row-major 4x4, metres.
    pub camera_from_model: [f64; 16],
    /// NUL-padded UTF-8: why a job failed or found nothing.
    pub reason: [u8; 96],
    /// With tracking: the job's track (0: none) and how the pose came (a [`Tracked`]; 0:
    /// untracked).
    pub track_id: u64,
    pub tracking: u32,
    /// A periodic check's prior (its job's `view` and `start`): the followed view and the
    /// track's prediction, which stage 3 keeps unless coarse fits clearly better.
    pub prior_view: u32,
    pub prior: [f64; 16],
    pub trace: Trace,
}

impl Default for PoseResult {
    fn default() -> Self {
        PoseResult {
            run_token: 0,
            job_id: 0,
            seq: 0,
            scene_id: 0,
            im_id: 0,
            obj_index: 0,
            obj_id: 0,
            score: 0.0,
            status: 0,
            worker: 0,
            attempt: 0,
            view: 0,
            inliers: 0,
            correspondences: 0,
            coarse_rmse: 0.0,
            coarse_fitness: 0.0,
            coarse_dense_rmse: 0.0,
            color_agreement: -1.0,
            reserved: 0,
            scene_keypoints: 0,
            candidates: [[0.0; 16]; MAX_CANDIDATES],
            candidate_count: 0,
            refined: 0,
            icp_start: 0,
            icp_fitness: 0.0,
            icp_rmse: 0.0,
            prepare_ns: 0,
            coarse_ns: 0,
            icp_ns: 0,
            camera_from_model: [0.0; 16],
            reason: [0; 96],
            track_id: 0,
            tracking: 0,
            prior_view: 0,
            prior: [0.0; 16],
            trace: Trace::default(),
        }
    }
}

impl PoseResult {
    /// `status` as a [`JobStatus`] (`None`: a value no stage writes).
    pub fn job_status(&self) -> Option<JobStatus> {
        JobStatus::from_u32(self.status)
    }

    /// `tracking` as a [`Tracked`] (`None`: untracked).
    pub fn tracked(&self) -> Option<Tracked> {
        Tracked::from_u32(self.tracking)
    }

    /// The result of job `h` on `worker`, before any stage filled it (status 0, no pose);
    /// it carries the job's trace.
    pub fn for_job(h: &JobHeader, worker: u32) -> PoseResult {
        let check = h.tracked() == Some(Tracked::Check);
        PoseResult {
            job_id: h.job_id,
            seq: h.seq,
            scene_id: h.scene_id,
            im_id: h.im_id,
            obj_index: h.obj_index,
            obj_id: h.obj_id,
            score: h.score,
            worker,
            attempt: h.attempt,
            track_id: h.track_id,
            tracking: h.tracking,
            prior_view: if check { h.view } else { 0 },
            prior: if check { h.start } else { [0.0; 16] },
            trace: h.trace,
            ..Default::default()
        }
    }

    pub fn set_reason(&mut self, text: &str) {
        self.reason = nul_padded(text);
    }

    pub fn reason(&self) -> String {
        from_nul_padded(&self.reason)
    }

    /// The carried candidates (a count past [`MAX_CANDIDATES`] is clamped, never trusted).
    pub fn candidates(&self) -> &[[f64; 16]] {
        &self.candidates[..(self.candidate_count as usize).min(MAX_CANDIDATES)]
    }
}

/// A worker's periodic announcement: alive, how loaded, leaving.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
pub struct Heartbeat {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub worker: u32,
    pub pid: u32,
    /// Jobs received and not finished.
    pub busy: u32,
    /// 1: finishing its jobs and leaving; send it nothing more.
    pub leaving: u32,
    pub done: u64,
    pub t_ns: u64,
    /// 0: a worker of this host. Else the host it runs on, as the bridge that forwarded the
    /// heartbeat names it (`posepipe-bridge`): its pid is that host's, so only heartbeats
    /// tell whether it lives.
    pub remote_host: u64,
}

/// A job's coarse result (whatever its status) was taken by its reader, the refiner (or the
/// sink, with refinement off): the dispatcher retires the job. The reader sends it, not the
/// worker: a result still queued when its worker dies goes with the dead worker's shared
/// memory, and its job, never reported done, is retried.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
pub struct JobDone {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub job_id: u64,
    /// The worker whose result it was.
    pub worker: u32,
    /// The process that took it.
    pub pid: u32,
}

impl JobDone {
    /// The completion of the job whose result `r` this process took.
    pub fn taken(r: &PoseResult) -> JobDone {
        JobDone {
            job_id: r.job_id,
            worker: r.worker,
            pid: std::process::id(),
            ..Default::default()
        }
    }
}

/// A stage process's progress, published every [`crate::node::PROGRESS_PERIOD`] by its run
/// loop for the launcher's watchdog.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
pub struct Progress {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    /// The process name (`classifier`, `worker 1`, ...), NUL-padded UTF-8.
    pub process: [u8; 32],
    pub pid: u32,
    pub reserved: u32,
    /// Steps of its loop that did work, since it started.
    pub busy_steps: u64,
    pub t_ns: u64,
}

impl Progress {
    pub fn new(process: &str, busy_steps: u64) -> Progress {
        Progress {
            run_token: 0,
            process: nul_padded(process),
            pid: std::process::id(),
            reserved: 0,
            busy_steps,
            t_ns: crate::clock::now_ns(),
        }
    }

    pub fn process(&self) -> String {
        from_nul_padded(&self.process)
    }
}

/// `text` as NUL-padded UTF-8 in `N` bytes, cut on a character boundary so at least one NUL
/// ends it.
fn nul_padded<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut n = text.len().min(N - 1);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    out[..n].copy_from_slice(&text.as_bytes()[..n]);
    out
}

/// The text of NUL-padded UTF-8 (invalid bytes replaced).
fn from_nul_padded(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The frame-source's last word: how many frames it sent.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
pub struct StreamEnd {
    /// The run's token ([`crate::token`]): stamped by the node API on send, checked on receipt.
    pub run_token: u64,
    pub frames_sent: u64,
    pub last_seq: u64,
    /// Frames the source could not read (a missing or unreadable image, colour and depth of
    /// different sizes): skipped, not sent.
    pub frames_skipped: u64,
    /// The skipped frames by [`SkipReason`] (index = reason - 1).
    pub skipped_by_reason: [u64; SKIP_REASONS],
    pub t_ns: u64,
}

/// Why the frame-source skipped a frame.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// An image is missing or does not decode.
    Unreadable = 1,
    /// Colour and depth have different sizes.
    SizesDiffer = 2,
    /// The frame's size is not the stream's (samples are fixed at the first frame's size,
    /// or a camera's `source.frame_size`).
    NotStreamSize = 3,
    /// A live camera's frame was replaced in the camera queue by a newer one before it was
    /// taken (the newest frame wins).
    CameraQueue = 4,
}

pub const SKIP_REASONS: usize = 4;

impl SkipReason {
    pub const ALL: [SkipReason; SKIP_REASONS] = [
        SkipReason::Unreadable,
        SkipReason::SizesDiffer,
        SkipReason::NotStreamSize,
        SkipReason::CameraQueue,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SkipReason::Unreadable => "unreadable",
            SkipReason::SizesDiffer => "colour_and_depth_sizes_differ",
            SkipReason::NotStreamSize => "not_the_stream_size",
            SkipReason::CameraQueue => "replaced_in_camera_queue",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_round_trip_and_truncate_on_char_boundaries() {
        let mut r = PoseResult::default();
        r.set_reason("worker 2 died");
        assert_eq!(r.reason(), "worker 2 died");
        r.set_reason(&"é".repeat(60));
        assert_eq!(r.reason(), "é".repeat(47));
    }

    #[test]
    fn states_round_trip() {
        for v in 1..=8 {
            assert_eq!(ObjectState::from_u32(v).unwrap() as u32, v);
        }
        assert!(ObjectState::from_u32(0).is_none());
        assert_eq!(JobStatus::from_u32(3), Some(JobStatus::Failed));
    }

    #[test]
    fn a_tracked_name_is_its_name_in_records() {
        for v in 1..=8 {
            let t = Tracked::from_u32(v).unwrap();
            assert_eq!(
                serde_json::to_string(&t).unwrap(),
                format!("\"{}\"", t.name())
            );
        }
    }
}
