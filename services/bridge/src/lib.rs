//! posepipe's bridge between hosts (cargo feature `zenoh`): [`bridge`] forwards a run's jobs,
//! results and heartbeats over Zenoh; [`session`] builds and checks the link (TLS, endpoints,
//! bounds) before it opens.

#[cfg(feature = "zenoh")]
pub mod bridge;
#[cfg(feature = "zenoh")]
pub mod session;
