//! frame-source: replays a BOP split as frames (RGB8 + depth u16 in one zero-copy sample,
//! intrinsics, ground-truth boxes and poses), at a set rate or as fast as the classifier
//! takes them, for a number of loops, from a start frame; ends with a [`StreamEnd`].

use std::time::{Duration, Instant};

use posepipe_cloud::rgbd;
use posepipe_datasets::bop::{Dataset, Frame, Scene};
use posepipe_ipc::bus::{self, send_slice, slice_publisher, Bus, STREAM_END_QUEUE};
use posepipe_ipc::msg::{FrameHeader, GtObject, Point, StreamEnd, MAX_OBJECTS};

use crate::{to_array, Config, StageError};

/// One image of a scene as a frame message: the header (intrinsics, the visible objects'
/// ground truth, at most [`MAX_OBJECTS`]) and the payload (RGB8 then depth u16 LE) in
/// `payload`. `None` (with a warning) when colour and depth sizes differ.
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
            "scene {} image {im}: colour and depth sizes differ; skipped",
            scene.id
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
        .filter(|o| o.bbox_visib.is_some())
        .collect();
    if visible.len() > MAX_OBJECTS {
        tracing::warn!(
            "scene {} image {im}: {} objects, only {MAX_OBJECTS} carried",
            scene.id,
            visible.len()
        );
    }
    for (slot, o) in h.gt.iter_mut().zip(&visible) {
        *slot = GtObject {
            obj_id: o.obj_id,
            visib_fract: o.visib_fract as f32,
            bbox: o.bbox_visib.expect("filtered"),
            camera_from_model: to_array(&o.camera_from_model),
        };
    }
    h.gt_count = visible.len().min(MAX_OBJECTS) as u32;
    payload.clear();
    payload.extend_from_slice(rgb.data.as_flattened());
    payload.extend(depth.data.iter().flat_map(|d| d.to_le_bytes()));
    Ok(Some(h))
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let bus = Bus::new(&cfg.run, "frame-source")?;
    let ds = Dataset::open(&cfg.source.dataset)?;
    let scenes = ds
        .scene_ids(&cfg.source.split)?
        .into_iter()
        .map(|sid| ds.scene(&cfg.source.split, sid))
        .collect::<Result<Vec<_>, _>>()?;
    // Replay order: scenes ascending, images ascending within each.
    let frames: Vec<_> = scenes
        .iter()
        .flat_map(|scene| {
            scene
                .frames
                .iter()
                .map(move |(&im, frame)| (scene, im, frame))
        })
        .collect();
    let topic = bus.topic("frames");
    let publisher = slice_publisher(
        &bus.frames(cfg.queues.frames)?,
        cfg.queues.frames,
        640 * 480 * 5,
    )?;
    let end = bus::publisher(&bus.stream_end()?, STREAM_END_QUEUE)?;
    crate::ready("frame-source");
    let period = (cfg.source.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / cfg.source.fps));
    let mut seq = 0u64;
    let mut sent = 0u64;
    let mut next = Instant::now();
    let mut payload = Vec::new();
    'outer: for pass in 0.. {
        if cfg.source.loops != 0 && pass >= cfg.source.loops {
            break;
        }
        let skip = if pass == 0 { cfg.source.start_frame } else { 0 };
        for (scene, im, frame) in frames.iter().skip(skip) {
            if cfg.source.max_frames != 0 && sent as usize >= cfg.source.max_frames {
                break 'outer;
            }
            if !bus.tick(Duration::ZERO) {
                break 'outer;
            }
            let Some(mut h) = frame_message(seq, scene, *im, frame, &mut payload)? else {
                continue;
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
            send_slice(&publisher, &topic, h, &payload)?;
            seq += 1;
            sent += 1;
        }
    }
    end.send_copy(StreamEnd {
        frames_sent: sent,
        last_seq: seq.saturating_sub(1),
        t_ns: posepipe_ipc::clock::now_ns(),
    })
    .map_err(|e| posepipe_ipc::bus::send_err("stream_end", e))?;
    tracing::info!("frame-source: {sent} frames sent");
    // Keep the node up briefly so subscribers can take the last samples.
    bus.tick(Duration::from_millis(200));
    Ok(())
}
