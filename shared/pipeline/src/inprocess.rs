//! The pipeline in one process: the stage functions the services run (frame message, stage 1
//! prediction, box points, coarse registration, ICP) called in a loop, frame by frame, with no
//! IPC and no cadence (every object with enough points is registered). It yields the records
//! the sink would write, so an evaluation reads the same thing either way; poses are equal to
//! a multi-process run's because each job is a deterministic function of its points and the
//! config (RANSAC streams are seeded per hypothesis, independent of threads and workers).

use std::time::Instant;

use posepipe_datasets::bop::Dataset;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;

use crate::classifier::{box_points, load_classifier, predict, MIN_BOX_POINTS};
use crate::frame_source::frame_message;
use crate::record::ObjectRecord;
use crate::refiner::{refine, refine_params};
use crate::worker::{register, register_params, Views};
use crate::{Config, StageError};

/// What an in-process run did.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// One per object of every frame, in replay order.
    pub records: Vec<ObjectRecord>,
    pub frames: usize,
    pub wall_s: f64,
}

/// Runs the config's split once (from `start_frame`, at most `max_frames`) through the enabled
/// stages; `progress` hears each frame's records as they are made.
pub fn run(cfg: &Config, mut progress: impl FnMut(&[ObjectRecord])) -> Result<Run, StageError> {
    let started = Instant::now();
    let ds = Dataset::open(&cfg.source.dataset)?;
    let mut classifier = load_classifier(cfg)?;
    let views = if cfg.coarse.enabled {
        Some(Views::load(cfg)?)
    } else {
        None
    };
    let coarse_params = register_params(cfg);
    let fine_params = refine_params(cfg);
    let stages = crate::stage_bits(cfg);
    let mut records = Vec::new();
    let mut payload = Vec::new();
    let mut seq = 0u64;
    let mut job_id = 1u64;
    let limit = match cfg.source.max_frames {
        0 => usize::MAX,
        n => n,
    };
    let mut position = 0usize;
    for sid in ds.scene_ids(&cfg.source.split)? {
        let scene = ds.scene(&cfg.source.split, sid)?;
        for (&im, frame) in &scene.frames {
            position += 1;
            if position <= cfg.source.start_frame || seq as usize >= limit {
                continue;
            }
            let Some(mut h) = frame_message(seq, &scene, im, frame, &mut payload)? else {
                continue;
            };
            h.trace.mark(Point::Capture);
            h.trace.mark(Point::ClassifierIn);
            let (rgb_bytes, depth) = payload.split_at(h.width as usize * h.height as usize * 3);
            let t0 = now_ns();
            let predictions = predict(classifier.as_mut(), &h, rgb_bytes)?;
            let count = h.gt_count as usize;
            let mut d = Detections {
                seq,
                scene_id: h.scene_id,
                im_id: h.im_id,
                stages,
                count: count as u32,
                classify_ns: now_ns() - t0,
                ..Default::default()
            };
            h.trace.mark(Point::ClassifierOut);
            d.trace = h.trace;
            let first = records.len();
            for (i, (g, p)) in h.gt[..count].iter().zip(predictions).enumerate() {
                let mut det = Detection {
                    obj_index: i as u32,
                    gt: *g,
                    ..Default::default()
                };
                let mut job = None;
                match (p, &views) {
                    (None, _) => det.state = ObjectState::BadBox as u32,
                    (Some((id, score)), None) => {
                        (det.obj_id, det.score) = (id, score);
                        det.state = ObjectState::ClassifiedOnly as u32;
                    }
                    (Some((id, score)), Some(_)) => {
                        (det.obj_id, det.score) = (id, score);
                        let points = box_points(&h, depth, g.bbox);
                        if points.len() / 3 < MIN_BOX_POINTS {
                            det.state = ObjectState::NoPoints as u32;
                        } else {
                            det.state = ObjectState::Dispatched as u32;
                            job = Some(points);
                        }
                    }
                }
                d.objects[i] = det;
                let mut rec = ObjectRecord::detection(&d, &det, &d.trace);
                if let (Some(points), Some(views)) = (job, &views) {
                    let jh = JobHeader {
                        job_id,
                        seq,
                        scene_id: h.scene_id,
                        im_id: h.im_id,
                        obj_index: i as u32,
                        obj_id: det.obj_id,
                        score: det.score,
                        attempt: 1,
                        trace: d.trace,
                    };
                    job_id += 1;
                    let mut r = PoseResult::for_job(&jh, 0);
                    r.trace.mark(Point::WorkerIn);
                    register(views, &coarse_params, &jh, &points, &mut r, || {});
                    r.trace.mark(Point::WorkerOut);
                    if cfg.refine.enabled {
                        r.trace.mark(Point::RefinerIn);
                        if r.status == JobStatus::Found as u32 {
                            refine(views, &fine_params, &mut r, &points);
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
    }
    Ok(Run {
        records,
        frames: seq as usize,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
