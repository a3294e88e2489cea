//! frame-source: replays a BOP split as frames (RGB8 + depth u16 in one zero-copy sample,
//! intrinsics, ground-truth boxes and poses), at a set rate or as fast as the classifier
//! takes them, frames chosen by [`FrameSelection`]; ends with a [`StreamEnd`]. A frame that
//! cannot be read is skipped with a warning and counted, and the run goes on.

use std::time::{Duration, Instant};

use posepipe_cloud::rgbd;
use posepipe_datasets::bop::{Dataset, Frame, Scene};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::{FrameHeader, GtObject, Point, StreamEnd, MAX_OBJECTS};
use posepipe_ipc::{topics, Flow, Node};
use posepipe_registration::transform::to_row_major;

use crate::plan::FrameSelection;
use crate::{Config, StageError};

/// A split's scenes, in replay order.
pub struct Replay {
    scenes: Vec<Scene>,
}

impl Replay {
    pub fn open(cfg: &Config) -> Result<Replay, StageError> {
        let ds = Dataset::open(&cfg.source.dataset)?;
        let scenes = ds
            .scene_ids(&cfg.source.split)?
            .into_iter()
            .map(|sid| ds.scene(&cfg.source.split, sid))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Replay { scenes })
    }

    /// Every frame: scenes ascending, images ascending within each.
    pub fn frames(&self) -> Vec<(&Scene, u32, &Frame)> {
        self.scenes
            .iter()
            .flat_map(|scene| {
                scene
                    .frames
                    .iter()
                    .map(move |(&im, frame)| (scene, im, frame))
            })
            .collect()
    }
}

/// One image of a scene as a frame message: the header (intrinsics, the visible objects'
/// ground truth, at most [`MAX_OBJECTS`], the rest counted in `overflow`) and the payload
/// (RGB8 then depth u16 LE) in `payload`. `None` (with a warning) when colour and depth sizes
/// differ.
pub fn frame_message(
    seq: u64,
    scene: &Scene,
    im: u32,
    frame: &Frame,
    payload: &mut Vec<u8>,
) -> Result<Option<FrameHeader>, StageError> {
    let rgb = rgbd::load_color(scene.rgb_path(im))?;
    let depth = rgbd::load_depth_png(scene.depth_path(im))?;
    if (rgb.width, rgb.height) != (depth.width, depth.height) {
        tracing::warn!(
            "scene {} image {im}: colour {}x{} and depth {}x{} differ; skipped",
            scene.id,
            rgb.width,
            rgb.height,
            depth.width,
            depth.height
        );
        return Ok(None);
    }
    let mut h = FrameHeader {
        seq,
        scene_id: scene.id,
        im_id: im,
        width: rgb.width,
        height: rgb.height,
        intrinsics: [
            frame.intrinsics.fx,
            frame.intrinsics.fy,
            frame.intrinsics.cx,
            frame.intrinsics.cy,
        ],
        depth_scale_m: frame.depth_scale_m,
        ..Default::default()
    };
    let visible: Vec<_> = frame
        .objects
        .iter()
        .filter_map(|o| o.bbox_visib.map(|b| (o, b)))
        .collect();
    if visible.len() > MAX_OBJECTS {
        tracing::warn!(
            "scene {} image {im}: {} objects, only {MAX_OBJECTS} carried",
            scene.id,
            visible.len()
        );
    }
    for (slot, (o, bbox)) in h.gt.iter_mut().zip(&visible) {
        *slot = GtObject {
            obj_id: o.obj_id,
            visib_fract: o.visib_fract as f32,
            bbox: *bbox,
            camera_from_model: to_row_major(&o.camera_from_model),
        };
    }
    h.gt_count = visible.len().min(MAX_OBJECTS) as u32;
    h.overflow = visible.len().saturating_sub(MAX_OBJECTS) as u32;
    payload.clear();
    payload.extend_from_slice(rgb.data.as_flattened());
    payload.extend(depth.data.iter().flat_map(|d| d.to_le_bytes()));
    Ok(Some(h))
}

/// [`frame_message`], with an unreadable frame reported and turned into a skip.
pub fn read_frame(
    seq: u64,
    scene: &Scene,
    im: u32,
    frame: &Frame,
    payload: &mut Vec<u8>,
) -> Option<FrameHeader> {
    match frame_message(seq, scene, im, frame, payload) {
        Ok(h) => h,
        Err(e) => {
            tracing::warn!("scene {} image {im}: {e}; skipped", scene.id);
            None
        }
    }
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "frame-source")?;
    let replay = Replay::open(cfg)?;
    let frames = replay.frames();
    let output = node.output(&topics::frames(cfg.queues.frames))?;
    let end = node.output(&topics::stream_end())?;
    let selection = FrameSelection::of(&cfg.source);
    let mut order = selection.order(frames.len());
    let period = (cfg.source.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / cfg.source.fps));
    let (mut sent, mut skipped) = (0u64, 0u64);
    let mut next = Instant::now();
    let mut payload = Vec::new();
    node.run(|stopping| {
        if stopping || selection.enough(sent) {
            return Ok::<_, StageError>(Flow::Done);
        }
        let Some(i) = order.next() else {
            return Ok(Flow::Done);
        };
        let (scene, im, frame) = frames[i];
        let Some(mut h) = read_frame(sent, scene, im, frame, &mut payload) else {
            skipped += 1;
            return Ok(Flow::Busy);
        };
        if let Some(p) = period {
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            next += p;
        }
        h.trace.mark(Point::Capture);
        h.trace.mark(Point::SourceSent);
        output.send(h, &payload)?;
        sent += 1;
        Ok(Flow::Busy)
    })?;
    end.send(StreamEnd {
        frames_sent: sent,
        last_seq: sent.saturating_sub(1),
        frames_skipped: skipped,
        t_ns: now_ns(),
    })?;
    tracing::info!("frame-source: {sent} frames sent, {skipped} skipped");
    // Keep the node up briefly so subscribers can take the last samples.
    node.tick(Duration::from_millis(200));
    Ok(())
}
