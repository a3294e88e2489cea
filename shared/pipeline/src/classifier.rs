//! classifier: stage 1 on every frame, the per-object plan, and the job dispatcher of stage 2.
//!
//! Per frame: the carried boxes are classified ([`crate::classify`]), every object gets its
//! state from [`crate::plan::plan_frame`], and the frame's [`Detections`] go to the sink.
//! Objects to register become jobs of the [`Dispatcher`], which sends each to exactly one
//! worker and retries or fails the jobs of workers that are gone; failures go to the sink on
//! the `failed` service. New frames wait while jobs pile up (the frame queue then applies its
//! policy).
//!
//! With tracking it owns the tracks ([`Tracker`]): a dispatched object whose track has a pose
//! goes to the refiner on `follow` (ICP from the prediction) instead of a worker; the
//! refiner's `tracks` feedback brings each track's newest pose, a loss (its points then go to
//! a worker for a coarse recovery, as in one process) or a coarse outcome. Boxes continuing
//! labelled ones skip stage 1 ([`Labels`]).

use std::collections::{HashMap, HashSet};

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::node::SliceOutput;
use posepipe_ipc::{topics, Flow, Node};
use posepipe_registration::transform::from_row_major;

use crate::classify::load_classifier;
use crate::dispatch::Dispatcher;
use crate::plan::{classify_and_plan, Cadence, Rules};
use crate::track::{
    doubt, finish_tracked_coarse, sighting, tracked_job, waiting_result, Step, Why,
};
use crate::{Config, StageError};

/// Follow jobs are numbered from here, apart from the dispatcher's.
const FOLLOW_IDS: u64 = 1 << 62;

fn pid_alive(pid: u32) -> bool {
    // SAFETY: kill with signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

/// The config's model database for the plan's rules (`None` without coarse registration).
pub fn rules_db(cfg: &Config) -> Result<Option<posepipe_modeldb::ModelDb>, StageError> {
    if !cfg.coarse.enabled {
        return Ok(None);
    }
    Ok(Some(posepipe_modeldb::format::load(&cfg.coarse.db)?))
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "classifier")?;
    let mut classifier = load_classifier(cfg)?;
    let rules = Rules::of(cfg, rules_db(cfg)?.as_ref())?;
    let tracking = cfg.track.enabled && cfg.coarse.enabled;
    let mut cadence = Cadence::of(cfg);
    let (mut tracker, mut labels) = crate::track::of(cfg, rules.target);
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
    let (follow, updates) = if tracking {
        (
            Some(node.output(&topics::follow(q.follow))?),
            Some(node.input(&topics::tracks())?),
        )
    } else {
        (None, None)
    };
    // Follows sent and not yet answered, by job id (a loss sends their points to a worker).
    let mut follows: HashMap<u64, (JobHeader, Vec<f32>)> = HashMap::new();
    let mut next_follow = FOLLOW_IDS;
    // Coarse jobs of tracks whose answer has not come back (for `track.wait_for_poses`).
    let mut coarse_out: HashSet<u64> = HashSet::new();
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
        if let Some(updates) = &updates {
            while let Some(u) = updates.recv()? {
                busy = true;
                tracing::debug!(
                    "track {} frame {}: outcome {} (job {})",
                    u.track_id,
                    u.seq,
                    u.outcome,
                    u.job_id
                );
                let pose = from_row_major(&u.camera_from_model);
                match TrackOutcome::from_u32(u.outcome) {
                    Some(TrackOutcome::Followed) => {
                        follows.remove(&u.job_id);
                        tracker.record(u.track_id, u.seq, pose, u.view, false);
                    }
                    Some(TrackOutcome::CoarseFound) => {
                        coarse_out.remove(&u.job_id);
                        tracker.record(u.track_id, u.seq, pose, u.view, true)
                    }
                    Some(TrackOutcome::CoarseNotFound) => {
                        coarse_out.remove(&u.job_id);
                        doubt(labels.as_mut(), tracker.fail(u.track_id, u.seq));
                    }
                    Some(TrackOutcome::Lost) => {
                        doubt(labels.as_mut(), tracker.get(u.track_id));
                        if let Some((h, points)) = follows.remove(&u.job_id) {
                            if tracker.lose(u.track_id, u.seq) {
                                let why = Step::Coarse {
                                    track: u.track_id,
                                    why: Why::Lost,
                                    prior: None,
                                };
                                let job = tracked_job(&h, &why);
                                coarse_out.insert(dispatcher.submit(job, points));
                            } else if let Some(failed) = &failed {
                                let t = tracker.get(u.track_id);
                                let retry = t.and_then(|t| t.retry_seq).unwrap_or(u.seq);
                                let r = waiting_result(&h, u.track_id, Tracked::Suspended, retry);
                                failed.send(r)?;
                            }
                        }
                    }
                    None => {} // refused by the input's validation already
                }
            }
        }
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
            for mut r in gave_up {
                if r.track_id != 0 {
                    finish_tracked_coarse(&mut r);
                    tracker.end(r.track_id);
                    coarse_out.remove(&r.job_id);
                }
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
        // Jobs pile up, or follows wait on the refiner (the next frame's starts would be
        // older), or (`wait_for_poses`) any track's answer is out: leave the frames queued.
        let waiting = cfg.track.wait_for_poses && !(follows.is_empty() && coarse_out.is_empty());
        if dispatcher.backlogged() || follows.len() >= q.follow.depth || waiting {
            // Idle unless this step did work: waiting must not take a core from the stages
            // it waits for.
            return Ok(if busy { Flow::Busy } else { Flow::Idle });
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
            labels.as_mut(),
            &cfg.detector,
            &h,
            bytes,
            &rules,
            &mut cadence,
        )?;
        let mut d = plan.detections;
        d.frames_dropped_before = dropped;
        if tracking {
            tracker.begin_frame(h.scene_id, h.seq);
        }
        for job in plan.jobs {
            let header = job.header(h.seq, h.scene_id, h.im_id, h.trace);
            let (Some(follow), Some(det)) = (&follow, d.objects.get(job.obj_index as usize)) else {
                dispatcher.submit(header, job.points);
                continue;
            };
            let step = tracker.step(&sighting(job.obj_id, det, &job.points), h.seq);
            match step {
                Step::Follow { .. } => {
                    let mut f = tracked_job(&header, &step);
                    (f.job_id, f.attempt) = (next_follow, 1);
                    next_follow += 1;
                    f.trace.mark(Point::ClassifierOut);
                    follow.send(f, &job.points)?;
                    follows.insert(f.job_id, (f, job.points));
                }
                Step::Coarse { .. } => {
                    coarse_out.insert(dispatcher.submit(tracked_job(&header, &step), job.points));
                }
                Step::Awaiting { .. } => {
                    d.objects[job.obj_index as usize].state = ObjectState::AwaitingTrack as u32
                }
                Step::Deferred { track, retry_seq } => {
                    // Waiting, its label stays in doubt: a new one retries at once.
                    doubt(labels.as_mut(), tracker.get(track));
                    if let Some(failed) = &failed {
                        let r = waiting_result(&header, track, Tracked::Deferred, retry_seq);
                        failed.send(r)?;
                    }
                }
            }
        }
        d.trace.mark(Point::ClassifierOut);
        detections.send(d)?;
        Ok(Flow::Busy)
    })?;
    crate::report::write(cfg, &node, "classifier")
}
