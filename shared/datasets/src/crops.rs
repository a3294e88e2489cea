//! Labelled boxes for training and evaluating the colour classifier, from the three layouts
//! posepipe reads:
//! - `bop`: a split's frames, the `bbox_visib` of every visible object, label = `obj_id`;
//! - `uw-object`: `<category>/<category>_<n>/<view>_crop.png`, the whole crop, label =
//!   `<category>_<n>`;
//! - `uw-scenes`: a folder of `<video>.mat` label files next to `<video>/` frame folders, the
//!   boxes of each frame, label = `<category>_<instance>`.
//!
//! A labelled frame whose image is not on disk is listed in [`Listing::missing`], never
//! dropped silently.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use thiserror::Error;

use crate::bop::{BopError, Dataset};
use crate::uw::{self, UwError};

/// A dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Bop,
    UwObject,
    UwScenes,
}

impl FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Format, String> {
        match s {
            "bop" => Ok(Format::Bop),
            "uw-object" => Ok(Format::UwObject),
            "uw-scenes" => Ok(Format::UwScenes),
            other => Err(format!(
                "unknown format `{other}` (bop, uw-object, uw-scenes)"
            )),
        }
    }
}

impl Format {
    /// Guesses from the folder: `.mat` files mean UW Scenes, a `models` folder or a
    /// `camera.json` BOP, anything else UW Object.
    pub fn detect(dir: &Path) -> Format {
        let has_mat = std::fs::read_dir(dir)
            .map(|d| {
                d.filter_map(Result::ok)
                    .any(|e| e.path().extension().is_some_and(|x| x == "mat"))
            })
            .unwrap_or(false);
        if has_mat {
            Format::UwScenes
        } else if dir.join("models").is_dir() || dir.join("camera.json").is_file() {
            Format::Bop
        } else {
            Format::UwObject
        }
    }
}

/// Which part of a dataset to list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Selection {
    /// BOP split (default `train`); ignored by the UW layouts.
    pub split: String,
    /// Inclusive frame range (BOP image ids, UW Scenes 1-based frame numbers).
    pub frames: Option<(u32, u32)>,
}

impl Default for Selection {
    fn default() -> Self {
        Selection {
            split: "train".into(),
            frames: None,
        }
    }
}

/// Parses `A-B` (inclusive) or a single frame `A`.
pub fn parse_frames(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("`{s}` is not a frame range A-B");
    let (a, b) = s.split_once('-').unwrap_or((s, s));
    let a: u32 = a.trim().parse().map_err(|_| bad())?;
    let b: u32 = b.trim().parse().map_err(|_| bad())?;
    if b < a {
        return Err(bad());
    }
    Ok((a, b))
}

/// One box and its class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelledBox {
    /// `[x, y, w, h]`, 0-based pixels; `None` = the whole image.
    pub xywh: Option<[i32; 4]>,
    pub label: String,
}

/// One image with its labelled boxes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelledImage {
    pub rgb: PathBuf,
    /// The scene (BOP), video (UW Scenes) or instance (UW Object) it belongs to: per-scene
    /// accuracy groups by this.
    pub group: String,
    /// Frame number within the group (BOP image id, UW Scenes frame, UW Object view index).
    pub frame: u32,
    pub boxes: Vec<LabelledBox>,
}

/// The images of a selection, and the labelled frames whose image is missing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Listing {
    pub images: Vec<LabelledImage>,
    pub missing: Vec<PathBuf>,
}

impl Listing {
    pub fn boxes(&self) -> usize {
        self.images.iter().map(|i| i.boxes.len()).sum()
    }
}

/// Why a dataset could not be listed.
#[derive(Debug, Error)]
pub enum CropsError {
    #[error(transparent)]
    Bop(#[from] BopError),
    #[error(transparent)]
    Uw(#[from] UwError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, CropsError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| CropsError::Io {
            path: dir.to_owned(),
            source,
        })?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    v.sort();
    Ok(v)
}

fn in_range(frames: Option<(u32, u32)>, f: u32) -> bool {
    frames.is_none_or(|(a, b)| (a..=b).contains(&f))
}

/// Lists the labelled boxes of `dir` in `format`.
pub fn list(dir: &Path, format: Format, sel: &Selection) -> Result<Listing, CropsError> {
    match format {
        Format::Bop => list_bop(dir, sel),
        Format::UwObject => list_uw_object(dir, sel),
        Format::UwScenes => list_uw_scenes(dir, sel),
    }
}

fn list_bop(dir: &Path, sel: &Selection) -> Result<Listing, CropsError> {
    let ds = Dataset::open(dir)?;
    let mut out = Listing::default();
    for id in ds.scene_ids(&sel.split)? {
        let scene = ds.scene(&sel.split, id)?;
        for (&im, frame) in &scene.frames {
            if !in_range(sel.frames, im) {
                continue;
            }
            let boxes: Vec<LabelledBox> = frame
                .objects
                .iter()
                .filter_map(|o| {
                    o.bbox_visib.map(|b| LabelledBox {
                        xywh: Some(b),
                        label: o.obj_id.to_string(),
                    })
                })
                .collect();
            if boxes.is_empty() {
                continue;
            }
            let rgb = scene.rgb_path(im);
            if !rgb.exists() {
                out.missing.push(rgb);
                continue;
            }
            out.images.push(LabelledImage {
                rgb,
                group: format!("{}/{id:06}", sel.split),
                frame: im,
                boxes,
            });
        }
    }
    Ok(out)
}

fn list_uw_object(dir: &Path, sel: &Selection) -> Result<Listing, CropsError> {
    let mut out = Listing::default();
    for category in sorted_entries(dir)?.into_iter().filter(|p| p.is_dir()) {
        for instance in sorted_entries(&category)?
            .into_iter()
            .filter(|p| p.is_dir())
        {
            let label = instance
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let crops = sorted_entries(&instance)?
                .into_iter()
                .filter(|p| p.to_string_lossy().ends_with("_crop.png"));
            for (view, rgb) in crops.enumerate() {
                let view = view as u32 + 1;
                if !in_range(sel.frames, view) {
                    continue;
                }
                out.images.push(LabelledImage {
                    rgb,
                    group: label.clone(),
                    frame: view,
                    boxes: vec![LabelledBox {
                        xywh: None,
                        label: label.clone(),
                    }],
                });
            }
        }
    }
    Ok(out)
}

fn list_uw_scenes(dir: &Path, sel: &Selection) -> Result<Listing, CropsError> {
    let mut out = Listing::default();
    let mats = sorted_entries(dir)?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == "mat"));
    for mat in mats {
        let video = mat
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let labels = uw::read_scene_labels(&mat)?;
        for (i, frame_boxes) in labels.iter().enumerate() {
            let frame = i as u32 + 1;
            if frame_boxes.is_empty() || !in_range(sel.frames, frame) {
                continue;
            }
            let (rgb, _) = uw::scene_frame_paths(dir.join(&video), frame as usize);
            if !rgb.exists() {
                out.missing.push(rgb);
                continue;
            }
            out.images.push(LabelledImage {
                rgb,
                group: video.clone(),
                frame,
                boxes: frame_boxes
                    .iter()
                    .map(|b| LabelledBox {
                        xywh: Some(b.xywh()),
                        label: b.instance_name(),
                    })
                    .collect(),
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges() {
        assert_eq!(parse_frames("3-7"), Ok((3, 7)));
        assert_eq!(parse_frames("5"), Ok((5, 5)));
        assert!(parse_frames("7-3").is_err());
        assert!(parse_frames("a-b").is_err());
        assert_eq!("uw-scenes".parse(), Ok(Format::UwScenes));
        assert!("csv".parse::<Format>().is_err());
    }
}
