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
    // The smallest demo that still runs every part: one scene, 12 train views a model (the
    // database still picks 10), a 6-frame sequence.
    let out = posepipe(&[
        "demo",
        "--out",
        out_dir.to_str().unwrap(),
        "--scenes",
        "1",
        "--train-views",
        "12",
        "--sequence-frames",
        "6",
    ]);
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
        "The paper's protocol vs posepipe's defaults",
        "paper: FGR + ICP",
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

    // The paper's protocol: its budgets and rules in the run's config, its name in the metrics.
    let read = |p: &std::path::Path| std::fs::read_to_string(p).unwrap();
    let toml_of = |p: std::path::PathBuf| -> toml::Value { toml::from_str(&read(&p)).unwrap() };
    let paper = toml_of(out_dir.join("eval/paper-ransac/config.toml"));
    let (coarse, refine) = (&paper["coarse"], &paper["refine"]);
    assert_eq!(
        coarse["ransac"]["max_iterations"].as_integer(),
        Some(4_000_000)
    );
    assert_eq!(coarse["ransac"]["max_validation"].as_integer(), Some(500));
    assert_eq!(coarse["ransac"]["candidates"].as_integer(), Some(1));
    assert_eq!(coarse["fgr"]["iterations"].as_integer(), Some(100));
    assert_eq!(coarse["fgr"]["runs"].as_integer(), Some(1));
    assert_eq!(coarse["verify_below"].as_float(), Some(0.0));
    assert_eq!(coarse["color_weighted"].as_bool(), Some(false));
    assert_eq!(refine["turns"]["step_deg"].as_float(), Some(0.0));
    assert_eq!(refine["icp"]["method"].as_str(), Some("point-to-plane"));
    assert_eq!(refine["icp"]["max_correspondence_m"].as_float(), Some(0.01));
    let ours = toml_of(out_dir.join("eval/ransac/config.toml"));
    assert_eq!(ours["coarse"]["color_weighted"].as_bool(), Some(true));
    let metrics = |name: &str| -> serde_json::Value {
        serde_json::from_str(&read(&out_dir.join(format!("eval/{name}/metrics.json")))).unwrap()
    };
    assert_eq!(metrics("paper-fgr")["run"]["protocol"], "paper");
    assert_eq!(metrics("paper-fgr")["run"]["threads"], 1);
    // One thread or several, the same poses.
    assert_eq!(metrics("fgr-1-thread")["run"]["threads"], 1);
    assert_eq!(
        metrics("fgr-1-thread")["add_recall"],
        metrics("fgr")["add_recall"]
    );
    assert_eq!(metrics("fgr")["run"]["protocol"], "posepipe");
    // The paper's box test, recomputed from the boxes each row carries.
    let volume = |b: &serde_json::Value| -> f64 {
        (0..3)
            .map(|k| (b["max"][k].as_f64().unwrap() - b["min"][k].as_f64().unwrap()).max(0.0))
            .product()
    };
    let meet = |a: &serde_json::Value, b: &serde_json::Value| -> serde_json::Value {
        let f = |x: &serde_json::Value, k: usize| x[k].as_f64().unwrap();
        serde_json::json!({
            "min": (0..3).map(|k| f(&a["min"], k).max(f(&b["min"], k))).collect::<Vec<_>>(),
            "max": (0..3).map(|k| f(&a["max"], k).min(f(&b["max"], k))).collect::<Vec<_>>(),
        })
    };
    let mut checked = 0;
    for line in read(&out_dir.join("eval/ransac/objects.jsonl")).lines() {
        let row: serde_json::Value = serde_json::from_str(line).unwrap();
        let (est, gt) = (&row["box_est"], &row["box_gt"]);
        if est.is_null() || gt.is_null() {
            continue;
        }
        let i = volume(&meet(est, gt));
        let (iou, mir) = (i / (volume(est) + volume(gt) - i), i / volume(est));
        assert!((row["iou"].as_f64().unwrap() - iou).abs() < 1e-9, "{row}");
        assert!((row["mir"].as_f64().unwrap() - mir).abs() < 1e-9, "{row}");
        let fitness = row["inlier_ratio"].as_f64().unwrap();
        assert!(fitness > 0.0 && fitness <= 1.0, "{row}");
        assert!(row["inlier_rmse_m"].as_f64().unwrap() < 0.01, "{row}");
        checked += 1;
    }
    assert!(checked > 0);

    // --config's stage sections, flags over them; the paper's protocol refuses the processes.
    let data_dir = out_dir.join("synth");
    let data_arg = data_dir.to_str().unwrap();
    let db_path = out_dir.join("models.ppdb");
    let cfg_file = out_dir.join("stages.toml");
    std::fs::write(
        &cfg_file,
        "[coarse]\nmethod = \"fgr\"\n[coarse.fgr]\niterations = 40\n[refine.turns]\nstep_deg = 0.0\n",
    )
    .unwrap();
    for (flags, method) in [(&[][..], "fgr"), (&["--method", "ransac"][..], "ransac")] {
        let run_out = out_dir.join(format!("config-{method}"));
        let mut a = vec![
            "eval",
            "--dataset",
            data_arg,
            "--db",
            db_path.to_str().unwrap(),
            "--config",
            cfg_file.to_str().unwrap(),
            "--max-frames",
            "1",
            "--out",
            run_out.to_str().unwrap(),
        ];
        a.extend(flags);
        let out = posepipe(&a);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let used = toml_of(run_out.join("config.toml"));
        assert_eq!(used["coarse"]["method"].as_str(), Some(method));
        assert_eq!(used["coarse"]["fgr"]["iterations"].as_integer(), Some(40));
        assert_eq!(used["refine"]["turns"]["step_deg"].as_float(), Some(0.0));
        let m: serde_json::Value =
            serde_json::from_str(&read(&run_out.join("metrics.json"))).unwrap();
        assert_eq!(m["run"]["method"], method);
    }
    let out = posepipe(&[
        "eval",
        "--dataset",
        data_arg,
        "--db",
        db_path.to_str().unwrap(),
        "--protocol",
        "paper",
        "--processes",
        "--out",
        out_dir.join("paper-processes").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--protocol paper") && err.contains("--processes"),
        "{err}"
    );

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
    rerun_recordings_hold_every_frame_and_posed_object(&out_dir);
}

/// `.posepipe`, as the binary finds it.
fn install_home() -> std::path::PathBuf {
    std::env::var_os("POSEPIPE_HOME")
        .map(Into::into)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.posepipe"))
}

/// `rerun rrd ARGS` of the viewer deploy/setup.sh installs (its config, analytics included,
/// kept in `dir`), and the rows each entity's chunks hold, from `rrd print`'s summary lines
/// (`Chunk(..) with N rows (..) - /entity - data columns: [..]`).
#[cfg(feature = "rerun")]
fn rrd_entities(
    dir: &std::path::Path,
    rrd: &std::path::Path,
) -> std::collections::BTreeMap<String, (u64, String)> {
    let rerun = install_home().join("venv/bin/rerun");
    assert!(
        rerun.is_file(),
        "{} missing (run deploy/setup.sh)",
        rerun.display()
    );
    let run = |args: &[&str]| {
        let out = Command::new(&rerun)
            .args(args)
            .arg(rrd)
            .env("XDG_CONFIG_HOME", dir)
            .env("XDG_DATA_HOME", dir)
            .output()
            .expect("rerun runs");
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "rerun {args:?} {}: {text}",
            rrd.display()
        );
        text
    };
    let verified = run(&["rrd", "verify"]);
    assert!(verified.contains("verified without error"), "{verified}");
    let mut rows = std::collections::BTreeMap::new();
    for line in run(&["rrd", "print"]).lines() {
        let Some(rest) = line.strip_prefix("Chunk(") else {
            continue;
        };
        let n: u64 = rest
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{line}"));
        let mut parts = rest.split(" - ");
        let (entity, columns) = (parts.nth(1).unwrap(), parts.next().unwrap_or(""));
        let e: &mut (u64, String) = rows.entry(entity.to_string()).or_default();
        e.0 += n;
        e.1 += columns;
    }
    rows
}

/// The demo's one recording of its evaluations, and `eval --rerun`: a file `rerun rrd verify`
/// accepts, with an image, depth and boxes for every frame and, for every object the stages
/// registered, its crop, the chosen view under the estimated pose and under the true one.
#[cfg(feature = "rerun")]
fn rerun_recordings_hold_every_frame_and_posed_object(out_dir: &std::path::Path) {
    let rows = rrd_entities(out_dir, &out_dir.join("demo.rrd"));
    for run in [
        "paper-ransac",
        "ransac",
        "fgr",
        "ransac-detected",
        "sequence-tracked",
    ] {
        for e in [
            "world/camera/image",
            "world/camera/depth",
            "world/camera/image/boxes",
        ] {
            let path = format!("/{run}/{e}");
            assert!(rows.get(&path).is_some_and(|r| r.0 > 0), "{path}: {rows:?}");
        }
    }
    assert!(!rows.keys().any(|k| k.contains("1-thread")), "{rows:?}");

    let (data, db, clf) = (
        out_dir.join("synth"),
        out_dir.join("models.ppdb"),
        out_dir.join("classifier.json"),
    );
    let eval_out = out_dir.join("eval-rerun");
    let rrd = out_dir.join("run.rrd");
    let out = posepipe(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--db",
        db.to_str().unwrap(),
        "--classifier",
        clf.to_str().unwrap(),
        "--out",
        eval_out.to_str().unwrap(),
        "--rerun",
        rrd.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = rrd_entities(out_dir, &rrd);
    let objects: Vec<serde_json::Value> = std::fs::read_to_string(eval_out.join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let frames: std::collections::BTreeSet<u64> =
        objects.iter().map(|o| o["seq"].as_u64().unwrap()).collect();
    assert!(
        text.contains(&format!("rerun: {} frames written", frames.len())),
        "{text}"
    );
    let count = |e: &str| rows.get(e).map_or(0, |r| r.0);
    let columns = |e: &str| rows.get(e).map_or(String::new(), |r| r.1.clone());
    for e in [
        "/world/camera",
        "/world/camera/image",
        "/world/camera/depth",
        "/world/camera/image/boxes",
        "/world/camera/image/truth",
        "/plots/frame/classify_ms",
    ] {
        assert_eq!(count(e), frames.len() as u64, "{e}: {rows:?}");
    }
    assert!(
        columns("/world/camera/image").contains("EncodedImage:"),
        "{rows:?}"
    );
    assert!(
        columns("/world/camera/image/boxes").contains("Boxes2D:"),
        "{rows:?}"
    );
    // Per object index: every object of that index has its text and crop; every found one
    // its posed view; every annotated one its true pose.
    let mut by_index: std::collections::BTreeMap<u64, (u64, u64)> = Default::default();
    for o in &objects {
        let e = by_index
            .entry(o["obj_index"].as_u64().unwrap())
            .or_default();
        e.0 += 1;
        e.1 += (o["status"] == "found") as u64;
    }
    let found: u64 = by_index.values().map(|v| v.1).sum();
    assert!(found > 0, "{objects:?}");
    for (i, (n, found)) in by_index {
        let at = format!("/world/objects/{i}");
        assert_eq!(count(&at), n, "{at}: {rows:?}");
        assert_eq!(count(&format!("{at}/crop")), n, "{at}/crop: {rows:?}");
        assert_eq!(count(&format!("{at}/truth")), n, "{at}/truth: {rows:?}");
        assert_eq!(
            count(&format!("{at}/estimate")),
            found,
            "{at}/estimate: {rows:?}"
        );
        assert_eq!(count(&format!("{at}/estimate/view")), found, "{rows:?}");
        if found > 0 {
            assert!(
                columns(&format!("{at}/estimate")).contains("Transform3D:"),
                "{rows:?}"
            );
            assert!(
                columns(&format!("{at}/estimate/view")).contains("Points3D:"),
                "{rows:?}"
            );
            assert!(count(&format!("{at}/candidates/0")) > 0, "{rows:?}");
        }
    }
    a_live_run_is_recorded_as_it_goes(out_dir);
}

/// `launch --rerun`: a live run's published results with their frames, the newest shown and
/// every other frame counted as skipped.
#[cfg(feature = "rerun")]
fn a_live_run_is_recorded_as_it_goes(out_dir: &std::path::Path) {
    let cfg = out_dir.join("live.toml");
    let path = |p: &str| out_dir.join(p).display().to_string();
    std::fs::write(
        &cfg,
        format!(
            "run = \"rerun-live-{}\"\n[source]\ndataset = \"{}\"\nsplit = \"test\"\nfps = 5.0\n\
             [classifier]\nmodel = \"{}\"\n[coarse]\ndb = \"{}\"\nworkers = 1\n[sink]\nout = \"{}\"\n",
            std::process::id(),
            path("synth"),
            path("classifier.json"),
            path("models.ppdb"),
            path("live-sink"),
        ),
    )
    .unwrap();
    let rrd = out_dir.join("live.rrd");
    let out = posepipe(&[
        "launch",
        cfg.to_str().unwrap(),
        "--rerun",
        rrd.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // "rerun: N frames shown to FILE, M skipped to keep up (K without their image)"
    let line = err
        .lines()
        .find(|l| l.starts_with("rerun: "))
        .unwrap_or_else(|| panic!("{err}"));
    let number_before = |word: &str| -> u64 {
        let head = &line[..line.find(word).unwrap_or_else(|| panic!("{word}: {line}"))];
        let n = head.trim_end().rsplit([' ', '(']).next().unwrap();
        n.parse().unwrap_or_else(|_| panic!("{word}: {line}"))
    };
    let (shown, skipped, without_image) = (
        number_before(" frames shown"),
        number_before(" skipped to keep up"),
        number_before(" without their image"),
    );
    assert!(!line.contains("stopped before"), "{line}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("live-sink/summary.json")).unwrap(),
    )
    .unwrap();
    let frames = summary["frames_received"].as_u64().unwrap();
    assert_eq!(shown + skipped, frames, "{line}: {summary}");
    assert!(shown > 0 && without_image == 0, "{line}");
    let rows = rrd_entities(out_dir, &rrd);
    let count = |e: &str| rows.get(e).map_or(0, |r| r.0);
    assert_eq!(count("/world/camera/image"), shown, "{rows:?}");
    assert_eq!(count("/world/camera/image/boxes"), shown, "{rows:?}");
    assert!(
        rows.keys().any(|k| k.ends_with("/estimate/view")),
        "{rows:?}"
    );
    // The annotated boxes' true poses come with a dataset's frames.
    assert!(rows.keys().any(|k| k.ends_with("/truth/view")), "{rows:?}");
    assert_eq!(count("/world/camera/image/truth"), shown, "{rows:?}");
}

/// A build without Rerun refuses a recording, naming the feature.
#[cfg(not(feature = "rerun"))]
fn rerun_recordings_hold_every_frame_and_posed_object(out_dir: &std::path::Path) {
    let out = posepipe(&[
        "eval",
        "--dataset",
        out_dir.join("synth").to_str().unwrap(),
        "--db",
        out_dir.join("models.ppdb").to_str().unwrap(),
        "--out",
        out_dir.join("eval-rerun").to_str().unwrap(),
        "--rerun",
        out_dir.join("run.rrd").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--features posepipe-cli/rerun"),
        "{err}"
    );
    assert!(!out_dir.join("demo.rrd").exists());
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
fn absurd_config_values_are_refused_by_dry_run_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    for (section, line, needle) in [
        (
            "source",
            "fps = 1e-300",
            "source.fps must be in [0.001, 1000] or 0 (off), got 1e-300",
        ),
        (
            "refine.turns",
            "step_deg = 1e-9",
            "refine.turns.step_deg must be in [1, 180] or 0 (off)",
        ),
        (
            "coarse.ransac",
            "max_iterations = 9223372036854775807",
            "coarse.ransac.max_iterations must be in [1, 10000000]",
        ),
        (
            "coarse.ransac",
            "confidence = 2",
            "coarse.ransac.confidence must be in [0, 1], got 2",
        ),
        (
            "queues",
            "follow = { depth = 0, policy = \"block\" }",
            "queues.follow.depth must be in [1, 1024], got 0",
        ),
    ] {
        let path = dir.path().join("absurd.toml");
        std::fs::write(&path, format!("[{section}]\n{line}\n")).unwrap();
        let out = posepipe(&["launch", path.to_str().unwrap(), "--dry-run"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{line}: accepted");
        assert!(
            err.contains("absurd.toml") && err.contains(needle),
            "{line}: {err}"
        );
    }
}

#[test]
fn eval_refuses_flags_uw_scenes_data_cannot_use() {
    let dir = tempfile::tempdir().unwrap();
    let out = posepipe(&[
        "eval",
        "--dataset",
        dir.path().to_str().unwrap(),
        "--format",
        "uw-scenes",
        "--box-pixels",
        "--track",
        "--out",
        dir.path().join("out").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--track, --box-pixels not supported"), "{err}");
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
    let home = install_home();
    let ok = ["efficientnet-lite0", "efficientnet-lite0-int8"]
        .iter()
        .all(|m| home.join(format!("models/{m}.onnx")).exists());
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
fn uw_object_splits_its_videos_as_the_paper_measured_stage_one() {
    let Some(uw) = shared_data::file("uw") else {
        return;
    };
    if !models_installed() {
        return;
    }
    let guard = tempfile::Builder::new()
        .prefix("pp-cli-split-")
        .tempdir()
        .unwrap();
    let dir = guard.path().to_owned();
    let crops = uw.join("rgbd-cropped-dataset");
    let crops = crops.to_str().unwrap();
    // ACF: the two parts together are every view, once.
    let mut rows = Vec::new();
    for part in ["train", "test"] {
        let prefix = dir.join(part);
        let out = posepipe(&[
            "features",
            "--dataset",
            crops,
            "--split-protocol",
            "acf",
            "--part",
            part,
            "--out",
            prefix.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(prefix.with_extension("json")).unwrap())
                .unwrap();
        rows.push(meta["labels"].as_array().unwrap().len());
    }
    assert_eq!(rows[0] + rows[1], 10, "{rows:?}");
    assert!(
        rows[1] >= 4,
        "one run of each instance's three or two: {rows:?}"
    );
    // train-classifier trains on the train part and scores the test part.
    let out = posepipe(&[
        "train-classifier",
        "--dataset",
        crops,
        "--split-protocol",
        "acf",
        "--out",
        dir.join("acf.json").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("ACF test accuracy: "),
        "{text}"
    );
    assert!(text.contains(&format!("on {} boxes", rows[0])), "{text}");
    // The shared subset has only each instance's 30-degree video: LSO has nothing to test on.
    let out = posepipe(&[
        "features",
        "--dataset",
        crops,
        "--split-protocol",
        "lso",
        "--out",
        dir.join("lso").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("video 2") && err.contains("45-degree"),
        "{err}"
    );
    // Not UW RGB-D Object: refused.
    let scenes = uw.join("rgbd-scenes/table");
    let out = posepipe(&[
        "features",
        "--dataset",
        scenes.to_str().unwrap(),
        "--split-protocol",
        "lso",
        "--out",
        dir.join("scenes").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--split-protocol"),
        "{err}"
    );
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
    for backbone in ["efficientnet-lite0", "efficientnet-lite0-int8"] {
        std::fs::write(
            planted.join(format!("models/{backbone}.toml")),
            b"not = [toml",
        )
        .unwrap();
    }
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

mod overlay {
    use nalgebra::Matrix4;
    use posepipe_cli::eval::overlay::{write, Drawn};
    use posepipe_cloud::rgbd::{Intrinsics, RgbImage};

    #[test]
    fn a_box_in_front_of_the_camera_is_drawn_where_it_projects() {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 80.0,
            cy: 60.0,
        };
        let rgb = RgbImage {
            width: 160,
            height: 120,
            data: vec![[0, 0, 0]; 160 * 120],
        };
        let pose = Matrix4::new_translation(&nalgebra::Vector3::new(0.0, 0.0, 1.0));
        let dir = std::env::temp_dir().join(format!("pp-overlay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("o.png");
        let cube = ([-0.05, -0.05, -0.05], [0.1, 0.1, 0.1]);
        write(
            &path,
            &rgb,
            &k,
            &[Drawn {
                truth: Some((pose, cube.0, cube.1)),
                estimate: Some(((pose, cube.0, cube.1), vec![[0.0, 0.0, 0.0]])),
                good: true,
                label: String::new(),
            }],
        )
        .unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        // The model point at the optical centre, the front face's corner at 500*0.05/0.95 px.
        assert_eq!(img.get_pixel(80, 60).0, [40, 230, 60]);
        let corner = (80.0 - 500.0 * 0.05 / 0.95f64).round() as u32;
        let near = (corner - 1..=corner + 1).any(|x| img.get_pixel(x, 60).0[1] > 100);
        assert!(near, "no edge near x = {corner}");
        assert_eq!(img.get_pixel(5, 5).0, [0, 0, 0]);
        std::fs::remove_dir_all(&dir).ok();
    }
}

mod plots {
    use posepipe_cli::eval::plots::{font, pr_curves, stage_bars};
    use posepipe_eval::pr::PrPoint;
    use posepipe_eval::stats::Stats;

    #[test]
    fn plots_are_pngs_with_ink() {
        if let Err(e) = font() {
            // deploy/setup.sh installs the font; CI (POSEPIPE_REQUIRE_MODELS=1) must have it.
            assert!(
                std::env::var("POSEPIPE_REQUIRE_MODELS").as_deref() != Ok("1"),
                "{e}"
            );
            eprintln!("skipped: {e}");
            return;
        }
        let dir = std::env::temp_dir().join(format!("pp-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let curve = vec![
            PrPoint {
                threshold: 3.0,
                precision: 0.5,
                recall: 0.8,
            },
            PrPoint {
                threshold: 9.0,
                precision: 1.0,
                recall: 0.2,
            },
        ];
        pr_curves(&dir.join("pr.png"), "PR", &[("ransac".into(), curve)]).unwrap();
        let st = vec![
            ("classify".to_string(), Stats::of(&[4.0, 5.0, 9.0]).unwrap()),
            ("coarse".to_string(), Stats::of(&[20.0, 30.0]).unwrap()),
        ];
        stage_bars(&dir.join("bars.png"), "stages", &st).unwrap();
        for f in ["pr.png", "bars.png"] {
            let img = image::open(dir.join(f)).unwrap().to_rgb8();
            let dark = img
                .pixels()
                .filter(|p| p.0.iter().all(|c| *c < 100))
                .count();
            assert!(dark > 500, "{f}: {dark} dark pixels");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// Poses of one object in a BOP scene's `scene_gt.json`: image id -> camera_from_model
/// (row-major, metres).
fn scene_poses(path: &std::path::Path, obj: u64) -> std::collections::BTreeMap<u64, [f64; 16]> {
    let gt: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    gt.as_object()
        .unwrap()
        .iter()
        .map(|(im, list)| {
            let o = list
                .as_array()
                .unwrap()
                .iter()
                .find(|o| o["obj_id"].as_u64() == Some(obj))
                .unwrap();
            let r: Vec<f64> = o["cam_R_m2c"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let t: Vec<f64> = o["cam_t_m2c"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() / 1e3)
                .collect();
            let mut m = [0.0; 16];
            for row in 0..3 {
                m[row * 4..row * 4 + 3].copy_from_slice(&r[row * 3..row * 3 + 3]);
                m[row * 4 + 3] = t[row];
            }
            m[15] = 1.0;
            (im.parse().unwrap(), m)
        })
        .collect()
}

/// Rotation (degrees) and translation (metres) between two row-major poses.
fn pose_gap(a: &[f64; 16], b: &[f64; 16]) -> (f64, f64) {
    let ra = nalgebra::Matrix3::from_fn(|r, c| a[r * 4 + c]);
    let rb = nalgebra::Matrix3::from_fn(|r, c| b[r * 4 + c]);
    let cos = (((ra.transpose() * rb).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    let dt = (0..3)
        .map(|k| (a[k * 4 + 3] - b[k * 4 + 3]).powi(2))
        .sum::<f64>()
        .sqrt();
    (cos.acos().to_degrees(), dt)
}

#[test]
fn enroll_recovers_the_camera_motion_reads_no_other_pose_and_forget_undoes_it() {
    if !models_installed() {
        return;
    }
    let guard = tempfile::Builder::new()
        .prefix("pp-cli-enroll-")
        .tempdir()
        .unwrap();
    let dir = guard.path().to_owned();
    let data = dir.join("data");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_owned();
    let run = |args: &[&str]| {
        let out = posepipe(args);
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status.code(), text)
    };
    let (code, text) = run(&[
        "synth",
        "--out",
        &s(&data),
        "--train-views",
        "36",
        "--test-scenes",
        "1",
        "--frames-per-scene",
        "1",
    ]);
    assert_eq!(code, Some(0), "{text}");
    let (db, clf) = (dir.join("mine.ppdb"), dir.join("mine.json"));
    let enroll = |object: &str, name: &str, db: &std::path::Path, report: &std::path::Path| {
        run(&[
            "enroll",
            "--dataset",
            &s(&data),
            "--object",
            object,
            "--name",
            name,
            "--db",
            &s(db),
            "--classifier",
            &s(&clf),
            "--views",
            "6",
            "--max-frames",
            "24",
            "--gt-align",
            "--report",
            &s(report),
        ])
    };
    // A soda can: its shape repeats about its axis, only its print fixes the turn.
    let (code, text) = enroll("4", "my-can", &db, &dir.join("report-a"));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("`my-can` (id 4)"), "{text}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("report-a/report.json")).unwrap()).unwrap();
    assert!(dir.join("report-a/model.png").is_file());
    // Every registered frame's camera motion against the annotation it never read.
    let gt = scene_poses(&data.join("train/000004/scene_gt.json"), 4);
    let frames = report["report"]["frames"].as_array().unwrap();
    let mut registered = 0;
    for f in frames {
        let Some(pose) = f["camera_from_model"].as_array() else {
            continue;
        };
        let pose: Vec<f64> = pose.iter().map(|v| v.as_f64().unwrap()).collect();
        let im: u64 = f["label"]
            .as_str()
            .unwrap()
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        let (deg, m) = pose_gap(pose.as_slice().try_into().unwrap(), &gt[&im]);
        assert!(
            deg < 5.0 && m < 0.01,
            "image {im}: {deg:.1} deg {:.1} mm\n{text}",
            m * 1e3
        );
        registered += 1;
    }
    assert!(
        registered >= 20,
        "{registered} of {} frames registered\n{text}",
        frames.len()
    );
    assert_eq!(report["report"]["views"].as_array().unwrap().len(), 6);

    // Every other frame's annotated pose scrambled: the same database.
    let gt_path = data.join("train/000004/scene_gt.json");
    let original = std::fs::read(&gt_path).unwrap();
    let mut scrambled: serde_json::Value = serde_json::from_slice(&original).unwrap();
    for (im, list) in scrambled.as_object_mut().unwrap() {
        if im != "0" {
            for o in list.as_array_mut().unwrap() {
                o["cam_R_m2c"] = serde_json::json!([0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
                o["cam_t_m2c"] = serde_json::json!([123.0, -45.0, 2000.0]);
            }
        }
    }
    std::fs::write(&gt_path, serde_json::to_vec(&scrambled).unwrap()).unwrap();
    let other_db = dir.join("scrambled.ppdb");
    let (code, text) = run(&[
        "enroll",
        "--dataset",
        &s(&data),
        "--object",
        "4",
        "--name",
        "my-can",
        "--db",
        &s(&other_db),
        "--views",
        "6",
        "--max-frames",
        "24",
        "--gt-align",
        "--report",
        &s(&dir.join("report-b")),
    ]);
    assert_eq!(code, Some(0), "{text}");
    std::fs::write(&gt_path, &original).unwrap();
    assert!(
        std::fs::read(&db).unwrap() == std::fs::read(&other_db).unwrap(),
        "enrolling read an annotated pose other than the first frame's"
    );

    // A second object joins the database and the classifier; the first's features are kept.
    let (code, text) = enroll("6", "my-mug", &db, &dir.join("report-c"));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("2 classes"), "{text}");
    let model: serde_json::Value = serde_json::from_slice(&std::fs::read(&clf).unwrap()).unwrap();
    assert_eq!(model["labels"], serde_json::json!(["4", "6"]));
    // The same name again is refused before any work.
    let (code, text) = enroll("3", "my-mug", &db, &dir.join("report-d"));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("already has object 6 `my-mug`"), "{text}");

    // Forget: out of the database and the classifier; an unknown name is named.
    let (code, text) = run(&[
        "forget",
        "--db",
        &s(&db),
        "--name",
        "my-can",
        "--classifier",
        &s(&clf),
    ]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("has 1 objects"), "{text}");
    let model: serde_json::Value = serde_json::from_slice(&std::fs::read(&clf).unwrap()).unwrap();
    assert_eq!(model["labels"], serde_json::json!(["6"]));
    let (code, text) = run(&["forget", "--db", &s(&db), "--name", "nothing"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("no object named `nothing` (it has: my-mug)"),
        "{text}"
    );
    let (code, text) = run(&[
        "forget",
        "--db",
        &s(&db),
        "--name",
        "my-mug",
        "--classifier",
        &s(&clf),
    ]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("its only class"), "{text}");
}
