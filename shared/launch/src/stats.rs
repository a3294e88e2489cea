//! `posepipe launch --stats`: a line a second while the run goes, from the results it
//! publishes (`posepipe/<run>/results`, read like any other subscriber would): frames and
//! registered objects per second, p50/p99 of each stage and of capture -> published, and the
//! frames the subscriber missed (it reads the drop-oldest queue like everyone else, so a
//! stalled terminal never slows the run). With a live camera it also reads the camera's
//! service (headers only, a second subscriber of its drop-oldest queue) for the rate the
//! camera publishes at, beside the pipeline's.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use posepipe_ipc::bus::Queue;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::published::{FrameResult, ResultStatus};
use posepipe_ipc::{topics, BusError, Node};

/// One second's results.
#[derive(Debug, Default)]
pub struct Window {
    frames: u64,
    objects: u64,
    found: u64,
    /// Frames whose `seq` ran ahead of the one expected (published out of order, or lost
    /// in the queue): a rough count of what this subscriber missed.
    gaps: u64,
    next_seq: Option<u64>,
    classify_ms: Vec<f64>,
    prepare_ms: Vec<f64>,
    coarse_ms: Vec<f64>,
    icp_ms: Vec<f64>,
    latency_ms: Vec<f64>,
    /// Frames the camera published in the window (its `seq` advance), and the last `seq`.
    camera: Option<u64>,
    camera_last_seq: Option<u64>,
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// Nearest-rank percentile, `None` without samples.
fn percentile(v: &mut [f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    Some(v[rank.min(v.len()) - 1])
}

impl Window {
    /// A camera frame's `seq` (read off the camera's service).
    pub fn add_camera(&mut self, seq: u64) {
        let advance = self.camera_last_seq.map_or(1, |l| seq.saturating_sub(l));
        *self.camera.get_or_insert(0) += advance;
        self.camera_last_seq = Some(self.camera_last_seq.map_or(seq, |l| l.max(seq)));
    }

    pub fn add(&mut self, f: &FrameResult) {
        self.frames += 1;
        if let Some(next) = self.next_seq {
            self.gaps += f.seq.saturating_sub(next);
        }
        self.next_seq = Some(self.next_seq.map_or(f.seq + 1, |n| n.max(f.seq + 1)));
        self.classify_ms.push(ms(f.classify_ns));
        if f.published_ns > f.capture_ns {
            self.latency_ms.push(ms(f.published_ns - f.capture_ns));
        }
        for o in f.objects() {
            self.objects += 1;
            if o.status == ResultStatus::Found as u32 {
                self.found += 1;
            }
            for (ns, v) in [
                (o.prepare_ns, &mut self.prepare_ms),
                (o.coarse_ns, &mut self.coarse_ms),
                (o.icp_ns, &mut self.icp_ms),
            ] {
                if ns > 0 {
                    v.push(ms(ns));
                }
            }
        }
    }

    /// The line for the `seconds` the window covered, `at_s` into the run; the window starts
    /// over (the sequence it expects next stays).
    pub fn line(&mut self, at_s: f64, seconds: f64) -> String {
        let rate = |n: u64| n as f64 / seconds.max(1e-9);
        let mut s = format!(
            "stats {at_s:5.0} s: {:5.1} frames/s, {:5.1} objects/s ({:.1} found)",
            rate(self.frames),
            rate(self.objects),
            rate(self.found)
        );
        if let Some(n) = self.camera {
            s += &format!(" | camera {:5.1} frames/s", rate(n));
        }
        for (name, v) in [
            ("classify", &mut self.classify_ms),
            ("prepare", &mut self.prepare_ms),
            ("coarse", &mut self.coarse_ms),
            ("icp", &mut self.icp_ms),
            ("capture->published", &mut self.latency_ms),
        ] {
            if let (Some(p50), Some(p99)) = (percentile(v, 50.0), percentile(v, 99.0)) {
                s += &format!(" | {name} {p50:.1}/{p99:.1}");
            }
        }
        s += " ms p50/p99";
        if self.gaps > 0 {
            s += &format!(" | {} frames missed or out of order", self.gaps);
        }
        let (next_seq, camera_last_seq) = (self.next_seq, self.camera_last_seq);
        *self = Window {
            next_seq,
            camera: camera_last_seq.map(|_| 0),
            camera_last_seq,
            ..Default::default()
        };
        s
    }
}

/// Prints a [`Window::line`] every `every` until `stop` is set or the run's end-of-run
/// message arrives. `queue` is the run's `queues.results`; `camera` its `queues.camera`
/// when its source is a live camera.
pub fn watch(
    run: &str,
    queue: Queue,
    camera: Option<Queue>,
    every: Duration,
    stop: &AtomicBool,
    mut print: impl FnMut(&str),
) -> Result<(), BusError> {
    let node = Node::new(run, "stats")?;
    let input = node.input(&topics::results(queue))?;
    let camera = camera.map(|q| node.input(&topics::camera(q))).transpose()?;
    let started = Instant::now();
    let mut window = Window::default();
    let mut last = Instant::now();
    let mut first_ns = None;
    while !stop.load(Ordering::Relaxed) {
        let mut idle = true;
        if let Some(camera) = &camera {
            while let Some(s) = camera.recv()? {
                idle = false;
                window.add_camera(s.header().seq);
            }
        }
        while let Some(f) = input.recv()? {
            idle = false;
            if f.end_of_run == 1 {
                print(&window.line(
                    started.elapsed().as_secs_f64(),
                    last.elapsed().as_secs_f64(),
                ));
                return Ok(());
            }
            first_ns.get_or_insert(now_ns());
            window.add(&f);
        }
        if last.elapsed() >= every {
            if first_ns.is_some() {
                let at = started.elapsed().as_secs_f64();
                print(&window.line(at, last.elapsed().as_secs_f64()));
            }
            last = Instant::now();
        }
        if idle {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_ipc::published::ObjectResult;

    fn frame(seq: u64, latency_ms: u64, coarse_ms: u64) -> FrameResult {
        let mut f = FrameResult {
            seq,
            capture_ns: 1_000_000_000,
            published_ns: 1_000_000_000 + latency_ms * 1_000_000,
            classify_ns: 9_000_000,
            count: 2,
            ..Default::default()
        };
        f.objects[0] = ObjectResult {
            status: ResultStatus::Found as u32,
            coarse_ns: coarse_ms * 1_000_000,
            icp_ns: 2_000_000,
            ..Default::default()
        };
        f.objects[1] = ObjectResult {
            status: ResultStatus::None as u32,
            ..Default::default()
        };
        f
    }

    #[test]
    fn a_window_gives_rates_percentiles_and_missed_frames() {
        let mut w = Window::default();
        for seq in 0..100u64 {
            if seq == 50 {
                continue; // lost in the queue
            }
            w.add(&frame(
                seq,
                10 + seq % 10,
                if seq == 99 { 500 } else { 100 },
            ));
        }
        let line = w.line(3.0, 2.0);
        assert!(line.contains("49.5 frames/s"), "{line}");
        assert!(line.contains("99.0 objects/s (49.5 found)"), "{line}");
        assert!(line.contains("classify 9.0/9.0"), "{line}");
        assert!(line.contains("coarse 100.0/500.0"), "{line}");
        assert!(line.contains("capture->published 15.0/19.0"), "{line}");
        assert!(line.contains("1 frames missed"), "{line}");
        assert!(!line.contains("prepare"), "no samples, no column: {line}");
        // The next window starts empty but knows which frame comes next.
        w.add(&frame(100, 10, 100));
        let line = w.line(4.0, 1.0);
        assert!(
            line.contains("  1.0 frames/s") && !line.contains("missed"),
            "{line}"
        );
        assert!(!line.contains("camera"), "no camera, no column: {line}");
    }

    #[test]
    fn the_camera_rate_counts_what_it_published_taken_or_not() {
        let mut w = Window::default();
        // The camera published 0..60 in two seconds; this reader saw every other frame.
        for seq in (0..60).step_by(2) {
            w.add_camera(seq);
        }
        let line = w.line(2.0, 2.0);
        assert!(line.contains("camera  29.5 frames/s"), "{line}");
        for seq in 60..90 {
            w.add_camera(seq);
        }
        let line = w.line(3.0, 1.0);
        // 59 (never seen) and 60..90.
        assert!(line.contains("camera  31.0 frames/s"), "{line}");
        // A quiet camera reads 0, its column stays.
        assert!(w.line(4.0, 1.0).contains("camera   0.0 frames/s"));
    }
}
