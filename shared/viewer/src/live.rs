//! A live run in Rerun (`posepipe view`, `posepipe launch --rerun`): the results the run
//! publishes (`posepipe/<run>/results`, read like any other subscriber: its drop-oldest
//! queue) with each frame's images, read from the run's dataset by the frame's ids or, with a
//! live camera, taken from the camera's service (a second subscriber of its drop-oldest
//! queue, the newest few frames kept). It never slows the run: it shows the newest frame it
//! has and counts the ones it did not show. On a dataset's annotated boxes each object's
//! annotation (its true pose) comes with the frame; there is no verdict live.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use posepipe_config::Config;
use posepipe_config::{BoxSource, SourceFormat};
use posepipe_ipc::camera::CameraFrame;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::FrameHeader;
use posepipe_ipc::published::FrameResult;
use posepipe_ipc::{topics, BusError, Node};
use posepipe_pipeline::camera_source::frame_message_of;
use posepipe_pipeline::frame_source::{read_frame, FrameRef, Replay};
use posepipe_pipeline::StageError;

use crate::{Frame, LogError, Models, Object, Viewer};

/// Camera frames kept for the results still to come (a result arrives a few frames after its
/// capture).
const CAMERA_FRAMES_KEPT: usize = 16;

/// What a watch showed and skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Watched {
    /// Frames logged.
    pub shown: u64,
    /// Frames the run published that were not logged: older than a newer one waiting when
    /// the viewer got to them, or gone from the queue before it read them. Exact once the
    /// run's end-of-run message (which says how many it published) arrived; before, counted
    /// from `seq` gaps, which a frame published out of order also makes.
    pub skipped: u64,
    /// Frames logged without their image (no longer kept, or unreadable).
    pub without_image: u64,
    /// Whether the run's end-of-run message arrived.
    pub ended: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    #[error("the run's services: {0}")]
    Bus(#[from] BusError),
    #[error("the run's frames: {0}")]
    Source(#[from] StageError),
    #[error(transparent)]
    Log(#[from] LogError),
}

/// Where a result's images come from.
enum Images<'a> {
    Dataset(HashMap<(u32, u32), FrameRef<'a>>),
    Camera(
        posepipe_ipc::node::SliceInput<CameraFrame, u8>,
        VecDeque<(CameraFrame, u64, Vec<u8>)>,
    ),
    None,
}

impl Images<'_> {
    /// Takes what the camera published since the last call, keeping the newest few.
    fn poll(&mut self) -> Result<bool, BusError> {
        let Images::Camera(input, kept) = self else {
            return Ok(false);
        };
        let mut any = false;
        while let Some(s) = input.recv()? {
            any = true;
            if kept.len() == CAMERA_FRAMES_KEPT {
                kept.pop_front();
            }
            kept.push_back((*s.header(), now_ns(), s.payload().to_vec()));
        }
        Ok(any)
    }

    /// The frame message of the result for `(scene_id, im_id)`.
    fn frame(&self, ids: (u32, u32), out: &mut Vec<u8>) -> Option<FrameHeader> {
        match self {
            Images::Dataset(frames) => read_frame(0, *frames.get(&ids)?, out).ok(),
            Images::Camera(_, kept) => {
                // The frame-source names a camera frame by its counter's low 32 bits.
                let (c, taken_ns, payload) = kept.iter().find(|(c, ..)| c.seq as u32 == ids.1)?;
                Some(frame_message_of(c, payload, *taken_ns, out))
            }
            Images::None => None,
        }
    }
}

/// Shows run `cfg.run`'s frames as they are published until its end-of-run message or `stop`.
pub fn watch(
    cfg: &Config,
    viewer: &mut Viewer,
    models: &Models,
    stop: &AtomicBool,
) -> Result<Watched, WatchError> {
    let node = Node::new(&cfg.run, "viewer")?;
    let results = node.input(&topics::results(cfg.queues.results))?;
    let replay = match cfg.source.format {
        SourceFormat::Camera => None,
        _ => Some(Replay::open(cfg)?),
    };
    let mut images = match &replay {
        Some(r) => Images::Dataset(r.frames().into_iter().map(|f| (f.ids(), f)).collect()),
        None => match node.input(&topics::camera(cfg.queues.camera)) {
            Ok(input) => Images::Camera(input, VecDeque::new()),
            Err(e) => {
                tracing::warn!("the camera's service: {e}; frames are shown without images");
                Images::None
            }
        },
    };
    let mut w = Watched::default();
    let mut next_seq: Option<u64> = None;
    let mut payload = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut idle = !images.poll()?;
        // The newest of what waits; the rest are skipped.
        let mut newest: Option<FrameResult> = None;
        while let Some(f) = results.recv()? {
            idle = false;
            if f.end_of_run == 1 {
                w.ended = true;
                // What it published, less what is shown (the newest still to be, below).
                let shown = w.shown + newest.is_some() as u64;
                w.skipped = u64::from(f.frames).saturating_sub(shown);
                break;
            }
            if let Some(n) = next_seq {
                w.skipped += f.seq.saturating_sub(n);
            }
            next_seq = Some(next_seq.map_or(f.seq + 1, |n| n.max(f.seq + 1)));
            if newest.replace(f).is_some() {
                w.skipped += 1;
            }
        }
        if let Some(f) = newest {
            let h = images.frame((f.scene_id, f.im_id), &mut payload);
            w.without_image += h.is_none() as u64;
            let mut objects: Vec<Object> = f.objects().iter().map(Object::of_published).collect();
            // On annotated boxes an object's index is its annotation's in the frame message.
            if let (Some(h), BoxSource::Gt) = (&h, cfg.detector.kind) {
                for o in &mut objects {
                    if let Some(g) = h.objects().get(o.index as usize) {
                        o.set_truth(g);
                    }
                }
            }
            let frame = Frame {
                index: f.seq as i64,
                capture_ns: Some(f.capture_ns),
                image: h.as_ref().map(|h| (h, payload.as_slice())),
                objects,
                classify_ms: Some(f.classify_ns as f64 / 1e6),
                capture_to_result_ms: (f.published_ns > f.capture_ns)
                    .then(|| (f.published_ns - f.capture_ns) as f64 / 1e6),
            };
            viewer.frame(&frame, models, Some(&cfg.detector))?;
            w.shown += 1;
            viewer.count("skipped_frames", w.skipped)?;
        }
        if w.ended {
            break;
        }
        if idle {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    Ok(w)
}
