//! The run's shared memory: the default config's processes run in Docker's default 64 MB
//! `/dev/shm`, and a launch into a `/dev/shm` too small for its services is refused at start,
//! naming what it needs. Each run gets a `/dev/shm` of its own (a private mount namespace with
//! a tmpfs of the given size: `unshare -m`, which needs root, as CI has).

use std::path::Path;
use std::process::{Command, Output};

use posepipe_system_tests::*;

/// `posepipe launch CONFIG [args]` with a private `/dev/shm` of `mb` megabytes.
fn launch_in_shm(mb: u32, config: &Path, args: &[&str]) -> Output {
    let script = format!(
        "mount -t tmpfs -o size={mb}m tmpfs /dev/shm && exec \"$0\" launch \"$1\" {}",
        args.join(" ")
    );
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .arg(bin("posepipe"))
        .arg(config)
        .output()
        .expect("unshare runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("unshare failed") && !err.contains("Operation not permitted"),
        "this test needs root for a private /dev/shm: {err}"
    );
    out
}

#[test]
fn the_default_config_runs_in_a_64_mb_dev_shm() {
    // The fixture's data with every other setting at its default (2 workers, the queues).
    let cfg = config("shm64", "");
    let dry = launch_in_shm(64, &cfg, &["--dry-run"]);
    let table = assert_success(&dry);
    assert!(
        table.contains("frames") && table.contains("total"),
        "{table}"
    );
    let out = launch_in_shm(64, &cfg, &[]);
    assert_success(&out);
    let s = summary("shm64");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    assert_eq!(s["frames_received"], expected_objects().len() as u64, "{s}");
}

#[test]
fn a_dev_shm_too_small_is_refused_at_start_naming_the_need() {
    let cfg = config("shm8", "");
    let out = launch_in_shm(8, &cfg, &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/dev/shm has"), "{err}");
    assert!(err.contains("MB of shared memory"), "{err}");
    assert!(
        !fixture().dir.join("shm8/summary.json").exists(),
        "nothing was started"
    );
}
