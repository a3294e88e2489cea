//! posepipe-worker: `posepipe_pipeline::worker` as a process (see its docs). Run as many as
//! the config says; each has its own id and job queue.

use clap::Parser;

#[derive(Parser)]
#[command(about = "posepipe coarse-registration worker; normally started by `posepipe launch`")]
struct Args {
    /// The launch config (TOML).
    #[arg(long)]
    config: std::path::PathBuf,
    /// This worker's id (its job queue is `jobs/<id>`).
    #[arg(long)]
    id: u32,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    posepipe_pipeline::service::main(&args.config, |cfg| {
        posepipe_pipeline::worker::run(cfg, args.id)
    })
}
