//! Reads a live run's results from another process: every frame's objects, with instance,
//! score, outcome and `camera_from_model`, from the `posepipe/<run>/results` service.
//!
//! Usage: subscribe_results RUN [QUEUE_DEPTH]  (start it before or during `posepipe launch`;
//! it ends at the run's end-of-run message or on Ctrl-C).

use posepipe_ipc::msg::ObjectState;
use posepipe_ipc::node::Input;
use posepipe_ipc::published::{FrameResult, ResultStatus};
use posepipe_ipc::{clock, topics, BusError, Node, Policy, Queue, Stage};

fn status_name(status: u32) -> &'static str {
    match status {
        s if s == ResultStatus::Found as u32 => "found",
        s if s == ResultStatus::NotFound as u32 => "not_found",
        s if s == ResultStatus::Failed as u32 => "failed",
        s if s == ResultStatus::Lost as u32 => "lost",
        _ => "-",
    }
}

fn print_frame(f: &FrameResult) {
    let latency_ms = f.published_ns.saturating_sub(f.capture_ns) as f64 / 1e6;
    let age_ms = clock::now_ns().saturating_sub(f.published_ns) as f64 / 1e6;
    println!(
        "frame seq={} scene={} im={} objects={} capture_to_publish_ms={latency_ms:.1} \
         publish_to_here_ms={age_ms:.3}",
        f.seq, f.scene_id, f.im_id, f.count
    );
    for o in f.objects() {
        let state = ObjectState::from_u32(o.state).map_or("?", ObjectState::name);
        let m = &o.camera_from_model;
        let pose = if o.status == ResultStatus::Found as u32 {
            format!(
                " t_m=({:.3},{:.3},{:.3}) fitness={:.2}",
                m[3], m[7], m[11], o.fitness
            )
        } else {
            String::new()
        };
        println!(
            "  object seq={} index={} obj_id={} score={:.2} state={state} status={}{pose}",
            f.seq,
            o.obj_index,
            o.obj_id,
            o.score,
            status_name(o.status)
        );
    }
}

/// Prints every frame result until the run's end-of-run message.
struct Printer {
    input: Input<FrameResult>,
    received: u64,
    ended: bool,
}

impl Stage for Printer {
    type Event = FrameResult;
    type Error = BusError;

    fn next_event(&mut self) -> Result<Option<FrameResult>, BusError> {
        self.input.recv()
    }

    fn handle(&mut self, f: FrameResult) -> Result<(), BusError> {
        if f.end_of_run == 1 {
            // Frames arrive as they complete (not always in seq order); a subscriber that
            // fell behind lost the oldest.
            println!(
                "end of run: {} frames published, {} received",
                f.frames, self.received
            );
            self.ended = true;
        } else {
            self.received += 1;
            print_frame(&f);
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.ended
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let run = args
        .next()
        .ok_or("usage: subscribe_results RUN [QUEUE_DEPTH]")?;
    let depth: usize = match args.next() {
        Some(d) => d.parse().map_err(|e| format!("QUEUE_DEPTH `{d}`: {e}"))?,
        None => 64,
    };
    // The queue must be the run's (`queues.results`, default 64 drop-oldest).
    let node = Node::new(&run, "results-subscriber")?;
    let input = node.input(&topics::results(Queue::new(depth, Policy::DropOldest)))?;
    node.run(&mut Printer {
        input,
        received: 0,
        ended: false,
    })?;
    Ok(())
}
