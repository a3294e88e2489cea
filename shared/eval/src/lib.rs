//! posepipe-eval: the metrics of the paper's protocol and of BOP, as plain functions, and the
//! scoring of a run's records against a dataset's ground truth.
//!
//! - [`boxes`]: robust 3-D boxes of point sets, IoU and MIR (the paper's detection test:
//!   a true positive when IoU >= 0.25 or MIR >= 0.90).
//! - [`pr`]: precision-recall over a score threshold and the area under the curve.
//! - [`pose`]: rotation/translation errors, MSSD and MSPD (BOP) with the object's symmetries.
//! - [`classification`]: accuracy overall, per scene and per instance.
//! - [`add`]: ADD and ADD-S on model points.
//! - [`stats`]: mean and p50/p95/p99 of timing samples.
//! - [`evaluate`]: a run's records (in process, through the processes, or re-read) against
//!   BOP ground truth: every metric above, per object and overall.
//! - [`detection`]: a detected-box run's proposals matched to the annotated boxes (detection
//!   precision and recall), rewritten as per-object records for [`evaluate`].
//! - [`profile`]: per-stage and per-hop latency from the records' traces; [`timeline`]:
//!   the traces as Chrome trace-event JSON (Perfetto, chrome://tracing).

pub mod add;
pub mod boxes;
pub mod classification;
pub mod detection;
pub mod evaluate;
pub mod pose;
pub mod pr;
pub mod profile;
pub mod stats;
pub mod timeline;
