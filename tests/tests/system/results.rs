//! The results a run publishes reach other programs: the Python subscriber (iceoryx2 from
//! PyPI) and the Rust one receive every frame, with the poses the sink wrote.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use posepipe_system_tests::*;
use serde_json::Value;

/// Starts a subscriber and waits for its first line (it has its port up); the rest of its
/// stdout arrives on the channel.
fn start(mut cmd: Command) -> (Child, mpsc::Receiver<String>) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let first = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the subscriber starts");
    assert!(first.contains("ready"), "{first}");
    (child, rx)
}

/// Every line until the subscriber exits (or a minute passes: then it is killed and the test
/// fails).
fn finish(mut child: Child, rx: mpsc::Receiver<String>) -> Vec<String> {
    let mut lines = Vec::new();
    loop {
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(line) => lines.push(line),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let _ = child.kill();
                panic!("the subscriber did not end: {lines:?}");
            }
        }
    }
    assert!(child.wait().unwrap().success(), "{lines:?}");
    lines
}

#[test]
fn subscribers_receive_every_frame_with_the_sinks_poses() {
    let run = "published";
    let cfg = config(run, "");
    let python = posepipe_vision::home::home().join("venv/bin/python");
    assert!(
        python.exists(),
        "{} missing: run deploy/setup.sh",
        python.display()
    );
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/ipc/examples/subscribe_results_python/subscribe.py");
    let mut py = Command::new(&python);
    py.arg(&script).arg(run).args(["--timeout-s", "300"]);
    let (py, py_lines) = start(py);
    let rust_example = bin_dir().join("examples/subscribe_results");
    assert!(
        rust_example.exists(),
        "{} missing: `cargo test --workspace` builds it",
        rust_example.display()
    );
    let mut rs = Command::new(rust_example);
    rs.arg(run);
    let (rs, rs_lines) = start(rs);

    assert_success(&launch(&cfg));
    let py_lines = finish(py, py_lines);
    let rs_lines = finish(rs, rs_lines);

    // What the sink wrote, by frame.
    let mut written: BTreeMap<u64, Vec<Value>> = BTreeMap::new();
    for r in results(run) {
        written
            .entry(r["seq"].as_u64().unwrap())
            .or_default()
            .push(r);
    }
    let frames = expected_objects().len();
    assert_eq!(written.len(), frames);

    let parsed: Vec<Value> = py_lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (end, published) = parsed.split_last().expect("lines");
    assert_eq!(end["end_of_run"], true, "{end}");
    assert_eq!(end["frames"].as_u64(), Some(frames as u64));
    assert_eq!(published.len(), frames, "every frame received");
    let mut found = 0;
    for f in published {
        let seq = f["seq"].as_u64().unwrap();
        let records = &written[&seq];
        let objects = f["objects"].as_array().unwrap();
        assert_eq!(objects.len(), records.len(), "frame {seq}");
        for o in objects {
            let rec = records
                .iter()
                .find(|r| r["obj_index"] == o["obj_index"])
                .expect("the object was written");
            assert_eq!(o["obj_id"], rec["obj_id"]);
            assert_eq!(o["state"], rec["state"]);
            assert_eq!(o["status"], rec["status"]);
            assert_eq!(o["bbox"], rec["bbox"]);
            if o["status"] == "found" {
                found += 1;
                let a = o["camera_from_model"].as_array().unwrap();
                let b = rec["camera_from_model"].as_array().unwrap();
                for (x, y) in a.iter().zip(b) {
                    assert!((x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-12);
                }
                assert!(f["capture_ns"].as_u64().unwrap() > 0);
            }
        }
    }
    assert!(found > 0, "some poses were found");

    let rs_frames = rs_lines.iter().filter(|l| l.starts_with("frame ")).count();
    assert_eq!(rs_frames, frames, "{rs_lines:?}");
    let last = rs_lines.last().unwrap();
    assert_eq!(
        last,
        &format!("end of run: {frames} frames published, {frames} received")
    );
}
