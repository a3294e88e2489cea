//! The process pipeline when things go wrong around it: the launcher killed, a second launch
//! with the same run name, every worker killed with no restarts, malformed messages on the
//! run's services, and a dataset with an over-full frame, a corrupt depth image and a
//! size-mismatched pair.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use posepipe_system_tests::*;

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

/// Pids of the stage processes started with `cfg` that run `binary` (`posepipe-worker`).
fn pids_running(cfg: &Path, binary: &str) -> Vec<u32> {
    stage_pids(cfg)
        .into_iter()
        .filter(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| c.contains(binary))
        })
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

/// What a service manager does on stop (systemd's KillMode=mixed, `docker stop`): SIGTERM to
/// the launcher alone. It stops every stage within the grace period, writes the run's summary
/// and exits 130 (deploy/systemd's SuccessExitStatus).
#[test]
fn sigterm_to_the_launcher_stops_every_stage_and_keeps_the_summary() {
    let cfg = config("sigterm", "");
    edit_config(&cfg, "[source]\n", "[source]\nloops = 0\nfps = 5.0\n");
    let mut child = launch_spawn(&cfg);
    wait_for_results("sigterm");
    let pids = stage_pids(&cfg);
    assert!(pids.len() >= 5, "{pids:?}");
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the launcher did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(130), "{status:?}");
    assert!(
        pids.iter().all(|p| !running(*p)),
        "a stage outlived its launcher"
    );
    // The frame-source stopped first and the others finished its frames: every frame it
    // sent is accounted, no object lost.
    let s = summary("sigterm");
    assert!(s["frames_received"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["frames_received"], s["frames_sent"], "{s}");
    assert_eq!(s["lost"], 0, "{s}");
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
    for pid in pids_running(&cfg, "posepipe-worker") {
        Command::new("kill")
            .args(["-9", &pid.to_string()])
            .status()
            .unwrap();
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

#[test]
fn malformed_messages_are_refused_counted_and_the_run_loses_nothing() {
    use posepipe_ipc::msg::*;
    use posepipe_ipc::{topics, Node};
    let cfg = config("malformed", "");
    edit_config(&cfg, "[source]\n", "[source]\nloops = 4\nfps = 4.0\n");
    // The injector holds the run's token: what it writes reaches each stage's checks.
    let token = 0x5eed_0000_0000_0001;
    let child = launch_spawn_with_token(&cfg, token);
    wait_for_results("malformed");
    // Another process on the same services, writing what no stage of ours would.
    let q = posepipe_config::Config::load(&cfg).unwrap().queues;
    let node = Node::with_token("malformed", "test-injector", token).unwrap();
    let frames = node.output(&topics::frames(q.frames)).unwrap();
    let good = FrameHeader {
        seq: 1_000_000,
        width: 2,
        height: 1,
        intrinsics: [500.0, 500.0, 1.0, 0.5],
        depth_scale_m: 0.001,
        ..Default::default()
    };
    frames
        .send(
            FrameHeader {
                gt_count: 99,
                ..good
            },
            &[0u8; 10],
        )
        .unwrap();
    frames.send(good, &[0u8; 7]).unwrap();
    let detections = node.output(&topics::detections(q.detections)).unwrap();
    detections
        .send(Detections {
            seq: 1_000_000,
            count: 40,
            ..Default::default()
        })
        .unwrap();
    let mut d = Detections {
        seq: 1_000_001,
        count: 1,
        ..Default::default()
    };
    d.objects[0].state = 99;
    detections.send(d).unwrap();
    let poses = node.output(&topics::poses(q.poses)).unwrap();
    poses
        .send(PoseResult {
            status: 77,
            ..Default::default()
        })
        .unwrap();
    let coarse = node.output(&topics::coarse(q.coarse)).unwrap();
    coarse
        .send(
            PoseResult {
                status: JobStatus::Found as u32,
                ..Default::default()
            },
            &[0.0f32; 5],
        )
        .unwrap();
    let jobs = node.output(&topics::jobs(0, q.jobs)).unwrap();
    jobs.send(JobHeader::default(), &[0.0f32; 4]).unwrap();
    // Ports stay open until the run ends: a closed port's samples are not delivered.
    let heartbeats = node.output(&topics::heartbeats()).unwrap();
    heartbeats.send(Heartbeat::default()).unwrap();
    let stream_end = node.output(&topics::stream_end()).unwrap();
    stream_end
        .send(StreamEnd {
            frames_sent: 5,
            last_seq: 0,
            ..Default::default()
        })
        .unwrap();

    let out = child.wait_with_output().unwrap();
    assert_success(&out);
    let s = summary("malformed");
    let refused = &s["refused_messages"];
    for key in [
        "classifier: frames: over_limit:gt_count",
        "classifier: frames: payload_length",
        "classifier: heartbeats: inconsistent:pid 0",
        "sink: detections: over_limit:count",
        "sink: detections: unknown:state",
        "sink: poses: unknown:status",
        "sink: stream_end: inconsistent:last_seq + 1 is not frames_sent",
        "refiner: coarse: payload_stride",
        "worker 0: jobs/0: inconsistent:attempt 0",
    ] {
        assert_eq!(refused[key], 1, "{key}: {s}");
    }
    // Nothing of the real run was lost or doubled, and no frame looks dropped.
    let frames_sent = expected_objects().len() as u64 * 4;
    assert_eq!(s["frames_sent"], frames_sent, "{s}");
    assert_eq!(s["frames_received"], frames_sent, "{s}");
    assert_eq!(s["frames_dropped"]["classifier_input_queue"], 0, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    assert_eq!(
        results("malformed").len(),
        expected_objects().values().sum::<usize>() * 4,
        "{s}"
    );
}

/// The fixture's dataset copied, with its first frame holding 20 objects (16 fit a
/// message), the next one's depth image corrupt, and the third's colour image smaller than
/// its depth.
fn damaged_dataset() -> (std::path::PathBuf, u64) {
    use serde_json::Value;
    let f = fixture();
    let dir = f.dir.join("damaged");
    let _ = std::fs::remove_dir_all(&dir);
    let ok = Command::new("cp")
        .arg("-r")
        .arg(f.dir.join("synth"))
        .arg(&dir)
        .status()
        .unwrap();
    assert!(ok.success());
    let scene = dir.join("test/000000");
    let edit = |name: &str, grow: &dyn Fn(&mut Vec<Value>)| {
        let path = scene.join(name);
        let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        grow(v["0"].as_array_mut().unwrap());
        std::fs::write(&path, v.to_string()).unwrap();
    };
    edit("scene_gt_info.json", &|list| {
        let one = list[0].clone();
        while list.len() < 20 {
            list.push(one.clone());
        }
    });
    edit("scene_gt.json", &|list| {
        let one = list[0].clone();
        while list.len() < 20 {
            list.push(one.clone());
        }
    });
    let depth = |im: u32| scene.join(format!("depth/{im:06}.png"));
    std::fs::write(depth(1), b"\x89PNG not really").unwrap();
    let rgb = dir.join("test/000001/rgb/000000.png");
    image::RgbImage::new(64, 48).save(&rgb).unwrap();
    // Objects that reach the stages: the 16 carried of the first frame, and the last frame's.
    let ds = posepipe_datasets::bop::Dataset::open(&dir).unwrap();
    let last = ds.scene("test", 1).unwrap();
    let last_visible = last.frames[&1]
        .objects
        .iter()
        .filter(|o| o.bbox_visib.is_some())
        .count();
    (dir, 16 + last_visible as u64)
}

#[test]
fn an_over_full_frame_a_corrupt_depth_image_and_a_mismatched_pair_are_counted() {
    let (dataset, objects) = damaged_dataset();
    let cfg = config("damaged", "");
    edit_config(
        &cfg,
        &format!("dataset = \"{}\"", fixture().dir.join("synth").display()),
        &format!("dataset = \"{}\"", dataset.display()),
    );
    let out = launch(&cfg);
    assert_success(&out);
    let s = summary("damaged");
    assert_eq!(s["frames_sent"], 2, "{s}");
    assert_eq!(s["frames_skipped_at_source"], 2, "{s}");
    assert_eq!(s["frames_skipped_by_reason"]["unreadable"], 1, "{s}");
    assert_eq!(
        s["frames_skipped_by_reason"]["colour_and_depth_sizes_differ"], 1,
        "{s}"
    );
    assert_eq!(s["objects_over_message_limit"], 4, "{s}");
    assert_eq!(s["objects"], objects, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    assert_eq!(results("damaged").len() as u64, objects, "{s}");
}

#[test]
fn a_job_longer_than_the_worker_timeout_is_not_mistaken_for_a_dead_worker() {
    // RANSAC without early exit: each job takes well over the 600 ms timeout (600k draws:
    // 1.25-1.9 s on this 2-core VM; 60k took 0.15-0.22 s, too close to prove
    // anything), while the worker's heartbeat thread keeps beating every 100 ms. The timeout
    // leaves room for heartbeats read late on a machine busy with the other tests.
    let cfg = config(
        "long-jobs",
        "[coarse.ransac]\nconfidence = 1.0\nmax_iterations = 600000\n[supervise]\nworker_timeout_ms = 600\n",
    );
    edit_config(&cfg, "[source]\n", "[source]\nmax_frames = 1\n");
    let out = launch(&cfg);
    assert_success(&out);
    let s = summary("long-jobs");
    assert_eq!(s["lost"], 0, "{s}");
    let lines = results("long-jobs");
    let longest = lines
        .iter()
        .filter_map(|l| l["coarse_ms"].as_f64())
        .fold(0.0, f64::max);
    assert!(
        longest > 600.0,
        "no job outlasted the timeout ({longest} ms): the test proves nothing"
    );
    for l in &lines {
        assert_eq!(l["attempt"], 1, "retried as if its worker were dead: {l}");
        assert_ne!(l["status"], "failed", "{l}");
    }
}

#[test]
fn the_watchdog_reports_a_stage_that_stopped_moving() {
    let cfg = config("stalled", "[supervise]\nstall_ms = 1000\n");
    edit_config(&cfg, "[source]\n", "[source]\nloops = 4\nfps = 4.0\n");
    let child = launch_spawn(&cfg);
    wait_for_results("stalled");
    let refiner = *pids_running(&cfg, "posepipe-refiner")
        .first()
        .expect("a refiner");
    let signal = |sig: &str| {
        Command::new("kill")
            .args([sig, &refiner.to_string()])
            .status()
            .unwrap()
    };
    signal("-STOP");
    std::thread::sleep(Duration::from_secs(3));
    signal("-CONT");
    let out = child.wait_with_output().unwrap();
    let stdout = assert_success(&out);
    assert!(
        stdout.contains("launch: watchdog: refiner has not moved for"),
        "{stdout}"
    );
    // Stopped, not lost: once it moves again every object arrives.
    let s = summary("stalled");
    assert_eq!(s["lost"], 0, "{s}");
}
