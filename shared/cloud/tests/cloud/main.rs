//! posepipe-cloud's integration tests, one binary (each test file would link the graph again).

mod bad_input;
mod real_data;
