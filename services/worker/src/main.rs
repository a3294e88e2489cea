//! posepipe-worker: thin glue over `posepipe_pipeline::worker` (see its docs). Run as many
//! as the config says; each has its own id and job queue.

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

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let cfg = posepipe_pipeline::Config::load(&args.config)?;
    posepipe_pipeline::worker::run(&cfg, args.id)?;
    Ok(())
}
