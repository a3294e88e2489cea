//! `posepipe`: the command-line front end. Each subcommand lives in its own module and is thin
//! glue over the libraries in `shared/`. A library with a one-line binary (`src/main.rs`), so
//! the tests reach the modules they check without a test build of the whole front end.

mod args;
mod build_db;
mod classify;
mod demo;
mod enroll;
pub mod eval;
mod info;
mod launch;
mod register;
mod replay;
#[cfg(feature = "rerun")]
pub mod rerun;
mod synth;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "posepipe",
    version,
    about = "Real-time object recognition and 6-DoF pose estimation from RGB-D frames"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe point-cloud files (PCD, PLY): format, encoding, points, fields, bounding box.
    Info(info::Args),
    /// Register object views to a scene: FPFH + RANSAC/FGR, best view, ICP (stages 2 and 3).
    Register(register::Args),
    /// Build the model database (stored views with keypoints and FPFH) from a dataset.
    BuildDb(build_db::Args),
    /// Teach it your object: its database views and classifier crops from an RGB-D recording
    /// alone (no poses, no masks, no CAD model), added to a database and classifier.
    Enroll(enroll::Args),
    /// Remove an object from a database and its classifier.
    Forget(enroll::ForgetArgs),
    /// Stage 1: ImageNet CNN features of every labelled box of a dataset, saved for reuse.
    Features(classify::FeaturesArgs),
    /// Stage 1: train the logistic-regression classifier on CNN features of labelled boxes.
    TrainClassifier(classify::TrainArgs),
    /// Stage 1: classify boxes of an image; prints the top classes and scores per box.
    Classify(classify::ClassifyArgs),
    /// Start the stages as processes over iceoryx2 from one config, supervise, report.
    Launch(launch::LaunchArgs),
    /// Play a recording into a run as a live camera would: posepipe/<run>/camera, at a rate
    /// or at the recording's own timestamps (the run's source has format = "camera").
    Replay(replay::Args),
    /// Per-stage and per-hop latency (p50/p95/p99/max) of a finished run's traces.
    Profile(launch::ProfileArgs),
    /// Generate the seeded synthetic BOP dataset (objects, train views, cluttered test scenes).
    Synth(synth::Args),
    /// The paper's evaluation on a dataset: accuracy, 3-D box PR/AUC, inlier ratio/RMSE, pose
    /// recalls (ADD(-S), MSSD, MSPD), FPS and per-stage times; metrics.json, report, plots.
    Eval(eval::Args),
    /// The README's main command: generate the default data, build the database, run stages 2
    /// and 3 on every annotated test object and report accuracy and time.
    Demo(demo::Args),
    /// Watch a live run in Rerun: its published results with each frame's images, boxes,
    /// scene crops and posed stored views, in a spawned viewer, one at an address, or a file.
    View(args::ViewArgs),
}

/// The `posepipe` program.
pub fn main() -> ExitCode {
    // Output piped into `head` and closed early ends the program quietly, as other Unix
    // tools do, instead of a panic in `println!`.
    // SAFETY: restores the default disposition of one signal before any thread starts.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    posepipe_pipeline::logging::init("warn");
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(args) => info::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Register(args) => register::run(args),
        Command::Synth(args) => synth::run(args),
        Command::BuildDb(args) => build_db::run(args),
        Command::Enroll(args) => enroll::run(args),
        Command::Forget(args) => enroll::forget(args),
        Command::Features(args) => classify::features(args),
        Command::TrainClassifier(args) => classify::train(args),
        Command::Classify(args) => classify::classify(args),
        Command::Launch(args) => launch::launch(args),
        Command::Profile(args) => launch::profile(args),
        Command::Replay(args) => replay::run(args),
        Command::View(args) => view(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

fn view(args: args::ViewArgs) -> anyhow::Result<ExitCode> {
    #[cfg(feature = "rerun")]
    return rerun::view(args);
    #[cfg(not(feature = "rerun"))]
    {
        let _ = args;
        anyhow::bail!("{}", args::NO_RERUN)
    }
}

/// The error and its causes on one line, leaving out causes whose text the message before
/// already includes (library errors name their file and quote their source).
fn one_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}
