//! The cross-process tests, one binary: the fixture (a generated dataset, its database and
//! classifier) is built once for all of them, and tests that share no run name run in parallel.

mod camera;
mod crafted_files;
mod eval;
mod examples;
mod hostile;
mod pipeline;
mod recording;
mod reliability;
mod results;
mod services;
mod shared_memory;
mod tracking;
