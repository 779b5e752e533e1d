//! The config's one error type, [`ConfigError`]: every failure names the
//! config file, the line and the key it is about, and, for a file the config
//! refers to, that file too.

use std::path::{Path, PathBuf};

/// Why a cell config could not be used.
///
/// Displays as `FILE:LINE: key KEY: what` for the config's own syntax,
/// structure and values, and as `FILE:LINE: key KEY: FILE2: what` when a file
/// named by key `KEY` (a key file, the users file, the calibration) failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The config file itself could not be read, is larger than
    /// [`MAX_FILE_BYTES`](crate::MAX_FILE_BYTES) or is not UTF-8.
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// The config's syntax, structure or a value is wrong.
    #[error("{}:{line}: key {key}: {what}", path.display())]
    Invalid {
        /// The config file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The key's dotted path, e.g. `server.heartbeat_ms` or
        /// `robot[1].key_file` (arrays of tables counted from 0).
        key: String,
        /// What is wrong.
        what: String,
    },
    /// A file the config names could not be read or is not valid.
    #[error("{}:{line}: key {key}: {}: {what}", path.display(), file.display())]
    Referenced {
        /// The config file.
        path: PathBuf,
        /// 1-based line of the key naming the file.
        line: usize,
        /// The key naming the file.
        key: String,
        /// The file named, resolved against the config's folder.
        file: PathBuf,
        /// What is wrong with it.
        what: String,
    },
}

impl ConfigError {
    /// The config file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            ConfigError::Read(e) => &e.path,
            ConfigError::Invalid { path, .. } | ConfigError::Referenced { path, .. } => path,
        }
    }

    /// The 1-based line in the config file, when the error has one.
    pub fn line(&self) -> Option<usize> {
        match self {
            ConfigError::Read(_) => None,
            ConfigError::Invalid { line, .. } | ConfigError::Referenced { line, .. } => Some(*line),
        }
    }

    /// The key the error is about, when it has one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Read(_) => None,
            ConfigError::Invalid { key, .. } | ConfigError::Referenced { key, .. } => Some(key),
        }
    }
}
