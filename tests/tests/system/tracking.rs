//! Tracking and target mode on a 30 Hz hand-held sequence (`posepipe synth --sequence`, the
//! second scene with a camera jump): `eval --track` follows objects by ICP and runs coarse
//! registration far less often than per frame, at no cost in ADD-S; `--target` registers only
//! the target and reports its own recall.

use std::path::{Path, PathBuf};
use std::process::Command;

use posepipe_system_tests::*;
use serde_json::Value;

fn sequence() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = fixture().dir.join("sequence");
        posepipe_datasets::synth::generate(
            &dir,
            &posepipe_datasets::synth::SynthParams {
                seed: 5,
                train_views: 0,
                test_scenes: 2,
                frames_per_scene: 12,
                noise: true,
                sequence: true,
                touching: false,
            },
        )
        .unwrap();
        dir
    })
    .clone()
}

fn eval(out: &str, extra: &[&str]) -> (Value, Vec<Value>, String) {
    let dir = fixture().dir.join(out);
    let mut cmd = eval_command(&sequence(), &dir);
    let stdout = assert_success(&cmd.args(extra).output().unwrap());
    let read = |p: &Path| std::fs::read_to_string(p).unwrap();
    let metrics = serde_json::from_str(&read(&dir.join("metrics.json"))).unwrap();
    let rows = read(&dir.join("objects.jsonl"))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (metrics, rows, stdout)
}

/// The (scene, object) tracks of a tracked run whose first object-frame was right by ADD-S,
/// and how many tracks there are.
fn tracks_begun_right(rows: &[Value]) -> (Vec<(Option<u64>, Option<u64>)>, usize) {
    let mut first: std::collections::BTreeMap<_, (u64, bool)> = Default::default();
    for r in rows {
        let key = (r["scene_id"].as_u64(), r["gt_obj_id"].as_u64());
        let (im, ok) = (r["im_id"].as_u64().unwrap(), r["adds_ok"] == true);
        let e = first.entry(key).or_insert((im, ok));
        if im < e.0 {
            *e = (im, ok);
        }
    }
    let right = first
        .iter()
        .filter(|(_, &(_, ok))| ok)
        .map(|(k, _)| *k)
        .collect();
    (right, first.len())
}

#[test]
fn tracking_calls_coarse_rarely_and_keeps_add_s() {
    let (per_frame, per_frame_rows, _) = eval("seq-per-frame", &[]);
    let (tracked, rows, printed) = eval("seq-tracked", &["--track"]);
    assert!(per_frame["tracking"].is_null());
    let t = &tracked["tracking"];
    let calls = t["coarse_calls_per_object_frame"].as_f64().unwrap();
    assert!(calls < 0.6, "coarse on most object-frames: {t}");
    assert!(t["tracked"].as_u64().unwrap() > 0, "{t}");
    assert!(printed.contains("tracking: "), "{printed}");
    // Every registered object says where its pose came from.
    let events: Vec<&str> = rows.iter().filter_map(|r| r["tracking"].as_str()).collect();
    assert_eq!(events.len(), t["object_frames"].as_u64().unwrap() as usize);
    assert!(
        events.contains(&"new") && events.contains(&"tracked"),
        "{events:?}"
    );
    // Given a right first pose, following keeps ADD-S on the same object-frames. A track
    // begun wrong (the frame's coarse pose, wrong per frame too) is followed until a check
    // finds a clearly better fit, while per frame gets some of its later frames right by
    // chance: the whole run is held to a looser bound.
    let (begun_right, tracks) = tracks_begun_right(&rows);
    assert!(
        3 * begun_right.len() >= 2 * tracks,
        "{begun_right:?} of {tracks}"
    );
    let on_right_tracks = |rows: &[Value]| {
        let kept: Vec<&Value> = rows
            .iter()
            .filter(|r| begun_right.contains(&(r["scene_id"].as_u64(), r["gt_obj_id"].as_u64())))
            .collect();
        let ok = kept.iter().filter(|r| r["adds_ok"] == true).count();
        (ok as f64 / kept.len().max(1) as f64, kept.len())
    };
    let (kept, n) = on_right_tracks(&rows);
    let (kept_per_frame, n_per_frame) = on_right_tracks(&per_frame_rows);
    assert_eq!(n, n_per_frame);
    assert!(
        kept >= kept_per_frame - 0.05,
        "tracks begun right: tracked {kept} vs per frame {kept_per_frame} ({n} object-frames)"
    );
    let adds = |m: &Value| m["adds_recall"].as_f64().unwrap();
    assert!(
        adds(&tracked) >= adds(&per_frame) - 0.10,
        "tracked {} vs per frame {}",
        adds(&tracked),
        adds(&per_frame)
    );
    assert!(tracked["fps_end_to_end"].as_f64().unwrap() > 0.0);
    // The box test's curve over the inlier count means nothing for a tracked pose: the
    // untracked run has it, the tracked one says why it has not.
    assert!(per_frame["auc"].as_f64().is_some(), "{per_frame}");
    assert!(
        tracked["auc"].is_null() && tracked["ap"].is_null(),
        "{tracked}"
    );
    assert_eq!(
        tracked["pr_curve"].as_array().map(Vec::len),
        Some(0),
        "{tracked}"
    );
    assert!(tracked["true_positives"].as_u64().is_some(), "{tracked}");
    let notes = tracked["notes"].to_string();
    assert!(notes.contains("tracked run: the 3-D box test"), "{notes}");
}

#[test]
fn target_mode_registers_only_the_target() {
    // The target: the instance seen most often in the sequence.
    let (_, rows, _) = eval("seq-all", &["--max-frames", "4"]);
    let mut counts = std::collections::BTreeMap::new();
    for r in &rows {
        *counts.entry(r["gt_obj_id"].as_u64().unwrap()).or_insert(0) += 1;
    }
    let (&target, _) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
    let (m, rows, printed) = eval(
        "seq-target",
        &["--max-frames", "4", "--target", &target.to_string()],
    );
    assert_eq!(m["target"]["obj_id"], target, "{}", m["target"]);
    assert!(m["target"]["objects"].as_u64().unwrap() > 0);
    assert!(printed.contains(&format!("target {target}:")), "{printed}");
    // Untracked, target mode keeps stage 1's labels too: a new box is classified at once (none
    // waits), then one box a frame, the one classified longest ago.
    for r in &rows {
        assert_ne!(r["outcome"], "unclassified", "{r}");
        let registered = r["outcome"] != "classified_only";
        assert_eq!(registered, r["predicted"] == target, "{r}");
    }
    if fixture().classifier.is_some() {
        let text = std::fs::read_to_string(fixture().dir.join("seq-target").join("results.jsonl"))
            .unwrap();
        let records: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let mut frames: std::collections::BTreeMap<u64, (u64, u64, Vec<u64>)> = Default::default();
        for r in &records {
            let f = frames.entry(r["seq"].as_u64().unwrap()).or_default();
            f.0 = r["scene_id"].as_u64().unwrap();
            f.1 = r["boxes_classified"].as_u64().unwrap();
            f.2.push(r["gt_obj_id"].as_u64().unwrap());
        }
        let frames: Vec<_> = frames.into_values().collect();
        let (mut classified, mut boxes) = (0, 0);
        for (i, (scene, n, ids)) in frames.iter().enumerate() {
            let before = i
                .checked_sub(1)
                .map(|j| &frames[j])
                .filter(|f| f.0 == *scene);
            let new = ids
                .iter()
                .filter(|id| before.is_none_or(|b| !b.2.contains(id)))
                .count() as u64;
            assert!(
                *n <= new + 1,
                "frame {i}: {n} classified, {new} new: {frames:?}"
            );
            (classified, boxes) = (classified + n, boxes + ids.len() as u64);
        }
        assert!(classified < boxes, "{classified} of {boxes}: {frames:?}");
        // `reclassify_every_n_frames = 0`: every box of every frame through stage 1.
        let every = fixture().dir.join("every-box.toml");
        std::fs::write(&every, "[track]\nreclassify_every_n_frames = 0\n").unwrap();
        let dir = "seq-target-every-box";
        let (_, rows, _) = eval(
            dir,
            &[
                "--max-frames",
                "4",
                "--target",
                &target.to_string(),
                "--config",
                every.to_str().unwrap(),
            ],
        );
        let text = std::fs::read_to_string(fixture().dir.join(dir).join("results.jsonl")).unwrap();
        let mut per_frame: std::collections::BTreeMap<u64, (u64, u64)> = Default::default();
        for r in text
            .lines()
            .map(|l| serde_json::from_str::<Value>(l).unwrap())
        {
            let f = per_frame.entry(r["seq"].as_u64().unwrap()).or_default();
            (f.0, f.1) = (r["boxes_classified"].as_u64().unwrap(), f.1 + 1);
        }
        assert!(
            per_frame.values().all(|(n, boxes)| n == boxes),
            "{per_frame:?}"
        );
        for r in &rows {
            let registered = r["outcome"] != "classified_only";
            assert_eq!(registered, r["predicted"] == target, "{r}");
        }
    }
    // Tracked, stage 1 runs on one box a frame (new boxes first): the others of a scene's
    // first frame are `unclassified`, then labelled frame by frame.
    if fixture().classifier.is_some() {
        let dir = "seq-target-tracked";
        let (_, rows, _) = eval(
            dir,
            &[
                "--max-frames",
                "8",
                "--track",
                "--target",
                &target.to_string(),
            ],
        );
        let text = std::fs::read_to_string(fixture().dir.join(dir).join("results.jsonl")).unwrap();
        let records: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert!(records
            .iter()
            .all(|r| r["boxes_classified"].as_u64().unwrap() <= 1));
        let count = |im: u64, state: Option<&str>| {
            records
                .iter()
                .filter(|r| r["im_id"] == im && state.is_none_or(|s| r["state"] == s))
                .count()
        };
        let waiting = |im: u64| count(im, Some("unclassified"));
        assert_eq!(waiting(0), count(0, None) - 1, "{records:?}");
        assert!(
            (1..8).all(|im| waiting(im) <= waiting(im - 1)),
            "{records:?}"
        );
        assert!(waiting(0) == 0 || waiting(7) < waiting(0), "{records:?}");
        for r in rows.iter().filter(|r| r["outcome"] != "unclassified") {
            let registered = r["outcome"] != "classified_only";
            assert_eq!(registered, r["predicted"] == target, "{r}");
        }
    }
    // A name that is not an instance is refused, naming the known ones.
    let out = Command::new(bin("posepipe"))
        .args(["eval", "--dataset"])
        .arg(sequence())
        .arg("--db")
        .arg(fixture().dir.join("models.ppdb"))
        .args(["--out", "/tmp/unused", "--target", "teapot"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("teapot") && err.contains("soda_can"), "{err}");
}

#[test]
fn tracking_through_the_processes_makes_the_same_decisions_and_runs_live() {
    let (inproc, in_rows, _) = eval("seq-tracked-inproc", &["--track"]);
    // Unpaced, the classifier plans each frame once the tracks' answers are in: the refiner
    // follows, the workers register, and every decision is the one process's.
    let (procs, rows, printed) = eval("seq-tracked-procs", &["--track", "--processes"]);
    assert_eq!(
        rows, in_rows,
        "per-object poses, errors and tracking events differ"
    );
    assert_eq!(procs["tracking"], inproc["tracking"]);
    let count = |rows: &[Value], what: &str| {
        rows.iter()
            .filter(|r| r["tracking"].as_str() == Some(what))
            .count()
    };
    assert!(
        count(&rows, "new") > 0 && count(&rows, "tracked") > 0,
        "{printed}"
    );
    // Paced as a live camera it never waits: a frame never waits for coarse registration
    // either (a track's coarse answer goes to the track, and its catch-up carries it to the
    // newest frame), so a new track's sightings wait for its first pose, then are followed;
    // every object is accounted. 10 Hz: a scene of this sequence is 12 frames, over before
    // a loaded machine's first poses at 30 Hz.
    let (_, live, printed) = eval(
        "seq-tracked-live",
        &["--track", "--processes", "--fps", "10"],
    );
    assert_eq!(live.len(), in_rows.len(), "every object of every frame");
    assert!(
        live.iter().all(|r| r["outcome"] != "lost"),
        "a result never arrived: {printed}"
    );
    let awaiting = live
        .iter()
        .filter(|r| r["outcome"] == "awaiting_track")
        .count();
    assert!(awaiting > 0 && count(&live, "tracked") > 0, "{printed}");
    assert_eq!(count(&live, "new") + count(&live, "check"), 0, "{printed}");
    // Boxes continuing labelled ones skip stage 1: after a scene's first frame, most frames
    // run it on one box at most (a reclassification due, or a doubted label; a box new in
    // view adds one), and a run on far fewer boxes than a per-frame run.
    if fixture().classifier.is_some() {
        let text = std::fs::read_to_string(fixture().dir.join("seq-tracked-inproc/results.jsonl"))
            .unwrap();
        let frames: std::collections::BTreeMap<(u64, u64), u64> = text
            .lines()
            .map(|l| {
                let r: Value = serde_json::from_str(l).unwrap();
                let key = (
                    r["scene_id"].as_u64().unwrap(),
                    r["im_id"].as_u64().unwrap(),
                );
                (key, r["boxes_classified"].as_u64().unwrap())
            })
            .collect();
        let boxes = text.lines().count() as u64;
        let classified: u64 = frames.values().sum();
        let first = |k: &(u64, u64)| !frames.keys().any(|o| o.0 == k.0 && o.1 < k.1);
        let later: Vec<u64> = frames
            .iter()
            .filter(|(k, _)| !first(k))
            .map(|(_, n)| *n)
            .collect();
        let light = later.iter().filter(|&&n| n <= 1).count();
        assert!(light * 4 > later.len() * 3, "{frames:?}");
        assert!(
            classified * 2 < boxes,
            "stage 1 ran on {classified} of {boxes} boxes: {frames:?}"
        );
    }
}
