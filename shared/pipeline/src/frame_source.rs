//! frame-source: replays a BOP split (with its annotations: boxes and poses) or a recording
//! without annotations (TUM RGB-D lists or a folder of colour/depth PNG pairs, with the
//! config's camera) as frames (RGB8 + depth u16 in one zero-copy sample and the intrinsics), at
//! a set rate or as fast as the classifier takes them, frames chosen by [`FrameSelection`];
//! ends with a [`StreamEnd`]. A live camera (`format = "camera"`) is [`crate::camera_source`]. A frame that cannot be read (a missing or unreadable image,
//! colour and depth of different sizes) is skipped with a warning and counted, and the run goes
//! on.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use posepipe_cloud::rgbd;
use posepipe_datasets::bop::{Dataset, Frame, Scene};
use posepipe_datasets::recording;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::{
    FrameHeader, GtObject, Point, SkipReason, StreamEnd, MAX_OBJECTS, SKIP_REASONS,
};
use posepipe_ipc::node::SliceOutput;
use posepipe_ipc::{topics, Node, Stage};
use posepipe_registration::transform::to_row_major;

use crate::camera_source::Sent;
use crate::StageError;
use posepipe_config::Config;
use posepipe_config::{Camera, SourceFormat};
use posepipe_stages::plan::FrameSelection;

/// What a source replays, in order.
pub enum Replay {
    /// A BOP split's scenes.
    Bop(Vec<Scene>),
    /// A recording's (colour, depth) image pairs and its camera.
    Pairs(Vec<(PathBuf, PathBuf)>, Camera),
}

/// One frame of a replay.
#[derive(Clone, Copy)]
pub enum FrameRef<'a> {
    Bop {
        scene: &'a Scene,
        im: u32,
        frame: &'a Frame,
    },
    Pair {
        index: u32,
        rgb: &'a Path,
        depth: &'a Path,
        camera: &'a Camera,
    },
}

impl FrameRef<'_> {
    /// The `(scene_id, im_id)` its frame message carries (a recording's pair: scene 0, its
    /// index).
    pub fn ids(&self) -> (u32, u32) {
        match self {
            FrameRef::Bop { scene, im, .. } => (scene.id, *im),
            FrameRef::Pair { index, .. } => (0, *index),
        }
    }
}

impl Replay {
    pub fn open(cfg: &Config) -> Result<Replay, StageError> {
        let src = &cfg.source;
        let camera = || {
            src.camera.ok_or_else(|| {
                StageError::Recording("source.camera is needed for a recording".into())
            })
        };
        match src.format {
            SourceFormat::Bop => {
                let ds = Dataset::open(&src.dataset)?;
                let scenes = ds
                    .scene_ids(&src.split)?
                    .into_iter()
                    .map(|sid| ds.scene(&src.split, sid))
                    .collect::<Result<Vec<_>, _>>()?;
                Ok(Replay::Bop(scenes))
            }
            SourceFormat::Tum => Ok(Replay::Pairs(recording::tum_pairs(&src.dataset)?, camera()?)),
            SourceFormat::RgbdFolder => {
                Ok(Replay::Pairs(recording::folder_pairs(&src.dataset)?, camera()?))
            }
            SourceFormat::Camera => Err(StageError::Recording(
                "source.format = \"camera\" is a live camera, not a recording to replay: run it with `posepipe launch`".into(),
            )),
        }
    }

    /// Every frame: scenes ascending, images ascending within each; a recording's pairs in
    /// order.
    pub fn frames(&self) -> Vec<FrameRef<'_>> {
        match self {
            Replay::Bop(scenes) => scenes
                .iter()
                .flat_map(|scene| {
                    scene
                        .frames
                        .iter()
                        .map(move |(&im, frame)| FrameRef::Bop { scene, im, frame })
                })
                .collect(),
            Replay::Pairs(pairs, camera) => pairs
                .iter()
                .enumerate()
                .map(|(i, (rgb, depth))| FrameRef::Pair {
                    index: i as u32,
                    rgb,
                    depth,
                    camera,
                })
                .collect(),
        }
    }
}

/// A recording's pair as a frame message (no annotations; `im_id` is the pair's index).
pub fn pair_message(
    seq: u64,
    index: u32,
    rgb_path: &Path,
    depth_path: &Path,
    camera: &Camera,
    payload: &mut Vec<u8>,
) -> Result<Option<FrameHeader>, StageError> {
    let rgb = rgbd::load_color(rgb_path)?;
    let depth = rgbd::load_depth_png(depth_path)?;
    if (rgb.width, rgb.height) != (depth.width, depth.height) {
        tracing::warn!(
            "{}: colour {}x{} and depth {}x{} differ; skipped",
            rgb_path.display(),
            rgb.width,
            rgb.height,
            depth.width,
            depth.height
        );
        return Ok(None);
    }
    payload.clear();
    payload.extend_from_slice(rgb.data.as_flattened());
    payload.extend(depth.data.iter().flat_map(|d| d.to_le_bytes()));
    Ok(Some(FrameHeader {
        seq,
        scene_id: 0,
        im_id: index,
        width: rgb.width,
        height: rgb.height,
        intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
        depth_scale_m: camera.depth_scale_m,
        ..Default::default()
    }))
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
    // No image larger than the dataset's camera (camera.json) is decoded.
    let limits = scene
        .image_size
        .map(|(max_width, max_height)| rgbd::ImageLimits {
            max_width,
            max_height,
        })
        .unwrap_or_default();
    let rgb = rgbd::load_color_within(scene.rgb_path(im), limits)?;
    let depth = rgbd::load_depth_png_within(scene.depth_path(im), limits)?;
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

/// The message of one frame of a replay; a frame that cannot be read is reported (a
/// warning naming it) and turned into a skip with its reason.
pub fn read_frame(
    seq: u64,
    frame: FrameRef,
    payload: &mut Vec<u8>,
) -> Result<FrameHeader, SkipReason> {
    let (read, what) = match frame {
        FrameRef::Bop { scene, im, frame } => (
            frame_message(seq, scene, im, frame, payload),
            format!("scene {} image {im}", scene.id),
        ),
        FrameRef::Pair {
            index,
            rgb,
            depth,
            camera,
        } => (
            pair_message(seq, index, rgb, depth, camera, payload),
            format!("pair {index} ({})", rgb.display()),
        ),
    };
    match read {
        Ok(Some(h)) => Ok(h),
        Ok(None) => Err(SkipReason::SizesDiffer),
        Err(e) => {
            tracing::warn!("{what}: {e}; skipped");
            Err(SkipReason::Unreadable)
        }
    }
}

/// Bytes of the stream's frame samples: the first readable frame's (a frame of another size
/// is skipped and counted), or [`topics::FRAME_SLICE_LEN`] when none is readable.
pub fn frame_len(replay: &Replay, cfg: &Config) -> usize {
    let frames = replay.frames();
    let mut payload = Vec::new();
    FrameSelection::of(&cfg.source)
        .order(frames.len())
        .take(frames.len())
        .find_map(|i| {
            read_frame(0, frames[i], &mut payload)
                .ok()
                .map(|h| h.payload_len())
        })
        .unwrap_or(topics::FRAME_SLICE_LEN)
}

/// The frame-source process: reads each frame ahead, sends it when its time comes.
struct Source<'a> {
    frames: &'a [FrameRef<'a>],
    selection: FrameSelection,
    order: Box<dyn Iterator<Item = usize> + 'a>,
    frame_len: usize,
    output: SliceOutput<FrameHeader, u8>,
    payload: Vec<u8>,
    /// The frame read and waiting for its time.
    ready: Option<FrameHeader>,
    period: Option<Duration>,
    next: Instant,
    sent: u64,
    skipped: [u64; SKIP_REASONS],
    at_end: bool,
}

/// What happens to the source: a frame is to be read, or the one read is due.
enum Event {
    Read(usize),
    Send,
}

impl Source<'_> {
    fn skip(&mut self, why: SkipReason) {
        self.skipped[why as usize - 1] += 1;
    }

    fn on_read(&mut self, i: usize) {
        let h = match read_frame(self.sent, self.frames[i], &mut self.payload) {
            Ok(h) => h,
            Err(why) => return self.skip(why),
        };
        if self.payload.len() != self.frame_len {
            tracing::warn!(
                "frame {i}: {}x{}, not the stream's size ({} bytes a frame); skipped",
                h.width,
                h.height,
                self.frame_len
            );
            return self.skip(SkipReason::NotStreamSize);
        }
        self.ready = Some(h);
    }

    fn on_send(&mut self) -> Result<(), StageError> {
        let Some(mut h) = self.ready.take() else {
            return Ok(());
        };
        if let Some(p) = self.period {
            self.next += p;
        }
        h.trace.mark(Point::Capture);
        h.trace.mark(Point::SourceSent);
        self.output.send(h, &self.payload)?;
        self.sent += 1;
        Ok(())
    }
}

impl Stage for Source<'_> {
    type Event = Event;
    type Error = StageError;

    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        if self.ready.is_some() {
            let due = self.period.is_none() || Instant::now() >= self.next;
            return Ok(due.then_some(Event::Send));
        }
        match self.order.next() {
            Some(i) => Ok(Some(Event::Read(i))),
            None => {
                self.at_end = true;
                Ok(None)
            }
        }
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        match event {
            Event::Read(i) => {
                self.on_read(i);
                Ok(())
            }
            Event::Send => self.on_send(),
        }
    }

    fn wake_at(&self) -> Option<Instant> {
        self.ready.and(self.period).map(|_| self.next)
    }

    fn finished(&self) -> bool {
        self.at_end || self.selection.enough(self.sent)
    }
}

/// Bytes of the stream's frame samples: a live camera's `source.frame_size`, else the
/// replay's ([`frame_len`]).
pub fn stream_frame_len(cfg: &Config) -> Result<usize, StageError> {
    if cfg.source.format == SourceFormat::Camera {
        return Ok(crate::camera_source::frame_len(cfg));
    }
    Ok(frame_len(&Replay::open(cfg)?, cfg))
}

/// Replays the config's frames.
fn replay(cfg: &Config, node: &Node) -> Result<Sent, StageError> {
    let replay = Replay::open(cfg)?;
    let frames = replay.frames();
    let selection = FrameSelection::of(&cfg.source);
    let frame_len = frame_len(&replay, cfg);
    let mut source = Source {
        frames: &frames,
        order: Box::new(selection.order(frames.len())),
        selection,
        frame_len,
        output: node.output(&posepipe_config::topology::frames_topic(cfg, frame_len))?,
        payload: Vec::new(),
        ready: None,
        period: (cfg.source.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / cfg.source.fps)),
        next: Instant::now(),
        sent: 0,
        skipped: [0; SKIP_REASONS],
        at_end: false,
    };
    node.run(&mut source)?;
    Ok((source.sent, source.skipped, source.output))
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "frame-source")?;
    let end = node.output(&topics::stream_end())?;
    let ((sent, skipped, frames), camera) = match cfg.source.format {
        SourceFormat::Camera => {
            let (sent, seen) = crate::camera_source::run(cfg, &node)?;
            (sent, Some(seen))
        }
        _ => (replay(cfg, &node)?, None),
    };
    let skipped_total: u64 = skipped.iter().sum();
    end.send(StreamEnd {
        frames_sent: sent,
        last_seq: sent.saturating_sub(1),
        frames_skipped: skipped_total,
        skipped_by_reason: skipped,
        t_ns: now_ns(),
        ..Default::default()
    })?;
    crate::report::write_with_camera(cfg, &node, "frame-source", camera)?;
    tracing::info!("frame-source: {sent} frames sent, {skipped_total} skipped");
    // A sample lives in its writer's shared memory: keep the frames writer and the node up
    // briefly so the readers can take the last ones.
    node.tick(Duration::from_millis(200));
    drop(frames);
    Ok(())
}
