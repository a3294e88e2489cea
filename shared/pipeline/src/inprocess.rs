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
use posepipe_registration::transform::from_row_major;

use crate::classifier::rules_db;
use crate::frame_source::{read_frame, Replay};
use crate::StageError;
use posepipe_config::record::ObjectRecord;
use posepipe_config::Config;
use posepipe_stages::classify::load_classifier;
use posepipe_stages::coarse::{register, CoarseSettings};
use posepipe_stages::follow::Follower;
use posepipe_stages::plan::{classify_and_plan, Cadence, FrameSelection, Rules};
use posepipe_stages::refine::refine_coarse;
use posepipe_stages::track::{react, sighting, AfterLoss, Labels, Step, Tracker, Why};

use crate::messages::{
    coarse_result, finish_tracked_coarse, followed_result, refined_result, tracked_job,
    waiting_result,
};

/// What an in-process run did.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// One per object of every frame, in replay order.
    pub records: Vec<ObjectRecord>,
    pub frames: usize,
    /// From the first frame read to the last one's records (loading models excluded).
    pub wall_s: f64,
}

/// Runs the config's frames (as the frame-source would send them; `loops = 0` never ends)
/// through the enabled stages; `progress` hears each frame's records as they are made. Frames
/// are read (PNG decoding) on a thread of their own, one or two ahead, as the frame-source
/// process would; everything else runs in order on this one.
pub fn run(cfg: &Config, mut progress: impl FnMut(&[ObjectRecord])) -> Result<Run, StageError> {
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
    let rules = Rules::of(cfg, rules_db(cfg)?.as_ref())?;
    let mut cadence = Cadence::of(cfg);
    let (mut tracker, mut labels) = posepipe_stages::track::of(cfg, rules.target);
    let mut follower: Option<Follower> = None;
    let selection = FrameSelection::of(&cfg.source);
    let mut records = Vec::new();
    let (mut seq, mut job_id) = (0u64, 1u64);
    let started = Instant::now();
    std::thread::scope(|scope| -> Result<(), StageError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(2);
        let frames = &frames;
        scope.spawn(move || {
            let mut sent = 0u64;
            for i in selection.order(frames.len()) {
                if selection.enough(sent) {
                    break;
                }
                let mut payload = Vec::new();
                let Ok(h) = read_frame(sent, frames[i], &mut payload) else {
                    continue;
                };
                if tx.send((h, payload)).is_err() {
                    break; // the stages stopped
                }
                sent += 1;
            }
        });
        for (mut h, payload) in rx {
            h.trace.mark(Point::Capture);
            h.trace.mark(Point::ClassifierIn);
            let plan = classify_and_plan(
                classifier.as_mut(),
                labels.as_mut(),
                &cfg.detector,
                &h,
                &payload,
                &rules,
                &mut cadence,
            )?;
            let mut d = plan.detections;
            d.trace.mark(Point::ClassifierOut);
            let first = records.len();
            tracker.begin_frame(h.scene_id, seq);
            let mut jobs = plan.jobs.into_iter().peekable();
            for det in d.objects() {
                let mut rec = ObjectRecord::detection(&d, det, &d.trace);
                let job = jobs.next_if(|j| j.obj_index == det.obj_index);
                if let (Some(job), Some((views, settings))) = (job, &stage2) {
                    let jh = JobHeader {
                        job_id,
                        attempt: 1,
                        ..job.header(seq, &h, d.trace)
                    };
                    job_id += 1;
                    let coarse = |jh: &JobHeader| {
                        let mut r = PoseResult::for_job(jh, 0);
                        r.trace.mark(Point::WorkerIn);
                        let outcome = register(views, settings, jh, &job.points);
                        let mut r = coarse_result(&outcome, r);
                        r.trace.mark(Point::WorkerOut);
                        if cfg.refine.enabled {
                            r.trace.mark(Point::RefinerIn);
                            if let Some(scene) = &outcome.scene {
                                r = refined_result(&refine_coarse(views, cfg, &r, &scene.fine), r);
                            }
                            r.trace.mark(Point::RefinerOut);
                        }
                        r.trace.mark(Point::SinkIn);
                        r
                    };
                    let r = if cfg.track.enabled {
                        let follower = follower
                            .get_or_insert_with(|| Follower::new(views, &settings.prepare, cfg));
                        let labels = labels.as_mut();
                        track_object(
                            &mut tracker,
                            labels,
                            follower,
                            &jh,
                            det,
                            &job.points,
                            coarse,
                        )
                    } else {
                        coarse(&jh)
                    };
                    rec.set_result(&r, &r.trace);
                }
                records.push(rec);
            }
            progress(&records[first..]);
            seq += 1;
        }
        Ok(())
    })?;
    Ok(Run {
        records,
        frames: seq as usize,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// One object with tracking on: ICP from its track's prediction when it has one (and no
/// check is due), else (or when that lost it) `coarse`; the track follows the result. A loss
/// or a coarse miss doubts the box's stage-1 label.
fn track_object(
    tracker: &mut Tracker,
    mut labels: Option<&mut Labels>,
    follower: &mut Follower,
    jh: &JobHeader,
    det: &Detection,
    points: &[f32],
    coarse: impl Fn(&JobHeader) -> PoseResult,
) -> PoseResult {
    let s = sighting(jh.obj_id, det, points);
    let seq = jh.seq;
    let step = tracker.step(&s, seq);
    let (track, why) = match step {
        Step::Follow { track, view, start } => {
            let followed = follower.follow(jh.obj_id, view, &start, points, jh.intrinsics);
            let mut r = followed_result(&followed, &tracked_job(jh, &step));
            match followed.pose() {
                Ok(pose) => {
                    react::followed(tracker, track, seq, pose, view);
                    r.trace.mark(Point::SinkIn);
                    return r;
                }
                Err(why) => {
                    tracing::debug!("frame {seq} track {track}: lost ({why})");
                    match react::lost(tracker, labels.as_deref_mut(), track, seq) {
                        AfterLoss::Recover => (track, Why::Lost),
                        AfterLoss::Suspended { retry_seq } => {
                            return waiting_result(jh, track, Tracked::Suspended, retry_seq)
                        }
                    }
                }
            }
        }
        Step::Coarse { track, why, .. } => (track, why),
        // The first coarse result is known at once here: only a track it ended could wait.
        Step::Awaiting { track } => (track, Why::New),
        Step::Deferred { track, retry_seq } => {
            react::deferred(tracker, labels, track);
            return waiting_result(jh, track, Tracked::Deferred, retry_seq);
        }
    };
    let prior = match step {
        Step::Coarse { prior, .. } => prior,
        _ => None,
    };
    let (r, found) = finish_tracked_coarse(coarse(&tracked_job(
        jh,
        &Step::Coarse { track, why, prior },
    )));
    let found = found.then(|| (from_row_major(&r.camera_from_model), r.view));
    react::coarse(tracker, labels, track, seq, found);
    r
}
