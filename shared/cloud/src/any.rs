//! Opening a cloud file of any supported format, recognised by its first bytes.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::cloud::PointCloud;
use crate::pcd::{self, PcdFormatError};
use crate::ply::{self, PlyFormatError};

/// A decoded cloud file and what its header said.
#[derive(Debug, Clone)]
pub struct CloudFile {
    pub cloud: PointCloud,
    /// Polygons (PLY faces); empty for PCD.
    pub faces: Vec<Vec<u32>>,
    /// `PCD` or `PLY`.
    pub format: &'static str,
    /// `ascii`, `binary`, `binary_compressed`, `binary_little_endian`, ...
    pub encoding: String,
    /// Field (PCD) or vertex property (PLY) names as declared, with COUNT where above 1.
    pub fields: Vec<String>,
    /// Header version (PCD) or `1.0` (PLY).
    pub version: String,
}

/// Why a cloud file could not be opened.
#[derive(Debug, Error)]
pub enum CloudFileError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Neither a PCD nor a PLY header.
    #[error("{path}: not a PCD or PLY file")]
    UnknownFormat { path: PathBuf },
    /// A PCD file with bad contents.
    #[error("{path}: PCD: {source}")]
    Pcd {
        path: PathBuf,
        source: PcdFormatError,
    },
    /// A PLY file with bad contents.
    #[error("{path}: PLY: {source}")]
    Ply {
        path: PathBuf,
        source: PlyFormatError,
    },
}

fn looks_like_pcd(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(512)];
    let text = String::from_utf8_lossy(head);
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .is_some_and(|l| l.starts_with("VERSION") || l.starts_with("FIELDS"))
}

/// Reads a PCD or PLY file.
pub fn read_cloud(path: impl AsRef<Path>) -> Result<CloudFile, CloudFileError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| CloudFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    if bytes.starts_with(b"ply") {
        let (mesh, header) = ply::parse_ply(&bytes).map_err(|source| CloudFileError::Ply {
            path: path.to_owned(),
            source,
        })?;
        let fields = header
            .elements
            .iter()
            .find(|e| e.name == "vertex")
            .map(|e| e.properties.iter().map(|p| p.name.clone()).collect())
            .unwrap_or_default();
        return Ok(CloudFile {
            cloud: mesh.vertices,
            faces: mesh.faces,
            format: "PLY",
            encoding: header.encoding.to_string(),
            fields,
            version: "1.0".into(),
        });
    }
    if looks_like_pcd(&bytes) {
        let (cloud, header) = pcd::parse_pcd(&bytes).map_err(|source| CloudFileError::Pcd {
            path: path.to_owned(),
            source,
        })?;
        let fields = header
            .fields
            .iter()
            .map(|f| match f.count {
                1 => f.name.clone(),
                c => format!("{}[{c}]", f.name),
            })
            .collect();
        return Ok(CloudFile {
            cloud,
            faces: Vec::new(),
            format: "PCD",
            encoding: header.encoding.to_string(),
            fields,
            version: header.version,
        });
    }
    Err(CloudFileError::UnknownFormat {
        path: path.to_owned(),
    })
}
