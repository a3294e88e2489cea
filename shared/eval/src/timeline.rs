//! `posepipe profile --trace`: the sink's traces as Chrome trace-event JSON, which Perfetto
//! (ui.perfetto.dev) and chrome://tracing open.
//!
//! One track (a trace "process") per pipeline process: the frame-source, the classifier, each
//! worker by its id, the refiner, the sink. Every object line of `results.jsonl` gives one
//! complete slice ("X") per stage it passed (in -> out of a process: read, classify + plan,
//! coarse, ICP), one instant ("i") where the sink heard it, and one flow arrow ("s" -> "f")
//! per hop between processes. Objects of a frame share the frame-level stages (reading,
//! stage 1): each object gets its own row (thread) there, so the slices never overlap.
//! Times are microseconds from the first trace point of the run (CLOCK_MONOTONIC in the file).

use posepipe_ipc::msg::Point;
use serde_json::{json, Value};

/// The stage between two trace points, and the process that ran it.
const STAGES: [(Point, Point, &str, Process); 4] = [
    (
        Point::Capture,
        Point::SourceSent,
        "read frame",
        Process::Source,
    ),
    (
        Point::ClassifierIn,
        Point::ClassifierOut,
        "classify + plan",
        Process::Classifier,
    ),
    (Point::WorkerIn, Point::WorkerOut, "coarse", Process::Worker),
    (Point::RefinerIn, Point::RefinerOut, "icp", Process::Refiner),
];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Process {
    Source,
    Classifier,
    Worker,
    Refiner,
    Sink,
}

/// Trace "pid" of a process; workers from 100 on, by worker id.
fn pid(p: Process, worker: u64) -> u64 {
    match p {
        Process::Source => 1,
        Process::Classifier => 2,
        Process::Worker => 100 + worker,
        Process::Refiner => 3,
        Process::Sink => 4,
    }
}

fn process_of(point: Point) -> Process {
    match point {
        Point::Capture | Point::SourceSent => Process::Source,
        Point::ClassifierIn | Point::ClassifierOut => Process::Classifier,
        Point::WorkerIn | Point::WorkerOut => Process::Worker,
        Point::RefinerIn | Point::RefinerOut => Process::Refiner,
        Point::SinkIn => Process::Sink,
    }
}

/// The trace-event document of `records` (the object lines of a sink's `results.jsonl`);
/// lines without a trace are skipped.
pub fn chrome_trace(records: &[Value]) -> Value {
    let point_ns = |r: &Value, p: Point| r["trace"].get(p.name()).and_then(Value::as_u64);
    let t0 = records
        .iter()
        .flat_map(|r| Point::ALL.iter().filter_map(move |p| point_ns(r, *p)))
        .min()
        .unwrap_or(0);
    let us = |ns: u64| ns.saturating_sub(t0) as f64 / 1e3;
    let mut events = Vec::new();
    let mut workers = std::collections::BTreeSet::new();
    let mut flow_id = 0u64;
    for r in records.iter().filter(|r| r["trace"].is_object()) {
        let worker = r["worker"].as_u64().unwrap_or(0);
        let seq = r["seq"].as_u64().unwrap_or(0);
        let obj = r["obj_index"].as_u64().unwrap_or(0);
        let args = json!({
            "seq": seq, "scene_id": r["scene_id"], "im_id": r["im_id"], "obj_index": obj,
            "instance": r["obj_id"], "status": r["status"], "tracking": r["tracking"],
        });
        // Frame-level processes: one row per object of the frame; job processes run one
        // job at a time.
        let tid = |p: Process| match p {
            Process::Source | Process::Classifier => obj,
            _ => 0,
        };
        let label = format!("frame {seq} object {obj}");
        for (from, to, name, process) in STAGES {
            let (Some(a), Some(b)) = (point_ns(r, from), point_ns(r, to)) else {
                continue;
            };
            if process == Process::Worker {
                workers.insert(worker);
            }
            events.push(json!({
                "name": name, "cat": "stage", "ph": "X", "ts": us(a),
                "dur": us(b) - us(a), "pid": pid(process, worker), "tid": tid(process),
                "args": { "object": label, "detail": args },
            }));
        }
        let sink_in = point_ns(r, Point::SinkIn);
        if let Some(t) = sink_in {
            events.push(json!({
                "name": "result", "cat": "stage", "ph": "i", "s": "t", "ts": us(t),
                "pid": pid(Process::Sink, worker), "tid": 0,
                "args": { "object": label, "detail": args },
            }));
        }
        // Hops: from each process's out point to the next process's in point.
        let present: Vec<(Point, u64)> = Point::ALL
            .iter()
            .filter_map(|p| point_ns(r, *p).map(|ns| (*p, ns)))
            .collect();
        for w in present.windows(2) {
            let ((a, ta), (b, tb)) = (w[0], w[1]);
            let (pa, pb) = (process_of(a), process_of(b));
            if pa == pb {
                continue;
            }
            flow_id += 1;
            let name = format!("{} -> {}", a.name(), b.name());
            // The start binds to the slice it leaves (just before its end), the finish to
            // the slice or instant it enters.
            events.push(json!({
                "name": name, "cat": "hop", "ph": "s", "id": flow_id,
                "ts": (us(ta) - 0.001).max(0.0), "pid": pid(pa, worker), "tid": tid(pa),
            }));
            events.push(json!({
                "name": name, "cat": "hop", "ph": "f", "bp": "e", "id": flow_id,
                "ts": us(tb), "pid": pid(pb, worker), "tid": tid(pb),
            }));
        }
    }
    // Named tracks in pipeline order: source, classifier, workers, refiner, sink.
    let mut meta = vec![
        (pid(Process::Source, 0), "frame-source".to_string(), 0),
        (pid(Process::Classifier, 0), "classifier".to_string(), 1),
        (pid(Process::Refiner, 0), "refiner".to_string(), 1_000_000),
        (pid(Process::Sink, 0), "sink".to_string(), 1_000_001),
    ];
    meta.extend(
        workers
            .iter()
            .map(|w| (pid(Process::Worker, *w), format!("worker {w}"), 2 + w)),
    );
    for (p, name, order) in meta {
        events.push(json!({"name": "process_name", "ph": "M", "pid": p, "args": {"name": name}}));
        events.push(json!({"name": "process_sort_index", "ph": "M", "pid": p,
                           "args": {"sort_index": order}}));
    }
    json!({ "traceEvents": events, "displayTimeUnit": "ms" })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(seq: u64, obj: u64, worker: u64, base: u64) -> Value {
        json!({
            "seq": seq, "obj_index": obj, "worker": worker, "obj_id": 3, "status": "found",
            "trace": {
                "capture": base, "source_sent": base + 1_000, "classifier_in": base + 2_000,
                "classifier_out": base + 5_000, "worker_in": base + 6_000,
                "worker_out": base + 9_000, "refiner_in": base + 10_000,
                "refiner_out": base + 12_000, "sink_in": base + 13_000,
            }
        })
    }

    #[test]
    fn every_stage_of_every_object_is_a_slice_and_every_hop_an_arrow() {
        let records = vec![
            record(0, 0, 0, 1_000_000),
            record(0, 1, 1, 1_000_000),
            json!({"seq": 1, "obj_index": 0, "status": "classified_only",
                   "trace": {"capture": 2_000_000, "source_sent": 2_001_000,
                             "classifier_in": 2_002_000, "classifier_out": 2_003_000,
                             "sink_in": 2_004_000}}),
            json!({"seq": 2, "obj_index": 0}),
        ];
        let doc = chrome_trace(&records);
        let events = doc["traceEvents"].as_array().unwrap();
        let of = |ph: &str| events.iter().filter(|e| e["ph"] == ph).collect::<Vec<_>>();
        // 4 stages x 2 registered objects + 2 for the classified-only one.
        let slices = of("X");
        assert_eq!(slices.len(), 10);
        assert_eq!(of("i").len(), 3, "one sink instant per object");
        // Times from the first point, in microseconds.
        let first = slices.iter().find(|e| e["name"] == "read frame").unwrap();
        assert_eq!(
            (first["ts"].as_f64(), first["dur"].as_f64()),
            (Some(0.0), Some(1.0))
        );
        // Hops: source -> classifier -> worker -> refiner -> sink (4) twice, and 2.
        let (starts, ends) = (of("s"), of("f"));
        assert_eq!((starts.len(), ends.len()), (10, 10));
        for s in &starts {
            let f = ends.iter().find(|f| f["id"] == s["id"]).unwrap();
            assert!(f["ts"].as_f64() >= s["ts"].as_f64());
            assert_ne!(f["pid"], s["pid"], "a hop crosses processes");
        }
        // Each worker is its own named track; the objects of a frame have their own rows.
        let names: Vec<&str> = of("M")
            .iter()
            .filter(|e| e["name"] == "process_name")
            .map(|e| e["args"]["name"].as_str().unwrap())
            .collect();
        assert!(
            names.contains(&"worker 0") && names.contains(&"worker 1"),
            "{names:?}"
        );
        let coarse: Vec<_> = slices.iter().filter(|e| e["name"] == "coarse").collect();
        assert_ne!(coarse[0]["pid"], coarse[1]["pid"]);
        let classify: Vec<_> = slices
            .iter()
            .filter(|e| e["name"] == "classify + plan" && e["args"]["detail"]["seq"] == 0)
            .collect();
        assert_ne!(classify[0]["tid"], classify[1]["tid"]);
        // It is JSON a viewer reads: an object with the events array.
        let text = serde_json::to_string(&doc).unwrap();
        let back: Value = serde_json::from_str(&text).unwrap();
        assert!(back["traceEvents"].is_array());
    }
}
