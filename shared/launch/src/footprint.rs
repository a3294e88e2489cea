//! The shared memory a run takes, from its topology: every service, how many writers it
//! really has (one frame-source, one classifier, N workers, ...), and per writer the samples
//! iceoryx2 keeps for its reader slots and queue ([`posepipe_ipc::bus::Slots`]). Printed by
//! `posepipe launch --dry-run`; a launch refuses to start when `/dev/shm` has less free.

use posepipe_ipc::topics;
use posepipe_pipeline::frame_source::{frame_len, frames_topic, Replay};
use posepipe_pipeline::{Config, StageError};

/// One service's share.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub service: String,
    pub writers: u64,
    pub bytes: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Footprint {
    pub rows: Vec<Row>,
    /// Bytes of one frame sample (the stream's first readable frame).
    pub frame_bytes: usize,
}

impl Footprint {
    pub fn total(&self) -> u64 {
        self.rows.iter().map(|r| r.bytes).sum()
    }

    /// A table: service, writers, MB; then the total.
    pub fn table(&self) -> String {
        let mb = |b: u64| b as f64 / 1e6;
        let mut out = format!("{:<16} {:>7} {:>9}\n", "service", "writers", "MB");
        for r in &self.rows {
            out += &format!("{:<16} {:>7} {:>9.2}\n", r.service, r.writers, mb(r.bytes));
        }
        out += &format!("{:<16} {:>7} {:>9.2}\n", "total", "", mb(self.total()));
        out
    }
}

/// The footprint of `cfg` (reads the first frame of its source for the frame size).
pub fn of(cfg: &Config) -> Result<Footprint, StageError> {
    let frame_bytes = frame_len(&Replay::open(cfg)?, cfg);
    let q = &cfg.queues;
    let workers = if cfg.coarse.enabled {
        cfg.coarse.workers as u64
    } else {
        0
    };
    let refine = cfg.coarse.enabled && cfg.refine.enabled;
    let mut rows = Vec::new();
    let mut add = |service: &str, writers: u64, per_writer: u64| {
        if writers > 0 {
            rows.push(Row {
                service: service.into(),
                writers,
                bytes: writers * per_writer,
            });
        }
    };
    add(
        "frames",
        1,
        frames_topic(cfg, frame_bytes).bytes_per_writer(),
    );
    add(
        "detections",
        1,
        topics::detections(q.detections).bytes_per_writer(),
    );
    // One jobs service per worker, each written by the classifier.
    add(
        "jobs/<worker>",
        workers,
        topics::jobs(0, q.jobs).bytes_per_writer(),
    );
    add(
        "coarse",
        workers,
        topics::coarse(q.coarse).bytes_per_writer(),
    );
    add("done", workers, topics::done().bytes_per_writer());
    add(
        "heartbeats",
        workers,
        topics::heartbeats().bytes_per_writer(),
    );
    add(
        "failed",
        cfg.coarse.enabled as u64,
        topics::failed().bytes_per_writer(),
    );
    add(
        "poses",
        refine as u64,
        topics::poses(q.poses).bytes_per_writer(),
    );
    let tracking = refine && cfg.track.enabled;
    add(
        "follow",
        tracking as u64,
        topics::follow(q.follow).bytes_per_writer(),
    );
    add(
        "tracks",
        tracking as u64,
        topics::tracks().bytes_per_writer(),
    );
    add("stream_end", 1, topics::stream_end().bytes_per_writer());
    // Every stage's run loop reports its progress.
    let stages = 3 + workers + refine as u64;
    add("progress", stages, topics::progress().bytes_per_writer());
    add("results", 1, topics::results(q.results).bytes_per_writer());
    Ok(Footprint { rows, frame_bytes })
}
