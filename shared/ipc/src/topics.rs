//! The services of one run, `posepipe/<run>/<name>`, each with its message type: the one
//! place the wiring of the pipeline is written down.
//!
//! ```text
//! frame-source --frames--> classifier --detections--> sink
//! classifier --jobs/<worker>--> worker --coarse--> refiner --poses--> sink
//! refiner (the sink, refinement off) --done--> classifier (a coarse result was taken: the
//!                  job is done; sent by the reader, so a result lost with its worker is retried)
//! classifier --failed--> sink (jobs the dispatcher gave up on; sightings of tracks waiting for a retry)
//! with tracking: classifier --follow--> refiner --tracks--> classifier (the tracks' owner
//!                hears each track's newest pose: the one edge that flows backwards)
//! worker --heartbeats--> classifier;  frame-source --stream_end--> sink
//! every stage --progress--> launcher (its watchdog)
//! sink --results--> other programs (one FrameResult per frame: crate::published)
//! a camera driver --camera--> frame-source (format "camera": crate::camera)
//! ```

use crate::bus::{Queue, CONTROL_QUEUE, HEARTBEAT_QUEUE, PROGRESS_QUEUE, STREAM_END_QUEUE};
use crate::camera::CameraFrame;
use crate::msg::{
    Detections, FrameHeader, Heartbeat, JobDone, JobHeader, PoseResult, Progress, StreamEnd,
    TrackUpdate,
};
use crate::node::{SliceTopic, Topic};
use crate::published::FrameResult;

/// Bytes a frame sample starts with (a 640x480 RGB8 + depth u16 frame); a writer that knows
/// its frames' size fixes it with `SliceTopic::fixed_len`.
pub const FRAME_SLICE_LEN: usize = 640 * 480 * 5;
pub use crate::msg::{COARSE_STRIDE, JOB_STRIDE};

/// Floats a job or coarse-result sample starts with; they grow by powers of two.
pub const POINTS_SLICE_LEN: usize = 30_000;

/// Frames: [`FrameHeader`] + RGB8 then depth u16 LE bytes.
pub fn frames(q: Queue) -> SliceTopic<FrameHeader, u8> {
    SliceTopic::new("frames", q, FRAME_SLICE_LEN)
}

/// Every object of every frame, classifier -> sink.
pub fn detections(q: Queue) -> Topic<Detections> {
    Topic::new("detections", q)
}

/// Jobs for one worker: [`JobHeader`] + scene points, four floats a point (x, y, z in metres,
/// camera frame; the colour as `0xRRGGBB`, exact in an f32).
pub fn jobs(worker: u32, q: Queue) -> SliceTopic<JobHeader, f32> {
    SliceTopic::new(format!("jobs/{worker}"), q, POINTS_SLICE_LEN)
}

/// Coarse results, workers -> refiner (or the sink when refinement is off): [`PoseResult`] +
/// the prepared scene crop, seven floats a point (x, y, z, nx, ny, nz, colour `0xRRGGBB`).
pub fn coarse(q: Queue) -> SliceTopic<PoseResult, f32> {
    SliceTopic::new("coarse", q, POINTS_SLICE_LEN)
}

/// Tracked objects to follow by ICP, classifier -> refiner: a [`JobHeader`] with the track's
/// view and start pose + the scene points, as a job's.
pub fn follow(q: Queue) -> SliceTopic<JobHeader, f32> {
    SliceTopic::new("follow", q, POINTS_SLICE_LEN)
}

/// What the refiner learnt of each track, refiner -> classifier (the feedback edge).
pub fn tracks() -> Topic<TrackUpdate> {
    Topic::new("tracks", CONTROL_QUEUE)
}

/// Final results, refiner -> sink.
pub fn poses(q: Queue) -> Topic<PoseResult> {
    Topic::new("poses", q)
}

/// Job completions: the coarse results' reader (refiner, or sink) -> dispatcher.
pub fn done() -> Topic<JobDone> {
    Topic::new("done", CONTROL_QUEUE)
}

/// Results the classifier makes itself, classifier -> sink: jobs the dispatcher gave up on
/// (their worker died twice), sightings of tracks waiting for a coarse retry.
pub fn failed() -> Topic<PoseResult> {
    Topic::new("failed", CONTROL_QUEUE)
}

/// Quiet: they do not wake the classifier (20 wakes a second with two workers); it reads them
/// at its next wake (a message, its dispatch period while it holds jobs, or the progress
/// period), far inside the worker timeout.
pub fn heartbeats() -> Topic<Heartbeat> {
    Topic::new("heartbeats", HEARTBEAT_QUEUE).quiet()
}

/// Each stage's loop progress, stages -> the launcher's watchdog (quiet: the launcher polls).
pub fn progress() -> Topic<Progress> {
    Topic::new("progress", PROGRESS_QUEUE).quiet()
}

pub fn stream_end() -> Topic<StreamEnd> {
    Topic::new("stream_end", STREAM_END_QUEUE)
}

/// A live camera's frames, another program -> frame-source: [`CameraFrame`] + colour then
/// depth u16 LE bytes ([`crate::camera`] describes the layout). No run token: the
/// publisher is not one of the run's stages; every frame is validated.
pub fn camera(q: Queue) -> SliceTopic<CameraFrame, u8> {
    SliceTopic::new("camera", q, FRAME_SLICE_LEN)
}

/// Every frame's result, sink -> other programs: the run's public output
/// ([`crate::published`] describes the layout).
pub fn results(q: Queue) -> Topic<FrameResult> {
    Topic::new("results", q).slots(crate::bus::Slots::RESULTS)
}
