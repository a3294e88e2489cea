//! The coarse-registration worker process: stage 2 ([`posepipe_stages::coarse`]) for the
//! jobs sent to it. The result goes forward with the prepared crop, so stage 3 does not
//! prepare it again (and its reader tells the dispatcher the job is done: a result lost with a
//! killed worker is retried).
//! A heartbeat every 100 ms, from a thread of its own (so a long job never makes a live worker
//! look dead), says it is alive and how busy; on SIGTERM it announces it is leaving, finishes
//! its queued jobs and exits.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::node::{Received, SliceInput, SliceOutput};
use posepipe_ipc::{topics, Node, Stage};
use posepipe_modeldb::PreparedViews;

use crate::messages::coarse_result;
use crate::StageError;
use posepipe_config::Config;
use posepipe_stages::coarse::{register, CoarseSettings};
use posepipe_stages::crop::{fine_float, FINE_STRIDE};

/// Heartbeat period.
const BEAT: Duration = Duration::from_millis(100);

/// What the heartbeat thread reports, written by the job loop.
#[derive(Default)]
struct Liveness {
    busy: AtomicU32,
    leaving: AtomicBool,
    done: AtomicU64,
    stop: AtomicBool,
}

/// Beats every [`BEAT`] from its own node until told to stop, then once more (leaving).
fn heartbeat_thread(
    run: String,
    id: u32,
    live: Arc<Liveness>,
) -> std::thread::JoinHandle<Result<(), StageError>> {
    std::thread::spawn(move || {
        let node = Node::new(&run, &format!("worker {id} heartbeat"))?;
        let hb = node.output(&topics::heartbeats())?;
        let pid = std::process::id();
        let beat = || {
            hb.send(Heartbeat {
                worker: id,
                pid,
                busy: live.busy.load(Ordering::Relaxed),
                leaving: live.leaving.load(Ordering::Relaxed) as u32,
                done: live.done.load(Ordering::Relaxed),
                t_ns: now_ns(),
                ..Default::default()
            })
        };
        while !live.stop.load(Ordering::Relaxed) {
            // A failed send shows up as a missing heartbeat; the worker goes on.
            if let Err(e) = beat() {
                tracing::warn!("worker {id}: heartbeat not sent: {e}");
            }
            std::thread::sleep(BEAT);
        }
        beat()?;
        Ok(())
    })
}

/// The worker process: registers each job it receives.
struct Worker<'a> {
    id: u32,
    views: &'a PreparedViews,
    settings: CoarseSettings,
    jobs: SliceInput<JobHeader, f32>,
    out: SliceOutput<PoseResult, f32>,
    live: Arc<Liveness>,
    done: u64,
}

/// What happens to a worker: a job arrives.
enum Event {
    Job(Received<JobHeader, f32>),
}

impl Worker<'_> {
    fn on_job(&mut self, sample: Received<JobHeader, f32>) -> Result<(), StageError> {
        self.live.busy.store(1, Ordering::Relaxed);
        let mut h = *sample.header();
        h.trace.mark(Point::WorkerIn);
        let outcome = register(self.views, &self.settings, &h, sample.payload());
        drop(sample);
        let mut r = coarse_result(&outcome, PoseResult::for_job(&h, self.id));
        r.trace = h.trace;
        r.trace.mark(Point::WorkerOut);
        // Where a job's time went, for finding what a track's first pose waited on.
        let ms = |a: Point, b: Point| match (r.trace.at(a), r.trace.at(b)) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64 * 1e-6,
            _ => f64::NAN,
        };
        tracing::debug!(
            "job {} frame {} object {} track {} ({:?}): {:.1} ms from capture to here, \
             {:.1} ms queued, {:.1} ms worked",
            h.job_id,
            h.seq,
            h.obj_index,
            h.track_id,
            h.tracked(),
            ms(Point::Capture, Point::WorkerIn),
            ms(Point::ClassifierOut, Point::WorkerIn),
            ms(Point::WorkerIn, Point::WorkerOut)
        );
        let fine = outcome.scene.as_ref().map(|s| &s.fine.cloud);
        let len = fine.map_or(0, |f| f.len() * FINE_STRIDE);
        self.out
            .send_with(r, len, |i| fine.map_or(0.0, |f| fine_float(f, i)), |_| {})?;
        // The completion comes from the result's reader (JobDone): a result lost with this
        // process is retried.
        self.done += 1;
        self.live.done.store(self.done, Ordering::Relaxed);
        self.live.busy.store(0, Ordering::Relaxed);
        Ok(())
    }
}

impl Stage for Worker<'_> {
    type Event = Event;
    type Error = StageError;

    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        Ok(self.jobs.recv()?.map(Event::Job))
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        match event {
            Event::Job(sample) => self.on_job(sample),
        }
    }

    /// Says it is leaving (the next beat carries it), then finishes what is queued.
    fn stop(&mut self) -> Result<(), StageError> {
        self.live.leaving.store(true, Ordering::Relaxed);
        while let Some(sample) = self.jobs.recv()? {
            self.on_job(sample)?;
        }
        Ok(())
    }
}

pub fn run(cfg: &Config, id: u32) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, &format!("worker {id}"))?;
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let q = &cfg.queues;
    let live = Arc::new(Liveness::default());
    let mut worker = Worker {
        id,
        settings: CoarseSettings::of(cfg, &views)?,
        views: &views,
        jobs: node.input(&topics::jobs(id, q.jobs))?,
        out: node.output(&topics::coarse(q.coarse))?,
        live: live.clone(),
        done: 0,
    };
    let beats = heartbeat_thread(cfg.run.clone(), id, live.clone());
    let result = node.run(&mut worker);
    live.leaving.store(true, Ordering::Relaxed);
    live.stop.store(true, Ordering::Relaxed);
    let beats = beats
        .join()
        .unwrap_or_else(|_| Err(StageError::Panicked("the heartbeat thread")));
    result?;
    beats?;
    crate::report::write(cfg, &node, &format!("worker {id}"))?;
    tracing::info!("worker {id}: {} jobs done, leaving", worker.done);
    Ok(())
}
