//! The messages posepipe's processes exchange and the iceoryx2 services that carry them.
//!
//! - [`msg`]: `#[repr(C)]` + `ZeroCopySend` payloads and user headers; every message carries
//!   a [`msg::Trace`], the monotonic time at each point it passed.
//! - [`node`]: the node API of a stage process: typed input/output ports opened from
//!   topics, each with an event service that wakes its readers.
//! - [`stage`]: a process as a [`Stage`] (a typed event enum, one method per event) and the
//!   one loop that feeds it, asleep in a `WaitSet` between messages.
//! - [`camera`]: the frames a camera driver publishes for a run, the one description of
//!   their layout.
//! - [`published`]: the per-frame results a run publishes for other programs, the one
//!   description of their layout.
//! - [`topics`]: the services of a run and their message types.
//! - [`bus`]: queue depths and policies, the transport's errors, stale shared-memory clean-up.
//! - [`clock`]: the system-wide monotonic clock the traces use.
//! - [`token`]: the run token every message between a run's stages carries; a message
//!   without it is refused.
//! - [`validate`]: what a received message must satisfy; the node API refuses, counts and
//!   skips the rest.
//! - [`wire`]: messages as bytes for a transport between hosts (the bridge).

pub mod bus;
pub mod camera;
pub mod clock;
pub mod msg;
pub mod node;
pub mod published;
pub mod stage;
pub mod token;
pub mod topics;
pub mod validate;
pub mod wire;

pub use bus::{BusError, Policy, Queue};
pub use node::Node;
pub use stage::Stage;
