//! `posepipe launch` and `posepipe profile`: the process pipeline from the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use posepipe_eval::profile;
use posepipe_pipeline::record::Summary;

#[derive(clap::Args)]
pub struct LaunchArgs {
    /// The launch config (TOML; examples in deploy/).
    pub config: PathBuf,
}

pub fn launch(args: LaunchArgs) -> anyhow::Result<ExitCode> {
    let report = posepipe_launch::launch(&args.config)?;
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
}

pub fn profile(args: ProfileArgs) -> anyhow::Result<ExitCode> {
    let traces = profile::read_traces(&args.results)?;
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
    Ok(ExitCode::SUCCESS)
}
