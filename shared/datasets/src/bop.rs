//! BOP format (Hodan et al., the 6D pose benchmark): `camera.json`; per scene
//! `scene_camera.json`, `scene_gt.json`, `scene_gt_info.json`, `rgb/`, `depth/`, `mask_visib/`;
//! `models/obj_XXXXXX.ply` with `models_info.json`.
//!
//! Units are converted here, at the boundary: translations and model vertices from millimetres
//! to metres, depth images to metres through `depth_scale` (depth x depth_scale = mm). File names
//! use 6-digit ids; JSON keys are unpadded. A box `[-1, -1, -1, -1]` means "not visible" and
//! becomes `None`; boxes of objects cut by the border may have negative coordinates.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use posepipe_cloud::ply::{self, Mesh, PlyError};
use posepipe_cloud::rgbd::Intrinsics;
use serde_json::Value;
use thiserror::Error;

/// Why BOP data could not be read.
#[derive(Debug, Error)]
pub enum BopError {
    /// A file or folder could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A JSON file does not parse.
    #[error("{path}: invalid JSON: {reason}")]
    Json { path: PathBuf, reason: String },
    /// An entry of a JSON file is missing or malformed (`key` names it, e.g. `12/3/cam_R_m2c`).
    #[error("{path}: entry {key}: {reason}")]
    Entry {
        path: PathBuf,
        key: String,
        reason: String,
    },
    /// A model mesh could not be read.
    #[error(transparent)]
    Model(#[from] PlyError),
}

/// Dataset-wide camera (`camera.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
}

/// One object's entry of `models_info.json`, in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub diameter_m: f64,
    pub min_m: [f64; 3],
    pub size_m: [f64; 3],
    /// Discrete symmetries as `model_from_model` transforms (translation in metres).
    pub symmetries_discrete: Vec<Matrix4<f64>>,
    /// Continuous symmetries: (axis, offset in metres).
    pub symmetries_continuous: Vec<([f64; 3], [f64; 3])>,
}

/// One annotated object instance in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    pub obj_id: u32,
    /// Pose of the model in the camera frame, translation in metres.
    pub camera_from_model: Matrix4<f64>,
    /// `[x, y, w, h]` of the whole projected object, `None` when not visible.
    pub bbox_obj: Option<[i32; 4]>,
    /// `[x, y, w, h]` of the visible part, `None` when not visible.
    pub bbox_visib: Option<[i32; 4]>,
    pub visib_fract: f64,
}

/// One image of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub intrinsics: Intrinsics,
    pub depth_scale_m: f32,
    pub objects: Vec<GtObject>,
}

/// A scene folder with its annotations.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub id: u32,
    pub dir: PathBuf,
    /// By image id.
    pub frames: BTreeMap<u32, Frame>,
    /// The images' width and height from the dataset's `camera.json`, when it has one: no
    /// larger image is decoded.
    pub image_size: Option<(u32, u32)>,
}

impl Scene {
    /// `rgb/XXXXXX.png`, or `.jpg` when only that exists.
    pub fn rgb_path(&self, im_id: u32) -> PathBuf {
        let png = self.dir.join(format!("rgb/{im_id:06}.png"));
        let jpg = self.dir.join(format!("rgb/{im_id:06}.jpg"));
        if !png.exists() && jpg.exists() {
            jpg
        } else {
            png
        }
    }

    pub fn depth_path(&self, im_id: u32) -> PathBuf {
        self.dir.join(format!("depth/{im_id:06}.png"))
    }

    /// Visible mask of annotation `gt_index` of image `im_id`.
    pub fn mask_visib_path(&self, im_id: u32, gt_index: usize) -> PathBuf {
        self.dir
            .join(format!("mask_visib/{im_id:06}_{gt_index:06}.png"))
    }
}

fn read_json(path: &Path) -> Result<Value, BopError> {
    let text = std::fs::read(path).map_err(|source| BopError::Io {
        path: path.to_owned(),
        source,
    })?;
    serde_json::from_slice(&text).map_err(|e| BopError::Json {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// Field access with errors naming file and entry.
struct Ctx<'a> {
    path: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, key: &str, reason: impl Into<String>) -> BopError {
        BopError::Entry {
            path: self.path.to_owned(),
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    fn obj<'v>(
        &self,
        v: &'v Value,
        key: &str,
    ) -> Result<&'v serde_json::Map<String, Value>, BopError> {
        v.as_object().ok_or_else(|| self.err(key, "not an object"))
    }

    fn nums<const N: usize>(
        &self,
        v: &Value,
        key: &str,
        field: &str,
    ) -> Result<[f64; N], BopError> {
        let k = format!("{key}/{field}");
        let arr = v
            .get(field)
            .and_then(Value::as_array)
            .ok_or_else(|| self.err(&k, "missing or not an array"))?;
        if arr.len() != N {
            return Err(self.err(&k, format!("has {} numbers, expected {N}", arr.len())));
        }
        let mut out = [0.0; N];
        for (o, x) in out.iter_mut().zip(arr) {
            *o = x
                .as_f64()
                .filter(|f| f.is_finite())
                .ok_or_else(|| self.err(&k, "holds a non-number"))?;
        }
        Ok(out)
    }

    fn num(&self, v: &Value, key: &str, field: &str) -> Result<f64, BopError> {
        v.get(field)
            .and_then(Value::as_f64)
            .filter(|f| f.is_finite())
            .ok_or_else(|| self.err(&format!("{key}/{field}"), "missing or not a number"))
    }

    /// A number that must be above 0 (focal lengths, depth scales).
    fn positive(&self, v: &Value, key: &str, field: &str) -> Result<f64, BopError> {
        let x = self.num(v, key, field)?;
        if x <= 0.0 {
            return Err(self.err(&format!("{key}/{field}"), format!("{x} is not above 0")));
        }
        Ok(x)
    }

    /// A camera matrix `[fx, s, cx, 0, fy, cy, 0, 0, 1]` with positive focal lengths.
    fn cam_k(&self, v: &Value, key: &str) -> Result<Intrinsics, BopError> {
        let k = self.nums::<9>(v, key, "cam_K")?;
        if k[0] <= 0.0 || k[4] <= 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(self.err(
                &format!("{key}/cam_K"),
                format!(
                    "{k:?} is no camera matrix [fx, s, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0"
                ),
            ));
        }
        Ok(intrinsics(k))
    }

    fn id(&self, key: &str) -> Result<u32, BopError> {
        key.parse()
            .map_err(|_| self.err(key, "key is not an unpadded id"))
    }

    fn bbox(&self, v: &Value, key: &str, field: &str) -> Result<Option<[i32; 4]>, BopError> {
        let b = self.nums::<4>(v, key, field)?;
        if b.iter().any(|x| x.fract() != 0.0) {
            return Err(self.err(&format!("{key}/{field}"), "not integer pixels"));
        }
        let b = b.map(|x| x as i32);
        if b == [-1; 4] {
            return Ok(None);
        }
        if b[2] < 0 || b[3] < 0 {
            return Err(self.err(&format!("{key}/{field}"), format!("negative size {b:?}")));
        }
        Ok(Some(b))
    }
}

fn intrinsics(k: [f64; 9]) -> Intrinsics {
    Intrinsics {
        fx: k[0] as f32,
        fy: k[4] as f32,
        cx: k[2] as f32,
        cy: k[5] as f32,
    }
}

/// Row-major R (3x3) and t in millimetres to a pose in metres.
fn pose(r: [f64; 9], t_mm: [f64; 3]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = r[i * 3 + j];
        }
        m[(i, 3)] = t_mm[i] / 1000.0;
    }
    m
}

/// The largest image side `camera.json` may declare.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// A BOP dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    /// From `camera.json`, when present.
    pub camera: Option<Camera>,
}

impl Dataset {
    /// Opens `root`; reads `camera.json` if it exists.
    pub fn open(root: impl AsRef<Path>) -> Result<Dataset, BopError> {
        let root = root.as_ref().to_owned();
        if !root.is_dir() {
            return Err(BopError::Io {
                path: root,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"),
            });
        }
        let cam_path = root.join("camera.json");
        let camera = if cam_path.exists() {
            let v = read_json(&cam_path)?;
            let c = Ctx { path: &cam_path };
            let n = |f: &str| c.num(&v, "camera", f);
            let size = |f: &str| {
                let x = n(f)?;
                if x.fract() != 0.0 || !(1.0..=MAX_IMAGE_SIDE as f64).contains(&x) {
                    return Err(c.err(
                        &format!("camera/{f}"),
                        format!("{x} is not a whole number of pixels in [1, {MAX_IMAGE_SIDE}]"),
                    ));
                }
                Ok(x as u32)
            };
            let positive = |f: &str| c.positive(&v, "camera", f);
            Some(Camera {
                width: size("width")?,
                height: size("height")?,
                intrinsics: Intrinsics {
                    fx: positive("fx")? as f32,
                    fy: positive("fy")? as f32,
                    cx: n("cx")? as f32,
                    cy: n("cy")? as f32,
                },
                depth_scale_m: (positive("depth_scale")? / 1000.0) as f32,
            })
        } else {
            None
        };
        Ok(Dataset { root, camera })
    }

    /// Scene ids of a split (its 6-digit folders), ascending.
    pub fn scene_ids(&self, split: &str) -> Result<Vec<u32>, BopError> {
        let dir = self.root.join(split);
        let entries = std::fs::read_dir(&dir).map_err(|source| BopError::Io {
            path: dir.clone(),
            source,
        })?;
        let mut ids: Vec<u32> = entries
            .filter_map(Result::ok)
            .filter(|e| e.path().is_dir())
            .filter_map(|e| {
                e.file_name()
                    .to_str()
                    .filter(|n| n.len() == 6)
                    .and_then(|n| n.parse().ok())
            })
            .collect();
        ids.sort_unstable();
        Ok(ids)
    }

    /// Reads a scene's `scene_camera.json`, `scene_gt.json` and (if present) `scene_gt_info.json`.
    pub fn scene(&self, split: &str, scene_id: u32) -> Result<Scene, BopError> {
        let dir = self.root.join(split).join(format!("{scene_id:06}"));
        let cam_path = dir.join("scene_camera.json");
        let cams = read_json(&cam_path)?;
        let cc = Ctx { path: &cam_path };
        let mut frames = BTreeMap::new();
        for (key, v) in cc.obj(&cams, "root")? {
            let im = cc.id(key)?;
            let intrinsics = cc.cam_k(v, key)?;
            let depth_scale = match v.get("depth_scale") {
                Some(_) => cc.positive(v, key, "depth_scale")?,
                None => 1.0,
            };
            frames.insert(
                im,
                Frame {
                    intrinsics,
                    depth_scale_m: (depth_scale / 1000.0) as f32,
                    objects: Vec::new(),
                },
            );
        }
        let gt_path = dir.join("scene_gt.json");
        let gt = read_json(&gt_path)?;
        let gc = Ctx { path: &gt_path };
        for (key, list) in gc.obj(&gt, "root")? {
            let im = gc.id(key)?;
            let frame = frames
                .get_mut(&im)
                .ok_or_else(|| gc.err(key, "image id has no entry in scene_camera.json"))?;
            let list = list.as_array().ok_or_else(|| gc.err(key, "not a list"))?;
            for (i, o) in list.iter().enumerate() {
                let k = format!("{key}/{i}");
                // BOP ids start at 1; one past u32 would otherwise wrap onto another object.
                let obj_id = o
                    .get("obj_id")
                    .and_then(Value::as_u64)
                    .and_then(|id| u32::try_from(id).ok())
                    .filter(|&id| id >= 1)
                    .ok_or_else(|| {
                        gc.err(
                            &k,
                            format!(
                                "obj_id {} is not an id in [1, 2^32)",
                                o.get("obj_id").map_or("missing".into(), |v| v.to_string())
                            ),
                        )
                    })?;
                let r = gc.nums::<9>(o, &k, "cam_R_m2c")?;
                let t = gc.nums::<3>(o, &k, "cam_t_m2c")?;
                frame.objects.push(GtObject {
                    obj_id,
                    camera_from_model: pose(r, t),
                    bbox_obj: None,
                    bbox_visib: None,
                    visib_fract: 1.0,
                });
            }
        }
        let info_path = dir.join("scene_gt_info.json");
        if info_path.exists() {
            let info = read_json(&info_path)?;
            let ic = Ctx { path: &info_path };
            for (key, list) in ic.obj(&info, "root")? {
                let im = ic.id(key)?;
                let frame = frames
                    .get_mut(&im)
                    .ok_or_else(|| ic.err(key, "image id has no entry in scene_camera.json"))?;
                let list = list.as_array().ok_or_else(|| ic.err(key, "not a list"))?;
                if list.len() != frame.objects.len() {
                    return Err(ic.err(
                        key,
                        format!(
                            "{} entries but scene_gt.json has {}",
                            list.len(),
                            frame.objects.len()
                        ),
                    ));
                }
                for (i, (o, g)) in list.iter().zip(frame.objects.iter_mut()).enumerate() {
                    let k = format!("{key}/{i}");
                    g.bbox_obj = ic.bbox(o, &k, "bbox_obj")?;
                    g.bbox_visib = ic.bbox(o, &k, "bbox_visib")?;
                    // The visible part lies in the image (bbox_obj may extend past it).
                    if let (Some([x, y, w, h]), Some(cam)) = (g.bbox_visib, &self.camera) {
                        let past = |a: i32, b: i32, edge: u32| a as i64 + b as i64 > edge as i64;
                        if x < 0 || y < 0 || past(x, w, cam.width) || past(y, h, cam.height) {
                            return Err(ic.err(
                                &format!("{k}/bbox_visib"),
                                format!(
                                    "{:?} is outside the {}x{} image",
                                    [x, y, w, h],
                                    cam.width,
                                    cam.height
                                ),
                            ));
                        }
                    }
                    g.visib_fract = ic.num(o, &k, "visib_fract")?;
                }
            }
        }
        Ok(Scene {
            id: scene_id,
            dir,
            frames,
            image_size: self.camera.as_ref().map(|c| (c.width, c.height)),
        })
    }

    /// `models/models_info.json`, by object id, in metres.
    pub fn models_info(&self) -> Result<BTreeMap<u32, ModelInfo>, BopError> {
        let path = self.root.join("models/models_info.json");
        let v = read_json(&path)?;
        let c = Ctx { path: &path };
        let mut out = BTreeMap::new();
        for (key, m) in c.obj(&v, "root")? {
            let id = c.id(key)?;
            let mm = |f: &str| c.num(m, key, f).map(|x| x / 1000.0);
            let mut discrete = Vec::new();
            if let Some(list) = m.get("symmetries_discrete").and_then(Value::as_array) {
                for (i, s) in list.iter().enumerate() {
                    let k = format!("{key}/symmetries_discrete/{i}");
                    let a = s
                        .as_array()
                        .filter(|a| a.len() == 16)
                        .ok_or_else(|| c.err(&k, "not 16 numbers"))?;
                    let mut t = Matrix4::identity();
                    for (j, x) in a.iter().enumerate() {
                        t[(j / 4, j % 4)] =
                            x.as_f64().ok_or_else(|| c.err(&k, "holds a non-number"))?;
                    }
                    for r in 0..3 {
                        t[(r, 3)] /= 1000.0;
                    }
                    discrete.push(t);
                }
            }
            let mut continuous = Vec::new();
            if let Some(list) = m.get("symmetries_continuous").and_then(Value::as_array) {
                for (i, s) in list.iter().enumerate() {
                    let k = format!("{key}/symmetries_continuous/{i}");
                    let axis = c.nums::<3>(s, &k, "axis")?;
                    let offset = c.nums::<3>(s, &k, "offset")?.map(|x| x / 1000.0);
                    continuous.push((axis, offset));
                }
            }
            out.insert(
                id,
                ModelInfo {
                    diameter_m: mm("diameter")?,
                    min_m: [mm("min_x")?, mm("min_y")?, mm("min_z")?],
                    size_m: [mm("size_x")?, mm("size_y")?, mm("size_z")?],
                    symmetries_discrete: discrete,
                    symmetries_continuous: continuous,
                },
            );
        }
        Ok(out)
    }

    /// `models/obj_XXXXXX.ply`.
    /// Instance names from `object_names.json` beside the splits (written by the synthetic
    /// generator; not part of BOP): empty when the file is absent or not a name map.
    pub fn object_names(&self) -> BTreeMap<u32, String> {
        std::fs::read(self.root.join("object_names.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<BTreeMap<String, String>>(&b).ok())
            .map(|m| {
                m.into_iter()
                    .filter_map(|(k, n)| Some((k.parse().ok()?, n)))
                    .collect()
            })
            .unwrap_or_default()
    }

    pub fn model_path(&self, obj_id: u32) -> PathBuf {
        self.root.join(format!("models/obj_{obj_id:06}.ply"))
    }

    /// The model mesh with vertices converted from millimetres to metres.
    pub fn load_model(&self, obj_id: u32) -> Result<Mesh, BopError> {
        let (mut mesh, _) = ply::read_ply(self.model_path(obj_id))?;
        for p in &mut mesh.vertices.points {
            *p = p.map(|v| v / 1000.0);
        }
        Ok(mesh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAM_K: &str = "[500, 0, 320, 0, 500, 240, 0, 0, 1]";
    const GT: &str =
        r#"{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 500], "obj_id": OBJ}"#;

    /// A BOP folder of one test scene with one frame: `camera` as camera.json (none if empty),
    /// the frame's cam_K and depth_scale, and one object of id `obj`.
    fn folder(camera: &str, cam_k: &str, depth_scale: &str, obj: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        if !camera.is_empty() {
            std::fs::write(dir.path().join("camera.json"), camera).unwrap();
        }
        let scene = dir.path().join("test/000001");
        std::fs::create_dir_all(&scene).unwrap();
        std::fs::write(
            scene.join("scene_camera.json"),
            format!(r#"{{"0": {{"cam_K": {cam_k}, "depth_scale": {depth_scale}}}}}"#),
        )
        .unwrap();
        std::fs::write(
            scene.join("scene_gt.json"),
            format!(r#"{{"0": [{}]}}"#, GT.replace("OBJ", obj)),
        )
        .unwrap();
        dir
    }

    fn scene_err(camera: &str, cam_k: &str, depth_scale: &str, obj: &str) -> String {
        let dir = folder(camera, cam_k, depth_scale, obj);
        let r = Dataset::open(dir.path()).and_then(|d| d.scene("test", 1));
        r.map(|_| String::new()).unwrap_or_else(|e| e.to_string())
    }

    #[test]
    fn a_valid_scene_reads() {
        let camera = r#"{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240, "depth_scale": 1}"#;
        let dir = folder(camera, CAM_K, "0.1", "3");
        let ds = Dataset::open(dir.path()).unwrap();
        let scene = ds.scene("test", 1).unwrap();
        assert_eq!(scene.image_size, Some((640, 480)));
        assert_eq!(scene.frames[&0].objects[0].obj_id, 3);
        assert!((scene.frames[&0].depth_scale_m - 1e-4).abs() < 1e-9);
    }

    #[test]
    fn ids_past_u32_scales_and_camera_matrices_out_of_range_are_refused() {
        // 2^32 + 10 used to wrap to object 10.
        let e = scene_err("", CAM_K, "1", "4294967306");
        assert!(e.contains("obj_id 4294967306"), "{e}");
        assert!(scene_err("", CAM_K, "1", "0").contains("obj_id 0"));
        for scale in ["0", "-1"] {
            let e = scene_err("", CAM_K, scale, "1");
            assert!(
                e.contains("depth_scale") && e.contains("not above 0"),
                "{e}"
            );
        }
        for k in [
            "[0, 0, 320, 0, 500, 240, 0, 0, 1]",
            "[500, 0, 320, 0, -500, 240, 0, 0, 1]",
            "[500, 0, 320, 0, 500, 240, 0, 0, 0]",
        ] {
            let e = scene_err("", k, "1", "1");
            assert!(
                e.contains("cam_K") && e.contains("no camera matrix"),
                "{k}: {e}"
            );
        }
        for (field, camera) in [
            (
                "width",
                r#"{"width": 1e12, "height": 480, "fx": 1, "fy": 1, "cx": 0, "cy": 0, "depth_scale": 1}"#,
            ),
            (
                "height",
                r#"{"width": 640, "height": 0, "fx": 1, "fy": 1, "cx": 0, "cy": 0, "depth_scale": 1}"#,
            ),
            (
                "fx",
                r#"{"width": 640, "height": 480, "fx": 0, "fy": 1, "cx": 0, "cy": 0, "depth_scale": 1}"#,
            ),
            (
                "depth_scale",
                r#"{"width": 640, "height": 480, "fx": 1, "fy": 1, "cx": 0, "cy": 0, "depth_scale": -2}"#,
            ),
        ] {
            let e = scene_err(camera, CAM_K, "1", "1");
            assert!(e.contains(&format!("camera/{field}")), "{field}: {e}");
        }
    }
}
