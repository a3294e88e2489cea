//! The shared memory a run takes, from its topology: every service, how many writers it
//! really has (one frame-source, one classifier, N workers, ...), and per writer the samples
//! iceoryx2 keeps for its reader slots and queue ([`posepipe_ipc::bus::Slots`]). Printed by
//! `posepipe launch --dry-run`; a launch refuses to start when `/dev/shm` has less free.

use posepipe_config::topology::Topology;
use posepipe_config::Config;
use posepipe_pipeline::frame_source::stream_frame_len;
use posepipe_pipeline::StageError;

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

/// The footprint of `cfg` (reads the first frame of its source for the frame size): its
/// topology's services, each with its writers.
pub fn of(cfg: &Config) -> Result<Footprint, StageError> {
    let frame_bytes = stream_frame_len(cfg)?;
    let rows = Topology::of(cfg)
        .services(cfg, frame_bytes)
        .into_iter()
        .map(|s| Row {
            service: s.name.into(),
            writers: s.writers,
            bytes: s.writers * s.bytes_per_writer,
        })
        .collect();
    Ok(Footprint { rows, frame_bytes })
}
