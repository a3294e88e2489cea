//! The launcher's progress watchdog: every stage's run loop reports how many of its steps did
//! work (`progress`, [`posepipe_ipc::msg::Progress`]); a stage whose count has not moved for
//! `supervise.stall_ms` while a stage feeding it has moved is reported once (blocked or
//! stuck), as is a run in which no stage has moved at all while frames are still coming.
//! The watchdog only reports: supervision (restarts, timeouts) is elsewhere.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// What the watchdog last saw of one stage.
#[derive(Debug, Clone)]
struct Seen {
    busy_steps: u64,
    moved_at: Instant,
    reported: bool,
}

#[derive(Debug)]
pub struct Watchdog {
    stall: Duration,
    stages: BTreeMap<String, Seen>,
    run_reported: bool,
}

/// The stages that feed `stage` (by name; workers are `worker <id>`).
fn feeds(upstream: &str, stage: &str) -> bool {
    let worker = |s: &str| s.starts_with("worker ");
    match stage {
        "classifier" => upstream == "frame-source",
        "refiner" => worker(upstream),
        "sink" => upstream == "refiner" || upstream == "classifier" || worker(upstream),
        s if worker(s) => upstream == "classifier",
        _ => false,
    }
}

impl Watchdog {
    pub fn new(stall: Duration) -> Watchdog {
        Watchdog {
            stall,
            stages: BTreeMap::new(),
            run_reported: false,
        }
    }

    /// A stage was started (it counts as having moved now).
    pub fn started(&mut self, stage: &str, now: Instant) {
        self.stages.insert(
            stage.to_string(),
            Seen {
                busy_steps: 0,
                moved_at: now,
                reported: false,
            },
        );
    }

    /// A stage exited: it is no longer watched.
    pub fn exited(&mut self, stage: &str) {
        self.stages.remove(stage);
    }

    /// A progress report arrived.
    pub fn progress(&mut self, stage: &str, busy_steps: u64, now: Instant) {
        if let Some(s) = self.stages.get_mut(stage) {
            if busy_steps != s.busy_steps {
                (s.busy_steps, s.moved_at, s.reported) = (busy_steps, now, false);
                self.run_reported = false;
            }
        }
    }

    /// New warnings at `now` (each stall is reported once, until the stage moves again).
    /// `source_running`: the frame-source has not finished, so some stage should move.
    pub fn check(&mut self, now: Instant, source_running: bool) -> Vec<String> {
        let mut out = Vec::new();
        let still = |s: &Seen| now.duration_since(s.moved_at);
        let moving: Vec<String> = self
            .stages
            .iter()
            .filter(|(_, s)| still(s) < self.stall)
            .map(|(n, _)| n.clone())
            .collect();
        for (name, s) in self.stages.iter_mut() {
            if s.reported || still(s) < self.stall {
                continue;
            }
            if let Some(up) = moving.iter().find(|u| feeds(u, name)) {
                out.push(format!(
                    "{name} has not moved for {:.1} s while {up} has (blocked or stuck)",
                    still(s).as_secs_f64()
                ));
                s.reported = true;
            }
        }
        if source_running && moving.is_empty() && !self.run_reported && !self.stages.is_empty() {
            out.push(format!(
                "no stage has moved for {:.1} s while frames are still to come",
                self.stall.as_secs_f64()
            ));
            self.run_reported = true;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_that_stops_while_its_feeder_moves_is_reported_once() {
        let t0 = Instant::now();
        let s = |ms| t0 + Duration::from_millis(ms);
        let mut w = Watchdog::new(Duration::from_secs(1));
        for stage in ["worker 0", "refiner", "sink", "classifier"] {
            w.started(stage, t0);
        }
        w.progress("worker 0", 5, s(900));
        w.progress("classifier", 5, s(900));
        w.progress("sink", 5, s(900));
        assert!(w.check(s(500), true).is_empty());
        let warned = w.check(s(1200), true);
        assert_eq!(warned.len(), 1, "{warned:?}");
        assert!(warned[0].starts_with("refiner has not moved"), "{warned:?}");
        assert!(warned[0].contains("while worker 0 has"), "{warned:?}");
        assert!(w.check(s(1300), true).is_empty(), "once per stall");
        // It moves again, then stops again: reported again.
        w.progress("refiner", 1, s(1400));
        w.progress("worker 0", 6, s(2300));
        w.progress("sink", 6, s(2300));
        let warned = w.check(s(2500), true);
        assert_eq!(warned.len(), 1, "{warned:?}");
        assert!(warned[0].starts_with("refiner"), "{warned:?}");
    }

    #[test]
    fn a_run_where_nothing_moves_is_reported_while_frames_are_due() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(Duration::from_secs(1));
        w.started("classifier", t0);
        w.started("sink", t0);
        let later = t0 + Duration::from_secs(2);
        assert!(
            w.check(later, false).is_empty(),
            "the stream has ended: idle is fine"
        );
        let warned = w.check(later, true);
        assert_eq!(warned.len(), 1);
        assert!(warned[0].starts_with("no stage has moved"), "{warned:?}");
        assert!(w.check(later, true).is_empty());
    }
}
