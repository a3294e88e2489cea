//! The stage-1 classifier: a backbone's features, standardized, into a logistic regression.
//! Saved as one versioned JSON file that names its backbone, so loading it brings back the
//! same preprocessing and network.

use std::path::{Path, PathBuf};

use posepipe_cloud::rgbd::RgbImage;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::backbone::{Backbone, InferenceError, LoadError};
use crate::logreg::{self, FitError, FitReport, LogRegParams, LogisticRegression, Standardizer};
use crate::preprocess::{BoxError, PixelBox};

pub const FORMAT: &str = "posepipe-classifier";
pub const VERSION: u32 = 1;

/// Where a classifier file keeps the features it was trained on (`cls.json`: the prefix
/// `cls.features`, so `cls.features.json` and `cls.features.f32`, as
/// [`crate::features::FeatureSet::save`] writes them): enrolling or forgetting an object retrains it
/// without recomputing the other objects' features.
pub fn features_prefix(classifier: &Path) -> PathBuf {
    classifier.with_extension("features")
}

/// Which backbone made the features, as given at training time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackboneRef {
    /// `lite0`, `mobilenetv2` or a config path.
    pub config: String,
    /// The config's `name`: checked when the classifier is loaded.
    pub name: String,
    pub output: String,
    pub input_size: u32,
    pub feature_dim: usize,
}

/// What the classifier was trained on (for the record; not used to predict).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    pub dataset: String,
    pub samples: usize,
    pub c: f64,
    pub iterations: usize,
    pub converged: bool,
    pub train_accuracy: f64,
}

/// The classifier file's contents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassifierModel {
    pub format: String,
    pub version: u32,
    pub backbone: BackboneRef,
    /// Class names, index = class id of the regression.
    pub labels: Vec<String>,
    pub standardizer: Standardizer,
    pub regression: LogisticRegression,
    pub training: TrainingInfo,
}

/// Why a classifier file could not be used.
#[derive(Debug, Error)]
pub enum ClassifierError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not JSON, or a field is missing.
    #[error("{path}: not a posepipe classifier: {reason}")]
    Parse { path: PathBuf, reason: String },
    /// A classifier of another format version, or inconsistent sizes.
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    /// Its backbone could not be loaded.
    #[error("classifier {path}: {source}")]
    Backbone { path: PathBuf, source: LoadError },
    /// Training failed.
    #[error("training: {0}")]
    Fit(#[from] FitError),
}

/// One box's result: class scores, best first.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Prediction {
    /// (class index, probability), sorted by probability, highest first.
    pub scores: Vec<(usize, f64)>,
}

impl Prediction {
    pub fn best(&self) -> (usize, f64) {
        self.scores[0]
    }
}

impl ClassifierModel {
    /// Trains from feature rows (`labels.len()` rows back to back) and their class names.
    pub fn train(
        features: &[f32],
        labels: &[String],
        backbone: BackboneRef,
        dataset: &str,
        params: &LogRegParams,
    ) -> Result<(ClassifierModel, FitReport), ClassifierError> {
        let dim = backbone.feature_dim;
        let mut names: Vec<String> = labels.to_vec();
        names.sort();
        names.dedup();
        let y: Vec<usize> = labels
            .iter()
            .map(|l| names.binary_search(l).expect("label from the list"))
            .collect();
        if features.len() != labels.len() * dim {
            return Err(FitError::Data(format!(
                "{} feature values for {} labels of dimension {dim}",
                features.len(),
                labels.len()
            ))
            .into());
        }
        let standardizer = Standardizer::fit(features, dim);
        let x: Vec<f32> = features
            .chunks_exact(dim)
            .flat_map(|r| standardizer.apply(r))
            .collect();
        let (regression, report) = logreg::fit(&x, &y, dim, names.len(), params)?;
        let correct = x
            .chunks_exact(dim)
            .zip(&y)
            .filter(|(r, c)| argmax(&regression.predict_proba(r)) == **c)
            .count();
        let model = ClassifierModel {
            format: FORMAT.into(),
            version: VERSION,
            backbone,
            labels: names,
            standardizer,
            regression,
            training: TrainingInfo {
                dataset: dataset.into(),
                samples: y.len(),
                c: params.c,
                iterations: report.iterations,
                converged: report.converged,
                train_accuracy: correct as f64 / y.len() as f64,
            },
        };
        Ok((model, report))
    }

    /// Class scores of one raw (unstandardized) feature row.
    pub fn predict(&self, features: &[f32]) -> Prediction {
        let p = self
            .regression
            .predict_proba(&self.standardizer.apply(features));
        let mut scores: Vec<(usize, f64)> = p.into_iter().enumerate().collect();
        scores.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        Prediction { scores }
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ClassifierError> {
        let path = path.as_ref();
        let text = serde_json::to_string(self).expect("plain data serializes");
        std::fs::write(path, text).map_err(|source| ClassifierError::Io {
            path: path.to_owned(),
            source,
        })
    }

    pub fn load(path: impl AsRef<Path>) -> Result<ClassifierModel, ClassifierError> {
        let path = path.as_ref();
        let text = std::fs::read(path).map_err(|source| ClassifierError::Io {
            path: path.to_owned(),
            source,
        })?;
        let model: ClassifierModel =
            serde_json::from_slice(&text).map_err(|e| ClassifierError::Parse {
                path: path.to_owned(),
                reason: e.to_string(),
            })?;
        let invalid = |reason: String| ClassifierError::Invalid {
            path: path.to_owned(),
            reason,
        };
        if model.format != FORMAT || model.version != VERSION {
            return Err(invalid(format!(
                "format {} version {}, this build reads {FORMAT} version {VERSION}",
                model.format, model.version
            )));
        }
        let (k, d) = (model.labels.len(), model.backbone.feature_dim);
        let r = &model.regression;
        if k == 0
            || r.classes != k
            || r.dim != d
            || r.weights.len() != k * d
            || r.bias.len() != k
            || model.standardizer.mean.len() != d
            || model.standardizer.scale.len() != d
        {
            return Err(invalid(format!(
                "inconsistent sizes: {k} labels, feature dimension {d}"
            )));
        }
        Ok(model)
    }
}

fn argmax(p: &[f64]) -> usize {
    p.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
        .map(|(i, _)| i)
        .unwrap_or(0)
}

/// A classifier with its backbone loaded: boxes in, predictions out.
pub struct Classifier {
    pub model: ClassifierModel,
    pub backbone: Backbone,
}

impl Classifier {
    /// Loads the file and the backbone it names; `threads` as in [`Backbone::load`].
    pub fn load(path: impl AsRef<Path>, threads: usize) -> Result<Classifier, ClassifierError> {
        let path = path.as_ref();
        let model = ClassifierModel::load(path)?;
        // The backbone config, and the ONNX file it names, must lie beside the classifier file
        // or in the install folder: a classifier file cannot make us load any file.
        let invalid = |reason: String| ClassifierError::Invalid {
            path: path.to_owned(),
            reason,
        };
        let folder = path.parent().unwrap_or(Path::new("."));
        let folder = if folder.as_os_str().is_empty() {
            Path::new(".")
        } else {
            folder
        };
        let installed = crate::home::home();
        let roots = [folder, installed.as_path()];
        // (A missing file is left to the loaders, whose errors say how to install it.)
        let confine = |p: PathBuf, roots: &[&Path]| match p.exists() {
            true => crate::home::confine(&p, roots).map_err(invalid),
            false => Ok(p),
        };
        let config_path = confine(
            crate::home::backbone_config_path(&model.backbone.config),
            &roots,
        )?;
        let backbone_err = |source| ClassifierError::Backbone {
            path: path.to_owned(),
            source,
        };
        let mut config = crate::config::BackboneConfig::load(&config_path)
            .map_err(|e| backbone_err(LoadError::from(e)))?;
        let config_dir = config_path.parent().unwrap_or(Path::new("."));
        config.model = confine(config.model.clone(), &[config_dir, installed.as_path()])?;
        let backbone = Backbone::load(config, threads).map_err(backbone_err)?;
        if backbone.config().name != model.backbone.name
            || backbone.config().output != model.backbone.output
            || backbone.config().input_size != model.backbone.input_size
        {
            return Err(ClassifierError::Invalid {
                path: path.to_owned(),
                reason: format!(
                    "trained on backbone {} ({}, {} px) but {} is now {} ({}, {} px)",
                    model.backbone.name,
                    model.backbone.output,
                    model.backbone.input_size,
                    model.backbone.config,
                    backbone.config().name,
                    backbone.config().output,
                    backbone.config().input_size
                ),
            });
        }
        Ok(Classifier { model, backbone })
    }

    pub fn label(&self, class: usize) -> &str {
        &self.model.labels[class]
    }

    /// Predictions for every box of a frame, in box order; a bad box gets its own error.
    pub fn classify(
        &mut self,
        image: &RgbImage,
        boxes: &[PixelBox],
    ) -> Result<Vec<Result<Prediction, BoxError>>, InferenceError> {
        let dim = self.model.backbone.feature_dim;
        let features = self.backbone.features(image, boxes)?;
        if let Some(Ok(f)) = features
            .iter()
            .find(|f| matches!(f, Ok(f) if f.len() != dim))
        {
            return Err(InferenceError::FeatureDim {
                model: self.backbone.config().name.clone(),
                output: self.backbone.config().output.clone(),
                expected: dim,
                found: f.len(),
            });
        }
        Ok(features
            .into_iter()
            .map(|f| f.map(|f| self.model.predict(&f)))
            .collect())
    }
}

/// The [`BackboneRef`] of a loaded backbone (after one run, so the feature size is known).
pub fn backbone_ref(config_name_or_path: &str, backbone: &Backbone) -> Option<BackboneRef> {
    Some(BackboneRef {
        config: config_name_or_path.into(),
        name: backbone.config().name.clone(),
        output: backbone.config().output.clone(),
        input_size: backbone.config().input_size,
        feature_dim: backbone.feature_dim()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_classifier_file_cannot_name_a_backbone_outside_its_folder_or_the_install() {
        let dir = std::env::temp_dir().join(format!("pp-clf-{}", std::process::id()));
        let (mine, elsewhere) = (dir.join("mine"), dir.join("elsewhere"));
        std::fs::create_dir_all(&mine).unwrap();
        std::fs::create_dir_all(&elsewhere).unwrap();
        let planted = elsewhere.join("evil.toml");
        std::fs::write(
            &planted,
            "name = \"b\"\nmodel = \"/bin/sh\"\nmean_rgb = [0.0, 0.0, 0.0]\nstd_rgb = [1.0, 1.0, 1.0]\n",
        )
        .unwrap();
        let labels: Vec<String> = ["a", "b"].iter().map(|s| s.to_string()).collect();
        let backbone = |config: &Path| BackboneRef {
            config: config.display().to_string(),
            name: "b".into(),
            output: "logits".into(),
            input_size: 224,
            feature_dim: 2,
        };
        let features = [1.0, 0.0, 0.0, 1.0];
        let train = |config: &Path| {
            ClassifierModel::train(
                &features,
                &labels,
                backbone(config),
                "t",
                &Default::default(),
            )
            .unwrap()
            .0
        };
        let file = mine.join("classifier.json");
        train(&planted).save(&file).unwrap();
        let err = Classifier::load(&file, 1)
            .err()
            .expect("refused")
            .to_string();
        assert!(err.contains("evil.toml is outside"), "{err}");
        // Beside the file, but naming a model elsewhere: refused too.
        let beside = mine.join("b.toml");
        std::fs::copy(&planted, &beside).unwrap();
        train(&beside).save(&file).unwrap();
        let err = Classifier::load(&file, 1)
            .err()
            .expect("refused")
            .to_string();
        assert!(err.contains("/bin/sh is outside"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
