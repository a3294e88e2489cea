//! `posepipe eval`: the paper's evaluation protocol on a dataset, in one process (default),
//! through the process pipeline (`--processes`: `posepipe launch` and its sink), or on the
//! results of an earlier run (`--results`). Writes `config.toml` (every stage key the run used),
//! `metrics.json`, `objects.jsonl` (one row per evaluated object), `report.md`, PNG plots and, with `--overlays N`, N frames with the
//! poses drawn. On UW RGB-D Scenes (`--format uw-scenes`) only stage 1 can be scored: there
//! are no ground-truth poses.

pub mod overlay;
pub mod plots;
pub mod report;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use posepipe_cloud::rgbd;
use posepipe_config::record::{read_results, ObjectRecord, Summary};
use posepipe_config::BoxSource;
use posepipe_config::Config;
use posepipe_datasets::bop::Dataset;
use posepipe_datasets::crops::{self, Format, Selection};
use posepipe_eval::classification::{Accuracy, Classified};
use posepipe_eval::detection::{match_proposals, owners, DetectionScores};
use posepipe_eval::evaluate::{evaluate, Evaluation, Metrics, Options, RunInfo};
use posepipe_eval::stats::Stats;
use posepipe_modeldb::PreparedViews;
use posepipe_pipeline::inprocess;
use posepipe_registration::pipeline::CoarseMethod;
use posepipe_vision::{Classifier, PixelBox};

use crate::args::{IcpArg, RerunArgs};

/// Where the boxes come from.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Boxes {
    /// The dataset's annotated visible boxes (the paper's protocol).
    Gt,
    /// Proposals from the depth image (posepipe-detect), matched to the annotated boxes for
    /// scoring; an object no proposal matches is a miss.
    Detected,
}

/// Which rules the stages follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Protocol {
    /// posepipe's defaults (or --config's), its additions on.
    Posepipe,
    /// The paper's budgets and rules on one thread ([`Config::paper_protocol`]).
    Paper,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Posepipe => "posepipe",
            Protocol::Paper => "paper",
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalFormat {
    /// BOP layout with ground-truth poses: every stage and every metric.
    Bop,
    /// UW RGB-D Scenes v1 (frames + .mat boxes): stage 1 only.
    UwScenes,
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    pub dataset: PathBuf,
    /// Dataset layout; detected from the folder when left out.
    #[arg(long, value_enum)]
    pub format: Option<EvalFormat>,
    #[arg(long, default_value = "test")]
    pub split: String,
    /// UW RGB-D Scenes frames A-B (1-based, inclusive).
    #[arg(long)]
    pub frames: Option<String>,
    /// Model database (`posepipe build-db`); needed for BOP data.
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Stage-1 classifier (`posepipe train-classifier`); without it the ground-truth instance
    /// is used (the paper's oracle).
    #[arg(long)]
    pub classifier: Option<PathBuf>,
    /// A launch config whose stage sections the run takes ([detector], [classifier]'s
    /// threads and min_score, [prepare], [coarse], [refine], [track], target); its [source],
    /// [sink] and run name are the evaluation's own, stage 1's model is --classifier's, its
    /// database --db's where given. The flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// posepipe (its defaults, or --config's) or paper: the paper's budgets and rules (RANSAC
    /// 4M hypotheses / 500 validations, FGR 100 iterations without restarts, the view with
    /// the most inliers >= 3, one ICP start, point-to-plane ICP at 1 cm, no verification, no
    /// turn search, no colour weighting), on one thread in one process. It overrides the
    /// config's keys it names; flags override it.
    #[arg(long, value_enum, default_value = "posepipe")]
    pub protocol: Protocol,
    /// In one process: threads for stages 2 and 3 (0: every core; the paper's protocol: 1).
    #[arg(long)]
    pub stage_threads: Option<usize>,
    /// Coarse method: ransac or fgr [default: the config's, ransac].
    #[arg(long)]
    pub method: Option<CoarseMethod>,
    /// Refinement: point-to-plane, point-to-point, colored (point-to-plane, then coloured ICP
    /// kept where it lands more of the view on the scene with its colour) or none
    /// [default: the config's, point-to-plane].
    #[arg(long)]
    pub icp: Option<IcpArg>,
    /// After ICP, turns about the model's principal axes every this many degrees are checked;
    /// one wins where it lands more of the view on the scene with its colour (0: off)
    /// [default: refine.turns.step_deg, 30].
    #[arg(long)]
    pub turn_step_deg: Option<f64>,
    /// Stage 1's top probability under which its two runners-up are registered too and the
    /// instance whose registration explains the box best is kept (0: never)
    /// [default: coarse.verify_below, 0.9].
    #[arg(long)]
    pub verify_below: Option<f32>,
    /// Cadence: an object is registered at most every N frames (skipped ones are misses)
    /// [default: coarse.every_n_frames, 1].
    #[arg(long)]
    pub every_n_frames: Option<u64>,
    #[arg(long, value_enum, default_value = "gt")]
    pub boxes: Boxes,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames to draw with their poses (overlays/*.png).
    #[arg(long, default_value_t = 0)]
    pub overlays: usize,
    /// Run through the process pipeline (posepipe launch, the sink's results) instead of in
    /// this process.
    #[arg(long)]
    pub processes: bool,
    /// Coarse workers with --processes [default: coarse.workers, 2].
    #[arg(long)]
    pub workers: Option<u32>,
    /// Score this results.jsonl of an earlier run instead of running the stages.
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// RANSAC's and FGR's seed [default: coarse.seed, 0].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Objects less visible than this are left out.
    #[arg(long, default_value_t = 0.5)]
    pub min_visib: f32,
    /// With --boxes detected: register every pixel of a proposal's box instead of the points
    /// under its mask (to compare the two).
    #[arg(long)]
    pub box_pixels: bool,
    /// Stage-1 probability under which an object is `unknown` (not registered)
    /// [default: classifier.min_score, 0].
    #[arg(long)]
    pub min_score: Option<f32>,
    /// Stage-1 threads (0: all cores) [default: classifier.threads, 1].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Stop after this many frames (0: all).
    #[arg(long, default_value_t = 0)]
    pub max_frames: usize,
    /// Follow each object by ICP from its last pose; coarse registration only for a new
    /// object, on loss, and every --check-every-n-frames (for sequences; also with
    /// --processes).
    #[arg(long)]
    pub track: bool,
    /// With --track: frames between coarse checks of a tracked object
    /// [default: track.check_every_n_frames, 15].
    #[arg(long)]
    pub check_every_n_frames: Option<u64>,
    /// With --track or --target: at most this many boxes through stage 1 a frame (0: no
    /// limit); the others are `unclassified` until a later frame. Default: 1 with --track
    /// --target, else 0 (`[track] reclassify_every_n_frames = 0` in a --config file runs
    /// stage 1 on every box of every frame).
    #[arg(long)]
    pub classify_per_frame: Option<usize>,
    /// With --processes: the source's frame rate (default: as fast as taken). With --track and
    /// no rate, the classifier plans each frame once the tracks' answers for the frames before
    /// are in (one process's decisions); with a rate it runs as live and never waits (a pose
    /// heard late starts a later frame; a new track's next sightings may be `awaiting_track`).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Target mode: only this instance (name or model id) goes through stages 2 and 3; the
    /// others are classified only. metrics.json adds the target's own recall.
    #[arg(long)]
    pub target: Option<String>,
    #[command(flatten)]
    pub rerun: RerunArgs,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let format = match args.format {
        Some(f) => f,
        None => match Format::detect(&args.dataset) {
            Format::UwScenes => EvalFormat::UwScenes,
            Format::Bop => EvalFormat::Bop,
            Format::UwObject => bail!(
                "{}: a UW RGB-D Object folder has single-object crops, not scenes; evaluate on BOP or UW RGB-D Scenes data",
                args.dataset.display()
            ),
        },
    };
    let (m, objects) = match format {
        EvalFormat::Bop => {
            let ev = bop(&args)?;
            let any = !ev.objects.is_empty();
            (ev.metrics, any)
        }
        EvalFormat::UwScenes => uw_scenes(&args)?,
    };
    print!("{}", report::console(&m));
    println!("wrote {}", args.out.display());
    Ok(if m.objects > 0 && objects {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The pipeline config an evaluation runs: `--config`'s stage sections (or the defaults), the
/// protocol's keys, then the flags; every frame once, objects registered at the cadence asked
/// for.
pub fn config(args: &Args) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    let file_db = args.config.is_some().then(|| cfg.coarse.db.clone());
    let defaults = Config::default();
    // The evaluation's own: its run name, source, sink and stage 1's model.
    cfg.run = format!("eval-{}", std::process::id());
    cfg.source = defaults.source.clone();
    cfg.sink = defaults.sink.clone();
    if args.protocol == Protocol::Paper {
        if args.processes {
            bail!("--protocol paper runs in one process on one thread, as the paper measured (\"we do not use any concurrent processing\"); leave out --processes");
        }
        cfg.paper_protocol();
    }
    cfg.source.dataset = args.dataset.clone();
    cfg.source.split = args.split.clone();
    // A tracked sequence through the processes plays at its camera's rate: frames sent faster
    // than poses come back would find every new track still awaiting its first pose.
    let tracked = args.track || cfg.track.enabled;
    cfg.source.fps = args
        .fps
        .unwrap_or(if tracked && args.processes { 30.0 } else { 0.0 });
    cfg.source.loops = 1;
    cfg.source.max_frames = args.max_frames;
    cfg.classifier.enabled = args.classifier.is_some();
    if let Some(c) = &args.classifier {
        cfg.classifier.model = c.clone();
    }
    if let Some(t) = args.threads {
        cfg.classifier.threads = t;
    }
    if let Some(m) = args.min_score {
        cfg.classifier.min_score = m;
    }
    if args.boxes == Boxes::Detected {
        if args.classifier.is_none() {
            bail!("--boxes detected needs --classifier: a proposal has no annotated instance");
        }
        cfg.detector.kind = BoxSource::Depth;
        cfg.detector.mask = !args.box_pixels;
    }
    cfg.coarse.db = args.db.clone().or(file_db).context(
        "--db is needed for BOP data (build one with `posepipe build-db`), or a --config naming coarse.db",
    )?;
    if let Some(w) = args.workers {
        cfg.coarse.workers = w;
    }
    if let Some(m) = args.method {
        cfg.coarse.method = m;
    }
    if let Some(s) = args.seed {
        cfg.coarse.seed = s;
    }
    if let Some(n) = args.every_n_frames {
        if n == 0 {
            bail!("--every-n-frames must be at least 1");
        }
        cfg.coarse.every_n_frames = n;
    }
    cfg.coarse.every_ms = 0;
    if let Some(IcpArg(icp)) = args.icp {
        cfg.refine.enabled = icp.is_some();
        if let Some(m) = icp {
            cfg.refine.icp.method = m;
        }
    }
    if let Some(step) = args.turn_step_deg {
        cfg.refine.turns.step_deg = step;
    }
    if let Some(v) = args.verify_below {
        cfg.coarse.verify_below = v;
    }
    // Overrides only: a --config file's [track] stands where its flag is left out.
    if args.track {
        cfg.track.enabled = true;
    }
    if let Some(n) = args.check_every_n_frames {
        cfg.track.check_every_n_frames = n.max(1);
    }
    if args.classify_per_frame.is_some() {
        cfg.track.classify_per_frame = args.classify_per_frame;
    }
    // Evaluating a recording through the processes: every frame starts from the answers of
    // the frames before, as in one process; paced (--fps), it runs as live and never waits.
    cfg.track.wait_for_poses = args.fps.is_none();
    if cfg.track.enabled && args.processes && !cfg.refine.enabled {
        bail!("--track with --processes needs ICP (the refiner follows the tracks): leave out --icp none");
    }
    cfg.target = args.target.clone();
    posepipe_stages::plan::resolve_target(&cfg)?;
    cfg.sink.out = args.out.join("pipeline");
    // The flags land in config keys, whose ranges are checked as a config file's are.
    cfg.check()
        .map_err(|e| anyhow::anyhow!("{e} (from the command line's flags)"))?;
    let missing = cfg.missing_inputs();
    if !missing.is_empty() {
        bail!("{}", missing.join("; "));
    }
    Ok(cfg)
}

/// Frames and seconds of a sink's run (zero when its summary is missing or unreadable).
fn summary_run(path: &Path) -> (usize, f64) {
    Summary::read(path).map_or((0, 0.0), |s| (s.frames_received as usize, s.elapsed_s))
}

fn write_json(path: &Path, v: &impl serde::Serialize) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

fn write_lines<T: serde::Serialize>(path: &Path, rows: &[T]) -> anyhow::Result<()> {
    let mut text = String::new();
    for r in rows {
        text += &serde_json::to_string(r)?;
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// What hears an evaluation's scored records (the demo's one recording of its evaluations).
pub type Recorder<'a> = &'a mut dyn FnMut(
    &Config,
    &[ObjectRecord],
    &[posepipe_eval::evaluate::ObjectEval],
) -> anyhow::Result<()>;

/// A BOP evaluation with every file written.
pub fn bop(args: &Args) -> anyhow::Result<Evaluation> {
    bop_recorded(args, None)
}

/// [`bop`], `record` hearing the scored records.
pub fn bop_recorded(args: &Args, record: Option<Recorder>) -> anyhow::Result<Evaluation> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let cfg = config(args)?;
    args.rerun.check()?;
    // Opened before the run, so a viewer that is not there is said at once.
    #[cfg(feature = "rerun")]
    let mut viewer = crate::rerun::target(&args.rerun)
        .map(|t| posepipe_viewer::Viewer::open("posepipe-eval", &t).map(|v| (v, t)))
        .transpose()?;
    if args.stage_threads.is_some() && (args.processes || args.results.is_some()) {
        bail!("--stage-threads sets the threads of a run in this process; leave it out with --processes or --results");
    }
    // The paper's protocol runs on one thread, as the paper measured.
    let threads = match (args.protocol, args.stage_threads) {
        (Protocol::Paper, Some(n)) if n != 1 => {
            bail!("--protocol paper runs on one thread; leave out --stage-threads {n}")
        }
        (Protocol::Paper, _) => 1,
        (Protocol::Posepipe, Some(n)) if n > 0 => n,
        _ => rayon::current_num_threads(),
    };
    // What ran, every key (the protocol's budgets included), for the record.
    let path = args.out.join("config.toml");
    std::fs::write(&path, toml::to_string(&cfg)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let info = |mode: &str, frames: usize, wall_s: f64| RunInfo {
        mode: mode.into(),
        method: cfg.coarse.method.name().into(),
        protocol: args.protocol.name().into(),
        threads: if args.processes || args.results.is_some() {
            0
        } else {
            threads
        },
        icp: cfg.refine.enabled,
        icp_method: cfg.refine.icp.method.name().into(),
        boxes: match args.boxes {
            Boxes::Gt => "gt",
            Boxes::Detected => "detected",
        }
        .into(),
        classifier: cfg.classifier.enabled,
        frames,
        wall_s,
        tracked: cfg.track.enabled,
        target: posepipe_stages::plan::resolve_target(&cfg).ok().flatten(),
    };
    let (records, run) = if let Some(path) = &args.results {
        let records = read_results(path)?;
        let (frames, wall_s) = summary_run(&path.with_file_name("summary.json"));
        (records, info("results", frames, wall_s))
    } else if args.processes {
        let path = args.out.join("pipeline.toml");
        std::fs::write(&path, toml::to_string(&cfg)?)
            .with_context(|| format!("writing {}", path.display()))?;
        let report = posepipe_launch::launch(&path)?;
        if report.interrupted {
            bail!(
                "the pipeline was interrupted; partial results in {}",
                report.sink_out.display()
            );
        }
        let records = read_results(&report.sink_out.join("results.jsonl"))?;
        let (frames, wall_s) = summary_run(&report.sink_out.join("summary.json"));
        (records, info("processes", frames, wall_s))
    } else {
        let mut done = 0usize;
        let t = Instant::now();
        let run = || {
            inprocess::run(&cfg, |frame| {
                done += 1;
                if done.is_multiple_of(10) {
                    eprintln!(
                        "eval: {done} frames ({:.1}/s), last had {} objects",
                        done as f64 / t.elapsed().as_secs_f64(),
                        frame.len()
                    );
                }
            })
        };
        // Stages 2 and 3 on a pool of `threads` (the frame reader aside).
        let r = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .context("the stages' thread pool")?
            .install(run)?;
        write_lines(&args.out.join("results.jsonl"), &r.records)?;
        let run = info("in-process", r.frames, r.wall_s);
        (r.records, run)
    };
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let opts = Options {
        min_visib_fract: args.min_visib,
        ..Default::default()
    };
    let (records, detection) = match args.boxes {
        Boxes::Gt => (records, None),
        Boxes::Detected => {
            let (r, d) = match_proposals(
                &records,
                &args.dataset,
                &args.split,
                run.frames,
                args.min_visib,
            )?;
            (r, Some(d))
        }
    };
    let ev = evaluate(
        &records,
        &args.dataset,
        &args.split,
        Some(&views),
        run,
        &opts,
    )?;
    let Evaluation {
        mut metrics,
        objects,
    } = ev;
    if let Some(d) = detection {
        metrics.detection_precision = Some(d.precision);
        metrics.detection_recall = Some(d.recall);
        metrics.detection_f1 = Some(d.f1);
        metrics.notes.push(format!(
            "detected boxes: {} of {} annotated objects matched by {} proposals (IoU >= 0.5, one to one, greedy by score); undetected objects are misses",
            d.matched, d.truth, d.proposals
        ));
    }
    write_lines(&args.out.join("objects.jsonl"), &objects)?;
    #[cfg(feature = "rerun")]
    if let Some((mut viewer, target)) = viewer.take() {
        let frames = crate::rerun::eval_recording(&mut viewer, &cfg, &records, &objects)?;
        viewer.finish()?;
        println!("rerun: {frames} frames written to {target}");
    }
    if let Some(record) = record {
        record(&cfg, &records, &objects)?;
    }
    let mut plots = Vec::new();
    // A tracked run has no curve (its note says why).
    if !metrics.pr_curve.is_empty() {
        let curve = vec![(metrics.run.method.clone(), metrics.pr_curve.clone())];
        match plots::pr_curves(
            &args.out.join("pr_curve.png"),
            "Precision-recall over the minimum inlier count",
            &curve,
        ) {
            Ok(()) => plots.push("pr_curve.png".to_string()),
            Err(e) => metrics.notes.push(format!("no PR plot: {e:#}")),
        }
    }
    stage_plot(args, &mut metrics, &mut plots);
    error_plot(args, &objects, &mut metrics, &mut plots);
    let overlays = draw_overlays(args, &records, &objects, &mut metrics)?;
    write_json(&args.out.join("metrics.json"), &metrics)?;
    std::fs::write(
        args.out.join("report.md"),
        report::markdown(&metrics, &plots, &overlays),
    )?;
    Ok(Evaluation { metrics, objects })
}

fn stage_plot(args: &Args, metrics: &mut Metrics, plots: &mut Vec<String>) {
    // Pipeline order; end-to-end latency (queueing included) is in the report, not here.
    let stages: Vec<(String, Stats)> = ["classify", "prepare", "coarse", "icp", "object"]
        .iter()
        .filter_map(|k| metrics.stage_ms.get(*k).map(|v| (k.to_string(), *v)))
        .collect();
    match plots::stage_bars(&args.out.join("stage_ms.png"), "Time per stage", &stages) {
        Ok(()) => plots.push("stage_ms.png".to_string()),
        Err(e) => metrics.notes.push(format!("no stage plot: {e:#}")),
    }
}

/// Each annotated object's MSSD over its diameter, frame after frame (`pose_error.png`): where
/// tracking holds, drifts, loses and recovers. Frames are numbered in run order.
fn error_plot(
    args: &Args,
    objects: &[posepipe_eval::evaluate::ObjectEval],
    metrics: &mut Metrics,
    plots: &mut Vec<String>,
) {
    let mut frame_of = BTreeMap::new();
    for o in objects {
        let n = frame_of.len();
        frame_of.entry((o.scene_id, o.im_id)).or_insert(n);
    }
    let mut series: BTreeMap<(u32, u32), Vec<(f64, f64)>> = BTreeMap::new();
    for o in objects {
        let points = series.entry((o.scene_id, o.gt_obj_id)).or_default();
        if let (Some(m), true) = (o.mssd_m, o.diameter_m > 0.0) {
            points.push((frame_of[&(o.scene_id, o.im_id)] as f64, m / o.diameter_m));
        }
    }
    let names = &metrics.instance_names;
    let series: Vec<(String, Vec<(f64, f64)>)> = series
        .into_iter()
        .map(|((scene, obj), p)| {
            let name = names
                .get(&obj.to_string())
                .cloned()
                .unwrap_or(obj.to_string());
            (format!("scene {scene} {name}"), p)
        })
        .collect();
    match plots::error_over_frames(
        &args.out.join("pose_error.png"),
        "Pose error per object over the frames",
        "MSSD / diameter (0.1: dashed)",
        0.1,
        &series,
    ) {
        Ok(()) => plots.push("pose_error.png".to_string()),
        Err(e) => metrics.notes.push(format!("no pose-error plot: {e:#}")),
    }
}

/// The first `--overlays` frames with evaluated objects, drawn.
fn draw_overlays(
    args: &Args,
    records: &[ObjectRecord],
    objects: &[posepipe_eval::evaluate::ObjectEval],
    metrics: &mut Metrics,
) -> anyhow::Result<Vec<String>> {
    if args.overlays == 0 {
        return Ok(Vec::new());
    }
    let ds = Dataset::open(&args.dataset)?;
    let info = ds.models_info()?;
    let mut frames: Vec<(u32, u32)> = objects.iter().map(|o| (o.scene_id, o.im_id)).collect();
    frames.dedup();
    let dir = args.out.join("overlays");
    std::fs::create_dir_all(&dir)?;
    let mut models = BTreeMap::new();
    let mut written = Vec::new();
    for (sid, im) in frames.into_iter().take(args.overlays) {
        let scene = ds.scene(&args.split, sid)?;
        let Some(frame) = scene.frames.get(&im) else {
            continue;
        };
        let rgb = rgbd::load_color(scene.rgb_path(im))?;
        let mut drawn = Vec::new();
        for o in objects
            .iter()
            .filter(|o| (o.scene_id, o.im_id) == (sid, im))
        {
            let truth = info.get(&o.gt_obj_id).map(|i| {
                (
                    nalgebra::Matrix4::from_row_slice(&o.gt_camera_from_model),
                    i.min_m,
                    i.size_m,
                )
            });
            let estimate = match (&o.camera_from_model, info.get(&o.predicted)) {
                (Some(m), Some(i)) => {
                    if !models.contains_key(&o.predicted) {
                        let mesh = ds.load_model(o.predicted)?;
                        let pts = &mesh.vertices.points;
                        let step = (pts.len() / 1500).max(1);
                        models.insert(
                            o.predicted,
                            pts.iter().step_by(step).copied().collect::<Vec<_>>(),
                        );
                    }
                    Some((
                        (nalgebra::Matrix4::from_row_slice(m), i.min_m, i.size_m),
                        models[&o.predicted].clone(),
                    ))
                }
                _ => None,
            };
            drawn.push(overlay::Drawn {
                truth,
                estimate,
                good: o.add_ok,
                label: format!("{} -> {}", o.gt_obj_id, o.predicted),
            });
        }
        let name = format!("overlays/scene{sid:06}_im{im:06}.png");
        overlay::write(&args.out.join(&name), &rgb, &frame.intrinsics, &drawn)?;
        written.push(name);
    }
    if written.is_empty() && !records.is_empty() {
        metrics.notes.push("no frame to draw".into());
    }
    Ok(written)
}

/// UW RGB-D Scenes: stage 1 on every labelled box of the selected frames.
/// The flags of `eval` that UW RGB-D Scenes data cannot use (no poses, no depth proposals
/// scored against its boxes yet), given with other than their default values.
fn unsupported_on_uw_scenes(args: &Args) -> Vec<&'static str> {
    [
        ("--db", args.db.is_some()),
        ("--processes", args.processes),
        ("--results", args.results.is_some()),
        ("--track", args.track),
        ("--target", args.target.is_some()),
        ("--fps", args.fps.is_some()),
        ("--overlays", args.overlays > 0),
        ("--rerun", args.rerun.rerun.is_some()),
        ("--rerun-connect", args.rerun.rerun_connect.is_some()),
        ("--every-n-frames", args.every_n_frames.is_some()),
        ("--box-pixels", args.box_pixels),
        ("--min-score", args.min_score.is_some()),
        ("--max-frames", args.max_frames != 0),
        ("--classify-per-frame", args.classify_per_frame.is_some()),
        ("--turn-step-deg", args.turn_step_deg.is_some()),
        ("--verify-below", args.verify_below.is_some()),
        ("--seed", args.seed.is_some()),
        ("--method", args.method.is_some()),
        ("--icp", args.icp.is_some()),
        ("--workers", args.workers.is_some()),
        (
            "--check-every-n-frames",
            args.check_every_n_frames.is_some(),
        ),
        ("--config", args.config.is_some()),
        ("--stage-threads", args.stage_threads.is_some()),
    ]
    .into_iter()
    .filter(|&(_, given)| given)
    .map(|(flag, _)| flag)
    .collect()
}

/// Depth proposals of a UW RGB-D Scenes frame (`<frame>_depth.png` beside its colour image).
fn detected_boxes(rgb: &Path) -> anyhow::Result<Vec<[i32; 4]>> {
    let stem = rgb.file_stem().unwrap_or_default().to_string_lossy();
    let path = rgb.with_file_name(format!("{stem}_depth.png"));
    let depth = rgbd::load_depth_png(&path)?;
    let frame = posepipe_detect::DepthFrame::of(&depth, 0.001, rgbd::Intrinsics::UW_KINECT);
    let det = posepipe_detect::propose(&frame, &Default::default());
    Ok(det.proposals.iter().map(|p| p.bbox).collect())
}

fn uw_scenes(args: &Args) -> anyhow::Result<(Metrics, bool)> {
    let unsupported = unsupported_on_uw_scenes(args);
    if !unsupported.is_empty() {
        bail!(
            "{}: UW RGB-D Scenes data has no poses, so eval scores stage 1 (and with --boxes detected the detection) only; {} not supported there",
            args.dataset.display(),
            unsupported.join(", ")
        );
    }
    let model = args.classifier.as_ref().context(
        "--classifier is needed for UW RGB-D Scenes (there are no poses: stage 1 is all it can score)",
    )?;
    let frames = args
        .frames
        .as_deref()
        .map(crops::parse_frames)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--frames: {e}"))?;
    let listing = crops::list(
        &args.dataset,
        Format::UwScenes,
        &Selection {
            split: args.split.clone(),
            frames,
        },
    )?;
    if let Some(first) = listing.missing.first() {
        eprintln!(
            "{} labelled frames have no image on disk (skipped), e.g. {}",
            listing.missing.len(),
            first.display()
        );
    }
    let mut clf = Classifier::load(model, args.threads.unwrap_or(1))?;
    let detect = args.boxes == Boxes::Detected;
    let started = Instant::now();
    let (mut items, mut rows, mut per_box_ms) = (Vec::new(), Vec::new(), Vec::new());
    let (mut matched, mut proposals, mut truths) = (0, 0, 0);
    for img in &listing.images {
        let rgb = rgbd::load_color(&img.rgb)?;
        let boxes: Vec<[i32; 4]> = if detect {
            detected_boxes(&img.rgb)?
        } else {
            img.boxes
                .iter()
                .map(|b| {
                    b.xywh
                        .unwrap_or([0, 0, rgb.width as i32, rgb.height as i32])
                })
                .collect()
        };
        let pixel_boxes: Vec<PixelBox> = boxes
            .iter()
            .map(|&[x, y, w, h]| PixelBox::new(x as i64, y as i64, w as i64, h as i64))
            .collect();
        let t = Instant::now();
        let preds: Vec<(Option<String>, f64, Option<String>)> = clf
            .classify(&rgb, &pixel_boxes)?
            .into_iter()
            .map(|p| match p {
                Ok(p) => {
                    let (c, s) = p.best();
                    (Some(clf.label(c).to_string()), s, None)
                }
                Err(e) => (None, 0.0, Some(e.to_string())),
            })
            .collect();
        if !boxes.is_empty() {
            per_box_ms.push(t.elapsed().as_secs_f64() * 1e3 / boxes.len() as f64);
        }
        // Which box answers for each annotated one: itself, or the proposal matched to it
        // (proposals by stage-1 score, best first).
        let answer: Vec<Option<usize>> = if detect {
            let mut order: Vec<usize> = (0..boxes.len()).collect();
            order.sort_by(|&a, &b| preds[b].1.total_cmp(&preds[a].1).then(a.cmp(&b)));
            let sorted: Vec<[i32; 4]> = order.iter().map(|&i| boxes[i]).collect();
            let truth: Vec<[i32; 4]> = img.boxes.iter().map(|b| b.xywh.unwrap_or([0; 4])).collect();
            let owner = owners(&sorted, &truth);
            proposals += boxes.len();
            truths += truth.len();
            matched += owner.iter().flatten().count();
            for (k, &i) in order.iter().enumerate() {
                if !owner.contains(&Some(k)) {
                    let (predicted, score, error) = &preds[i];
                    rows.push(serde_json::json!({
                        "scene": img.group, "frame": img.frame, "box": boxes[i], "truth": null,
                        "predicted": predicted, "score": score, "error": error,
                    }));
                }
            }
            owner.into_iter().map(|o| o.map(|k| order[k])).collect()
        } else {
            (0..boxes.len()).map(Some).collect()
        };
        for (b, a) in img.boxes.iter().zip(answer) {
            let (predicted, score, error) = a.map_or((None, 0.0, None), |i| preds[i].clone());
            rows.push(serde_json::json!({
                "scene": img.group, "frame": img.frame, "truth_box": b.xywh, "truth": b.label,
                "box": a.map(|i| boxes[i]), "predicted": predicted, "score": score, "error": error,
            }));
            // With detected boxes, accuracy is over the annotated boxes a proposal matched.
            if a.is_some() {
                items.push(Classified {
                    scene: img.group.clone(),
                    truth: b.label.clone(),
                    predicted,
                });
            }
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let classification = Accuracy::of(&items);
    let labelled: usize = listing.images.iter().map(|i| i.boxes.len()).sum();
    let detection = detect.then(|| DetectionScores::of(matched, proposals, truths));
    let mut stage_ms = BTreeMap::new();
    if let Some(s) = Stats::of(&per_box_ms) {
        stage_ms.insert("classify".to_string(), s);
    }
    let mut fps = BTreeMap::new();
    if let Some(s) = stage_ms.get("classify").filter(|s| s.mean > 0.0) {
        fps.insert("classify".to_string(), 1000.0 / s.mean);
    }
    if wall_s > 0.0 {
        fps.insert("frames".to_string(), listing.images.len() as f64 / wall_s);
    }
    let mut m = Metrics {
        dataset: args.dataset.display().to_string(),
        run: RunInfo {
            mode: "in-process".into(),
            protocol: args.protocol.name().into(),
            threads: 0,
            method: "none".into(),
            icp: false,
            icp_method: String::new(),
            boxes: if detect { "detected" } else { "gt" }.into(),
            classifier: true,
            frames: listing.images.len(),
            wall_s,
            tracked: false,
            target: None,
        },
        objects: labelled,
        accuracy: classification.overall.accuracy,
        classification,
        stage1_accuracy: None,
        instance_names: BTreeMap::new(),
        found: 0,
        true_positives: 0,
        auc: None,
        ap: None,
        pr_curve: Vec::new(),
        true_positives_visible: None,
        auc_visible: None,
        ap_visible: None,
        inlier_ratio: None,
        rmse: None,
        keypoint_inlier_ratio: None,
        feature_inlier_ratio: None,
        feature_rmse: None,
        icp_rmse: None,
        add_recall: None,
        adds_recall: None,
        mssd_recall: None,
        mspd_recall: None,
        rotation_error_deg_median: None,
        translation_error_mm_median: None,
        fps_end_to_end: (wall_s > 0.0).then(|| listing.images.len() as f64 / wall_s),
        tracking: None,
        target: None,
        fps,
        detection_precision: detection.as_ref().map(|d| d.precision),
        detection_recall: detection.as_ref().map(|d| d.recall),
        detection_f1: detection.as_ref().map(|d| d.f1),
        stage_ms,
        notes: vec![
            if detect {
                "UW RGB-D Scenes has no ground-truth poses: detection and stage 1 are scored. Boxes from the depth image (posepipe-detect, the UW Kinect's intrinsics, 1 mm depth units), matched to the annotated boxes at IoU >= 0.5 one to one by stage-1 score; accuracy over the matched ones".into()
            } else {
                "UW RGB-D Scenes has no ground-truth poses: only stage 1 (instance classification) is scored; no detection, inlier or pose metrics".into()
            },
            format!(
                "{labelled} labelled boxes in {} frames; {} labelled frames without an image on disk were skipped",
                listing.images.len(),
                listing.missing.len()
            ),
        ],
    };
    if args.overlays > 0 {
        m.notes
            .push("--overlays: no poses to draw on UW RGB-D Scenes".into());
    }
    if args.protocol == Protocol::Paper {
        m.notes.push(
            "--protocol paper: stage 1 (CNN logits, logistic regression) is the same in both protocols"
                .into(),
        );
    }
    write_lines(&args.out.join("objects.jsonl"), &rows)?;
    let mut plots = Vec::new();
    stage_plot(args, &mut m, &mut plots);
    write_json(&args.out.join("metrics.json"), &m)?;
    std::fs::write(
        args.out.join("report.md"),
        report::markdown(&m, &plots, &[]),
    )?;
    Ok((m, !items.is_empty()))
}
