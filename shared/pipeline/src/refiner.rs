//! The ICP refiner process: stage 3 ([`posepipe_stages::refine`]) on every coarse result;
//! results that found nothing or failed pass through unchanged, so the sink hears about every
//! job.
//!
//! With tracking it also follows the classifier's tracked objects
//! ([`posepipe_stages::follow::Follower`]: prepare the crop, damped ICP from the prediction,
//! the loss rule) and tells the classifier, the tracks' owner, every track's outcome on
//! `tracks`: followed (the pose), lost (the classifier then has it registered coarsely; the
//! result comes from that), coarse found or not. A catch-up follow
//! ([`posepipe_stages::catch_up`]) is told to the classifier only.

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::node::{Output, Received, SliceInput};
use posepipe_ipc::{topics, Node, Stage};
use posepipe_modeldb::PreparedViews;
use posepipe_registration::transform::to_row_major;

use crate::messages::{finish_tracked_coarse, followed_result, refined_result};
use crate::StageError;
use posepipe_config::topology::Topology;
use posepipe_config::Config;
use posepipe_stages::catch_up::{Chains, CONTINUE};
use posepipe_stages::coarse::CoarseSettings;
use posepipe_stages::crop::fine_of;
use posepipe_stages::follow::Follower;
use posepipe_stages::refine::refine_coarse;

/// The longest a coarse result waits behind follows once taken from its queue.
const COARSE_PATIENCE_NS: u64 = 50_000_000;

/// The refiner process: refines coarse results and follows tracked objects.
struct Refiner<'a> {
    cfg: &'a Config,
    views: &'a PreparedViews,
    follower: Follower<'a>,
    /// A coarse result taken from its queue (and when, on this host's clock), waiting for
    /// its turn.
    held: Option<(Received<PoseResult, f32>, u64)>,
    /// Each track's last catch-up that held ([`posepipe_stages::catch_up`]).
    chains: Chains,
    coarse: SliceInput<PoseResult, f32>,
    /// Each coarse result taken, to the dispatcher.
    done: Output<JobDone>,
    poses: Output<PoseResult>,
    /// With tracking: the follow jobs in, the tracks' outcomes out.
    tracking: Option<(SliceInput<JobHeader, f32>, Output<TrackUpdate>)>,
}

/// What happens to the refiner: a coarse result or a follow job arrives.
enum Event {
    Coarse(Received<PoseResult, f32>),
    Follow(Received<JobHeader, f32>),
}

impl Refiner<'_> {
    fn take_follow(&self) -> Result<Option<Event>, StageError> {
        match &self.tracking {
            Some((follows, _)) => Ok(follows.recv()?.map(Event::Follow)),
            None => Ok(None),
        }
    }

    fn on_follow(&mut self, sample: Received<JobHeader, f32>) -> Result<(), StageError> {
        let Some((_, tracks)) = &self.tracking else {
            return Ok(());
        };
        let mut h = *sample.header();
        let job = h;
        let catch_up = h.tracked() == Some(Tracked::CatchUp);
        // A catch-up, or a follow from the end of one (`CONTINUE`), goes on from the chain.
        let chained = catch_up || h.start == CONTINUE;
        let start = self.chains.start(&job);
        let (r, outcome) = match start {
            Some(start) => {
                h.start = to_row_major(&start);
                let f =
                    self.follower
                        .follow(h.obj_id, h.view, &start, sample.payload(), h.intrinsics);
                (Some(followed_result(&f, &h)), f.pose())
            }
            None => (
                None,
                Err("the catch-up before it lost the track".to_string()),
            ),
        };
        drop(sample);
        if let Err(why) = &outcome {
            tracing::debug!("frame {} object {}: {why}", h.seq, h.obj_index);
        }
        if chained {
            match &outcome {
                Ok(pose) => self.chains.held(&job, *pose),
                Err(_) => self.chains.lost(&job),
            }
        }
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
                // A catch-up's frame was reported already (awaiting its track).
                if let (false, Some(r)) = (catch_up, r) {
                    self.poses.send(r)?;
                }
            }
            // Its result comes from the coarse recovery the classifier asks for.
            Err(_) => {
                u.outcome = TrackOutcome::Lost as u32;
                tracks.send(u)?;
            }
        }
        Ok(())
    }

    fn on_coarse(&mut self, sample: Received<PoseResult, f32>) -> Result<(), StageError> {
        let mut r = *sample.header();
        r.trace.mark(Point::RefinerIn);
        self.done.send(JobDone::taken(&r))?;
        let outcome = refine_coarse(self.views, self.cfg, &r, &fine_of(sample.payload()));
        drop(sample);
        let mut r = refined_result(&outcome, r);
        r.trace.mark(Point::RefinerOut);
        let tracked = r.track_id != 0;
        if let (Some((_, tracks)), true) = (&self.tracking, tracked) {
            let found;
            (r, found) = finish_tracked_coarse(r);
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
                ..Default::default()
            })?;
        }
        // Live, a track's coarse result answers the track only: its frame was told.
        if !(tracked && self.cfg.track.coarse_off_frame()) {
            self.poses.send(r)?;
        }
        Ok(())
    }
}

impl Stage for Refiner<'_> {
    type Event = Event;
    type Error = StageError;

    /// Follows first: one is a few milliseconds of ICP the next frame's start waits for,
    /// where a coarse result's refinement (turns, verification) takes tens; but a coarse
    /// result waits at most [`COARSE_PATIENCE_NS`] (a new track's pose, which its catch-up
    /// waits for), or follows alone would keep it waiting while they fill the refiner.
    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        if self.held.is_none() {
            self.held = self.coarse.recv()?.map(|s| (s, now_ns()));
        }
        let patience_spent = self
            .held
            .as_ref()
            .is_some_and(|(_, since)| now_ns().saturating_sub(*since) >= COARSE_PATIENCE_NS);
        if !patience_spent {
            if let Some(e) = self.take_follow()? {
                return Ok(Some(e));
            }
        }
        Ok(self.held.take().map(|(s, _)| Event::Coarse(s)))
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        match event {
            Event::Coarse(s) => self.on_coarse(s),
            Event::Follow(s) => self.on_follow(s),
        }
    }
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "refiner")?;
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let settings = CoarseSettings::of(cfg, &views)?;
    let q = &cfg.queues;
    let tracking = if Topology::of(cfg).tracking {
        Some((
            node.input(&topics::follow(q.follow))?,
            node.output(&topics::tracks())?,
        ))
    } else {
        None
    };
    let mut refiner = Refiner {
        cfg,
        views: &views,
        follower: Follower::new(&views, &settings.prepare, cfg),
        held: None,
        chains: Chains::default(),
        coarse: node.input(&topics::coarse(q.coarse))?,
        done: node.output(&topics::done())?,
        poses: node.output(&topics::poses(q.poses))?,
        tracking,
    };
    node.run(&mut refiner)?;
    crate::report::write(cfg, &node, "refiner")
}
