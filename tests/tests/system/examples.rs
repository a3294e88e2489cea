//! The pipeline's example runs and says what its README promises.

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
