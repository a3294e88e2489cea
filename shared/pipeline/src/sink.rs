//! sink: accounts for every frame and every object exactly once and writes
//! - `results.jsonl`: one line per object of every frame that reached the classifier: its
//!   state (dispatched, skipped by cadence, no points, ...), the pose result when it was
//!   registered, the ground truth, and the trace (monotonic ns at each point);
//! - `results_bop.csv`: BOP's results format (scene_id,im_id,obj_id,score,R,t,time; R
//!   row-major, t in mm, time in s: capture to sink) for every found pose;
//! - `summary.json` ([`Summary`]): stages that ran, frames sent / skipped / received /
//!   dropped, objects by outcome, jobs lost, duplicates (must be 0), throughput;
//! - `config.toml`: the effective config of the run, every default written out;
//!
//! and publishes every frame's result, once all its objects have their outcome, on the run's
//! `results` service ([`posepipe_ipc::published`]), then one end-of-run message.
//!
//! Results come from the refiner (or the workers, when refinement is off) and, for jobs the
//! dispatcher gave up on, from the `failed` service. The run ends when the frame-source's
//! [`StreamEnd`] has arrived and every dispatched object has its result, or no message came
//! for `DRAIN_TIMEOUT` (then the missing ones are written as `lost`). Lines are flushed as
//! they are written: an interrupted run keeps its results.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use posepipe_ipc::msg::*;
use posepipe_ipc::node::Output;
use posepipe_ipc::published::FrameResult;
use posepipe_ipc::{clock, topics, Flow, Node};

use crate::record::{FramesDropped, ObjectRecord, Summary};
use crate::{Config, StageError};

/// How long the sink waits without any message, once the stream has ended.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(15);

/// An output file, flushed line by line.
struct Out {
    path: PathBuf,
    w: BufWriter<File>,
}

impl Out {
    fn create(path: PathBuf) -> Result<Out, StageError> {
        let w = File::create(&path)
            .map(BufWriter::new)
            .map_err(|source| StageError::Io {
                path: path.clone(),
                source,
            })?;
        Ok(Out { path, w })
    }

    fn line(&mut self, text: &str) -> Result<(), StageError> {
        writeln!(self.w, "{text}")
            .and_then(|_| self.w.flush())
            .map_err(|source| StageError::Io {
                path: self.path.clone(),
                source,
            })
    }
}

fn write_file(path: &Path, text: &str) -> Result<(), StageError> {
    std::fs::write(path, text).map_err(|source| StageError::Io {
        path: path.to_owned(),
        source,
    })
}

/// The sink's books: records waiting for results, results waiting for their records.
struct Books {
    results: Out,
    bop: Out,
    /// (seq, obj_index) -> the object's line, waiting for its result.
    waiting: HashMap<(u64, u32), ObjectRecord>,
    early: HashMap<(u64, u32), PoseResult>,
    done: HashSet<(u64, u32)>,
    outcomes: BTreeMap<String, u64>,
    duplicates: u64,
    /// Frames waiting for some of their objects' outcomes, before they are published.
    frames: BTreeMap<u64, OpenFrame>,
    publisher: Output<FrameResult>,
    published: u32,
}

/// A frame's result being filled in: the objects' slots, and which are still open.
struct OpenFrame {
    result: FrameResult,
    open: u32,
}

impl Books {
    fn finish(&mut self, mut rec: ObjectRecord, r: Option<&PoseResult>) -> Result<(), StageError> {
        if let Some(r) = r {
            let mut tr = r.trace;
            tr.mark(Point::SinkIn);
            rec.set_result(r, &tr);
            if let Some(line) = rec.bop_line() {
                self.bop.line(&line)?;
            }
        }
        *self.outcomes.entry(rec.outcome().to_string()).or_default() += 1;
        let line = serde_json::to_string(&rec).expect("records serialize");
        self.results.line(&line)?;
        self.fill(&rec)
    }

    /// Opens the published result of a frame; its objects fill it as they finish.
    fn open_frame(&mut self, d: &Detections, trace: &Trace) -> Result<(), StageError> {
        let objects = d.objects();
        let mut result = FrameResult {
            seq: d.seq,
            capture_ns: trace.at(Point::Capture).unwrap_or(0),
            classify_ns: d.classify_ns,
            scene_id: d.scene_id,
            im_id: d.im_id,
            count: objects.len() as u32,
            overflow: d.overflow,
            empty: d.empty,
            ..Default::default()
        };
        for (slot, det) in result.objects.iter_mut().zip(objects) {
            slot.obj_index = det.obj_index;
        }
        let open = (1u32 << objects.len()) - 1;
        self.frames.insert(d.seq, OpenFrame { result, open });
        self.publish_if_complete(d.seq)
    }

    /// Puts a finished object into its frame's result.
    fn fill(&mut self, rec: &ObjectRecord) -> Result<(), StageError> {
        let Some(f) = self.frames.get_mut(&rec.seq) else {
            return Ok(());
        };
        let n = f.result.objects().len();
        let slot = (0..n)
            .find(|&i| f.open & (1 << i) != 0 && f.result.objects[i].obj_index == rec.obj_index);
        if let Some(i) = slot {
            f.result.objects[i] = rec.published();
            f.open &= !(1 << i);
        }
        self.publish_if_complete(rec.seq)
    }

    fn publish_if_complete(&mut self, seq: u64) -> Result<(), StageError> {
        if self.frames.get(&seq).is_some_and(|f| f.open == 0) {
            let f = self.frames.remove(&seq).expect("present");
            self.publish(f.result)?;
        }
        Ok(())
    }

    fn publish(&mut self, mut result: FrameResult) -> Result<(), StageError> {
        result.frames = self.published;
        result.published_ns = clock::now_ns();
        self.publisher.send(result)?;
        self.published += 1;
        Ok(())
    }

    /// Publishes the frames still open (their missing objects never came) and the end of
    /// the run.
    fn close(&mut self) -> Result<(), StageError> {
        for (_, f) in std::mem::take(&mut self.frames) {
            self.publish(f.result)?;
        }
        let end = FrameResult {
            end_of_run: 1,
            frames: self.published,
            published_ns: clock::now_ns(),
            ..Default::default()
        };
        self.publisher.send(end)?;
        Ok(())
    }

    fn detection(&mut self, rec: ObjectRecord, dispatched: bool) -> Result<(), StageError> {
        let key = (rec.seq, rec.obj_index);
        if !dispatched {
            self.done.insert(key);
            return self.finish(rec, None);
        }
        match self.early.remove(&key) {
            Some(r) => {
                self.done.insert(key);
                self.finish(rec, Some(&r))
            }
            None => {
                self.waiting.insert(key, rec);
                Ok(())
            }
        }
    }

    fn result(&mut self, r: PoseResult) -> Result<(), StageError> {
        let key = (r.seq, r.obj_index);
        if self.done.contains(&key) {
            self.duplicates += 1;
        } else if let Some(rec) = self.waiting.remove(&key) {
            self.done.insert(key);
            self.finish(rec, Some(&r))?;
        } else {
            self.early.insert(key, r);
        }
        Ok(())
    }
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let out = &cfg.sink.out;
    std::fs::create_dir_all(out).map_err(|source| StageError::Io {
        path: out.clone(),
        source,
    })?;
    write_file(
        &out.join("config.toml"),
        &toml::to_string(cfg).expect("configs serialize"),
    )?;
    let node = Node::new(&cfg.run, "sink")?;
    let q = &cfg.queues;
    let detections = node.input(&topics::detections(q.detections))?;
    // Final results: the refiner's, or the workers' when refinement is off.
    let (poses, coarse, failed) = if !cfg.coarse.enabled {
        (None, None, None)
    } else if cfg.refine.enabled {
        let poses = node.input(&topics::poses(q.poses))?;
        (Some(poses), None, Some(node.input(&topics::failed())?))
    } else {
        let coarse = node.input(&topics::coarse(q.coarse))?;
        (None, Some(coarse), Some(node.input(&topics::failed())?))
    };
    let end = node.input(&topics::stream_end())?;
    let mut books = Books {
        results: Out::create(out.join("results.jsonl"))?,
        bop: Out::create(out.join("results_bop.csv"))?,
        waiting: HashMap::new(),
        early: HashMap::new(),
        done: HashSet::new(),
        outcomes: BTreeMap::new(),
        duplicates: 0,
        frames: BTreeMap::new(),
        publisher: node.output(&topics::results(q.results))?,
        published: 0,
    };
    books.bop.line("scene_id,im_id,obj_id,score,R,t,time")?;

    let started = Instant::now();
    let mut first_frame: Option<Instant> = None;
    let (mut last_msg, mut last_live) = (Instant::now(), Instant::now());
    let mut stream_end: Option<StreamEnd> = None;
    let mut frames_seen: HashSet<u64> = HashSet::new();
    let (mut dropped_at_classifier, mut overflow, mut stages) = (0u64, 0u64, 0u32);
    let mut interrupted = false;
    let mut empty_frames: BTreeMap<String, u64> = BTreeMap::new();

    node.run(|stopping| {
        if stopping {
            interrupted = true;
            return Ok::<_, StageError>(Flow::Done);
        }
        let mut busy = false;
        while let Some(d) = detections.recv()? {
            busy = true;
            first_frame.get_or_insert_with(Instant::now);
            let mut tr = d.trace;
            tr.mark(Point::SinkIn);
            stages = d.stages;
            dropped_at_classifier += d.frames_dropped_before;
            overflow += d.overflow as u64;
            if !frames_seen.insert(d.seq) {
                books.duplicates += 1;
                continue;
            }
            if let Some(e) = EmptyFrame::from_u32(d.empty) {
                *empty_frames.entry(e.name().to_string()).or_default() += 1;
            }
            books.open_frame(&d, &tr)?;
            for det in d.objects() {
                let dispatched = det.state == ObjectState::Dispatched as u32;
                books.detection(ObjectRecord::detection(&d, det, &tr), dispatched)?;
            }
        }
        for input in [&poses, &failed].into_iter().flatten() {
            while let Some(r) = input.recv()? {
                busy = true;
                books.result(r)?;
            }
        }
        if let Some(c) = &coarse {
            while let Some(s) = c.recv()? {
                busy = true;
                books.result(*s.header())?;
            }
        }
        if let Some(e) = end.recv()? {
            stream_end = Some(e);
            busy = true;
        }
        if busy {
            last_msg = Instant::now();
        }
        if last_live.elapsed() > Duration::from_secs(2) {
            let secs = first_frame.map_or(0.0, |t| t.elapsed().as_secs_f64());
            eprintln!(
                "sink: {} frames ({:.1}/s), {} objects done, {} waiting",
                frames_seen.len(),
                frames_seen.len() as f64 / secs.max(1e-9),
                books.done.len(),
                books.waiting.len()
            );
            last_live = Instant::now();
        }
        if let Some(e) = &stream_end {
            let all_frames = frames_seen.len() as u64 + dropped_at_classifier >= e.frames_sent;
            let all_objects = books.waiting.is_empty() && books.early.is_empty();
            if (all_frames && all_objects) || last_msg.elapsed() > DRAIN_TIMEOUT {
                return Ok(Flow::Done);
            }
        }
        Ok(if busy { Flow::Busy } else { Flow::Idle })
    })?;
    let lost = books.waiting.len() as u64;
    let mut waiting: Vec<_> = books.waiting.drain().collect();
    waiting.sort_by_key(|(k, _)| *k);
    for (_, mut line) in waiting {
        line.set_lost();
        books.finish(line, None)?;
    }
    books.close()?;
    let frames_sent = stream_end.map(|e| e.frames_sent);
    let received = frames_seen.len() as u64;
    let elapsed = first_frame.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let mut ran: Vec<String> = [
        (stage::CLASSIFY, "classify"),
        (stage::COARSE, "coarse"),
        (stage::REFINE, "refine"),
    ]
    .iter()
    .filter(|(bit, _)| stages & bit != 0)
    .map(|(_, name)| name.to_string())
    .collect();
    if stages & stage::CLASSIFY == 0 && received > 0 {
        ran.insert(0, "ground-truth instances (classifier disabled)".into());
    }
    let summary = Summary {
        run: cfg.run.clone(),
        stages_ran: ran,
        frames_sent,
        frames_skipped_at_source: stream_end.map_or(0, |e| e.frames_skipped),
        frames_received: received,
        frames_dropped: FramesDropped {
            classifier_input_queue: dropped_at_classifier,
            unaccounted: frames_sent.map(|s| s.saturating_sub(received + dropped_at_classifier)),
        },
        objects: books.done.len() as u64 + lost,
        frames_without_objects: empty_frames,
        objects_over_message_limit: overflow,
        outcomes: books.outcomes.clone(),
        lost,
        duplicates: books.duplicates,
        results_without_detection: books.early.len() as u64,
        interrupted,
        elapsed_s: elapsed,
        fps: received as f64 / elapsed.max(1e-9),
        wall_s: started.elapsed().as_secs_f64(),
    };
    write_file(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary).expect("json"),
    )
}
