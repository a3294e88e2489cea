//! classifier: stage 1 on every frame, the per-object plan, and the job dispatcher of stage 2.
//!
//! Per frame: the carried boxes are classified ([`crate::classify`]), every object gets its
//! state from [`crate::plan::plan_frame`], and the frame's [`Detections`] go to the sink.
//! Objects to register become jobs of the [`Dispatcher`], which sends each to exactly one
//! worker and retries or fails the jobs of workers that are gone; failures go to the sink on
//! the `failed` service. New frames wait while jobs pile up (the frame queue then applies its
//! policy).

use std::collections::{HashMap, HashSet};

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::node::SliceOutput;
use posepipe_ipc::{topics, Flow, Node};

use crate::classify::load_classifier;
use crate::dispatch::Dispatcher;
use crate::plan::{classify_and_plan, Cadence, Rules};
use crate::{Config, StageError};

fn pid_alive(pid: u32) -> bool {
    // SAFETY: kill with signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

/// The instances the config's database has views of (`None` without coarse registration).
pub fn known_instances(cfg: &Config) -> Result<Option<HashSet<u32>>, StageError> {
    if !cfg.coarse.enabled {
        return Ok(None);
    }
    let db = posepipe_modeldb::format::load(&cfg.coarse.db)?;
    Ok(Some(db.objects.iter().map(|o| o.id).collect()))
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "classifier")?;
    let mut classifier = load_classifier(cfg)?;
    let rules = Rules::of(cfg, known_instances(cfg)?)?;
    let mut cadence = Cadence::new(cfg.coarse.every_n_frames, cfg.coarse.every_ms);
    let q = &cfg.queues;
    let frames = node.input(&topics::frames(q.frames))?;
    let detections = node.output(&topics::detections(q.detections))?;
    let coarse_on = cfg.coarse.enabled;
    let (heartbeats, done, failed) = if coarse_on {
        (
            Some(node.input(&topics::heartbeats())?),
            Some(node.input(&topics::done())?),
            Some(node.output(&topics::failed())?),
        )
    } else {
        (None, None, None)
    };
    let mut job_outputs: HashMap<u32, SliceOutput<JobHeader, f32>> = HashMap::new();
    let mut dispatcher = Dispatcher::new(
        cfg.supervise.worker_timeout_ms.saturating_mul(1_000_000),
        q.jobs.depth,
    );
    let (mut expected_seq, mut refused_before) = (0u64, 0u64);

    node.run(|stopping| {
        if stopping {
            return Ok::<_, StageError>(Flow::Done);
        }
        let mut busy = false;
        if let (Some(hb), Some(done), Some(failed)) = (&heartbeats, &done, &failed) {
            // Completions first: a job whose result is already on its way is done, even if
            // its worker died right after sending it.
            while let Some(d) = done.recv()? {
                dispatcher.done(d.job_id);
                busy = true;
            }
            let mut gave_up = Vec::new();
            while let Some(b) = hb.recv()? {
                gave_up.extend(dispatcher.heartbeat(&b, now_ns()));
            }
            gave_up.extend(dispatcher.tick(now_ns(), pid_alive));
            for r in gave_up {
                failed.send(r)?;
                busy = true;
            }
            while let Some(a) = dispatcher.next_assignment() {
                let out = match job_outputs.entry(a.worker) {
                    std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                    std::collections::hash_map::Entry::Vacant(e) => {
                        e.insert(node.output(&topics::jobs(a.worker, q.jobs))?)
                    }
                };
                let mut h = a.header;
                h.trace.mark(Point::ClassifierOut);
                out.send(h, dispatcher.points(h.job_id))?;
                busy = true;
            }
        }
        if dispatcher.backlogged() {
            return Ok(Flow::Busy);
        }
        let Some(sample) = frames.recv()? else {
            return Ok(if busy { Flow::Busy } else { Flow::Idle });
        };
        let mut h = *sample.header();
        h.trace.mark(Point::ClassifierIn);
        // A sequence gap is frames the queue dropped, less those refused as invalid (the
        // node counted those; the frame's size was checked against its payload there).
        let refused = node.refused_on("frames");
        let dropped = h
            .seq
            .saturating_sub(expected_seq)
            .saturating_sub(refused - refused_before);
        (expected_seq, refused_before) = (h.seq.saturating_add(1), refused);
        let bytes = sample.payload();
        let plan = classify_and_plan(
            classifier.as_mut(),
            &cfg.detector,
            &h,
            bytes,
            &rules,
            &mut cadence,
        )?;
        let mut d = plan.detections;
        d.frames_dropped_before = dropped;
        for job in plan.jobs {
            let header = JobHeader {
                seq: h.seq,
                scene_id: h.scene_id,
                im_id: h.im_id,
                obj_index: job.obj_index,
                obj_id: job.obj_id,
                score: job.score,
                trace: h.trace,
                ..Default::default()
            };
            dispatcher.submit(header, job.points);
        }
        d.trace.mark(Point::ClassifierOut);
        detections.send(d)?;
        Ok(Flow::Busy)
    })?;
    crate::report::write(cfg, &node, "classifier")
}
