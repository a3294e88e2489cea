//! The node API every stage process uses: one [`Node`] per process, typed ports opened from
//! [`Topic`]s (which know their service name, message type and queue), and one event loop
//! ([`Node::run`], in [`crate::stage`]) that feeds a [`Stage`](crate::Stage) its events.
//!
//! Every topic has an iceoryx2 event service of the same name beside its publish-subscribe
//! one: a writer notifies it after each message, and a node's run loop waits on the
//! notifications of all its inputs (a `WaitSet`), so an idle stage sleeps in the kernel
//! and a message is handled the moment it arrives.
//!
//! ```no_run
//! use posepipe_ipc::msg::PoseResult;
//! use posepipe_ipc::node::{Input, Output};
//! use posepipe_ipc::{topics, BusError, Node, Policy, Queue, Stage};
//!
//! /// Forwards every pose it reads.
//! struct Echo {
//!     input: Input<PoseResult>,
//!     output: Output<PoseResult>,
//! }
//!
//! impl Stage for Echo {
//!     type Event = PoseResult;
//!     type Error = BusError;
//!     fn next_event(&mut self) -> Result<Option<PoseResult>, BusError> {
//!         self.input.recv()
//!     }
//!     fn handle(&mut self, pose: PoseResult) -> Result<(), BusError> {
//!         self.output.send(pose)
//!     }
//! }
//!
//! # fn main() -> Result<(), BusError> {
//! let node = Node::new("demo", "echo")?;
//! let input = node.input(&topics::poses(Queue::new(4, Policy::Block)))?;
//! let output = node.output(&topics::failed())?;
//! node.run(&mut Echo { input, output })
//! # }
//! ```

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::rc::Rc;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::bus::{
    BusError, Ipc, Queue, Slots, LOANS, MAX_PUBLISHERS, SAMPLE_OVERHEAD, WRITER_OVERHEAD,
};
use crate::validate::{Invalid, Message};

/// How often a stage's run loop publishes its [`crate::msg::Progress`] (also the longest it
/// sleeps without a notification: a message from a writer that does not notify waits at
/// most this long).
pub const PROGRESS_PERIOD: Duration = Duration::from_millis(500);

/// A service of a run carrying fixed-size messages `T`.
#[derive(Debug, Clone)]
pub struct Topic<T> {
    /// Relative name (`detections`, `jobs/2`); the service is `posepipe/<run>/<name>`.
    pub name: String,
    pub queue: Queue,
    /// Reader slots ([`Slots::PIPELINE`] unless set).
    pub slots: Slots,
    /// Its writers notify its readers' run loops (true unless [`Topic::quiet`]).
    pub wakes: bool,
    _t: PhantomData<fn() -> T>,
}

/// A service of a run carrying a header `H` and a slice of `E`.
#[derive(Debug, Clone)]
pub struct SliceTopic<H, E> {
    pub name: String,
    pub queue: Queue,
    /// Reader slots ([`Slots::PIPELINE`]).
    pub slots: Slots,
    /// Elements a writer's samples hold at first.
    pub initial_len: usize,
    /// Samples grow by powers of two past `initial_len`; a fixed segment (false) saves the
    /// reader about half a microsecond per sample, and a longer slice fails to loan.
    pub growable: bool,
    _t: PhantomData<fn() -> (H, E)>,
}

impl<T> Topic<T> {
    pub fn new(name: impl Into<String>, queue: Queue) -> Topic<T> {
        Topic {
            name: name.into(),
            queue,
            slots: Slots::PIPELINE,
            wakes: true,
            _t: PhantomData,
        }
    }

    /// The same topic without notifications: a message waits for its reader's next wake.
    pub fn quiet(self) -> Topic<T> {
        Topic {
            wakes: false,
            ..self
        }
    }

    /// The same topic with other reader slots.
    pub fn slots(self, slots: Slots) -> Topic<T> {
        Topic { slots, ..self }
    }

    /// Shared memory one writer of this topic takes, bytes.
    pub fn bytes_per_writer(&self) -> u64 {
        let sample = std::mem::size_of::<T>() + SAMPLE_OVERHEAD;
        (self.slots.samples(self.queue.depth) * sample + WRITER_OVERHEAD) as u64
    }
}

impl<H, E> SliceTopic<H, E> {
    /// A topic whose samples grow as needed.
    pub fn new(name: impl Into<String>, queue: Queue, initial_len: usize) -> SliceTopic<H, E> {
        SliceTopic {
            name: name.into(),
            queue,
            slots: Slots::PIPELINE,
            initial_len,
            growable: true,
            _t: PhantomData,
        }
    }

    /// The same topic with a fixed segment of `len` elements per sample.
    pub fn fixed_len(self, len: usize) -> SliceTopic<H, E> {
        SliceTopic {
            initial_len: len,
            growable: false,
            ..self
        }
    }

    /// Shared memory one writer of this topic takes, bytes: its samples at the initial
    /// length; when they may grow, also the segment after one growth (iceoryx2 doubles past
    /// the next power of two) beside it until the old one is released. A crop larger still
    /// grows the segment again.
    pub fn bytes_per_writer(&self) -> u64 {
        let elements = if self.growable {
            self.initial_len + self.initial_len.next_power_of_two() * 2
        } else {
            self.initial_len
        };
        let payload = elements * std::mem::size_of::<E>();
        let sample = std::mem::size_of::<H>() + payload + SAMPLE_OVERHEAD;
        (self.slots.samples(self.queue.depth) * sample + WRITER_OVERHEAD) as u64
    }
}

/// Something a node can open ports on.
pub trait Channel {
    type Input;
    type Output;
    fn open_input(&self, node: &Node) -> Result<Self::Input, BusError>;
    fn open_output(&self, node: &Node) -> Result<Self::Output, BusError>;
}

/// Messages a node's inputs refused on receipt ([`crate::validate`]), by service and reason.
#[derive(Debug, Default)]
struct Refused(RefCell<BTreeMap<(String, String), u64>>);

impl Refused {
    fn count(&self, service: &str, why: &Invalid) {
        let mut map = self.0.borrow_mut();
        let n = map.entry((service.to_string(), why.key())).or_default();
        if *n == 0 {
            // The first of each kind is logged; the rest are counted.
            tracing::warn!("{service}: message refused ({why}); counted and skipped");
        }
        *n += 1;
    }
}

/// A reader of fixed-size messages; a message that fails its check is counted and skipped.
pub struct Input<T: Debug + ZeroCopySend + Copy + 'static> {
    port: Subscriber<Ipc, T, ()>,
    service: String,
    refused: Rc<Refused>,
    token: u64,
}

/// A writer of fixed-size messages, following its topic's queue policy.
pub struct Output<T: Debug + ZeroCopySend + Copy + 'static> {
    port: Publisher<Ipc, T, ()>,
    wake: Wake,
    service: String,
    token: u64,
}

/// A reader of header + slice messages; a message whose header does not fit its slice (or
/// fails another check) is counted and skipped.
pub struct SliceInput<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static> {
    port: Subscriber<Ipc, [E], H>,
    service: String,
    refused: Rc<Refused>,
    token: u64,
}

/// A writer of header + slice messages, following its topic's queue policy.
pub struct SliceOutput<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static> {
    port: Publisher<Ipc, [E], H>,
    factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [E], H>,
    wake: Wake,
    service: String,
    token: u64,
}

/// The notifier of a topic's event service: wakes the topic's readers after a message.
/// `None` on a quiet topic.
struct Wake(Option<Notifier<Ipc>>);

impl Wake {
    fn notify(&self, service: &str) {
        // A lost notification only delays the reader to its next tick (PROGRESS_PERIOD).
        if let Some(Err(e)) = self.0.as_ref().map(|n| n.notify()) {
            tracing::debug!("{service}: readers not notified ({e:?})");
        }
    }
}

/// A received header + slice, still in shared memory.
pub struct Received<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static>(
    Sample<Ipc, [E], H>,
);

impl<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static> Received<H, E> {
    pub fn header(&self) -> &H {
        self.0.user_header()
    }
    pub fn payload(&self) -> &[E] {
        self.0.payload()
    }
}

fn cause(e: impl std::error::Error + Send + Sync + 'static) -> crate::bus::Cause {
    Box::new(e)
}

fn port_err<E: std::error::Error + Send + Sync + 'static>(
    service: &str,
) -> impl Fn(E) -> BusError + '_ {
    move |e| BusError::Port {
        name: service.to_string(),
        source: cause(e),
    }
}

impl<T: Debug + ZeroCopySend + Copy + Message + 'static> Input<T> {
    /// The next valid message, if one is queued (invalid ones are counted and skipped).
    pub fn recv(&self) -> Result<Option<T>, BusError> {
        loop {
            let sample = self.port.receive().map_err(|e| BusError::Receive {
                name: self.service.clone(),
                source: cause(e),
            })?;
            let Some(s) = sample else {
                return Ok(None);
            };
            let value = *s.payload();
            match check(&value, self.token, 0) {
                Ok(()) => return Ok(Some(value)),
                Err(why) => self.refused.count(&self.service, &why),
            }
        }
    }
}

/// Deliveries a writer tries before it reports a failed send.
const DELIVERY_TRIES: u32 = 8;

/// Runs `attempt` (loan, fill, send) until iceoryx2 delivers it. A blocking send whose wait
/// for room is cut short by a signal (EINTR) fails with `SendError::InternalError` after it
/// reached only some of the readers (none, on a topic with one reader, as every pipeline
/// topic has); it is tried again, since nothing is wrong with the topic.
fn deliver(
    service: &str,
    mut attempt: impl FnMut() -> Result<Result<usize, iceoryx2::port::SendError>, BusError>,
) -> Result<(), BusError> {
    let mut tries = 1;
    loop {
        match attempt()? {
            Ok(_) => return Ok(()),
            Err(iceoryx2::port::SendError::InternalError) if tries < DELIVERY_TRIES => {
                tracing::warn!("sending on `{service}`: delivery cut short (a signal); again");
                tries += 1;
            }
            Err(e) => {
                return Err(BusError::Send {
                    name: service.to_string(),
                    source: cause(e),
                })
            }
        }
    }
}

/// A received message's token (where it carries one), then its fields.
fn check<M: Message>(m: &M, token: u64, payload_len: usize) -> Result<(), Invalid> {
    if m.run_token().is_some_and(|t| t != token) {
        return Err(Invalid::RunToken);
    }
    m.validate(payload_len)
}

impl<T: Debug + ZeroCopySend + Copy + Message + 'static> Output<T> {
    /// Sends `value`, stamped with this run's token.
    pub fn send(&self, mut value: T) -> Result<(), BusError> {
        value.set_run_token(self.token);
        deliver(&self.service, || Ok(self.port.send_copy(value)))?;
        self.wake.notify(&self.service);
        Ok(())
    }
}

impl<H: Debug + ZeroCopySend + Message + 'static, E: Debug + ZeroCopySend + 'static>
    SliceInput<H, E>
{
    /// The next valid message, if one is queued (zero copy: it stays in shared memory;
    /// invalid ones are counted and skipped).
    pub fn recv(&self) -> Result<Option<Received<H, E>>, BusError> {
        loop {
            let sample = self.port.receive().map_err(|e| BusError::Receive {
                name: self.service.clone(),
                source: cause(e),
            })?;
            let Some(s) = sample else {
                return Ok(None);
            };
            match check(s.user_header(), self.token, s.payload().len()) {
                Ok(()) => return Ok(Some(Received(s))),
                Err(why) => self.refused.count(&self.service, &why),
            }
        }
    }

    /// Whether another message is queued (valid or not), without taking it: a reader that
    /// may hold one message at a time can tell whether the one it holds is the newest.
    pub fn has_more(&self) -> Result<bool, BusError> {
        self.port.has_samples().map_err(|e| BusError::Receive {
            name: self.service.clone(),
            source: cause(e),
        })
    }
}

impl<
        H: Debug + ZeroCopySend + Default + Copy + Message + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    > SliceOutput<H, E>
{
    fn send_err(&self, e: impl std::error::Error + Send + Sync + 'static) -> BusError {
        BusError::Send {
            name: self.service.clone(),
            source: cause(e),
        }
    }

    /// Readers connected to the service now (its subscribers).
    pub fn readers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// Sends `header` with a copy of `payload` (one copy, into shared memory).
    pub fn send(&self, header: H, payload: &[E]) -> Result<(), BusError> {
        self.send_copy_with(header, payload, |_| {})
    }

    /// Writes `header` (stamped with this run's token), copies `payload` into shared memory,
    /// then lets `finish` touch the header in place (to stamp a time after the copy) and
    /// sends.
    pub fn send_copy_with(
        &self,
        mut header: H,
        payload: &[E],
        mut finish: impl FnMut(&mut H),
    ) -> Result<(), BusError> {
        header.set_run_token(self.token);
        deliver(&self.service, || {
            let mut sample = self
                .port
                .loan_slice_uninit(payload.len())
                .map_err(|e| self.send_err(e))?;
            *sample.user_header_mut() = header;
            let mut sample = sample.write_from_slice(payload);
            finish(sample.user_header_mut());
            Ok(sample.send())
        })?;
        self.wake.notify(&self.service);
        Ok(())
    }

    /// Loans `len` elements of shared memory, writes `header` (stamped with this run's
    /// token), fills the elements in place with `fill(i)`, lets `finish` touch the header,
    /// and sends.
    pub fn send_with(
        &self,
        mut header: H,
        len: usize,
        mut fill: impl FnMut(usize) -> E,
        mut finish: impl FnMut(&mut H),
    ) -> Result<(), BusError> {
        header.set_run_token(self.token);
        deliver(&self.service, || {
            let mut sample = self
                .port
                .loan_slice_uninit(len)
                .map_err(|e| self.send_err(e))?;
            *sample.user_header_mut() = header;
            let mut sample = sample.write_from_fn(&mut fill);
            finish(sample.user_header_mut());
            Ok(sample.send())
        })?;
        self.wake.notify(&self.service);
        Ok(())
    }
}

impl<T: Debug + ZeroCopySend + Copy + Message + 'static> Channel for Topic<T> {
    type Input = Input<T>;
    type Output = Output<T>;

    fn open_input(&self, node: &Node) -> Result<Input<T>, BusError> {
        let (factory, service) = node.fixed::<T>(&self.name, self.queue, self.slots)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(self.queue.depth.max(1))
            .create()
            .map_err(port_err(&service))?;
        if self.wakes {
            node.listen(&service, self.slots)?;
        }
        Ok(Input {
            port,
            service,
            refused: node.refused.clone(),
            token: node.token,
        })
    }

    fn open_output(&self, node: &Node) -> Result<Output<T>, BusError> {
        let (factory, service) = node.fixed::<T>(&self.name, self.queue, self.slots)?;
        let port = factory
            .publisher_builder()
            .max_loaned_samples(LOANS)
            .backpressure_strategy(self.queue.policy.backpressure())
            .create()
            .map_err(port_err(&service))?;
        let wake = if self.wakes {
            node.notifier(&service, self.slots)?
        } else {
            Wake(None)
        };
        Ok(Output {
            port,
            wake,
            service,
            token: node.token,
        })
    }
}

impl<H, E> Channel for SliceTopic<H, E>
where
    H: Debug + ZeroCopySend + Default + Message + 'static,
    E: Debug + ZeroCopySend + Copy + 'static,
{
    type Input = SliceInput<H, E>;
    type Output = SliceOutput<H, E>;

    fn open_input(&self, node: &Node) -> Result<SliceInput<H, E>, BusError> {
        let (factory, service) = node.slice::<H, E>(&self.name, self.queue, self.slots)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(self.queue.depth.max(1))
            .create()
            .map_err(port_err(&service))?;
        node.listen(&service, self.slots)?;
        Ok(SliceInput {
            port,
            service,
            refused: node.refused.clone(),
            token: node.token,
        })
    }

    fn open_output(&self, node: &Node) -> Result<SliceOutput<H, E>, BusError> {
        let (factory, service) = node.slice::<H, E>(&self.name, self.queue, self.slots)?;
        let strategy = if self.growable {
            AllocationStrategy::PowerOfTwo
        } else {
            AllocationStrategy::Static
        };
        let port = factory
            .publisher_builder()
            .max_loaned_samples(LOANS)
            .initial_max_slice_len(self.initial_len.max(1))
            .allocation_strategy(strategy)
            .backpressure_strategy(self.queue.policy.backpressure())
            .create()
            .map_err(port_err(&service))?;
        let wake = node.notifier(&service, self.slots)?;
        Ok(SliceOutput {
            port,
            factory,
            wake,
            service,
            token: node.token,
        })
    }
}

/// One process's iceoryx2 node, named `<run>-<process>`, and its run's services.
pub struct Node {
    pub(crate) node: iceoryx2::node::Node<Ipc>,
    run: String,
    pub(crate) process: String,
    /// The run's token ([`crate::token`]): stamped on every message sent, required of every
    /// message received.
    token: u64,
    refused: Rc<Refused>,
    /// One per input: what the run loop waits on.
    pub(crate) listeners: RefCell<Vec<Listener<Ipc>>>,
    /// Waits of the run loop that a notification ended.
    pub(crate) woken_by_messages: std::cell::Cell<u64>,
}

impl Node {
    /// The node of `process` in run `run`, with the run token of its environment
    /// ([`crate::token::from_env`]).
    pub fn new(run: &str, process: &str) -> Result<Node, BusError> {
        Node::with_token(run, process, crate::token::from_env()?)
    }

    /// The node of `process` in run `run`, with the run token `token`.
    pub fn with_token(run: &str, process: &str, token: u64) -> Result<Node, BusError> {
        let name = format!("{run}-{process}");
        let err = |source: crate::bus::Cause| BusError::Node {
            name: name.clone(),
            source,
        };
        let node_name = NodeName::new(&name).map_err(|e| err(cause(e)))?;
        let node = NodeBuilder::new()
            .config(crate::bus::iceoryx2_config()?)
            .name(&node_name)
            .create::<Ipc>()
            .map_err(|e| err(cause(e)))?;
        Ok(Node {
            node,
            run: run.into(),
            process: process.into(),
            token,
            refused: Rc::default(),
            listeners: RefCell::default(),
            woken_by_messages: Default::default(),
        })
    }

    /// How many of the run loop's waits a message's notification ended (the others: a
    /// deadline or the progress period).
    pub fn woken_by_messages(&self) -> u64 {
        self.woken_by_messages.get()
    }

    /// Counts a message the stage refused itself (a well-formed message its peers should not
    /// have sent: [`Invalid::Unexpected`]) beside those its inputs refused.
    pub fn refuse(&self, topic: &str, why: &Invalid) {
        self.refused.count(&self.service_name(topic), why);
    }

    /// Messages this node's inputs refused so far, `"<topic>: <reason>"` -> count (the
    /// topic relative to the run, the reason an [`Invalid::key`]).
    pub fn refused(&self) -> BTreeMap<String, u64> {
        let prefix = self.service_name("");
        self.refused
            .0
            .borrow()
            .iter()
            .map(|((service, why), n)| {
                let topic = service.strip_prefix(&prefix).unwrap_or(service);
                (format!("{topic}: {why}"), *n)
            })
            .collect()
    }

    /// Messages refused so far on one topic of this run, whatever the reason.
    pub fn refused_on(&self, topic: &str) -> u64 {
        let service = self.service_name(topic);
        self.refused
            .0
            .borrow()
            .iter()
            .filter(|((s, _), _)| *s == service)
            .map(|(_, n)| n)
            .sum()
    }

    /// The full service name of a topic of this run.
    pub fn service_name(&self, topic: &str) -> String {
        format!("posepipe/{}/{topic}", self.run)
    }

    pub fn input<C: Channel>(&self, topic: &C) -> Result<C::Input, BusError> {
        topic.open_input(self)
    }

    pub fn output<C: Channel>(&self, topic: &C) -> Result<C::Output, BusError> {
        topic.open_output(self)
    }

    /// Sleeps up to `dt`; false once the process was asked to stop (SIGINT/SIGTERM).
    pub fn tick(&self, dt: Duration) -> bool {
        self.node.wait(dt).is_ok()
    }

    /// Tells the launcher this process has its ports up (one line on stdout).
    pub fn ready(&self) {
        use std::io::Write;
        let mut out = std::io::stdout();
        let _ = writeln!(out, "ready {}", self.process);
        let _ = out.flush();
    }

    /// The event service beside a topic's publish-subscribe service (same name, sized for
    /// its readers and writers).
    fn wake_service(
        &self,
        service: &str,
        slots: Slots,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, BusError> {
        let svc = |source| BusError::Service {
            name: format!("{service} (event)"),
            source,
        };
        let sn: ServiceName = service.try_into().map_err(|e| svc(cause(e)))?;
        self.node
            .service_builder(&sn)
            .event()
            .max_listeners(slots.readers)
            .max_notifiers(MAX_PUBLISHERS)
            .open_or_create()
            .map_err(|e| svc(cause(e)))
    }

    /// Listens to a topic's notifications: the run loop wakes on them.
    fn listen(&self, service: &str, slots: Slots) -> Result<(), BusError> {
        let listener = self
            .wake_service(service, slots)?
            .listener_builder()
            .create()
            .map_err(port_err(service))?;
        self.listeners.borrow_mut().push(listener);
        Ok(())
    }

    fn notifier(&self, service: &str, slots: Slots) -> Result<Wake, BusError> {
        let notifier = self
            .wake_service(service, slots)?
            .notifier_builder()
            .create()
            .map_err(port_err(service))?;
        Ok(Wake(Some(notifier)))
    }

    fn fixed<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        q: Queue,
        slots: Slots,
    ) -> Result<
        (
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>,
            String,
        ),
        BusError,
    > {
        let name = self.service_name(topic);
        let svc = |source| BusError::Service {
            name: name.clone(),
            source,
        };
        let sn: ServiceName = name.as_str().try_into().map_err(|e| svc(cause(e)))?;
        let f = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(slots.readers)
            .subscriber_max_borrowed_samples(slots.held)
            .subscriber_max_buffer_size(q.depth.max(1))
            .enable_safe_overflow(q.policy == crate::Policy::DropOldest)
            .open_or_create()
            .map_err(|e| svc(cause(e)))?;
        Ok((f, name))
    }

    #[allow(clippy::type_complexity)]
    fn slice<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        q: Queue,
        slots: Slots,
    ) -> Result<
        (
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [E], H>,
            String,
        ),
        BusError,
    > {
        let name = self.service_name(topic);
        let svc = |source| BusError::Service {
            name: name.clone(),
            source,
        };
        let sn: ServiceName = name.as_str().try_into().map_err(|e| svc(cause(e)))?;
        let f = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<[E]>()
            .user_header::<H>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(slots.readers)
            .subscriber_max_borrowed_samples(slots.held)
            .subscriber_max_buffer_size(q.depth.max(1))
            .enable_safe_overflow(q.policy == crate::Policy::DropOldest)
            .open_or_create()
            .map_err(|e| svc(cause(e)))?;
        Ok((f, name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Detections, FrameHeader, Point};
    use crate::{topics, Policy};

    fn run_name(tag: &str) -> String {
        format!("t{}{tag}", std::process::id())
    }

    #[test]
    fn a_frame_crosses_with_header_and_bytes_intact() {
        let run = run_name("frame");
        let a = Node::new(&run, "a").unwrap();
        let b = Node::new(&run, "b").unwrap();
        let t = topics::frames(Queue::new(2, Policy::DropOldest));
        let input = b.input(&t).unwrap();
        let output = a.output(&t).unwrap();
        let mut h = FrameHeader {
            seq: 7,
            width: 4,
            height: 2,
            intrinsics: [500.0, 500.0, 2.0, 1.0],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        h.trace.mark(Point::SourceSent);
        let bytes: Vec<u8> = (0..h.payload_len() as u8).collect();
        output.send(h, &bytes).unwrap();
        let s = input.recv().unwrap().expect("a sample");
        assert_eq!(s.header().seq, 7);
        assert_eq!(s.payload(), &bytes[..]);
        assert!(s.header().trace.at(Point::SourceSent).is_some());
        drop(s); // a reader holds one sample at a time (Slots::PIPELINE)
                 // Filled in place: the header is set after the payload.
        output
            .send_with(h, 40, |i| i as u8 + 1, |h| h.seq = 8)
            .unwrap();
        let s = input.recv().unwrap().expect("a sample");
        assert_eq!((s.header().seq, &s.payload()[..3]), (8, &[1u8, 2, 3][..]));
    }

    extern "C" fn ignore(_: libc::c_int) {}

    /// A blocking send interrupted by signals (EINTR in iceoryx2's wait for room) is
    /// delivered once, in order, when the reader takes its queue.
    #[test]
    fn a_blocking_send_interrupted_by_signals_is_delivered_once() {
        // SAFETY: a handler that does nothing, for a signal only this test sends.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
            assert_eq!(
                libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut()),
                0
            );
        }
        let run = run_name("eintr");
        let t = topics::detections(Queue::new(1, Policy::Block));
        let a = Node::new(&run, "a").unwrap();
        let output = a.output(&t).unwrap();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (drain_tx, drain_rx) = std::sync::mpsc::channel::<()>();
        let reader = {
            let (run, t) = (run.clone(), t.clone());
            std::thread::spawn(move || {
                let b = Node::new(&run, "b").unwrap();
                let input = b.input(&t).unwrap();
                // A reader connects to a writer when it looks for samples; a blocking send
                // to one that never looked finds it unconnected and skips it.
                assert!(input.recv().unwrap().is_none());
                ready_tx.send(()).unwrap();
                drain_rx.recv().unwrap();
                let mut got = Vec::new();
                let deadline = std::time::Instant::now() + Duration::from_secs(20);
                while got.len() < 3 && std::time::Instant::now() < deadline {
                    match input.recv().unwrap() {
                        Some(d) => got.push(d.seq),
                        None => std::thread::sleep(Duration::from_millis(5)),
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
                while let Some(d) = input.recv().unwrap() {
                    got.push(d.seq);
                }
                got
            })
        };
        ready_rx.recv().unwrap();
        // SAFETY: pthread_self has no preconditions.
        let sender = unsafe { libc::pthread_self() };
        let interrupter = std::thread::spawn(move || {
            for _ in 0..3 {
                std::thread::sleep(Duration::from_millis(150));
                // SAFETY: the sender thread lives until this thread is joined.
                unsafe { libc::pthread_kill(sender, libc::SIGUSR1) };
            }
            std::thread::sleep(Duration::from_millis(150));
            drain_tx.send(()).unwrap();
        });
        let sent: Vec<_> = (0..3)
            .map(|seq| {
                output.send(Detections {
                    seq,
                    ..Default::default()
                })
            })
            .collect();
        interrupter.join().unwrap();
        assert!(sent.iter().all(Result::is_ok), "{sent:?}");
        assert_eq!(reader.join().unwrap(), [0, 1, 2]);
    }

    #[test]
    fn an_invalid_message_is_counted_by_reason_and_skipped() {
        let run = run_name("invalid");
        let a = Node::new(&run, "a").unwrap();
        let t = topics::frames(Queue::new(4, Policy::DropOldest));
        let input = a.input(&t).unwrap();
        let output = a.output(&t).unwrap();
        let good = FrameHeader {
            seq: 1,
            width: 2,
            height: 1,
            intrinsics: [500.0, 500.0, 1.0, 0.5],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        // A count past the array, then a header that does not fit its payload.
        output
            .send(
                FrameHeader {
                    gt_count: 99,
                    ..good
                },
                &[0; 10],
            )
            .unwrap();
        output.send(good, &[0; 9]).unwrap();
        output.send(good, &[0; 10]).unwrap();
        let s = input.recv().unwrap().expect("the valid frame");
        assert_eq!(s.header().seq, 1);
        assert!(input.recv().unwrap().is_none());
        let refused = a.refused();
        assert_eq!(
            refused.get("frames: over_limit:gt_count"),
            Some(&1),
            "{refused:?}"
        );
        assert_eq!(
            refused.get("frames: payload_length"),
            Some(&1),
            "{refused:?}"
        );
    }

    #[test]
    fn drop_oldest_keeps_the_newest_and_leaves_a_sequence_gap() {
        let run = run_name("drop");
        let a = Node::new(&run, "a").unwrap();
        let t = topics::detections(Queue::new(2, Policy::DropOldest));
        let input = a.input(&t).unwrap();
        let output = a.output(&t).unwrap();
        for seq in 0..5 {
            output
                .send(Detections {
                    seq,
                    ..Default::default()
                })
                .unwrap();
        }
        let mut got = Vec::new();
        while let Some(d) = input.recv().unwrap() {
            got.push(d.seq);
        }
        assert_eq!(got, [3, 4]);
    }

    #[test]
    fn a_policy_mismatch_keeps_iceoryx2s_error_as_the_source() {
        let run = run_name("mismatch");
        let a = Node::new(&run, "a").unwrap();
        let _first = a
            .input(&topics::detections(Queue::new(2, Policy::DropOldest)))
            .unwrap();
        let err = a
            .input(&topics::detections(Queue::new(2, Policy::Block)))
            .err()
            .expect("opened with another overflow setting");
        assert!(matches!(err, BusError::Service { .. }), "{err}");
        assert!(std::error::Error::source(&err).is_some());
        assert!(err.to_string().contains("detections"), "{err}");
    }
}
