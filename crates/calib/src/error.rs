//! The calibration workflows' error type.

use crate::tracker::TrackerError;

/// Why a calibration workflow could not produce a result.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibError {
    /// A tracker file could not be read.
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    /// A robot pose file could not be read.
    #[error(transparent)]
    Poses(#[from] crate::poses::PoseFileError),
    /// The geometry of a file's points does not allow the computation.
    #[error("{file}: {source}")]
    Geometry {
        /// The file (or files) whose points were used.
        file: String,
        /// What went wrong.
        #[source]
        source: geom::GeomError,
    },
    /// Point names that appear in one file of a pair only.
    #[error("{}", unmatched_message(.first, .only_in_first, .second, .only_in_second))]
    Unmatched {
        /// First file.
        first: String,
        /// Names found in the first file only.
        only_in_first: Vec<String>,
        /// Second file.
        second: String,
        /// Names found in the second file only.
        only_in_second: Vec<String>,
    },
    /// A point is measured a different number of times in the two files.
    #[error(
        "{first} and {second}: point \"{name}\" is measured {count_first} times in the first and {count_second} in the second"
    )]
    RepeatMismatch {
        /// First file.
        first: String,
        /// Second file.
        second: String,
        /// The point.
        name: String,
        /// Occurrences in the first file.
        count_first: usize,
        /// Occurrences in the second file.
        count_second: usize,
    },
    /// A workflow input is unusable for a reason other than its layout.
    #[error("{file}: {problem}")]
    Input {
        /// The file.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// A calibration file is unreadable or inconsistent.
    #[error("{file}: {problem}")]
    CalibrationFile {
        /// The file.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// Writing an output failed.
    #[error("{file}: cannot write: {source}")]
    Write {
        /// The file.
        file: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

fn unmatched_message(first: &str, a: &[String], second: &str, b: &[String]) -> String {
    let mut parts = Vec::new();
    if !a.is_empty() {
        parts.push(format!("only in {first}: {}", a.join(", ")));
    }
    if !b.is_empty() {
        parts.push(format!("only in {second}: {}", b.join(", ")));
    }
    format!("points do not match by name; {}", parts.join("; "))
}

impl CalibError {
    pub(crate) fn geometry(file: impl Into<String>, source: geom::GeomError) -> Self {
        CalibError::Geometry {
            file: file.into(),
            source,
        }
    }
}
