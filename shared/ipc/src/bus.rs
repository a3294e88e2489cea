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
/// unset, [`per_user_root`] and the prefix `pp<uid>_` on iceoryx2's other defaults. posepipe
/// never searches the working directory or the user's folders for one, so what a run uses
/// does not depend on where it was started.
pub const ICEORYX2_CONFIG_ENV: &str = "POSEPIPE_ICEORYX2_CONFIG";

/// iceoryx2's registry folder for this user when no config is named: `$XDG_RUNTIME_DIR/posepipe/`
/// if that variable is set (an absolute path), else `posepipe-<uid>/` in the temporary folder
/// (`$TMPDIR` if absolute, else `/tmp`), created private (0700). An existing one must be a folder (not a link) of this
/// user that no one else can enter: iceoryx2's default, one folder in /tmp for every user,
/// let another user see, block or spoof a run's services. Python programs take the same
/// rule from `shared/ipc/python/posepipe_iceoryx2.py`.
pub fn per_user_root() -> Result<std::path::PathBuf, String> {
    let var = |name| {
        std::env::var_os(name)
            .map(std::path::PathBuf::from)
            .filter(|p| p.is_absolute())
    };
    private_folder(
        var("XDG_RUNTIME_DIR"),
        var("TMPDIR").unwrap_or_else(|| "/tmp".into()),
        unsafe { libc::geteuid() },
    )
}

/// [`per_user_root`] for a runtime folder, a temporary folder and a uid.
fn private_folder(
    runtime: Option<std::path::PathBuf>,
    temp: std::path::PathBuf,
    uid: u32,
) -> Result<std::path::PathBuf, String> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let dir = match runtime {
        Some(d) => d.join("posepipe"),
        None => temp.join(format!("posepipe-{uid}")),
    };
    let name = dir.display();
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(format!("{name}: cannot create iceoryx2's folder: {e}")),
    }
    let meta = std::fs::symlink_metadata(&dir).map_err(|e| format!("{name}: {e}"))?;
    let why = if !meta.file_type().is_dir() {
        Some("not a folder".to_string())
    } else if meta.uid() != uid {
        Some(format!("owned by uid {}, not {uid}", meta.uid()))
    } else if meta.mode() & 0o077 != 0 {
        Some(format!(
            "mode {:o}: others can enter it",
            meta.mode() & 0o777
        ))
    } else {
        None
    };
    match why {
        Some(why) => Err(format!(
            "{name}: {why}; remove it, or name a config with {ICEORYX2_CONFIG_ENV}"
        )),
        None => Ok(dir),
    }
}

/// iceoryx2's defaults with this user's own folder ([`per_user_root`]) and file prefix.
fn per_user_config() -> Result<Config, String> {
    let root = per_user_root()?;
    let mut text = root.into_os_string().into_encoded_bytes();
    text.push(b'/');
    let mut config = Config::default();
    let path =
        Path::new(&text).map_err(|e| format!("{}: {e:?}", String::from_utf8_lossy(&text)))?;
    config.global.set_root_path(&path);
    let prefix = format!("pp{}_", unsafe { libc::geteuid() });
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| format!("prefix {prefix}: {e:?}"))?;
    Ok(config)
}

/// The iceoryx2 config of this process (see [`ICEORYX2_CONFIG_ENV`]); the first call also
/// sets iceoryx2's log level: `IOX2_LOG_LEVEL` if set, else warnings and errors only.
pub fn iceoryx2_config() -> Result<&'static Config, BusError> {
    static CONFIG: std::sync::OnceLock<Result<Config, String>> = std::sync::OnceLock::new();
    let loaded = CONFIG.get_or_init(|| {
        set_log_level_from_env_or(LogLevel::Warn);
        let Some(path) = std::env::var_os(ICEORYX2_CONFIG_ENV) else {
            return per_user_config();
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

/// How old an empty, write-only shared-memory file must be to count as abandoned.
pub const ABANDONED_AFTER: std::time::Duration = std::time::Duration::from_millis(100);

/// Where POSIX shared memory lives on Linux (iceoryx2's `ipc` services use it).
const SHM_DIR: &str = "/dev/shm";

/// Removes the shared-memory files of this process's iceoryx2 prefix that a process killed
/// while creating them left empty and write-only (iceoryx2's mark of a file not yet
/// initialized), once older than `min_age` (a live creator sizes and opens its file within
/// microseconds). iceoryx2 0.10 waits forever to open such a file, and with it every node
/// that cleans up after the dead one (a restarted worker at its start, the launcher at its
/// end). Returns how many were removed.
pub fn remove_abandoned_shm(min_age: std::time::Duration) -> usize {
    let Ok(config) = iceoryx2_config() else {
        return 0;
    };
    let prefix = config.global.prefix.to_string();
    remove_abandoned_in(std::path::Path::new(SHM_DIR), &prefix, min_age)
}

fn remove_abandoned_in(dir: &std::path::Path, prefix: &str, min_age: std::time::Duration) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().starts_with(prefix) {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        let unreadable = meta.permissions().mode() & 0o400 == 0;
        let old = meta
            .modified()
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= min_age);
        if meta.is_file() && meta.len() == 0 && unreadable && old {
            match std::fs::remove_file(e.path()) {
                Ok(()) => {
                    tracing::warn!(
                        "removed {}: empty shared memory a killed process left half-made",
                        e.path().display()
                    );
                    removed += 1;
                }
                Err(err) => tracing::warn!("{}: {err}; left", e.path().display()),
            }
        }
    }
    removed
}

/// Removes the shared memory of run `run`'s processes that died without cleaning up (kill -9,
/// crash): its nodes are named `<run>-<stage>`. Other applications' dead nodes, and other
/// runs', are left to their owners. Returns how many dead nodes were cleaned.
pub fn clean_stale(run: &str) -> usize {
    // First what would make the clean-up wait forever.
    remove_abandoned_shm(ABANDONED_AFTER);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_old_empty_write_only_files_of_the_prefix_are_abandoned() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let make = |name: &str, mode: u32, bytes: &[u8]| {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        };
        make("pp9_a.connection", 0o200, b""); // killed between creating and sizing it
        make("pp9_b.connection", 0o600, b""); // readable: initialized
        make("pp9_c.connection", 0o200, b"x"); // sized
        make("other_d.connection", 0o200, b""); // another prefix
        let young = std::time::Duration::from_secs(3600);
        assert_eq!(remove_abandoned_in(dir.path(), "pp9_", young), 0);
        assert_eq!(
            remove_abandoned_in(dir.path(), "pp9_", std::time::Duration::ZERO),
            1
        );
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!left.contains(&"pp9_a.connection".to_string()), "{left:?}");
        assert_eq!(left.len(), 3, "{left:?}");
    }
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn the_per_user_folder_is_made_private_and_must_stay_so() {
        let tmp = tempfile::tempdir().unwrap();
        let uid = unsafe { libc::geteuid() };
        let made = private_folder(None, tmp.path().into(), uid).unwrap();
        assert_eq!(made, tmp.path().join(format!("posepipe-{uid}")));
        let mode = std::fs::metadata(&made).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700);
        // Again: the same folder, taken as it is.
        assert_eq!(private_folder(None, tmp.path().into(), uid).unwrap(), made);
        // The runtime folder wins when there is one.
        let runtime = tmp.path().join("run");
        std::fs::create_dir(&runtime).unwrap();
        let r = private_folder(Some(runtime.clone()), tmp.path().into(), uid).unwrap();
        assert_eq!(r, runtime.join("posepipe"));
        // Opened up, planted as a link or as a file, or someone else's: refused, named.
        std::fs::set_permissions(&made, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = private_folder(None, tmp.path().into(), uid).unwrap_err();
        assert!(
            e.contains("mode 755") && e.contains(ICEORYX2_CONFIG_ENV),
            "{e}"
        );
        let e = private_folder(None, tmp.path().into(), uid + 1).unwrap_err();
        assert!(
            e.contains(&format!("posepipe-{}", uid + 1)) && e.contains("owned by uid"),
            "{e}"
        );
        std::os::unix::fs::symlink(&made, tmp.path().join(format!("posepipe-{}", uid + 2)))
            .unwrap();
        let e = private_folder(None, tmp.path().into(), uid + 2).unwrap_err();
        assert!(e.contains("not a folder"), "{e}");
        std::fs::write(tmp.path().join(format!("posepipe-{}", uid + 3)), "").unwrap();
        let e = private_folder(None, tmp.path().into(), uid + 3).unwrap_err();
        assert!(e.contains("not a folder"), "{e}");
    }
}
