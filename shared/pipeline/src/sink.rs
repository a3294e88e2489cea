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
//!
//! The state is bounded on an endless run: a frame more than `sink.max_open_frames` behind
//! the newest one is closed (its missing objects written as `lost`, its result published), and
//! a result for a closed frame is counted as late and not written. A result is taken only for
//! an object the classifier announced as dispatched, the first one for it: a result for a
//! frame not yet announced waits, within `sink.max_open_frames` of the newest frame and up
//! to that many frames' objects; any other is counted (`results_without_detection`) and
//! dropped.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use posepipe_ipc::msg::*;
use posepipe_ipc::node::{Input, Output, SliceInput};
use posepipe_ipc::published::FrameResult;
use posepipe_ipc::{clock, topics, Node, Stage};

use crate::StageError;
use posepipe_config::record::{FramesDropped, ObjectRecord, Summary};
use posepipe_config::topology::{Results, Topology};
use posepipe_config::Config;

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

/// The sink's books: records waiting for results, results waiting for their records, all
/// keyed (seq, obj_index) and ordered so frames behind the watermark are cut off at once.
struct Books {
    results: Out,
    bop: Out,
    /// The object's line, waiting for its result.
    waiting: BTreeMap<(u64, u32), ObjectRecord>,
    /// Results whose frame's detections have not arrived (bounded: [`Books::may_hold`]).
    early: BTreeMap<(u64, u32), (PoseResult, Answer)>,
    /// Dispatched objects that have their result, and the answer it was.
    done: BTreeMap<(u64, u32), Answer>,
    /// `sink.max_open_frames`.
    window: u64,
    /// Frames whose detections arrived (at or above the watermark).
    seen: BTreeSet<u64>,
    /// Frames below this seq are closed.
    watermark: u64,
    outcomes: BTreeMap<String, u64>,
    /// Records written (one per object).
    written: u64,
    lost: u64,
    duplicates: u64,
    second_answers: u64,
    late: u64,
    results_without_detection: u64,
    closed_by_watermark: u64,
    /// Frames waiting for some of their objects' outcomes, before they are published.
    frames: BTreeMap<u64, OpenFrame>,
    publisher: Output<FrameResult>,
    published: u32,
    /// Capture to published, per frame.
    capture_to_result: posepipe_config::latency::Histogram,
}

/// Who answered a job: its attempt, and whether the dispatcher gave it up (`failed`) or a
/// stage registered it. A job may be answered twice, and no message was heard twice: both
/// attempts of a retried job (its first worker's result was on its way when the worker
/// looked gone), or a worker's result and the dispatcher giving up on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Answer {
    attempt: u32,
    given_up: bool,
}

/// A frame's result being filled in: the objects' slots, and which are still open.
struct OpenFrame {
    result: FrameResult,
    open: u32,
}

impl Books {
    /// Empty books writing `results.jsonl` and `results_bop.csv` (its header) under `out`.
    fn new(out: &Path, publisher: Output<FrameResult>, window: u64) -> Result<Books, StageError> {
        let mut books = Books {
            results: Out::create(out.join("results.jsonl"))?,
            bop: Out::create(out.join("results_bop.csv"))?,
            waiting: BTreeMap::new(),
            early: BTreeMap::new(),
            done: BTreeMap::new(),
            window,
            seen: BTreeSet::new(),
            watermark: 0,
            outcomes: BTreeMap::new(),
            written: 0,
            lost: 0,
            duplicates: 0,
            second_answers: 0,
            late: 0,
            results_without_detection: 0,
            closed_by_watermark: 0,
            frames: BTreeMap::new(),
            publisher,
            published: 0,
            capture_to_result: Default::default(),
        };
        books.bop.line("scene_id,im_id,obj_id,score,R,t,time")?;
        Ok(books)
    }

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
        self.written += 1;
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
        if result.capture_ns > 0 && result.published_ns >= result.capture_ns {
            self.capture_to_result
                .add(result.published_ns - result.capture_ns);
        }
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
            // A result that came for it anyway answers no job.
            self.results_without_detection += self.early.remove(&key).is_some() as u64;
            return self.finish(rec, None);
        }
        match self.early.remove(&key) {
            Some((r, answer)) => {
                self.done.insert(key, answer);
                self.finish(rec, Some(&r))
            }
            None => {
                self.waiting.insert(key, rec);
                Ok(())
            }
        }
    }

    /// A result; `given_up`: the dispatcher's (`failed`), not a stage's.
    fn result(&mut self, r: PoseResult, given_up: bool) -> Result<(), StageError> {
        let answer = Answer {
            attempt: r.attempt,
            given_up,
        };
        let key = (r.seq, r.obj_index);
        if r.seq < self.watermark {
            self.late += 1;
        } else if let Some(&first) = self.done.get(&key) {
            // The first answer is the record.
            if first == answer {
                self.duplicates += 1;
            } else {
                self.second_answers += 1;
            }
        } else if let Some(rec) = self.waiting.remove(&key) {
            self.done.insert(key, answer);
            self.finish(rec, Some(&r))?;
        } else if let Some((_, first)) = self.early.get(&key) {
            if *first == answer {
                self.duplicates += 1;
            } else {
                self.second_answers += 1;
            }
        } else if self.seen.contains(&r.seq) || !self.may_hold(r.seq) {
            // Its frame came without this object dispatched, or it is too far ahead.
            self.results_without_detection += 1;
        } else {
            self.early.insert(key, (r, answer));
        }
        Ok(())
    }

    /// A result for frame `seq`, not announced yet, may wait for its detections: within
    /// the window of the newest frame announced, and while the results waiting fit that
    /// many frames' objects.
    fn may_hold(&self, seq: u64) -> bool {
        let newest = self
            .seen
            .last()
            .map_or(self.watermark, |s| (*s).max(self.watermark));
        seq <= newest.saturating_add(self.window)
            && self.early.len() < self.window as usize * MAX_OBJECTS
    }

    /// Writes the still-waiting objects of `waiting` as lost, in order.
    fn write_lost(
        &mut self,
        waiting: BTreeMap<(u64, u32), ObjectRecord>,
        reason: &str,
    ) -> Result<(), StageError> {
        for (_, mut rec) in waiting {
            rec.set_lost(reason);
            self.lost += 1;
            self.finish(rec, None)?;
        }
        Ok(())
    }

    /// Moves the watermark to `seq` and closes every frame below it.
    fn close_below(&mut self, seq: u64) -> Result<(), StageError> {
        if seq <= self.watermark {
            return Ok(());
        }
        self.watermark = seq;
        let cut = (seq, 0);
        let keep = self.waiting.split_off(&cut);
        let old = std::mem::replace(&mut self.waiting, keep);
        let frames: BTreeSet<u64> = old.keys().map(|k| k.0).collect();
        self.closed_by_watermark += frames.len() as u64;
        self.write_lost(
            old,
            "its frame fell behind the sink's watermark (sink.max_open_frames)",
        )?;
        let keep = self.early.split_off(&cut);
        self.results_without_detection += std::mem::replace(&mut self.early, keep).len() as u64;
        self.done = self.done.split_off(&cut);
        self.seen = self.seen.split_off(&seq);
        let keep = self.frames.split_off(&seq);
        for (_, f) in std::mem::replace(&mut self.frames, keep) {
            self.publish(f.result)?;
        }
        Ok(())
    }
}

/// How often the sink prints its live line.
const LIVE_PERIOD: Duration = Duration::from_secs(2);

/// What the sink counts about the stream, beside its [`Books`] of objects.
#[derive(Debug, Default)]
struct Stream {
    first_frame: Option<Instant>,
    end: Option<StreamEnd>,
    received: u64,
    next_seq: u64,
    dropped_at_classifier: u64,
    stale_at_classifier: u64,
    dropped_detections: u64,
    overflow: u64,
    /// The stages that ran (`stage::*` bits, from the detections).
    stages: u32,
    empty_frames: BTreeMap<String, u64>,
    interrupted: bool,
}

/// The sink process: books every detection and result, publishes complete frames.
struct Sink {
    books: Books,
    stream: Stream,
    detections: Input<Detections>,
    /// Final results: the refiner's (`poses`) or the workers' (`coarse`, refinement off),
    /// and the dispatcher's `failed`.
    poses: Option<Input<PoseResult>>,
    failed: Option<Input<PoseResult>>,
    coarse: Option<SliceInput<PoseResult, f32>>,
    /// With `coarse` (refinement off): each coarse result taken, to the dispatcher.
    done: Option<Output<JobDone>>,
    end: Input<StreamEnd>,
    last_msg: Instant,
    last_live: Instant,
}

/// What happens to the sink: a message on one of its inputs, or its live line is due.
// One event at a time, moved once: boxing the messages would only add an allocation each.
#[allow(clippy::large_enum_variant)]
enum Event {
    Detections(Detections),
    /// A result, and whether the dispatcher gave its job up.
    Result(PoseResult, bool),
    StreamEnd(StreamEnd),
    Live,
}

impl Sink {
    fn on_detections(&mut self, d: Detections) -> Result<(), StageError> {
        let (books, st) = (&mut self.books, &mut self.stream);
        st.first_frame.get_or_insert_with(Instant::now);
        let mut tr = d.trace;
        tr.mark(Point::SinkIn);
        if d.seq < books.watermark {
            books.late += 1;
            return Ok(());
        }
        if !books.seen.insert(d.seq) {
            books.duplicates += 1;
            return Ok(());
        }
        st.received += 1;
        st.stages = d.stages;
        st.dropped_at_classifier += d.frames_dropped_before;
        st.stale_at_classifier += d.frames_stale_before;
        // A gap the classifier did not report was lost on the detections queue.
        if d.seq >= st.next_seq {
            let gap = d.seq - st.next_seq;
            let reported = d.frames_dropped_before + d.frames_stale_before;
            st.dropped_detections += gap.saturating_sub(reported);
            st.next_seq = d.seq + 1;
        }
        st.overflow += d.overflow as u64;
        if let Some(e) = EmptyFrame::from_u32(d.empty) {
            *st.empty_frames.entry(e.name().to_string()).or_default() += 1;
        }
        books.open_frame(&d, &tr)?;
        for det in d.objects() {
            let dispatched = det.state() == Some(ObjectState::Dispatched);
            books.detection(ObjectRecord::detection(&d, det, &tr), dispatched)?;
        }
        let window = books.window;
        books.close_below(d.seq.saturating_sub(window))
    }

    fn on_live(&mut self) {
        let st = &self.stream;
        let secs = st.first_frame.map_or(0.0, |t| t.elapsed().as_secs_f64());
        eprintln!(
            "sink: {} frames ({:.1}/s), {} objects done, {} waiting",
            st.received,
            st.received as f64 / secs.max(1e-9),
            self.books.written,
            self.books.waiting.len()
        );
        self.last_live = Instant::now();
    }

    fn take(&mut self) -> Result<Option<Event>, StageError> {
        if let Some(d) = self.detections.recv()? {
            return Ok(Some(Event::Detections(d)));
        }
        if let Some(r) = self.poses.as_ref().map(Input::recv).transpose()?.flatten() {
            return Ok(Some(Event::Result(r, false)));
        }
        if let Some(r) = self.failed.as_ref().map(Input::recv).transpose()?.flatten() {
            return Ok(Some(Event::Result(r, true)));
        }
        if let (Some(c), Some(done)) = (&self.coarse, &self.done) {
            if let Some(s) = c.recv()? {
                done.send(JobDone::taken(s.header()))?;
                return Ok(Some(Event::Result(*s.header(), false)));
            }
        }
        Ok(self.end.recv()?.map(Event::StreamEnd))
    }
}

impl Stage for Sink {
    type Event = Event;
    type Error = StageError;

    fn next_event(&mut self) -> Result<Option<Event>, StageError> {
        let event = self.take()?;
        if event.is_some() {
            self.last_msg = Instant::now();
            return Ok(event);
        }
        Ok((self.last_live.elapsed() > LIVE_PERIOD).then_some(Event::Live))
    }

    fn handle(&mut self, event: Event) -> Result<(), StageError> {
        match event {
            Event::Detections(d) => self.on_detections(d),
            Event::Result(r, given_up) => self.books.result(r, given_up),
            Event::StreamEnd(e) => {
                self.stream.end = Some(e);
                Ok(())
            }
            Event::Live => {
                self.on_live();
                Ok(())
            }
        }
    }

    fn wake_at(&self) -> Option<Instant> {
        let live = self.last_live + LIVE_PERIOD;
        let drain = self.stream.end.map(|_| self.last_msg + DRAIN_TIMEOUT);
        Some(drain.map_or(live, |d| d.min(live)))
    }

    /// The stream has ended and every frame and object is accounted for, or no message came
    /// for [`DRAIN_TIMEOUT`] since.
    fn finished(&self) -> bool {
        let st = &self.stream;
        let Some(e) = &st.end else {
            return false;
        };
        let all_frames =
            st.received + st.dropped_at_classifier + st.stale_at_classifier + st.dropped_detections
                >= e.frames_sent;
        // With every frame in, a result still early answers no frame: it does not hold the
        // run open.
        (all_frames && self.books.waiting.is_empty()) || self.last_msg.elapsed() > DRAIN_TIMEOUT
    }

    fn stop(&mut self) -> Result<(), StageError> {
        self.stream.interrupted = true;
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
    let (poses, coarse, failed) = match Topology::of(cfg).results() {
        Results::None => (None, None, None),
        Results::Poses => {
            let poses = node.input(&topics::poses(q.poses))?;
            (Some(poses), None, Some(node.input(&topics::failed())?))
        }
        Results::Coarse => {
            let coarse = node.input(&topics::coarse(q.coarse))?;
            (None, Some(coarse), Some(node.input(&topics::failed())?))
        }
    };
    let started = Instant::now();
    let mut sink = Sink {
        books: Books::new(
            out,
            node.output(&topics::results(q.results))?,
            cfg.sink.max_open_frames.max(1),
        )?,
        stream: Stream::default(),
        detections,
        poses,
        failed,
        done: match coarse {
            Some(_) => Some(node.output(&topics::done())?),
            None => None,
        },
        coarse,
        end: node.input(&topics::stream_end())?,
        last_msg: Instant::now(),
        last_live: Instant::now(),
    };
    node.run(&mut sink)?;
    let Sink {
        mut books, stream, ..
    } = sink;
    let waiting = std::mem::take(&mut books.waiting);
    books.write_lost(waiting, "no result reached the sink before it stopped")?;
    books.close()?;
    let mut summary = summarize(cfg, &books, &stream, started);
    crate::report::add_refused(&mut summary, "sink", &node.refused());
    write_file(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary).expect("json"),
    )
}

/// The run's summary from the sink's books and its stream counts.
fn summarize(cfg: &Config, books: &Books, st: &Stream, started: Instant) -> Summary {
    let frames_sent = st.end.map(|e| e.frames_sent);
    let elapsed = st.first_frame.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let mut ran: Vec<String> = [
        (stage::CLASSIFY, "classify"),
        (stage::COARSE, "coarse"),
        (stage::REFINE, "refine"),
    ]
    .iter()
    .filter(|(bit, _)| st.stages & bit != 0)
    .map(|(_, name)| name.to_string())
    .collect();
    if st.stages & stage::CLASSIFY == 0 && st.received > 0 {
        ran.insert(0, "ground-truth instances (classifier disabled)".into());
    }
    let skipped_by_reason = st.end.map_or_else(BTreeMap::new, |e| {
        SkipReason::ALL
            .iter()
            .zip(e.skipped_by_reason)
            .filter(|(_, n)| *n > 0)
            .map(|(why, n)| (why.name().to_string(), n))
            .collect()
    });
    let accounted =
        st.received + st.dropped_at_classifier + st.stale_at_classifier + st.dropped_detections;
    Summary {
        run: cfg.run.clone(),
        stages_ran: ran,
        frames_sent,
        frames_skipped_at_source: st.end.map_or(0, |e| e.frames_skipped),
        frames_skipped_by_reason: skipped_by_reason,
        frames_received: st.received,
        frames_dropped: FramesDropped {
            classifier_input_queue: st.dropped_at_classifier,
            stale: st.stale_at_classifier,
            detections_queue: st.dropped_detections,
            unaccounted: frames_sent.map(|s| s.saturating_sub(accounted)),
        },
        objects: books.written,
        frames_without_objects: st.empty_frames.clone(),
        objects_over_message_limit: st.overflow,
        outcomes: books.outcomes.clone(),
        lost: books.lost,
        duplicates: books.duplicates,
        second_answers: books.second_answers,
        late_results: books.late,
        frames_closed_by_watermark: books.closed_by_watermark,
        refused_messages: BTreeMap::new(),
        results_without_detection: books.early.len() as u64 + books.results_without_detection,
        interrupted: st.interrupted,
        elapsed_s: elapsed,
        fps: st.received as f64 / elapsed.max(1e-9),
        wall_s: started.elapsed().as_secs_f64(),
        capture_to_result: books.capture_to_result.percentiles(),
        camera: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn books(dir: &Path, node: &Node) -> Books {
        let q = posepipe_ipc::Queue::new(4, posepipe_ipc::Policy::DropOldest);
        Books::new(dir, node.output(&topics::results(q)).unwrap(), 16).unwrap()
    }

    fn frame(seq: u64) -> Detections {
        let mut d = Detections {
            seq,
            count: 1,
            ..Default::default()
        };
        d.objects[0].state = ObjectState::Dispatched as u32;
        d
    }

    #[test]
    fn the_watermark_closes_old_frames_and_counts_their_results_late() {
        let dir = std::env::temp_dir().join(format!("pp-sink-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let node = Node::new(&format!("sinkt{}", std::process::id()), "sink").unwrap();
        let mut b = books(&dir, &node);
        // Frames 0..10 each wait for one result; frame 3's result arrives in time.
        for seq in 0..10 {
            let d = frame(seq);
            b.seen.insert(seq);
            b.open_frame(&d, &d.trace).unwrap();
            let rec = ObjectRecord::detection(&d, &d.objects[0], &d.trace);
            b.detection(rec, true).unwrap();
        }
        let result = |seq| PoseResult {
            seq,
            status: JobStatus::Found as u32,
            ..Default::default()
        };
        b.result(result(3), false).unwrap();
        b.result(result(12), false).unwrap(); // ahead of its detections
        b.close_below(6).unwrap();
        assert_eq!((b.lost, b.closed_by_watermark), (5, 5), "frames 0-2, 4, 5");
        assert_eq!(b.written, 6);
        assert_eq!(b.published, 6, "closed frames are published");
        assert!(b.waiting.keys().all(|k| k.0 >= 6) && b.done.keys().all(|k| k.0 >= 6));
        assert!(b.seen.iter().all(|s| *s >= 6));
        // Late and early results: counted, not written; the state holds only open frames.
        b.result(result(2), false).unwrap();
        b.result(result(3), false).unwrap();
        assert_eq!((b.late, b.duplicates), (2, 0));
        assert_eq!(b.waiting.len(), 4);
        b.close_below(20).unwrap();
        assert_eq!((b.lost, b.results_without_detection), (9, 1));
        assert!(b.waiting.is_empty() && b.early.is_empty() && b.frames.is_empty());
        let lines = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
        assert_eq!(lines.lines().count(), 10, "every object once");
        assert!(lines.contains("watermark"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn only_announced_objects_take_a_result_and_early_ones_are_bounded() {
        let dir = std::env::temp_dir().join(format!("pp-sink-ann-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let node = Node::new(&format!("sinka{}", std::process::id()), "sink").unwrap();
        let mut b = books(&dir, &node);
        let result = |seq, obj_index, view| PoseResult {
            seq,
            obj_index,
            view,
            status: JobStatus::Found as u32,
            ..Default::default()
        };
        // Frame 0: object 0 dispatched, object 1 not.
        let mut d = frame(0);
        d.count = 2;
        (d.objects[1].obj_index, d.objects[1].state) = (1, ObjectState::NoPoints as u32);
        b.seen.insert(0);
        b.open_frame(&d, &d.trace).unwrap();
        for det in d.objects() {
            let rec = ObjectRecord::detection(&d, det, &d.trace);
            b.detection(rec, det.state() == Some(ObjectState::Dispatched))
                .unwrap();
        }
        b.result(result(0, 1, 5), false).unwrap(); // not dispatched
        b.result(result(0, 2, 5), false).unwrap(); // no such object
        assert_eq!(b.results_without_detection, 2);
        b.result(result(0, 0, 1), false).unwrap();
        b.result(result(0, 0, 2), false).unwrap(); // a second copy never wins
        assert_eq!(b.duplicates, 1);
        // A retried job's other attempt, and the dispatcher giving up on it: second answers.
        let retry = PoseResult {
            attempt: 1,
            ..result(0, 0, 3)
        };
        b.result(retry, false).unwrap();
        b.result(result(0, 0, 3), true).unwrap();
        assert_eq!((b.duplicates, b.second_answers), (1, 2));
        // Results far ahead of any announced frame are not held; near ones are, up to the
        // window's worth of objects.
        b.result(result(1_000_000, 0, 1), false).unwrap();
        assert_eq!((b.early.len(), b.results_without_detection), (0, 3));
        for i in 0..(16 * MAX_OBJECTS as u32 + 10) {
            b.result(result(1 + (i as u64 % 16), i, 1), false).unwrap();
        }
        assert_eq!(b.early.len(), 16 * MAX_OBJECTS);
        // The first result of an early object is the one written.
        b.result(result(1, 0, 7), false).unwrap();
        assert_eq!(b.duplicates, 2);
        let mut d = frame(1);
        d.objects[0].obj_index = 0;
        b.seen.insert(1);
        b.open_frame(&d, &d.trace).unwrap();
        let rec = ObjectRecord::detection(&d, &d.objects[0], &d.trace);
        b.detection(rec, true).unwrap();
        let lines = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
        let views: Vec<u64> = lines
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|v| v["view"].as_u64())
            .collect();
        assert_eq!(views, [1, 1], "{lines}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
