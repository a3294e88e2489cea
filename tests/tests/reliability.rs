//! The process pipeline when things go wrong around it: the launcher killed, a second launch
//! with the same run name, every worker killed with no restarts.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use posepipe_system_tests::*;

/// Waits until the run's sink has written a result line (every stage is up).
fn wait_for_results(run: &str) {
    let file = fixture().dir.join(run).join("results.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(&file).map_or(0, |t| t.lines().count()) == 0 {
        assert!(Instant::now() < deadline, "no results within 120 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Pids of the stage processes started with `cfg`.
fn stage_pids(cfg: &Path) -> Vec<u32> {
    let out = Command::new("pgrep")
        .args(["-f", &format!("posepipe-.* --config {}", cfg.display())])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(|p| p.parse().unwrap())
        .collect()
}

/// Alive and not a zombie.
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit(')')
            .next()
            .is_some_and(|rest| !rest.trim_start().starts_with('Z'))
    })
}

#[test]
fn a_live_run_name_is_refused_and_the_stages_die_with_their_launcher() {
    let cfg = config("orphans", "");
    edit_config(&cfg, "[source]\n", "[source]\nloops = 0\nfps = 5.0\n");
    let mut first = launch_spawn(&cfg);
    wait_for_results("orphans");
    let pids = stage_pids(&cfg);
    assert!(
        pids.len() >= 5,
        "sink, refiner, 2 workers, classifier, source: {pids:?}"
    );

    // Same run name while it is live: refused, naming the run; the first run is untouched.
    let second = launch(&cfg);
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("run `orphans` is live already"), "{err}");
    assert!(pids.iter().all(|p| running(*p)), "the first run lives on");

    // kill -9 of the launcher: every stage goes too.
    first.kill().unwrap();
    first.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while pids.iter().any(|p| running(*p)) {
        assert!(
            Instant::now() < deadline,
            "orphans: {:?}",
            pids.iter().filter(|p| running(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn with_every_worker_killed_and_no_restarts_the_run_still_ends_with_every_object() {
    let cfg = config(
        "no-workers",
        "[supervise]\nrestart_workers = false\nworker_timeout_ms = 1000\n",
    );
    edit_config(&cfg, "[source]\n", "[source]\nloops = 3\nfps = 4.0\n");
    let child = launch_spawn(&cfg);
    wait_for_results("no-workers");
    for pid in stage_pids(&cfg) {
        let cmdline = std::fs::read_to_string(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        if cmdline.contains("posepipe-worker") {
            Command::new("kill")
                .args(["-9", &pid.to_string()])
                .status()
                .unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    assert_success(&out);
    let s = summary("no-workers");
    assert_eq!(s["frames_sent"], expected_objects().len() as u64 * 3, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    let lines = results("no-workers");
    let failed: Vec<_> = lines.iter().filter(|l| l["status"] == "failed").collect();
    assert!(!failed.is_empty(), "{s}");
    assert!(
        failed.iter().any(|l| l["reason"]
            .as_str()
            .unwrap_or("")
            .contains("no live worker")),
        "{failed:?}"
    );
    // Every object of every frame is there once.
    assert_eq!(
        lines.len(),
        expected_objects().values().sum::<usize>() * 3,
        "{s}"
    );
}
