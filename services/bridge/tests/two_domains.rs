//! Two hosts on one machine: two isolated iceoryx2 domains (distinct config roots and file
//! prefixes), bridged by Zenoh over localhost. Domain A runs the pipeline with no local
//! worker; domain B runs workers 8 and 9. Worker 8 is killed once it has answered a job: every
//! object of every frame is still accounted, once, and the jobs were done on the other host.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use posepipe_system_tests::*;

/// An iceoryx2 config of its own domain: root folder and shared-memory prefix.
fn domain(name: &str) -> PathBuf {
    let dir = fixture().dir.join(format!("iceoryx2-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("iceoryx2.toml");
    let text = format!(
        "[global]\nroot-path = \"{}/\"\nprefix = \"pp{name}_\"\n",
        dir.display()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn spawn(binary: &Path, args: &[&str], cfg: &Path, domain: &Path) -> Child {
    Command::new(binary)
        .args(args)
        .arg("--config")
        .arg(cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, domain)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A free localhost TCP port for Zenoh.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits for a result line that `pred` accepts; false on timeout.
fn wait_for(run: &str, pred: impl Fn(&serde_json::Value) -> bool) -> bool {
    let file = fixture().dir.join(run).join("results.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline {
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        if text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .any(|l| pred(&l))
        {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn a_remote_worker_killed_over_the_bridge_loses_no_job() {
    let run = "bridged";
    let loops = 4;
    let cfg = config(
        run,
        "[supervise]\nrestart_workers = false\nworker_timeout_ms = 1000\n",
    );
    edit_config(
        &cfg,
        "[source]\n",
        &format!("[source]\nloops = {loops}\nfps = 4.0\n"),
    );
    edit_config(
        &cfg,
        "[coarse]\n",
        "[coarse]\nworkers = 0\nremote_workers = [8, 9]\n",
    );
    // Host A's run token, for its launch and the bridge that joins it.
    let token = posepipe_ipc::token::format(0x7e57_0000_0000_00a1);
    let (a, b) = (domain("a"), domain("b"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let bridge = bin("posepipe-bridge");
    let bridge = bridge.as_path();
    let worker = bin("posepipe-worker");
    // Host B: its bridge listens, its two workers join through it.
    let mut b_bridge = spawn(
        bridge,
        &[
            "--side",
            "workers",
            "--workers",
            "8,9",
            "--listen",
            &endpoint,
        ],
        &cfg,
        &b,
    );
    let mut w8 = spawn(&worker, &["--id", "8"], &cfg, &b);
    let mut w9 = spawn(&worker, &["--id", "9"], &cfg, &b);
    // Host A: its bridge connects; the run has no worker of its own.
    let mut a_bridge = Command::new(bridge)
        .args(["--side", "host", "--connect", &endpoint, "--config"])
        .arg(&cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, &a)
        .env(posepipe_ipc::token::RUN_TOKEN_ENV, &token)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launch = Command::new(bin("posepipe"))
        .arg("launch")
        .arg(&cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, &a)
        .env(posepipe_ipc::token::RUN_TOKEN_ENV, &token)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let answered = wait_for(run, |l| l["worker"] == 8);
    w8.kill().unwrap();
    w8.wait().unwrap();
    let out = launch.wait_with_output().unwrap();
    for p in [&mut w9, &mut a_bridge, &mut b_bridge] {
        unsafe { libc::kill(p.id() as i32, libc::SIGTERM) };
    }
    let logs: Vec<String> = [w9, a_bridge, b_bridge]
        .into_iter()
        .map(|p| String::from_utf8_lossy(&p.wait_with_output().unwrap().stderr).into_owned())
        .collect();
    let stdout = assert_success(&out);
    assert!(
        answered,
        "worker 8 never answered over the bridge: {logs:?}\n{stdout}"
    );
    let s = summary(run);
    let frames = expected_objects().len() as u64 * loops;
    assert_eq!(s["frames_sent"], frames, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    let lines = results(run);
    assert_eq!(
        lines.len() as u64,
        expected_objects().values().sum::<usize>() as u64 * loops,
        "every object of every frame once: {s}"
    );
    // Every registered object was done on host B; the run went on on worker 9.
    let registered: Vec<_> = lines
        .iter()
        .filter(|l| l["state"] == "dispatched")
        .collect();
    assert!(!registered.is_empty(), "{s}");
    let by = |w: u64| registered.iter().filter(|l| l["worker"] == w).count();
    assert!(by(9) > 0, "{s}");
    assert_eq!(
        by(8) + by(9),
        registered
            .iter()
            .filter(|l| l["status"] != "failed")
            .count()
    );
    assert!(
        registered.iter().filter(|l| l["status"] == "found").count() * 2 > registered.len(),
        "most found: {s}"
    );
    // The bridges logged what they forwarded.
    assert!(
        logs[1].contains("jobs/9 out") && logs[2].contains("jobs/9 in"),
        "{logs:?}"
    );
}

#[test]
fn bad_config_is_reported() {
    check_bad_config_is_reported(
        bin("posepipe-bridge"),
        &["--side", "host", "--workers", "1"],
    );
}
