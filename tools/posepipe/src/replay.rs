//! `posepipe replay`: a recording played into a run as a camera would, on
//! `posepipe/<run>/camera` ([`posepipe_ipc::camera`]), at a set rate or at the recording's own
//! timestamps. It never waits for the run: a frame the run has not taken when the next is
//! published is replaced, as with a live camera.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use std::process::ExitCode;

use posepipe_config::SourceFormat;
use posepipe_ipc::camera::{CameraFrame, CaptureClock, ColorFormat};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::{topics, Node};

use crate::args::{camera_arg, detect, Format};
use posepipe_config::Config;
use posepipe_datasets::recording::tum_times;
use posepipe_pipeline::frame_source::{read_frame, Replay};

#[derive(clap::Args)]
pub struct Args {
    /// The recording: a TUM RGB-D folder (rgb.txt, depth.txt), a folder of rgb/ and depth/
    /// PNGs paired by name, or a BOP dataset.
    pub recording: PathBuf,
    /// The run to feed (its `run` name; its source has `format = "camera"`).
    #[arg(long)]
    pub run: String,
    /// What the recording is (default: found from its files).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// The BOP split to play.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// A TUM or rgb/depth recording's camera: `fx,fy,cx,cy,depth_scale_m` (pixels, metres per
    /// depth unit). A BOP dataset carries its own.
    #[arg(long, value_delimiter = ',')]
    pub camera: Option<Vec<f32>>,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0, conflicts_with = "realtime")]
    pub rate: f64,
    /// At the recording's own timestamps (TUM only).
    #[arg(long)]
    pub realtime: bool,
    /// Plays the recording this many times.
    #[arg(long, default_value_t = 1)]
    pub loops: u32,
    /// Publishes the colour as BGR8 (as many drivers do) instead of RGB8.
    #[arg(long)]
    pub bgr: bool,
    /// Waits up to this many seconds for the run to read the camera service before the first
    /// frame (0: start at once, as a camera does).
    #[arg(long, default_value_t = 0.0)]
    pub wait_for_run_s: f64,
}

/// The config whose source is the recording (so the frame-source's readers play it).
fn source_config(args: &Args, format: Format) -> anyhow::Result<Config> {
    let mut cfg = Config::default();
    cfg.source.dataset = args.recording.clone();
    cfg.source.split = args.split.clone();
    cfg.source.format = match format {
        Format::Tum => SourceFormat::Tum,
        Format::RgbdFolder => SourceFormat::RgbdFolder,
        Format::Bop => SourceFormat::Bop,
    };
    cfg.source.camera = camera_arg(format, args.camera.as_deref())?;
    cfg.source.loops = args.loops;
    cfg.check()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.recording.display()))?;
    Ok(cfg)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let format = match args.format {
        Some(f) => f,
        None => detect(&args.recording)?,
    };
    if args.realtime && !matches!(format, Format::Tum) {
        bail!("--realtime needs the recording's timestamps: only a TUM recording has them (use --rate)");
    }
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 1000.0) {
        bail!(
            "--rate must be in (0, 1000] frames per second, got {}",
            args.rate
        );
    }
    let cfg = source_config(&args, format)?;
    let replay = Replay::open(&cfg)?;
    let frames = replay.frames();
    if frames.is_empty() {
        bail!("{}: no frames to play", args.recording.display());
    }
    // The time of each frame from the first, seconds.
    let times: Vec<f64> = if args.realtime {
        let t = tum_times(&args.recording)?;
        t.iter().map(|t1| t1 - t[0]).collect()
    } else {
        (0..frames.len()).map(|i| i as f64 / args.rate).collect()
    };
    let node = Node::new(&args.run, "replay")?;
    let out = node.output(&topics::camera(cfg.queues.camera))?;
    if args.wait_for_run_s > 0.0 {
        let deadline = Instant::now() + Duration::from_secs_f64(args.wait_for_run_s);
        while out.readers() == 0 {
            if Instant::now() > deadline || !node.tick(Duration::from_millis(10)) {
                bail!(
                    "run `{}` did not read posepipe/{}/camera within {} s (is it up, with source.format = \"camera\"?)",
                    args.run,
                    args.run,
                    args.wait_for_run_s
                );
            }
        }
    }
    let mut payload = Vec::new();
    let (mut published, mut unreadable) = (0u64, 0u64);
    let loop_len = times.last().copied().unwrap_or(0.0) + 1.0 / args.rate;
    let start = Instant::now();
    'play: for pass in 0..args.loops.max(1) {
        for (i, frame) in frames.iter().enumerate() {
            let due = start + Duration::from_secs_f64(pass as f64 * loop_len + times[i]);
            while Instant::now() < due {
                if !node.tick(due.saturating_duration_since(Instant::now())) {
                    break 'play; // Ctrl-C
                }
            }
            let Ok(h) = read_frame(published, *frame, &mut payload) else {
                unreadable += 1; // read_frame warned, naming it
                continue;
            };
            let header = CameraFrame {
                seq: published,
                capture_ns: now_ns(),
                clock: CaptureClock::Monotonic as u32,
                width: h.width,
                height: h.height,
                color_format: if args.bgr {
                    ColorFormat::Bgr8
                } else {
                    ColorFormat::Rgb8
                } as u32,
                intrinsics: h.intrinsics,
                depth_scale_m: h.depth_scale_m,
                depth_aligned: 1,
                ..Default::default()
            };
            if args.bgr {
                let colour = h.width as usize * h.height as usize * 3;
                for px in payload[..colour].chunks_exact_mut(3) {
                    px.swap(0, 2);
                }
            }
            out.send(header, &payload)
                .with_context(|| format!("publishing frame {published}"))?;
            published += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "replay: {published} frames published on posepipe/{}/camera in {secs:.1} s ({:.1}/s), {unreadable} unreadable",
        args.run,
        published as f64 / secs.max(1e-9)
    );
    // Stay up a moment: a sample lives in the publisher's memory until read.
    node.tick(Duration::from_millis(500));
    Ok(ExitCode::SUCCESS)
}
