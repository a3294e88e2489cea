//! The messages posepipe's processes exchange and the iceoryx2 services that carry them.
//!
//! - [`msg`]: `#[repr(C)]` + `ZeroCopySend` payloads and user headers; every message carries
//!   a [`msg::Trace`], the monotonic time at each point it passed.
//! - [`bus`]: one iceoryx2 node per process and the named services of a run, with each
//!   input's queue depth and its policy when the reader falls behind.
//! - [`clock`]: the system-wide monotonic clock the traces use.

pub mod bus;
pub mod clock;
pub mod msg;

pub use bus::{Bus, BusError, Policy, Queue};
