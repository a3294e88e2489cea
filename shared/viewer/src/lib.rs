//! posepipe's runs in [Rerun](https://rerun.io): each frame on a `frame` timeline (and
//! `capture_time`, seconds since the run's first capture), to a `.rrd` file, a running viewer
//! or one this spawns. The same entities whether a frame comes from an evaluation's records
//! ([`Object::of_record`]) or a live run's published results ([`live`]).
//!
//! Entity paths (the camera frame is OpenCV's: x right, y down, z forward; metres):
//!
//! ```text
//! world                             ViewCoordinates RDF (static)
//! world/camera                      Pinhole: the frame's intrinsics and size
//! world/camera/image                EncodedImage: the colour frame (JPEG, quality 90)
//! world/camera/depth                DepthImage (its meter: depth units a metre)
//! world/camera/image/boxes          Boxes2D: each object's box, "instance score outcome [track]"
//! world/camera/image/truth          Boxes2D: the annotated boxes, where the dataset has them
//! world/objects/<i>                 TextDocument: what the stages made of object i and why
//! world/objects/<i>/crop            Points3D: the scene points registered (box or mask), their colours
//! world/objects/<i>/estimate        Transform3D: the estimated camera_from_model
//! world/objects/<i>/estimate/view   Points3D: the chosen stored view, model frame (green: right,
//!                                   red: wrong, orange: no verdict, as in a live view)
//! world/objects/<i>/truth           Transform3D: the annotated camera_from_model
//! world/objects/<i>/truth/view      Points3D: the true instance's view (blue)
//! world/objects/<i>/candidates/<k>  Transform3D + view: stage 2's candidate poses (grey)
//! plots/frame/{classify_ms,capture_to_result_ms,objects,found}           Scalars
//! plots/objects/<i>/{prepare_ms,coarse_ms,icp_ms,icp_fitness,icp_rmse_mm} Scalars
//! plots/viewer/skipped_frames       Scalars: a live view's frames not shown (it keeps up by skipping)
//! ```
//!
//! `<i>` is the object's index in its frame (annotated or proposed); everything under
//! `world/objects` is cleared at each frame, so an object shows only in the frames it is in.

pub mod live;

/// The Rerun names used here, from Rerun's SDK crates (the `rerun` facade re-exports the same).
mod rerun {
    pub use re_sdk::{
        ApplicationId, AsComponents, RecordingStream, RecordingStreamBuilder, RecordingStreamError,
        SpawnOptions,
    };
    pub use re_sdk_types::archetypes::{
        Boxes2D, Clear, DepthImage, EncodedImage, Image, Pinhole, Points3D, Scalars, TextDocument,
        Transform3D, ViewCoordinates,
    };
    pub use re_sdk_types::components::{self, Color, Radius};
    pub use re_sdk_types::datatypes;
}

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use nalgebra::Matrix4;
use posepipe_config::record::{ObjectRecord, Status};
use posepipe_config::DetectorStage;
use posepipe_ipc::msg::{FrameHeader, ObjectState, Tracked};
use posepipe_ipc::published::{ObjectResult, ResultStatus};
use posepipe_modeldb::ModelDb;

/// Where a recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// A `.rrd` file (`rerun FILE` opens it).
    File(PathBuf),
    /// A running viewer's gRPC proxy, `rerun+http://HOST:PORT/proxy`.
    Connect(String),
    /// A viewer spawned from this executable (`rerun` from `.posepipe/venv`), or the one
    /// already listening on Rerun's default port.
    Spawn(PathBuf),
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::File(p) => write!(f, "{}", p.display()),
            Target::Connect(a) => write!(f, "the viewer at {a}"),
            Target::Spawn(p) => write!(f, "a viewer spawned from {}", p.display()),
        }
    }
}

/// Why a recording could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("opening a Rerun recording to {target}: {source}")]
    Stream {
        target: String,
        #[source]
        source: rerun::RecordingStreamError,
    },
    /// Nothing listens at a viewer's address (Rerun's own sink would wait for it forever).
    #[error("no Rerun viewer answers at {address} ({reason}); start one with `rerun`, or record to a file with --rerun FILE.rrd")]
    NoViewer { address: String, reason: String },
    /// An address this build cannot connect to (its form, or a scheme not built in).
    #[error("cannot connect to a Rerun viewer at {address}: {reason}")]
    BadAddress { address: String, reason: String },
}

/// How long [`Viewer::open`] waits for a viewer's address to answer.
const CONNECT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

/// Whether `address` is a `rerun+http://HOST:PORT/proxy` address and something listens there.
fn reachable(address: &str) -> Result<(), OpenError> {
    use std::net::ToSocketAddrs;
    let no = |reason: String| OpenError::NoViewer {
        address: address.into(),
        reason,
    };
    let bad = |reason: &str| OpenError::BadAddress {
        address: address.into(),
        reason: reason.into(),
    };
    // Rerun's SDK is built without a TLS crypto provider (see the workspace's Cargo.toml): a
    // secure address would fail inside its gRPC client, so it is refused here, by name.
    // (`rerun://` is Rerun's spelling of `rerun+https://`.)
    if ["rerun://", "rerun+https://", "https://"]
        .iter()
        .any(|secure| address.starts_with(secure))
    {
        return Err(bad(
            "secure (https) viewer connections are not built in; use rerun+http:// \
             (a viewer on this host, or one reached through an SSH tunnel)",
        ));
    }
    let rest = address
        .strip_prefix("rerun+http://")
        .ok_or_else(|| bad("not an address of the form rerun+http://HOST:PORT/proxy"))?;
    let host_port = rest.split('/').next().unwrap_or(rest);
    let addrs: Vec<_> = host_port
        .to_socket_addrs()
        .map_err(|e| no(format!("{host_port}: {e}")))?
        .collect();
    let mut last = format!("{host_port}: no address");
    for a in addrs {
        match std::net::TcpStream::connect_timeout(&a, CONNECT_TIMEOUT) {
            Ok(_) => return Ok(()),
            Err(e) => last = format!("{a}: {e}"),
        }
    }
    Err(no(last))
}

/// Why a frame could not be logged or the recording finished.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("logging {entity}: {source}")]
    Log {
        entity: String,
        #[source]
        source: rerun::RecordingStreamError,
    },
    #[error("finishing the recording to {target}: {reason}")]
    Flush { target: String, reason: String },
}

/// Points kept of a stored view (every n-th): enough to see a pose, small enough for a file
/// of hundreds of objects.
const VIEW_POINTS: usize = 1500;

/// The database's objects as the viewer draws them: names and each view's points (model frame).
#[derive(Debug, Default)]
pub struct Models {
    objects: HashMap<u32, Model>,
}

/// An instance's name and its views' points (model frame).
#[derive(Debug)]
struct Model {
    name: String,
    views: Vec<Vec<[f32; 3]>>,
}

/// Scene points (camera frame) with their colours.
type ColouredPoints = Vec<([f32; 3], [u8; 3])>;

impl Models {
    pub fn of(db: &ModelDb) -> Models {
        let objects = db
            .objects
            .iter()
            .map(|o| {
                let views = o
                    .views
                    .iter()
                    .map(|v| {
                        let p = &v.fine.points;
                        p.iter()
                            .step_by(p.len().div_ceil(VIEW_POINTS).max(1))
                            .copied()
                            .collect()
                    })
                    .collect();
                let name = o.name.clone();
                (o.id, Model { name, views })
            })
            .collect();
        Models { objects }
    }

    /// The instance's name, or its id where the database does not have it.
    pub fn name(&self, id: u32) -> String {
        match self.objects.get(&id) {
            Some(m) if !m.name.is_empty() => m.name.clone(),
            _ if id == 0 => "none".into(),
            _ => format!("obj {id}"),
        }
    }

    fn view(&self, id: u32, view: u32) -> Option<&[[f32; 3]]> {
        let views = &self.objects.get(&id)?.views;
        views
            .get(view as usize)
            .or(views.first())
            .map(Vec::as_slice)
    }
}

/// What the dataset says of an object.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub instance: u32,
    /// `[x, y, w, h]` pixels of its visible part.
    pub bbox: [i32; 4],
    pub camera_from_model: Option<Matrix4<f64>>,
    /// The evaluation's verdict on the estimate (ADD(-S) under its threshold, right instance).
    pub correct: Option<bool>,
}

/// One object of a frame as the viewer shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub index: u32,
    /// Instance (0: none), stage 1's probability of it.
    pub instance: u32,
    pub score: f32,
    /// Stage 1's own answer where verification kept another instance.
    pub stage1: Option<u32>,
    pub state: Option<ObjectState>,
    /// found / not_found / failed / lost for a registered object.
    pub status: Option<&'static str>,
    pub reason: String,
    /// `[x, y, w, h]` pixels of the box the stages used.
    pub bbox: [i32; 4],
    pub view: Option<u32>,
    pub camera_from_model: Option<Matrix4<f64>>,
    pub candidates: Vec<Matrix4<f64>>,
    pub inliers: u32,
    pub correspondences: u32,
    pub coarse_fitness: Option<f32>,
    pub coarse_rmse_m: Option<f32>,
    /// The chosen view's colour agreement at its coarse pose, where colour weighed the choice.
    pub color_agreement: Option<f32>,
    /// ICP's fitness and inlier RMSE (metres) where it refined the pose.
    pub icp: Option<(f32, f32)>,
    /// Stage 2's preparation and registration, stage 3 (ms; 0 where it did not run).
    pub prepare_ms: f64,
    pub coarse_ms: f64,
    pub icp_ms: f64,
    pub track: Option<(u64, Option<Tracked>)>,
    pub truth: Option<Truth>,
}

fn pose(row_major: &[f64]) -> Option<Matrix4<f64>> {
    (row_major.len() == 16 && row_major.iter().all(|v| v.is_finite()) && row_major[15] == 1.0)
        .then(|| Matrix4::from_row_slice(row_major))
}

impl Object {
    /// A record of `results.jsonl` (an evaluation's, or a sink's).
    pub fn of_record(r: &ObjectRecord) -> Object {
        let res = r.result.as_ref();
        let found = res.is_some_and(|f| f.status == Status::Found);
        Object {
            index: r.obj_index,
            instance: r.obj_id,
            score: r.score,
            stage1: r.stage1.map(|(id, _)| id),
            state: Some(r.state),
            status: res.map(|f| f.status.name()),
            reason: res.map_or(String::new(), |f| f.reason.clone()),
            bbox: r.bbox,
            view: res.filter(|_| found).map(|f| f.view),
            camera_from_model: res
                .filter(|_| found)
                .and_then(|f| pose(&f.camera_from_model)),
            candidates: res.map_or(Vec::new(), |f| {
                f.coarse_candidates.iter().filter_map(|c| pose(c)).collect()
            }),
            inliers: res.map_or(0, |f| f.inliers),
            correspondences: res.map_or(0, |f| f.correspondences),
            coarse_fitness: res
                .filter(|f| f.coarse_fitness > 0.0)
                .map(|f| f.coarse_fitness),
            coarse_rmse_m: res
                .filter(|f| f.coarse_fitness > 0.0)
                .map(|f| f.coarse_inlier_rmse_m),
            color_agreement: res.and_then(|f| f.color_agreement),
            icp: res
                .filter(|f| f.refined)
                .map(|f| (f.icp_fitness, f.icp_rmse_m)),
            prepare_ms: res.map_or(0.0, |f| f.prepare_ms),
            coarse_ms: res.map_or(0.0, |f| f.coarse_ms),
            icp_ms: res.map_or(0.0, |f| f.icp_ms),
            track: res.and_then(|f| f.track_id.map(|id| (id, f.tracking))),
            truth: (r.gt_obj_id != 0).then(|| Truth {
                instance: r.gt_obj_id,
                bbox: r.gt_bbox,
                camera_from_model: pose(&r.gt_camera_from_model),
                correct: None,
            }),
        }
    }

    /// An object of a live run's published frame (`posepipe_ipc::published`).
    pub fn of_published(o: &ObjectResult) -> Object {
        let status = [
            (ResultStatus::Found, "found"),
            (ResultStatus::NotFound, "not_found"),
            (ResultStatus::Failed, "failed"),
            (ResultStatus::Lost, "lost"),
        ]
        .into_iter()
        .find(|(s, _)| *s as u32 == o.status)
        .map(|(_, n)| n);
        let found = o.status == ResultStatus::Found as u32;
        let ms = |ns: u64| ns as f64 / 1e6;
        Object {
            index: o.obj_index,
            instance: o.obj_id,
            score: o.score,
            stage1: None,
            state: ObjectState::from_u32(o.state),
            status,
            reason: String::new(),
            bbox: o.bbox,
            view: found.then_some(o.view),
            camera_from_model: found.then(|| pose(&o.camera_from_model)).flatten(),
            candidates: Vec::new(),
            inliers: o.inliers,
            correspondences: 0,
            coarse_fitness: None,
            coarse_rmse_m: None,
            color_agreement: None,
            icp: (o.refined == 1).then_some((o.fitness, o.rmse_m)),
            prepare_ms: ms(o.prepare_ns),
            coarse_ms: ms(o.coarse_ns),
            icp_ms: ms(o.icp_ns),
            track: None,
            truth: None,
        }
    }

    /// The annotation a frame message carries for it (`gt`: its annotated visible object).
    pub fn set_truth(&mut self, gt: &posepipe_ipc::msg::GtObject) {
        if gt.obj_id != 0 {
            self.truth = Some(Truth {
                instance: gt.obj_id,
                bbox: gt.bbox,
                camera_from_model: pose(&gt.camera_from_model),
                correct: None,
            });
        }
    }

    /// found / not_found / ... for a registered object, else the plan's state.
    fn outcome(&self) -> &'static str {
        self.status
            .or(self.state.map(ObjectState::name))
            .unwrap_or("unknown_state")
    }

    fn estimate_color(&self) -> [u8; 3] {
        match self.truth.as_ref().and_then(|t| t.correct) {
            Some(true) => GREEN,
            Some(false) => RED,
            None => ORANGE,
        }
    }

    /// What the stages made of it and why, as a short markdown document.
    pub fn why(&self, models: &Models) -> String {
        let mut s = format!(
            "**{}** (stage 1: {:.2}) — {}\n",
            models.name(self.instance),
            self.score,
            self.outcome()
        );
        if let Some(id) = self.stage1 {
            s += &format!(
                "- stage 1 said {}; registration explained the box better as this\n",
                models.name(id)
            );
        }
        if let Some(v) = self.view {
            s += &format!(
                "- view {v} chosen: {} inliers of {} feature correspondences",
                self.inliers, self.correspondences
            );
            s += &match self.color_agreement {
                Some(a) => format!(
                    ", colour agreement {a:.2} (the most inliers x colour agreement of the views)"
                ),
                None => " (the most inliers of the views)".into(),
            };
            if let (Some(f), Some(r)) = (self.coarse_fitness, self.coarse_rmse_m) {
                s += &format!("; coarse fitness {f:.3}, inlier RMSE {:.2} mm", r * 1e3);
            }
            s += "\n";
        }
        if !self.candidates.is_empty() {
            s += &format!("- {} coarse candidates\n", self.candidates.len());
        }
        if let Some((f, r)) = self.icp {
            s += &format!("- ICP: fitness {f:.3}, inlier RMSE {:.2} mm\n", r * 1e3);
        }
        if let Some((id, how)) = self.track {
            s += &format!(
                "- track {id}{}\n",
                how.map_or(String::new(), |h| format!(" ({})", h.name()))
            );
        }
        if let Some(t) = &self.truth {
            s += &format!("- truth: {}", models.name(t.instance));
            match t.correct {
                Some(true) => s += ", pose right (ADD(-S))",
                Some(false) => s += ", pose or instance wrong (ADD(-S))",
                None => {}
            }
            s += "\n";
        }
        if !self.reason.is_empty() {
            s += &format!("- {}\n", self.reason);
        }
        s
    }
}

/// The colour image's JPEG quality.
const JPEG_QUALITY: u8 = 90;

const GREEN: [u8; 3] = [40, 200, 60];
const RED: [u8; 3] = [230, 50, 40];
const ORANGE: [u8; 3] = [250, 170, 30];
const BLUE: [u8; 3] = [40, 120, 255];
const GREY: [u8; 3] = [150, 150, 150];

/// One frame to show.
#[derive(Debug, Clone, Default)]
pub struct Frame<'a> {
    /// Its place on the `frame` timeline (the run's `seq`).
    pub index: i64,
    /// Capture time, monotonic ns (`capture_time` counts from the first frame's).
    pub capture_ns: Option<u64>,
    /// The frame as the pipeline carries it: header and RGB8 + depth u16 LE payload.
    pub image: Option<(&'a FrameHeader, &'a [u8])>,
    pub objects: Vec<Object>,
    pub classify_ms: Option<f64>,
    pub capture_to_result_ms: Option<f64>,
}

/// A Rerun recording of a run.
pub struct Viewer {
    rec: rerun::RecordingStream,
    target: String,
    first_capture_ns: Option<u64>,
    /// Every entity path starts with it (`""` or `"<name>/"`): several runs in one recording.
    prefix: String,
    to_file: bool,
}

fn rgb(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

fn transform(m: &Matrix4<f64>) -> rerun::Transform3D {
    // Mat3x3 takes columns.
    let col = |j: usize| [m[(0, j)] as f32, m[(1, j)] as f32, m[(2, j)] as f32];
    rerun::Transform3D::from_translation_mat3x3(
        [m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32],
        rerun::datatypes::Mat3x3::from([col(0), col(1), col(2)]),
    )
}

fn points(p: &[[f32; 3]], color: [u8; 3], radius_m: f32) -> rerun::Points3D {
    rerun::Points3D::new(p.iter().copied())
        .with_colors([rgb(color)])
        .with_radii([rerun::Radius::new_scene_units(radius_m)])
}

impl Viewer {
    /// Opens a recording named `name` (the application id the viewer groups it under).
    pub fn open(name: &str, target: &Target) -> Result<Viewer, OpenError> {
        let builder =
            rerun::RecordingStreamBuilder::new(rerun::ApplicationId::new_or_unknown(name));
        if let Target::Connect(a) = target {
            reachable(a)?;
        }
        let rec = match target {
            Target::File(p) => builder.save(p),
            Target::Connect(a) => builder.connect_grpc_opts(a.clone()),
            Target::Spawn(exe) => builder.spawn_opts(&rerun::SpawnOptions {
                executable_path: Some(exe.display().to_string()),
                ..Default::default()
            }),
        }
        .map_err(|source| OpenError::Stream {
            target: target.to_string(),
            source,
        })?;
        let v = Viewer {
            rec,
            target: target.to_string(),
            first_capture_ns: None,
            prefix: String::new(),
            to_file: matches!(target, Target::File(_)),
        };
        v.rec
            .log_static("world", &rerun::ViewCoordinates::RDF())
            .map_err(|source| OpenError::Stream {
                target: target.to_string(),
                source,
            })?;
        Ok(v)
    }

    /// What follows goes under `name/` (one run of several in a recording, each with its
    /// own `world` and `plots`, on the same timelines); `""` for the root.
    pub fn set_prefix(&mut self, name: &str) -> Result<(), LogError> {
        self.prefix = if name.is_empty() {
            String::new()
        } else {
            format!("{}/", name.trim_matches('/'))
        };
        self.first_capture_ns = None;
        self.log_static("world", &rerun::ViewCoordinates::RDF())
    }

    fn log(&self, entity: &str, a: &impl rerun::AsComponents) -> Result<(), LogError> {
        let entity = format!("{}{entity}", self.prefix);
        self.rec
            .log(entity.as_str(), a)
            .map_err(|source| LogError::Log { entity, source })
    }

    fn log_static(&self, entity: &str, a: &impl rerun::AsComponents) -> Result<(), LogError> {
        let entity = format!("{}{entity}", self.prefix);
        self.rec
            .log_static(entity.as_str(), a)
            .map_err(|source| LogError::Log { entity, source })
    }

    fn scalar(&self, entity: &str, v: f64) -> Result<(), LogError> {
        if v.is_finite() {
            self.log(entity, &rerun::Scalars::single(v))?;
        }
        Ok(())
    }

    /// A count on the `plots/viewer` entities at the current frame.
    pub fn count(&self, name: &str, n: u64) -> Result<(), LogError> {
        self.scalar(&format!("plots/viewer/{name}"), n as f64)
    }

    /// Logs one frame. With `detector` and an image, each object's crop is made as the stages
    /// made it (its mask from the same depth proposals, or its box).
    pub fn frame(
        &mut self,
        f: &Frame,
        models: &Models,
        detector: Option<&DetectorStage>,
    ) -> Result<(), LogError> {
        self.rec.set_time_sequence("frame", f.index);
        if let Some(ns) = f.capture_ns.filter(|&ns| ns > 0) {
            let first = *self.first_capture_ns.get_or_insert(ns);
            self.rec
                .set_duration_secs("capture_time", ns.saturating_sub(first) as f64 / 1e9);
        }
        self.log("world/objects", &rerun::Clear::recursive())?;
        let crops = match (f.image, detector) {
            (Some((h, payload)), Some(d)) => crops(h, payload, d),
            _ => BTreeMap::new(),
        };
        if let Some((h, payload)) = f.image {
            self.image(h, payload)?;
        }
        self.boxes(f, models)?;
        for o in &f.objects {
            self.object(o, models, crops.get(&o.bbox))?;
        }
        if let Some(ms) = f.classify_ms {
            self.scalar("plots/frame/classify_ms", ms)?;
        }
        if let Some(ms) = f.capture_to_result_ms {
            self.scalar("plots/frame/capture_to_result_ms", ms)?;
        }
        self.scalar("plots/frame/objects", f.objects.len() as f64)?;
        let found = f.objects.iter().filter(|o| o.status == Some("found"));
        self.scalar("plots/frame/found", found.count() as f64)
    }

    fn image(&self, h: &FrameHeader, payload: &[u8]) -> Result<(), LogError> {
        let (w, hh) = (h.width, h.height);
        let n = w as usize * hh as usize;
        if payload.len() < n * 5 || n == 0 {
            return Ok(());
        }
        let [fx, fy, cx, cy] = h.intrinsics;
        self.log(
            "world/camera",
            &rerun::Pinhole::from_focal_length_and_resolution([fx, fy], [w as f32, hh as f32])
                .with_principal_point([cx, cy]),
        )?;
        // JPEG: a tenth of the raw frame's size in a file or on the wire.
        let mut jpeg = Vec::new();
        let encoded = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, JPEG_QUALITY)
            .encode(&payload[..n * 3], w, hh, image::ExtendedColorType::Rgb8);
        match encoded {
            Ok(()) => self.log(
                "world/camera/image",
                &rerun::EncodedImage::from_file_contents(jpeg)
                    .with_media_type(rerun::components::MediaType::JPEG),
            )?,
            Err(e) => {
                tracing::warn!("frame image as JPEG: {e}; logged raw");
                self.log(
                    "world/camera/image",
                    &rerun::Image::from_rgb24(payload[..n * 3].to_vec(), [w, hh]),
                )?
            }
        }
        if h.depth_scale_m > 0.0 {
            self.log(
                "world/camera/depth",
                &rerun::DepthImage::from_gray16(payload[n * 3..n * 5].to_vec(), [w, hh])
                    .with_meter(1.0 / h.depth_scale_m),
            )?;
        }
        Ok(())
    }

    fn boxes(&self, f: &Frame, models: &Models) -> Result<(), LogError> {
        let shown: Vec<&Object> = f.objects.iter().filter(|o| o.bbox[2] > 0).collect();
        let mins = shown.iter().map(|o| [o.bbox[0] as f32, o.bbox[1] as f32]);
        let sizes = shown.iter().map(|o| [o.bbox[2] as f32, o.bbox[3] as f32]);
        let labels = shown.iter().map(|o| {
            let mut l = format!("{} {:.2} {}", models.name(o.instance), o.score, o.outcome());
            if let Some((id, _)) = o.track {
                l += &format!(" track {id}");
            }
            l
        });
        let colors = shown.iter().map(|o| {
            rgb(match o.status {
                Some("found") => o.estimate_color(),
                Some(_) => RED,
                None => GREY,
            })
        });
        self.log(
            "world/camera/image/boxes",
            &rerun::Boxes2D::from_mins_and_sizes(mins, sizes)
                .with_labels(labels)
                .with_colors(colors),
        )?;
        let truths: Vec<&Truth> = f
            .objects
            .iter()
            .filter_map(|o| o.truth.as_ref())
            .filter(|t| t.bbox[2] > 0)
            .collect();
        if truths.is_empty() {
            return Ok(());
        }
        self.log(
            "world/camera/image/truth",
            &rerun::Boxes2D::from_mins_and_sizes(
                truths.iter().map(|t| [t.bbox[0] as f32, t.bbox[1] as f32]),
                truths.iter().map(|t| [t.bbox[2] as f32, t.bbox[3] as f32]),
            )
            .with_labels(
                truths
                    .iter()
                    .map(|t| format!("truth {}", models.name(t.instance))),
            )
            .with_colors([rgb(BLUE)]),
        )
    }

    fn object(
        &self,
        o: &Object,
        models: &Models,
        crop: Option<&ColouredPoints>,
    ) -> Result<(), LogError> {
        let at = format!("world/objects/{}", o.index);
        self.log(&at, &rerun::TextDocument::from_markdown(o.why(models)))?;
        if let Some(c) = crop {
            self.log(
                &format!("{at}/crop"),
                &rerun::Points3D::new(c.iter().map(|(p, _)| *p))
                    .with_colors(c.iter().map(|(_, c)| rgb(*c)))
                    .with_radii([rerun::Radius::new_scene_units(0.0015)]),
            )?;
        }
        let view = o.view.and_then(|v| models.view(o.instance, v));
        if let (Some(m), Some(view)) = (&o.camera_from_model, view) {
            self.log(&format!("{at}/estimate"), &transform(m))?;
            self.log(
                &format!("{at}/estimate/view"),
                &points(view, o.estimate_color(), 0.002),
            )?;
        }
        if let Some(t) = &o.truth {
            // The chosen view where the instance is right, else the true instance's first.
            let v = if t.instance == o.instance {
                o.view
            } else {
                None
            };
            let view = models.view(t.instance, v.unwrap_or(0));
            if let (Some(m), Some(view)) = (&t.camera_from_model, view) {
                self.log(&format!("{at}/truth"), &transform(m))?;
                self.log(&format!("{at}/truth/view"), &points(view, BLUE, 0.002))?;
            }
        }
        if let Some(view) = view {
            // A sparser copy of the view for each candidate.
            let sparse: Vec<[f32; 3]> = view.iter().step_by(4).copied().collect();
            for (k, m) in o.candidates.iter().enumerate() {
                self.log(&format!("{at}/candidates/{k}"), &transform(m))?;
                self.log(
                    &format!("{at}/candidates/{k}/view"),
                    &points(&sparse, GREY, 0.0015),
                )?;
            }
        }
        let plot = format!("plots/objects/{}", o.index);
        for (name, ms) in [
            ("prepare_ms", o.prepare_ms),
            ("coarse_ms", o.coarse_ms),
            ("icp_ms", o.icp_ms),
        ] {
            if ms > 0.0 {
                self.scalar(&format!("{plot}/{name}"), ms)?;
            }
        }
        if let Some((f, r)) = o.icp {
            self.scalar(&format!("{plot}/icp_fitness"), f as f64)?;
            self.scalar(&format!("{plot}/icp_rmse_mm"), r as f64 * 1e3)?;
        }
        Ok(())
    }

    /// Writes out what is buffered (a file's last frames, a viewer's stream). A viewer gets
    /// [`VIEWER_FLUSH`] to take it: one that is not there is an error, not a hang.
    pub fn finish(self) -> Result<(), LogError> {
        let flushed = if self.to_file {
            self.rec.flush_blocking()
        } else {
            self.rec.flush_with_timeout(VIEWER_FLUSH)
        };
        flushed.map_err(|e| LogError::Flush {
            target: self.target.clone(),
            reason: format!("{e} (is the viewer running there?)"),
        })
    }
}

/// How long [`Viewer::finish`] waits for a viewer to take what is left.
pub const VIEWER_FLUSH: std::time::Duration = std::time::Duration::from_secs(10);

/// Each object's crop of a frame as the stages made it, by its box: the scene points (camera
/// frame) with their colours.
fn crops(
    h: &FrameHeader,
    payload: &[u8],
    detector: &DetectorStage,
) -> BTreeMap<[i32; 4], ColouredPoints> {
    use posepipe_stages::crop::{box_cloud, pixels_cloud, unpack_rgb, JOB_STRIDE};
    let n = h.width as usize * h.height as usize;
    if payload.len() < n * 5 {
        return BTreeMap::new();
    }
    let (rgb, depth) = payload.split_at(n * 3);
    let objects = posepipe_stages::objects::frame_objects(h, depth, detector);
    objects
        .objects
        .iter()
        .map(|o| {
            let flat = match &o.pixels {
                Some(px) => pixels_cloud(h, rgb, depth, px),
                None => box_cloud(h, rgb, depth, o.bbox),
            };
            let pts = flat
                .chunks_exact(JOB_STRIDE)
                .map(|p| ([p[0], p[1], p[2]], unpack_rgb(p[3])))
                .collect();
            (o.bbox, pts)
        })
        .collect()
}

#[cfg(test)]
mod tests;
