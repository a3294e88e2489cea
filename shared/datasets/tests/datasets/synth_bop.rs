//! The synthetic generator's ground truth, read back through the BOP reader, and the reader's
//! errors on broken copies of its output.

use std::path::{Path, PathBuf};

use posepipe_cloud::rgbd;
use posepipe_datasets::bop::Dataset;
use posepipe_datasets::synth::{generate, SynthParams};
use posepipe_registration::NeighborIndex;

/// A generated set in its own folder, removed when the returned guard drops.
fn generated(name: &str, params: &SynthParams) -> (tempfile::TempDir, PathBuf) {
    let guard = tempfile::Builder::new()
        .prefix(&format!("posepipe-synth-{name}-"))
        .tempdir()
        .unwrap();
    let dir = guard.path().join("data");
    generate(&dir, params).unwrap();
    (guard, dir)
}

/// Points on the model surface about every millimetre (vertices plus triangle samples).
fn surface(mesh: &posepipe_cloud::ply::Mesh) -> Vec<[f32; 3]> {
    let v = &mesh.vertices.points;
    let mut out = v.clone();
    for t in mesh.triangles() {
        let [a, b, c] = t.map(|i| v[i as usize]);
        let len = |p: [f32; 3], q: [f32; 3]| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        };
        let n = ((len(a, b).max(len(a, c)).max(len(b, c))) / 0.001)
            .ceil()
            .max(1.0) as usize;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (s, r) = (i as f32 / n as f32, j as f32 / n as f32);
                out.push([0, 1, 2].map(|k| a[k] + s * (b[k] - a[k]) + r * (c[k] - a[k])));
            }
        }
    }
    out
}

#[test]
fn ground_truth_matches_rendered_depth_and_boxes() {
    let params = SynthParams {
        seed: 7,
        train_views: 4,
        test_scenes: 3,
        frames_per_scene: 2,
        noise: false,
        sequence: false,
        touching: false,
    };
    let (_guard, dir) = generated("gt", &params);
    let ds = Dataset::open(&dir).unwrap();
    let cam = ds.camera.clone().unwrap();
    assert_eq!((cam.width, cam.height), (640, 480));
    let info = ds.models_info().unwrap();
    assert_eq!(info.len(), 12);
    let models: Vec<_> = (1..=12).map(|id| ds.load_model(id).unwrap()).collect();
    let surfaces: Vec<(Vec<[f32; 3]>, NeighborIndex)> = models
        .iter()
        .map(|m| {
            let s = surface(m);
            let idx = NeighborIndex::new(&s);
            (s, idx)
        })
        .collect();
    let mut checked = 0;
    for split in ["test", "train"] {
        for sid in ds.scene_ids(split).unwrap() {
            let scene = ds.scene(split, sid).unwrap();
            for (&im, frame) in &scene.frames {
                let depth = rgbd::load_depth_png(scene.depth_path(im)).unwrap();
                for (g, obj) in frame.objects.iter().enumerate() {
                    let id = obj.obj_id as usize - 1;
                    let model_from_camera = obj.camera_from_model.try_inverse().unwrap();
                    // The whole projected model lies inside bbox_obj.
                    let b = obj.bbox_obj.unwrap();
                    for p in &models[id].vertices.points {
                        let c = obj.camera_from_model
                            * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                        let uv = frame
                            .intrinsics
                            .project([c[0] as f32, c[1] as f32, c[2] as f32])
                            .unwrap();
                        assert!(
                            uv[0] >= b[0] as f32 - 1.0
                                && uv[0] <= (b[0] + b[2]) as f32
                                && uv[1] >= b[1] as f32 - 1.0
                                && uv[1] <= (b[1] + b[3]) as f32
                        );
                    }
                    if obj.bbox_visib.is_none() {
                        continue;
                    }
                    // Back-projected depth under the visible mask lies on the posed model surface.
                    let mask = rgbd::load_rgb(scene.mask_visib_path(im, g)).unwrap();
                    let mut dists = Vec::new();
                    for (i, m) in mask.data.iter().enumerate() {
                        let d = depth.data[i];
                        if m[0] == 0 || d == 0 {
                            continue;
                        }
                        let (u, v) = ((i % 640) as f32, (i / 640) as f32);
                        let p = frame
                            .intrinsics
                            .unproject(u, v, d as f32 * frame.depth_scale_m);
                        let q = model_from_camera
                            * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                        let nn = surfaces[id]
                            .1
                            .nearest(&[q[0] as f32, q[1] as f32, q[2] as f32])
                            .unwrap();
                        dists.push(nn.dist2.sqrt());
                    }
                    dists.sort_by(f32::total_cmp);
                    let median = dists[dists.len() / 2];
                    assert!(
                        median < 0.003,
                        "{split} scene {sid} image {im} object {g}: median {median} m"
                    );
                    assert!(obj.visib_fract > 0.0 && obj.visib_fract <= 1.0);
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 40, "{checked} instances checked");
}

#[test]
fn generation_is_deterministic() {
    let p = SynthParams {
        seed: 3,
        train_views: 2,
        test_scenes: 2,
        frames_per_scene: 1,
        noise: true,
        sequence: false,
        touching: false,
    };
    let ((_ga, a), (_gb, b)) = (generated("det-a", &p), generated("det-b", &p));
    for rel in [
        "test/000001/depth/000000.png",
        "test/000001/scene_gt.json",
        "test/000000/rgb/000000.png",
        "models/obj_000005.ply",
    ] {
        assert_eq!(
            std::fs::read(a.join(rel)).unwrap(),
            std::fs::read(b.join(rel)).unwrap(),
            "{rel}"
        );
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

#[test]
fn broken_bop_files_name_the_file_and_entry() {
    let p = SynthParams {
        seed: 1,
        train_views: 1,
        test_scenes: 1,
        frames_per_scene: 2,
        noise: false,
        sequence: false,
        touching: false,
    };
    let (guard, good) = generated("broken", &p);
    let edit = |name: &str, file: &str, f: &dyn Fn(String) -> String| {
        let d = guard.path().join(name);
        let _ = std::fs::remove_dir_all(&d);
        copy_dir(&good, &d);
        let path = d.join("test/000000").join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, f(text)).unwrap();
        let err = Dataset::open(&d)
            .unwrap()
            .scene("test", 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains(file), "{name}: {err}");
        err
    };
    let e = edit("json", "scene_gt.json", &|t| t[..t.len() / 2].to_string());
    assert!(e.contains("invalid JSON"), "{e}");
    let e = edit("ids", "scene_gt.json", &|t| {
        t.replacen("\"1\":", "\"7\":", 1)
    });
    assert!(
        e.contains("entry 7") && e.contains("scene_camera.json"),
        "{e}"
    );
    let e = edit("count", "scene_gt_info.json", &|t| {
        let mut v: serde_json::Value = serde_json::from_str(&t).unwrap();
        v["0"].as_array_mut().unwrap().pop();
        v.to_string()
    });
    assert!(
        e.contains("entry 0") && e.contains("entries but scene_gt.json has"),
        "{e}"
    );
    let e = edit("box", "scene_gt_info.json", &|t| {
        let mut v: serde_json::Value = serde_json::from_str(&t).unwrap();
        v["0"][0]["bbox_visib"] = serde_json::json!([10, 10, -5, 3]);
        v.to_string()
    });
    assert!(
        e.contains("entry 0/0/bbox_visib") && e.contains("negative size"),
        "{e}"
    );
    let e = edit("outside", "scene_gt_info.json", &|t| {
        let mut v: serde_json::Value = serde_json::from_str(&t).unwrap();
        v["1"][0]["bbox_visib"] = serde_json::json!([600, 10, 100, 30]);
        v.to_string()
    });
    assert!(
        e.contains("entry 1/0/bbox_visib") && e.contains("outside the 640x480 image"),
        "{e}"
    );
    let e = edit("rot", "scene_gt.json", &|t| {
        let mut v: serde_json::Value = serde_json::from_str(&t).unwrap();
        v["0"][0]["cam_R_m2c"] = serde_json::json!([1, 0, 0]);
        v.to_string()
    });
    assert!(
        e.contains("entry 0/0/cam_R_m2c") && e.contains("expected 9"),
        "{e}"
    );
    // A missing scene file.
    let missing = Dataset::open(&good)
        .unwrap()
        .scene("test", 5)
        .unwrap_err()
        .to_string();
    assert!(
        missing.contains("000005") && missing.contains("scene_camera.json"),
        "{missing}"
    );
    assert!(Dataset::open(good.join("nope")).is_err());
}
