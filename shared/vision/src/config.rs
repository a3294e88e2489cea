//! A backbone as configuration: which ONNX file, its input and output names, the input size
//! and the normalization. `tools/export-models` writes one per exported network.
//!
//! ```toml
//! name = "efficientnet-lite0"
//! model = "efficientnet-lite0.onnx"  # relative to the config file
//! input = "input"                    # default "input"
//! output = "logits"                  # default "logits": the paper's 1000-dim feature
//! input_size = 224                   # default 224
//! mean_rgb = [127.0, 127.0, 127.0]   # value = (pixel - mean) / std, pixel in 0-255
//! std_rgb = [128.0, 128.0, 128.0]
//! resize = "bilinear"                # default; or "nearest", "catmull-rom"
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How a crop is resized to the network input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ResizeFilter {
    Nearest,
    #[default]
    Bilinear,
    CatmullRom,
}

/// One backbone's configuration. See the module docs for the file format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneConfig {
    pub name: String,
    /// The ONNX file; a relative path is taken from the config file's folder.
    pub model: PathBuf,
    #[serde(default = "default_input")]
    pub input: String,
    #[serde(default = "default_output")]
    pub output: String,
    #[serde(default = "default_size")]
    pub input_size: u32,
    pub mean_rgb: [f32; 3],
    pub std_rgb: [f32; 3],
    #[serde(default)]
    pub resize: ResizeFilter,
}

fn default_input() -> String {
    "input".into()
}
fn default_output() -> String {
    "logits".into()
}
fn default_size() -> u32 {
    224
}

/// Why a backbone config could not be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read (missing: run `deploy/setup.sh` for the exported backbones).
    #[error("{path}: {source} (the exported backbones are installed by deploy/setup.sh)")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not valid TOML or misses a field.
    #[error("{path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    /// A value is out of range.
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

impl BackboneConfig {
    /// Reads a config; `model` comes back resolved against the config's folder.
    pub fn load(path: impl AsRef<Path>) -> Result<BackboneConfig, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut config: BackboneConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        if config.model.is_relative() {
            config.model = path.parent().unwrap_or(Path::new(".")).join(&config.model);
        }
        config.validate().map_err(|reason| ConfigError::Invalid {
            path: path.to_owned(),
            reason,
        })?;
        Ok(config)
    }

    fn validate(&self) -> Result<(), String> {
        if !(8..=4096).contains(&self.input_size) {
            return Err(format!("input_size {} is not in 8..=4096", self.input_size));
        }
        if self.std_rgb.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(format!("std_rgb {:?} must be positive", self.std_rgb));
        }
        if self.mean_rgb.iter().any(|m| !m.is_finite()) {
            return Err(format!("mean_rgb {:?} must be finite", self.mean_rgb));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_relative_model_path() {
        let dir = std::env::temp_dir().join(format!("pp-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("b.toml");
        std::fs::write(
            &path,
            "name = \"b\"\nmodel = \"b.onnx\"\nmean_rgb = [1.0, 2.0, 3.0]\nstd_rgb = [4.0, 5.0, 6.0]\n",
        )
        .unwrap();
        let c = BackboneConfig::load(&path).unwrap();
        assert_eq!(c.model, dir.join("b.onnx"));
        assert_eq!(
            (c.input.as_str(), c.output.as_str(), c.input_size),
            ("input", "logits", 224)
        );
        assert_eq!(c.resize, ResizeFilter::Bilinear);

        std::fs::write(&path, "name = \"b\"\nmodel = \"b.onnx\"\nmean_rgb = [0.0, 0.0, 0.0]\nstd_rgb = [1.0, 0.0, 1.0]\n").unwrap();
        let e = BackboneConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("std_rgb"), "{e}");
        std::fs::write(&path, "name = \"b\"\nmodle = \"b.onnx\"\n").unwrap();
        let e = BackboneConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("modle"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
