//! posepipe-vision's integration tests, one binary.

mod bad_input;
mod common;
mod onnx_parity;
mod real_crops;
