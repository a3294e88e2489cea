//! The pipeline in one process: the same stage functions and the same plan as the services
//! (frame selection, stage 1, the per-object rules with the cadence, stage 2, stage 3) called
//! in a loop, frame by frame, with no IPC. It yields the records the sink would write, so an
//! evaluation reads the same thing either way; poses equal a multi-process run's because each
//! job is a deterministic function of its points and the config (RANSAC and FGR streams are
//! seeded, independent of threads and workers). The `every_ms` cadence runs on this
//! process's clock, so only `every_n_frames` is reproducible between the two.

use std::time::Instant;

use posepipe_ipc::msg::*;
use posepipe_modeldb::PreparedViews;

use crate::classifier::known_instances;
use crate::classify::load_classifier;
use crate::frame_source::{read_frame, Replay};
use crate::plan::{classify_and_plan, Cadence, FrameSelection, Rules};
use crate::record::ObjectRecord;
use crate::refiner::refine;
use crate::worker::{register, CoarseSettings};
use crate::{Config, StageError};

/// What an in-process run did.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// One per object of every frame, in replay order.
    pub records: Vec<ObjectRecord>,
    pub frames: usize,
    pub wall_s: f64,
}

/// Runs the config's frames (as the frame-source would send them; `loops = 0` never ends)
/// through the enabled stages; `progress` hears each frame's records as they are made.
pub fn run(cfg: &Config, mut progress: impl FnMut(&[ObjectRecord])) -> Result<Run, StageError> {
    let started = Instant::now();
    let replay = Replay::open(cfg)?;
    let frames = replay.frames();
    let mut classifier = load_classifier(cfg)?;
    let stage2 = if cfg.coarse.enabled {
        let views = PreparedViews::load(&cfg.coarse.db)?;
        let settings = CoarseSettings::of(cfg, &views)?;
        Some((views, settings))
    } else {
        None
    };
    let rules = Rules::of(cfg, known_instances(cfg)?);
    let mut cadence = Cadence::new(cfg.coarse.every_n_frames, cfg.coarse.every_ms);
    let selection = FrameSelection::of(&cfg.source);
    let mut records = Vec::new();
    let mut payload = Vec::new();
    let (mut seq, mut job_id) = (0u64, 1u64);
    for i in selection.order(frames.len()) {
        if selection.enough(seq) {
            break;
        }
        let Some(mut h) = read_frame(seq, frames[i], &mut payload) else {
            continue;
        };
        h.trace.mark(Point::Capture);
        h.trace.mark(Point::ClassifierIn);
        let plan = classify_and_plan(
            classifier.as_mut(),
            &cfg.detector,
            &h,
            &payload,
            &rules,
            &mut cadence,
        )?;
        let mut d = plan.detections;
        d.trace.mark(Point::ClassifierOut);
        let first = records.len();
        let mut jobs = plan.jobs.into_iter().peekable();
        for det in d.objects() {
            let mut rec = ObjectRecord::detection(&d, det, &d.trace);
            let job = jobs.next_if(|j| j.obj_index == det.obj_index);
            if let (Some(job), Some((views, settings))) = (job, &stage2) {
                let jh = JobHeader {
                    job_id,
                    seq,
                    scene_id: h.scene_id,
                    im_id: h.im_id,
                    obj_index: job.obj_index,
                    obj_id: job.obj_id,
                    score: job.score,
                    attempt: 1,
                    trace: d.trace,
                };
                job_id += 1;
                let mut r = PoseResult::for_job(&jh, 0);
                r.trace.mark(Point::WorkerIn);
                let scene = register(views, settings, &jh, &job.points, &mut r, || {});
                r.trace.mark(Point::WorkerOut);
                if cfg.refine.enabled {
                    r.trace.mark(Point::RefinerIn);
                    if let (true, Some(scene)) = (r.status == JobStatus::Found as u32, &scene) {
                        refine(views, &cfg.refine.icp, &mut r, &scene.fine);
                    }
                    r.trace.mark(Point::RefinerOut);
                }
                r.trace.mark(Point::SinkIn);
                rec.set_result(&r, &r.trace);
            }
            records.push(rec);
        }
        progress(&records[first..]);
        seq += 1;
    }
    Ok(Run {
        records,
        frames: seq as usize,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
