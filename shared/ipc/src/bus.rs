//! One iceoryx2 node per process and the named services of one run (`posepipe/<run>/...`),
//! so several pipelines (or tests) can run side by side.
//!
//! Each input has a queue depth and a policy for a reader that falls behind: `drop-oldest`
//! (iceoryx2's safe overflow: the writer replaces the oldest unread sample; the reader sees
//! the gap in sequence numbers and counts it) or `block` (the writer waits until the reader
//! has room). The policy is fixed when the run's first process creates the service.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::msg::{Detections, FrameHeader, Heartbeat, JobHeader, PoseResult, StreamEnd};

pub type Ipc = iceoryx2::service::ipc::Service;

/// What a writer does when a reader's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    DropOldest,
    Block,
}

/// One input's queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Queue {
    pub depth: usize,
    pub policy: Policy,
}

impl Queue {
    pub const fn new(depth: usize, policy: Policy) -> Queue {
        Queue { depth, policy }
    }
}

impl Policy {
    /// The writer's behaviour at a full reader queue. (With `drop-oldest` the service's safe
    /// overflow replaces the oldest sample; `DiscardData` only applies if it could not.)
    pub fn backpressure(self) -> BackpressureStrategy {
        match self {
            Policy::Block => BackpressureStrategy::RetryUntilDelivered,
            Policy::DropOldest => BackpressureStrategy::DiscardData,
        }
    }
}

/// Queue of the heartbeat service: liveness only needs the newest.
pub const HEARTBEAT_QUEUE: Queue = Queue::new(64, Policy::DropOldest);
/// Queue of the stream-end service.
pub const STREAM_END_QUEUE: Queue = Queue::new(4, Policy::DropOldest);

/// Most processes writing one service (workers all write results).
pub const MAX_PUBLISHERS: usize = 64;
pub const MAX_SUBSCRIBERS: usize = 16;

/// Why a node, service or port could not be set up, or a sample not sent.
#[derive(Debug, Error)]
pub enum BusError {
    /// The iceoryx2 node could not be created.
    #[error("iceoryx2 node `{name}`: {reason}")]
    Node { name: String, reason: String },
    /// A service could not be opened or created (e.g. opened with another queue policy).
    #[error("iceoryx2 service `{name}`: {reason}")]
    Service { name: String, reason: String },
    /// A publisher or subscriber could not be created.
    #[error("iceoryx2 port on `{name}`: {reason}")]
    Port { name: String, reason: String },
    /// Loaning or sending a sample failed.
    #[error("sending on `{name}`: {reason}")]
    Send { name: String, reason: String },
    /// Receiving failed.
    #[error("receiving on `{name}`: {reason}")]
    Receive { name: String, reason: String },
}

/// A process's node and its run's service names.
pub struct Bus {
    pub node: Node<Ipc>,
    run: String,
}

fn svc_err(name: &str, e: impl Debug) -> BusError {
    BusError::Service {
        name: name.into(),
        reason: format!("{e:?}"),
    }
}

fn port_err(name: &str, e: impl Debug) -> BusError {
    BusError::Port {
        name: name.into(),
        reason: format!("{e:?}"),
    }
}

pub fn send_err(name: &str, e: impl Debug) -> BusError {
    BusError::Send {
        name: name.into(),
        reason: format!("{e:?}"),
    }
}

pub fn recv_err(name: &str, e: impl Debug) -> BusError {
    BusError::Receive {
        name: name.into(),
        reason: format!("{e:?}"),
    }
}

impl Bus {
    /// Creates this process's node, named `<run>-<process>`.
    pub fn new(run: &str, process: &str) -> Result<Bus, BusError> {
        let name = format!("{run}-{process}");
        let err = |reason: String| BusError::Node {
            name: name.clone(),
            reason,
        };
        let node_name = NodeName::new(&name).map_err(|e| err(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .create::<Ipc>()
            .map_err(|e| err(format!("{e:?}")))?;
        Ok(Bus {
            node,
            run: run.into(),
        })
    }

    pub fn topic(&self, topic: &str) -> String {
        format!("posepipe/{}/{topic}", self.run)
    }

    /// Sleeps up to `dt`; false when the process was asked to stop (SIGINT/SIGTERM).
    pub fn tick(&self, dt: Duration) -> bool {
        self.node.wait(dt).is_ok()
    }

    fn fixed<P: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        q: Queue,
    ) -> Result<PortFactory<Ipc, P, ()>, BusError> {
        let name = self.topic(topic);
        let sn: ServiceName = name.as_str().try_into().map_err(|e| svc_err(&name, e))?;
        self.node
            .service_builder(&sn)
            .publish_subscribe::<P>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(q.depth.max(1))
            .enable_safe_overflow(q.policy == Policy::DropOldest)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))
    }

    fn slice<E: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        q: Queue,
    ) -> Result<PortFactory<Ipc, [E], H>, BusError> {
        let name = self.topic(topic);
        let sn: ServiceName = name.as_str().try_into().map_err(|e| svc_err(&name, e))?;
        self.node
            .service_builder(&sn)
            .publish_subscribe::<[E]>()
            .user_header::<H>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(q.depth.max(1))
            .enable_safe_overflow(q.policy == Policy::DropOldest)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))
    }

    /// Frames: [`FrameHeader`] + RGB8/depth bytes.
    pub fn frames(&self, q: Queue) -> Result<PortFactory<Ipc, [u8], FrameHeader>, BusError> {
        self.slice("frames", q)
    }

    /// Every object of every frame, classifier -> sink.
    pub fn detections(&self, q: Queue) -> Result<PortFactory<Ipc, Detections, ()>, BusError> {
        self.fixed("detections", q)
    }

    /// Jobs for one worker: [`JobHeader`] + scene points.
    pub fn jobs(
        &self,
        worker: u32,
        q: Queue,
    ) -> Result<PortFactory<Ipc, [f32], JobHeader>, BusError> {
        self.slice(&format!("jobs/{worker}"), q)
    }

    /// Coarse results, workers -> refiner (and the dispatcher): [`PoseResult`] + scene points.
    pub fn coarse(&self, q: Queue) -> Result<PortFactory<Ipc, [f32], PoseResult>, BusError> {
        self.slice("coarse", q)
    }

    /// Final results, refiner (or workers, when refinement is off) -> sink.
    pub fn poses(&self, q: Queue) -> Result<PortFactory<Ipc, PoseResult, ()>, BusError> {
        self.fixed("poses", q)
    }

    pub fn heartbeats(&self) -> Result<PortFactory<Ipc, Heartbeat, ()>, BusError> {
        self.fixed("heartbeats", HEARTBEAT_QUEUE)
    }

    pub fn stream_end(&self) -> Result<PortFactory<Ipc, StreamEnd, ()>, BusError> {
        self.fixed("stream_end", STREAM_END_QUEUE)
    }
}

/// A reader of `factory`'s service holding up to `q.depth` samples.
pub fn subscriber<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static>(
    factory: &PortFactory<Ipc, P, H>,
    q: Queue,
) -> Result<Subscriber<Ipc, P, H>, BusError> {
    factory
        .subscriber_builder()
        .buffer_size(q.depth.max(1))
        .create()
        .map_err(|e| port_err(factory.name().as_str(), e))
}

/// A writer of fixed-size samples that follows the queue's policy.
pub fn publisher<P: Debug + ZeroCopySend + 'static>(
    factory: &PortFactory<Ipc, P, ()>,
    q: Queue,
) -> Result<Publisher<Ipc, P, ()>, BusError> {
    factory
        .publisher_builder()
        .backpressure_strategy(q.policy.backpressure())
        .create()
        .map_err(|e| port_err(factory.name().as_str(), e))
}

/// A writer of slices that follows the queue's policy; samples start at `initial_len`
/// elements and grow by powers of two.
pub fn slice_publisher<E: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>(
    factory: &PortFactory<Ipc, [E], H>,
    q: Queue,
    initial_len: usize,
) -> Result<Publisher<Ipc, [E], H>, BusError> {
    factory
        .publisher_builder()
        .initial_max_slice_len(initial_len.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .backpressure_strategy(q.policy.backpressure())
        .create()
        .map_err(|e| port_err(factory.name().as_str(), e))
}

/// Removes the shared memory of processes that died without cleaning up (kill -9, crash).
/// Returns how many dead nodes were cleaned.
pub fn clean_stale() -> usize {
    let mut cleaned = 0;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Sends `payload` as a slice sample with `header`, copying it into shared memory once.
pub fn send_slice<
    E: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Default + 'static,
>(
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, [E], H>,
    name: &str,
    header: H,
    payload: &[E],
) -> Result<(), BusError> {
    let mut sample = publisher
        .loan_slice_uninit(payload.len())
        .map_err(|e| send_err(name, e))?;
    *sample.user_header_mut() = header;
    let sample = sample.write_from_slice(payload);
    sample.send().map_err(|e| send_err(name, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Point;

    fn run_name(tag: &str) -> String {
        format!("t{}{tag}", std::process::id())
    }

    #[test]
    fn a_frame_crosses_with_header_and_bytes_intact() {
        let run = run_name("frame");
        let a = Bus::new(&run, "a").unwrap();
        let b = Bus::new(&run, "b").unwrap();
        let q = Queue::new(2, Policy::DropOldest);
        let sub = subscriber(&b.frames(q).unwrap(), q).unwrap();
        let publisher = slice_publisher(&a.frames(q).unwrap(), q, 64).unwrap();
        let mut h = FrameHeader {
            seq: 7,
            width: 4,
            height: 2,
            ..Default::default()
        };
        h.trace.mark(Point::SourceSent);
        let bytes: Vec<u8> = (0..h.payload_len() as u8).collect();
        send_slice(&publisher, "frames", h, &bytes).unwrap();
        let s = sub.receive().unwrap().expect("a sample");
        assert_eq!(s.user_header().seq, 7);
        assert_eq!(s.payload(), &bytes[..]);
        assert!(s.user_header().trace.at(Point::SourceSent).is_some());
    }

    #[test]
    fn drop_oldest_keeps_the_newest_and_leaves_a_sequence_gap() {
        let run = run_name("drop");
        let a = Bus::new(&run, "a").unwrap();
        let q = Queue::new(2, Policy::DropOldest);
        let sub = a
            .detections(q)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        let publisher = a
            .detections(q)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        for seq in 0..5 {
            publisher
                .send_copy(Detections {
                    seq,
                    ..Default::default()
                })
                .unwrap();
        }
        let mut got = Vec::new();
        while let Some(s) = sub.receive().unwrap() {
            got.push(s.payload().seq);
        }
        assert_eq!(got, [3, 4]);
    }
}
