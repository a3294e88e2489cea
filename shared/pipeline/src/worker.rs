//! coarse-registration worker: stage 2 for the jobs sent to it. For the job's instance it
//! prepares the scene crop once (fine cloud with normals, keypoints, FPFH), registers every
//! stored view to it (RANSAC or FGR, 1 cm) and keeps the view with the most consistent
//! correspondences (at least the method's `min_inliers`). The result goes forward with the
//! prepared crop, so stage 3 does not prepare it again; a completion goes to the dispatcher.
//! A heartbeat every 100 ms, from a thread of its own (so a long job never makes a live worker
//! look dead), says it is alive and how busy; on SIGTERM it announces it is leaving, finishes
//! its queued jobs and exits.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::{topics, Flow, Node};
use posepipe_modeldb::PreparedViews;
use posepipe_registration::pipeline::{
    choose_view, coarse_view, prepare, PrepareParams, Prepared, RegisterParams, ViewResult,
};
use posepipe_registration::transform::to_row_major;
use posepipe_registration::turns::TurnParams;

use crate::crop::{cloud_of, fine_float, FINE_STRIDE};
use crate::{Config, StageError};

/// Heartbeat period.
const BEAT: Duration = Duration::from_millis(100);

/// Stage 2's settings: the config's coarse method, and the scene preparation the database's
/// views were made with.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseSettings {
    pub prepare: PrepareParams,
    pub register: RegisterParams,
}

impl CoarseSettings {
    pub fn of(cfg: &Config, views: &PreparedViews) -> Result<CoarseSettings, StageError> {
        Ok(CoarseSettings {
            prepare: cfg
                .prepare_params(&views.prepare)
                .map_err(StageError::Settings)?,
            register: RegisterParams {
                coarse: cfg.coarse_params(),
                icp: None,
                mutual: true,
                turns: TurnParams::OFF,
            },
        })
    }
}

/// Stage 2 of one job: fills the result's status and pose fields, and returns the prepared
/// scene crop (`None` when it could not be prepared).
pub fn register(
    views: &PreparedViews,
    settings: &CoarseSettings,
    h: &JobHeader,
    points: &[f32],
    r: &mut PoseResult,
) -> Option<Prepared> {
    let t = now_ns();
    let Some(model_views) = views.views(h.obj_id) else {
        r.status = JobStatus::Failed as u32;
        r.set_reason(&format!(
            "instance {} is not in the model database",
            h.obj_id
        ));
        return None;
    };
    let scene = match prepare(&cloud_of(points), &settings.prepare) {
        Ok(s) => s,
        Err(e) => {
            r.status = JobStatus::NotFound as u32;
            r.set_reason(&e.to_string());
            r.prepare_ns = now_ns() - t;
            return None;
        }
    };
    r.prepare_ns = now_ns() - t;
    r.scene_keypoints = scene.keypoints.len() as u32;
    let t = now_ns();
    // Views in order on this process's threads (the pool's threads serve each view), then
    // the same choice as pipeline::register_views.
    let mut results: Vec<(usize, ViewResult)> = Vec::new();
    for (i, v) in model_views.iter().enumerate() {
        let res = coarse_view(v, &scene, &settings.register);
        match res {
            Ok(res) if res.coarse.found => results.push((i, res)),
            Ok(_) => {}
            Err(e) => {
                r.status = JobStatus::Failed as u32;
                r.set_reason(&e.to_string());
                r.coarse_ns = now_ns() - t;
                return Some(scene);
            }
        }
    }
    let found: Vec<(usize, &ViewResult)> = results.iter().map(|(i, v)| (*i, v)).collect();
    let best = choose_view(model_views, &scene, &found, &settings.register)
        .and_then(|b| results.into_iter().find(|(i, _)| *i == b));
    r.coarse_ns = now_ns() - t;
    match best {
        Some((i, res)) => {
            r.status = JobStatus::Found as u32;
            r.view = i as u32;
            r.inliers = res.coarse.inliers as u32;
            r.correspondences = res.coarse.correspondences as u32;
            r.coarse_rmse = res.coarse.inlier_rmse as f32;
            r.camera_from_model = to_row_major(&res.target_from_source);
            let starts = res.coarse.starts();
            for (slot, t) in r.candidates.iter_mut().zip(&starts) {
                *slot = to_row_major(t);
            }
            r.candidate_count = starts.len().min(MAX_CANDIDATES) as u32;
        }
        None => {
            r.status = JobStatus::NotFound as u32;
            r.set_reason("no view reached the minimum of consistent correspondences");
        }
    }
    Some(scene)
}

/// What the heartbeat thread reports, written by the job loop.
#[derive(Default)]
struct Liveness {
    busy: AtomicU32,
    leaving: AtomicBool,
    done: AtomicU64,
    stop: AtomicBool,
}

/// Beats every [`BEAT`] from its own node until told to stop, then once more (leaving).
fn heartbeat_thread(
    run: String,
    id: u32,
    live: Arc<Liveness>,
) -> std::thread::JoinHandle<Result<(), StageError>> {
    std::thread::spawn(move || {
        let node = Node::new(&run, &format!("worker {id} heartbeat"))?;
        let hb = node.output(&topics::heartbeats())?;
        let pid = std::process::id();
        let beat = || {
            hb.send(Heartbeat {
                worker: id,
                pid,
                busy: live.busy.load(Ordering::Relaxed),
                leaving: live.leaving.load(Ordering::Relaxed) as u32,
                done: live.done.load(Ordering::Relaxed),
                t_ns: now_ns(),
                remote_host: 0,
            })
        };
        while !live.stop.load(Ordering::Relaxed) {
            // A failed send shows up as a missing heartbeat; the worker goes on.
            if let Err(e) = beat() {
                tracing::warn!("worker {id}: heartbeat not sent: {e}");
            }
            std::thread::sleep(BEAT);
        }
        beat()?;
        Ok(())
    })
}

pub fn run(cfg: &Config, id: u32) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, &format!("worker {id}"))?;
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let settings = CoarseSettings::of(cfg, &views)?;
    let q = &cfg.queues;
    let jobs = node.input(&topics::jobs(id, q.jobs))?;
    let out = node.output(&topics::coarse(q.coarse))?;
    let done_out = node.output(&topics::done())?;
    let pid = std::process::id();
    let live = Arc::new(Liveness::default());
    let beats = heartbeat_thread(cfg.run.clone(), id, live.clone());
    let mut done = 0u64;
    let result = node.run(|stopping| {
        if stopping && !live.leaving.load(Ordering::Relaxed) {
            // Asked to stop: say so (the next beat carries it), then drain what is queued.
            live.leaving.store(true, Ordering::Relaxed);
        }
        let Some(sample) = jobs.recv()? else {
            return Ok::<_, StageError>(if stopping { Flow::Done } else { Flow::Idle });
        };
        live.busy.store(1, Ordering::Relaxed);
        let mut h = *sample.header();
        h.trace.mark(Point::WorkerIn);
        let mut r = PoseResult::for_job(&h, id);
        let scene = register(&views, &settings, &h, sample.payload(), &mut r);
        r.trace = h.trace;
        r.trace.mark(Point::WorkerOut);
        let fine = scene.as_ref().map(|s| &s.fine.cloud);
        let len = fine.map_or(0, |f| f.len() * FINE_STRIDE);
        out.send_with(r, len, |i| fine.map_or(0.0, |f| fine_float(f, i)), |_| {})?;
        done_out.send(JobDone {
            job_id: h.job_id,
            worker: id,
            pid,
        })?;
        done += 1;
        live.done.store(done, Ordering::Relaxed);
        live.busy.store(0, Ordering::Relaxed);
        Ok(Flow::Busy)
    });
    live.leaving.store(true, Ordering::Relaxed);
    live.stop.store(true, Ordering::Relaxed);
    let beats = beats
        .join()
        .unwrap_or_else(|_| Err(StageError::Settings("the heartbeat thread panicked".into())));
    result?;
    beats?;
    crate::report::write(cfg, &node, &format!("worker {id}"))?;
    tracing::info!("worker {id}: {done} jobs done, leaving");
    Ok(())
}
