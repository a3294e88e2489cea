//! The pipeline in one process: the same stage functions and the same plan as the services
//! (frame selection, stage 1, the per-object rules with the cadence, stage 2, stage 3) called
//! in a loop, frame by frame, with no IPC. It yields the records the sink would write, so an
//! evaluation reads the same thing either way; poses equal a multi-process run's because each
//! job is a deterministic function of its points and the config (RANSAC and FGR streams are
//! seeded, independent of threads and workers). The `every_ms` cadence runs on this
//! process's clock, so only `every_n_frames` is reproducible between the two.

use std::collections::HashMap;
use std::time::Instant;

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_modeldb::PreparedViews;
use posepipe_registration::icp::{IcpParams, RegistrationResult};
use posepipe_registration::pipeline::{prepare_fine, refine_view, Fine, PrepareParams, Prepared};
use posepipe_registration::transform::{from_row_major, to_row_major};

use crate::classifier::known_instances;
use crate::classify::load_classifier;
use crate::crop::{cloud_of, JOB_STRIDE};
use crate::frame_source::{read_frame, Replay};
use crate::plan::{classify_and_plan, Cadence, FrameSelection, Rules};
use crate::record::{ObjectRecord, Tracked};
use crate::refiner::refine;
use crate::track::{Sighting, Step, Tracker, Why};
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
    let rules = Rules::of(cfg, known_instances(cfg)?)?;
    // Tracking schedules coarse registration itself: no cadence skips.
    let mut cadence = if cfg.track.enabled {
        Cadence::new(1, 0)
    } else {
        Cadence::new(cfg.coarse.every_n_frames, cfg.coarse.every_ms)
    };
    let mut tracker = Tracker::new(cfg.track.clone());
    let mut follower: Option<Follower> = None;
    let selection = FrameSelection::of(&cfg.source);
    let mut records = Vec::new();
    let mut payload = Vec::new();
    let (mut seq, mut job_id) = (0u64, 1u64);
    for i in selection.order(frames.len()) {
        if selection.enough(seq) {
            break;
        }
        let Ok(mut h) = read_frame(seq, frames[i], &mut payload) else {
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
        tracker.begin_frame(h.scene_id, seq);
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
                let coarse = || {
                    let mut r = PoseResult::for_job(&jh, 0);
                    r.trace.mark(Point::WorkerIn);
                    let scene = register(views, settings, &jh, &job.points, &mut r);
                    r.trace.mark(Point::WorkerOut);
                    if cfg.refine.enabled {
                        r.trace.mark(Point::RefinerIn);
                        if let (true, Some(scene)) = (r.status == JobStatus::Found as u32, &scene) {
                            refine(views, &cfg.refine.icp, &mut r, &scene.fine);
                        }
                        r.trace.mark(Point::RefinerOut);
                    }
                    r.trace.mark(Point::SinkIn);
                    r
                };
                if !cfg.track.enabled {
                    let r = coarse();
                    rec.set_result(&r, &r.trace);
                } else {
                    let follower =
                        follower.get_or_insert_with(|| Follower::new(views, settings, cfg));
                    let (r, tracked) =
                        track_object(&mut tracker, follower, &jh, det, &job.points, coarse);
                    rec.set_result(&r, &r.trace);
                    if let Some(res) = rec.result.as_mut() {
                        res.tracking = Some(tracked);
                    }
                }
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

/// What following a track by ICP needs, set up once per run: the stored views, the scene
/// preparation, the damped ICP and (with `track.merged_views`) each instance's merged model,
/// built the first time it is followed.
struct Follower<'a> {
    views: &'a PreparedViews,
    prepare: &'a PrepareParams,
    icp: IcpParams,
    merged_views: bool,
    merged: HashMap<u32, Prepared>,
}

impl<'a> Follower<'a> {
    fn new(views: &'a PreparedViews, settings: &'a CoarseSettings, cfg: &Config) -> Follower<'a> {
        Follower {
            views,
            prepare: &settings.prepare,
            icp: IcpParams {
                damping: cfg.track.icp_damping,
                ..cfg.refine.icp
            },
            merged_views: cfg.track.merged_views,
            merged: HashMap::new(),
        }
    }

    /// The model a track of `obj_id` follows: its chosen view, or every view merged.
    fn model(&mut self, obj_id: u32, view_index: u32) -> Result<&Prepared, String> {
        if !self.merged_views {
            return self
                .views
                .view(obj_id, view_index as usize)
                .ok_or_else(|| format!("view {view_index} of instance {obj_id} is not stored"));
        }
        let views = self
            .views
            .views(obj_id)
            .ok_or_else(|| format!("instance {obj_id} is not stored"))?;
        let voxel_m = self.prepare.voxel_m / 2.0;
        Ok(self
            .merged
            .entry(obj_id)
            .or_insert_with(|| merged(views, voxel_m)))
    }

    /// ICP of the track's model against the scene crop from `start`, filling `r` as the
    /// refiner would.
    fn follow(
        &mut self,
        r: &mut PoseResult,
        view_index: u32,
        points: &[f32],
        start: &nalgebra::Matrix4<f64>,
    ) -> Result<RegistrationResult, String> {
        r.trace.mark(Point::WorkerIn);
        let t = now_ns();
        let (fine, _) = prepare_fine(&cloud_of(points), self.prepare).map_err(|e| e.to_string())?;
        let scene = Fine::new(fine);
        r.prepare_ns = now_ns() - t;
        r.trace.mark(Point::WorkerOut);
        r.trace.mark(Point::RefinerIn);
        let t = now_ns();
        let icp = self.icp;
        let model = self.model(r.obj_id, view_index)?;
        let refined = refine_view(model, &scene, std::slice::from_ref(start), &icp)
            .map_err(|e| e.to_string())?;
        r.icp_ns = now_ns() - t;
        r.trace.mark(Point::RefinerOut);
        r.trace.mark(Point::SinkIn);
        let res = refined.result;
        r.status = JobStatus::Found as u32;
        r.view = view_index;
        r.refined = 1;
        r.icp_fitness = res.fitness as f32;
        r.icp_rmse = res.inlier_rmse as f32;
        r.camera_from_model = to_row_major(&res.target_from_source);
        Ok(res)
    }
}

/// One object with tracking on: ICP from its track's prediction when it has one (and no
/// check is due), else (or when that lost it) `coarse`; the track follows the result.
fn track_object(
    tracker: &mut Tracker,
    follower: &mut Follower,
    jh: &JobHeader,
    det: &Detection,
    points: &[f32],
    coarse: impl Fn() -> PoseResult,
) -> (PoseResult, Tracked) {
    let n = (points.len() / JOB_STRIDE).max(1) as f64;
    let mut centroid = [0.0f64; 3];
    for p in points.chunks_exact(JOB_STRIDE) {
        for k in 0..3 {
            centroid[k] += p[k] as f64 / n;
        }
    }
    let s = Sighting {
        obj_id: jh.obj_id,
        gt_obj_id: det.gt.obj_id,
        bbox: det.bbox,
        centroid,
    };
    let seq = jh.seq;
    let (track, why, lost_reason) = match tracker.step(&s, seq) {
        Step::Follow { track, start } => {
            let mut r = PoseResult::for_job(jh, 0);
            let view_index = tracker.tracks[track].view;
            match follower.follow(&mut r, view_index, points, &start) {
                Ok(result) => match tracker.lost(&start, &result) {
                    None => {
                        let pose = result.target_from_source;
                        tracker.update(Some(track), &s, pose, view_index, seq, false);
                        return (r, Tracked::Tracked);
                    }
                    Some(why) => (Some(track), Why::Lost, why),
                },
                Err(e) => (Some(track), Why::Lost, format!("track lost: {e}")),
            }
        }
        Step::Coarse { track, why } => (track, why, String::new()),
    };
    let mut r = coarse();
    let found = r.status == JobStatus::Found as u32;
    if found {
        let pose = from_row_major(&r.camera_from_model);
        tracker.update(track, &s, pose, r.view, seq, true);
    } else if let Some(t) = track {
        tracker.end(t);
    }
    let tracked = match (why, found) {
        (Why::New, _) => Tracked::New,
        (Why::Check, _) => Tracked::Check,
        (Why::Lost, true) => Tracked::Recovered,
        (Why::Lost, false) => {
            r.set_reason(&format!("{lost_reason}; coarse did not recover it"));
            Tracked::Lost
        }
    };
    (r, tracked)
}

/// Every stored view of an instance in its model frame, merged on a voxel grid: the whole
/// model as the views saw it (no keypoints or features: ICP needs points only).
fn merged(views: &[Prepared], voxel_m: f64) -> Prepared {
    let mut points = Vec::new();
    let mut colors = Vec::new();
    for v in views {
        points.extend_from_slice(&v.fine.points);
        match &v.fine.colors {
            Some(c) => colors.extend_from_slice(c),
            None => colors.extend(std::iter::repeat_n([128u8; 3], v.fine.points.len())),
        }
    }
    let mut cloud = posepipe_cloud::PointCloud::from_points(points);
    cloud.colors = Some(colors);
    let cloud = posepipe_registration::downsample::voxel_down_sample(&cloud, voxel_m);
    Prepared::from_parts(
        cloud,
        Vec::new(),
        posepipe_cloud::Descriptors {
            name: String::new(),
            dim: 0,
            values: Vec::new(),
        },
    )
}
