//! posepipe-classifier: `posepipe_pipeline::classifier` as a process (see its docs).

use clap::Parser;

#[derive(Parser)]
#[command(about = "posepipe classifier process; normally started by `posepipe launch`")]
struct Args {
    /// The launch config (TOML).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> std::process::ExitCode {
    posepipe_pipeline::service::main(&Args::parse().config, posepipe_pipeline::classifier::run)
}
