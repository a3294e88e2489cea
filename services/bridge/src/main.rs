//! posepipe-bridge: the [`bridge`] as a process (see its docs). One per host: on
//! the camera's host `--side host`, on the workers' host `--side workers`, both given the
//! remote worker ids and the same launch config.

use clap::{Parser, ValueEnum};
mod bridge;

use bridge::{BridgeParams, Side};

#[derive(Clone, Copy, ValueEnum)]
enum SideArg {
    /// The classifier's and refiner's host: forwards jobs out, results in.
    Host,
    /// The remote workers' host: forwards jobs in, results out.
    Workers,
}

#[derive(Parser)]
#[command(about = "posepipe bridge: a run's coarse workers on another host, over Zenoh")]
struct Args {
    /// The launch config (TOML): the run's name and queues.
    #[arg(long)]
    config: std::path::PathBuf,
    #[arg(long, value_enum)]
    side: SideArg,
    /// The remote workers' ids, comma-separated (their job queues `jobs/<id>`); default the
    /// config's `coarse.remote_workers`.
    #[arg(long, value_delimiter = ',')]
    workers: Vec<u32>,
    /// Zenoh endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. `tcp/192.168.1.20:7447` (repeatable).
    #[arg(long)]
    connect: Vec<String>,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    posepipe_pipeline::service::main(&args.config, |cfg| {
        let workers = if args.workers.is_empty() {
            cfg.coarse.remote_workers.clone()
        } else {
            args.workers.clone()
        };
        if workers.is_empty() {
            return Err(posepipe_pipeline::StageError::Bridge(
                "no remote workers: give --workers or the config's coarse.remote_workers".into(),
            ));
        }
        let params = BridgeParams {
            side: match args.side {
                SideArg::Host => Side::Host,
                SideArg::Workers => Side::Workers,
            },
            workers,
            listen: args.listen.clone(),
            connect: args.connect.clone(),
        };
        bridge::run(cfg, &params).map(|_| ())
    })
}
