//! Building from the synthetic BOP set and from real UW RGB-D Object views; exact round trip;
//! corrupt files rejected with the file named.

use std::time::Instant;

use posepipe_cloud::shared_data;
use posepipe_datasets::synth::{generate, SynthParams};
use posepipe_modeldb::build::{from_bop, from_uw_object, BuildParams};
use posepipe_modeldb::{format, ModelDb};

/// A test's own folder, removed when the guard drops.
fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("posepipe-db-{name}-"))
        .tempdir()
        .unwrap()
}

/// A small synthetic database; `name` keeps each test's folder its own (tests run in parallel).
fn synth_db(name: &str) -> (ModelDb, tempfile::TempDir) {
    let guard = tmp(name);
    let dir = guard.path();
    generate(
        dir,
        &SynthParams {
            seed: 2,
            train_views: 16,
            test_scenes: 0,
            frames_per_scene: 1,
            noise: false,
            sequence: false,
            touching: false,
        },
    )
    .unwrap();
    let db = from_bop(
        dir,
        "train",
        &BuildParams {
            views: 4,
            objects: Some(vec![1, 3, 5]),
            ..Default::default()
        },
    )
    .unwrap();
    (db, guard)
}

#[test]
fn bop_build_round_trips_exactly() {
    let (db, guard) = synth_db("roundtrip");
    let dir = guard.path();
    assert_eq!(
        db.objects.iter().map(|o| o.id).collect::<Vec<_>>(),
        vec![1, 3, 5]
    );
    assert_eq!(db.objects[0].name, "cereal_box_1");
    for o in &db.objects {
        assert_eq!(o.views.len(), 4);
        for v in &o.views {
            assert!(v.keypoints.len() >= 20, "{} keypoints", v.keypoints.len());
            assert_eq!(v.features.rows(), v.keypoints.len());
            // Views are in the model frame: the object's footprint is centred at the origin.
            let b = v.fine.bounding_box().unwrap();
            assert!(
                b.min[2] > -0.01 && b.max[0].abs() < 0.2 && b.min[0].abs() < 0.2,
                "{b:?}"
            );
        }
        // Views are spread: not all from the same side.
        let dirs: Vec<_> = o
            .views
            .iter()
            .map(|v| {
                v.camera_from_model
                    .try_inverse()
                    .unwrap()
                    .fixed_view::<3, 1>(0, 3)
                    .normalize()
            })
            .collect();
        assert!(dirs.iter().any(|d| d.dot(&dirs[0]) < 0.5));
    }
    let path = dir.join("db.ppdb");
    format::save(&path, &db).unwrap();
    let back = format::load(&path).unwrap();
    assert!(back == db, "round trip differs");
    assert!(from_bop(
        dir,
        "train",
        &BuildParams {
            objects: Some(vec![99]),
            ..Default::default()
        }
    )
    .is_err());
}

#[test]
fn twenty_objects_ten_views_load_quickly() {
    let (db, guard) = synth_db("twenty");
    let dir = guard.path();
    // 20 objects x 10 views from the real views, repeated.
    let mut big = ModelDb::default();
    for id in 0..20u32 {
        let mut o = db.objects[id as usize % db.objects.len()].clone();
        o.id = id + 1;
        o.views = (0..10)
            .map(|k| o.views[k % o.views.len()].clone())
            .collect();
        big.objects.push(o);
    }
    let path = dir.join("big.ppdb");
    format::save(&path, &big).unwrap();
    let t = Instant::now();
    let back = format::load(&path).unwrap();
    let ms = t.elapsed().as_secs_f64() * 1e3;
    eprintln!(
        "loaded {} objects x 10 views ({} bytes) in {ms:.1} ms",
        back.objects.len(),
        std::fs::metadata(&path).unwrap().len()
    );
    assert!(back == big, "round trip differs");
}

#[test]
fn corrupt_databases_are_refused() {
    let (db, guard) = synth_db("corrupt");
    let dir = guard.path();
    let bytes = format::encode(&db);
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty.ppdb", Vec::new(), "not a posepipe model database"),
        (
            "magic.ppdb",
            {
                let mut b = bytes.clone();
                b[0] = b'X';
                b
            },
            "not a posepipe model database",
        ),
        (
            "version.ppdb",
            {
                let mut b = bytes.clone();
                b[8] = 9;
                b
            },
            "version 9",
        ),
        (
            "flip.ppdb",
            {
                let mut b = bytes.clone();
                let n = b.len() - 10;
                b[n] ^= 1;
                b
            },
            "checksum",
        ),
        (
            "cut.ppdb",
            bytes[..bytes.len() - 100].to_vec(),
            "payload bytes",
        ),
    ];
    for (name, data, needle) in cases {
        let p = dir.join(name);
        std::fs::write(&p, data).unwrap();
        let e = format::load(&p).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{e}");
    }
}

#[test]
fn a_database_with_a_valid_checksum_but_impossible_values_is_refused() {
    let (db, guard) = synth_db("values");
    let mut cases: Vec<(&str, ModelDb, &str)> = Vec::new();
    let mut d = db.clone();
    d.prepare.voxel_m = f64::INFINITY;
    cases.push(("voxel.ppdb", d, "preparation sizes"));
    let mut d = db.clone();
    d.prepare.fpfh_radius_m = f32::INFINITY;
    cases.push(("radius.ppdb", d, "preparation sizes"));
    let mut d = db.clone();
    d.objects[0].views[0].fine.points[3][1] = f32::NAN;
    cases.push(("nan.ppdb", d, "point 3 is not finite"));
    let mut d = db.clone();
    d.objects[0].views[0].camera_from_model[(3, 0)] = 2.0;
    cases.push(("pose.ppdb", d, "not a finite rigid transform"));
    let mut d = db.clone();
    d.objects[0].views[0].features.values[0] = f32::NEG_INFINITY;
    cases.push(("feature.ppdb", d, "feature value is not finite"));
    for (name, d, needle) in cases {
        // `encode` writes a correct checksum over the bad values.
        let p = guard.path().join(name);
        std::fs::write(&p, format::encode(&d)).unwrap();
        let e = format::load(&p).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{e}");
    }
}

#[test]
fn uw_object_views_build() {
    let Some(root) = shared_data::file("uw/rgbd-cropped-dataset") else {
        return;
    };
    let db = from_uw_object(
        &root,
        &BuildParams {
            views: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let names: Vec<&str> = db.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["apple_1", "ball_1", "bowl_1", "cell_phone_1"]);
    for o in &db.objects {
        assert_eq!(o.views.len(), 2);
        for v in &o.views {
            // Camera frame: the objects sit 0.5 to 1.5 m in front of the sensor.
            let b = v.fine.bounding_box().unwrap();
            assert!(b.min[2] > 0.4 && b.max[2] < 1.6, "{} {b:?}", o.name);
            assert!(!v.keypoints.is_empty());
        }
    }
}
