//! posepipe-sink: thin glue over `posepipe_pipeline::sink` (see its docs).

use clap::Parser;

#[derive(Parser)]
#[command(about = "posepipe sink process; normally started by `posepipe launch`")]
struct Args {
    /// The launch config (TOML).
    #[arg(long)]
    config: std::path::PathBuf,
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
    posepipe_pipeline::sink::run(&cfg)?;
    Ok(())
}
