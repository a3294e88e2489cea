//! The pipeline's processes: frame-source, classifier (+ job dispatcher), coarse workers (N),
//! refiner, sink, each a stage type with one method per event over the node API
//! (`posepipe_ipc::node`), and the in-process runner that calls the same algorithms
//! (`posepipe_stages`) in line, so both paths make the same decisions and the same records.
//! The config, topology and records are `posepipe_config`'s. See ARCHITECTURE.md for the
//! messages.
//!
//! - [`frame_source`] (and [`camera_source`], a live camera), [`classifier`], [`worker`]
//!   (stage 2), [`refiner`] (stage 3), [`sink`]: each stage's process.
//! - [`report`]: each stage's own counts at exit (refused messages; what a camera source saw
//!   of its camera), folded into the summary.
//! - [`inprocess`]: the pipeline in one process, yielding the same records.
//! - [`messages`]: what the stages decided, as the messages the processes send.
//! - [`service`]: the `main` of a service binary; [`logging`]: its log set-up.

pub mod camera_source;
pub mod classifier;
pub mod frame_source;
pub mod inprocess;
pub mod logging;
pub mod messages;
pub mod refiner;
pub mod report;
pub mod service;
pub mod sink;
pub mod worker;

use thiserror::Error;

/// Why a stage stopped with an error.
#[derive(Debug, Error)]
pub enum StageError {
    #[error(transparent)]
    Config(#[from] posepipe_config::ConfigError),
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
    #[error(transparent)]
    Target(#[from] posepipe_stages::TargetError),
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

impl From<posepipe_stages::SettingsError> for StageError {
    fn from(e: posepipe_stages::SettingsError) -> StageError {
        StageError::Settings(e.0)
    }
}
