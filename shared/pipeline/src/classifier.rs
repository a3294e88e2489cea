//! classifier: stage 1 on every frame, the per-object plan, and the job dispatcher of stage 2.
//!
//! Per frame: the carried boxes are classified ([`posepipe_stages::classify`]), every object gets its
//! state from [`posepipe_stages::plan::plan_frame`], and the frame's [`Detections`] go to the sink.
//! Objects to register become jobs of the [`Dispatcher`], which sends each to exactly one
//! worker and retries or fails the jobs of workers that are gone; failures go to the sink on
//! the `failed` service. New frames wait while jobs pile up (the frame queue then applies its
//! policy).
//!
//! With tracking it owns the tracks ([`Tracker`]): a dispatched object whose track has a pose
//! goes to the refiner on `follow` (ICP from the prediction) instead of a worker; the
//! refiner's `tracks` feedback brings each track's newest pose, a loss (its points then go to
//! a worker for a coarse recovery, as in one process) or a coarse outcome. A pose that comes
//! back frames late is carried to the newest frame first ([`posepipe_stages::catch_up`]). Boxes
//! continuing labelled ones skip stage 1 ([`Labels`]).

use std::collections::hash_map::Entry;
use std::collections::HashMap;
use std::time::{Duration, Instant};

use nalgebra::Matrix4;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::node::{Input, Output, Received, SliceInput, SliceOutput};
use posepipe_ipc::validate::Invalid;
use posepipe_ipc::{topics, Node, Stage};
use posepipe_registration::transform::from_row_major;

use crate::StageError;
use posepipe_config::topology::Topology;
use posepipe_config::Config;
use posepipe_config::Overload;
use posepipe_stages::catch_up::{Backlog, CONTINUE};
use posepipe_stages::classify::load_classifier;
use posepipe_stages::dispatch::{Dispatcher, Members};
use posepipe_stages::plan::{classify_and_plan, Cadence, Rules};
use posepipe_stages::track::{doubt, react, sighting, AfterLoss, Labels, Step, Tracker, Why};

use crate::messages::{finish_tracked_coarse, recovering_result, tracked_job, waiting_result};
use posepipe_vision::Classifier;

/// Follow jobs are numbered from here, apart from the dispatcher's.
const FOLLOW_IDS: u64 = 1 << 62;

fn pid_alive(pid: u32) -> bool {
    // A pid outside 1..=i32::MAX would name a process group (or every process) to kill(2).
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    // SAFETY: kill with signal 0 only checks that the process exists.
    pid > 0 && unsafe { libc::kill(pid, 0) } == 0
}

/// The config's model database for the plan's rules (`None` without coarse registration).
pub fn rules_db(cfg: &Config) -> Result<Option<posepipe_modeldb::ModelDb>, StageError> {
    if !cfg.coarse.enabled {
        return Ok(None);
    }
    Ok(Some(posepipe_modeldb::format::load(&cfg.coarse.db)?))
}

/// How often the dispatcher's clock runs (worker timeouts, dead processes) while it holds
/// jobs: the workers' heartbeat period.
const DISPATCH_PERIOD: Duration = Duration::from_millis(100);

/// The classifier process: stage 1 and the plan per frame, the dispatcher, the tracks.
struct ClassifierProcess<'a> {
    cfg: &'a Config,
    node: &'a Node,
    classifier: Option<Classifier>,
    rules: Rules,
    cadence: Cadence,
    tracker: Tracker,
    labels: Option<Labels>,
    frames: SliceInput<FrameHeader, u8>,
    detections: Output<Detections>,
    /// With coarse registration: heartbeats and completions in, give-ups out.
    coarse: Option<(Input<Heartbeat>, Input<JobDone>, Output<PoseResult>)>,
    /// With tracking: follow jobs out, the refiner's track outcomes in.
    tracking: Option<(SliceOutput<JobHeader, f32>, Input<TrackUpdate>)>,
    /// Follows sent and not yet answered, by job id (a loss sends their points to a worker).
    follows: HashMap<u64, (JobHeader, Vec<f32>)>,
    next_follow: u64,
    /// The sightings of tracks whose pose is late, followed once it is back.
    backlog: Backlog,
    /// Coarse jobs of tracks whose answer has not come back (for `track.wait_for_poses`).
    coarse_out: HashMap<u64, Why>,
    job_outputs: HashMap<u32, SliceOutput<JobHeader, f32>>,
    dispatcher: Dispatcher,
    /// Messages came that may let the dispatcher assign or give up: run it next.
    dispatch_due: bool,
    next_dispatch: Instant,
    expected_seq: u64,
    refused_before: u64,
    /// `source.overload = "newest"`: serve the newest frame, never a backlog.
    newest: bool,
    /// Frames skipped for a newer one since the last frame handled.
    stale: u64,
}

/// What happens to the classifier: a message on one of its inputs, or the dispatcher's turn
/// (after messages, and every [`DISPATCH_PERIOD`] while it holds jobs).
enum Event {
    Track(TrackUpdate),
    Done(JobDone),
    Heartbeat(Heartbeat),
    Dispatch,
    Frame(Received<FrameHeader, u8>),
}

impl ClassifierProcess<'_> {
    fn on_track(&mut self, u: TrackUpdate) -> Result<(), StageError> {
        tracing::debug!(
            "track {} frame {}: outcome {} (job {})",
            u.track_id,
            u.seq,
            u.outcome,
            u.job_id
        );
        let pose = from_row_major(&u.camera_from_model);
        let (tracker, labels) = (&mut self.tracker, self.labels.as_mut());
        match TrackOutcome::from_u32(u.outcome) {
            Some(TrackOutcome::Followed) => match self.follows.remove(&u.job_id) {
                Some((h, _)) if h.tracked() == Some(Tracked::CatchUp) => {
                    if self.backlog.is_current(u.track_id, u.seq) {
                        react::followed(tracker, u.track_id, u.seq, pose, u.view);
                        self.backlog.held(u.track_id, u.seq);
                    }
                }
                _ => react::followed(tracker, u.track_id, u.seq, pose, u.view),
            },
            Some(TrackOutcome::CoarseFound) => {
                let why = self.coarse_out.remove(&u.job_id);
                if self.cfg.track.coarse_off_frame() && why == Some(Why::Check) {
                    // A check beside the follows: none while a recovery is under way.
                    if !self.backlog.is_behind(u.track_id) {
                        react::checked(tracker, u.track_id, u.seq, pose, u.view);
                    }
                } else {
                    react::coarse(tracker, labels, u.track_id, u.seq, Some((pose, u.view)));
                    self.backlog.coarse_answered(u.track_id, u.seq);
                }
            }
            Some(TrackOutcome::CoarseNotFound) => {
                self.coarse_out.remove(&u.job_id);
                react::coarse(tracker, labels, u.track_id, u.seq, None);
                self.backlog.forget(u.track_id);
            }
            Some(TrackOutcome::Lost) => match self.follows.remove(&u.job_id) {
                // Its frame was reported: the track waits for a retry, as after a miss.
                Some((h, _)) if h.tracked() == Some(Tracked::CatchUp) => {
                    if self.backlog.is_current(u.track_id, u.seq) {
                        react::coarse(tracker, labels, u.track_id, u.seq, None);
                        self.backlog.forget(u.track_id);
                    }
                }
                // A follow from the chain of a track catching up: the chain broke, a loss
                // as any (the catch-ups already followed are the track's).
                Some((h, points)) if self.backlog.is_draining(u.track_id) => {
                    self.backlog.forget(u.track_id);
                    self.lost(h, points, u.track_id, u.seq)?;
                }
                // A follow sent before the track's recovery went out: the catch-up after
                // the recovery follows its points.
                Some((h, points)) if self.backlog.is_behind(u.track_id) => {
                    if let Some((_, _, failed)) = &self.coarse {
                        failed.send(recovering_result(&h, u.track_id))?;
                    }
                    self.backlog.keep(u.track_id, h, points);
                }
                Some((h, points)) => self.lost(h, points, u.track_id, u.seq)?,
                None => doubt(labels, tracker.get(u.track_id)),
            },
            None => {} // refused by the input's validation already
        }
        self.catch_up()
    }

    /// A follow of track `track` in frame `seq` lost it: a coarse recovery from its points,
    /// or (recoveries spent) the track waits for its retry.
    fn lost(
        &mut self,
        h: JobHeader,
        points: Vec<f32>,
        track: u64,
        seq: u64,
    ) -> Result<(), StageError> {
        match react::lost(&mut self.tracker, self.labels.as_mut(), track, seq) {
            AfterLoss::Recover => {
                let why = Step::Coarse {
                    track,
                    why: Why::Lost,
                    prior: None,
                };
                let id = self.dispatcher.submit(tracked_job(&h, &why), points);
                self.coarse_out.insert(id, Why::Lost);
                self.backlog.wait(track);
                // Live, the recovery answers the track: the frame is told now.
                if let (true, Some((_, _, failed))) =
                    (self.cfg.track.coarse_off_frame(), &self.coarse)
                {
                    failed.send(recovering_result(&h, track))?;
                }
            }
            AfterLoss::Suspended { retry_seq } => {
                if let Some((_, _, failed)) = &self.coarse {
                    failed.send(waiting_result(&h, track, Tracked::Suspended, retry_seq))?;
                }
            }
        }
        Ok(())
    }

    /// Sends the catch-ups that may go now ([`posepipe_stages::catch_up`]): in flight at most half the
    /// follow queue, the frames' own follows keep the other half.
    fn catch_up(&mut self) -> Result<(), StageError> {
        let Some((follow, _)) = &self.tracking else {
            return Ok(());
        };
        let catch_up = |h: &JobHeader| h.tracked() == Some(Tracked::CatchUp);
        let out = self.follows.values().filter(|(h, _)| catch_up(h)).count();
        let budget = (self.cfg.queues.follow.depth / 2)
            .max(1)
            .saturating_sub(out);
        for c in self.backlog.take(budget) {
            let Some(t) = self.tracker.get(c.track) else {
                self.backlog.forget(c.track);
                continue;
            };
            // The first after the coarse pose from the track's prediction, the rest from the
            // refiner's own poses.
            let start = match (c.continues, t.predict(c.kept.header.seq)) {
                (true, _) => None,
                (false, Some(start)) => Some(start),
                (false, None) => {
                    self.backlog.forget(c.track);
                    continue;
                }
            };
            let step = Step::Follow {
                track: c.track,
                view: t.view,
                start: start.unwrap_or_else(Matrix4::identity),
            };
            let mut f = tracked_job(&c.kept.header, &step);
            f.tracking = Tracked::CatchUp as u32;
            if start.is_none() {
                f.start = CONTINUE;
            }
            (f.job_id, f.attempt) = (self.next_follow, 1);
            self.next_follow += 1;
            follow.send(f, &c.kept.points)?;
            self.follows.insert(f.job_id, (f, c.kept.points));
        }
        Ok(())
    }

    /// Jobs the dispatcher gave up on go to the sink as failed (a track's ends the track).
    fn give_up(&mut self, results: Vec<PoseResult>) -> Result<(), StageError> {
        let Some((_, _, failed)) = &self.coarse else {
            return Ok(());
        };
        for mut r in results {
            if r.track_id != 0 {
                r = finish_tracked_coarse(r).0;
                self.tracker.end(r.track_id);
                self.backlog.forget(r.track_id);
                self.coarse_out.remove(&r.job_id);
                // Live, its frame was told already.
                if self.cfg.track.coarse_off_frame() {
                    tracing::warn!("track {} ended: {}", r.track_id, r.reason());
                    continue;
                }
            }
            failed.send(r)?;
        }
        Ok(())
    }

    /// The dispatcher's clock, its give-ups and its assignments.
    fn on_dispatch(&mut self) -> Result<(), StageError> {
        self.dispatch_due = false;
        self.next_dispatch = Instant::now() + DISPATCH_PERIOD;
        if self.coarse.is_none() {
            return Ok(());
        }
        let gave_up = self.dispatcher.tick(now_ns(), pid_alive);
        self.give_up(gave_up)?;
        while let Some(a) = self.dispatcher.next_assignment() {
            let out = match self.job_outputs.entry(a.worker) {
                Entry::Occupied(e) => e.into_mut(),
                Entry::Vacant(e) => e.insert(
                    self.node
                        .output(&topics::jobs(a.worker, self.cfg.queues.jobs))?,
                ),
            };
            let mut h = a.header;
            h.trace.mark(Point::ClassifierOut);
            out.send(h, self.dispatcher.points(h.job_id))?;
        }
        Ok(())
    }

    /// Jobs pile up (under the newest-frame rule: any job waits for a worker), or follows
    /// wait on the refiner (the next frame's starts would be older), or (`wait_for_poses`)
    /// any track's answer is out: the frames stay queued.
    fn holding_frames(&self) -> bool {
        let waiting = self.cfg.track.wait_for_poses
            && !(self.follows.is_empty() && self.coarse_out.is_empty());
        let backlog = if self.newest {
            self.dispatcher.waiting() > 0
        } else {
            self.dispatcher.backlogged()
        };
        backlog || self.follows.len() >= self.cfg.queues.follow.depth || waiting
    }

    /// The next frame to handle: the oldest queued, or under the newest-frame rule the
    /// newest, the older ones skipped and counted as stale.
    fn next_frame(&mut self) -> Result<Option<Received<FrameHeader, u8>>, StageError> {
        // One frame is held at a time: one is let go before a newer one is taken.
        loop {
            let Some(frame) = self.frames.recv()? else {
                return Ok(None);
            };
            if self.newest && self.frames.has_more()? {
                self.stale += 1;
                continue;
            }
            return Ok(Some(frame));
        }
    }

    fn on_frame(&mut self, sample: Received<FrameHeader, u8>) -> Result<(), StageError> {
        let mut h = *sample.header();
        h.trace.mark(Point::ClassifierIn);
        // A sequence gap is frames the queue dropped, less those refused as invalid (the
        // node counted those; the frame's size was checked against its payload there).
        let refused = self.node.refused_on("frames");
        let stale = std::mem::take(&mut self.stale);
        let dropped = h
            .seq
            .saturating_sub(self.expected_seq)
            .saturating_sub(refused - self.refused_before)
            .saturating_sub(stale);
        (self.expected_seq, self.refused_before) = (h.seq.saturating_add(1), refused);
        let plan = classify_and_plan(
            self.classifier.as_mut(),
            self.labels.as_mut(),
            &self.cfg.detector,
            &h,
            sample.payload(),
            &self.rules,
            &mut self.cadence,
        )?;
        drop(sample);
        let mut d = plan.detections;
        d.frames_dropped_before = dropped;
        d.frames_stale_before = stale;
        if self.tracking.is_some() {
            self.tracker.begin_frame(h.scene_id, h.seq);
            if let (true, Some(capture_ns)) = (
                self.cfg.track.coarse_off_frame(),
                h.trace.at(Point::Capture),
            ) {
                self.tracker.set_frame_time(capture_ns as f64 * 1e-9);
            }
            let tracker = &self.tracker;
            self.backlog.retain(|id| tracker.get(id).is_some());
        }
        for job in plan.jobs {
            let header = job.header(h.seq, &h, h.trace);
            let (Some((follow, _)), Some(det)) =
                (&self.tracking, d.objects.get(job.obj_index as usize))
            else {
                self.dispatcher.submit(header, job.points);
                continue;
            };
            let step = self
                .tracker
                .step(&sighting(job.obj_id, det, &job.points), h.seq);
            // Behind: kept for the catch-up, whatever the step (a check waits for the next).
            if self.backlog.is_behind(step.track()) {
                let kept = tracked_job(&header, &step);
                self.backlog.keep(step.track(), kept, job.points);
                d.objects[job.obj_index as usize].state = ObjectState::AwaitingTrack as u32;
                continue;
            }
            // Its catch-ups out: followed as usual, from the newest pose, the refiner's.
            let continues = self.backlog.is_draining(step.track());
            let off_frame = self.cfg.track.coarse_off_frame();
            let mut send_follow = |step: &Step, points: Vec<f32>| -> Result<(), StageError> {
                let mut f = tracked_job(&header, step);
                if continues {
                    f.start = CONTINUE;
                }
                (f.job_id, f.attempt) = (self.next_follow, 1);
                self.next_follow += 1;
                f.trace.mark(Point::ClassifierOut);
                follow.send(f, &points)?;
                self.follows.insert(f.job_id, (f, points));
                Ok(())
            };
            match step {
                Step::Follow { .. } => send_follow(&step, job.points)?,
                // A check waits for the track to be caught up.
                Step::Coarse {
                    track,
                    why: Why::Check,
                    prior: Some((view, start)),
                } if continues => send_follow(&Step::Follow { track, view, start }, job.points)?,
                Step::Coarse { track, why, prior } => {
                    // Live, a check runs beside the frame's follow, which answers the frame.
                    if let (true, Some((view, start))) = (off_frame, prior) {
                        send_follow(&Step::Follow { track, view, start }, job.points.clone())?;
                    }
                    let id = self
                        .dispatcher
                        .submit(tracked_job(&header, &step), job.points);
                    self.coarse_out.insert(id, why);
                    // A check's track goes on following meanwhile.
                    if why != Why::Check {
                        self.backlog.wait(track);
                        if off_frame {
                            d.objects[job.obj_index as usize].state =
                                ObjectState::AwaitingTrack as u32;
                        }
                    }
                }
                Step::Awaiting { .. } => {
                    d.objects[job.obj_index as usize].state = ObjectState::AwaitingTrack as u32
                }
                Step::Deferred { track, retry_seq } => {
                    react::deferred(&self.tracker, self.labels.as_mut(), track);
                    if let Some((_, _, failed)) = &self.coarse {
                        failed.send(waiting_result(
                            &header,
                            track,
                            Tracked::Deferred,
                            retry_seq,
                        ))?;
                    }
                }
            }
        }
        d.trace.mark(Point::ClassifierOut);
        self.detections.send(d)?;
        self.catch_up()
    }
}

impl Stage for ClassifierProcess<'_> {
    type Event = Event;
    type Error = StageError;

    /// Track outcomes, then completions (a job whose result is on its way is done, even if
    /// its worker died right after sending it), then heartbeats, then the dispatcher, then a
    /// frame unless frames are held.
    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        if let Some((_, updates)) = &self.tracking {
            if let Some(u) = updates.recv()? {
                return Ok(Some(Event::Track(u)));
            }
        }
        if let Some((heartbeats, done, _)) = &self.coarse {
            if let Some(d) = done.recv()? {
                return Ok(Some(Event::Done(d)));
            }
            if let Some(b) = heartbeats.recv()? {
                return Ok(Some(Event::Heartbeat(b)));
            }
            let timed = self.dispatcher.unfinished() > 0 && Instant::now() >= self.next_dispatch;
            if self.dispatch_due || timed {
                return Ok(Some(Event::Dispatch));
            }
        }
        if self.holding_frames() {
            return Ok(None);
        }
        Ok(self.next_frame()?.map(Event::Frame))
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        // A message may let the dispatcher assign or give up (a frame's jobs, a freed or
        // silent worker), when it holds jobs (the frame's are submitted in its handler).
        self.dispatch_due = match event {
            Event::Dispatch => false,
            Event::Frame(_) => true,
            _ => self.dispatcher.unfinished() > 0,
        };
        match event {
            Event::Track(u) => self.on_track(u),
            Event::Done(d) => {
                if let Err(why) = self.dispatcher.done(d.job_id, d.worker) {
                    self.node.refuse("done", &Invalid::Unexpected(why));
                }
                Ok(())
            }
            Event::Heartbeat(b) => match self.dispatcher.heartbeat(&b, now_ns()) {
                Ok(gave_up) => self.give_up(gave_up),
                Err(why) => {
                    self.node.refuse("heartbeats", &Invalid::Unexpected(why));
                    Ok(())
                }
            },
            Event::Dispatch => self.on_dispatch(),
            Event::Frame(sample) => self.on_frame(sample),
        }
    }

    fn wake_at(&self) -> Option<Instant> {
        (self.coarse.is_some() && self.dispatcher.unfinished() > 0).then_some(self.next_dispatch)
    }
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "classifier")?;
    let rules = Rules::of(cfg, rules_db(cfg)?.as_ref())?;
    let topology = Topology::of(cfg);
    let (tracker, labels) = posepipe_stages::track::of(cfg, rules.target);
    let q = &cfg.queues;
    let coarse = if topology.coarse {
        Some((
            node.input(&topics::heartbeats())?,
            node.input(&topics::done())?,
            node.output(&topics::failed())?,
        ))
    } else {
        None
    };
    let tracking = if topology.tracking {
        Some((
            node.output(&topics::follow(q.follow))?,
            node.input(&topics::tracks())?,
        ))
    } else {
        None
    };
    let mut stage = ClassifierProcess {
        cfg,
        node: &node,
        classifier: load_classifier(cfg)?,
        cadence: Cadence::of(cfg),
        rules,
        tracker,
        labels,
        frames: node.input(&topics::frames(posepipe_config::topology::frames_queue(
            cfg,
        )))?,
        newest: cfg.overload() == Overload::Newest,
        stale: 0,
        detections: node.output(&topics::detections(q.detections))?,
        coarse,
        tracking,
        follows: HashMap::new(),
        next_follow: FOLLOW_IDS,
        backlog: Backlog::default(),
        coarse_out: HashMap::new(),
        job_outputs: HashMap::new(),
        dispatcher: Dispatcher::new(
            Members {
                local: topology.workers,
                remote: cfg.coarse.remote_workers.iter().copied().collect(),
            },
            cfg.supervise.worker_timeout_ms.saturating_mul(1_000_000),
            // Under the newest-frame rule a worker holds only the job it works on: the others
            // wait here, and while they do no new frame is taken.
            if cfg.overload() == Overload::Newest {
                1
            } else {
                q.jobs.depth
            },
        ),
        dispatch_due: false,
        next_dispatch: Instant::now(),
        expected_seq: 0,
        refused_before: 0,
    };
    node.run(&mut stage)?;
    crate::report::write(cfg, &node, "classifier")
}
