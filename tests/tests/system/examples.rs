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

/// Runs `publisher` (it publishes 45 frames) into a live camera run and checks every frame
/// is accounted.
fn camera_run_accounts_for(run: &str, mut publisher: Command) {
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
    assert!(said.contains("published 45 frames"), "{said}");
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().status;
    assert_eq!(status.code(), Some(130), "{status:?}");
    let s = summary(run);
    let (sent, replaced) = camera_frames(&s);
    assert_eq!(sent + replaced, 45, "{s}");
    assert_eq!(s["frames_received"], sent, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert!(
        s["refused_messages"]
            .as_object()
            .is_none_or(|m| m.is_empty()),
        "{s}"
    );
}

#[test]
fn publish_camera_feeds_a_live_run_and_every_frame_is_accounted() {
    let run = "cam-example";
    let mut rust = Command::new(bin_dir().join("examples/publish_camera"));
    rust.args([run, "45", "30"]);
    camera_run_accounts_for(run, rust);
}

#[test]
fn the_python_publisher_feeds_a_live_run_and_every_frame_is_accounted() {
    let run = "cam-python";
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = root.join(".posepipe/venv/bin/python");
    assert!(
        python.exists(),
        "{} missing: run deploy/setup.sh",
        python.display()
    );
    let mut py = Command::new(python);
    py.arg(root.join("tools/camera/publish.py"))
        .arg(run)
        .args(["--frames", "45", "--rate", "30", "--bgr"]);
    camera_run_accounts_for(run, py);
}
