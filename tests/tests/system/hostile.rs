//! Well-formed messages from programs that are not the run's stages: one without the run's
//! token, one holding it. Neither gets a pose into the records, takes a worker's place or
//! retires a job; nothing genuine is lost, and each forgery is counted by its reason.

use std::time::Duration;

use posepipe_ipc::msg::*;
use posepipe_ipc::{topics, Node};
use posepipe_system_tests::*;

/// A found pose no stage would write: view 4242, 9 m away.
fn forged_pose(seq: u64, obj_index: u32) -> PoseResult {
    let mut camera_from_model = [0.0; 16];
    for i in [0, 5, 10, 15] {
        camera_from_model[i] = 1.0;
    }
    (
        camera_from_model[3],
        camera_from_model[7],
        camera_from_model[11],
    ) = (9.0, 9.0, 9.0);
    PoseResult {
        seq,
        obj_index,
        job_id: 1 + seq * 4 + obj_index as u64,
        status: JobStatus::Found as u32,
        attempt: 1,
        view: 4242,
        inliers: 999,
        camera_from_model,
        ..Default::default()
    }
}

#[test]
fn forged_messages_reach_no_record_and_take_no_workers_place() {
    let run = "forged";
    let loops = 4;
    let cfg = config(run, "");
    edit_config(
        &cfg,
        "[source]\n",
        &format!("[source]\nloops = {loops}\nfps = 4.0\n"),
    );
    let token = 0x0bad_cafe_0000_0042;
    let mut child = Drained::new(launch_spawn_with_token(&cfg, token));
    let q = posepipe_config::Config::load(&cfg).unwrap().queues;
    // Open once the run's services exist (the sink creates them first).
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while posepipe_ipc::bus::live_nodes(run).len() < 3 {
        assert!(
            std::time::Instant::now() < deadline,
            "the run never came up"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let outsider = Node::with_token(run, "outsider", 0).unwrap();
    let insider = Node::with_token(run, "insider", token).unwrap();
    let ports = |n: &Node| {
        (
            n.output(&topics::poses(q.poses)).unwrap(),
            n.output(&topics::heartbeats()).unwrap(),
            n.output(&topics::done()).unwrap(),
        )
    };
    let (out_poses, out_beats, out_done) = ports(&outsider);
    let (in_poses, in_beats, in_done) = ports(&insider);
    let me = std::process::id();
    let frames = expected_objects().len() as u64 * loops;
    let mut far = 1_000_000;
    while child.running() {
        // Without the token: a pose for every object of every frame, worker 0's heartbeat,
        // completions of every job id the run will use.
        for seq in 0..frames {
            for obj in 0..4 {
                out_poses.send(forged_pose(seq, obj)).unwrap();
            }
        }
        out_beats
            .send(Heartbeat {
                worker: 0,
                pid: me,
                ..Default::default()
            })
            .unwrap();
        // With the token: a worker the run does not have, completions from a worker that
        // was given none of the jobs, and results for frames far ahead of any announced.
        in_beats
            .send(Heartbeat {
                worker: 7,
                pid: me,
                ..Default::default()
            })
            .unwrap();
        for job_id in 1..400 {
            let done = JobDone {
                job_id,
                worker: 0,
                pid: me,
                ..Default::default()
            };
            out_done.send(done).unwrap();
            in_done.send(JobDone { worker: 5, ..done }).unwrap();
        }
        for _ in 0..200 {
            in_poses.send(forged_pose(far, 0)).unwrap();
            far += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait();
    let stdout = assert_success(&out);
    let s = summary(run);
    let refused = &s["refused_messages"];
    for key in [
        "sink: poses: run_token",
        "classifier: heartbeats: run_token",
        "classifier: done: run_token",
        "classifier: heartbeats: unexpected:a worker id this run does not have",
        "classifier: done: unexpected:a completion of a job not given to that worker",
    ] {
        assert!(refused[key].as_u64() > Some(0), "{key}: {s}\n{stdout}");
    }
    assert!(s["results_without_detection"].as_u64() > Some(0), "{s}");
    // The genuine run: every object once, none lost, no duplicate, no forged pose.
    assert_eq!(s["frames_sent"], frames, "{s}");
    assert_eq!(s["frames_received"], frames, "{s}");
    assert_eq!(s["lost"], 0, "{s}");
    assert_eq!(s["duplicates"], 0, "{s}");
    let lines = results(run);
    assert_eq!(
        lines.len(),
        expected_objects().values().sum::<usize>() * loops as usize,
        "{s}"
    );
    assert!(lines.iter().all(|l| l["view"] != 4242), "a forged pose");
    assert!(
        lines.iter().any(|l| l["status"] == "found"),
        "the run registered: {s}"
    );
    assert!(
        lines
            .iter()
            .filter(|l| l["state"] == "dispatched")
            .all(|l| l["status"] != "failed"),
        "no job failed for a forged worker: {s}"
    );
}
