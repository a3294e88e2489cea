//! posepipe-registration's integration tests, one binary.

mod colored_icp;
mod common;
mod examples;
mod global_real;
mod open3d_parity;
