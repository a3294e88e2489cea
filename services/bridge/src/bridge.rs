//! The bridge (`posepipe-bridge`, cargo feature `zenoh`): a run's coarse workers on another
//! host, over Zenoh. One bridge per host, each on its own host's iceoryx2:
//!
//! ```text
//! host A (camera, classifier, refiner)          host B (workers)
//! classifier --jobs/<id>--> bridge --Zenoh--> bridge --jobs/<id>--> worker <id>
//! refiner <--coarse-- bridge <--Zenoh-- bridge <--coarse-- worker
//! classifier <--heartbeats-- bridge <--Zenoh-- bridge <--heartbeats-- worker
//! ```
//!
//! Rules:
//! - The Zenoh key of a message is its iceoryx2 service name (`posepipe/<run>/<topic>`); the
//!   bytes are [`posepipe_ipc::wire`]'s (both hosts little-endian).
//! - The host side forwards the jobs of the remote worker ids it is given; the workers side
//!   forwards those ids' jobs to its workers and everything its workers publish on `coarse`
//!   and `heartbeats` back (a job's completion comes from the host's refiner, which takes
//!   its result).
//! - The workers side stamps each heartbeat with its host (`Heartbeat::remote_host`), and the
//!   host side makes sure it is not 0: the dispatcher then judges a remote worker by its
//!   heartbeats alone (its pid is another host's), and treats it as any other worker: least
//!   loaded first, timeouts, one retry. It takes remote heartbeats only for the ids of
//!   `coarse.remote_workers`.
//! - Every message the host side passes on carries its own run's token (the node API stamps
//!   it), so what comes over the link meets the same checks as a local stage's messages.
//! - The link is set up by [`crate::session`]: loopback unless TLS (or `--insecure`), mutual
//!   TLS with a CA, Zenoh's own config file, no discovery, messages bounded.
//! - Puts block rather than drop (Zenoh congestion control `Block`, reliable TCP), so the
//!   bridge loses nothing while the link is up; if it breaks, the heartbeats stop and the
//!   dispatcher retries the remote workers' jobs elsewhere, as for a dead worker. A put or
//!   a send that fails is counted and logged, and the bridge goes on.
//! - What the bridge holds is bounded: each Zenoh subscriber queues at most Zenoh's default
//!   256 messages (then the link waits; a queue as short as the topic's let one slow topic
//!   stall the others'), each message at most [`max_message_bytes`].
//! - Bytes that are no message of the key's type are refused, counted by topic and reason,
//!   logged, and skipped; the receiving stage validates the rest as for any message.

use std::collections::BTreeMap;

use posepipe_ipc::msg::{Heartbeat, JobHeader, PoseResult};
use posepipe_ipc::stage::Polling;
use posepipe_ipc::{topics, wire, Node};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use posepipe_config::Config;
use posepipe_pipeline::StageError;

use crate::session::{self, LinkParams};

/// How often the bridge polls its Zenoh subscribers when idle (Zenoh does not wake the
/// iceoryx2 `WaitSet`; the iceoryx2 side does).
const ZENOH_POLL: std::time::Duration = std::time::Duration::from_micros(500);

/// Which end of the link a bridge is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The host of the classifier and the refiner: sends jobs, hears results.
    Host,
    /// The host of the remote workers: hears jobs, sends results.
    Workers,
}

/// A bridge's settings (its command line).
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeParams {
    pub side: Side,
    /// The remote workers' ids (their job queues `jobs/<id>`).
    pub workers: Vec<u32>,
    pub link: LinkParams,
}

/// What a bridge forwarded, by topic (`"<topic> in|out"`), refused (by topic and reason),
/// and failed to pass on (by topic and error).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    pub forwarded: BTreeMap<String, u64>,
    pub refused: BTreeMap<String, u64>,
    pub failed: BTreeMap<String, u64>,
}

/// The largest message of the run, in bytes: a job or coarse result of a whole frame's
/// points (`source.frame_size`), the larger header and stride.
pub fn max_message_bytes(cfg: &Config) -> usize {
    let [w, h] = cfg.source.frame_size;
    let header = size_of::<PoseResult>().max(size_of::<JobHeader>());
    let stride = posepipe_ipc::msg::COARSE_STRIDE.max(posepipe_ipc::msg::JOB_STRIDE);
    header + w as usize * h as usize * stride * size_of::<f32>()
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> StageError + '_ {
    move |e| StageError::Bridge(format!("{what}: {e}"))
}

/// The link's Zenoh session (see [`crate::session`] for its rules); logs its endpoints and
/// any warning.
pub fn open_session(p: &LinkParams, max_message_bytes: usize) -> Result<Session, StageError> {
    let built = session::build(p, max_message_bytes)?;
    for w in &built.warnings {
        tracing::warn!("bridge: {w}");
    }
    tracing::info!(
        "bridge: listening on {:?}, connecting to {:?}, messages up to {max_message_bytes} bytes",
        built.listen,
        built.connect
    );
    zenoh::open(built.config)
        .wait()
        .map_err(zerr("opening the zenoh session"))
}

/// What the host side puts in a forwarded heartbeat's `remote_host`: never 0 (a heartbeat
/// over the link never passes for one of this host's workers, whose pids the dispatcher
/// probes), and another value whenever the other side's does (a restarted remote bridge or
/// worker host is a restart).
fn remote_host(claimed: u64) -> u64 {
    claimed.rotate_left(1) | 1
}

/// This host as a nonzero id for `Heartbeat::remote_host`: its name and this process.
fn host_id() -> u64 {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    // FNV-1a.
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in name.trim().bytes().chain(std::process::id().to_le_bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    h | 1
}

struct Link<'a> {
    session: &'a Session,
    node: &'a Node,
    counts: Counts,
    max_bytes: usize,
}

impl Link<'_> {
    fn publisher(&self, topic: &str) -> Result<Publisher<'static>, StageError> {
        self.session
            .declare_publisher(self.node.service_name(topic))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr("declaring a zenoh publisher"))
    }

    /// A subscriber on Zenoh's default bounded channel.
    fn subscriber(
        &self,
        topic: &str,
    ) -> Result<Subscriber<FifoChannelHandler<Sample>>, StageError> {
        self.session
            .declare_subscriber(self.node.service_name(topic))
            .wait()
            .map_err(zerr("declaring a zenoh subscriber"))
    }

    /// Puts `bytes` on the link; a failure is counted and logged, not fatal.
    fn put(&mut self, p: &Publisher<'_>, topic: &str, bytes: Vec<u8>) {
        let (map, key) = match p.put(bytes).wait() {
            Ok(()) => (&mut self.counts.forwarded, format!("{topic} out")),
            Err(e) => {
                tracing::warn!("bridge: a `{topic}` message not sent over the link: {e}");
                (&mut self.counts.failed, format!("{topic} out: {e}"))
            }
        };
        *map.entry(key).or_default() += 1;
    }

    /// Counts a message from the link that this host's bus did not take (`sent` failed).
    fn passed_on(&mut self, topic: &str, sent: Result<(), posepipe_ipc::BusError>) {
        if let Err(e) = sent {
            tracing::warn!("bridge: a `{topic}` message from the link not passed on: {e}");
            *self
                .counts
                .failed
                .entry(format!("{topic} in: {e}"))
                .or_default() += 1;
        }
    }

    /// The next message on `sub`, decoded; bad bytes are refused and skipped.
    fn take<T>(
        &mut self,
        sub: &Subscriber<FifoChannelHandler<Sample>>,
        topic: &str,
        decode: impl Fn(&[u8]) -> Result<T, wire::WireError>,
    ) -> Result<Option<T>, StageError> {
        loop {
            let Some(sample) = sub.try_recv().map_err(zerr("zenoh receive"))? else {
                return Ok(None);
            };
            let bytes = sample.payload().to_bytes();
            if bytes.len() > self.max_bytes {
                tracing::warn!(
                    "bridge: refused a `{topic}` message of {} bytes (the run's largest is {})",
                    bytes.len(),
                    self.max_bytes
                );
                *self
                    .counts
                    .refused
                    .entry(format!("{topic}: too large"))
                    .or_default() += 1;
                continue;
            }
            match decode(&bytes) {
                Ok(m) => {
                    *self
                        .counts
                        .forwarded
                        .entry(format!("{topic} in"))
                        .or_default() += 1;
                    return Ok(Some(m));
                }
                Err(e) => {
                    tracing::warn!("bridge: refused a `{topic}` message: {e}");
                    *self
                        .counts
                        .refused
                        .entry(format!("{topic}: {e}"))
                        .or_default() += 1;
                }
            }
        }
    }
}

/// Runs one end of the bridge until stopped (SIGINT/SIGTERM); returns what it forwarded.
pub fn run(cfg: &Config, p: &BridgeParams) -> Result<Counts, StageError> {
    let side = match p.side {
        Side::Host => "host",
        Side::Workers => "workers",
    };
    let node = Node::new(&cfg.run, &format!("bridge {side}"))?;
    let max_bytes = max_message_bytes(cfg);
    let session = open_session(&p.link, max_bytes)?;
    let q = &cfg.queues;
    let mut link = Link {
        session: &session,
        node: &node,
        counts: Counts::default(),
        max_bytes,
    };
    let job_topic = |id: u32| format!("jobs/{id}");
    match p.side {
        Side::Host => {
            let mut jobs = Vec::new();
            for &id in &p.workers {
                jobs.push((
                    job_topic(id),
                    node.input(&topics::jobs(id, q.jobs))?,
                    link.publisher(&job_topic(id))?,
                ));
            }
            let coarse_in = link.subscriber("coarse")?;
            let hb_in = link.subscriber("heartbeats")?;
            let coarse = node.output(&topics::coarse(q.coarse))?;
            let heartbeats = node.output(&topics::heartbeats())?;
            let step = || {
                let mut busy = false;
                for (topic, input, out) in &jobs {
                    while let Some(s) = input.recv()? {
                        link.put(out, topic, wire::encode(s.header(), s.payload()));
                        busy = true;
                    }
                }
                while let Some((h, points)) =
                    link.take(&coarse_in, "coarse", wire::decode::<PoseResult, f32>)?
                {
                    link.passed_on("coarse", coarse.send(h, &points));
                    busy = true;
                }
                while let Some(mut b) =
                    link.take(&hb_in, "heartbeats", wire::decode_plain::<Heartbeat>)?
                {
                    b.remote_host = remote_host(b.remote_host);
                    link.passed_on("heartbeats", heartbeats.send(b));
                    busy = true;
                }
                Ok::<_, StageError>(busy)
            };
            node.run(&mut Polling {
                step,
                period: ZENOH_POLL,
            })?;
        }
        Side::Workers => {
            let mut jobs = Vec::new();
            for &id in &p.workers {
                jobs.push((
                    job_topic(id),
                    link.subscriber(&job_topic(id))?,
                    node.output(&topics::jobs(id, q.jobs))?,
                ));
            }
            let coarse_in = node.input(&topics::coarse(q.coarse))?;
            let hb_in = node.input(&topics::heartbeats())?;
            let (coarse, heartbeats) = (link.publisher("coarse")?, link.publisher("heartbeats")?);
            let host = host_id();
            let step = || {
                let mut busy = false;
                for (topic, sub, out) in &jobs {
                    while let Some((h, points)) =
                        link.take(sub, topic, wire::decode::<JobHeader, f32>)?
                    {
                        link.passed_on(topic, out.send(h, &points));
                        busy = true;
                    }
                }
                while let Some(s) = coarse_in.recv()? {
                    link.put(&coarse, "coarse", wire::encode(s.header(), s.payload()));
                    busy = true;
                }
                while let Some(mut b) = hb_in.recv()? {
                    b.remote_host = host;
                    link.put(&heartbeats, "heartbeats", wire::encode(&b, &[] as &[u8]));
                    busy = true;
                }
                Ok::<_, StageError>(busy)
            };
            node.run(&mut Polling {
                step,
                period: ZENOH_POLL,
            })?;
        }
    }
    for (what, counts) in [
        ("", &link.counts.forwarded),
        ("refused ", &link.counts.refused),
        ("failed ", &link.counts.failed),
    ] {
        for (k, n) in counts {
            tracing::info!("bridge {side}: {what}{k}: {n} messages");
        }
    }
    posepipe_pipeline::report::write(cfg, &node, &format!("bridge {side}"))?;
    Ok(link.counts)
}
