//! The examples run and say what their READMEs promise.

use std::process::Command;

use posepipe_system_tests::*;

#[test]
fn one_frame_reports_every_object_and_finds_poses() {
    let f = fixture();
    let exe = bin_dir().join("examples/one_frame");
    assert!(
        exe.exists(),
        "{} missing: `cargo test --workspace` builds it",
        exe.display()
    );
    let out = Command::new(exe)
        .arg(f.dir.join("synth"))
        .arg(f.dir.join("models.ppdb"))
        .output()
        .unwrap();
    let text = assert_success(&out);
    let first = *expected_objects().values().next().unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| l.starts_with("object ")).collect();
    assert_eq!(lines.len(), first, "{text}");
    let found = lines.iter().filter(|l| l.contains(": found, view")).count();
    assert!(found * 2 >= first, "most visible objects are found: {text}");
}

/// Runs `publisher` (it publishes `frames` frames, or up to `may_lose` fewer where its own
/// source can lose some before it takes them) into a live camera run, checks every frame it
/// published is accounted and the camera was seen as `camera` (fx, fy, cx, cy, depth scale;
/// the frames taken in one setting); returns the summary.
fn camera_run_accounts_for(
    run: &str,
    mut publisher: Command,
    frames: u64,
    may_lose: u64,
    camera: [f64; 5],
) -> serde_json::Value {
    use std::time::{Duration, Instant};
    // No annotated boxes on a camera's frames (detector "gt"): every frame has no objects,
    // and the run accounts for each.
    let cfg = config(run, "");
    edit_config(&cfg, "[source]\n", "[source]\nformat = \"camera\"\n");
    let mut child = Drained::new(launch_spawn(&cfg));
    let deadline = Instant::now() + Duration::from_secs(120);
    // The frame-source subscribes before it says ready; the sink is up before it.
    while !posepipe_ipc::bus::live_nodes(run)
        .iter()
        .any(|n| n.ends_with("-frame-source"))
    {
        assert!(Instant::now() < deadline, "the run never came up");
        if !child.running() {
            panic!("the launch ended: {:?}", child.wait());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    let out = publisher.output().unwrap();
    let said = assert_success(&out);
    let published: u64 = said
        .split("published ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of frames published: {said}"));
    assert!(
        published <= frames && published + may_lose >= frames,
        "{frames} frames to publish: {said}"
    );
    let frames = published;
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().status;
    assert_eq!(status.code(), Some(130), "{status:?}");
    let s = summary(run);
    let (sent, replaced) = camera_frames(&s);
    assert_eq!(sent + replaced, frames, "{s}");
    // A camera run serves the newest frame (`source.overload = "newest"`): the frames it
    // passed over are counted, by reason, with those it received.
    let dropped = &s["frames_dropped"];
    let count = |v: &serde_json::Value| v.as_u64().unwrap();
    assert_eq!(
        count(&s["frames_received"])
            + count(&dropped["stale"])
            + count(&dropped["classifier_input_queue"]),
        sent,
        "{s}"
    );
    assert_none_lost_or_refused(&s);
    // What the run saw of the camera: one setting, every frame it took, as published.
    let seen = &s["camera"];
    assert_eq!(seen["frames_taken"], sent, "{s}");
    assert_eq!(seen["settings"].as_array().map(Vec::len), Some(1), "{s}");
    let setting = &seen["settings"][0];
    assert_eq!(setting["frames"], sent, "{s}");
    let got: Vec<f64> = setting["intrinsics"]
        .as_array()
        .unwrap()
        .iter()
        .chain([&setting["depth_scale_m"]])
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (g, want) in got.iter().zip(camera) {
        assert!((g / want - 1.0).abs() < 1e-6, "{got:?} vs {camera:?}: {s}");
    }
    assert!(
        seen["published_hz"].as_f64().is_some_and(|hz| hz > 5.0),
        "{s}"
    );
    // Capture to result over every frame the sink published (the stale ones never reach it).
    assert_eq!(s["capture_to_result"]["n"], s["frames_received"], "{s}");
    s
}

/// This checkout's Python (deploy/setup.sh's venv).
fn python() -> Command {
    let python = root().join(".posepipe/venv/bin/python");
    assert!(
        python.exists(),
        "{} missing: run deploy/setup.sh",
        python.display()
    );
    Command::new(python)
}

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn publish_camera_feeds_a_live_run_and_every_frame_is_accounted() {
    let run = "cam-example";
    let mut rust = Command::new(bin_dir().join("examples/publish_camera"));
    rust.args([run, "45", "30"]);
    camera_run_accounts_for(run, rust, 45, 0, [525.0, 525.0, 319.5, 239.5, 0.001]);
}

#[test]
fn the_python_publisher_feeds_a_live_run_and_every_frame_is_accounted() {
    let run = "cam-python";
    let mut py = python();
    py.arg(root().join("tools/camera/publish.py"))
        .arg(run)
        .args(["--frames", "45", "--rate", "30", "--bgr"]);
    let s = camera_run_accounts_for(run, py, 45, 0, [525.0, 525.0, 319.5, 239.5, 0.001]);
    assert_eq!(s["camera"]["settings"][0]["color"], "bgr8", "{s}");
}

#[test]
fn a_realsense_recording_played_into_a_live_run_keeps_its_intrinsics_and_depth_scale() {
    // A recording made without a camera (librealsense's software device and recorder), then
    // played by realsense.py as fast as it publishes (at the recording's own 30 Hz,
    // librealsense drops the frames a loaded machine does not take in time, before the run
    // could see them: realsense.py counts those, the run cannot). Even as fast as it is
    // published, a loaded machine's playback has once given 29 of the 30 frames with no gap
    // in their numbers (the first or the last): the run must account for those it was given.
    let run = "cam-realsense";
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("synthetic.db3");
    let camera = [600.0, 601.0, 320.5, 240.5, 0.00025];
    let out = python()
        .arg(root().join("tools/camera/realsense_record.py"))
        .arg(&recording)
        .args(["--frames", "30", "--camera", "600,601,320.5,240.5,0.00025"])
        .output()
        .unwrap();
    assert_success(&out);
    let mut py = python();
    py.arg(root().join("tools/camera/realsense.py"))
        .args(["--run", run, "--no-realtime", "--bag"])
        .arg(&recording);
    let s = camera_run_accounts_for(run, py, 30, 1, camera);
    let setting = &s["camera"]["settings"][0];
    assert_eq!(
        (setting["width"].as_u64(), setting["height"].as_u64()),
        (Some(640), Some(480)),
        "{s}"
    );
    assert_eq!(setting["color"], "rgb8", "{s}");
    // Played back: stamped when published, on this host's monotonic clock.
    assert_eq!(setting["clock"], "monotonic", "{s}");
}
