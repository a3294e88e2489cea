//! Rerun recordings from the command line (feature `rerun`): an evaluation's frames once its
//! run is scored (`eval --rerun`), a live run as it goes (`launch --rerun`, `posepipe view`).
//! What goes where is `posepipe_viewer`'s.

use std::collections::{BTreeMap, HashMap};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use posepipe_config::record::ObjectRecord;
use posepipe_config::Config;
use posepipe_eval::evaluate::ObjectEval;
use posepipe_pipeline::frame_source::{read_frame, Replay};
use posepipe_viewer::live::Watched;
use posepipe_viewer::{Frame, Models, Object, Target, Viewer};

use crate::args::{rerun_viewer, RerunArgs, ViewArgs};

pub fn target(a: &RerunArgs) -> Option<Target> {
    match (&a.rerun, &a.rerun_connect) {
        (Some(p), _) => Some(Target::File(p.clone())),
        (None, Some(addr)) => Some(Target::Connect(addr.clone())),
        (None, None) => None,
    }
}

/// The database's objects as drawn, from the run's `coarse.db` (none without one).
pub fn models(cfg: &Config) -> anyhow::Result<Models> {
    if !cfg.coarse.enabled && !cfg.coarse.db.is_file() {
        return Ok(Models::default());
    }
    let db = posepipe_modeldb::format::load(&cfg.coarse.db)?;
    Ok(Models::of(&db))
}

/// An evaluation's frames into `viewer`, in run order, with its verdicts (ADD(-S) and
/// instance) on each object: the frames read again from the dataset as the run read them.
/// Returns the frames logged.
pub fn eval_recording(
    viewer: &mut Viewer,
    cfg: &Config,
    records: &[ObjectRecord],
    scored: &[ObjectEval],
) -> anyhow::Result<usize> {
    let models = models(cfg)?;
    let replay = Replay::open(cfg)?;
    let frames: HashMap<(u32, u32), _> =
        replay.frames().into_iter().map(|f| (f.ids(), f)).collect();
    let verdict: HashMap<(u32, u32, u32, u32), bool> = scored
        .iter()
        .map(|o| ((o.scene_id, o.im_id, o.obj_index, o.gt_obj_id), o.add_ok))
        .collect();
    // One frame per (scene, image), in the order the run met them.
    let mut order = Vec::new();
    let mut by_frame: BTreeMap<(u32, u32), Vec<&ObjectRecord>> = BTreeMap::new();
    for r in records {
        let rows = by_frame.entry((r.scene_id, r.im_id)).or_default();
        if rows.is_empty() {
            order.push((r.scene_id, r.im_id));
        }
        rows.push(r);
    }
    let mut payload = Vec::new();
    for ids in &order {
        let rows = &by_frame[ids];
        let header = frames
            .get(ids)
            .and_then(|f| read_frame(0, *f, &mut payload).ok());
        let objects = rows
            .iter()
            .map(|r| {
                let mut o = Object::of_record(r);
                if let Some(t) = &mut o.truth {
                    let key = (r.scene_id, r.im_id, r.obj_index, r.gt_obj_id);
                    t.correct = verdict.get(&key).copied();
                }
                o
            })
            .collect();
        let capture = rows.iter().find_map(|r| r.trace.get("capture").copied());
        let last = rows.iter().filter_map(|r| r.trace.values().max()).max();
        let frame = Frame {
            index: rows[0].seq as i64,
            capture_ns: capture,
            image: header.as_ref().map(|h| (h, payload.as_slice())),
            objects,
            classify_ms: Some(rows[0].classify_ms),
            capture_to_result_ms: capture
                .zip(last)
                .map(|(c, l)| l.saturating_sub(c) as f64 / 1e6),
        };
        viewer.frame(&frame, &models, Some(&cfg.detector))?;
    }
    Ok(order.len())
}

/// Watches run `cfg.run` into `target` until its end or `stop`; prints what it showed.
pub fn watch(cfg: &Config, target: &Target, stop: &AtomicBool) -> anyhow::Result<Watched> {
    let models = models(cfg)?;
    let mut viewer = Viewer::open(&format!("posepipe-{}", cfg.run), target)?;
    let w = posepipe_viewer::live::watch(cfg, &mut viewer, &models, stop)?;
    viewer.finish()?;
    eprintln!(
        "rerun: {} frames shown to {target}, {} skipped to keep up ({} without their image){}",
        w.shown,
        w.skipped,
        w.without_image,
        if w.ended {
            ""
        } else {
            "; stopped before the run's end"
        }
    );
    Ok(w)
}

/// `posepipe view`: a live run in Rerun, until its end (or Ctrl-C).
pub fn view(args: ViewArgs) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(&args.config)?;
    let target = match (args.save, args.connect) {
        (Some(p), _) => Target::File(p),
        (None, Some(a)) => Target::Connect(a),
        (None, None) => {
            let exe = rerun_viewer();
            if !exe.is_file() {
                anyhow::bail!(
                    "no Rerun viewer at {} (deploy/setup.sh installs it); or give --save FILE or --connect ADDR",
                    exe.display()
                );
            }
            Target::Spawn(exe)
        }
    };
    let stop = AtomicBool::new(false);
    watch(&cfg, &target, &stop).with_context(|| format!("viewing run {}", cfg.run))?;
    Ok(ExitCode::SUCCESS)
}
