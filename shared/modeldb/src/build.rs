//! Building the database from datasets.

use std::path::Path;

use nalgebra::{Matrix4, Vector3};
use posepipe_cloud::rgbd::{self, Intrinsics, RgbdError};
use posepipe_cloud::PointCloud;
use posepipe_datasets::bop::{BopError, Dataset};
use posepipe_datasets::uw::{self, UwError};
use posepipe_registration::pipeline::{prepare, PrepareError, PrepareParams};
use rayon::prelude::*;
use thiserror::Error;

use crate::{ModelDb, Object, View};

/// Build settings.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildParams {
    /// Views per object (default 10, the paper's).
    pub views: usize,
    /// Only these object ids (default: all).
    pub objects: Option<Vec<u32>>,
    /// Keypoints, normals and FPFH (default: the paper's).
    pub prepare: PrepareParams,
}

impl Default for BuildParams {
    fn default() -> Self {
        BuildParams {
            views: 10,
            objects: None,
            prepare: PrepareParams::default(),
        }
    }
}

/// Why the database could not be built.
#[derive(Debug, Error)]
pub enum BuildError {
    #[error(transparent)]
    Bop(#[from] BopError),
    #[error(transparent)]
    Uw(#[from] UwError),
    #[error(transparent)]
    Image(#[from] RgbdError),
    /// A view has too few points for features.
    #[error("object {object}, view {view}: {source}")]
    Prepare {
        object: u32,
        view: String,
        source: PrepareError,
    },
    /// A requested object has no usable view.
    #[error("object {0}: no visible view in the dataset")]
    NoViews(u32),
    #[error("{0}")]
    BadParameter(String),
}

/// Picks `n` of the unit directions, greedily farthest from those already picked (the first
/// is the one with index 0), so views cover the object evenly.
pub fn spread(dirs: &[Vector3<f64>], n: usize) -> Vec<usize> {
    if dirs.is_empty() || n == 0 {
        return Vec::new();
    }
    let mut chosen = vec![0usize];
    let mut best: Vec<f64> = dirs.iter().map(|d| d.dot(&dirs[0])).collect();
    while chosen.len() < n.min(dirs.len()) {
        // The direction whose closest chosen one is least similar.
        let (i, _) = best
            .iter()
            .enumerate()
            .filter(|(i, _)| !chosen.contains(i))
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("fewer chosen than directions");
        chosen.push(i);
        for (b, d) in best.iter_mut().zip(dirs) {
            *b = b.max(d.dot(&dirs[i]));
        }
    }
    chosen
}

/// Points (camera frame) and colours under a mask; `origin` offsets crop pixels into the frame.
fn back_project(
    depth: &rgbd::DepthImage,
    rgb: &rgbd::RgbImage,
    mask: &rgbd::RgbImage,
    k: &Intrinsics,
    scale_m: f32,
    origin: (u32, u32),
) -> PointCloud {
    let (mut pts, mut cols) = (Vec::new(), Vec::new());
    for (i, &d) in depth.data.iter().enumerate() {
        if d == 0 || mask.data.get(i).is_none_or(|m| m[0] == 0) {
            continue;
        }
        let (u, v) = (
            (i as u32 % depth.width + origin.0) as f32,
            (i as u32 / depth.width + origin.1) as f32,
        );
        pts.push(k.unproject(u, v, d as f32 * scale_m));
        cols.push(rgb.data.get(i).copied().unwrap_or([0; 3]));
    }
    let mut c = PointCloud::from_points(pts);
    c.colors = Some(cols);
    c
}

fn transform(c: &PointCloud, t: &Matrix4<f64>) -> PointCloud {
    let mut out = c.clone();
    for p in &mut out.points {
        let v = t * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
        *p = [v[0] as f32, v[1] as f32, v[2] as f32];
    }
    out
}

fn make_view(
    cloud_model: &PointCloud,
    camera_from_model: Matrix4<f64>,
    params: &BuildParams,
    object: u32,
    label: String,
) -> Result<View, BuildError> {
    view(cloud_model, camera_from_model, &params.prepare).map_err(|source| BuildError::Prepare {
        object,
        view: label,
        source,
    })
}

/// One stored view from its points in the model frame (with colours where there are), seen
/// by a camera at `camera_from_model`: prepared with its normals facing that camera.
pub fn view(
    cloud_model: &PointCloud,
    camera_from_model: Matrix4<f64>,
    prepare_params: &PrepareParams,
) -> Result<View, PrepareError> {
    let model_from_camera = camera_from_model
        .try_inverse()
        .unwrap_or_else(Matrix4::identity);
    let eye = model_from_camera.fixed_view::<3, 1>(0, 3);
    let prep = PrepareParams {
        viewpoint: [eye[0] as f32, eye[1] as f32, eye[2] as f32],
        ..prepare_params.clone()
    };
    Ok(View::from_prepared(
        camera_from_model,
        prepare(cloud_model, &prep)?,
    ))
}

/// From a BOP split: per object the `views` best-spread annotated images (visible fraction at
/// least 0.5 where there are enough), back-projected under `mask_visib` into the model frame.
pub fn from_bop(root: &Path, split: &str, params: &BuildParams) -> Result<ModelDb, BuildError> {
    if params.views == 0 {
        return Err(BuildError::BadParameter(
            "--views must be at least 1".into(),
        ));
    }
    let ds = Dataset::open(root)?;
    let names = ds.object_names();
    // (obj_id) -> candidates (scene, image, gt index, camera_from_model, visib_fract).
    let mut cands: std::collections::BTreeMap<u32, Vec<(u32, u32, usize, Matrix4<f64>, f64)>> =
        Default::default();
    let mut scenes = std::collections::BTreeMap::new();
    for sid in ds.scene_ids(split)? {
        let scene = ds.scene(split, sid)?;
        for (&im, f) in &scene.frames {
            for (g, o) in f.objects.iter().enumerate() {
                if o.bbox_visib.is_some()
                    && params
                        .objects
                        .as_ref()
                        .is_none_or(|ids| ids.contains(&o.obj_id))
                {
                    cands.entry(o.obj_id).or_default().push((
                        sid,
                        im,
                        g,
                        o.camera_from_model,
                        o.visib_fract,
                    ));
                }
            }
        }
        scenes.insert(sid, scene);
    }
    if let Some(ids) = &params.objects {
        if let Some(missing) = ids.iter().find(|id| !cands.contains_key(id)) {
            return Err(BuildError::NoViews(*missing));
        }
    }
    let mut objects = Vec::new();
    for (id, list) in cands {
        let good: Vec<_> = list.iter().filter(|c| c.4 >= 0.5).cloned().collect();
        let pool = if good.len() >= params.views {
            good
        } else {
            list
        };
        let dirs: Vec<Vector3<f64>> = pool
            .iter()
            .map(|c| {
                let m = c.3.try_inverse().unwrap_or_else(Matrix4::identity);
                Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]).normalize()
            })
            .collect();
        let picks = spread(&dirs, params.views);
        let views = picks
            .par_iter()
            .map(|&i| {
                let (sid, im, g, pose, _) = &pool[i];
                let scene = &scenes[sid];
                let frame = &scene.frames[im];
                let depth = rgbd::load_depth_png(scene.depth_path(*im))?;
                let rgb = rgbd::load_rgb(scene.rgb_path(*im))?;
                let mask = rgbd::load_rgb(scene.mask_visib_path(*im, *g))?;
                let cam = back_project(
                    &depth,
                    &rgb,
                    &mask,
                    &frame.intrinsics,
                    frame.depth_scale_m,
                    (0, 0),
                );
                let model = transform(&cam, &pose.try_inverse().unwrap_or_else(Matrix4::identity));
                make_view(
                    &model,
                    *pose,
                    params,
                    id,
                    format!("scene {sid} image {im} gt {g}"),
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        objects.push(Object {
            id,
            name: names
                .get(&id)
                .cloned()
                .unwrap_or_else(|| format!("obj_{id:06}")),
            views,
        });
    }
    Ok(ModelDb {
        prepare: PrepareParams {
            viewpoint: [0.0; 3],
            ..params.prepare.clone()
        },
        objects,
    })
}

/// `{"1": "soda_can_1", ...}` as written by `posepipe synth`.
/// From a UW RGB-D Object folder (`<category>/<instance>/<view>_crop.png` ...): instances in
/// name order get ids 1, 2, ...; views are evenly spaced through each instance's list and stay in
/// their camera frame (the dataset has no poses).
pub fn from_uw_object(root: &Path, params: &BuildParams) -> Result<ModelDb, BuildError> {
    if params.views == 0 {
        return Err(BuildError::BadParameter(
            "--views must be at least 1".into(),
        ));
    }
    let io = |p: &Path| {
        let p = p.to_owned();
        move |source| {
            BuildError::Uw(UwError::Io {
                path: p.clone(),
                source,
            })
        }
    };
    let mut dirs = Vec::new();
    let mut cats: Vec<_> = std::fs::read_dir(root)
        .map_err(io(root))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    cats.sort();
    for c in cats {
        let mut inst: Vec<_> = std::fs::read_dir(&c)
            .map_err(io(&c))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        inst.sort();
        dirs.extend(inst);
    }
    let mut objects = Vec::new();
    for (k, dir) in dirs.iter().enumerate() {
        let id = k as u32 + 1;
        if params
            .objects
            .as_ref()
            .is_some_and(|ids| !ids.contains(&id))
        {
            continue;
        }
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .map_err(io(dir))?
            .filter_map(Result::ok)
            .filter_map(|e| {
                e.file_name()
                    .to_string_lossy()
                    .strip_suffix("_loc.txt")
                    .map(str::to_owned)
            })
            .collect();
        names.sort();
        if names.is_empty() {
            return Err(BuildError::NoViews(id));
        }
        let n = params.views.min(names.len());
        let picks: Vec<&String> = (0..n).map(|i| &names[i * names.len() / n]).collect();
        let views = picks
            .par_iter()
            .map(|name| {
                let v = uw::object_view(dir, name, false)?;
                let depth = rgbd::load_depth_png(&v.depth)?;
                let rgb = rgbd::load_rgb(&v.rgb)?;
                let mask = rgbd::load_rgb(&v.mask)?;
                let cam =
                    back_project(&depth, &rgb, &mask, &Intrinsics::UW_KINECT, 0.001, v.origin);
                make_view(&cam, Matrix4::identity(), params, id, name.to_string())
            })
            .collect::<Result<Vec<_>, _>>()?;
        let name = dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        objects.push(Object { id, name, views });
    }
    Ok(ModelDb {
        prepare: PrepareParams {
            viewpoint: [0.0; 3],
            ..params.prepare.clone()
        },
        objects,
    })
}
