//! `posepipe launch` and `posepipe profile`: the process pipeline from the command line.

use std::path::PathBuf;

use anyhow::Context;
use std::process::ExitCode;

use posepipe_config::record::Summary;
use posepipe_eval::profile;

#[derive(clap::Args)]
pub struct LaunchArgs {
    /// The launch config (TOML; examples in deploy/).
    pub config: PathBuf,
    /// Target mode: only this instance (name or model id) is registered; the others are
    /// classified only (overrides the config's `target`).
    #[arg(long)]
    pub target: Option<String>,
    /// Print the processes and the shared memory the run would take (and whether /dev/shm
    /// has room), and start nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Print a line a second while it runs: frames and objects per second, p50/p99 of each
    /// stage and of capture -> published (read from the run's published results).
    #[arg(long)]
    pub stats: bool,
    #[command(flatten)]
    pub rerun: crate::args::RerunArgs,
}

pub fn launch(args: LaunchArgs) -> anyhow::Result<ExitCode> {
    // A target from the command line goes into a copy of the config the stages read.
    let mut config = args.config.clone();
    // Created exclusively (O_EXCL, mode 0600, a random name), so a file or link planted in the
    // temp directory is never followed; removed when the launch ends.
    let _copy = match &args.target {
        Some(t) => {
            let mut cfg = posepipe_config::Config::load(&args.config)?;
            cfg.target = Some(t.clone());
            let mut file = tempfile::Builder::new()
                .prefix("posepipe-launch-")
                .suffix(".toml")
                .tempfile()
                .context("creating the target's config copy in the temp directory")?;
            std::io::Write::write_all(&mut file, toml::to_string(&cfg)?.as_bytes())
                .with_context(|| format!("writing {}", file.path().display()))?;
            config = file.path().to_owned();
            Some(file)
        }
        None => None,
    };
    args.rerun.check()?;
    if args.dry_run {
        print!("{}", posepipe_launch::dry_run(&config)?);
        return Ok(ExitCode::SUCCESS);
    }
    let stop = std::sync::atomic::AtomicBool::new(false);
    let report = std::thread::scope(|scope| {
        if args.stats {
            let cfg = posepipe_config::Config::load(&config)?;
            let stop = &stop;
            scope.spawn(move || {
                let every = std::time::Duration::from_secs(1);
                let print = |line: &str| eprintln!("{line}");
                let camera = (cfg.source.format == posepipe_config::SourceFormat::Camera)
                    .then_some(cfg.queues.camera);
                let (run, results) = (&cfg.run, cfg.queues.results);
                if let Err(e) =
                    posepipe_launch::stats::watch(run, results, camera, every, stop, print)
                {
                    eprintln!("stats: {e}");
                }
            });
        }
        #[cfg(feature = "rerun")]
        if let Some(target) = crate::rerun::target(&args.rerun) {
            let cfg = posepipe_config::Config::load(&config)?;
            let stop = &stop;
            scope.spawn(move || {
                if let Err(e) = crate::rerun::watch(&cfg, &target, stop) {
                    eprintln!("rerun: {e:#}");
                }
            });
        }
        let report = posepipe_launch::launch(&config);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        anyhow::Ok(report?)
    })?;
    if report.worker_restarts > 0 {
        println!("workers restarted: {}", report.worker_restarts);
    }
    let path = report.sink_out.join("summary.json");
    match Summary::read(&path) {
        Ok(s) => println!("{}", serde_json::to_string_pretty(&s)?),
        Err(e) => eprintln!("no summary: {e}"),
    }
    if let Ok(traces) = profile::read_traces(&report.sink_out) {
        print!("{}", profile::table(&profile::spans(&traces)));
    }
    Ok(if report.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

#[derive(clap::Args)]
pub struct ProfileArgs {
    /// A sink output folder (or its results.jsonl).
    pub results: PathBuf,
    /// Also write every sample: span,kind,ms.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Also write the traces as Chrome trace-event JSON (open in ui.perfetto.dev or
    /// chrome://tracing): a track per process, a slice per stage per object, an arrow per hop.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Also draw a latency histogram per hop and stage (PNG).
    #[arg(long)]
    pub histogram: Option<PathBuf>,
}

pub fn profile(args: ProfileArgs) -> anyhow::Result<ExitCode> {
    let records = profile::read_records(&args.results)?;
    let traces: Vec<_> = records
        .iter()
        .filter_map(|r| r.get("trace").cloned())
        .collect();
    let spans = profile::spans(&traces);
    print!("{}", profile::table(&spans));
    let summary = if args.results.is_dir() {
        args.results.join("summary.json")
    } else {
        args.results.with_file_name("summary.json")
    };
    if let Ok(s) = Summary::read(&summary) {
        println!(
            "throughput: {:.1} frames/s over {:.2} s ({} frames)",
            s.fps, s.elapsed_s, s.frames_received
        );
    }
    if let Some(path) = &args.csv {
        let mut out = String::from("span,kind,ms\n");
        for s in &spans {
            for ms in &s.ms {
                out += &format!(
                    "{},{},{ms:.6}\n",
                    s.name,
                    if s.hop { "hop" } else { "stage" }
                );
            }
        }
        std::fs::write(path, out)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.trace {
        let doc = posepipe_eval::timeline::chrome_trace(&records);
        std::fs::write(path, serde_json::to_vec(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "wrote {} (open it in ui.perfetto.dev or chrome://tracing)",
            path.display()
        );
    }
    if let Some(path) = &args.histogram {
        crate::eval::plots::latency_histograms(path, &spans)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
