//! Queues, policies and the errors of the iceoryx2 transport; shared-memory clean-up.
//!
//! Each input has a queue depth and a policy for a reader that falls behind: `drop-oldest`
//! (iceoryx2's safe overflow: the writer replaces the oldest unread sample; the reader sees
//! the gap in sequence numbers and counts it) or `block` (the writer waits until the reader
//! has room). The policy is fixed when the run's first process creates the service.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub type Ipc = iceoryx2::service::ipc::Service;

/// What a writer does when a reader's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    DropOldest,
    Block,
}

/// One input's queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Queue {
    pub depth: usize,
    pub policy: Policy,
}

impl Queue {
    pub const fn new(depth: usize, policy: Policy) -> Queue {
        Queue { depth, policy }
    }
}

impl Policy {
    /// The writer's behaviour at a full reader queue. (With `drop-oldest` the service's safe
    /// overflow replaces the oldest sample; `DiscardData` only applies if it could not.)
    pub fn backpressure(self) -> BackpressureStrategy {
        match self {
            Policy::Block => BackpressureStrategy::RetryUntilDelivered,
            Policy::DropOldest => BackpressureStrategy::DiscardData,
        }
    }
}

/// Queue of the heartbeat service: liveness only needs the newest.
pub const HEARTBEAT_QUEUE: Queue = Queue::new(64, Policy::DropOldest);
/// Queue of the progress service (stages -> launcher): only the newest matters, and a
/// launcher that falls behind must never stall a stage.
pub const PROGRESS_QUEUE: Queue = Queue::new(64, Policy::DropOldest);
/// Queue of the stream-end service.
pub const STREAM_END_QUEUE: Queue = Queue::new(4, Policy::DropOldest);
/// Queue of job completions (worker -> dispatcher) and of failed jobs (dispatcher -> sink):
/// small messages that must not be lost, so the writer waits.
pub const CONTROL_QUEUE: Queue = Queue::new(256, Policy::Block);

/// Most processes writing one service (workers all write results).
pub const MAX_PUBLISHERS: usize = 64;
/// How many samples one writer of a service keeps in shared memory (iceoryx2's rule): per
/// reader slot its queue and the samples it may hold at once, plus the writer's loans.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slots {
    /// Readers at once: every slot costs each writer a queue's worth of samples.
    pub readers: usize,
    /// Samples a reader holds at once.
    pub held: usize,
}

/// Samples a writer loans at once (every stage fills and sends one sample at a time).
pub const LOANS: usize = 1;

impl Slots {
    /// A pipeline service: its one reading stage and a spare (a restarted reader whose
    /// predecessor is not cleaned up yet, or a tool); each holds one sample at a time (a
    /// second receive while holding one fails with iceoryx2's `ExceedsMaxBorrows`).
    pub const PIPELINE: Slots = Slots {
        readers: 2,
        held: 1,
    };
    /// The published results: other programs, holding up to iceoryx2's default of two.
    pub const RESULTS: Slots = Slots {
        readers: 16,
        held: 2,
    };

    /// Samples per writer at queue depth `depth`.
    pub fn samples(self, depth: usize) -> usize {
        self.readers * (depth.max(1) + self.held) + LOANS
    }
}

/// Bytes of shared memory per sample beyond its payload (iceoryx2's header, alignment),
/// and per writer beyond its samples (management): measured on iceoryx2 0.10, rounded up.
pub const SAMPLE_OVERHEAD: usize = 128;
pub const WRITER_OVERHEAD: usize = 64 * 1024;

/// Free bytes of the file system holding iceoryx2's shared memory (`/dev/shm`).
pub fn shm_free_bytes() -> Option<u64> {
    let path = std::ffi::CString::new("/dev/shm").expect("no NUL");
    // SAFETY: statvfs writes into the struct we pass; the path is NUL-terminated.
    unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        (libc::statvfs(path.as_ptr(), &mut st) == 0)
            .then(|| st.f_bavail as u64 * st.f_frsize as u64)
    }
}

/// The transport's own error, kept as the source of a [`BusError`].
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why a node, service or port could not be set up, or a sample not moved. One variant per
/// operation; iceoryx2's error is the source.
#[derive(Debug, Error)]
pub enum BusError {
    /// The iceoryx2 config file could not be read.
    #[error("iceoryx2 config: {message}")]
    Config { message: String },
    /// The iceoryx2 node could not be created.
    #[error("iceoryx2 node `{name}`: {source}")]
    Node {
        name: String,
        #[source]
        source: Cause,
    },
    /// A service could not be opened or created (e.g. opened with another queue policy).
    #[error("iceoryx2 service `{name}`: {source}")]
    Service {
        name: String,
        #[source]
        source: Cause,
    },
    /// A publisher or subscriber could not be created.
    #[error("iceoryx2 port on `{name}`: {source}")]
    Port {
        name: String,
        #[source]
        source: Cause,
    },
    /// Loaning or sending a sample failed.
    #[error("sending on `{name}`: {source}")]
    Send {
        name: String,
        #[source]
        source: Cause,
    },
    /// Receiving failed.
    #[error("waiting for the inputs of `{name}`: {message}")]
    Wait { name: String, message: String },
    #[error("receiving on `{name}`: {source}")]
    Receive {
        name: String,
        #[source]
        source: Cause,
    },
}

/// Environment variable naming an iceoryx2 config file (TOML) for every process of a run;
/// unset, iceoryx2's defaults. posepipe never searches the working directory or the user's
/// folders for one, so what a run uses does not depend on where it was started.
pub const ICEORYX2_CONFIG_ENV: &str = "POSEPIPE_ICEORYX2_CONFIG";

/// The iceoryx2 config of this process (see [`ICEORYX2_CONFIG_ENV`]); the first call also
/// sets iceoryx2's log level: `IOX2_LOG_LEVEL` if set, else warnings and errors only.
pub fn iceoryx2_config() -> Result<&'static Config, BusError> {
    static CONFIG: std::sync::OnceLock<Result<Config, String>> = std::sync::OnceLock::new();
    let loaded = CONFIG.get_or_init(|| {
        set_log_level_from_env_or(LogLevel::Warn);
        let Some(path) = std::env::var_os(ICEORYX2_CONFIG_ENV) else {
            return Ok(Config::default());
        };
        let text = path.to_string_lossy().into_owned();
        let file = iceoryx2::prelude::FilePath::new(text.as_bytes())
            .map_err(|e| format!("{ICEORYX2_CONFIG_ENV}={text}: not a file path ({e:?})"))?;
        Config::from_file(&file).map_err(|e| format!("{ICEORYX2_CONFIG_ENV}={text}: {e:?}"))
    });
    loaded
        .as_ref()
        .map_err(|e| BusError::Config { message: e.clone() })
}

/// Removes the shared memory of run `run`'s processes that died without cleaning up (kill -9,
/// crash): its nodes are named `<run>-<stage>`. Other applications' dead nodes, and other
/// runs', are left to their owners. Returns how many dead nodes were cleaned.
pub fn clean_stale(run: &str) -> usize {
    let prefix = format!("{run}-");
    let mut cleaned = 0;
    let Ok(config) = iceoryx2_config() else {
        return 0;
    };
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let ours = view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str().starts_with(&prefix));
            if ours && view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Names of the live nodes of run `run` (the processes of a launch with that name), found in
/// iceoryx2's node registry.
pub fn live_nodes(run: &str) -> Vec<String> {
    let prefix = format!("{run}-");
    let mut out = Vec::new();
    let Ok(config) = iceoryx2_config() else {
        return out;
    };
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Alive(view) = &state {
            if let Some(d) = view.details() {
                let name = d.name().as_str();
                let stage = name.strip_prefix(&prefix).unwrap_or("");
                let ours = ["frame-source", "classifier", "refiner", "sink"].contains(&stage)
                    || stage
                        .strip_prefix("worker ")
                        .is_some_and(|id| id.parse::<u32>().is_ok());
                if ours {
                    out.push(name.to_string());
                }
            }
        }
        CallbackProgression::Continue
    });
    out.sort();
    out
}
