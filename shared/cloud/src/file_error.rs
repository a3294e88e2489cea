//! The error of reading or writing one file, shared by the formats: it names the file and
//! wraps the format's own error enum.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// A file read or write that failed, naming the file. `E` is the format's error
/// ([`crate::pcd::PcdFormatError`], [`crate::ply::PlyFormatError`]).
#[derive(Debug, Error)]
pub enum FileError<E: std::error::Error + 'static> {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file's contents are not valid for the format.
    #[error("{path}: {source}")]
    Format { path: PathBuf, source: E },
    /// The data cannot be written as given (channel lengths disagree, indices out of range).
    #[error("{path}: cannot write: {reason}")]
    Inconsistent { path: PathBuf, reason: String },
}

/// Reads `path` whole and parses it.
pub(crate) fn read_with<T, E: std::error::Error>(
    path: &Path,
    parse: impl FnOnce(&[u8]) -> Result<T, E>,
) -> Result<T, FileError<E>> {
    let bytes = std::fs::read(path).map_err(|source| FileError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse(&bytes).map_err(|source| FileError::Format {
        path: path.to_owned(),
        source,
    })
}

/// Writes encoded bytes to `path`, or reports why they could not be encoded.
pub(crate) fn write_with<E: std::error::Error>(
    path: &Path,
    encoded: Result<Vec<u8>, String>,
) -> Result<(), FileError<E>> {
    let bytes = encoded.map_err(|reason| FileError::Inconsistent {
        path: path.to_owned(),
        reason,
    })?;
    std::fs::write(path, bytes).map_err(|source| FileError::Io {
        path: path.to_owned(),
        source,
    })
}
