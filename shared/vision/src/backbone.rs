//! A backbone CNN run through ONNX Runtime: boxes of a frame in, one feature row per box out.

use std::path::PathBuf;
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::TensorRef;
use posepipe_cloud::rgbd::RgbImage;
use thiserror::Error;

use crate::config::{BackboneConfig, ConfigError};
use crate::home;
use crate::preprocess::{BoxError, PixelBox, Preprocessor};

/// Boxes per ONNX Runtime call by default; a frame with more boxes runs in several batches.
/// Two: at the classifier's one thread a larger batch is no faster (8 boxes in one call or in
/// four: 86.4 against 87.6 crops/s, `bench_classifier`; at 2 threads one call is up to a tenth
/// faster), and ONNX Runtime holds every image's activations at once: the classifier process
/// peaked at 192 MB with 16, 112 MB with 2 (scripts/BENCHMARKS.md, "Stage 1's batch").
pub const MAX_BATCH: usize = 2;

/// Why a backbone could not be loaded.
#[derive(Debug, Error)]
pub enum LoadError {
    /// The backbone config could not be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The ONNX Runtime shared library could not be loaded.
    #[error(
        "ONNX Runtime library {library}: {reason} (run deploy/setup.sh, or set ORT_DYLIB_PATH)"
    )]
    Runtime { library: PathBuf, reason: String },
    /// The model file does not exist.
    #[error("model {0}: no such file (run deploy/setup.sh for the exported backbones)")]
    MissingModel(PathBuf),
    /// ONNX Runtime refused the model file (corrupt, or not an ONNX model).
    #[error("model {path}: {reason}")]
    Model { path: PathBuf, reason: String },
    /// The config names an input or output the model does not have.
    #[error("model {path}: no {kind} named `{name}` (it has: {available})")]
    UnknownName {
        path: PathBuf,
        kind: &'static str,
        name: String,
        available: String,
    },
}

/// Why a batch could not be run.
#[derive(Debug, Error)]
pub enum InferenceError {
    /// ONNX Runtime failed while running the model.
    #[error("running {model}: {reason}")]
    Run { model: String, reason: String },
    /// The output is not one row of features per box.
    #[error("{model}: output `{output}` has shape {shape:?}, expected [{batch}, D]")]
    OutputShape {
        model: String,
        output: String,
        shape: Vec<i64>,
        batch: usize,
    },
    /// The output rows are not as long as the classifier was trained on.
    #[error(
        "{model}: output `{output}` has {found} values per box, the classifier expects {expected}"
    )]
    FeatureDim {
        model: String,
        output: String,
        expected: usize,
        found: usize,
    },
}

/// ONNX Runtime allows one environment per process; it is created on first use from the
/// library [`home::onnxruntime_library`] names.
fn environment() -> Result<&'static ort::environment::Environment, LoadError> {
    static ENV: OnceLock<Result<ort::environment::Environment, (PathBuf, String)>> =
        OnceLock::new();
    let result = ENV.get_or_init(|| {
        let library = home::onnxruntime_library();
        if !library.exists() {
            return Err((library, "no such file".into()));
        }
        ort::init_from(&library)
            .map_err(|e| e.to_string())
            .and_then(|b| b.with_name("posepipe").build().map_err(|e| e.to_string()))
            .map_err(|reason| (library, reason))
    });
    result
        .as_ref()
        .map_err(|(library, reason)| LoadError::Runtime {
            library: library.clone(),
            reason: reason.clone(),
        })
}

/// A loaded backbone: session plus its preprocessing.
pub struct Backbone {
    config: BackboneConfig,
    session: Session,
    pre: Preprocessor,
    batch: Vec<f32>,
    max_batch: usize,
    feature_dim: Option<usize>,
}

impl Backbone {
    /// Loads the backbone a config file names (or `lite0` / `mobilenetv2`).
    pub fn from_name(name_or_path: &str, threads: usize) -> Result<Backbone, LoadError> {
        let config = BackboneConfig::load(home::backbone_config_path(name_or_path))?;
        Backbone::load(config, threads)
    }

    /// `threads`: ONNX Runtime's intra-op threads (1 = single-threaded; 0 = its default).
    pub fn load(config: BackboneConfig, threads: usize) -> Result<Backbone, LoadError> {
        let env = environment()?;
        if !config.model.exists() {
            return Err(LoadError::MissingModel(config.model.clone()));
        }
        let model_err = |reason: String| LoadError::Model {
            path: config.model.clone(),
            reason,
        };
        let session = Session::builder(env)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_threads(threads)
            .map_err(|e| model_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .commit_from_file(&config.model)
            .map_err(|e| model_err(e.to_string()))?;
        let names = |outlets: &[ort::value::Outlet]| {
            outlets
                .iter()
                .map(|o| o.name().to_string())
                .collect::<Vec<_>>()
        };
        for (kind, name, available) in [
            ("input", &config.input, names(session.inputs())),
            ("output", &config.output, names(session.outputs())),
        ] {
            if !available.contains(name) {
                return Err(LoadError::UnknownName {
                    path: config.model.clone(),
                    kind,
                    name: name.clone(),
                    available: available.join(", "),
                });
            }
        }
        Ok(Backbone {
            pre: Preprocessor::new(&config),
            config,
            session,
            batch: Vec::new(),
            max_batch: MAX_BATCH,
            feature_dim: None,
        })
    }

    /// Boxes per ONNX Runtime call from now on (at least 1; [`MAX_BATCH`] unless set).
    pub fn set_max_batch(&mut self, boxes: usize) {
        self.max_batch = boxes.max(1);
    }

    pub fn config(&self) -> &BackboneConfig {
        &self.config
    }

    /// Length of one feature row, known after the first run.
    pub fn feature_dim(&self) -> Option<usize> {
        self.feature_dim
    }

    /// Runs `batch` preprocessed inputs (`batch * 3 * S * S` floats, NCHW) and returns the
    /// configured output, `batch` rows back to back.
    pub fn run_tensor(&mut self, input: &[f32], batch: usize) -> Result<Vec<f32>, InferenceError> {
        let s = self.config.input_size as usize;
        assert_eq!(input.len(), batch * 3 * s * s, "input length");
        let model = self.config.name.clone();
        let run_err = |e: ort::Error| InferenceError::Run {
            model: model.clone(),
            reason: e.to_string(),
        };
        let tensor = TensorRef::from_array_view(([batch, 3, s, s], input)).map_err(run_err)?;
        let outputs = self
            .session
            .run(ort::inputs![self.config.input.as_str() => tensor])
            .map_err(run_err)?;
        let (shape, data) = outputs[self.config.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(run_err)?;
        let dims: Vec<i64> = shape.iter().copied().collect();
        if dims.len() != 2 || dims[0] as usize != batch || dims[1] <= 0 {
            return Err(InferenceError::OutputShape {
                model,
                output: self.config.output.clone(),
                shape: dims,
                batch,
            });
        }
        self.feature_dim = Some(dims[1] as usize);
        Ok(data.to_vec())
    }

    /// Features of every box of one frame, in box order. A bad box gets its own error and
    /// the others are still computed; an ONNX Runtime failure fails the frame.
    pub fn features(
        &mut self,
        image: &RgbImage,
        boxes: &[PixelBox],
    ) -> Result<Vec<Result<Vec<f32>, BoxError>>, InferenceError> {
        let mut results: Vec<Result<Vec<f32>, BoxError>> = Vec::with_capacity(boxes.len());
        let mut pending = Vec::new(); // indices into results of preprocessed boxes
        let len = self.pre.tensor_len();
        let mut batch = std::mem::take(&mut self.batch);
        batch.clear();
        for (i, b) in boxes.iter().enumerate() {
            batch.resize((pending.len() + 1) * len, 0.0);
            let start = pending.len() * len;
            match self.pre.crop_into(image, *b, &mut batch[start..]) {
                Ok(()) => {
                    pending.push(i);
                    results.push(Ok(Vec::new()));
                }
                Err(e) => {
                    batch.truncate(start);
                    results.push(Err(e));
                }
            }
            if pending.len() == self.max_batch || (i + 1 == boxes.len() && !pending.is_empty()) {
                let out = self.run_tensor(&batch[..pending.len() * len], pending.len());
                let out = match out {
                    Ok(o) => o,
                    Err(e) => {
                        self.batch = batch;
                        return Err(e);
                    }
                };
                let dim = out.len() / pending.len();
                for (row, &j) in pending.iter().enumerate() {
                    results[j] = Ok(out[row * dim..(row + 1) * dim].to_vec());
                }
                pending.clear();
                batch.clear();
            }
        }
        self.batch = batch;
        Ok(results)
    }
}
