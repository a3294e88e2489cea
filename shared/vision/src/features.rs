//! Features of every labelled box of a dataset listing, and a plain file format for them
//! (`PREFIX.json`: dimension, labels, groups; `PREFIX.f32`: rows, little-endian) that numpy
//! reads with `fromfile`, so other tools (scikit-learn) can use the same features.

use std::path::{Path, PathBuf};

use posepipe_cloud::rgbd;
use posepipe_datasets::crops::Listing;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::backbone::{Backbone, InferenceError};
use crate::classifier::BackboneRef;
use crate::preprocess::PixelBox;

/// Feature rows with their labels and where each came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeatureSet {
    /// The backbone that made them (set by [`FeatureSet::extract`]).
    pub backbone: Option<BackboneRef>,
    pub dim: usize,
    #[serde(skip)]
    pub rows: Vec<f32>,
    pub labels: Vec<String>,
    pub groups: Vec<String>,
    pub frames: Vec<u32>,
    /// Boxes that could not be used: (image, box index, why).
    pub failures: Vec<(PathBuf, usize, String)>,
}

/// Why features could not be extracted or stored.
#[derive(Debug, Error)]
pub enum FeaturesError {
    #[error(transparent)]
    Inference(#[from] InferenceError),
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
}

impl FeatureSet {
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.rows[i * self.dim..(i + 1) * self.dim]
    }

    /// Features of every box of `listing`, all boxes of one image in one batch. An image
    /// that cannot be read, or a box outside its image, is recorded in `failures` and the
    /// rest goes on; an ONNX Runtime failure stops the run.
    /// `config` is how the backbone was named (`lite0`, a path), recorded in the set.
    pub fn extract(
        backbone: &mut Backbone,
        config: &str,
        listing: &Listing,
    ) -> Result<FeatureSet, FeaturesError> {
        let mut set = FeatureSet::default();
        for image in &listing.images {
            let rgb = match rgbd::load_color(&image.rgb) {
                Ok(rgb) => rgb,
                Err(e) => {
                    for i in 0..image.boxes.len() {
                        set.failures.push((image.rgb.clone(), i, e.to_string()));
                    }
                    continue;
                }
            };
            let boxes: Vec<PixelBox> = image
                .boxes
                .iter()
                .map(|b| match b.xywh {
                    Some([x, y, w, h]) => PixelBox::new(x as i64, y as i64, w as i64, h as i64),
                    None => PixelBox::whole(&rgb),
                })
                .collect();
            for (i, (f, b)) in backbone
                .features(&rgb, &boxes)?
                .into_iter()
                .zip(&image.boxes)
                .enumerate()
            {
                match f {
                    Ok(f) => {
                        set.dim = f.len();
                        set.rows.extend(f);
                        set.labels.push(b.label.clone());
                        set.groups.push(image.group.clone());
                        set.frames.push(image.frame);
                    }
                    Err(e) => set.failures.push((image.rgb.clone(), i, e.to_string())),
                }
            }
        }
        set.backbone = crate::classifier::backbone_ref(config, backbone);
        Ok(set)
    }

    /// Splits off the last `n` rows of every label (in listing order) as a held-out set.
    pub fn hold_out_per_label(&self, n: usize) -> (FeatureSet, FeatureSet) {
        let mut keep = vec![true; self.len()];
        let mut seen: std::collections::BTreeMap<&str, usize> = Default::default();
        for i in (0..self.len()).rev() {
            let c = seen.entry(&self.labels[i]).or_default();
            if *c < n {
                keep[i] = false;
                *c += 1;
            }
        }
        let pick = |want: bool| {
            let mut s = FeatureSet {
                backbone: self.backbone.clone(),
                dim: self.dim,
                ..Default::default()
            };
            for i in (0..self.len()).filter(|&i| keep[i] == want) {
                s.rows.extend_from_slice(self.row(i));
                s.labels.push(self.labels[i].clone());
                s.groups.push(self.groups[i].clone());
                s.frames.push(self.frames[i]);
            }
            s
        };
        (pick(true), pick(false))
    }

    /// Appends `other`'s rows; both must come from one backbone (same name and dimension).
    pub fn extend(&mut self, other: &FeatureSet) -> Result<(), String> {
        let name = |s: &FeatureSet| s.backbone.as_ref().map(|b| b.name.clone());
        if self.is_empty() {
            self.backbone = other.backbone.clone();
            self.dim = other.dim;
        } else if !other.is_empty() && (self.dim != other.dim || name(self) != name(other)) {
            return Err(format!(
                "features of {:?} (dimension {}) cannot join features of {:?} (dimension {})",
                name(other),
                other.dim,
                name(self),
                self.dim
            ));
        }
        self.rows.extend_from_slice(&other.rows);
        self.labels.extend(other.labels.iter().cloned());
        self.groups.extend(other.groups.iter().cloned());
        self.frames.extend(other.frames.iter().copied());
        Ok(())
    }

    /// The rows of every label but `label`.
    pub fn without_label(&self, label: &str) -> FeatureSet {
        let mut s = FeatureSet {
            backbone: self.backbone.clone(),
            dim: self.dim,
            ..Default::default()
        };
        for i in (0..self.len()).filter(|&i| self.labels[i] != label) {
            s.rows.extend_from_slice(self.row(i));
            s.labels.push(self.labels[i].clone());
            s.groups.push(self.groups[i].clone());
            s.frames.push(self.frames[i]);
        }
        s
    }

    fn paths(prefix: &Path) -> (PathBuf, PathBuf) {
        let p = prefix.as_os_str().to_owned();
        let mut json = p.clone();
        json.push(".json");
        let mut raw = p;
        raw.push(".f32");
        (json.into(), raw.into())
    }

    /// Writes `PREFIX.json` and `PREFIX.f32`.
    pub fn save(&self, prefix: &Path) -> Result<(), FeaturesError> {
        let (json, raw) = Self::paths(prefix);
        let err = |path: &Path, e: std::io::Error| FeaturesError::File {
            path: path.to_owned(),
            reason: e.to_string(),
        };
        std::fs::write(&json, serde_json::to_vec(self).expect("plain data"))
            .map_err(|e| err(&json, e))?;
        let bytes: Vec<u8> = self.rows.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&raw, bytes).map_err(|e| err(&raw, e))
    }

    /// Reads what [`FeatureSet::save`] wrote.
    pub fn load(prefix: &Path) -> Result<FeatureSet, FeaturesError> {
        let (json, raw) = Self::paths(prefix);
        let bad = |path: &Path, reason: String| FeaturesError::File {
            path: path.to_owned(),
            reason,
        };
        let text = std::fs::read(&json).map_err(|e| bad(&json, e.to_string()))?;
        let mut set: FeatureSet =
            serde_json::from_slice(&text).map_err(|e| bad(&json, e.to_string()))?;
        let bytes = std::fs::read(&raw).map_err(|e| bad(&raw, e.to_string()))?;
        if bytes.len() != set.len() * set.dim * 4
            || set.groups.len() != set.len()
            || set.frames.len() != set.len()
        {
            return Err(bad(
                &raw,
                format!(
                    "{} bytes for {} rows of {} floats",
                    bytes.len(),
                    set.len(),
                    set.dim
                ),
            ));
        }
        set.rows = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        Ok(set)
    }
}
