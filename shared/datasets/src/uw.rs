//! UW RGB-D Scenes v1 and UW RGB-D Object (Lai, Bo, Ren, Fox, ICRA 2011).
//!
//! - Scenes: frames `<scene>_<n>_<f>.png` / `_depth.png` (frames count from 1); labels in
//!   `<scene>_<n>.mat`, variable `bboxes`: a cell per frame of struct arrays
//!   {category, instance, top, bottom, left, right}, 1-based inclusive pixels.
//! - Object: per view `<name>_crop.png`, `_depthcrop.png`, `_maskcrop.png` and `_loc.txt`
//!   ("col,row", 1-based, of the crop's top-left pixel in the 640x480 frame).
//! - Camera: [`posepipe_cloud::rgbd::Intrinsics::UW_KINECT`], depth in millimetres.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::mat5::{self, MatError, Value};

/// One labelled box of a UW Scenes frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UwBox {
    /// Category name, e.g. `soda_can`.
    pub category: String,
    /// Instance number within the category (`soda_can_4` is instance 4).
    pub instance: u32,
    /// 1-based inclusive pixel bounds, as stored.
    pub top: u32,
    pub bottom: u32,
    pub left: u32,
    pub right: u32,
}

impl UwBox {
    /// `category_instance`, the object's identity.
    pub fn instance_name(&self) -> String {
        format!("{}_{}", self.category, self.instance)
    }

    /// 0-based `[x, y, width, height]` (the BOP convention).
    pub fn xywh(&self) -> [i32; 4] {
        [
            self.left as i32 - 1,
            self.top as i32 - 1,
            self.right as i32 - self.left as i32 + 1,
            self.bottom as i32 - self.top as i32 + 1,
        ]
    }
}

/// Why UW data could not be read.
#[derive(Debug, Error)]
pub enum UwError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The MAT-file is corrupt or unsupported.
    #[error("{path}: {source}")]
    Mat { path: PathBuf, source: MatError },
    /// The file parsed but does not hold what the UW layout says.
    #[error("{path}: {reason}")]
    Layout { path: PathBuf, reason: String },
}

fn read(path: &Path) -> Result<Vec<u8>, UwError> {
    std::fs::read(path).map_err(|source| UwError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Boxes per frame of a UW Scenes label file; entry 0 is frame 1.
pub fn read_scene_labels(path: impl AsRef<Path>) -> Result<Vec<Vec<UwBox>>, UwError> {
    let path = path.as_ref();
    let layout = |reason: String| UwError::Layout {
        path: path.to_owned(),
        reason,
    };
    let vars = mat5::parse(&read(path)?).map_err(|source| UwError::Mat {
        path: path.to_owned(),
        source,
    })?;
    let Some((_, Value::Cell { items, .. })) = vars.iter().find(|(n, _)| n == "bboxes") else {
        return Err(layout("no cell array variable `bboxes`".into()));
    };
    items
        .iter()
        .enumerate()
        .map(|(f, frame)| match frame {
            Value::Empty => Ok(Vec::new()),
            Value::Struct { items, .. } if items.is_empty() => Ok(Vec::new()),
            v @ Value::Struct { .. } => (0..v.len())
                .map(|k| {
                    let num = |name: &str| {
                        v.field(k, name)
                            .and_then(Value::scalar)
                            .filter(|x| *x >= 0.0 && x.fract() == 0.0)
                            .map(|x| x as u32)
                            .ok_or_else(|| layout(format!("frame {}, box {}: field `{name}` is not a non-negative integer", f + 1, k + 1)))
                    };
                    let category = match v.field(k, "category") {
                        Some(Value::Char(s)) => s.clone(),
                        _ => return Err(layout(format!("frame {}, box {}: no text field `category`", f + 1, k + 1))),
                    };
                    let b = UwBox {
                        category,
                        instance: num("instance")?,
                        top: num("top")?,
                        bottom: num("bottom")?,
                        left: num("left")?,
                        right: num("right")?,
                    };
                    if b.top == 0 || b.left == 0 || b.bottom < b.top || b.right < b.left {
                        return Err(layout(format!("frame {}, box {}: bounds {:?} are not a 1-based box", f + 1, k + 1, [b.top, b.bottom, b.left, b.right])));
                    }
                    Ok(b)
                })
                .collect(),
            _ => Err(layout(format!("frame {}: not a struct array", f + 1))),
        })
        .collect()
}

/// RGB and depth paths of frame `frame` (1-based) of a UW Scenes video folder
/// (`.../table_1/` holds `table_1_<f>.png`).
pub fn scene_frame_paths(video_dir: impl AsRef<Path>, frame: usize) -> (PathBuf, PathBuf) {
    let dir = video_dir.as_ref();
    let stem = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (
        dir.join(format!("{stem}_{frame}.png")),
        dir.join(format!("{stem}_{frame}_depth.png")),
    )
}

/// One UW RGB-D Object view's files and the crop's place in the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectView {
    pub rgb: PathBuf,
    pub depth: PathBuf,
    pub mask: PathBuf,
    /// 0-based (column, row) of the crop's top-left pixel in the 640x480 frame.
    pub origin: (u32, u32),
}

/// The view `<dir>/<name>` (e.g. `.../apple_1/apple_1_1_1`) of the cropped dataset, with
/// `<name>_loc.txt` read. `uncropped = true` for the full-frame layout (`<name>.png`).
pub fn object_view(
    dir: impl AsRef<Path>,
    name: &str,
    uncropped: bool,
) -> Result<ObjectView, UwError> {
    let dir = dir.as_ref();
    let loc_path = dir.join(format!("{name}_loc.txt"));
    let text = String::from_utf8_lossy(&read(&loc_path)?).into_owned();
    let layout = |reason: String| UwError::Layout {
        path: loc_path.clone(),
        reason,
    };
    let (c, r) = text
        .trim()
        .split_once(',')
        .ok_or_else(|| layout(format!("`{}` is not `col,row`", text.trim())))?;
    let parse = |s: &str| {
        s.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| *v >= 1)
            .ok_or_else(|| layout(format!("`{s}` is not a 1-based pixel index")))
    };
    let origin = (parse(c)? - 1, parse(r)? - 1);
    let (rgb, depth, mask) = if uncropped {
        (
            format!("{name}.png"),
            format!("{name}_depth.png"),
            format!("{name}_mask.png"),
        )
    } else {
        (
            format!("{name}_crop.png"),
            format!("{name}_depthcrop.png"),
            format!("{name}_maskcrop.png"),
        )
    };
    Ok(ObjectView {
        rgb: dir.join(rgb),
        depth: dir.join(depth),
        mask: dir.join(mask),
        origin,
    })
}
