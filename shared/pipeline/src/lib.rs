//! The stages of the pipeline as functions, and the process each one runs as.
//!
//! frame-source -> classifier (+ job dispatcher) -> coarse workers (N) -> refiner -> sink.
//! Per stage, the algorithm is a plain function and the process is a loop over the node API
//! (`posepipe_ipc::node`) around it; the in-process runner calls the same functions, so both
//! paths make the same decisions and the same records. See ARCHITECTURE.md for the messages.
//!
//! - [`config`]: the launch config (every stage parameter, documented defaults);
//!   [`ranges`]: the range of each of its numeric keys, checked in one place.
//! - [`objects`]: a frame's objects (annotated boxes or depth proposals).
//! - [`plan`]: which frames a source sends and what happens to each object of a frame.
//! - [`classify`]: stage 1 on a frame's boxes.
//! - [`dispatch`]: the job dispatcher as a state machine (no transport).
//! - [`crop`]: scene points of a box, and the prepared crop as a message payload.
//! - [`worker`] (stage 2), [`refiner`] (stage 3), [`frame_source`] (and [`camera_source`],
//!   a live camera), [`classifier`],
//!   [`sink`]: each stage's function and its process.
//! - [`record`]: the sink's `results.jsonl` line and `summary.json`, typed.
//! - [`report`]: each stage's own counts at exit (refused messages; what a camera source saw
//!   of its camera), folded into the summary.
//! - [`latency`]: p50/p99 of a run that may never end, in bounded memory.
//! - [`track`]: follow objects frame to frame by ICP, coarse only when new, lost or due.
//! - [`inprocess`]: the pipeline in one process, yielding the same records.
//! - [`topology`]: which processes a config runs and which services each opens.

pub mod camera_source;
pub mod catch_up;
pub mod classifier;
pub mod classify;
pub mod config;
pub mod crop;
pub mod cue;
pub mod dispatch;
pub mod follow;
pub mod frame_source;
pub mod inprocess;
pub mod latency;
pub mod logging;
pub mod objects;
pub mod plan;
pub mod ranges;
pub mod record;
pub mod refiner;
pub mod report;
pub mod service;
pub mod sink;
pub mod topology;
pub mod track;
pub mod verify;
pub mod worker;

use thiserror::Error;

pub use config::Config;

/// Why a stage stopped with an error.
#[derive(Debug, Error)]
pub enum StageError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Bus(#[from] posepipe_ipc::BusError),
    #[error(transparent)]
    Dataset(#[from] posepipe_datasets::bop::BopError),
    #[error(transparent)]
    Image(#[from] posepipe_cloud::rgbd::RgbdError),
    #[error(transparent)]
    Classifier(#[from] posepipe_vision::ClassifierError),
    #[error(transparent)]
    Inference(#[from] posepipe_vision::InferenceError),
    #[error(transparent)]
    Db(#[from] posepipe_modeldb::format::DbError),
    /// The config and the database do not fit together.
    #[error("{0}")]
    Settings(String),
    /// A thread of the stage's own (a worker's heartbeat) ended by a panic.
    #[error("{0} panicked")]
    Panicked(&'static str),
    /// The bridge between hosts: its Zenoh session or a Zenoh operation failed.
    #[error("bridge: {0}")]
    Bridge(String),
    /// A recording's lists or folders cannot be read as frames.
    #[error("{0}")]
    Recording(String),
    #[error(transparent)]
    RecordingFiles(#[from] posepipe_datasets::recording::RecordingError),
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}
