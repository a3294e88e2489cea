//! posepipe-bridge: the [`bridge`] as a process (see its docs). One per host: on
//! the camera's host `--side host`, on the workers' host `--side workers`, both given the
//! remote worker ids and the same launch config.

use std::path::PathBuf;

use clap::{Parser, ValueEnum};
use posepipe_bridge::bridge::{self, BridgeParams, Side};
use posepipe_bridge::session::{LinkParams, Tls};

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
    /// Zenoh endpoints to listen on, e.g. `tls/0.0.0.0:7447` (repeatable). Default: the
    /// `--zenoh-config` file's, else `tcp/127.0.0.1:7447` when connecting nowhere, else none.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. `tls/192.168.1.20:7447` (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh's own config file (JSON5: access control, user/password authentication, ...),
    /// read first; the other flags override it.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// The CA certificate (PEM) that signed the peers' certificates: with --tls-cert, mutual
    /// TLS (each side takes only peers the CA signed).
    #[arg(long, value_name = "FILE")]
    tls_ca: Option<PathBuf>,
    /// This bridge's certificate (PEM), for listening and connecting.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// This bridge's private key (PEM: PKCS#8, RSA or EC).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Allow plain TCP/UDP on non-loopback addresses (no encryption, no authentication:
    /// anyone who reaches the port can read and inject jobs and poses). Logged as a warning.
    #[arg(long)]
    insecure: bool,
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
            link: LinkParams {
                listen: args.listen.clone(),
                connect: args.connect.clone(),
                zenoh_config: args.zenoh_config.clone(),
                tls: Tls {
                    ca: args.tls_ca.clone(),
                    cert: args.tls_cert.clone(),
                    key: args.tls_key.clone(),
                },
                insecure: args.insecure,
            },
        };
        bridge::run(cfg, &params).map(|_| ())
    })
}
