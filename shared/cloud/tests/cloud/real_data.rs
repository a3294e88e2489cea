//! Every real file in the shared data set reads with the counts its SOURCE.md/README.md states,
//! writes back exactly in every encoding, and the UW RGB-D frame becomes a sensible cloud.

use std::path::Path;

use posepipe_cloud::pcd::{self, PcdEncoding};
use posepipe_cloud::ply::{self, Mesh, PlyEncoding};
use posepipe_cloud::rgbd::{self, Intrinsics};
use posepipe_cloud::{read_cloud, shared_data, PointCloud};

/// (file, points, width, height, finite, fields) from `pcl/SOURCE.md`.
const PCL_FILES: &[(&str, usize, u32, u32, usize, &str)] = &[
    ("milk.pcd", 13704, 13704, 1, 13704, "x y z"),
    (
        "milk_cartoon_all_small_clorox.pcd",
        307200,
        640,
        480,
        241407,
        "x y z rgba",
    ),
    ("bunny.pcd", 397, 397, 1, 397, "x y z"),
    (
        "frame_20121214T142255.814212.pcd",
        307200,
        640,
        480,
        271575,
        "x y z rgba",
    ),
    (
        "frame_20121214T142256.068683.pcd",
        307200,
        640,
        480,
        271395,
        "x y z rgba",
    ),
    (
        "frame_20121214T142256.332395.pcd",
        307200,
        640,
        480,
        271328,
        "x y z rgba",
    ),
];

#[test]
fn pcl_files_match_source_md() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    for &(name, points, w, h, finite, fields) in PCL_FILES {
        let f = read_cloud(dir.join(name)).unwrap();
        assert_eq!(f.cloud.len(), points, "{name}");
        assert_eq!((f.cloud.width, f.cloud.height), (w, h), "{name}");
        assert_eq!(f.cloud.finite_count(), finite, "{name}");
        assert_eq!(f.fields.join(" "), fields, "{name}");
        assert_eq!(f.cloud.colors.is_some(), fields.contains("rgba"), "{name}");
    }
    let milk = read_cloud(dir.join("milk.pcd")).unwrap();
    assert_eq!(milk.encoding, "binary_compressed");
    let b = milk.cloud.bounding_box().unwrap();
    let e = b.extent();
    for (got, want) in e.iter().zip([0.154, 0.252, 0.177]) {
        assert!((got - want).abs() < 0.0015, "extent {e:?}");
    }
    assert!((b.min[2] - 0.714).abs() < 0.001 && (b.max[2] - 0.891).abs() < 0.001);
    let bunny = read_cloud(dir.join("bunny.pcd")).unwrap();
    assert_eq!(
        (bunny.encoding.as_str(), bunny.version.as_str()),
        ("ascii", ".5")
    );
}

#[test]
fn milk_is_a_subset_of_the_scene_at_identity() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let milk = read_cloud(dir.join("milk.pcd")).unwrap().cloud;
    let scene = read_cloud(dir.join("milk_cartoon_all_small_clorox.pcd"))
        .unwrap()
        .cloud;
    // SOURCE.md: the carton lies in pixel rows 55-232, cols 230-329.
    let mut region: Vec<[u32; 3]> = Vec::new();
    for row in 55..=232 {
        for col in 230..=329 {
            let p = scene.at(col, row).unwrap();
            if p[0].is_finite() {
                region.push(p.map(f32::to_bits));
            }
        }
    }
    region.sort_unstable();
    let found = milk
        .points
        .iter()
        .filter(|p| region.binary_search(&p.map(f32::to_bits)).is_ok())
        .count();
    assert_eq!(found, milk.len());
}

#[test]
fn open3d_fixtures_match_readme() {
    let Some(dir) = shared_data::file("open3d-fixtures") else {
        return;
    };
    let f = read_cloud(dir.join("milk_v5mm_normals_fpfh.pcd")).unwrap();
    assert_eq!(f.cloud.len(), 2581);
    assert_eq!(f.cloud.finite_count(), 2581);
    let d = f.cloud.descriptors.as_ref().unwrap();
    assert_eq!((d.name.as_str(), d.dim, d.rows()), ("fpfh", 33, 2581));
    // Open3D's FPFH rows are three 11-bin histograms: the point's own SPFH (sum 100) plus the
    // normalized weighted sum of its neighbours' (sum 100).
    for i in [0, 1000, 2580] {
        for part in d.row(i).chunks(11) {
            let s: f32 = part.iter().sum();
            assert!((s - 200.0).abs() < 1e-2, "row {i}: {s}");
        }
    }
    let normals = f.cloud.normals.as_ref().unwrap();
    assert!(normals
        .iter()
        .all(|n| ((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-4));
    let src = read_cloud(dir.join("icp_source.pcd")).unwrap().cloud;
    assert_eq!((src.len(), src.normals.is_some()), (2581, false));
    let tgt = read_cloud(dir.join("icp_target.pcd")).unwrap().cloud;
    assert_eq!((tgt.len(), tgt.normals.is_some()), (4509, true));
}

/// Equal channel by channel, NaN matching NaN.
fn assert_same(a: &PointCloud, b: &PointCloud, what: &str) {
    let same = |x: f32, y: f32| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
    assert_eq!((a.width, a.height), (b.width, b.height), "{what}");
    assert_eq!(a.points.len(), b.points.len(), "{what}");
    for (p, q) in a.points.iter().zip(&b.points) {
        assert!((0..3).all(|k| same(p[k], q[k])), "{what}: {p:?} vs {q:?}");
    }
    assert_eq!(a.normals.is_some(), b.normals.is_some(), "{what}");
    if let (Some(x), Some(y)) = (&a.normals, &b.normals) {
        assert!(
            x.iter()
                .zip(y)
                .all(|(p, q)| (0..3).all(|k| same(p[k], q[k]))),
            "{what}"
        );
    }
    assert_eq!(a.curvature, b.curvature, "{what}");
    assert_eq!(a.colors, b.colors, "{what}");
    assert_eq!(a.descriptors, b.descriptors, "{what}");
}

#[test]
fn pcd_roundtrip_is_exact_for_every_encoding() {
    let Some(dir) = shared_data::dir() else {
        eprintln!("skipping: no shared data");
        return;
    };
    let scene = pcd::read_pcd(dir.join("pcl/milk_cartoon_all_small_clorox.pcd"))
        .unwrap()
        .0;
    let mut fpfh = pcd::read_pcd(dir.join("open3d-fixtures/milk_v5mm_normals_fpfh.pcd"))
        .unwrap()
        .0;
    fpfh.curvature = Some((0..fpfh.len()).map(|i| i as f32 * 1e-3).collect());
    let tmp = tempdir();
    for (name, cloud) in [("scene", &scene), ("fpfh", &fpfh)] {
        for enc in [
            PcdEncoding::Ascii,
            PcdEncoding::Binary,
            PcdEncoding::BinaryCompressed,
        ] {
            let path = tmp.join(format!("{name}_{enc}.pcd"));
            pcd::write_pcd(&path, cloud, enc).unwrap();
            let (back, header) = pcd::read_pcd(&path).unwrap();
            assert_eq!(header.encoding, enc);
            assert_same(cloud, &back, &format!("{name} {enc}"));
        }
    }
}

#[test]
fn ply_roundtrip_is_exact_for_both_encodings() {
    let Some(path) = shared_data::file("open3d-fixtures/icp_target.pcd") else {
        return;
    };
    let mut cloud = pcd::read_pcd(path).unwrap().0;
    cloud.colors = Some(
        (0..cloud.len())
            .map(|i| [i as u8, (i >> 8) as u8, 7])
            .collect(),
    );
    let n = cloud.len() as u32;
    let mesh = Mesh {
        faces: (0..n - 3)
            .step_by(3)
            .map(|i| vec![i, i + 1, i + 2])
            .chain([vec![0, 1, 2, 3]])
            .collect(),
        vertices: cloud,
    };
    let tmp = tempdir();
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
        let path = tmp.join(format!("mesh_{enc}.ply"));
        ply::write_ply(&path, &mesh, enc).unwrap();
        let (back, header) = ply::read_ply(&path).unwrap();
        assert_eq!(header.encoding, enc);
        assert_same(&mesh.vertices, &back.vertices, &enc.to_string());
        assert_eq!(mesh.faces, back.faces);
    }
}

#[test]
fn uw_pngs_read_with_consistent_sizes() {
    let Some(dir) = shared_data::file("uw") else {
        return;
    };
    let mut frames = 0;
    let mut crops = 0;
    for entry in walk(&dir) {
        let name = entry.file_name().unwrap().to_string_lossy().to_string();
        if !name.ends_with(".png") {
            continue;
        }
        if name.ends_with("_depth.png") || name.ends_with("_depthcrop.png") {
            let d = rgbd::load_depth_png(&entry).unwrap();
            assert_eq!(d.data.len(), (d.width * d.height) as usize);
            assert!(d.data.iter().any(|&v| v > 0), "{name} has no depth");
            let rgb = entry.with_file_name(
                name.replace("_depth.png", ".png")
                    .replace("_depthcrop", "_crop"),
            );
            let c = rgbd::load_rgb(&rgb).unwrap();
            assert_eq!((c.width, c.height), (d.width, d.height), "{name}");
            if name.ends_with("_depth.png") {
                assert_eq!((d.width, d.height), (640, 480), "{name}");
                frames += 1;
            } else {
                crops += 1;
                let loc = std::fs::read_to_string(
                    entry.with_file_name(name.replace("_depthcrop.png", "_loc.txt")),
                )
                .unwrap();
                let (col, row) = loc.trim().split_once(',').unwrap();
                let (col, row): (u32, u32) = (col.parse().unwrap(), row.parse().unwrap());
                assert!(
                    col >= 1 && row >= 1 && col - 1 + d.width <= 640 && row - 1 + d.height <= 480,
                    "{name}"
                );
            }
        } else if !name.contains("mask") {
            rgbd::load_rgb(&entry).unwrap();
        } else {
            // 1-bit masks decode as 8-bit grey.
            rgbd::load_rgb(&entry).unwrap();
        }
    }
    // 5 scene frames + 11 uncropped object frames; 10 object crops.
    assert_eq!((frames, crops), (16, 10));
}

#[test]
fn uw_table_frame_becomes_a_cloud_with_a_flat_table() {
    let Some(dir) = shared_data::file("uw/rgbd-scenes/table/table_1") else {
        return;
    };
    let depth = rgbd::load_depth_png(dir.join("table_1_51_depth.png")).unwrap();
    let rgb = rgbd::load_rgb(dir.join("table_1_51.png")).unwrap();
    let cloud = rgbd::depth_to_cloud(&depth, Some(&rgb), &Intrinsics::UW_KINECT, 0.001).unwrap();
    assert_eq!((cloud.width, cloud.height, cloud.len()), (640, 480, 307200));
    assert_eq!(cloud.colors.as_ref().unwrap()[0], rgb.data[0]);
    // A patch of bare table top in front of the bowl, right of the stapler.
    let mut pts = Vec::new();
    for row in 325..365 {
        for col in 250..420 {
            let p = *cloud.at(col, row).unwrap();
            if p[2].is_finite() {
                pts.push(p.map(f64::from));
            }
        }
    }
    assert!(pts.len() > 5000, "{} table points", pts.len());
    let (normal, rms) = fit_plane(&pts);
    assert!(rms < 0.005, "table rms {rms} m");
    // The camera looks down at the table: its normal is mostly along the camera's y axis.
    assert!(normal[1].abs() > 0.5, "table normal {normal:?}");
    // Projection maps each point back onto its own pixel.
    let k = Intrinsics::UW_KINECT;
    let p = *cloud.at(300, 340).unwrap();
    let uv = k.project(p).unwrap();
    assert!((uv[0] - 300.0).abs() < 1e-3 && (uv[1] - 340.0).abs() < 1e-3);
}

/// Least-squares plane: normal is the eigenvector of the smallest eigenvalue of the covariance
/// (found by inverse power iteration on the 3x3 matrix); returns it and the RMS distance.
fn fit_plane(pts: &[[f64; 3]]) -> ([f64; 3], f64) {
    let n = pts.len() as f64;
    let mut c = [0.0; 3];
    for p in pts {
        for k in 0..3 {
            c[k] += p[k] / n;
        }
    }
    let mut m = [[0.0; 3]; 3];
    for p in pts {
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += (p[i] - c[i]) * (p[j] - c[j]) / n;
            }
        }
    }
    // Solve m x = v repeatedly (Cramer's rule) to converge onto the smallest eigenvector.
    let det = |a: &[[f64; 3]; 3]| {
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    };
    let d = det(&m);
    let mut v = [1.0, 1.0, 1.0];
    for _ in 0..50 {
        let mut x = [0.0; 3];
        for (k, xk) in x.iter_mut().enumerate() {
            let mut a = m;
            for r in 0..3 {
                a[r][k] = v[r];
            }
            *xk = det(&a) / d;
        }
        let norm = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        v = x.map(|e| e / norm);
    }
    let ss: f64 = pts
        .iter()
        .map(|p| ((p[0] - c[0]) * v[0] + (p[1] - c[1]) * v[1] + (p[2] - c[2]) * v[2]).powi(2))
        .sum();
    (v, (ss / n).sqrt())
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn tempdir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!(
        "posepipe-cloud-test-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}
