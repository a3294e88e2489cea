//! A run's topology from its config, in one place: which processes run, which services each
//! opens and how many write each. The stages open their ports from it, the launcher starts
//! its processes from it, and the footprint sizes its shared memory from it.

use posepipe_ipc::msg::{stage, FrameHeader};
use posepipe_ipc::node::SliceTopic;
use posepipe_ipc::{topics, Policy, Queue};

use crate::Config;

/// One process of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Process {
    Sink,
    Refiner,
    Worker(u32),
    Classifier,
    FrameSource,
}

impl Process {
    /// Its node and log name (`worker 2`).
    pub fn name(self) -> String {
        match self {
            Process::Sink => "sink".into(),
            Process::Refiner => "refiner".into(),
            Process::Worker(id) => format!("worker {id}"),
            Process::Classifier => "classifier".into(),
            Process::FrameSource => "frame-source".into(),
        }
    }

    /// Its service binary.
    pub fn binary(self) -> &'static str {
        match self {
            Process::Sink => "posepipe-sink",
            Process::Refiner => "posepipe-refiner",
            Process::Worker(_) => "posepipe-worker",
            Process::Classifier => "posepipe-classifier",
            Process::FrameSource => "posepipe-frame-source",
        }
    }
}

/// Where the sink takes each object's final result from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Results {
    /// No registration: detections only.
    None,
    /// The workers' coarse results (refinement off), and the dispatcher's `failed`.
    Coarse,
    /// The refiner's `poses`, and the dispatcher's `failed`.
    Poses,
}

/// What runs, from a config.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topology {
    /// Coarse registration runs (the dispatcher, `failed`, completions and heartbeats), on
    /// this host's workers or, over the bridge, another's (then `workers` may be 0).
    pub coarse: bool,
    /// Coarse workers this host starts (0 without coarse registration).
    pub workers: u32,
    /// Stage 3 runs (it needs coarse registration).
    pub refiner: bool,
    /// Tracking through the processes: the classifier owns the tracks, the refiner follows
    /// them (`follow` and `tracks`).
    pub tracking: bool,
    /// Stage 1 classifies (else the ground-truth instance).
    pub classify: bool,
}

impl Topology {
    pub fn of(cfg: &Config) -> Topology {
        let coarse = cfg.coarse.enabled;
        let refiner = coarse && cfg.refine.enabled;
        Topology {
            coarse,
            workers: if coarse { cfg.coarse.workers } else { 0 },
            refiner,
            tracking: refiner && cfg.track.enabled,
            classify: cfg.classifier.enabled,
        }
    }

    /// The processes in start order: every reader before its writers, the source last.
    pub fn processes(&self) -> Vec<Process> {
        let mut p = vec![Process::Sink];
        if self.refiner {
            p.push(Process::Refiner);
        }
        p.extend((0..self.workers).map(Process::Worker));
        p.extend([Process::Classifier, Process::FrameSource]);
        p
    }

    pub fn results(&self) -> Results {
        match (self.coarse, self.refiner) {
            (false, _) => Results::None,
            (true, false) => Results::Coarse,
            (true, true) => Results::Poses,
        }
    }

    /// The `Detections::stages` bits.
    pub fn stage_bits(&self) -> u32 {
        let on = |b: bool, bit: u32| if b { bit } else { 0 };
        on(self.classify, stage::CLASSIFY)
            | on(self.coarse, stage::COARSE)
            | on(self.refiner, stage::REFINE)
    }

    /// Every service of the run with its writers and the shared memory one writer takes
    /// (`frame_len`: bytes of the source's frame samples), in flow order.
    pub fn services(&self, cfg: &Config, frame_len: usize) -> Vec<Service> {
        let q = &cfg.queues;
        let w = self.workers as u64;
        let (coarse, refiner, tracking) = (self.coarse, self.refiner, self.tracking);
        let frames = frames_topic(cfg, frame_len);
        let all = [
            ("frames", 1, frames.bytes_per_writer()),
            (
                "detections",
                1,
                topics::detections(q.detections).bytes_per_writer(),
            ),
            // One jobs service per worker, each written by the classifier.
            (
                "jobs/<worker>",
                w,
                topics::jobs(0, q.jobs).bytes_per_writer(),
            ),
            ("coarse", w, topics::coarse(q.coarse).bytes_per_writer()),
            // Written by the coarse results' reader: the refiner, or the sink.
            ("done", coarse as u64, topics::done().bytes_per_writer()),
            ("heartbeats", w, topics::heartbeats().bytes_per_writer()),
            ("failed", coarse as u64, topics::failed().bytes_per_writer()),
            (
                "poses",
                refiner as u64,
                topics::poses(q.poses).bytes_per_writer(),
            ),
            (
                "follow",
                tracking as u64,
                topics::follow(q.follow).bytes_per_writer(),
            ),
            (
                "tracks",
                tracking as u64,
                topics::tracks().bytes_per_writer(),
            ),
            ("stream_end", 1, topics::stream_end().bytes_per_writer()),
            // Every stage's run loop reports its progress.
            (
                "progress",
                self.processes().len() as u64,
                topics::progress().bytes_per_writer(),
            ),
            ("results", 1, topics::results(q.results).bytes_per_writer()),
        ];
        all.into_iter()
            .filter(|(_, writers, _)| *writers > 0)
            .map(|(name, writers, bytes_per_writer)| Service {
                name,
                writers,
                bytes_per_writer,
            })
            .collect()
    }
}

/// The frames topic of a run: fixed-size samples (cheaper to receive than growable ones).
pub fn frames_topic(cfg: &Config, frame_len: usize) -> SliceTopic<FrameHeader, u8> {
    topics::frames(frames_queue(cfg)).fixed_len(frame_len)
}

/// The frames queue: `queues.frames`, dropping its oldest frame under the newest-frame
/// overload rule (a source that never waits).
pub fn frames_queue(cfg: &Config) -> Queue {
    let mut q = cfg.queues.frames;
    if cfg.overload() == crate::Overload::Newest {
        q.policy = Policy::DropOldest;
    }
    q
}

/// One service of a run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Service {
    pub name: &'static str,
    pub writers: u64,
    pub bytes_per_writer: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_switch_takes_its_processes_and_services_with_it() {
        let mut cfg = Config::default();
        cfg.coarse.workers = 2;
        cfg.track.enabled = true;
        let t = Topology::of(&cfg);
        let names: Vec<String> = t.processes().into_iter().map(Process::name).collect();
        assert_eq!(
            names,
            [
                "sink",
                "refiner",
                "worker 0",
                "worker 1",
                "classifier",
                "frame-source"
            ]
        );
        assert_eq!((t.results(), t.tracking), (Results::Poses, true));
        let services = t.services(&cfg, 1000);
        let writers = |n: &str| services.iter().find(|s| s.name == n).map(|s| s.writers);
        assert_eq!(
            (
                writers("jobs/<worker>"),
                writers("follow"),
                writers("progress")
            ),
            (Some(2), Some(1), Some(6))
        );

        // Workers on another host (the bridge): no local worker, coarse registration still on.
        cfg.coarse.workers = 0;
        let t = Topology::of(&cfg);
        assert!(t.coarse && !t.processes().contains(&Process::Worker(0)));
        assert_eq!(
            (t.results(), t.stage_bits() & stage::COARSE),
            (Results::Poses, stage::COARSE)
        );
        assert!(t.services(&cfg, 1000).iter().any(|s| s.name == "failed"));
        cfg.coarse.workers = 2;

        cfg.refine.enabled = false;
        let t = Topology::of(&cfg);
        assert!(!t.tracking && !t.processes().contains(&Process::Refiner));
        assert_eq!(t.results(), Results::Coarse);
        assert_eq!(t.stage_bits() & stage::REFINE, 0);

        cfg.coarse.enabled = false;
        let t = Topology::of(&cfg);
        assert_eq!(t.processes().len(), 3);
        assert_eq!(t.results(), Results::None);
        let services = t.services(&cfg, 1000);
        assert!(services
            .iter()
            .all(|s| !["jobs/<worker>", "failed", "poses"].contains(&s.name)));
    }
}
