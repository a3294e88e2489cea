//! Stage 1 of the paper: colour-feature classification.
//!
//! - [`home`]: where `deploy/setup.sh` put the ONNX Runtime library and the exported models.
//! - [`config`]: a backbone as configuration (ONNX file, input size, normalization), so any
//!   ImageNet ONNX classifier drops in without code changes.
//! - [`preprocess`]: crop each box, resize to the network input, normalize into NCHW.
//! - [`backbone`]: batched inference with ONNX Runtime (`ort`), features per box.
//! - [`logreg`]: multinomial logistic regression with L2, trained by L-BFGS.
//! - [`features`]: features of every labelled box of a dataset, and a numpy-readable file.
//! - [`classifier`]: backbone + standardizer + logistic regression as one versioned file.

pub mod backbone;
pub mod classifier;
pub mod config;
pub mod features;
pub mod home;
pub mod logreg;
pub mod preprocess;

pub use backbone::{Backbone, InferenceError, LoadError};
pub use classifier::{Classifier, ClassifierError, Prediction};
pub use config::{BackboneConfig, ConfigError};
pub use preprocess::{BoxError, PixelBox};
