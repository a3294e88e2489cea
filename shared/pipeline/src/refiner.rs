//! ICP refiner: stage 3. Every found coarse result is refined by ICP (point-to-plane, 1 cm by
//! default) of the chosen stored view against the scene crop the worker prepared, from each
//! coarse candidate (the best fitness wins, as `register_views` does); results that found
//! nothing or failed pass through unchanged, so the sink hears about every job. An ICP error
//! keeps the coarse pose and names the error.
//!
//! With tracking it also follows the classifier's tracked objects ([`Follower`]: prepare the
//! crop, damped ICP from the prediction, the loss rule) and tells the classifier, the tracks'
//! owner, every track's outcome on `tracks`: followed (the pose), lost (the classifier then
//! has it registered coarsely; the result comes from that), coarse found or not.

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::{topics, Flow, Node};
use posepipe_modeldb::PreparedViews;
use posepipe_registration::icp::IcpParams;
use posepipe_registration::pipeline::{refine_view, Fine};
use posepipe_registration::transform::{from_row_major, to_row_major};

use crate::crop::fine_of;
use crate::follow::Follower;
use crate::track::finish_tracked_coarse;
use crate::worker::CoarseSettings;
use crate::{Config, StageError};

/// Stage 3 of one found result, in place: ICP from each of its candidates (or its pose) against
/// `scene`.
pub fn refine(views: &PreparedViews, icp: &IcpParams, r: &mut PoseResult, scene: &Fine) {
    let t = now_ns();
    let Some(view) = views.view(r.obj_id, r.view as usize) else {
        r.set_reason(&format!(
            "refiner: view {} of instance {} is not in the model database",
            r.view, r.obj_id
        ));
        return;
    };
    let mut starts: Vec<_> = r.candidates().iter().map(from_row_major).collect();
    if starts.is_empty() {
        starts.push(from_row_major(&r.camera_from_model));
    }
    match refine_view(view, scene, &starts, icp) {
        Ok(refined) => {
            r.refined = 1;
            r.icp_start = refined.start as u32;
            r.icp_fitness = refined.result.fitness as f32;
            r.icp_rmse = refined.result.inlier_rmse as f32;
            r.camera_from_model = to_row_major(&refined.result.target_from_source);
        }
        Err(e) => r.set_reason(&format!("refiner: {e}")),
    }
    r.icp_ns = now_ns() - t;
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "refiner")?;
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let settings = CoarseSettings::of(cfg, &views)?;
    let mut follower = Follower::new(&views, &settings.prepare, cfg);
    let q = &cfg.queues;
    let input = node.input(&topics::coarse(q.coarse))?;
    let out = node.output(&topics::poses(q.poses))?;
    let (follows, tracks) = if cfg.track.enabled {
        (
            Some(node.input(&topics::follow(q.follow))?),
            Some(node.output(&topics::tracks())?),
        )
    } else {
        (None, None)
    };
    node.run(|stopping| {
        if stopping {
            return Ok::<_, StageError>(Flow::Done);
        }
        let mut busy = false;
        if let (Some(follows), Some(tracks)) = (&follows, &tracks) {
            if let Some(sample) = follows.recv()? {
                let h = *sample.header();
                let (r, outcome) = follower.follow(&h, sample.payload());
                drop(sample);
                let mut u = TrackUpdate {
                    track_id: h.track_id,
                    job_id: h.job_id,
                    seq: h.seq,
                    view: h.view,
                    ..Default::default()
                };
                match outcome {
                    Ok(pose) => {
                        u.outcome = TrackOutcome::Followed as u32;
                        u.camera_from_model = to_row_major(&pose);
                        tracks.send(u)?;
                        out.send(r)?;
                    }
                    // Its result comes from the coarse recovery the classifier asks for.
                    Err(_) => {
                        u.outcome = TrackOutcome::Lost as u32;
                        tracks.send(u)?;
                    }
                }
                busy = true;
            }
        }
        let Some(sample) = input.recv()? else {
            return Ok(if busy { Flow::Busy } else { Flow::Idle });
        };
        let mut r = *sample.header();
        r.trace.mark(Point::RefinerIn);
        if r.status == JobStatus::Found as u32 {
            refine(&views, &cfg.refine.icp, &mut r, &fine_of(sample.payload()));
        }
        drop(sample);
        r.trace.mark(Point::RefinerOut);
        if let (Some(tracks), true) = (&tracks, r.track_id != 0) {
            let found = finish_tracked_coarse(&mut r);
            tracks.send(TrackUpdate {
                track_id: r.track_id,
                job_id: r.job_id,
                seq: r.seq,
                outcome: if found {
                    TrackOutcome::CoarseFound
                } else {
                    TrackOutcome::CoarseNotFound
                } as u32,
                view: r.view,
                camera_from_model: r.camera_from_model,
            })?;
        }
        out.send(r)?;
        Ok(Flow::Busy)
    })?;
    crate::report::write(cfg, &node, "refiner")
}
