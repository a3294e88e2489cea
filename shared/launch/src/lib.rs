//! posepipe-launch: starts the stages of one config as processes, in dependency order
//! (sink, refiner, workers, classifier, frame-source; each announces `ready` once its ports
//! are up), supervises them, and stops them all when the sink is done, when the first
//! process fails, or on Ctrl-C: SIGTERM, `grace_ms`, then SIGKILL. A worker that dies is
//! started again under the same id (when `restart_workers`), and the dispatcher sends it
//! work once its heartbeat arrives. Stale shared memory of crashed runs is removed first, and a
//! run whose name is live already is refused. The stages form one process group and get
//! SIGTERM when the launcher dies, however it dies (Linux's parent-death signal): no orphans.
//! Each launch draws a run token and hands it to its stages ([`posepipe_ipc::token`]): they
//! refuse every message without it.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use thiserror::Error;

use posepipe_config::topology::{Process, Topology};
use posepipe_config::Config;

pub mod footprint;
pub mod stats;
pub mod watchdog;
use watchdog::Watchdog;

/// Why a launch failed.
#[derive(Debug, Error)]
pub enum LaunchError {
    #[error(transparent)]
    Config(#[from] posepipe_config::ConfigError),
    /// A stage is enabled but what it runs on is not there (no placeholder stands in).
    #[error("refusing to launch {config}:\n  {}", .missing.join("\n  "))]
    Missing {
        config: PathBuf,
        missing: Vec<String>,
    },
    /// A service binary is not next to the launcher.
    #[error("service binary {0} not found (build the workspace: cargo build --release)")]
    Binary(PathBuf),
    #[error("starting {name}: {source}")]
    Spawn {
        name: String,
        source: std::io::Error,
    },
    /// A process exited before it was ready.
    #[error("{name} exited before it was ready{}", .stderr_hint)]
    NotReady { name: String, stderr_hint: String },
    /// The sink or another essential stage failed.
    #[error("{name} failed with {status}")]
    Failed { name: String, status: String },
    /// `/dev/shm` cannot hold the run's services.
    #[error("/dev/shm has {free_mb:.1} MB free but this run needs {need_mb:.1} MB of shared memory (`posepipe launch --dry-run` lists it by service): give it more (a container: --shm-size=128m), or lower queue depths or workers")]
    SharedMemory { free_mb: f64, need_mb: f64 },
    /// The source's frames could not be opened to size the run.
    #[error(transparent)]
    Stage(#[from] posepipe_pipeline::StageError),
    /// The launcher's own port on the run's services could not be opened.
    #[error(transparent)]
    Bus(#[from] posepipe_ipc::BusError),
    /// Another launch with the same run name is live: its services would be shared.
    #[error("run `{run}` is live already ({}): stop it, or give this config another `run` name", .nodes.join(", "))]
    RunLive { run: String, nodes: Vec<String> },
}

/// One supervised process.
struct Proc {
    name: String,
    child: Child,
    worker: Option<u32>,
}

static STOP: AtomicBool = AtomicBool::new(false);
/// Stop requests heard (a second one stops at once, without draining).
static STOPS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// After a stop request, how long the other stages get to finish the frames the stopped
/// frame-source sent before they are stopped too.
const DRAIN_LIMIT: Duration = Duration::from_secs(10);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
    STOPS.fetch_add(1, Ordering::SeqCst);
}

/// The folder holding the service binaries: `$POSEPIPE_BIN_DIR`, else the launcher's own.
pub fn bin_dir() -> PathBuf {
    std::env::var_os("POSEPIPE_BIN_DIR")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(Path::to_owned))
        })
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The stages' process group (its leader is the first stage started; 0 until then).
static GROUP: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// This launch's run token ([`posepipe_ipc::token`]), handed to every stage it starts.
static RUN_TOKEN: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The run token of a launch: the launcher's own `POSEPIPE_RUN_TOKEN` if set (so processes
/// started by hand, a bridge, can be given it too), else a fresh random one.
fn run_token() -> Result<u64, LaunchError> {
    use posepipe_ipc::token;
    if std::env::var_os(token::RUN_TOKEN_ENV).is_some() {
        return Ok(token::from_env()?);
    }
    token::draw().map_err(|source| LaunchError::Spawn {
        name: "the run token (/dev/urandom)".into(),
        source,
    })
}

fn spawn(
    config_path: &Path,
    name: &str,
    bin: &str,
    extra: &[String],
) -> Result<(Child, mpsc::Receiver<String>), LaunchError> {
    use std::os::unix::process::CommandExt;
    let path = bin_dir().join(bin);
    if !path.exists() {
        return Err(LaunchError::Binary(path));
    }
    let launcher = std::process::id() as libc::pid_t;
    let group = GROUP.load(Ordering::SeqCst);
    let mut cmd = Command::new(&path);
    cmd.arg("--config")
        .arg(config_path)
        .args(extra)
        .env(
            posepipe_ipc::token::RUN_TOKEN_ENV,
            posepipe_ipc::token::format(RUN_TOKEN.load(Ordering::SeqCst)),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    // SAFETY: between fork and exec the closure only makes async-signal-safe calls (prctl,
    // getppid, setpgid) and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher died between fork and prctl: the signal would never come.
            if libc::getppid() != launcher {
                return Err(std::io::Error::other("the launcher is gone"));
            }
            if libc::setpgid(0, group) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(|source| LaunchError::Spawn {
        name: name.into(),
        source,
    })?;
    if group == 0 {
        GROUP.store(child.id() as i32, Ordering::SeqCst);
    }
    // Stdout lines go through a channel: "ready ..." first, then whatever the stage prints.
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().expect("piped");
    let label = name.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line.clone()).is_err() {
                println!("[{label}] {line}");
            }
        }
    });
    Ok((child, rx))
}

/// Starts a stage and waits for its `ready` line; later stdout lines are echoed with its name.
fn start(
    config_path: &Path,
    name: &str,
    bin: &str,
    extra: &[String],
    worker: Option<u32>,
) -> Result<Proc, LaunchError> {
    let (mut child, rx) = spawn(config_path, name, bin, extra)?;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(line) if line.starts_with("ready") => break,
            Ok(line) => println!("[{name}] {line}"),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if let Ok(Some(_)) = child.try_wait() {
                    return Err(LaunchError::NotReady {
                        name: name.into(),
                        stderr_hint: " (its error is above)".into(),
                    });
                }
                if Instant::now() > deadline || STOP.load(Ordering::SeqCst) {
                    let _ = child.kill();
                    return Err(LaunchError::NotReady {
                        name: name.into(),
                        stderr_hint: " (no `ready` within 60 s)".into(),
                    });
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let _ = child.wait();
                return Err(LaunchError::NotReady {
                    name: name.into(),
                    stderr_hint: " (its error is above)".into(),
                });
            }
        }
    }
    Ok(Proc {
        name: name.into(),
        child,
        worker,
    })
}

fn start_worker(config_path: &Path, id: u32) -> Result<Proc, LaunchError> {
    let p = Process::Worker(id);
    start(
        config_path,
        &p.name(),
        p.binary(),
        &["--id".into(), id.to_string()],
        Some(id),
    )
}

/// Starts a worker that died again; one that dies while starting (killed again) is retried,
/// up to [`RESTART_TRIES`] starts in a row.
fn restart_worker(config_path: &Path, id: u32) -> Result<Proc, LaunchError> {
    let mut tries = 1;
    loop {
        // What a worker killed while it created its ports left half-made would hold the new
        // one's start (and the launcher's own end) forever in iceoryx2's clean-up.
        std::thread::sleep(posepipe_ipc::bus::ABANDONED_AFTER);
        posepipe_ipc::bus::remove_abandoned_shm(posepipe_ipc::bus::ABANDONED_AFTER);
        match start_worker(config_path, id) {
            Err(e) if tries < RESTART_TRIES && !STOP.load(Ordering::SeqCst) => {
                println!("launch: worker {id} did not start ({e}); starting it again");
                tries += 1;
            }
            started => return started,
        }
    }
}

/// Starts in a row a dead worker gets before the run goes on without it.
const RESTART_TRIES: u32 = 5;

fn stop_all(procs: &mut [Proc], grace: Duration) {
    for p in procs.iter_mut() {
        if let Ok(None) = p.child.try_wait() {
            // SAFETY: sending SIGTERM to our own child.
            unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + grace;
    for p in procs.iter_mut() {
        loop {
            match p.child.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Ok(None) => {
                    tracing::warn!(
                        "{} did not stop within the grace period; killing it",
                        p.name
                    );
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    break;
                }
            }
        }
    }
}

/// What a finished launch reports.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchReport {
    /// The sink's output folder (summary.json, results.jsonl, results_bop.csv).
    pub sink_out: PathBuf,
    pub worker_restarts: u32,
    pub interrupted: bool,
}

/// Refuses a run whose footprint does not fit the free space of `/dev/shm`.
pub fn check_shared_memory(f: &footprint::Footprint) -> Result<(), LaunchError> {
    let Some(free) = posepipe_ipc::bus::shm_free_bytes() else {
        return Ok(()); // no /dev/shm to ask: iceoryx2 will say what is wrong
    };
    if free < f.total() {
        return Err(LaunchError::SharedMemory {
            free_mb: free as f64 / 1e6,
            need_mb: f.total() as f64 / 1e6,
        });
    }
    Ok(())
}

/// Runs the pipeline of `config_path` to the end of its stream.
pub fn launch(config_path: &Path) -> Result<LaunchReport, LaunchError> {
    let cfg = preflight(config_path)?;
    RUN_TOKEN.store(run_token()?, Ordering::SeqCst);
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    let cleaned = posepipe_ipc::bus::clean_stale(&cfg.run);
    if cleaned > 0 {
        println!(
            "launch: removed the shared memory of {cleaned} dead processes of run {}",
            cfg.run
        );
    }
    let live = posepipe_ipc::bus::live_nodes(&cfg.run);
    if !live.is_empty() {
        return Err(LaunchError::RunLive {
            run: cfg.run.clone(),
            nodes: live,
        });
    }
    check_shared_memory(&footprint::of(&cfg)?)?;
    let mut procs: Vec<Proc> = Vec::new();
    let result = run_all(config_path, &cfg, &mut procs);
    stop_all(&mut procs, Duration::from_millis(cfg.supervise.grace_ms));
    // Anything the stages started and left behind goes with them.
    let group = GROUP.swap(0, Ordering::SeqCst);
    if group > 0 {
        // SAFETY: signals our own children's process group.
        unsafe { libc::killpg(group, libc::SIGKILL) };
    }
    // Every stage has stopped: their own counts join the sink's summary.
    if let Ok(report) = &result {
        if let Err(e) = posepipe_pipeline::report::fold_into_summary(&report.sink_out) {
            tracing::warn!("stage reports not folded into the summary: {e}");
        }
    }
    result
}

/// What `posepipe launch --dry-run` prints: the processes a launch would start and the
/// shared memory it would take, against what `/dev/shm` has free; starts nothing. Fails as
/// the launch would (missing inputs, too little shared memory).
pub fn dry_run(config_path: &Path) -> Result<String, LaunchError> {
    let cfg = preflight(config_path)?;
    let procs: Vec<String> = Topology::of(&cfg)
        .processes()
        .into_iter()
        .map(Process::name)
        .collect();
    let f = footprint::of(&cfg)?;
    let free = posepipe_ipc::bus::shm_free_bytes();
    let mut out = format!(
        "run `{}`: {} (in this order)\nshared memory ({} bytes a frame):\n{}",
        cfg.run,
        procs.join(", "),
        f.frame_bytes,
        f.table()
    );
    if let Some(free) = free {
        out += &format!("/dev/shm free: {:.2} MB\n", free as f64 / 1e6);
    }
    check_shared_memory(&f)?;
    Ok(out)
}

/// The checks before anything starts: the config, its inputs, its target.
fn preflight(config_path: &Path) -> Result<Config, LaunchError> {
    let cfg = Config::load(config_path)?;
    let mut missing = cfg.missing_inputs();
    if cfg.track.enabled && cfg.coarse.enabled && !cfg.refine.enabled {
        missing.push(
            "track.enabled needs refine.enabled: the refiner follows the tracked objects".into(),
        );
    }
    if let Err(e) = posepipe_stages::plan::resolve_target(&cfg) {
        missing.push(e.to_string());
    }
    if !missing.is_empty() {
        return Err(LaunchError::Missing {
            config: config_path.to_owned(),
            missing,
        });
    }
    Ok(cfg)
}

fn run_all(
    config_path: &Path,
    cfg: &Config,
    procs: &mut Vec<Proc>,
) -> Result<LaunchReport, LaunchError> {
    for p in Topology::of(cfg).processes() {
        procs.push(match p {
            Process::Worker(id) => start_worker(config_path, id)?,
            _ => start(config_path, &p.name(), p.binary(), &[], None)?,
        });
    }
    let mut restarts = 0;
    let report = |worker_restarts, interrupted| LaunchReport {
        sink_out: cfg.sink.out.clone(),
        worker_restarts,
        interrupted,
    };
    let node =
        posepipe_ipc::Node::with_token(&cfg.run, "launcher", RUN_TOKEN.load(Ordering::SeqCst))?;
    let progress = node.input(&posepipe_ipc::topics::progress())?;
    // A slow source paces everything: a stall is at least three of its frame periods.
    let period_ms = (cfg.source.fps > 0.0).then(|| 1000.0 / cfg.source.fps);
    let stall_ms = (cfg.supervise.stall_ms as f64).max(3.0 * period_ms.unwrap_or(0.0));
    let mut watchdog = Watchdog::new(Duration::from_secs_f64(stall_ms / 1000.0));
    let mut source_running = true;
    for p in procs.iter() {
        watchdog.started(&p.name, Instant::now());
    }
    // A stop request stops the frame-source first: the stages finish the frames it sent, the
    // sink accounts for them and ends the run; past DRAIN_LIMIT (or on a second request) the
    // rest are stopped as they are.
    let mut drain_until: Option<Instant> = None;
    loop {
        if STOP.load(Ordering::SeqCst) {
            let at_once =
                STOPS.load(Ordering::SeqCst) > 1 || drain_until.is_some_and(|t| Instant::now() > t);
            let source = procs.iter().find(|p| p.name == "frame-source");
            if at_once || source.is_none() && drain_until.is_none() {
                println!("launch: interrupted, stopping");
                return Ok(report(restarts, true));
            }
            if let (Some(p), None) = (source, drain_until) {
                println!(
                    "launch: interrupted: stopping the frame-source; the others finish its frames (at most {} s; again to stop at once)",
                    DRAIN_LIMIT.as_secs()
                );
                // SAFETY: sending SIGTERM to our own child.
                unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
                drain_until = Some(Instant::now() + DRAIN_LIMIT);
            }
        }
        if cfg.supervise.stall_ms > 0 {
            while let Some(p) = progress.recv()? {
                watchdog.progress(&p.process(), p.busy_steps, Instant::now());
            }
            for warning in watchdog.check(Instant::now(), source_running) {
                println!("launch: watchdog: {warning}");
            }
        }
        for i in 0..procs.len() {
            let Ok(Some(status)) = procs[i].child.try_wait() else {
                continue;
            };
            let name = procs[i].name.clone();
            if name == "sink" {
                procs.remove(i);
                return if status.success() {
                    Ok(report(restarts, drain_until.is_some()))
                } else {
                    Err(LaunchError::Failed {
                        name,
                        status: status.to_string(),
                    })
                };
            }
            if name == "frame-source" && status.success() {
                procs.remove(i);
                source_running = false;
                watchdog.exited(&name);
                break; // done sending; the sink decides when the run is over
            }
            if let (Some(id), true) = (procs[i].worker, cfg.supervise.restart_workers) {
                // At once: results it sent that iceoryx2 removes with its shared memory were
                // never reported done (their reader reports completions), so they are retried.
                println!("launch: {name} exited ({status}); starting it again");
                match restart_worker(config_path, id) {
                    Ok(p) => {
                        procs[i] = p;
                        watchdog.started(&name, Instant::now());
                        restarts += 1;
                    }
                    Err(e) => {
                        println!("launch: {name} does not start ({e}); the run goes on without it");
                        procs.remove(i);
                        watchdog.exited(&name);
                    }
                }
                break;
            }
            if procs[i].worker.is_some() {
                println!("launch: {name} exited ({status}); not restarted");
                procs.remove(i);
                watchdog.exited(&name);
                break;
            }
            return Err(LaunchError::Failed {
                name,
                status: status.to_string(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
