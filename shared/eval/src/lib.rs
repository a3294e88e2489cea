//! posepipe-eval: the metrics of the paper's protocol and of BOP, as plain functions.
//!
//! - [`boxes`]: robust 3-D boxes of point sets, IoU and MIR (the paper's detection test:
//!   a true positive when IoU >= 0.25 or MIR >= 0.90).
//! - [`pr`]: precision-recall over a score threshold and the area under the curve.
//! - [`pose`]: MSSD and MSPD (BOP), with the object's symmetries.

pub mod boxes;
pub mod pose;
pub mod pr;
