//! posepipe-eval: the metrics of the paper's protocol and of BOP, as plain functions.
//!
//! - [`boxes`]: robust 3-D boxes of point sets, IoU and MIR (the paper's detection test:
//!   a true positive when IoU >= 0.25 or MIR >= 0.90).
//! - [`pr`]: precision-recall over a score threshold and the area under the curve.
//! - [`pose`]: rotation/translation errors, MSSD and MSPD (BOP) with the object's symmetries.
//! - [`classification`]: accuracy overall, per scene and per instance.
//! - [`stats`]: mean and p50/p95/p99 of timing samples.

pub mod boxes;
pub mod classification;
pub mod pose;
pub mod pr;
pub mod stats;
