//! The process pipeline: each stage as a function its service binary calls, the launcher
//! that starts and supervises them, and the profiler that reads the sink's traces.
//!
//! frame-source -> classifier (+ job dispatcher) -> coarse workers (N) -> refiner -> sink.
//! See ARCHITECTURE.md for the messages.

pub mod classifier;
pub mod config;
pub mod evaluate;
pub mod frame_source;
pub mod inprocess;
pub mod launch;
pub mod profile;
pub mod record;
pub mod refiner;
pub mod service;
pub mod sink;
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
    #[error(transparent)]
    Results(#[from] record::ReadError),
    /// Records and dataset do not fit together.
    #[error("evaluation: {0}")]
    Eval(String),
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

/// Tells the launcher this process has its ports up (one line on stdout).
pub fn ready(stage: &str) {
    use std::io::Write;
    let mut out = std::io::stdout();
    let _ = writeln!(out, "ready {stage}");
    let _ = out.flush();
}

/// The `Detections::stages` bits of a config (refinement needs coarse registration).
pub fn stage_bits(cfg: &Config) -> u32 {
    use posepipe_ipc::msg::stage;
    let on = |b: bool, bit: u32| if b { bit } else { 0 };
    on(cfg.classifier.enabled, stage::CLASSIFY)
        | on(cfg.coarse.enabled, stage::COARSE)
        | on(cfg.coarse.enabled && cfg.refine.enabled, stage::REFINE)
}

/// Row-major array from a 4x4 matrix.
pub fn to_array(m: &nalgebra::Matrix4<f64>) -> [f64; 16] {
    let mut a = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            a[r * 4 + c] = m[(r, c)];
        }
    }
    a
}

pub fn from_array(a: &[f64; 16]) -> nalgebra::Matrix4<f64> {
    nalgebra::Matrix4::from_row_slice(a)
}
