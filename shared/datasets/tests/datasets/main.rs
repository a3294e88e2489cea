//! posepipe-datasets's integration tests, one binary.

mod synth_bop;
mod uw_real;
