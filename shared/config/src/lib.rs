//! The launch config (TOML). Every field has a default; a minimal file names the dataset. The
//! basic keys a user changes are shown first; every stage parameter below them has the
//! default written next to it (leaving a key out gives that value).
//!
//! ```toml
//! run = "posepipe"            # service namespace: runs with different names do not meet
//! # target = "mug_1"           # target mode: only this instance (name or model id) is
//!                              # registered; the others are classified only
//! [source]
//! format = "bop"               # or a recording without annotations: "tum" (rgb.txt and
//!                              # depth.txt lists) or "rgbd-folder" (rgb/ and depth/ PNGs
//!                              # paired by name), with
//!                              # camera = { fx = 525.0, fy = 525.0, cx = 319.5, cy = 239.5,
//!                              #            depth_scale_m = 0.0002 }
//!                              # or "camera": live frames another program publishes on
//!                              # posepipe/<run>/camera (posepipe_ipc::camera; intrinsics
//!                              # from each frame); the run ends on SIGTERM or max_frames
//! frame_size = [640, 480]      # format "camera": the camera's frames (others are skipped)
//! dataset = "target/demo/synth"
//! split = "test"               # the BOP split
//! fps = 0.0                    # 0: as fast as the consumers take frames
//! # overload = "block"         # when the pipeline is behind: "block" (every frame waits its
//!                              # turn: datasets, evaluation; the default but for cameras) or
//!                              # "newest" (the default for format "camera": the frames queue
//!                              # drops its oldest, the classifier takes the newest frame and
//!                              # skips the older ones, counted as stale, and takes none while
//!                              # a job waits for a worker)
//! loops = 1                    # replays of the split (0: forever)
//! start_frame = 0              # skip this many frames of the first pass
//! max_frames = 0               # stop after this many frames (0: no limit)
//! [detector]
//! kind = "gt"                  # the dataset's boxes (the paper's protocol), or "depth":
//!                              # proposals from the depth image (posepipe-detect)
//! mask = true                  # a proposal registers the points under its mask (false:
//!                              # every pixel of its box, as with annotated boxes)
//! [classifier]
//! enabled = true               # false: the ground-truth instance (the paper's oracle)
//! model = "target/demo/classifier.json"
//! threads = 1
//! min_score = 0.0              # top probability under this: `unknown`, not registered
//! [coarse]
//! enabled = true
//! db = "target/demo/models.ppdb"
//! workers = 2                  # local worker processes; 0: only workers of other hosts
//!                              # (posepipe-bridge; with none heard, jobs fail after
//!                              # supervise.worker_timeout_ms)
//! remote_workers = []          # ids of other hosts' workers, whose heartbeats come through
//!                              # posepipe-bridge (its --workers default); the dispatcher
//!                              # refuses heartbeats of any id that is neither these nor a
//!                              # local worker's (0..workers)
//! method = "ransac"            # or "fgr"
//! seed = 0                     # RANSAC's and FGR's random streams
//! every_n_frames = 1           # cadence: one instance at most every N frames ...
//! every_ms = 0                 # ... and at most every T ms (0: no limit)
//! verify_below = 0.9           # stage 1 less sure than this (or its instance not found):
//!                              # its runners-up are registered too, the instance that
//!                              # explains the box best kept (0: never)
//! verify_runners_up = 1        # how many runners-up (at most 2)
//! color_weighted = true        # the view refined: most inliers weighted by colour
//!                              # agreement (false: inliers alone, the paper)
//! [refine]
//! enabled = true               # ICP of every coarse result
//! [sink]
//! out = "target/pipeline"      # results.jsonl, results_bop.csv, summary.json, config.toml
//! max_open_frames = 1024       # watermark: a frame this far behind the newest is closed
//!                              # (its missing objects `lost`); results for it count as late
//!
//! # Advanced: every stage parameter, with its default.
//! [detector.depth]             # see posepipe_detect::DetectParams
//! sample_stride = 4
//! plane_iterations = 200
//! plane_distance_m = 0.01
//! max_tilt_deg = 60.0
//! margin_m = 0.006
//! max_height_m = 0.5
//! extent_margin_m = 0.02
//! continuity_m = 0.01
//! continuity_rel = 0.01
//! min_points = 300
//! min_size_m = 0.03
//! max_size_m = 0.5
//! merge_overlap = 0.25          # fragments of one object: their boxes overlap this much,
//! merge_gap_m = 0.01            # ... their 3-D boxes this near,
//! merge_growth = 1.25           # ... together at most this much larger (3-D diagonal)
//! top_face_m = 0.02             # a top face seen at a grazing angle: level, as high as its
//! top_face_gap_m = 0.03         # object, this near it
//! support_m = 0.04              # an object's lowest points this near the surface (unless a
//!                               # nearer object hides its bottom)
//! attached_above_m = 0.015      # a small part this far off the surface, touching a larger
//!                               # one, is part of it (a mug's handle)
//! crease_arm_px = 6             # concave creases part objects standing against each other:
//! crease_depth = 0.4            # the test's arm (0: off) and depth (over half the chord)
//! bridge_px = 2                 # near a crease, strips up to twice this wide join nothing
//!                               # (the gaps of a crease found in part; 0: off)
//! seed = 0
//! [prepare]                    # scene crops; left out: as the database's views were prepared
//! # voxel_m = 0.01              # keypoint spacing (the fine cloud uses half)
//! # normal_radius_m = 0.02
//! # fpfh_radius_m = 0.05
//! min_points = 100             # fewer scene points in a box: not registered (no_points)
//! [coarse.ransac]
//! max_correspondence_m = 0.01
//! edge_length_ratio = 0.9
//! max_iterations = 100000
//! confidence = 0.999
//! # max_validation = 500       # stop after this many verified hypotheses (default: no limit)
//! min_inliers = 3
//! candidates = 5
//! [coarse.fgr]
//! max_correspondence_m = 0.01
//! division_factor = 1.4
//! iterations = 64
//! tuple_scale = 0.95
//! max_tuples = 1000
//! tuple_test = true
//! min_inliers = 3
//! runs = 8                     # a run with fewer than confident_inliers inliers is repeated
//! confident_inliers = 12       # from another tuple sample, up to runs in all (most inliers
//! candidates = 5               # win; distinct poses go to stage 3 as candidates)
//! [refine.icp]
//! method = "point-to-plane"    # "point-to-point", or "colored": point-to-plane, then
//!                              # coloured ICP kept where more of the view lands on its colour
//! max_correspondence_m = 0.01
//! relative_fitness = 1e-6
//! relative_rmse = 1e-6
//! max_iterations = 30
//! update_rotation_rad = 0.0    # small_gicp's stop rule (0: off, as Open3D)
//! update_translation_m = 0.0
//! lambda_geometric = 0.968     # coloured ICP: geometric weight (photometric: 1 - this)
//! damping = 0.0                # Levenberg-Marquardt damping of the step (0: Open3D's solve)
//! [refine.turns]               # turns about the model's principal axes the pose is checked
//! step_deg = 30.0              # against (0: off); candidates cover >= min_overlap_ratio as
//! min_overlap_ratio = 0.8      # many scene points; the refine best by scene points their
//! refine = 1                   # surface explains with colour are refined (the view facing
//! max_points = 200             # the camera) and win by that count; max_points: scene points screened
//! [queues]                     # per input: depth and drop-oldest | block
//! frames = { depth = 4, policy = "block" }
//! jobs = { depth = 4, policy = "block" }
//! coarse = { depth = 8, policy = "block" }
//! poses = { depth = 64, policy = "block" }
//! follow = { depth = 8, policy = "block" }   # tracked objects to the refiner; also the
//!                              # follows awaiting an answer before new frames wait
//! detections = { depth = 64, policy = "block" }
//! results = { depth = 64, policy = "drop-oldest" }  # published frames, for other programs:
//!                              # a slow subscriber loses the oldest, never stalls the run
//! camera = { depth = 2, policy = "drop-oldest" }    # format "camera": frames not taken in
//!                              # time are replaced by newer ones (never "block")
//! [track]                      # see pipeline::track (owner: the classifier; needs the refiner)
//! enabled = false              # follow each object by ICP from its last pose; coarse only for
//!                              # a new object, on loss, and every check_every_n_frames
//! check_every_n_frames = 15
//! check_every_s = 1.0          # live through the processes: a check this long after the
//!                              # last, in capture time (0: check_every_n_frames there too)
//! check_margin = 0.1           # a check replaces the followed pose only when coarse + ICP
//!                              # scores (fitness x colour agreement) this much higher
//! min_fitness = 0.3            # a tracked ICP under this fitness, ...
//! max_rmse_m = 0.006           # ... over this RMSE, ...
//! max_jump_m = 0.02            # ... or this far from its prediction has lost the object
//!                              # (at 30 Hz a hand-held camera moves ~1 cm, ~1 deg a frame)
//! max_jump_deg = 10.0
//! match_iou = 0.3              # proposals: a track of the same instance overlapping this much
//! match_distance_m = 0.05      # ... or with its centroid this close
//! max_missed_frames = 5        # a track unseen longer ends
//! icp_damping = 0.001          # tracked ICP's damping (free directions of symmetric shapes)
//! merged_views = false         # follow every stored view merged (the whole model) instead of
//!                              # the view coarse chose (measured: no better, less precise)
//! follow_voxel_m = 0.0075       # a followed view's points on this grid (0: its stored fine
//!                              # cloud, ~4x the points)
//! follow_normal_radius_m = 0.012 # a follow's crop normals from this radius (0: prepare's)
//! follow_association = "nearest" # a follow's pairs: nearest points on the prepared crop;
//!                              # "projective": around each model point's pixel on the crop's
//!                              # grid (no voxel grid or tree; not with refine.icp "colored")
//! # reclassify_every_n_frames = 30  # a box continuing one of the frame before keeps its
//!                              # stage-1 instance this long without the CNN (then one
//!                              # such box a frame is classified again). Unset: 30 with
//!                              # tracking, 1 in target mode without it (one box a frame
//!                              # classified in turn); 0: every box of every frame
//! # classify_per_frame = 1     # at most this many boxes through stage 1 a frame (0: no
//!                              # limit; new boxes first, the others `unclassified` until a
//!                              # later frame): a new scene costs no more than its next frames.
//!                              # Unset: 1 in target mode with tracking, else no limit
//! wait_for_poses = false       # processes: plan a frame only once every track's answer is
//!                              # in (one process's decisions; `eval --processes --track`).
//!                              # Off (live): no frame waits for coarse registration either;
//!                              # a track's coarse answer goes to the track (pipeline::catch_up)
//! [supervise]
//! restart_workers = true       # a worker that dies is started again and rejoins
//! grace_ms = 2000              # stop: SIGTERM, this long, then SIGKILL
//! worker_timeout_ms = 5000     # a worker silent this long (it beats every 100 ms from a
//!                              # thread of its own, busy or not) is dead; its jobs are retried
//! stall_ms = 10000             # watchdog: report a stage that has not moved this long (at
//!                              # least 3 frame periods of a paced source) while a stage
//!                              # feeding it has (0: off)
//! ```

pub mod latency;
pub mod ranges;
pub mod record;
pub mod topology;
pub mod track;

pub use track::{FollowAssociation, TrackParams};

use std::path::{Path, PathBuf};

use posepipe_detect::DetectParams;
use posepipe_ipc::{Policy, Queue};
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::icp::IcpParams;
use posepipe_registration::pipeline::{Coarse, CoarseMethod, PrepareParams};
use posepipe_registration::turns::TurnParams;
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub run: String,
    pub source: Source,
    pub detector: DetectorStage,
    pub classifier: ClassifierStage,
    pub prepare: PrepareStage,
    pub coarse: CoarseStage,
    pub refine: RefineStage,
    pub sink: Sink,
    pub queues: Queues,
    pub supervise: Supervise,
    pub track: crate::track::TrackParams,
    /// Target mode: only this instance (a name, or a model id as a number) goes through
    /// stages 2 and 3; every other object is classified only.
    pub target: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Source {
    /// What `dataset` holds.
    pub format: SourceFormat,
    pub dataset: PathBuf,
    /// The BOP split to replay.
    pub split: String,
    /// The camera of a recording (`tum`, `rgbd-folder`); a BOP dataset carries its own, and
    /// a live camera's frames theirs.
    pub camera: Option<Camera>,
    /// A live camera's frame size, `[width, height]` pixels (format `camera`).
    pub frame_size: [u32; 2],
    pub fps: f64,
    /// What happens when the pipeline is behind the source; `None`: [`Overload::Newest`] for a
    /// live camera, [`Overload::Block`] otherwise ([`Config::overload`]).
    pub overload: Option<Overload>,
    pub loops: u32,
    pub start_frame: usize,
    pub max_frames: usize,
}

/// When the pipeline is behind the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Overload {
    /// Every frame waits its turn (a dataset, an evaluation: nothing skipped).
    Block,
    /// The newest frame is served: the frames queue drops its oldest, the classifier skips
    /// the frames older than the newest it has (counted as stale) and takes none while a job
    /// waits for a worker, so a frame is never served behind a backlog.
    Newest,
}

/// What the source replays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceFormat {
    /// A BOP dataset's split (annotations included).
    Bop,
    /// A TUM RGB-D recording: `rgb.txt` and `depth.txt` (timestamp, file) beside the images;
    /// each colour image is paired with the depth image nearest in time (within 20 ms).
    Tum,
    /// A folder with `rgb/` and `depth/` PNGs paired by file name, in name order.
    RgbdFolder,
    /// Live frames another program publishes on `posepipe/<run>/camera`
    /// (`posepipe_ipc::camera`).
    Camera,
}

/// A recording's pinhole camera: pixels, and metres per depth unit (TUM: 0.0002; 1 mm: 0.001).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub depth_scale_m: f32,
}

/// Where the object boxes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BoxSource {
    /// The dataset's annotated visible boxes.
    Gt,
    /// Proposals found in the depth image.
    Depth,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorStage {
    pub kind: BoxSource,
    /// A proposal registers its own points (its mask), not every pixel of its box.
    pub mask: bool,
    pub depth: DetectParams,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierStage {
    pub enabled: bool,
    pub model: PathBuf,
    pub threads: usize,
    /// Objects whose top class probability is under this are `unknown` and not registered.
    pub min_score: f32,
}

/// How scene crops are prepared. The sizes must be those the database's views were prepared
/// with (views and scene are described alike); left out, they are read from the database.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PrepareStage {
    pub voxel_m: Option<f64>,
    pub normal_radius_m: Option<f32>,
    pub fpfh_radius_m: Option<f32>,
    /// Fewest scene points in a box worth registering.
    pub min_points: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoarseStage {
    pub enabled: bool,
    pub db: PathBuf,
    pub workers: u32,
    /// Worker ids served over the bridge (the dispatcher takes heartbeats of these and of
    /// the local ids `0..workers`, and no others).
    pub remote_workers: Vec<u32>,
    pub method: CoarseMethod,
    pub seed: u64,
    pub every_n_frames: u64,
    pub every_ms: u64,
    /// Stage 1's top probability under which its runners-up are registered too and the best
    /// explained instance kept (`posepipe_stages::verify`; 0: never).
    pub verify_below: f32,
    /// How many of stage 1's runners-up such a box registers (at most `RUNNERS_UP`, 2).
    pub verify_runners_up: usize,
    /// Stage 3's view: most coarse inliers weighted by colour agreement (false: inliers
    /// alone, the paper's rule).
    pub color_weighted: bool,
    pub ransac: RansacParams,
    pub fgr: FgrParams,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineStage {
    pub enabled: bool,
    pub icp: IcpParams,
    /// Turns of the refined pose that only colour tells apart (posepipe_registration::turns).
    pub turns: TurnParams,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sink {
    pub out: PathBuf,
    /// Frames the sink keeps open behind the newest one it has seen; older ones are closed,
    /// so its state stays bounded on an endless run.
    pub max_open_frames: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Queues {
    pub frames: Queue,
    pub jobs: Queue,
    pub coarse: Queue,
    pub poses: Queue,
    /// Tracked objects to follow, classifier -> refiner; also how many follows may wait for
    /// the refiner's answer before the classifier leaves new frames queued.
    pub follow: Queue,
    pub detections: Queue,
    pub results: Queue,
    /// A live camera's frames, camera -> frame-source (drop-oldest: the newest frame wins).
    pub camera: Queue,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Supervise {
    pub restart_workers: bool,
    pub grace_ms: u64,
    pub worker_timeout_ms: u64,
    /// The launcher's watchdog reports a stage that has not moved this long while a stage
    /// feeding it has (0: off).
    pub stall_ms: u64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            run: "posepipe".into(),
            source: Source::default(),
            detector: DetectorStage::default(),
            classifier: ClassifierStage::default(),
            prepare: PrepareStage::default(),
            coarse: CoarseStage::default(),
            refine: RefineStage::default(),
            sink: Sink::default(),
            queues: Queues::default(),
            supervise: Supervise::default(),
            track: Default::default(),
            target: None,
        }
    }
}

impl Default for Source {
    fn default() -> Self {
        Source {
            format: SourceFormat::Bop,
            dataset: "target/demo/synth".into(),
            split: "test".into(),
            camera: None,
            frame_size: [640, 480],
            fps: 0.0,
            overload: None,
            loops: 1,
            start_frame: 0,
            max_frames: 0,
        }
    }
}

impl Default for ClassifierStage {
    fn default() -> Self {
        ClassifierStage {
            enabled: true,
            model: "target/demo/classifier.json".into(),
            threads: 1,
            min_score: 0.0,
        }
    }
}

impl Default for DetectorStage {
    fn default() -> Self {
        DetectorStage {
            kind: BoxSource::Gt,
            mask: true,
            depth: DetectParams::default(),
        }
    }
}

impl Default for CoarseStage {
    fn default() -> Self {
        CoarseStage {
            enabled: true,
            db: "target/demo/models.ppdb".into(),
            workers: 2,
            remote_workers: Vec::new(),
            method: CoarseMethod::Ransac,
            seed: 0,
            every_n_frames: 1,
            every_ms: 0,
            verify_below: 0.9,
            verify_runners_up: 1,
            color_weighted: true,
            ransac: RansacParams::default(),
            fgr: FgrParams::default(),
        }
    }
}

impl Default for PrepareStage {
    fn default() -> Self {
        PrepareStage {
            voxel_m: None,
            normal_radius_m: None,
            fpfh_radius_m: None,
            min_points: 100,
        }
    }
}

impl Default for RefineStage {
    fn default() -> Self {
        RefineStage {
            enabled: true,
            icp: IcpParams::default(),
            turns: TurnParams::default(),
        }
    }
}

impl Default for Sink {
    fn default() -> Self {
        Sink {
            out: "target/pipeline".into(),
            max_open_frames: 1024,
        }
    }
}

impl Default for Queues {
    fn default() -> Self {
        Queues {
            frames: Queue::new(4, Policy::Block),
            jobs: Queue::new(4, Policy::Block),
            coarse: Queue::new(8, Policy::Block),
            poses: Queue::new(64, Policy::Block),
            follow: Queue::new(8, Policy::Block),
            detections: Queue::new(64, Policy::Block),
            results: Queue::new(64, Policy::DropOldest),
            camera: Queue::new(2, Policy::DropOldest),
        }
    }
}

impl Default for Supervise {
    fn default() -> Self {
        Supervise {
            restart_workers: true,
            grace_ms: 2000,
            worker_timeout_ms: 5000,
            stall_ms: 10_000,
        }
    }
}

/// Why a config could not be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    /// A value is out of range, or a stage needs something that is not there.
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

impl Config {
    /// Reads and checks a config; relative paths are taken from the current directory.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let config: Config = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        config.check().map_err(|reason| ConfigError::Invalid {
            path: path.to_owned(),
            reason,
        })?;
        Ok(config)
    }

    /// Every numeric key in its range ([`crate::ranges`]), then the rules between keys
    /// (`load` runs it; a config built in code, as `posepipe eval` does, calls it itself).
    pub fn check(&self) -> Result<(), String> {
        if self.run.is_empty()
            || !self
                .run
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(format!(
                "run `{}` must be letters, digits, - or _",
                self.run
            ));
        }
        crate::ranges::check(self)?;
        let mut remote = self.coarse.remote_workers.clone();
        remote.sort_unstable();
        if let Some(w) = remote.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("coarse.remote_workers lists worker {} twice", w[0]));
        }
        if let Some(id) = remote.iter().find(|&&id| id < self.coarse.workers) {
            return Err(format!(
                "coarse.remote_workers: {id} is a local worker's id (0..{}, coarse.workers)",
                self.coarse.workers
            ));
        }
        let live = self.source.format == SourceFormat::Camera;
        if live {
            let [w, h] = self.source.frame_size;
            let max = posepipe_ipc::camera::MAX_SIDE;
            if !(1..=max).contains(&w) || !(1..=max).contains(&h) {
                return Err(format!(
                    "source.frame_size sides must be in [1, {max}], got [{w}, {h}]"
                ));
            }
            if self.queues.camera.policy != posepipe_ipc::Policy::DropOldest {
                return Err(
                    "queues.camera.policy must be \"drop-oldest\": a camera does not wait".into(),
                );
            }
        }
        if !matches!(self.source.format, SourceFormat::Bop | SourceFormat::Camera)
            && self.source.camera.is_none()
        {
            return Err(
                "source.camera = { fx, fy, cx, cy, depth_scale_m } is needed for a recording"
                    .into(),
            );
        }
        if self.track.enabled
            && self.track.follow_association == FollowAssociation::Projective
            && self.refine.icp.method == posepipe_registration::icp::IcpMethod::Colored
        {
            return Err(
                "track.follow_association = \"projective\" runs point-to-plane or \
                        point-to-point ICP: refine.icp.method = \"colored\" needs \"nearest\""
                    .into(),
            );
        }
        if self.refine.enabled && !self.coarse.enabled {
            return Err(
                "refine.enabled needs coarse.enabled: ICP starts from the coarse pose".into(),
            );
        }
        Ok(())
    }

    /// The paper's budgets and rules for stages 2 and 3, in place: RANSAC up to 4M hypotheses
    /// stopping after 500 validations ([`RansacParams::paper`]), FGR 100 iterations without
    /// restarts, the view with the most inliers (>= 3, no colour weighting), one ICP start
    /// (one coarse candidate), point-to-plane ICP at 1 cm, no stage-1 verification, no turn
    /// search, stage 1 on one thread. Seeds, the cadence and the other keys stay as they were;
    /// the database's views (`posepipe build-db`, ten by default) are the paper's count.
    pub fn paper_protocol(&mut self) {
        let c = &mut self.coarse;
        c.ransac = RansacParams {
            min_inliers: 3,
            candidates: 1,
            max_correspondence_m: 0.01,
            ..RansacParams::paper()
        };
        c.fgr = FgrParams {
            min_inliers: 3,
            max_correspondence_m: 0.01,
            ..FgrParams::paper()
        };
        c.verify_below = 0.0;
        c.color_weighted = false;
        let r = &mut self.refine;
        r.icp.method = posepipe_registration::icp::IcpMethod::PointToPlane;
        r.icp.max_correspondence_m = 0.01;
        r.turns.step_deg = 0.0;
        self.classifier.threads = 1;
    }

    /// The run's overload rule: `source.overload`, else newest for a live camera and block
    /// for everything else.
    pub fn overload(&self) -> Overload {
        self.source.overload.unwrap_or(match self.source.format {
            SourceFormat::Camera => Overload::Newest,
            _ => Overload::Block,
        })
    }

    /// The coarse method with its settings, seeded by `coarse.seed`.
    pub fn coarse_params(&self) -> Coarse {
        match self.coarse.method {
            CoarseMethod::Ransac => Coarse::Ransac(RansacParams {
                seed: self.coarse.seed,
                ..self.coarse.ransac.clone()
            }),
            CoarseMethod::Fgr => Coarse::Fgr(FgrParams {
                seed: self.coarse.seed,
                ..self.coarse.fgr.clone()
            }),
        }
    }

    /// Scene preparation: the database's (`stored`), where the config says nothing. A size
    /// the config gives must equal the database's: features of differently prepared clouds
    /// do not match.
    pub fn prepare_params(&self, stored: &PrepareParams) -> Result<PrepareParams, String> {
        let p = &self.prepare;
        let check = |name: &str, given: Option<f64>, db: f64| {
            match given {
            Some(v) if (v - db).abs() > 1e-9 => Err(format!(
                "prepare.{name} = {v} but the database {} was built with {db}; rebuild it with `posepipe build-db` or leave the key out",
                self.coarse.db.display()
            )),
            _ => Ok(()),
        }
        };
        check("voxel_m", p.voxel_m, stored.voxel_m)?;
        check(
            "normal_radius_m",
            p.normal_radius_m.map(f64::from),
            stored.normal_radius_m as f64,
        )?;
        check(
            "fpfh_radius_m",
            p.fpfh_radius_m.map(f64::from),
            stored.fpfh_radius_m as f64,
        )?;
        Ok(PrepareParams {
            viewpoint: [0.0; 3],
            ..stored.clone()
        })
    }

    /// What the stages need on disk; the launcher refuses to start without it.
    pub fn missing_inputs(&self) -> Vec<String> {
        let mut missing = Vec::new();
        let d = &self.source.dataset;
        match self.source.format {
            SourceFormat::Bop if !d.join(&self.source.split).is_dir() => missing.push(format!(
                "source: no split `{}` in dataset {}",
                self.source.split,
                d.display()
            )),
            SourceFormat::Tum if !d.join("rgb.txt").is_file() || !d.join("depth.txt").is_file() => {
                missing.push(format!(
                    "source: no rgb.txt and depth.txt in {}",
                    d.display()
                ))
            }
            SourceFormat::RgbdFolder if !d.join("rgb").is_dir() || !d.join("depth").is_dir() => {
                missing.push(format!(
                    "source: no rgb/ and depth/ folders in {}",
                    d.display()
                ))
            }
            _ => {}
        }
        if self.classifier.enabled && !self.classifier.model.is_file() {
            missing.push(format!(
                "classifier: model {} is missing (train one with `posepipe train-classifier`, or set classifier.enabled = false to use ground-truth instances)",
                self.classifier.model.display()
            ));
        }
        if self.coarse.enabled && !self.coarse.db.is_file() {
            missing.push(format!(
                "coarse: model database {} is missing (build it with `posepipe build-db`)",
                self.coarse.db.display()
            ));
        }
        missing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_checks() {
        let c: Config = toml::from_str("[source]\ndataset = \"d\"\n").unwrap();
        assert_eq!(c.coarse.workers, 2);
        assert_eq!(c.queues.frames, Queue::new(4, Policy::Block));
        assert!(c.check().is_ok());
        let c: Config = toml::from_str("[coarse]\nenabled = false\n").unwrap();
        assert!(c.check().unwrap_err().contains("refine.enabled"));
        let e = toml::from_str::<Config>(
            "[queues]\nframes = { depth = 2, policy = \"drop-newest\" }\n",
        );
        assert!(e.is_err());
        let c: Config =
            toml::from_str("[queues]\nframes = { depth = 2, policy = \"drop-oldest\" }\n").unwrap();
        assert_eq!(c.queues.frames.policy, Policy::DropOldest);
        assert!(toml::from_str::<Config>("[coarse]\nwokers = 3\n").is_err());
        // A follow by projective association runs no coloured ICP: refused, not ignored.
        let colored = "[refine.icp]\nmethod = \"colored\"\n[track]\nenabled = true\n";
        let c: Config = toml::from_str(colored).unwrap();
        assert!(c.check().is_ok());
        let c: Config =
            toml::from_str(&format!("{colored}follow_association = \"projective\"\n")).unwrap();
        assert!(c.check().unwrap_err().contains("follow_association"));
    }

    #[test]
    fn stage_parameters_are_read_and_seeded() {
        let c: Config = toml::from_str(
            "[coarse]\nmethod = \"fgr\"\nseed = 7\n[coarse.fgr]\niterations = 10\n[refine.icp]\nmethod = \"point-to-point\"\nmax_iterations = 5\n",
        )
        .unwrap();
        match c.coarse_params() {
            Coarse::Fgr(f) => assert_eq!((f.seed, f.iterations, f.max_tuples), (7, 10, 1000)),
            other => panic!("{other:?}"),
        }
        assert_eq!(c.refine.icp.max_iterations, 5);
        assert!(toml::from_str::<Config>("[coarse.ransac]\nseed = 1\n").is_err());
        // Preparation follows the database unless the config says otherwise, and then must agree.
        let db = PrepareParams::default();
        assert_eq!(c.prepare_params(&db).unwrap(), db);
        let c: Config = toml::from_str("[prepare]\nvoxel_m = 0.02\n").unwrap();
        assert!(c
            .prepare_params(&db)
            .unwrap_err()
            .contains("prepare.voxel_m"));
        // The defaults written at the top of this file round-trip.
        let text = toml::to_string(&Config::default()).unwrap();
        assert_eq!(toml::from_str::<Config>(&text).unwrap(), Config::default());
    }
}
