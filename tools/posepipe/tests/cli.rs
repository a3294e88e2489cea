//! The `posepipe` binary as a user runs it.

use std::process::Command;

use posepipe_cloud::shared_data;

fn posepipe(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_posepipe"))
        .args(args)
        .output()
        .expect("posepipe runs")
}

#[test]
fn info_reports_real_files_and_fails_on_bad_ones() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let scene = dir.join("milk_cartoon_all_small_clorox.pcd");
    let out = posepipe(&["info", "--json", scene.to_str().unwrap()]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["points"], 307200);
    assert_eq!(v["finite_points"], 241407);
    assert_eq!(
        (v["width"].clone(), v["height"].clone()),
        (640.into(), 480.into())
    );
    assert_eq!(v["encoding"], "binary_compressed");
    let z_min = v["bbox_m"][0][2].as_f64().unwrap();
    assert!((z_min - 0.50).abs() < 0.01, "{z_min}");

    // A bad file among good ones: the good one is still reported, the status is non-zero and
    // the reason is one line naming the file.
    let bad = dir.join("SOURCE.md");
    let out = posepipe(&["info", scene.to_str().unwrap(), bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("640 x 480, organized"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("SOURCE.md") && err.contains("not a PCD or PLY"),
        "{err}"
    );
}

#[test]
fn demo_runs_stages_two_and_three_on_generated_data() {
    let guard = tempfile::Builder::new()
        .prefix("posepipe-demo-")
        .tempdir()
        .unwrap();
    let out_dir = guard.path().to_owned();
    let out = posepipe(&["demo", "--out", out_dir.to_str().unwrap(), "--scenes", "1"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for needle in [
        "database: 12 objects x 10 views",
        "objects evaluated",
        "instance accuracy",
        "pose recall: ADD(-S)",
        "PR AUC",
        "time per stage",
        "FPS: classify",
        "RANSAC vs FGR",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    assert!(
        out_dir.join("synth/models/models_info.json").exists()
            && out_dir.join("models.ppdb").exists()
    );
    for method in ["ransac", "fgr"] {
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out_dir.join(format!("eval/{method}/metrics.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(m["run"]["method"], method);
        assert!(m["objects"].as_u64().unwrap() > 0, "{m}");
        assert!(out_dir.join(format!("eval/{method}/report.md")).exists());
    }

    // Bad inputs to eval: one line naming what is wrong, nothing written over.
    let data = out_dir.join("synth");
    let (data, db) = (data.to_str().unwrap(), out_dir.join("models.ppdb"));
    let eval_out = out_dir.join("bad-eval");
    let missing_db = out_dir.join("nope.ppdb");
    let out = posepipe(&[
        "eval",
        "--dataset",
        data,
        "--db",
        missing_db.to_str().unwrap(),
        "--out",
        eval_out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("nope.ppdb") && err.contains("build-db"),
        "{err}"
    );
    let results = out_dir.join("eval/ransac/results.jsonl");
    let mut text = std::fs::read_to_string(&results).unwrap();
    text.push_str("{\"seq\": \"x\"}\n");
    let corrupt = out_dir.join("corrupt.jsonl");
    std::fs::write(&corrupt, &text).unwrap();
    let out = posepipe(&[
        "eval",
        "--dataset",
        data,
        "--db",
        db.to_str().unwrap(),
        "--results",
        corrupt.to_str().unwrap(),
        "--out",
        eval_out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    let line = text.lines().count();
    assert!(
        !out.status.success()
            && err.contains("corrupt.jsonl")
            && err.contains(&format!("line {line}")),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn register_finds_the_milk_carton_in_the_scene() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let (milk, scene) = (
        dir.join("milk.pcd"),
        dir.join("milk_cartoon_all_small_clorox.pcd"),
    );
    let (milk, scene) = (milk.to_str().unwrap(), scene.to_str().unwrap());
    for method in ["ransac", "fgr"] {
        let out = posepipe(&[
            "register", "--source", milk, "--source", milk, "--target", scene, "--method", method,
            "--seed", "3", "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        // milk.pcd sits at the identity pose in the scene.
        let t = &v["transformation"];
        for r in 0..4 {
            for c in 0..4 {
                let want = if r == c { 1.0 } else { 0.0 };
                assert!(
                    (t[r][c].as_f64().unwrap() - want).abs() < 0.01,
                    "{method}: {t}"
                );
            }
        }
        assert_eq!(v["views"].as_array().unwrap().len(), 2);
        assert!(v["best_view"].as_u64().unwrap() < 2);
        assert!(v["inliers"].as_u64().unwrap() >= 3);
        for k in [
            "downsample",
            "normals",
            "fpfh",
            "matching",
            "coarse",
            "icp",
            "total",
        ] {
            assert!(v["timings_ms"][k].as_f64().unwrap() >= 0.0, "{k}");
        }
    }
    // ICP alone from a given start: 1 cm off along x.
    let init: Vec<String> = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
        .iter()
        .enumerate()
        .map(|(i, v)| if i == 3 { "0.01".into() } else { v.to_string() })
        .collect();
    let mut args = vec![
        "register",
        "--source",
        milk,
        "--target",
        scene,
        "--method",
        "none",
        "--max-corr",
        "0.03",
        "--json",
        "--init",
    ];
    args.extend(init.iter().map(String::as_str));
    let out = posepipe(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        v["transformation"][0][3].as_f64().unwrap().abs() < 0.002,
        "{}",
        v["transformation"]
    );
}

#[test]
fn register_reports_bad_input() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let out = posepipe(&[
        "register",
        "--source",
        dir.join("SOURCE.md").to_str().unwrap(),
        "--target",
        dir.join("milk.pcd").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("SOURCE.md") && err.contains("not a PCD or PLY"),
        "{err}"
    );
}

#[test]
fn synth_then_build_db_and_their_errors() {
    let guard = tempfile::Builder::new()
        .prefix("posepipe-cli-synth-")
        .tempdir()
        .unwrap();
    let dir = guard.path().to_owned();
    let data = dir.join("data");
    let out = posepipe(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--train-views",
        "8",
        "--test-scenes",
        "1",
        "--frames-per-scene",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("12 objects, 96 train and 1 test images"));
    let db = dir.join("db.ppdb");
    let out = posepipe(&[
        "build-db",
        "--dataset",
        data.to_str().unwrap(),
        "--views",
        "3",
        "--objects",
        "2,4",
        "--out",
        db.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 objects, 6 views"));
    // Errors: one line, naming what is wrong.
    for (args, needle) in [
        (
            vec![
                "build-db",
                "--dataset",
                data.to_str().unwrap(),
                "--views",
                "0",
                "--out",
                db.to_str().unwrap(),
            ],
            "--views must be at least 1",
        ),
        (
            vec![
                "build-db",
                "--dataset",
                data.to_str().unwrap(),
                "--objects",
                "99",
                "--out",
                db.to_str().unwrap(),
            ],
            "object 99",
        ),
        (
            vec![
                "synth",
                "--out",
                dir.join("x").to_str().unwrap(),
                "--train-views",
                "0",
                "--test-scenes",
                "0",
            ],
            "nothing to generate",
        ),
    ] {
        let out = posepipe(&args);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(needle) && err.trim().lines().count() == 1,
            "{err}"
        );
    }
}

/// The models deploy/setup.sh installs, or None (skip) unless POSEPIPE_REQUIRE_MODELS=1.
fn models_installed() -> bool {
    let home = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.posepipe");
    let home = std::env::var_os("POSEPIPE_HOME")
        .map(Into::into)
        .unwrap_or(home);
    let ok = home.join("models/efficientnet-lite0.onnx").exists();
    if !ok && std::env::var("POSEPIPE_REQUIRE_MODELS").as_deref() == Ok("1") {
        panic!(
            "models missing under {} (run deploy/setup.sh)",
            home.display()
        );
    }
    if !ok {
        eprintln!("skipping: no models (run deploy/setup.sh)");
    }
    ok
}

#[test]
fn train_classifier_then_classify_real_uw_crops() {
    let Some(uw) = shared_data::file("uw") else {
        return;
    };
    if !models_installed() {
        return;
    }
    let guard = tempfile::Builder::new()
        .prefix("pp-cli-clf-")
        .tempdir()
        .unwrap();
    let dir = guard.path().to_owned();
    let clf = dir.join("uw.clf.json");
    let crops = uw.join("rgbd-cropped-dataset");
    let out = posepipe(&[
        "train-classifier",
        "--dataset",
        crops.to_str().unwrap(),
        "--holdout-per-label",
        "1",
        "--out",
        clf.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("4 classes on 6 boxes"), "{stdout}");
    assert!(stdout.contains("held-out accuracy: "), "{stdout}");

    // One good box and two bad ones: the good one is classified, the bad ones get their own
    // error, the exit status says something failed.
    let apple = crops.join("apple/apple_1/apple_1_1_1_crop.png");
    let out = posepipe(&[
        "classify",
        "--classifier",
        clf.to_str().unwrap(),
        apple.to_str().unwrap(),
        "--box",
        "0,0,40,40",
        "--box",
        "0,0,0,5",
        "--box",
        "70,70,40,40",
        "--json",
    ]);
    assert!(!out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let boxes = v["boxes"].as_array().unwrap();
    assert_eq!(boxes.len(), 3);
    assert_eq!(boxes[0]["classes"].as_array().unwrap().len(), 3);
    assert!(boxes[1]["error"].as_str().unwrap().contains("no area"));
    assert!(boxes[2]["error"].as_str().unwrap().contains("not inside"));

    // The whole crop: the instance it is a view of.
    let out = posepipe(&[
        "classify",
        "--classifier",
        clf.to_str().unwrap(),
        apple.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["boxes"][0]["classes"][0]["label"], "apple_1");

    // Run from inside a folder with a planted `.posepipe` (a broken runtime library and
    // backbone): the install's own are used, never the working directory's.
    let planted = dir.join("dataset/.posepipe");
    std::fs::create_dir_all(planted.join("lib")).unwrap();
    std::fs::create_dir_all(planted.join("models")).unwrap();
    std::fs::write(
        planted.join("lib/libonnxruntime.so.1.31.1"),
        b"not a library",
    )
    .unwrap();
    std::fs::write(
        planted.join("models/efficientnet-lite0.toml"),
        b"not = [toml",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_posepipe"))
        .args(["classify", "--classifier"])
        .arg(&clf)
        .arg(&apple)
        .arg("--json")
        .current_dir(dir.join("dataset"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Bad files: a corrupt classifier, a grey image.
    std::fs::write(dir.join("bad.json"), b"[1, 2").unwrap();
    let out = posepipe(&[
        "classify",
        "--classifier",
        dir.join("bad.json").to_str().unwrap(),
        apple.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.json"));
    let mask = crops.join("apple/apple_1/apple_1_1_1_maskcrop.png");
    let out = posepipe(&[
        "classify",
        "--classifier",
        clf.to_str().unwrap(),
        mask.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("maskcrop.png") && err.contains("RGB"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
