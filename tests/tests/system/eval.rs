//! `posepipe eval`: the in-process run, the process pipeline (launch + sink) and re-scoring
//! the sink's results give the same metrics on the same data; the UW RGB-D Scenes mode scores
//! stage 1 on real frames and says there are no pose metrics.

use std::path::{Path, PathBuf};
use std::process::Command;

use posepipe_system_tests::*;
use serde_json::Value;

fn eval(out: &str, extra: &[&str]) -> (PathBuf, String) {
    let f = fixture();
    let dir = f.dir.join(out);
    let mut cmd = eval_command(&f.dir.join("synth"), &dir);
    let stdout = assert_success(&cmd.args(extra).output().unwrap());
    (dir, stdout)
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The same evaluation in this process (with `inprocess_extra` too), through the processes and
/// re-scored from the sink's results; asserts their metrics agree and returns their folders and
/// what the in-process run printed.
fn three_ways(name: &str, extra: &[&str], inprocess_extra: &[&str]) -> ([PathBuf; 3], String) {
    let (a, printed) = eval(
        &format!("{name}-inprocess"),
        &[extra, inprocess_extra].concat(),
    );
    let processes = [extra, &["--processes", "--workers", "2"]].concat();
    let b = eval(&format!("{name}-processes"), &processes).0;
    let results = b.join("pipeline/results.jsonl");
    let rescored = [extra, &["--results", results.to_str().unwrap()]].concat();
    let c = eval(&format!("{name}-rescored"), &rescored).0;
    let m = |d: &Path| json(&d.join("metrics.json"));
    assert_eq!(quality(&m(&a)), quality(&m(&b)));
    assert_eq!(quality(&m(&b)), quality(&m(&c)));
    let rows = |d: &Path| std::fs::read_to_string(d.join("objects.jsonl")).unwrap();
    assert_eq!(rows(&a), rows(&b), "per-object poses and errors differ");
    ([a, b, c], printed)
}

/// metrics.json without what depends on timing and on how the run was made.
fn quality(metrics: &Value) -> Value {
    let mut m = metrics.clone();
    for k in ["run", "fps", "fps_end_to_end", "stage_ms"] {
        m.as_object_mut().unwrap().remove(k);
    }
    m
}

#[test]
fn in_process_and_multi_process_runs_give_the_same_metrics() {
    let ([a, b, _], printed) = three_ways("eval", &[], &["--overlays", "1"]);
    let (ma, mb) = (json(&a.join("metrics.json")), json(&b.join("metrics.json")));
    assert_eq!(ma["run"]["mode"], "in-process");
    assert_eq!(mb["run"]["mode"], "processes");

    // The keys, with values a working pipeline gives on this data.
    let n = ma["objects"].as_u64().unwrap();
    assert!(n >= 8, "{ma}");
    for k in [
        "accuracy",
        "auc",
        "inlier_ratio",
        "rmse",
        "add_recall",
        "mssd_recall",
        "mspd_recall",
        "rotation_error_deg_median",
        "translation_error_mm_median",
    ] {
        let v = ma[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing: {ma}"));
        assert!(v.is_finite() && v >= 0.0, "{k} = {v}");
    }
    for k in [
        "accuracy",
        "auc",
        "inlier_ratio",
        "add_recall",
        "mssd_recall",
        "mspd_recall",
    ] {
        assert!(ma[k].as_f64().unwrap() <= 1.0, "{k}: {ma}");
    }
    assert!(ma["found"].as_u64().unwrap() * 2 >= n, "{ma}");
    assert!(ma["adds_recall"].as_f64().unwrap() >= 0.3, "{ma}");
    assert!(
        ma["rmse"].as_f64().unwrap() < 0.01,
        "coarse RMSE within the 1 cm inlier distance"
    );
    for k in ["classify", "prepare", "coarse", "icp"] {
        assert!(
            ma["stage_ms"][k]["mean"].as_f64().unwrap() > 0.0,
            "{k}: {ma}"
        );
    }
    for k in ["classify", "coarse_icp", "one_target", "frames"] {
        assert!(ma["fps"][k].as_f64().unwrap() > 0.0, "{k}: {ma}");
    }
    // The per-scene table covers every object once.
    let per_scene: u64 = ma["classification"]["per_scene"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c["total"].as_u64().unwrap())
        .sum();
    assert_eq!(per_scene, n);
    // The synthetic set names its 12 instances; the report shows them.
    let names = ma["instance_names"].as_object().unwrap();
    assert_eq!(names.len(), 12, "{ma}");
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(
        report.contains("| instance classification accuracy |"),
        "{report}"
    );
    let (k, _) = ma["classification"]["per_instance"]
        .as_object()
        .unwrap()
        .iter()
        .next()
        .unwrap();
    let name = names[k].as_str().unwrap();
    assert!(report.contains(&format!("| {k} ({name}) |")), "{report}");
    assert!(printed.contains("pose recall: ADD(-S)"), "{printed}");
    for png in ["pr_curve.png", "stage_ms.png"] {
        assert!(report.contains(png), "{png} not in the report");
        let img = image_size(&a.join(png));
        assert!(img.0 >= 400 && img.1 >= 300, "{png}: {img:?}");
    }
    let overlays: Vec<_> = std::fs::read_dir(a.join("overlays")).unwrap().collect();
    assert_eq!(overlays.len(), 1);
}

/// Width and height from a PNG's IHDR.
fn image_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[1..4], b"PNG", "{}", path.display());
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

#[test]
fn uw_scenes_scores_stage_one_per_instance_and_says_there_are_no_poses() {
    let Some(table) = posepipe_cloud::shared_data::file("uw/rgbd-scenes/table") else {
        return;
    };
    let Some(_) = fixture().classifier else {
        eprintln!("skipped: no models installed (run deploy/setup.sh)");
        return;
    };
    let dir = fixture().dir.join("uw");
    std::fs::create_dir_all(&dir).unwrap();
    // Train on the frames up to 51 (3 with images: 5, 30, 51), test on the later ones (110).
    assert_success(
        &Command::new(bin("posepipe"))
            .args([
                "train-classifier",
                "--format",
                "uw-scenes",
                "--frames",
                "1-51",
                "--dataset",
            ])
            .arg(&table)
            .arg("--out")
            .arg(dir.join("uw.json"))
            .output()
            .unwrap(),
    );
    // `posepipe eval` of the later frames with `extra` arguments into `dir/out`.
    let uw_eval = |extra: &[&str], out: &str| {
        assert_success(
            &Command::new(bin("posepipe"))
                .args(["eval", "--format", "uw-scenes", "--frames", "52-125"])
                .args(extra)
                .arg("--dataset")
                .arg(&table)
                .arg("--classifier")
                .arg(dir.join("uw.json"))
                .arg("--out")
                .arg(dir.join(out))
                .output()
                .unwrap(),
        )
    };
    let printed = uw_eval(&[], "eval");
    let m = json(&dir.join("eval/metrics.json"));
    // Frame 110 holds one box of each of the 8 instances of table_1.
    assert_eq!(m["objects"], 8, "{m}");
    let per_instance = m["classification"]["per_instance"].as_object().unwrap();
    assert_eq!(per_instance.len(), 8, "{m}");
    assert!(per_instance.contains_key("coffee_mug_4") && per_instance.contains_key("soda_can_4"));
    let correct: u64 = per_instance
        .values()
        .map(|c| c["correct"].as_u64().unwrap())
        .sum();
    assert_eq!(m["classification"]["overall"]["correct"], correct);
    assert!(
        m["accuracy"].as_f64().unwrap() >= 0.75,
        "real held-out frame: {m}"
    );
    for k in [
        "auc",
        "add_recall",
        "mssd_recall",
        "rotation_error_deg_median",
    ] {
        assert!(m[k].is_null(), "{k} should be absent: {m}");
    }
    assert!(printed.contains("no ground-truth poses"), "{printed}");
    let rows = std::fs::read_to_string(dir.join("eval/objects.jsonl")).unwrap();
    assert_eq!(rows.lines().count(), 8);
    // The same frame with boxes from the depth image: detection against the annotated boxes,
    // stage 1 on the matched ones.
    let printed = uw_eval(&["--boxes", "detected"], "eval-detected");
    let d = json(&dir.join("eval-detected/metrics.json"));
    assert_eq!(
        (d["objects"].as_u64(), d["run"]["boxes"].as_str()),
        (Some(8), Some("detected")),
        "{d}"
    );
    let (precision, recall) = (
        d["detection_precision"].as_f64().unwrap(),
        d["detection_recall"].as_f64().unwrap(),
    );
    // Measured: 7 of the 8 boxes found among 12 proposals (the rest are real unlabelled things).
    assert!(recall >= 0.75 && precision >= 0.5, "{d}");
    let matched = (recall * 8.0).round() as u64;
    assert_eq!(
        d["classification"]["overall"]["total"], matched,
        "accuracy over the matched: {d}"
    );
    assert!(d["accuracy"].as_f64().unwrap() >= 0.75, "{d}");
    assert!(
        printed.contains("matched to the annotated boxes"),
        "{printed}"
    );
    // One row per annotated box (its proposal or none), one per unmatched proposal.
    let rows: Vec<Value> = std::fs::read_to_string(dir.join("eval-detected/objects.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.iter().filter(|r| !r["truth"].is_null()).count(), 8);
    assert_eq!(
        rows.iter().filter(|r| r["truth"].is_null()).count() as f64,
        (matched as f64 / precision).round() - matched as f64
    );
}

/// (seq, object) -> (state, status, pose) of a results.jsonl: what the records decided.
fn decisions(path: &Path) -> std::collections::BTreeMap<(u64, u64), (Value, Value, Value)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            (
                (v["seq"].as_u64().unwrap(), v["obj_index"].as_u64().unwrap()),
                (
                    v["state"].clone(),
                    v["status"].clone(),
                    v["camera_from_model"].clone(),
                ),
            )
        })
        .collect()
}

#[test]
fn a_cadence_gives_the_same_records_in_process_and_through_the_processes() {
    let ([a, b, _], _) = three_ways("cadence", &["--every-n-frames", "2"], &[]);
    let da = decisions(&a.join("results.jsonl"));
    assert_eq!(
        da,
        decisions(&b.join("pipeline/results.jsonl")),
        "records differ"
    );
    let skipped = da
        .values()
        .filter(|(state, _, _)| state == "skipped_cadence")
        .count();
    let dispatched = da.values().filter(|(s, _, _)| s == "dispatched").count();
    assert!(skipped > 0 && dispatched > 0, "{da:?}");
}

#[test]
fn the_pipeline_refines_every_candidate_and_gives_registers_pose() {
    use posepipe_modeldb::PreparedViews;
    use posepipe_pipeline::frame_source::{read_frame, Replay};
    use posepipe_registration::global::RansacParams;
    use posepipe_registration::icp::IcpParams;
    use posepipe_registration::pipeline::{prepare, register_views, Coarse, RegisterParams};
    use posepipe_registration::transform::to_row_major;
    use posepipe_registration::turns::TurnParams;
    use posepipe_stages::crop::{box_cloud, cloud_of};

    let f = fixture();
    let (dir, _) = eval("candidates", &["--max-frames", "1"]);
    let records = decisions(&dir.join("results.jsonl"));
    let lines: Vec<Value> = std::fs::read_to_string(dir.join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // The frame again, and stages 2 + 3 in one library call per object, as `posepipe register`.
    let mut cfg = posepipe_config::Config::default();
    cfg.source.dataset = f.dir.join("synth");
    let replay = Replay::open(&cfg).unwrap();
    let mut payload = Vec::new();
    let h = read_frame(0, replay.frames()[0], &mut payload).unwrap();
    let (rgb, depth) = payload.split_at(h.width as usize * h.height as usize * 3);
    let views = PreparedViews::load(f.dir.join("models.ppdb")).unwrap();
    let params = RegisterParams {
        coarse: Coarse::Ransac(RansacParams::default()),
        icp: Some(IcpParams::default()),
        mutual: true,
        color_weighted: true,
        turns: TurnParams::default(),
    };
    let (mut compared, mut several) = (0, 0);
    for l in lines.iter().filter(|l| l["status"] == "found") {
        let i = l["obj_index"].as_u64().unwrap() as usize;
        let obj = l["obj_id"].as_u64().unwrap() as u32;
        let points = box_cloud(&h, rgb, depth, h.objects()[i].bbox);
        let crop = prepare(&cloud_of(&points), &views.prepare).unwrap();
        let r = register_views(views.views(obj).unwrap(), &crop, &params).unwrap();
        let best = r.best_view.expect("the library finds it too");
        assert_eq!(l["view"].as_u64().unwrap() as usize, best, "{l}");
        let pose = to_row_major(&r.views[best].target_from_source);
        let got: Vec<f64> = serde_json::from_value(l["camera_from_model"].clone()).unwrap();
        for (a, b) in got.iter().zip(pose) {
            assert!((a - b).abs() < 1e-9, "object {i}: {got:?} vs {pose:?}");
        }
        compared += 1;
        several += (l["candidates"].as_u64().unwrap() > 1) as usize;
    }
    assert!(compared > 0 && several > 0, "{records:?}");
}

#[test]
fn detected_boxes_give_the_same_records_in_process_and_through_the_processes() {
    if fixture().classifier.is_none() {
        panic!("models missing (run deploy/setup.sh): detected boxes need the classifier");
    }
    let ([a, b, _], _) = three_ways("detected", &["--boxes", "detected"], &[]);
    let results = b.join("pipeline/results.jsonl");
    assert_eq!(decisions(&a.join("results.jsonl")), decisions(&results));
    let ma = json(&a.join("metrics.json"));
    assert_eq!(ma["run"]["boxes"], "detected");
    // The generated table-tops: most objects proposed, few proposals on nothing.
    let (p, r) = (
        ma["detection_precision"].as_f64().unwrap(),
        ma["detection_recall"].as_f64().unwrap(),
    );
    assert!(p >= 0.7 && r >= 0.8, "{ma}");
    // Every annotated object has a row, found or not.
    let (g, _) = eval("detected-gt-reference", &[]);
    assert_eq!(json(&g.join("metrics.json"))["objects"], ma["objects"]);
}
