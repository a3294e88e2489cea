//! classifier: stage 1 on every frame, then the job dispatcher of stage 2.
//!
//! Per frame: the objects' boxes (ground-truth boxes, the paper's protocol) are classified
//! (crop, CNN, logistic regression) or, with the classifier disabled, take the ground-truth
//! instance. With coarse registration enabled each object, unless the cadence says its
//! object (predicted instance and its index in the frame) was registered too recently,
//! becomes a job: the scene points in its box go to
//! exactly one worker, the live worker with the fewest unfinished jobs. Workers announce
//! themselves by heartbeat; a worker that stops (its process is gone, or silent for
//! `worker_timeout_ms`) has its unfinished jobs sent again to another worker once, after
//! which they are reported failed. Every object of every frame goes to the sink in a
//! [`Detections`] message with its state, so the sink can account for each exactly once.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use posepipe_cloud::rgbd::RgbImage;
use posepipe_ipc::bus::{
    publisher, recv_err, send_err, send_slice, slice_publisher, subscriber, Bus, Ipc,
    HEARTBEAT_QUEUE,
};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_vision::{Classifier, PixelBox};

use crate::{Config, StageError};

/// Initial capacity (floats) of a job's point slice; it grows by powers of two.
pub const JOB_SLICE_LEN: usize = 30_000;

/// Fewest scene points in a box worth registering.
pub const MIN_BOX_POINTS: usize = 100;

/// Scene points (camera frame, metres) inside a box of a frame's depth.
pub fn box_points(h: &FrameHeader, depth: &[u8], bbox: [i32; 4]) -> Vec<f32> {
    let (w, hh) = (h.width as i32, h.height as i32);
    let [fx, fy, cx, cy] = h.intrinsics;
    let [x, y, bw, bh] = bbox;
    let mut out = Vec::new();
    for r in y.max(0)..(y + bh).min(hh) {
        for c in x.max(0)..(x + bw).min(w) {
            let i = (r * w + c) as usize * 2;
            let d = u16::from_le_bytes([depth[i], depth[i + 1]]);
            if d == 0 {
                continue;
            }
            let z = d as f32 * h.depth_scale_m;
            out.extend_from_slice(&[(c as f32 - cx) * z / fx, (r as f32 - cy) * z / fy, z]);
        }
    }
    out
}

/// The config's classifier, or `None` when stage 1 is disabled.
pub fn load_classifier(cfg: &Config) -> Result<Option<Classifier>, StageError> {
    if !cfg.classifier.enabled {
        return Ok(None);
    }
    Ok(Some(Classifier::load(
        &cfg.classifier.model,
        cfg.classifier.threads,
    )?))
}

/// Stage 1 of a frame: per ground-truth box of the header, the predicted instance and its
/// probability (`None`: the box could not be cropped), or the ground-truth instance with
/// probability 1 when there is no classifier.
pub fn predict(
    classifier: Option<&mut Classifier>,
    h: &FrameHeader,
    rgb_bytes: &[u8],
) -> Result<Vec<Option<(u32, f32)>>, StageError> {
    let gt = &h.gt[..h.gt_count as usize];
    let Some(c) = classifier else {
        return Ok(gt.iter().map(|g| Some((g.obj_id, 1.0))).collect());
    };
    let boxes: Vec<PixelBox> = gt
        .iter()
        .map(|g| {
            PixelBox::new(
                g.bbox[0] as i64,
                g.bbox[1] as i64,
                g.bbox[2] as i64,
                g.bbox[3] as i64,
            )
        })
        .collect();
    let image = RgbImage {
        width: h.width,
        height: h.height,
        data: rgb_bytes
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect(),
    };
    Ok(c.classify(&image, &boxes)?
        .into_iter()
        .map(|p| {
            p.ok().map(|p| {
                let (cls, score) = p.best();
                (c.label(cls).parse::<u32>().unwrap_or(0), score as f32)
            })
        })
        .collect())
}

struct WorkerState {
    pid: u32,
    last_ns: u64,
    leaving: bool,
    publisher: Option<Publisher<Ipc, [f32], JobHeader>>,
    outstanding: Vec<u64>,
}

struct Job {
    header: JobHeader,
    points: Vec<f32>,
    worker: Option<u32>,
}

fn pid_alive(pid: u32) -> bool {
    // SAFETY: kill with signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let bus = Bus::new(&cfg.run, "classifier")?;
    let mut classifier = load_classifier(cfg)?;
    let frames_topic = bus.topic("frames");
    let q = &cfg.queues;
    let frames = subscriber(&bus.frames(q.frames)?, q.frames)?;
    let det_topic = bus.topic("detections");
    let detections = publisher(&bus.detections(q.detections)?, q.detections)?;
    let coarse_on = cfg.coarse.enabled;
    let coarse_topic = bus.topic("coarse");
    let (heartbeats, done, failed) = if coarse_on {
        let hb = subscriber(&bus.heartbeats()?, HEARTBEAT_QUEUE)?;
        let done = subscriber(&bus.coarse(q.coarse)?, q.coarse)?;
        // Failed jobs go where worker results go, so they reach the sink the same way.
        let failed = slice_publisher(&bus.coarse(q.coarse)?, q.coarse, 1)?;
        (Some(hb), Some(done), Some(failed))
    } else {
        (None, None, None)
    };
    crate::ready("classifier");

    let stages = crate::stage_bits(cfg);
    let mut workers: BTreeMap<u32, WorkerState> = BTreeMap::new();
    let mut jobs: HashMap<u64, Job> = HashMap::new();
    let mut pending: VecDeque<u64> = VecDeque::new();
    let mut next_job = 1u64;
    let mut expected_seq = 0u64;
    // (predicted instance, object index in the frame) -> (seq, ns) of its last registration.
    let mut last_registered: HashMap<(u32, u32), (u64, u64)> = HashMap::new();
    let timeout_ns = cfg.supervise.worker_timeout_ms * 1_000_000;
    let max_per_worker = cfg.queues.jobs.depth;

    loop {
        let mut idle = true;
        // Worker liveness and completions.
        if let (Some(hb), Some(done)) = (&heartbeats, &done) {
            // Completions first: a job whose result is already queued is done, even if its
            // worker died right after sending it.
            while let Some(s) = done.receive().map_err(|e| recv_err(&coarse_topic, e))? {
                let r = s.user_header();
                if let Some(job) = jobs.remove(&r.job_id) {
                    if let Some(w) = job.worker.and_then(|w| workers.get_mut(&w)) {
                        w.outstanding.retain(|j| *j != r.job_id);
                    }
                }
                idle = false;
            }
            while let Some(s) = hb.receive().map_err(|e| recv_err("heartbeats", e))? {
                let b = *s.payload();
                let w = workers.entry(b.worker).or_insert_with(|| {
                    tracing::info!("worker {} (pid {}) joined", b.worker, b.pid);
                    WorkerState {
                        pid: b.pid,
                        last_ns: 0,
                        leaving: false,
                        publisher: None,
                        outstanding: Vec::new(),
                    }
                });
                if w.pid != b.pid {
                    // Same id, new process: the old one is gone; its jobs are retried below.
                    tracing::info!("worker {} restarted (pid {} -> {})", b.worker, w.pid, b.pid);
                    let lost = std::mem::take(&mut w.outstanding);
                    w.pid = b.pid;
                    w.publisher = None;
                    requeue(
                        &mut jobs,
                        &mut pending,
                        lost,
                        b.worker,
                        failed.as_ref(),
                        &coarse_topic,
                    )?;
                }
                w.last_ns = b.t_ns;
                w.leaving = b.leaving != 0;
            }
            let now = now_ns();
            let dead: Vec<u32> = workers
                .iter()
                .filter(|(_, w)| !pid_alive(w.pid) || now.saturating_sub(w.last_ns) > timeout_ns)
                .map(|(id, _)| *id)
                .collect();
            for id in dead {
                let w = workers.remove(&id).expect("listed");
                tracing::warn!(
                    "worker {id} (pid {}) is gone; {} unfinished jobs",
                    w.pid,
                    w.outstanding.len()
                );
                requeue(
                    &mut jobs,
                    &mut pending,
                    w.outstanding,
                    id,
                    failed.as_ref(),
                    &coarse_topic,
                )?;
            }
            // Dispatch: least-loaded live worker with room.
            while let Some(&job_id) = pending.front() {
                let Some((&wid, _)) = workers
                    .iter()
                    .filter(|(_, w)| !w.leaving && w.outstanding.len() < max_per_worker)
                    .min_by_key(|(id, w)| (w.outstanding.len(), **id))
                else {
                    break;
                };
                pending.pop_front();
                // A retried job whose first worker answered after all is done already.
                if !jobs.contains_key(&job_id) {
                    continue;
                }
                let w = workers.get_mut(&wid).expect("chosen");
                if w.publisher.is_none() {
                    w.publisher = Some(slice_publisher(
                        &bus.jobs(wid, q.jobs)?,
                        q.jobs,
                        JOB_SLICE_LEN,
                    )?);
                }
                let job = jobs.get_mut(&job_id).expect("pending jobs exist");
                job.worker = Some(wid);
                job.header.trace.mark(Point::ClassifierOut);
                let topic = bus.topic(&format!("jobs/{wid}"));
                send_slice(
                    w.publisher.as_ref().expect("set"),
                    &topic,
                    job.header,
                    &job.points,
                )?;
                w.outstanding.push(job_id);
                idle = false;
            }
        }

        // New frames, unless jobs are piling up (then the frame queue applies its policy).
        let backlog = pending.len() > 4 * workers.len().max(1);
        if !backlog {
            if let Some(sample) = frames.receive().map_err(|e| recv_err(&frames_topic, e))? {
                idle = false;
                let mut h = *sample.user_header();
                h.trace.mark(Point::ClassifierIn);
                let dropped = h.seq.saturating_sub(expected_seq);
                expected_seq = h.seq + 1;
                let t0 = now_ns();
                let bytes = sample.payload();
                let n = h.width as usize * h.height as usize;
                if bytes.len() != n * 5 {
                    tracing::error!(
                        "frame {}: {} bytes, expected {}; skipped",
                        h.seq,
                        bytes.len(),
                        n * 5
                    );
                    continue;
                }
                let (rgb_bytes, depth) = bytes.split_at(n * 3);
                let mut d = Detections {
                    seq: h.seq,
                    scene_id: h.scene_id,
                    im_id: h.im_id,
                    stages,
                    frames_dropped_before: dropped,
                    ..Default::default()
                };
                let count = h.gt_count as usize;
                d.count = count as u32;
                let predictions = predict(classifier.as_mut(), &h, rgb_bytes)?;
                d.classify_ns = now_ns() - t0;
                let now = now_ns();
                for (i, (g, p)) in h.gt[..count].iter().zip(predictions).enumerate() {
                    let det = &mut d.objects[i];
                    det.obj_index = i as u32;
                    det.gt = *g;
                    let Some((obj_id, score)) = p else {
                        det.state = ObjectState::BadBox as u32;
                        continue;
                    };
                    det.obj_id = obj_id;
                    det.score = score;
                    if !coarse_on {
                        det.state = ObjectState::ClassifiedOnly as u32;
                        continue;
                    }
                    if let Some(&(seq, t)) = last_registered.get(&(obj_id, i as u32)) {
                        let frames_ok = h.seq >= seq + cfg.coarse.every_n_frames.max(1);
                        let time_ok = now.saturating_sub(t) >= cfg.coarse.every_ms * 1_000_000;
                        if !(frames_ok && time_ok) {
                            det.state = ObjectState::SkippedCadence as u32;
                            continue;
                        }
                    }
                    let points = box_points(&h, depth, g.bbox);
                    if points.len() / 3 < MIN_BOX_POINTS {
                        det.state = ObjectState::NoPoints as u32;
                        continue;
                    }
                    last_registered.insert((obj_id, i as u32), (h.seq, now));
                    det.state = ObjectState::Dispatched as u32;
                    let header = JobHeader {
                        job_id: next_job,
                        seq: h.seq,
                        scene_id: h.scene_id,
                        im_id: h.im_id,
                        obj_index: i as u32,
                        obj_id,
                        score,
                        attempt: 1,
                        trace: h.trace,
                    };
                    jobs.insert(
                        next_job,
                        Job {
                            header,
                            points,
                            worker: None,
                        },
                    );
                    pending.push_back(next_job);
                    next_job += 1;
                }
                d.trace = h.trace;
                d.trace.mark(Point::ClassifierOut);
                detections
                    .send_copy(d)
                    .map_err(|e| send_err(&det_topic, e))?;
            }
        }
        if !bus.tick(if idle {
            Duration::from_micros(500)
        } else {
            Duration::ZERO
        }) {
            break;
        }
    }
    Ok(())
}

/// Jobs of a worker that is gone: sent again once, then reported failed.
fn requeue(
    jobs: &mut HashMap<u64, Job>,
    pending: &mut VecDeque<u64>,
    lost: Vec<u64>,
    worker: u32,
    failed: Option<&Publisher<Ipc, [f32], PoseResult>>,
    topic: &str,
) -> Result<(), StageError> {
    for job_id in lost {
        let Some(job) = jobs.get_mut(&job_id) else {
            continue;
        };
        if job.header.attempt < 2 {
            job.header.attempt += 1;
            job.worker = None;
            pending.push_front(job_id);
            tracing::info!("job {job_id} of dead worker {worker}: retrying");
        } else {
            let job = jobs.remove(&job_id).expect("present");
            let h = job.header;
            let mut r = PoseResult {
                status: JobStatus::Failed as u32,
                ..PoseResult::for_job(&h, worker)
            };
            r.set_reason(&format!(
                "worker {worker} died on attempt {} of 2",
                h.attempt
            ));
            if let Some(p) = failed {
                send_slice(p, topic, r, &[])?;
            }
        }
    }
    Ok(())
}
