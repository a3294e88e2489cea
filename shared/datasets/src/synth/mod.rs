//! `posepipe synth`: a seeded, deterministic generator of a BOP-format dataset with exact ground
//! truth — procedural textured objects like the UW RGB-D Scenes categories (two instances each),
//! a textured table top and a Kinect-like camera (640x480, 570.3 px).
//!
//! Splits: `train` (scene = object id: each object alone from `train_views` viewpoints on the
//! upper view sphere, like a turntable capture, noise-free) and `test` (`test_scenes` scenes of
//! 3 to 7 objects with occlusions and objects partly out of view, camera at eye height 0.8 to
//! 1.5 m with the table top at 0.75 m, `frames_per_scene` frames moving around the table, with
//! Kinect-like depth noise unless disabled). Each scene draws from its own ChaCha stream of the
//! seed, so the output is identical for any thread count.

pub mod footprint;
pub mod raster;
pub mod shapes;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Rotation3, Vector3};
use posepipe_cloud::ply::{self, Mesh, PlyEncoding};
use posepipe_cloud::rgbd::Intrinsics;
use posepipe_cloud::PointCloud;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::{json, Map, Value};
use thiserror::Error;

use raster::Frame;
use shapes::{Category, Texture, TexturedMesh};

/// Generator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthParams {
    pub seed: u64,
    /// Viewpoints per object in `train` (default 60).
    pub train_views: usize,
    /// Scenes in `test` (default 10).
    pub test_scenes: usize,
    /// Frames per test scene (default 5).
    pub frames_per_scene: usize,
    /// Kinect-like depth noise on `test` (default on).
    pub noise: bool,
    /// `test` scenes as hand-held camera sequences at [`SEQUENCE_HZ`] (an arc around the
    /// table with a smooth bob and jitter; the last scene, of two or more, jumps halfway)
    /// instead of frames far apart.
    pub sequence: bool,
    /// `test` scenes whose objects stand against each other: each after the first is placed
    /// 1 to 4 mm (footprint to footprint) from one already there, as on a crowded table,
    /// instead of a few centimetres apart at least.
    pub touching: bool,
}

/// Frame rate of a `sequence` scene.
pub const SEQUENCE_HZ: f64 = 30.0;

impl Default for SynthParams {
    fn default() -> Self {
        SynthParams {
            seed: 0,
            train_views: 60,
            test_scenes: 10,
            frames_per_scene: 5,
            noise: true,
            sequence: false,
            touching: false,
        }
    }
}

/// Why generation failed.
#[derive(Debug, Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error(transparent)]
    Ply(#[from] posepipe_cloud::ply::PlyError),
    #[error("invalid parameter: {0}")]
    BadParameter(&'static str),
}

/// The camera every image uses.
pub const CAMERA: Intrinsics = Intrinsics {
    fx: 570.3,
    fy: 570.3,
    cx: 319.5,
    cy: 239.5,
};
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
/// Height of the table top above the floor (metres).
const TABLE_HEIGHT_M: f64 = 0.75;

/// One object of the catalogue.
pub struct Object {
    pub id: u32,
    /// `category_instance`, e.g. `soda_can_2`.
    pub name: String,
    pub mesh: TexturedMesh,
    pub symmetries: shapes::Symmetries,
}

/// The 12 objects: 6 categories x 2 instances, ids 1..=12 in category order.
pub fn catalogue() -> Vec<Object> {
    Category::ALL
        .iter()
        .enumerate()
        .flat_map(|(c, cat)| {
            (0..2).map(move |k| Object {
                id: (c * 2 + k + 1) as u32,
                name: format!("{}_{}", cat.name(), k + 1),
                mesh: shapes::object(*cat, k),
                symmetries: shapes::symmetries(*cat, k),
            })
        })
        .collect()
}

fn table() -> TexturedMesh {
    let mut m = TexturedMesh::new(Texture::Wood {
        light: [0.55, 0.36, 0.2],
        dark: [0.3, 0.18, 0.09],
    });
    m.grid(8, 8, |s, t| {
        ([(s - 0.5) * 1.6, (t - 0.5) * 1.0, 0.0], [s, t])
    });
    m
}

/// `world_from_camera` for an OpenCV camera at `eye` looking at `target`, world z up.
fn look_at(eye: [f64; 3], target: [f64; 3]) -> Matrix4<f64> {
    let f = (Vector3::from(target) - Vector3::from(eye)).normalize();
    let up = Vector3::z();
    let y = -(up - f * up.dot(&f)).normalize();
    let x = y.cross(&f);
    let mut m = Matrix4::identity();
    for r in 0..3 {
        m[(r, 0)] = x[r];
        m[(r, 1)] = y[r];
        m[(r, 2)] = f[r];
        m[(r, 3)] = eye[r];
    }
    m
}

fn place(x: f64, y: f64, yaw: f64) -> Matrix4<f64> {
    let mut m = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).to_homogeneous();
    m[(0, 3)] = x;
    m[(1, 3)] = y;
    m
}

/// Table-top half extents objects are placed within (metres).
const PLACE_HALF_M: [f64; 2] = [0.35, 0.22];

/// The default scenes' placement: random positions whose bounding circles stay 5 mm apart, so
/// objects may hide each other but never touch; a random yaw each.
fn apart_placement(
    cat: &[Object],
    ids: &[usize],
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, Matrix4<f64>)> {
    let mut placed: Vec<(usize, f64, f64, f64)> = Vec::new();
    for &o in ids {
        let r = model_radius(&cat[o].mesh);
        for _ in 0..200 {
            let (x, y) = (
                rng.random_range(-PLACE_HALF_M[0]..PLACE_HALF_M[0]),
                rng.random_range(-PLACE_HALF_M[1]..PLACE_HALF_M[1]),
            );
            // Footprints may come close (occlusion) but not interpenetrate.
            if placed.iter().all(|&(_, px, py, pr)| {
                ((x - px).powi(2) + (y - py).powi(2)).sqrt() > r + pr + 0.005
            }) {
                placed.push((o, x, y, r));
                break;
            }
        }
    }
    placed
        .iter()
        .map(|&(o, x, y, _)| (o, place(x, y, rng.random_range(0.0..std::f64::consts::TAU))))
        .collect()
}

/// Placement against each other (`SynthParams::touching`): the first object at random, each
/// next one slid along a random direction from one already placed until their footprints are
/// a random 1 to 4 mm apart, kept when it clears every other footprint by 1 mm and stays on
/// the table. `(object, x, y, yaw)`.
fn touching_placement(
    cat: &[Object],
    ids: &[usize],
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, f64, f64, f64)> {
    let mut placed: Vec<(usize, f64, f64, f64, footprint::Footprint)> = Vec::new();
    for &o in ids {
        let (own, r) = (footprint_of(&cat[o].mesh), model_radius(&cat[o].mesh));
        for _ in 0..200 {
            let yaw = rng.random_range(0.0..std::f64::consts::TAU);
            let at = if placed.is_empty() {
                [rng.random_range(-0.15..0.15), rng.random_range(-0.1..0.1)]
            } else {
                let (q_id, qx, qy, _, ref q) = placed[rng.random_range(0..placed.len())];
                let dir = rng.random_range(0.0..std::f64::consts::TAU);
                let gap_m = rng.random_range(0.001..0.004);
                // The footprints' gap grows along the ray once they part: bisect for it.
                let at_t = |t: f64| [qx + t * dir.cos(), qy + t * dir.sin()];
                let (mut lo, mut hi) = (0.0, r + model_radius(&cat[q_id].mesh) + 0.01);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if own.placed(yaw, at_t(mid)).gap(q) < gap_m {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                at_t(hi)
            };
            let here = own.placed(yaw, at);
            let on_table = (0..2).all(|k| at[k].abs() + r <= PLACE_HALF_M[k] + 0.05);
            if on_table && placed.iter().all(|p| here.gap(&p.4) >= 0.001) {
                placed.push((o, at[0], at[1], yaw, here));
                break;
            }
        }
    }
    placed
        .into_iter()
        .map(|(o, x, y, yaw, _)| (o, x, y, yaw))
        .collect()
}

/// The mesh's footprint on the table in its own frame (z up).
fn footprint_of(m: &TexturedMesh) -> footprint::Footprint {
    footprint::Footprint::hull(m.positions.iter().map(|p| [p[0] as f64, p[1] as f64]))
}

fn model_radius(m: &TexturedMesh) -> f64 {
    m.positions
        .iter()
        .map(|p| ((p[0] * p[0] + p[1] * p[1]) as f64).sqrt())
        .fold(0.0, f64::max)
}

/// Kinect-like depth: sigma 1.5 mm x (z / 1 m)², 1 mm steps, dropouts at depth edges.
fn noisy_depth(frame: &Frame, rng: &mut ChaCha8Rng) -> Vec<u16> {
    let (w, h) = (frame.width, frame.height);
    let mut out = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let z = frame.depth[i];
            if !z.is_finite() {
                continue;
            }
            let edge = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(dx, dy)| {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 || {
                        let n = frame.depth[ny as usize * w + nx as usize];
                        !n.is_finite() || (n - z).abs() > 0.02
                    }
                });
            if edge && rng.random_bool(0.6) {
                continue;
            }
            let sigma = 0.0015 * z * z;
            let (u1, u2): (f32, f32) = (
                rng.random_range(f32::EPSILON..1.0),
                rng.random_range(0.0..1.0),
            );
            let n = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos();
            out[i] = ((z + sigma * n) * 1000.0).round().clamp(0.0, 65535.0) as u16;
        }
    }
    out
}

fn exact_depth(frame: &Frame) -> Vec<u16> {
    frame
        .depth
        .iter()
        .map(|&z| {
            if z.is_finite() {
                (z * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_owned(),
        source,
    }
}

fn save_png<P: image::Pixel<Subpixel = S> + image::PixelWithColorType, S: image::Primitive>(
    path: &Path,
    w: usize,
    h: usize,
    data: Vec<S>,
) -> Result<(), SynthError>
where
    [S]: image::EncodableLayout,
{
    let img = image::ImageBuffer::<P, Vec<S>>::from_raw(w as u32, h as u32, data)
        .expect("buffer matches size");
    img.save(path).map_err(|e| SynthError::Image {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

fn write_json(path: &Path, v: &Value) -> Result<(), SynthError> {
    std::fs::write(
        path,
        serde_json::to_string_pretty(v).expect("JSON values serialize"),
    )
    .map_err(io_err(path))
}

fn k_json() -> Value {
    json!([CAMERA.fx, 0.0, CAMERA.cx, 0.0, CAMERA.fy, CAMERA.cy, 0.0, 0.0, 1.0])
}

fn pose_json(m: &Matrix4<f64>) -> (Value, Value) {
    let r: Vec<f64> = (0..9).map(|i| m[(i / 3, i % 3)]).collect();
    let t: Vec<f64> = (0..3).map(|i| m[(i, 3)] * 1000.0).collect();
    (json!(r), json!(t))
}

/// Projected 2-D box of a posed mesh's vertices, unclipped (may be negative).
fn bbox_obj(mesh: &TexturedMesh, camera_from_model: &Matrix4<f64>) -> [i32; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &mesh.positions {
        let v =
            camera_from_model * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
        let (u, w) = (
            CAMERA.fx as f64 * v[0] / v[2] + CAMERA.cx as f64,
            CAMERA.fy as f64 * v[1] / v[2] + CAMERA.cy as f64,
        );
        (x0, y0, x1, y1) = (x0.min(u), y0.min(w), x1.max(u), y1.max(w));
    }
    let (x0, y0) = (x0.round() as i32, y0.round() as i32);
    [
        x0,
        y0,
        x1.round() as i32 - x0 + 1,
        y1.round() as i32 - y0 + 1,
    ]
}

/// Cameras of a hand-held sequence at [`SEQUENCE_HZ`]: an arc around the table at about 20
/// degrees a second, the height bobbing 2 cm at 0.5 Hz, the distance swaying 1 cm, 1.5 mm of
/// jitter on the eye and 3 mm on the point looked at; with `jump`, halfway the camera leaps
/// 0.5 rad around the table and 10 cm up (a cut, or the camera dropped).
fn sequence_cameras(
    rng: &mut ChaCha8Rng,
    azim0: f64,
    frames: usize,
    jump: bool,
) -> Vec<Matrix4<f64>> {
    use std::f64::consts::TAU;
    let eye_h0 = rng.random_range(0.8..1.5) - TABLE_HEIGHT_M;
    let dist0 = rng.random_range(0.7..1.1);
    let target0 = [
        rng.random_range(-0.1..0.1),
        rng.random_range(-0.08..0.08),
        0.05,
    ];
    let mut j = |a: f64| rng.random_range(-a..a);
    (0..frames)
        .map(|f| {
            let t = f as f64 / SEQUENCE_HZ;
            let jumped = jump && f >= frames / 2;
            let azim = azim0 + 0.35 * t + if jumped { 0.5 } else { 0.0 };
            let h = eye_h0 + 0.02 * (TAU * 0.5 * t).sin() + if jumped { 0.1 } else { 0.0 };
            let d = dist0 + 0.01 * (TAU * 0.3 * t).sin();
            let eye = [
                d * azim.cos() + j(0.0015),
                d * azim.sin() + j(0.0015),
                h.max(0.1) + j(0.0015),
            ];
            let target = [
                target0[0] + j(0.003),
                target0[1] + j(0.003),
                target0[2] + j(0.003),
            ];
            look_at(eye, target)
        })
        .collect()
}

/// One image of a scene: the objects (catalogue index, world_from_model) seen from a camera.
struct Shot {
    objects: Vec<(usize, Matrix4<f64>)>,
    world_from_camera: Matrix4<f64>,
}

/// Renders and writes one scene folder.
fn write_scene(
    dir: &Path,
    cat: &[Object],
    shots: &[Shot],
    noise: Option<&mut ChaCha8Rng>,
) -> Result<usize, SynthError> {
    for sub in ["rgb", "depth", "mask_visib"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(io_err(&dir.join(sub)))?;
    }
    let table = table();
    let (mut cams, mut gts, mut infos) = (Map::new(), Map::new(), Map::new());
    let mut noise = noise;
    for (im, shot) in shots.iter().enumerate() {
        let camera_from_world = shot.world_from_camera.try_inverse().expect("rigid");
        let mut frame = Frame::new(WIDTH, HEIGHT);
        raster::draw(
            &mut frame,
            &CAMERA,
            &table,
            &camera_from_world,
            u16::MAX - 1,
            true,
        );
        let poses: Vec<Matrix4<f64>> = shot
            .objects
            .iter()
            .map(|(_, w)| camera_from_world * w)
            .collect();
        for (g, ((o, _), pose)) in shot.objects.iter().zip(&poses).enumerate() {
            raster::draw(&mut frame, &CAMERA, &cat[*o].mesh, pose, g as u16, true);
        }
        let depth = match noise.as_deref_mut() {
            Some(rng) => noisy_depth(&frame, rng),
            None => exact_depth(&frame),
        };
        let base = format!("{im:06}");
        let rgb: Vec<u8> = frame.rgb.iter().flatten().copied().collect();
        save_png::<image::Rgb<u8>, u8>(&dir.join(format!("rgb/{base}.png")), WIDTH, HEIGHT, rgb)?;
        save_png::<image::Luma<u16>, u16>(
            &dir.join(format!("depth/{base}.png")),
            WIDTH,
            HEIGHT,
            depth.clone(),
        )?;
        let (mut gt, mut info) = (Vec::new(), Vec::new());
        for (g, ((o, _), pose)) in shot.objects.iter().zip(&poses).enumerate() {
            let mask: Vec<u8> = frame
                .id
                .iter()
                .map(|&i| if i == g as u16 { 255 } else { 0 })
                .collect();
            let visib = mask.iter().filter(|&&m| m > 0).count();
            let valid = mask
                .iter()
                .zip(&depth)
                .filter(|(&m, &d)| m > 0 && d > 0)
                .count();
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for (i, &m) in mask.iter().enumerate() {
                if m > 0 {
                    let (x, y) = (i % WIDTH, i / WIDTH);
                    (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
                }
            }
            let bbox_visib = if visib > 0 {
                json!([x0, y0, x1 - x0 + 1, y1 - y0 + 1])
            } else {
                json!([-1, -1, -1, -1])
            };
            save_png::<image::Luma<u8>, u8>(
                &dir.join(format!("mask_visib/{base}_{g:06}.png")),
                WIDTH,
                HEIGHT,
                mask,
            )?;
            let mut alone = Frame::new(WIDTH, HEIGHT);
            raster::draw(&mut alone, &CAMERA, &cat[*o].mesh, pose, 0, false);
            let all = alone.id.iter().filter(|&&i| i == 0).count();
            let (r, t) = pose_json(pose);
            gt.push(json!({ "cam_R_m2c": r, "cam_t_m2c": t, "obj_id": cat[*o].id }));
            info.push(json!({
                "bbox_obj": bbox_obj(&cat[*o].mesh, pose),
                "bbox_visib": bbox_visib,
                "px_count_all": all,
                "px_count_valid": valid,
                "px_count_visib": visib,
                "visib_fract": if all > 0 { visib as f64 / all as f64 } else { 0.0 },
            }));
        }
        let (r, t) = pose_json(&camera_from_world);
        cams.insert(
            im.to_string(),
            json!({ "cam_K": k_json(), "depth_scale": 1.0, "cam_R_w2c": r, "cam_t_w2c": t }),
        );
        gts.insert(im.to_string(), json!(gt));
        infos.insert(im.to_string(), json!(info));
    }
    write_json(&dir.join("scene_camera.json"), &Value::Object(cams))?;
    write_json(&dir.join("scene_gt.json"), &Value::Object(gts))?;
    write_json(&dir.join("scene_gt_info.json"), &Value::Object(infos))?;
    Ok(shots.len())
}

/// The object's mesh in millimetres with vertex colours from its texture, for `models/`.
fn model_mesh(o: &Object) -> Mesh {
    let mut v = PointCloud::from_points(
        o.mesh
            .positions
            .iter()
            .map(|p| p.map(|x| x * 1000.0))
            .collect(),
    );
    v.colors = Some(
        o.mesh
            .uvs
            .iter()
            .map(|uv| {
                o.mesh
                    .texture
                    .sample(uv[0], uv[1])
                    .map(|c| (c * 255.0).round() as u8)
            })
            .collect(),
    );
    Mesh {
        vertices: v,
        faces: o.mesh.triangles.iter().map(|t| t.to_vec()).collect(),
    }
}

fn models_info(o: &Object) -> Value {
    let p = &o.mesh.positions;
    let mut d2 = 0.0f64;
    for a in p {
        for b in p {
            d2 = d2.max((0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum());
        }
    }
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for q in p {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k] as f64 * 1000.0);
            hi[k] = hi[k].max(q[k] as f64 * 1000.0);
        }
    }
    let mut info = json!({
        "diameter": d2.sqrt() * 1000.0,
        "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
        "size_x": hi[0] - lo[0], "size_y": hi[1] - lo[1], "size_z": hi[2] - lo[2],
    });
    // BOP notation: row-major 4x4 with the translation in millimetres; axis and offset (mm).
    let sym = &o.symmetries;
    if !sym.discrete.is_empty() {
        let rows: Vec<Vec<f64>> = sym
            .discrete
            .iter()
            .map(|t| {
                (0..16)
                    .map(|i| {
                        let v = t[(i / 4, i % 4)];
                        if i % 4 == 3 && i < 12 {
                            v * 1000.0
                        } else {
                            v
                        }
                    })
                    .collect()
            })
            .collect();
        info["symmetries_discrete"] = json!(rows);
    }
    if !sym.continuous.is_empty() {
        let list: Vec<Value> = sym
            .continuous
            .iter()
            .map(|(axis, offset)| json!({"axis": axis, "offset": offset.map(|v| v * 1000.0)}))
            .collect();
        info["symmetries_continuous"] = json!(list);
    }
    info
}

/// What was generated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Summary {
    pub objects: usize,
    pub train_images: usize,
    pub test_images: usize,
}

/// Generates the dataset into `out` (created if missing).
pub fn generate(out: &Path, params: &SynthParams) -> Result<Summary, SynthError> {
    if params.train_views == 0 && params.test_scenes == 0 {
        return Err(SynthError::BadParameter(
            "nothing to generate: train_views and test_scenes are both 0",
        ));
    }
    if params.test_scenes > 0 && params.frames_per_scene == 0 {
        return Err(SynthError::BadParameter(
            "frames_per_scene must be at least 1",
        ));
    }
    let cat = catalogue();
    let models = out.join("models");
    std::fs::create_dir_all(&models).map_err(io_err(&models))?;
    write_json(
        &out.join("camera.json"),
        &json!({ "cx": CAMERA.cx, "cy": CAMERA.cy, "depth_scale": 1.0, "fx": CAMERA.fx, "fy": CAMERA.fy, "height": HEIGHT, "width": WIDTH }),
    )?;
    let mut info = Map::new();
    for o in &cat {
        ply::write_ply(
            models.join(format!("obj_{:06}.ply", o.id)),
            &model_mesh(o),
            PlyEncoding::BinaryLittleEndian,
        )?;
        info.insert(o.id.to_string(), models_info(o));
    }
    write_json(&models.join("models_info.json"), &Value::Object(info))?;
    let names: Map<String, Value> = cat
        .iter()
        .map(|o| (o.id.to_string(), json!(o.name)))
        .collect();
    write_json(&out.join("object_names.json"), &Value::Object(names))?;

    // Train: one scene per object, viewpoints on rings of the upper view sphere.
    let train_images: usize = cat
        .par_iter()
        .enumerate()
        .map(|(oi, o)| {
            let n = params.train_views;
            if n == 0 {
                return Ok(0);
            }
            let rings = 4.min(n);
            let centre_z = o
                .mesh
                .positions
                .iter()
                .map(|p| p[2] as f64)
                .fold(0.0, f64::max)
                / 2.0;
            let shots: Vec<Shot> = (0..n)
                .map(|v| {
                    let (ring, k) = (v % rings, v / rings);
                    let per_ring = n.div_ceil(rings);
                    let elev = (20.0 + 15.0 * ring as f64).to_radians();
                    let azim = 2.0 * std::f64::consts::PI * (k as f64 + 0.5 * ring as f64)
                        / per_ring as f64;
                    let d = 0.7;
                    let eye = [
                        d * elev.cos() * azim.cos(),
                        d * elev.cos() * azim.sin(),
                        centre_z + d * elev.sin(),
                    ];
                    Shot {
                        objects: vec![(oi, Matrix4::identity())],
                        world_from_camera: look_at(eye, [0.0, 0.0, centre_z]),
                    }
                })
                .collect();
            write_scene(&out.join(format!("train/{:06}", o.id)), &cat, &shots, None)
        })
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .sum();

    // Test: cluttered scenes.
    let test_images: usize = (0..params.test_scenes)
        .into_par_iter()
        .map(|s| {
            let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
            rng.set_stream(s as u64 + 1);
            let count = rng.random_range(3..=7usize);
            let mut ids: Vec<usize> = (0..cat.len()).collect();
            for i in 0..count {
                let j = rng.random_range(i..ids.len());
                ids.swap(i, j);
            }
            let objects: Vec<(usize, Matrix4<f64>)> = if params.touching {
                touching_placement(&cat, &ids[..count], &mut rng)
                    .into_iter()
                    .map(|(o, x, y, yaw)| (o, place(x, y, yaw)))
                    .collect()
            } else {
                apart_placement(&cat, &ids[..count], &mut rng)
            };
            let azim0 = rng.random_range(0.0..std::f64::consts::TAU);
            let jumps = params.test_scenes > 1 && s == params.test_scenes - 1;
            let shots: Vec<Shot> = if params.sequence {
                sequence_cameras(&mut rng, azim0, params.frames_per_scene, jumps)
                    .into_iter()
                    .map(|world_from_camera| Shot {
                        objects: objects.clone(),
                        world_from_camera,
                    })
                    .collect()
            } else {
                (0..params.frames_per_scene)
                    .map(|f| {
                        let eye_h = rng.random_range(0.8..1.5) - TABLE_HEIGHT_M;
                        let dist = rng.random_range(0.7..1.1);
                        let azim = azim0 + 0.12 * f as f64;
                        let eye = [dist * azim.cos(), dist * azim.sin(), eye_h.max(0.1)];
                        let target = [
                            rng.random_range(-0.12..0.12),
                            rng.random_range(-0.1..0.1),
                            0.05,
                        ];
                        Shot {
                            objects: objects.clone(),
                            world_from_camera: look_at(eye, target),
                        }
                    })
                    .collect()
            };
            let mut noise_rng = ChaCha8Rng::seed_from_u64(params.seed ^ 0x5eed);
            noise_rng.set_stream(s as u64 + 1);
            write_scene(
                &out.join(format!("test/{:06}", s)),
                &cat,
                &shots,
                params.noise.then_some(&mut noise_rng),
            )
        })
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .sum();
    Ok(Summary {
        objects: cat.len(),
        train_images,
        test_images,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Camera travel between frames: (metres, radians).
    fn steps(cams: &[Matrix4<f64>]) -> Vec<(f64, f64)> {
        cams.windows(2)
            .map(|w| {
                let d = w[0].try_inverse().unwrap() * w[1];
                let r = Rotation3::from_matrix_unchecked(d.fixed_view::<3, 3>(0, 0).into_owned());
                (d.fixed_view::<3, 1>(0, 3).norm(), r.angle())
            })
            .collect()
    }

    #[test]
    fn touching_objects_stand_millimetres_from_another_and_never_overlap() {
        let cat = catalogue();
        let ids: Vec<usize> = (0..7).collect();
        for seed in 0..5 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let placed = touching_placement(&cat, &ids, &mut rng);
            assert!(placed.len() >= 5, "seed {seed}: {} placed", placed.len());
            let prints: Vec<footprint::Footprint> = placed
                .iter()
                .map(|&(o, x, y, yaw)| footprint_of(&cat[o].mesh).placed(yaw, [x, y]))
                .collect();
            for (i, a) in prints.iter().enumerate() {
                let gaps: Vec<f64> = (0..prints.len())
                    .filter(|&j| j != i)
                    .map(|j| a.gap(&prints[j]))
                    .collect();
                let nearest = gaps.iter().cloned().fold(f64::INFINITY, f64::min);
                assert!(
                    gaps.iter().all(|&g| g >= 0.001 - 1e-9),
                    "seed {seed}: {gaps:?}"
                );
                assert!(
                    nearest <= 0.004 + 1e-6,
                    "seed {seed}, object {i}: {nearest}"
                );
            }
        }
    }

    #[test]
    fn a_sequence_moves_smoothly_and_the_jump_scene_jumps_once() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let smooth = steps(&sequence_cameras(&mut rng, 0.3, 40, false));
        assert!(
            smooth
                .iter()
                .all(|&(t, r)| t < 0.02 && r < 2f64.to_radians()),
            "{smooth:?}"
        );
        // It moves (an arc at ~20 deg/s is ~1 cm a frame at 1 m).
        let travel: f64 = smooth.iter().map(|s| s.0).sum();
        assert!(travel > 0.2, "{travel}");
        let jumped = steps(&sequence_cameras(&mut rng, 0.3, 40, true));
        let big: Vec<usize> = (0..jumped.len()).filter(|&i| jumped[i].0 > 0.1).collect();
        assert_eq!(big, [19], "{jumped:?}");
    }
}
