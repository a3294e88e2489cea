//! Recordings without annotations: a TUM RGB-D folder (`rgb.txt`, `depth.txt` lists of
//! `timestamp path`) or a folder of `rgb/` and `depth/` PNGs with the same names. Each gives
//! its (colour, depth) image pairs in capture order; the camera comes from elsewhere (a
//! config, a flag).

use std::path::{Path, PathBuf};

use thiserror::Error;

/// Why a recording's lists or folders cannot be read as frames.
#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A list line that is not `timestamp file`.
    #[error("{path}: {reason}")]
    List { path: PathBuf, reason: String },
}

fn list_error(path: &Path, reason: String) -> RecordingError {
    RecordingError::List {
        path: path.to_owned(),
        reason,
    }
}

/// A TUM list (`timestamp path` lines, `#` comments) as (seconds, path beside the list).
fn tum_list(dir: &Path, name: &str) -> Result<Vec<(f64, PathBuf)>, RecordingError> {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).map_err(|source| RecordingError::Io {
        path: path.clone(),
        source,
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(t), Some(file)) = (parts.next(), parts.next()) else {
            return Err(list_error(
                &path,
                format!("line {}: expected `timestamp file`", i + 1),
            ));
        };
        let t: f64 = t
            .parse()
            .map_err(|_| list_error(&path, format!("line {}: `{t}` is not a timestamp", i + 1)))?;
        out.push((t, dir.join(file)));
    }
    Ok(out)
}

/// A TUM recording's (colour, depth) pairs in colour order.
pub fn tum_pairs(dir: &Path) -> Result<Vec<(PathBuf, PathBuf)>, RecordingError> {
    Ok(tum_association(dir)?
        .into_iter()
        .map(|(_, rgb, depth)| (rgb, depth))
        .collect())
}

/// The colour timestamps (seconds) of a TUM recording's pairs, in [`tum_pairs`]' order.
pub fn tum_times(dir: &Path) -> Result<Vec<f64>, RecordingError> {
    Ok(tum_association(dir)?.into_iter().map(|(t, ..)| t).collect())
}

/// TUM's association: each colour image with the unused depth image nearest in time, within
/// 20 ms, closest pairs first; in colour order, with the colour image's time.
fn tum_association(dir: &Path) -> Result<Vec<(f64, PathBuf, PathBuf)>, RecordingError> {
    let (rgb, depth) = (tum_list(dir, "rgb.txt")?, tum_list(dir, "depth.txt")?);
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for (i, (tr, _)) in rgb.iter().enumerate() {
        for (j, (td, _)) in depth.iter().enumerate() {
            let dt = (tr - td).abs();
            if dt <= 0.02 {
                cand.push((dt, i, j));
            }
        }
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let (mut used_r, mut used_d) = (vec![false; rgb.len()], vec![false; depth.len()]);
    let mut pairs = Vec::new();
    for (_, i, j) in cand {
        if !used_r[i] && !used_d[j] {
            (used_r[i], used_d[j]) = (true, true);
            pairs.push((i, j));
        }
    }
    pairs.sort();
    Ok(pairs
        .into_iter()
        .map(|(i, j)| (rgb[i].0, rgb[i].1.clone(), depth[j].1.clone()))
        .collect())
}

/// `rgb/` and `depth/` PNGs with the same file name, in name order (an image without its
/// partner is left out with a warning).
pub fn folder_pairs(dir: &Path) -> Result<Vec<(PathBuf, PathBuf)>, RecordingError> {
    let names = |sub: &str| -> Result<Vec<String>, RecordingError> {
        let path = dir.join(sub);
        let mut v: Vec<String> = std::fs::read_dir(&path)
            .map_err(|source| RecordingError::Io {
                path: path.clone(),
                source,
            })?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.to_ascii_lowercase().ends_with(".png"))
            .collect();
        v.sort();
        Ok(v)
    };
    let (rgb, depth) = (names("rgb")?, names("depth")?);
    let depth_set: std::collections::HashSet<&String> = depth.iter().collect();
    let mut pairs = Vec::new();
    for n in &rgb {
        if depth_set.contains(n) {
            pairs.push((dir.join("rgb").join(n), dir.join("depth").join(n)));
        } else {
            tracing::warn!("{}: no depth/{n}; left out", dir.display());
        }
    }
    Ok(pairs)
}
