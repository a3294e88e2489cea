//! sink: accounts for every frame and every object exactly once and writes
//! - `results.jsonl`: one line per object of every frame that reached the classifier: its
//!   state (dispatched, skipped by cadence, no points, ...), the pose result when it was
//!   registered, the ground truth, and the trace (monotonic ns at each point);
//! - `results_bop.csv`: BOP's results format (scene_id,im_id,obj_id,score,R,t,time; R
//!   row-major, t in mm, time in s: capture to sink) for every found pose;
//! - `summary.json`: stages that ran, frames sent / received / dropped (and where), objects by
//!   outcome, jobs lost, duplicates (must be 0), throughput.
//!
//! The run ends when the frame-source's [`StreamEnd`] has arrived and every dispatched object
//! has its result, or no message came for `drain_timeout` (then the missing ones are written
//! as `lost`). Lines are flushed as they are written: an interrupted run keeps its results.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use posepipe_ipc::bus::{recv_err, subscriber, Bus, STREAM_END_QUEUE};
use posepipe_ipc::msg::*;
use serde_json::json;

use crate::record::ObjectRecord;

use crate::{Config, StageError};

/// How long the sink waits without any message, once the stream has ended.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(15);

struct Writer {
    results: std::io::BufWriter<std::fs::File>,
    bop: std::io::BufWriter<std::fs::File>,
}

fn create(path: &Path) -> Result<std::io::BufWriter<std::fs::File>, StageError> {
    std::fs::File::create(path)
        .map(std::io::BufWriter::new)
        .map_err(|source| StageError::Io {
            path: path.to_owned(),
            source,
        })
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> StageError + '_ {
    move |source| StageError::Io {
        path: path.to_owned(),
        source,
    }
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let out = &cfg.sink.out;
    std::fs::create_dir_all(out).map_err(io(out))?;
    let bus = Bus::new(&cfg.run, "sink")?;
    let det_topic = bus.topic("detections");
    let q = &cfg.queues;
    let detections = subscriber(&bus.detections(q.detections)?, q.detections)?;
    // Final results: the refiner's, or the workers' when refinement is off.
    let (poses, coarse) = if !cfg.coarse.enabled {
        (None, None)
    } else if cfg.refine.enabled {
        (Some(subscriber(&bus.poses(q.poses)?, q.poses)?), None)
    } else {
        (None, Some(subscriber(&bus.coarse(q.coarse)?, q.coarse)?))
    };
    let end = subscriber(&bus.stream_end()?, STREAM_END_QUEUE)?;
    let results_path = out.join("results.jsonl");
    let bop_path = out.join("results_bop.csv");
    let mut w = Writer {
        results: create(&results_path)?,
        bop: create(&bop_path)?,
    };
    writeln!(w.bop, "scene_id,im_id,obj_id,score,R,t,time").map_err(io(&bop_path))?;
    crate::ready("sink");

    let started = Instant::now();
    let mut first_frame: Option<Instant> = None;
    let mut last_msg = Instant::now();
    let mut last_live = Instant::now();
    let mut stream_end: Option<StreamEnd> = None;
    let mut frames_seen: HashSet<u64> = HashSet::new();
    let mut dropped_at_classifier = 0u64;
    let mut stages = 0u32;
    // (seq, obj_index) -> the object's detection line, waiting for its result.
    let mut waiting: HashMap<(u64, u32), ObjectRecord> = HashMap::new();
    let mut early: HashMap<(u64, u32), PoseResult> = HashMap::new();
    let mut done: HashSet<(u64, u32)> = HashSet::new();
    let mut outcomes: BTreeMap<String, u64> = BTreeMap::new();
    let mut duplicates = 0u64;
    let mut overflow = 0u64;
    let mut interrupted = false;

    let finish = |w: &mut Writer,
                  mut rec: ObjectRecord,
                  r: Option<&PoseResult>,
                  outcomes: &mut BTreeMap<String, u64>|
     -> Result<(), StageError> {
        if let Some(r) = r {
            let mut tr = r.trace;
            tr.mark(Point::SinkIn);
            rec.set_result(r, &tr);
            if let Some(line) = rec.bop_line() {
                writeln!(w.bop, "{line}").map_err(io(&bop_path))?;
                w.bop.flush().map_err(io(&bop_path))?;
            }
        }
        *outcomes.entry(rec.outcome().to_string()).or_default() += 1;
        let line = serde_json::to_string(&rec).expect("records serialize");
        writeln!(w.results, "{line}").map_err(io(&results_path))?;
        w.results.flush().map_err(io(&results_path))?;
        Ok(())
    };

    loop {
        let mut idle = true;
        while let Some(s) = detections.receive().map_err(|e| recv_err(&det_topic, e))? {
            idle = false;
            last_msg = Instant::now();
            first_frame.get_or_insert_with(Instant::now);
            let d = *s.payload();
            let mut tr = d.trace;
            tr.mark(Point::SinkIn);
            stages = d.stages;
            dropped_at_classifier += d.frames_dropped_before;
            overflow += d.overflow as u64;
            if !frames_seen.insert(d.seq) {
                duplicates += 1;
                continue;
            }
            for det in &d.objects[..d.count as usize] {
                let line = ObjectRecord::detection(&d, det, &tr);
                let key = (d.seq, det.obj_index);
                if det.state == ObjectState::Dispatched as u32 {
                    match early.remove(&key) {
                        Some(r) => {
                            done.insert(key);
                            finish(&mut w, line, Some(&r), &mut outcomes)?;
                        }
                        None => {
                            waiting.insert(key, line);
                        }
                    }
                } else {
                    done.insert(key);
                    finish(&mut w, line, None, &mut outcomes)?;
                }
            }
        }
        let mut take = |r: PoseResult,
                        w: &mut Writer,
                        outcomes: &mut BTreeMap<String, u64>|
         -> Result<(), StageError> {
            let key = (r.seq, r.obj_index);
            if done.contains(&key) {
                duplicates += 1;
            } else if let Some(line) = waiting.remove(&key) {
                done.insert(key);
                finish(w, line, Some(&r), outcomes)?;
            } else {
                early.insert(key, r);
            }
            Ok(())
        };
        if let Some(p) = &poses {
            while let Some(s) = p.receive().map_err(|e| recv_err("poses", e))? {
                idle = false;
                last_msg = Instant::now();
                take(*s.payload(), &mut w, &mut outcomes)?;
            }
        }
        if let Some(c) = &coarse {
            while let Some(s) = c.receive().map_err(|e| recv_err("coarse", e))? {
                idle = false;
                last_msg = Instant::now();
                take(*s.user_header(), &mut w, &mut outcomes)?;
            }
        }
        if let Some(s) = end.receive().map_err(|e| recv_err("stream_end", e))? {
            stream_end = Some(*s.payload());
            last_msg = Instant::now();
        }
        if last_live.elapsed() > Duration::from_secs(2) {
            let secs = first_frame
                .map(|t| t.elapsed().as_secs_f64())
                .unwrap_or(0.0);
            eprintln!(
                "sink: {} frames ({:.1}/s), {} objects done, {} waiting",
                frames_seen.len(),
                frames_seen.len() as f64 / secs.max(1e-9),
                done.len(),
                waiting.len()
            );
            last_live = Instant::now();
        }
        if let Some(e) = &stream_end {
            let all_frames = frames_seen.len() as u64 + dropped_at_classifier >= e.frames_sent;
            if (all_frames && waiting.is_empty() && early.is_empty())
                || last_msg.elapsed() > DRAIN_TIMEOUT
            {
                break;
            }
        }
        if !bus.tick(if idle {
            Duration::from_micros(500)
        } else {
            Duration::ZERO
        }) {
            interrupted = true;
            break;
        }
    }
    let lost = waiting.len() as u64;
    for (_, mut line) in waiting.drain() {
        line.set_lost();
        finish(&mut w, line, None, &mut outcomes)?;
    }
    let frames_sent = stream_end.map(|e| e.frames_sent);
    let received = frames_seen.len() as u64;
    let elapsed = first_frame
        .map(|t| t.elapsed().as_secs_f64())
        .unwrap_or(0.0);
    let mut ran = Vec::new();
    for (bit, name) in [
        (stage::CLASSIFY, "classify"),
        (stage::COARSE, "coarse"),
        (stage::REFINE, "refine"),
    ] {
        if stages & bit != 0 {
            ran.push(name);
        }
    }
    if stages & stage::CLASSIFY == 0 && received > 0 {
        ran.insert(0, "ground-truth instances (classifier disabled)");
    }
    let summary = json!({
        "run": cfg.run,
        "stages_ran": ran,
        "frames_sent": frames_sent,
        "frames_received": received,
        "frames_dropped": {
            "classifier_input_queue": dropped_at_classifier,
            "unaccounted": frames_sent.map(|s| s.saturating_sub(received + dropped_at_classifier)),
        },
        "objects": done.len() as u64 + lost,
        "objects_over_message_limit": overflow,
        "outcomes": outcomes,
        "lost": lost,
        "duplicates": duplicates,
        "results_without_detection": early.len(),
        "interrupted": interrupted,
        "elapsed_s": elapsed,
        "fps": received as f64 / elapsed.max(1e-9),
        "wall_s": started.elapsed().as_secs_f64(),
    });
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary).expect("json"))
        .map_err(io(&path))?;
    Ok(())
}
