//! What the stages decided, as the messages the processes send: the one place an algorithm's
//! typed outcome (`posepipe_stages`) becomes a `PoseResult` or a `JobHeader`. The processes and
//! the in-process runner both call these, so both make the same records.

use posepipe_ipc::msg::*;
use posepipe_registration::transform::to_row_major;
use posepipe_stages::coarse::{CoarseOutcome, Verdict};
use posepipe_stages::follow::Followed;
use posepipe_stages::refine::{IcpPose, RefineOutcome};
use posepipe_stages::track::{coarse_outcome, Step};

/// Stage 2's result for a job: `r` (the job's [`PoseResult::for_job`]) with the outcome's
/// status, instance, view and pose.
pub fn coarse_result(o: &CoarseOutcome, mut r: PoseResult) -> PoseResult {
    r.prepare_ns = o.prepare_ns;
    r.coarse_ns = o.coarse_ns;
    if let Some(scene) = &o.scene {
        r.scene_keypoints = scene.keypoints.len() as u32;
    }
    match &o.verdict {
        Verdict::Found(f) => {
            (r.obj_id, r.score) = (f.obj_id, f.probability);
            r.status = JobStatus::Found as u32;
            r.view = f.view as u32;
            let c = &f.result.coarse;
            r.inliers = c.inliers as u32;
            r.correspondences = c.correspondences as u32;
            r.coarse_rmse = c.inlier_rmse as f32;
            if let Some(k) = &f.result.keypoint_fit {
                r.coarse_fitness = k.fitness as f32;
                r.coarse_dense_rmse = k.inlier_rmse as f32;
            }
            r.color_agreement = f.result.color_agreement.map_or(-1.0, |a| a as f32);
            r.camera_from_model = to_row_major(&f.result.target_from_source);
            let starts = c.starts();
            for (slot, t) in r.candidates.iter_mut().zip(&starts) {
                *slot = to_row_major(t);
            }
            r.candidate_count = starts.len().min(MAX_CANDIDATES) as u32;
        }
        Verdict::NotFound(why) => {
            r.status = JobStatus::NotFound as u32;
            r.set_reason(why);
        }
        Verdict::Failed(why) => {
            r.status = JobStatus::Failed as u32;
            r.set_reason(why);
        }
    }
    r
}

/// Stage 3's result: `coarse` (the coarse result) with the outcome's pose, view and status.
pub fn refined_result(o: &RefineOutcome, coarse: PoseResult) -> PoseResult {
    let with = |mut r: PoseResult, p: &IcpPose| {
        r.refined = 1;
        r.view = p.view;
        r.icp_fitness = p.fitness as f32;
        r.icp_rmse = p.inlier_rmse as f32;
        r.camera_from_model = to_row_major(&p.camera_from_model);
        r
    };
    let mut r = coarse;
    if let Some(why) = &o.failure {
        r.set_reason(why);
    }
    if let Some(p) = &o.refined {
        r = with(r, p);
        r.icp_start = p.start;
    }
    if let Some(p) = &o.confirmed {
        r = with(r, p);
        r.status = JobStatus::Found as u32;
        r.tracking = Tracked::Confirmed as u32;
        r.set_reason("");
    }
    r.icp_ns = o.icp_ns;
    r
}

/// A follow's result for job `jh` as the refiner sends it (`tracked`); after a loss it holds
/// what ICP gave, for the record.
pub fn followed_result(f: &Followed, jh: &JobHeader) -> PoseResult {
    let mut r = PoseResult::for_job(jh, 0);
    r.tracking = Tracked::Tracked as u32;
    r.trace.set(Point::WorkerIn, f.started_ns);
    if f.prepared_ns == 0 {
        return r;
    }
    r.prepare_ns = f.prepared_ns - f.started_ns;
    r.trace.set(Point::WorkerOut, f.prepared_ns);
    r.trace.set(Point::RefinerIn, f.prepared_ns);
    let Some(fit) = &f.fit else {
        return r;
    };
    r.icp_ns = f.finished_ns - f.prepared_ns;
    r.trace.set(Point::RefinerOut, f.finished_ns);
    r.status = JobStatus::Found as u32;
    r.view = f.view;
    r.refined = 1;
    r.icp_fitness = fit.fitness as f32;
    r.icp_rmse = fit.inlier_rmse as f32;
    r.camera_from_model = to_row_major(&fit.target_from_source);
    r
}

/// The job header of a tracker step: a follow carries the track's view and start, a coarse
/// job why it runs.
pub fn tracked_job(jh: &JobHeader, step: &Step) -> JobHeader {
    match *step {
        Step::Follow { track, view, start } => JobHeader {
            track_id: track,
            tracking: Tracked::Tracked as u32,
            view,
            start: to_row_major(&start),
            ..*jh
        },
        Step::Coarse { track, why, prior } => {
            let (view, start) = match prior {
                Some((view, start)) => (view, to_row_major(&start)),
                None => (0, [0.0; 16]),
            };
            JobHeader {
                track_id: track,
                tracking: why.tracked() as u32,
                view,
                start,
                ..*jh
            }
        }
        Step::Awaiting { track } | Step::Deferred { track, .. } => JobHeader {
            track_id: track,
            ..*jh
        },
    }
}

/// The result of a sighting whose track waits for a coarse retry (`Deferred`, or the
/// `Suspended` loss that started the wait): not found, saying until when and why.
pub fn waiting_result(jh: &JobHeader, track: u64, tracking: Tracked, retry_seq: u64) -> PoseResult {
    let mut r = PoseResult::for_job(jh, 0);
    r.track_id = track;
    r.tracking = tracking as u32;
    r.status = JobStatus::NotFound as u32;
    let why = if tracking == Tracked::Suspended {
        "track lost again since its last tracked ICP that held"
    } else {
        "coarse registration failed on this track lately"
    };
    r.set_reason(&format!("{why}; coarse retries at frame {retry_seq}"));
    r
}

/// The result of a follow that lost its track while a coarse registration of the track is
/// under way: live, its recovery; or one sent before the loss was heard.
pub fn recovering_result(jh: &JobHeader, track: u64) -> PoseResult {
    let mut r = PoseResult::for_job(jh, 0);
    r.track_id = track;
    r.tracking = Tracked::Suspended as u32;
    r.status = JobStatus::NotFound as u32;
    r.set_reason("track lost while a coarse registration of it is under way");
    r
}

/// A tracked coarse result with its report ([`coarse_outcome`]) and, for a loss coarse did not
/// recover, the reason; and whether it found the object.
pub fn finish_tracked_coarse(mut r: PoseResult) -> (PoseResult, bool) {
    let found = r.job_status() == Some(JobStatus::Found);
    let requested = Tracked::from_u32(r.tracking).unwrap_or(Tracked::New);
    r.tracking = coarse_outcome(requested, found) as u32;
    if r.tracked() == Some(Tracked::Lost) {
        let why = r.reason();
        r.set_reason(&format!("track lost; coarse did not recover it ({why})"));
    }
    (r, found)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;
    use posepipe_registration::transform::from_row_major;

    fn pose(x: f64) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m[(0, 3)] = x;
        m
    }

    fn icp(view: u32, x: f64) -> IcpPose {
        IcpPose {
            view,
            start: 2,
            camera_from_model: pose(x),
            fitness: 0.9,
            inlier_rmse: 0.003,
            score: 0.8,
        }
    }

    #[test]
    fn a_refined_pose_replaces_the_coarse_one_and_a_confirmed_check_is_found() {
        let coarse = PoseResult {
            status: JobStatus::Found as u32,
            tracking: Tracked::Check as u32,
            view: 5,
            camera_from_model: to_row_major(&pose(0.5)),
            ..Default::default()
        };
        let refined = RefineOutcome {
            refined: Some(icp(3, 0.25)),
            icp_ns: 7,
            ..Default::default()
        };
        let r = refined_result(&refined, coarse);
        assert_eq!((r.refined, r.view, r.icp_start, r.icp_ns), (1, 3, 2, 7));
        assert_eq!(from_row_major(&r.camera_from_model), pose(0.25));
        assert_eq!(r.tracking, Tracked::Check as u32);

        let mut not_found = coarse;
        not_found.status = JobStatus::NotFound as u32;
        not_found.set_reason("no view reached the minimum");
        let confirmed = RefineOutcome {
            confirmed: Some(icp(1, 0.1)),
            ..Default::default()
        };
        let r = refined_result(&confirmed, not_found);
        assert_eq!(r.job_status(), Some(JobStatus::Found));
        assert_eq!(r.tracked(), Some(Tracked::Confirmed));
        assert_eq!((r.view, r.reason()), (1, String::new()));
        assert_eq!(from_row_major(&r.camera_from_model), pose(0.1));

        let failed = RefineOutcome {
            failure: Some("ICP: too few points".into()),
            ..Default::default()
        };
        let r = refined_result(&failed, coarse);
        assert_eq!(
            (r.refined, r.reason()),
            (0, "ICP: too few points".to_string())
        );
        assert_eq!(from_row_major(&r.camera_from_model), pose(0.5));
    }

    #[test]
    fn a_coarse_verdict_sets_the_status_and_names_why() {
        let h = JobHeader {
            obj_id: 7,
            ..Default::default()
        };
        for (verdict, status) in [
            (Verdict::NotFound("no view".into()), JobStatus::NotFound),
            (
                Verdict::Failed("not in the database".into()),
                JobStatus::Failed,
            ),
        ] {
            let why = match &verdict {
                Verdict::NotFound(w) | Verdict::Failed(w) => w.clone(),
                Verdict::Found(_) => unreachable!(),
            };
            let o = CoarseOutcome {
                verdict,
                scene: None,
                prepare_ns: 3,
                coarse_ns: 4,
            };
            let r = coarse_result(&o, PoseResult::for_job(&h, 1));
            assert_eq!(r.job_status(), Some(status));
            assert_eq!((r.reason(), r.prepare_ns, r.coarse_ns), (why, 3, 4));
            assert_eq!(r.obj_id, 7);
        }
    }
}
