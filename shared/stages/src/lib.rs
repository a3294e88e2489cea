//! The stages' algorithms, free of transport: what each stage decides, as plain functions and
//! state machines over typed inputs and outcomes. The processes (`posepipe_pipeline`) and the
//! in-process runner call these same functions, so both make the same decisions.
//!
//! - [`objects`]: a frame's objects (annotated boxes or depth proposals).
//! - [`plan`]: which frames a source sends and what happens to each object of a frame.
//! - [`classify`]: stage 1 on a frame's boxes; [`cue`]: a target's colours, to look at the
//!   likeliest box first.
//! - [`dispatch`]: the job dispatcher (which worker gets a job, retries, loss).
//! - [`crop`]: scene points of a box, and the prepared crop as a message payload.
//! - [`coarse`]: stage 2 on a job (every stored view registered; [`verify`]: an unsure stage 1
//!   checked against its runners-up).
//! - [`refine`]: stage 3 on a coarse result (ICP from each candidate, the turn search, a
//!   track's periodic check).
//! - [`track`]: follow objects frame to frame; [`follow`]: one follow (prepare, damped ICP,
//!   the loss rule); [`catch_up`]: a pose heard late carried to the frames after it.

pub mod catch_up;
pub mod classify;
pub mod coarse;
pub mod crop;
pub mod cue;
pub mod dispatch;
pub mod follow;
pub mod objects;
pub mod plan;
pub mod refine;
pub mod track;
pub mod verify;

use thiserror::Error;

/// The config and the model database do not fit together (the scene preparation the views
/// were made with, say).
#[derive(Debug, Error)]
#[error("{0}")]
pub struct SettingsError(pub String);

/// Why the config's `target` names no instance.
#[derive(Debug, Error)]
pub enum TargetError {
    #[error(transparent)]
    Dataset(#[from] posepipe_datasets::bop::BopError),
    #[error("{0}")]
    Unknown(String),
}
