//! The launch config (TOML). Every field has a default; a minimal file names the dataset.
//!
//! ```toml
//! run = "posepipe"            # service namespace: runs with different names do not meet
//! [source]
//! dataset = "target/demo/synth" # BOP layout
//! split = "test"
//! fps = 0.0                    # 0: as fast as the consumers take frames
//! loops = 1                    # replays of the split (0: forever)
//! start_frame = 0              # skip this many frames of the first pass
//! max_frames = 0               # stop after this many frames (0: no limit)
//! [classifier]
//! enabled = true               # false: the ground-truth instance (the paper's oracle)
//! model = "target/demo/classifier.json"
//! threads = 1
//! [coarse]
//! enabled = true
//! db = "target/demo/models.ppdb"
//! workers = 2
//! method = "ransac"            # or "fgr"
//! seed = 0
//! every_n_frames = 1           # cadence: one instance at most every N frames ...
//! every_ms = 0                 # ... and at most every T ms (0: no limit)
//! [refine]
//! enabled = true               # point-to-plane ICP of every coarse result
//! [sink]
//! out = "target/pipeline"      # results.jsonl, frames.jsonl, results_bop.csv, summary.json
//! [queues]                     # per input: depth and drop-oldest | block
//! frames = { depth = 4, policy = "block" }
//! jobs = { depth = 4, policy = "block" }
//! coarse = { depth = 32, policy = "block" }
//! poses = { depth = 64, policy = "block" }
//! detections = { depth = 64, policy = "block" }
//! [supervise]
//! restart_workers = true       # a worker that dies is started again and rejoins
//! grace_ms = 2000              # stop: SIGTERM, this long, then SIGKILL
//! worker_timeout_ms = 5000     # a worker silent this long (it beats every 100 ms when idle
//!                              # and after each view of a job) is dead; its jobs are retried
//! ```

use std::path::{Path, PathBuf};

use posepipe_ipc::{Policy, Queue};
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub run: String,
    pub source: Source,
    pub classifier: ClassifierStage,
    pub coarse: CoarseStage,
    pub refine: RefineStage,
    pub sink: Sink,
    pub queues: Queues,
    pub supervise: Supervise,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Source {
    pub dataset: PathBuf,
    pub split: String,
    pub fps: f64,
    pub loops: u32,
    pub start_frame: usize,
    pub max_frames: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierStage {
    pub enabled: bool,
    pub model: PathBuf,
    pub threads: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Ransac,
    Fgr,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoarseStage {
    pub enabled: bool,
    pub db: PathBuf,
    pub workers: u32,
    pub method: Method,
    pub seed: u64,
    pub every_n_frames: u64,
    pub every_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineStage {
    pub enabled: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sink {
    pub out: PathBuf,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Queues {
    pub frames: Queue,
    pub jobs: Queue,
    pub coarse: Queue,
    pub poses: Queue,
    pub detections: Queue,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Supervise {
    pub restart_workers: bool,
    pub grace_ms: u64,
    pub worker_timeout_ms: u64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            run: "posepipe".into(),
            source: Source::default(),
            classifier: ClassifierStage::default(),
            coarse: CoarseStage::default(),
            refine: RefineStage { enabled: true },
            sink: Sink {
                out: "target/pipeline".into(),
            },
            queues: Queues::default(),
            supervise: Supervise::default(),
        }
    }
}

impl Default for Source {
    fn default() -> Self {
        Source {
            dataset: "target/demo/synth".into(),
            split: "test".into(),
            fps: 0.0,
            loops: 1,
            start_frame: 0,
            max_frames: 0,
        }
    }
}

impl Default for ClassifierStage {
    fn default() -> Self {
        ClassifierStage {
            enabled: true,
            model: "target/demo/classifier.json".into(),
            threads: 1,
        }
    }
}

impl Default for CoarseStage {
    fn default() -> Self {
        CoarseStage {
            enabled: true,
            db: "target/demo/models.ppdb".into(),
            workers: 2,
            method: Method::Ransac,
            seed: 0,
            every_n_frames: 1,
            every_ms: 0,
        }
    }
}

impl Default for RefineStage {
    fn default() -> Self {
        RefineStage { enabled: true }
    }
}

impl Default for Sink {
    fn default() -> Self {
        Sink {
            out: "target/pipeline".into(),
        }
    }
}

impl Default for Queues {
    fn default() -> Self {
        Queues {
            frames: Queue::new(4, Policy::Block),
            jobs: Queue::new(4, Policy::Block),
            coarse: Queue::new(32, Policy::Block),
            poses: Queue::new(64, Policy::Block),
            detections: Queue::new(64, Policy::Block),
        }
    }
}

impl Default for Supervise {
    fn default() -> Self {
        Supervise {
            restart_workers: true,
            grace_ms: 2000,
            worker_timeout_ms: 5000,
        }
    }
}

/// Why a config could not be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    /// A value is out of range, or a stage needs something that is not there.
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

impl Config {
    /// Reads and checks a config; relative paths are taken from the current directory.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let config: Config = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        config.check().map_err(|reason| ConfigError::Invalid {
            path: path.to_owned(),
            reason,
        })?;
        Ok(config)
    }

    fn check(&self) -> Result<(), String> {
        if self.run.is_empty()
            || !self
                .run
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(format!(
                "run `{}` must be letters, digits, - or _",
                self.run
            ));
        }
        if !(self.source.fps >= 0.0 && self.source.fps.is_finite()) {
            return Err(format!("source.fps {} must be >= 0", self.source.fps));
        }
        if self.coarse.enabled && self.coarse.workers == 0 {
            return Err(
                "coarse.workers must be at least 1 when coarse registration is enabled".into(),
            );
        }
        if self.refine.enabled && !self.coarse.enabled {
            return Err(
                "refine.enabled needs coarse.enabled: ICP starts from the coarse pose".into(),
            );
        }
        for (name, q) in [
            ("frames", self.queues.frames),
            ("jobs", self.queues.jobs),
            ("coarse", self.queues.coarse),
            ("poses", self.queues.poses),
            ("detections", self.queues.detections),
        ] {
            if q.depth == 0 || q.depth > 1024 {
                return Err(format!(
                    "queues.{name}.depth {} must be in 1..=1024",
                    q.depth
                ));
            }
        }
        Ok(())
    }

    /// What the stages need on disk; the launcher refuses to start without it.
    pub fn missing_inputs(&self) -> Vec<String> {
        let mut missing = Vec::new();
        if !self.source.dataset.join(&self.source.split).is_dir() {
            missing.push(format!(
                "source: no split `{}` in dataset {}",
                self.source.split,
                self.source.dataset.display()
            ));
        }
        if self.classifier.enabled && !self.classifier.model.is_file() {
            missing.push(format!(
                "classifier: model {} is missing (train one with `posepipe train-classifier`, or set classifier.enabled = false to use ground-truth instances)",
                self.classifier.model.display()
            ));
        }
        if self.coarse.enabled && !self.coarse.db.is_file() {
            missing.push(format!(
                "coarse: model database {} is missing (build it with `posepipe build-db`)",
                self.coarse.db.display()
            ));
        }
        missing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_checks() {
        let c: Config = toml::from_str("[source]\ndataset = \"d\"\n").unwrap();
        assert_eq!(c.coarse.workers, 2);
        assert_eq!(c.queues.frames, Queue::new(4, Policy::Block));
        assert!(c.check().is_ok());
        let c: Config = toml::from_str("[coarse]\nenabled = false\n").unwrap();
        assert!(c.check().unwrap_err().contains("refine.enabled"));
        let e = toml::from_str::<Config>(
            "[queues]\nframes = { depth = 2, policy = \"drop-newest\" }\n",
        );
        assert!(e.is_err());
        let c: Config =
            toml::from_str("[queues]\nframes = { depth = 2, policy = \"drop-oldest\" }\n").unwrap();
        assert_eq!(c.queues.frames.policy, Policy::DropOldest);
        assert!(toml::from_str::<Config>("[coarse]\nwokers = 3\n").is_err());
    }
}
