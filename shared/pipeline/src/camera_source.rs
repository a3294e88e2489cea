//! The frame-source of a live camera (`[source] format = "camera"`): takes the frames another
//! program publishes on `posepipe/<run>/camera` ([`posepipe_ipc::camera`]) and sends each on
//! to the classifier as a pipeline frame, with the camera's intrinsics and depth scale and
//! its capture time on the trace clock.
//!
//! It never waits for the camera and the camera never waits for it: the camera queue keeps
//! the newest frames (drop-oldest), and a frame overwritten before it was taken shows as a gap
//! in the camera's `seq`, counted (`replaced_in_camera_queue`). A frame that fails its check
//! (size, intrinsics, depth not registered to colour) is refused and counted by the node API;
//! one of another size than `source.frame_size` is skipped and counted. The run has no end of
//! its own: it stops on SIGTERM (Ctrl-C to the launcher) or after `source.max_frames`, and
//! says in its [`StreamEnd`](posepipe_ipc::msg::StreamEnd) how many frames it sent and skipped. What it saw of the camera
//! (its settings, frames per setting, its rate) goes into the run's summary (`camera`,
//! through its stage report).
//!
//! Each frame is copied once, from the camera's sample into the frames sample (BGR swapped
//! to RGB in the same pass); the classifier then reads it in place.

use std::time::{Duration, Instant};

use posepipe_ipc::camera::{CameraFrame, CaptureClock, ColorFormat};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::{FrameHeader, Point, SkipReason, SKIP_REASONS};
use posepipe_ipc::node::{Received, SliceInput, SliceOutput};
use posepipe_ipc::{topics, Node, Stage};

use crate::StageError;
use posepipe_config::record::{CameraSeen, CameraSettings};
use posepipe_config::Config;
use posepipe_stages::plan::FrameSelection;

/// What a source did: frames sent, frames skipped by reason, and its frames writer, kept
/// open until the readers have taken the last frames (its samples go with it).
pub type Sent = (u64, [u64; SKIP_REASONS], SliceOutput<FrameHeader, u8>);

/// How often the source looks for a frame from a publisher that does not notify the camera
/// service's event service (the run's own publishers do, and wake it at once).
const CAMERA_POLL: Duration = Duration::from_millis(2);

/// Bytes of a pipeline frame of the config's camera frame size.
pub fn frame_len(cfg: &Config) -> usize {
    let [w, h] = cfg.source.frame_size;
    w as usize * h as usize * 5
}

/// The capture time of `c` on the trace clock (monotonic ns), given the time it was taken.
fn capture_on_trace_clock(c: &CameraFrame, taken_ns: u64) -> u64 {
    match CaptureClock::from_u32(c.clock) {
        Some(CaptureClock::Monotonic) => c.capture_ns.min(taken_ns),
        Some(CaptureClock::Realtime) => {
            let real_now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64);
            taken_ns.saturating_sub(real_now.saturating_sub(c.capture_ns))
        }
        Some(CaptureClock::Device) | None => taken_ns,
    }
}

/// The pipeline frame header of camera frame `c`, sent as frame `seq`.
fn frame_header(seq: u64, c: &CameraFrame, taken_ns: u64) -> FrameHeader {
    let mut h = FrameHeader {
        seq,
        scene_id: 0,
        // The camera's own counter (its low 32 bits) names the frame in the records.
        im_id: c.seq as u32,
        width: c.width,
        height: c.height,
        intrinsics: c.intrinsics,
        depth_scale_m: c.depth_scale_m,
        ..Default::default()
    };
    h.trace.t_ns[Point::Capture as usize] = capture_on_trace_clock(c, taken_ns);
    h
}

/// Byte `i` of the RGB8 frame whose camera payload `bgr` has its first `colour` bytes in
/// BGR order (the depth bytes after them as they are).
fn rgb_byte_of_bgr(bgr: &[u8], colour: usize, i: usize) -> u8 {
    if i < colour {
        // Channel i % 3 of pixel i / 3 is at the other end of the pixel's triple.
        bgr[i - i % 3 + 2 - i % 3]
    } else {
        bgr[i]
    }
}

/// Camera frame `c` with its `payload` as a frame message into `out` (RGB8 then depth, the
/// camera's counter as `im_id`, as the frame-source sends it), for a reader of the camera
/// service beside the frame-source (`posepipe view`).
pub fn frame_message_of(
    c: &CameraFrame,
    payload: &[u8],
    taken_ns: u64,
    out: &mut Vec<u8>,
) -> FrameHeader {
    let colour = c.width as usize * c.height as usize * 3;
    out.clear();
    match ColorFormat::from_u32(c.color_format) {
        Some(ColorFormat::Bgr8) if payload.len() >= colour => {
            out.extend((0..payload.len()).map(|i| rgb_byte_of_bgr(payload, colour, i)))
        }
        _ => out.extend_from_slice(payload),
    }
    frame_header(c.seq, c, taken_ns)
}

struct CameraSource<'a> {
    node: &'a Node,
    input: SliceInput<CameraFrame, u8>,
    output: SliceOutput<FrameHeader, u8>,
    frame_len: usize,
    selection: FrameSelection,
    sent: u64,
    skipped: [u64; SKIP_REASONS],
    /// The camera `seq` expected next (None before the first frame).
    next_camera_seq: Option<u64>,
    /// Frames the node refused on the camera input, when last looked at.
    refused_before: u64,
    seen: Seen,
}

/// What the source saw of the camera, as it goes.
#[derive(Default)]
struct Seen {
    report: CameraSeen,
    /// The first frame's `seq` and `capture_ns`, on the camera's own clock.
    first: Option<(u64, u64)>,
}

impl Seen {
    fn add(&mut self, c: &CameraFrame) {
        let r = &mut self.report;
        r.frames_taken += 1;
        let settings = CameraSettings {
            width: c.width,
            height: c.height,
            intrinsics: c.intrinsics,
            depth_scale_m: c.depth_scale_m,
            color: ColorFormat::from_u32(c.color_format)
                .map_or("unknown", ColorFormat::name)
                .into(),
            clock: CaptureClock::from_u32(c.clock)
                .map_or("unknown", CaptureClock::name)
                .into(),
            frames: 0,
        };
        let same = |s: &CameraSettings| {
            CameraSettings {
                frames: 0,
                ..s.clone()
            } == settings
        };
        let kept = r.settings.len();
        match r.settings.iter_mut().find(|s| same(s)) {
            Some(s) => s.frames += 1,
            None if kept < CameraSeen::MAX_SETTINGS => r.settings.push(CameraSettings {
                frames: 1,
                ..settings
            }),
            None => r.settings_not_kept += 1,
        }
        let (seq0, t0) = *self.first.get_or_insert((c.seq, c.capture_ns));
        let span_s = c.capture_ns.saturating_sub(t0) as f64 / 1e9;
        if c.seq > seq0 && span_s > 0.0 {
            r.published_hz = Some((c.seq - seq0) as f64 / span_s);
        }
    }
}

enum Event {
    Frame(Received<CameraFrame, u8>),
}

impl CameraSource<'_> {
    fn on_frame(&mut self, sample: Received<CameraFrame, u8>) -> Result<(), StageError> {
        let taken_ns = now_ns();
        let c = *sample.header();
        // A gap in the camera's counter is frames replaced in its queue before they were
        // taken, less those the node refused (counted there).
        let refused = self.node.refused_on("camera");
        if let Some(next) = self.next_camera_seq {
            let gap = c.seq.saturating_sub(next);
            let replaced = gap.saturating_sub(refused - self.refused_before);
            self.skipped[SkipReason::CameraQueue as usize - 1] += replaced;
        }
        (self.next_camera_seq, self.refused_before) = (Some(c.seq.saturating_add(1)), refused);
        self.seen.add(&c);
        let payload = sample.payload();
        if payload.len() != self.frame_len {
            tracing::warn!(
                "camera frame {}: {}x{}, not source.frame_size; skipped",
                c.seq,
                c.width,
                c.height
            );
            self.skipped[SkipReason::NotStreamSize as usize - 1] += 1;
            return Ok(());
        }
        let h = frame_header(self.sent, &c, taken_ns);
        let sent = |h: &mut FrameHeader| h.trace.mark(Point::SourceSent);
        match ColorFormat::from_u32(c.color_format) {
            Some(ColorFormat::Bgr8) => {
                let colour = c.width as usize * c.height as usize * 3;
                let byte = |i| rgb_byte_of_bgr(payload, colour, i);
                self.output.send_with(h, payload.len(), byte, sent)?
            }
            _ => self.output.send_copy_with(h, payload, sent)?,
        }
        self.sent += 1;
        Ok(())
    }
}

impl Stage for CameraSource<'_> {
    type Event = Event;
    type Error = StageError;

    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        Ok(self.input.recv()?.map(Event::Frame))
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        match event {
            Event::Frame(s) => self.on_frame(s),
        }
    }

    fn wake_at(&self) -> Option<Instant> {
        Some(Instant::now() + CAMERA_POLL)
    }

    fn finished(&self) -> bool {
        self.selection.enough(self.sent)
    }
}

/// Runs the live source until SIGTERM or `source.max_frames`; what it sent, and what it saw
/// of the camera.
pub fn run(cfg: &Config, node: &Node) -> Result<(Sent, CameraSeen), StageError> {
    let frame_len = frame_len(cfg);
    let mut source = CameraSource {
        node,
        input: node.input(&topics::camera(cfg.queues.camera))?,
        output: node.output(&posepipe_config::topology::frames_topic(cfg, frame_len))?,
        frame_len,
        selection: FrameSelection::of(&cfg.source),
        sent: 0,
        skipped: [0; SKIP_REASONS],
        next_camera_seq: None,
        refused_before: 0,
        seen: Seen::default(),
    };
    node.run(&mut source)?;
    Ok((
        (source.sent, source.skipped, source.output),
        source.seen.report,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bgr_colour_comes_out_rgb_and_depth_untouched() {
        // Two pixels (B, G, R) then their depth bytes.
        let bgr = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10];
        let out: Vec<u8> = (0..bgr.len())
            .map(|i| rgb_byte_of_bgr(&bgr, 6, i))
            .collect();
        assert_eq!(out, [3, 2, 1, 6, 5, 4, 7, 8, 9, 10]);
    }

    #[test]
    fn a_camera_frame_read_beside_the_source_is_the_frame_it_sends() {
        let c = CameraFrame {
            seq: (7u64 << 32) | 5,
            clock: CaptureClock::Device as u32,
            color_format: ColorFormat::Bgr8 as u32,
            width: 2,
            height: 1,
            intrinsics: [500.0, 500.0, 1.0, 0.5],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        let mut out = Vec::new();
        let h = frame_message_of(&c, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10], 99, &mut out);
        assert_eq!(out, [3, 2, 1, 6, 5, 4, 7, 8, 9, 10]);
        // The counter's low 32 bits name it, as in the records.
        assert_eq!(
            (h.im_id, h.width, h.height, h.depth_scale_m),
            (5, 2, 1, 0.001)
        );
        assert_eq!(h.trace.at(Point::Capture), Some(99));
        let rgb = CameraFrame {
            color_format: ColorFormat::Rgb8 as u32,
            ..c
        };
        frame_message_of(&rgb, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10], 99, &mut out);
        assert_eq!(out, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
    }

    #[test]
    fn the_camera_seen_counts_frames_by_setting_and_its_rate() {
        let mut seen = Seen::default();
        let frame = |seq: u64, fx: f32| CameraFrame {
            seq,
            // 30 Hz on the camera's clock.
            capture_ns: 5_000_000_000 + seq * 33_333_333,
            clock: CaptureClock::Device as u32,
            color_format: ColorFormat::Bgr8 as u32,
            width: 640,
            height: 480,
            intrinsics: [fx, fx, 319.5, 239.5],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        // Frames 0..10 taken with every other one replaced, then a new mode.
        for seq in (0..10).step_by(2) {
            seen.add(&frame(seq, 600.0));
        }
        seen.add(&frame(10, 610.0));
        let r = &seen.report;
        assert_eq!(r.frames_taken, 6);
        assert_eq!(r.settings.len(), 2);
        assert_eq!((r.settings[0].frames, r.settings[1].frames), (5, 1));
        assert_eq!(r.settings[0].intrinsics, [600.0, 600.0, 319.5, 239.5]);
        assert_eq!(
            (r.settings[0].color.as_str(), r.settings[0].clock.as_str()),
            ("bgr8", "device")
        );
        let hz = r.published_hz.unwrap();
        assert!((hz - 30.0).abs() < 0.01, "{hz}");
        for i in 0..20 {
            seen.add(&frame(11 + i, 700.0 + i as f32));
        }
        assert_eq!(seen.report.settings.len(), CameraSeen::MAX_SETTINGS);
        assert_eq!(seen.report.settings_not_kept, 14);
    }

    #[test]
    fn capture_times_come_onto_the_trace_clock() {
        let c = |clock: CaptureClock, capture_ns| CameraFrame {
            clock: clock as u32,
            capture_ns,
            ..Default::default()
        };
        let now = now_ns();
        assert_eq!(
            capture_on_trace_clock(&c(CaptureClock::Monotonic, now - 5), now),
            now - 5
        );
        // A capture time in the future is clamped to when the frame was taken.
        assert_eq!(
            capture_on_trace_clock(&c(CaptureClock::Monotonic, now + 5), now),
            now
        );
        assert_eq!(
            capture_on_trace_clock(&c(CaptureClock::Device, 7), now),
            now
        );
        let real = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        let t = capture_on_trace_clock(&c(CaptureClock::Realtime, real - 30_000_000), now);
        // 30 ms before now, within the time the two clock reads took.
        assert!((now - t).abs_diff(30_000_000) < 5_000_000, "{}", now - t);
    }
}
