//! A process as a [`Stage`]: its events in one typed enum, one method per event, and the one
//! loop that feeds them ([`Node::run`]). The loop sleeps in an iceoryx2 `WaitSet` on the
//! notifications of the node's inputs, so an idle stage takes no CPU between messages.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::bus::{BusError, Ipc};
use crate::node::{Node, PROGRESS_PERIOD};

/// One process's reactions. The loop asks for [`Stage::next_event`] until there is none,
/// handles each, then sleeps until a message arrives on one of the node's inputs, the stage's
/// [`Stage::wake_at`] comes, or [`PROGRESS_PERIOD`] passes.
pub trait Stage {
    /// What can happen to this stage: its messages (by input) and its timed events.
    type Event;
    type Error: From<BusError>;

    /// The next event to handle now: a queued message it takes (its inputs in its own order
    /// of priority; an input it does not read now stays queued), or a timed event whose time
    /// came. `None`: nothing until the next wake.
    fn next_event(&mut self) -> Result<Option<Self::Event>, Self::Error>;

    /// Reacts to one event (each enum variant goes to its own method).
    fn handle(&mut self, event: Self::Event) -> Result<(), Self::Error>;

    /// When the stage wants to run without a message (a paced frame, a deadline); `None`:
    /// messages (and the progress period) wake it.
    fn wake_at(&self) -> Option<Instant> {
        None
    }

    /// True once the stage is finished on its own (a source that sent its frames, a sink
    /// that accounted for the stream): the loop returns.
    fn finished(&self) -> bool {
        false
    }

    /// Asked to stop (SIGINT/SIGTERM): finish what must be finished (drain a queue); the
    /// loop returns after it.
    fn stop(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A stage that polls something the `WaitSet` cannot wait on (a Zenoh subscriber): `step`
/// handles what is there and says whether there was anything; after an empty step the loop
/// sleeps `period`, or less when a message reaches one of the node's inputs.
pub struct Polling<F> {
    pub step: F,
    pub period: Duration,
}

impl<F, E> Stage for Polling<F>
where
    F: FnMut() -> Result<bool, E>,
    E: From<BusError>,
{
    type Event = ();
    type Error = E;

    fn next_event(&mut self) -> Result<Option<()>, E> {
        Ok((self.step)()?.then_some(()))
    }

    fn handle(&mut self, _: ()) -> Result<(), E> {
        Ok(())
    }

    fn wake_at(&self) -> Option<Instant> {
        Some(Instant::now() + self.period)
    }
}

/// How often a stage busy with events checks for a stop request.
const STOP_CHECK: Duration = Duration::from_millis(10);

fn wait_err(node: &Node, e: impl std::fmt::Debug) -> BusError {
    BusError::Wait {
        name: node.process.clone(),
        message: format!("{e:?}"),
    }
}

impl Node {
    /// The stage loop: announces `ready`, then feeds `stage` its events until it is
    /// [`Stage::finished`] or a stop is asked for ([`Stage::stop`] is called, then it returns).
    ///
    /// Every [`PROGRESS_PERIOD`] it publishes how many events were handled (on `progress`,
    /// for the launcher's watchdog; drop-oldest, so it never waits).
    pub fn run<S: Stage>(&self, stage: &mut S) -> Result<(), S::Error> {
        let progress = self.output(&crate::topics::progress())?;
        let listeners = self.listeners.borrow();
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| wait_err(self, e))?;
        let mut guards = Vec::with_capacity(listeners.len());
        for l in listeners.iter() {
            guards.push(
                waitset
                    .attach_notification(l)
                    .map_err(|e| wait_err(self, e))?,
            );
        }
        // The progress period: a wake even with no input (a source) or no message.
        let _period = waitset
            .attach_interval(PROGRESS_PERIOD)
            .map_err(|e| wait_err(self, e))?;
        let mut last_report = Instant::now();
        let mut handled = 0u64;
        let mut report = |handled: u64| {
            if last_report.elapsed() >= PROGRESS_PERIOD {
                // A lost report only delays the watchdog; the stage goes on.
                let _ = progress.send(crate::msg::Progress::new(&self.process, handled));
                last_report = Instant::now();
            }
        };
        self.ready();
        let mut last_stop_check = Instant::now();
        loop {
            if stage.finished() {
                return Ok(());
            }
            if let Some(event) = stage.next_event()? {
                stage.handle(event)?;
                handled += 1;
                report(handled);
                // Between events, a stop is checked every STOP_CHECK (the check sleeps 0 s: a
                // system call).
                if last_stop_check.elapsed() >= STOP_CHECK {
                    if !self.tick(Duration::ZERO) {
                        return stage.stop();
                    }
                    last_stop_check = Instant::now();
                }
                continue;
            }
            report(handled);
            let timeout = stage
                .wake_at()
                .map_or(PROGRESS_PERIOD, |t| {
                    t.saturating_duration_since(Instant::now())
                })
                .min(PROGRESS_PERIOD);
            let mut by_message = false;
            let on_wake = |id: WaitSetAttachmentId<Ipc>| {
                by_message |= guards.iter().any(|g| id.has_event_from(g));
                CallbackProgression::Continue
            };
            let woke = waitset
                .wait_and_process_once_with_timeout(on_wake, timeout)
                .map_err(|e| wait_err(self, e))?;
            if by_message {
                self.woken_by_messages.set(self.woken_by_messages.get() + 1);
            }
            if matches!(
                woke,
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
            ) {
                return stage.stop();
            }
            // Take the notifications; the messages themselves are read by next_event (one
            // arriving after this wakes the next wait at once).
            for l in listeners.iter() {
                let _ = l.try_wait(|_| {});
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Detections;
    use crate::node::{Input, Output};
    use crate::{topics, Policy, Queue};

    fn run_name(tag: &str) -> String {
        format!("s{}{tag}", std::process::id())
    }

    /// Counts down its ticks, then reads until it has `want` messages.
    struct Reader {
        input: Input<Detections>,
        got: Vec<u64>,
        want: usize,
        ticks: u32,
        next_tick: Instant,
    }

    enum Ev {
        Tick,
        Detections(Detections),
    }

    impl Stage for Reader {
        type Event = Ev;
        type Error = BusError;
        fn next_event(&mut self) -> Result<Option<Ev>, BusError> {
            if self.ticks > 0 && Instant::now() >= self.next_tick {
                return Ok(Some(Ev::Tick));
            }
            Ok(self.input.recv()?.map(Ev::Detections))
        }
        fn handle(&mut self, event: Ev) -> Result<(), BusError> {
            match event {
                Ev::Tick => {
                    self.ticks -= 1;
                    self.next_tick = Instant::now() + Duration::from_millis(5);
                }
                Ev::Detections(d) => self.got.push(d.seq),
            }
            Ok(())
        }
        fn wake_at(&self) -> Option<Instant> {
            (self.ticks > 0).then_some(self.next_tick)
        }
        fn finished(&self) -> bool {
            self.got.len() >= self.want
        }
    }

    #[test]
    fn a_stage_wakes_on_a_message_from_another_thread_and_on_its_own_deadline() {
        let run = run_name("wake");
        let node = Node::new(&run, "reader").unwrap();
        let t = topics::detections(Queue::new(8, Policy::DropOldest));
        let input = node.input(&t).unwrap();
        let writer = std::thread::spawn({
            let run = run.clone();
            move || {
                let node = Node::new(&run, "writer").unwrap();
                let out: Output<Detections> = node.output(&t).unwrap();
                for seq in 0..3 {
                    // Well past the reader's ticks: only a notification can wake it soon.
                    std::thread::sleep(Duration::from_millis(50));
                    out.send(Detections {
                        seq,
                        ..Default::default()
                    })
                    .unwrap();
                }
            }
        });
        let mut reader = Reader {
            input,
            got: Vec::new(),
            want: 3,
            ticks: 4,
            next_tick: Instant::now(),
        };
        node.run(&mut reader).unwrap();
        writer.join().unwrap();
        assert_eq!(reader.got, [0, 1, 2]);
        assert_eq!(reader.ticks, 0, "every tick ran");
        // The messages come 50 ms apart, after the ticks: each wakes the wait (without
        // notifications only the progress period, 500 ms, would).
        assert!(
            node.woken_by_messages() >= 1,
            "{}",
            node.woken_by_messages()
        );
    }
}
