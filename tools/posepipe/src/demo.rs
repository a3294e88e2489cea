//! `posepipe demo`: the README's main command. On a fresh machine it generates the embedded
//! default data (the seeded synthetic BOP set), builds the model database from its train split,
//! trains the stage-1 classifier (EfficientNet-Lite0 logits + logistic regression) on the train
//! split's boxes, then runs `posepipe eval` over the test split with RANSAC and with FGR, each
//! followed by point-to-plane ICP, on the ground-truth boxes, under the paper's protocol
//! (`--protocol paper`: its budgets and rules, one thread) and posepipe's defaults: the
//! predicted instance's stored views are registered, so a wrong class fails its pose as it
//! would in use. It prints each report and one table of the runs beside the paper's own
//! figures, and writes the evaluations and one PR plot with every curve under `<out>/eval`.
//! Last, a 30 Hz hand-held sequence is evaluated per frame and tracked (`eval --track`), side
//! by side. Built with Rerun (feature `rerun`), it writes `<out>/demo.rrd`: each evaluation of
//! the test scenes (not the one-thread repeats) and the tracked sequence, under its name.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use posepipe_datasets::crops::{self, Format, Selection};
use posepipe_datasets::synth::{generate, SynthParams};
use posepipe_modeldb::build::{from_bop, BuildParams};
use posepipe_modeldb::format;
use posepipe_vision::classifier::ClassifierModel;
use posepipe_vision::features::FeatureSet;
use posepipe_vision::logreg::LogRegParams;
use posepipe_vision::Backbone;

use posepipe_registration::icp::IcpMethod;
use posepipe_registration::pipeline::CoarseMethod;

use crate::args::IcpArg;
use crate::eval;

#[derive(clap::Args)]
pub struct Args {
    /// Working folder for the generated dataset and database.
    #[arg(long, default_value = "target/demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Test scenes to generate and evaluate.
    #[arg(long, default_value_t = 3)]
    pub scenes: usize,
    /// Frames drawn with their poses per method.
    #[arg(long, default_value_t = 2)]
    pub overlays: usize,
    /// Train views per object (the turntable the database and the classifier learn from).
    #[arg(long, default_value_t = 36)]
    pub train_views: usize,
    /// Frames per scene of the 30 Hz sequence.
    #[arg(long, default_value_t = 20)]
    pub sequence_frames: usize,
}

/// The demo's one Rerun recording (feature `rerun`): each evaluation under its own name.
struct Recording {
    path: PathBuf,
    #[cfg(feature = "rerun")]
    viewer: posepipe_viewer::Viewer,
}

impl Recording {
    fn open(path: PathBuf) -> anyhow::Result<Option<Recording>> {
        #[cfg(feature = "rerun")]
        {
            let target = posepipe_viewer::Target::File(path.clone());
            let viewer = posepipe_viewer::Viewer::open("posepipe-demo", &target)?;
            Ok(Some(Recording { path, viewer }))
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = path;
            Ok(None)
        }
    }

    /// Evaluation `name`, its frames recorded.
    fn eval(
        &mut self,
        name: &str,
        args: &eval::Args,
    ) -> anyhow::Result<posepipe_eval::evaluate::Evaluation> {
        #[cfg(feature = "rerun")]
        {
            let viewer = &mut self.viewer;
            let mut record =
                |cfg: &posepipe_config::Config,
                 records: &[posepipe_config::record::ObjectRecord],
                 scored: &[posepipe_eval::evaluate::ObjectEval]| {
                    viewer.set_prefix(name)?;
                    crate::rerun::eval_recording(viewer, cfg, records, scored)?;
                    Ok(())
                };
            eval::bop_recorded(args, Some(&mut record))
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = name;
            eval::bop(args)
        }
    }

    fn finish(self) -> anyhow::Result<()> {
        #[cfg(feature = "rerun")]
        self.viewer.finish()?;
        println!(
            "\nRerun recording of the evaluations: {} (open it: {} {})",
            self.path.display(),
            crate::args::rerun_viewer().display(),
            self.path.display()
        );
        Ok(())
    }
}

/// Evaluation `name`, into the recording where there is one.
fn evaluate(
    recording: &mut Option<Recording>,
    name: &str,
    args: &eval::Args,
) -> anyhow::Result<posepipe_eval::evaluate::Evaluation> {
    match recording {
        Some(r) => r.eval(name, args),
        None => eval::bop(args),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let data = args.out.join("synth");
    let t = Instant::now();
    let params = SynthParams {
        seed: args.seed,
        train_views: args.train_views,
        test_scenes: args.scenes,
        frames_per_scene: 2,
        noise: true,
        sequence: false,
        touching: false,
    };
    let s = generate(&data, &params)?;
    println!(
        "data: {} objects, {} train + {} test images generated in {:.1} s ({})",
        s.objects,
        s.train_images,
        s.test_images,
        t.elapsed().as_secs_f64(),
        data.display()
    );
    let t = Instant::now();
    let db = from_bop(&data, "train", &BuildParams::default())?;
    let db_path = args.out.join("models.ppdb");
    format::save(&db_path, &db)?;
    let db = format::load(&db_path)?;
    println!(
        "database: {} objects x {} views built in {:.1} s ({})",
        db.objects.len(),
        db.objects[0].views.len(),
        t.elapsed().as_secs_f64(),
        db_path.display()
    );
    let t = Instant::now();
    let listing = crops::list(&data, Format::Bop, &Selection::default())?;
    let name = posepipe_vision::home::DEFAULT_BACKBONE;
    let mut backbone = Backbone::from_name(name, 0)?;
    let train = FeatureSet::extract(&mut backbone, name, &listing)?;
    let (model, _) = ClassifierModel::train(
        &train.rows,
        &train.labels,
        train.backbone.clone().context("backbone feature size")?,
        &data.display().to_string(),
        &LogRegParams::default(),
    )?;
    let clf_path = args.out.join("classifier.json");
    model.save(&clf_path)?;
    println!(
        "classifier: EfficientNet-Lite0 (int8) logits + logistic regression on {} train boxes, {} classes, trained in {:.1} s ({})",
        train.len(),
        model.labels.len(),
        t.elapsed().as_secs_f64(),
        clf_path.display()
    );
    let total = Instant::now();
    let mut recording = Recording::open(args.out.join("demo.rrd"))?;
    let mut runs = Vec::new();
    let mut annotated = Vec::new();
    // The paper's protocol (its budgets and rules, one thread) and posepipe's defaults with
    // both coarse methods on the ground-truth boxes, then posepipe's RANSAC on the boxes found
    // in depth, as a user without annotations would run it.
    // posepipe's runs once more on one thread, for the table's FPS (reports not printed).
    use eval::{Boxes, Protocol};
    let (paper, ours, gt) = (Protocol::Paper, Protocol::Posepipe, Boxes::Gt);
    let (ransac, fgr) = (CoarseMethod::Ransac, CoarseMethod::Fgr);
    for (protocol, method, boxes, threads, name) in [
        (paper, ransac, gt, None, "paper-ransac"),
        (paper, fgr, gt, None, "paper-fgr"),
        (ours, ransac, gt, None, "ransac"),
        (ours, ransac, gt, Some(1), "ransac-1-thread"),
        (ours, fgr, gt, None, "fgr"),
        (ours, fgr, gt, Some(1), "fgr-1-thread"),
        (ours, ransac, Boxes::Detected, None, "ransac-detected"),
    ] {
        let out = args.out.join("eval").join(name);
        let eval_args = eval::Args {
            protocol,
            method: Some(method),
            boxes,
            stage_threads: threads,
            out: out.clone(),
            overlays: if threads.is_some() { 0 } else { args.overlays },
            ..eval_args(&data, &db_path, &clf_path, args.seed)
        };
        // The one-thread repeats make the same poses: not recorded twice.
        let ev = match threads {
            Some(_) => eval::bop(&eval_args)?,
            None => evaluate(&mut recording, name, &eval_args)?,
        };
        if threads.is_some() {
            runs.push((name, ev.metrics));
            continue;
        }
        println!(
            "\n== {} + point-to-plane ICP, {} boxes, {} protocol ({}) ==",
            method.name().to_uppercase(),
            if boxes == Boxes::Gt {
                "ground-truth"
            } else {
                "detected"
            },
            protocol.name(),
            out.display()
        );
        print!("{}", eval::report::console(&ev.metrics));
        if name == "ransac" {
            annotated = ev.objects;
        }
        runs.push((name, ev.metrics));
    }
    protocol_table(&runs);
    let curves: Vec<(String, Vec<_>)> = runs
        .iter()
        .filter(|(n, _)| !n.ends_with("-1-thread"))
        .map(|(n, m)| (n.to_string(), m.pr_curve.clone()))
        .collect();
    let plot = args.out.join("eval/pr_curves.png");
    match eval::plots::pr_curves(&plot, "Precision-recall: RANSAC vs FGR", &curves) {
        Ok(()) => println!("wrote {}", plot.display()),
        Err(e) => println!("no plot: {e:#}"),
    }
    let annotated_recall = runs
        .iter()
        .find(|(n, _)| *n == "ransac")
        .and_then(|(_, m)| m.add_recall)
        .unwrap_or(f64::NAN);
    enrolled_object(&args, &data, &db, &clf_path, &annotated, annotated_recall)?;
    tracked_sequence(&args, &db_path, &clf_path, &mut recording)?;
    println!("evaluations took {:.1} s", total.elapsed().as_secs_f64());
    if let Some(r) = recording {
        r.finish()?;
    }
    Ok(if runs.iter().all(|(_, m)| m.objects > 0) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The paper's own figures (Marcon, Bellon, Silva; RGB-D Scenes, a Ryzen 7 2700X + RTX 2070
/// Super, one thread), for the rows they exist for: name, inlier ratio, one-target FPS.
const PAPER: [(&str, f64, f64); 2] = [("RANSAC + ICP", 0.2689, 1.8), ("FGR + ICP", 0.1895, 13.57)];

/// The paper-versus-posepipe table: every run's accuracy, the paper's metrics as it defines
/// them, pose recall and one-target FPS, then the paper's own figures.
fn protocol_table(runs: &[(&str, posepipe_eval::evaluate::Metrics)]) {
    println!("\nThe paper's protocol vs posepipe's defaults (per object; inlier ratio and RMSE: Open3D's fitness and inlier RMSE of the coarse pose; AUC: the paper's 3-D box test), and RANSAC on detected boxes:");
    println!(
        "  {:<20} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>4} {:>10}",
        "run",
        "acc.",
        "AUC",
        "in.ratio",
        "RMSE mm",
        "ADD(-S)",
        "ADD-S",
        "coarse",
        "ICP ms",
        "FPS",
        "thr",
        "det. P/R"
    );
    for (name, m) in runs {
        let ms = |k: &str| m.stage_ms.get(k).map_or(f64::NAN, |s| s.mean);
        let det = match (m.detection_precision, m.detection_recall) {
            (Some(p), Some(r)) => format!("{p:.2}/{r:.2}"),
            _ => "-".into(),
        };
        println!(
            "  {:<20} {:>6.1}% {:>7.3} {:>8.3} {:>8.2} {:>7.1}% {:>7.1}% {:>8.1} {:>8.1} {:>7.1} {:>4} {:>10}",
            name,
            100.0 * m.accuracy,
            m.auc.unwrap_or(f64::NAN),
            m.inlier_ratio.unwrap_or(f64::NAN),
            m.rmse.map_or(f64::NAN, |v| v * 1e3),
            100.0 * m.add_recall.unwrap_or(f64::NAN),
            100.0 * m.adds_recall.unwrap_or(f64::NAN),
            ms("prepare") + ms("coarse"),
            ms("icp"),
            m.fps.get("one_target").copied().unwrap_or(f64::NAN),
            m.run.threads,
            det
        );
    }
    for (name, ratio, fps) in PAPER {
        println!(
            "  {:<20} {:>7} {:>7} {:>8.3} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7.1} {:>4} {:>10}",
            format!("paper: {name}"),
            "-",
            "-",
            ratio,
            "-",
            "-",
            "-",
            "-",
            "-",
            fps,
            1,
            "-"
        );
    }
    println!("  (the paper: RGB-D Scenes, its own machine; accuracy up to 83%, AUC 0.21-0.41 over its runs; FPS here: 1000 / the sum of the stage means, this machine)");
}

/// The evaluation the demo runs, on `data` with the demo's database and classifier.
fn eval_args(
    data: &std::path::Path,
    db: &std::path::Path,
    clf: &std::path::Path,
    seed: u64,
) -> eval::Args {
    eval::Args {
        dataset: data.to_owned(),
        format: Some(eval::EvalFormat::Bop),
        split: "test".into(),
        frames: None,
        db: Some(db.to_owned()),
        classifier: Some(clf.to_owned()),
        config: None,
        protocol: eval::Protocol::Posepipe,
        stage_threads: None,
        method: Some(CoarseMethod::Ransac),
        icp: Some(IcpArg(Some(IcpMethod::PointToPlane))),
        turn_step_deg: None,
        verify_below: None,
        every_n_frames: None,
        boxes: eval::Boxes::Gt,
        out: PathBuf::new(),
        overlays: 0,
        processes: false,
        workers: None,
        results: None,
        seed: Some(seed),
        min_visib: 0.5,
        min_score: None,
        box_pixels: false,
        threads: None,
        max_frames: 0,
        track: false,
        check_every_n_frames: None,
        classify_per_frame: None,
        fps: None,
        target: None,
        rerun: Default::default(),
    }
}

/// A 30 Hz hand-held sequence (two scenes, the second with a camera jump), evaluated per frame
/// and tracked: ICP from each object's last pose, coarse only when new, lost or due.
fn tracked_sequence(
    args: &Args,
    db: &std::path::Path,
    clf: &std::path::Path,
    recording: &mut Option<Recording>,
) -> anyhow::Result<()> {
    let data = args.out.join("synth-sequence");
    generate(
        &data,
        &SynthParams {
            seed: args.seed,
            train_views: 0,
            test_scenes: 2,
            frames_per_scene: args.sequence_frames,
            noise: true,
            sequence: true,
            touching: false,
        },
    )?;
    let mut rows = Vec::new();
    for (name, track) in [("per-frame", false), ("tracked", true)] {
        let out = args.out.join("eval/sequence").join(name);
        let eval_args = eval::Args {
            out: out.clone(),
            track,
            ..eval_args(&data, db, clf, args.seed)
        };
        // The tracked run is recorded (the per-frame one's frames are the same images).
        let ev = match track {
            true => evaluate(recording, "sequence-tracked", &eval_args)?,
            false => eval::bop(&eval_args)?,
        };
        println!("\n== sequence, {name} ({}) ==", out.display());
        print!("{}", eval::report::console(&ev.metrics));
        rows.push((name, ev.metrics));
    }
    println!(
        "\nA 30 Hz sequence (2 scenes x {} frames, RANSAC + ICP, ground-truth boxes): tracked vs per frame",
        args.sequence_frames
    );
    println!(
        "  {:<10} {:>8} {:>8} {:>14} {:>8} {:>12}",
        "run", "ADD(-S)", "ADD-S", "coarse/object", "losses", "FPS (e2e)"
    );
    for (name, m) in &rows {
        let (calls, losses) = m.tracking.as_ref().map_or((1.0, "-".to_string()), |t| {
            (
                t.coarse_calls_per_object_frame,
                format!("{} ({} rec.)", t.track_losses, t.recoveries),
            )
        });
        println!(
            "  {:<10} {:>7.1}% {:>7.1}% {:>14.3} {:>8} {:>12.1}",
            name,
            100.0 * m.add_recall.unwrap_or(f64::NAN),
            100.0 * m.adds_recall.unwrap_or(f64::NAN),
            calls,
            losses,
            m.fps_end_to_end.unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

/// One object enrolled from its train images alone (`posepipe enroll`: no poses, no masks;
/// the first frame's pose only expresses it in the dataset's model frame for scoring), in
/// place of its annotated views, and the RANSAC run's pose recall for it beside the annotated
/// database's.
fn enrolled_object(
    args: &Args,
    data: &std::path::Path,
    db: &posepipe_modeldb::ModelDb,
    clf: &std::path::Path,
    annotated: &[posepipe_eval::evaluate::ObjectEval],
    annotated_recall: f64,
) -> anyhow::Result<()> {
    // The object the test scenes show most often (ties: the lowest id).
    let mut seen = std::collections::BTreeMap::<u32, usize>::new();
    for o in annotated {
        *seen.entry(o.gt_obj_id).or_default() += 1;
    }
    let Some((&id, _)) = seen.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0))) else {
        return Ok(());
    };
    let t = Instant::now();
    let (frames, align) = crate::enroll::bop_frames(data, "train", id, true)?;
    let enrolled = posepipe_enroll::enroll(
        &frames,
        &posepipe_enroll::EnrollParams {
            camera0_from_model: align,
            prepare: db.prepare.clone(),
            seed: args.seed,
            ..Default::default()
        },
    )?;
    let secs = t.elapsed().as_secs_f64();
    let mut with_enrolled = db.clone();
    let object = with_enrolled
        .objects
        .iter_mut()
        .find(|o| o.id == id)
        .context("the object is in the database")?;
    let name = object.name.clone();
    object.views = enrolled.views;
    let path = args.out.join("enrolled.ppdb");
    format::save(&path, &with_enrolled)?;
    let out = args.out.join("eval").join("enrolled");
    let ev = eval::bop(&eval::Args {
        out: out.clone(),
        ..eval_args(data, &path, clf, args.seed)
    })?;
    let recall = |rows: &[posepipe_eval::evaluate::ObjectEval]| {
        let mine: Vec<_> = rows.iter().filter(|o| o.gt_obj_id == id).collect();
        let ok = mine.iter().filter(|o| o.add_ok).count();
        (ok, mine.len())
    };
    let (a_ok, a_n) = recall(annotated);
    let (e_ok, e_n) = recall(&ev.objects);
    let r = &enrolled.report;
    println!(
        "\nEnrolled from its {} train images without annotations ({}): `{name}` (id {id}), {} of {} frames registered, loop residuals up to {:.2} deg {:.1} mm, in {secs:.1} s",
        frames.len(),
        out.display(),
        r.frames.iter().filter(|f| f.node.is_some()).count(),
        r.frames.len(),
        r.max_loop_residual_deg,
        r.max_loop_residual_m * 1e3,
    );
    println!(
        "  ADD(-S) of `{name}`: enrolled views {e_ok}/{e_n}, annotated views {a_ok}/{a_n}; all objects {:.1}% (annotated {:.1}%)",
        100.0 * ev.metrics.add_recall.unwrap_or(f64::NAN),
        100.0 * annotated_recall,
    );
    for w in &r.warnings {
        println!("  warning: {w}");
    }
    Ok(())
}
