//! coarse-registration worker: stage 2 for the jobs sent to it. For the job's instance it
//! registers every stored view to the scene points of the box (FPFH + RANSAC or FGR, 1 cm)
//! and keeps the view with the most consistent correspondences (at least 3). Results go to
//! the refiner with the scene points. A heartbeat every 100 ms says it is alive and how busy;
//! on SIGTERM it announces it is leaving, finishes its jobs and exits.

use std::collections::HashMap;
use std::time::Duration;

use posepipe_cloud::PointCloud;
use posepipe_ipc::bus::{
    publisher, recv_err, send_err, send_slice, slice_publisher, subscriber, Bus, HEARTBEAT_QUEUE,
};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::pipeline::{
    coarse_view, prepare, Coarse, PrepareParams, Prepared, RegisterParams,
};

use crate::classifier::JOB_SLICE_LEN;
use crate::config::Method;
use crate::{to_array, Config, StageError};

/// The model database as stage 2 and 3 use it: prepared views per instance.
pub struct Views {
    pub by_obj: HashMap<u32, Vec<Prepared>>,
}

impl Views {
    pub fn load(cfg: &Config) -> Result<Views, StageError> {
        let db = posepipe_modeldb::format::load(&cfg.coarse.db)?;
        Ok(Views {
            by_obj: db
                .objects
                .iter()
                .map(|o| (o.id, o.views.iter().map(|v| v.prepared()).collect()))
                .collect(),
        })
    }
}

/// A cloud from a message's back-to-back x, y, z floats.
pub fn cloud_of(xyz: &[f32]) -> PointCloud {
    PointCloud {
        points: xyz.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
        ..Default::default()
    }
}

pub fn register_params(cfg: &Config) -> RegisterParams {
    RegisterParams {
        coarse: match cfg.coarse.method {
            Method::Ransac => Coarse::Ransac(RansacParams {
                seed: cfg.coarse.seed,
                ..Default::default()
            }),
            Method::Fgr => Coarse::Fgr(FgrParams::default()),
        },
        icp: None,
        mutual: true,
    }
}

/// Stage 2 of one job; fills the result's pose fields. `between_views` runs after each view
/// (the worker sends a heartbeat there, so a long job does not look like a dead worker).
pub fn register(
    views: &Views,
    params: &RegisterParams,
    h: &JobHeader,
    points: &[f32],
    r: &mut PoseResult,
    mut between_views: impl FnMut(),
) {
    let t = now_ns();
    let Some(model_views) = views.by_obj.get(&h.obj_id) else {
        r.status = JobStatus::Failed as u32;
        r.set_reason(&format!(
            "instance {} is not in the model database",
            h.obj_id
        ));
        return;
    };
    let scene = match prepare(&cloud_of(points), &PrepareParams::default()) {
        Ok(s) => s,
        Err(e) => {
            r.status = JobStatus::NotFound as u32;
            r.set_reason(&e.to_string());
            r.prepare_ns = now_ns() - t;
            return;
        }
    };
    r.prepare_ns = now_ns() - t;
    between_views();
    let t = now_ns();
    // Views in order on this process's threads; the best view is the found one with the
    // most inliers, ties to the lowest index (as pipeline::register_views).
    let mut best: Option<(usize, posepipe_registration::pipeline::ViewResult)> = None;
    for (i, v) in model_views.iter().enumerate() {
        let res = coarse_view(v, &scene, params);
        between_views();
        match res {
            Ok(res) if res.coarse.found => {
                if best
                    .as_ref()
                    .is_none_or(|(_, b)| res.coarse.inliers > b.coarse.inliers)
                {
                    best = Some((i, res));
                }
            }
            Ok(_) => {}
            Err(e) => {
                r.status = JobStatus::Failed as u32;
                r.set_reason(&e.to_string());
                return;
            }
        }
    }
    r.coarse_ns = now_ns() - t;
    match best {
        Some((i, res)) => {
            r.status = JobStatus::Found as u32;
            r.view = i as u32;
            r.inliers = res.coarse.inliers as u32;
            r.correspondences = res.coarse.correspondences as u32;
            r.coarse_rmse = res.coarse.inlier_rmse as f32;
            r.camera_from_model = to_array(&res.target_from_source);
        }
        None => {
            r.status = JobStatus::NotFound as u32;
            r.set_reason("no view reached 3 consistent correspondences");
        }
    }
}

pub fn run(cfg: &Config, id: u32) -> Result<(), StageError> {
    let bus = Bus::new(&cfg.run, &format!("worker-{id}"))?;
    let views = Views::load(cfg)?;
    let params = register_params(cfg);
    let jobs_topic = bus.topic(&format!("jobs/{id}"));
    let q = &cfg.queues;
    let jobs = subscriber(&bus.jobs(id, q.jobs)?, q.jobs)?;
    let out_topic = bus.topic("coarse");
    let out = slice_publisher(&bus.coarse(q.coarse)?, q.coarse, JOB_SLICE_LEN)?;
    let hb = publisher(&bus.heartbeats()?, HEARTBEAT_QUEUE)?;
    let pid = std::process::id();
    let mut done = 0u64;
    let mut last_beat = 0u64;
    let beat = |busy: u32, leaving: bool, done: u64| {
        hb.send_copy(Heartbeat {
            worker: id,
            pid,
            busy,
            leaving: leaving as u32,
            done,
            t_ns: now_ns(),
        })
        .map_err(|e| send_err("heartbeats", e))
    };
    beat(0, false, 0)?;
    crate::ready(&format!("worker {id}"));
    let mut leaving = false;
    loop {
        let now = now_ns();
        if now - last_beat > 100_000_000 {
            beat(0, leaving, done)?;
            last_beat = now;
        }
        match jobs.receive().map_err(|e| recv_err(&jobs_topic, e))? {
            Some(sample) => {
                let mut h = *sample.user_header();
                h.trace.mark(Point::WorkerIn);
                let mut r = PoseResult::for_job(&h, id);
                register(&views, &params, &h, sample.payload(), &mut r, || {
                    let now = now_ns();
                    if now - last_beat > 100_000_000 {
                        // A failed send shows up as a missing heartbeat; the job goes on.
                        let _ = beat(1, leaving, done);
                        last_beat = now;
                    }
                });
                r.trace = h.trace;
                r.trace.mark(Point::WorkerOut);
                send_slice(&out, &out_topic, r, sample.payload())?;
                done += 1;
            }
            None if leaving => break,
            None => {
                if !bus.tick(Duration::from_micros(500)) {
                    // Asked to stop: say so, then drain what is already queued.
                    leaving = true;
                    beat(0, true, done)?;
                }
            }
        }
    }
    beat(0, true, done)?;
    tracing::info!("worker {id}: {done} jobs done, leaving");
    Ok(())
}
