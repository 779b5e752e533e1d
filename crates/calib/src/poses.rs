//! Robot pose files: a tracker target measured at many joint positions of
//! one robot, the input of kinematic identification ([`crate::robot`]).
//!
//! # Format
//!
//! CSV with the header `name,a1,a2,a3,a4,a5,a6,x,y,z` (exactly these columns
//! in this order; the first content line), then one pose per line: the
//! pose's name, the joint angles A1..A6 in degrees as the controller reports
//! them, and the target's measured position in the robot's base frame (mm;
//! the tracker's points taken through the base frame `calib base` found).
//! Lines starting with `#` or `//` and blank lines are ignored; LF or CRLF;
//! a UTF-8 byte-order mark is skipped. Numbers must be finite, names
//! non-empty and without commas. Files over
//! [`crate::tracker::MAX_FILE_BYTES`] and files without poses are refused.
//!
//! Every error is one line, `FILE:LINE: what` or `FILE: what`.
//! [`parse_poses`] is pure (bytes in); [`read_pose_file`] reads the file
//! first; [`format_poses`] writes the text [`parse_poses`] reads back.
//!
//! ```
//! use calib::poses::{format_poses, parse_poses};
//!
//! let text = "name,a1,a2,a3,a4,a5,a6,x,y,z\nP001,10,-80,95,5,40,-30,1850.2,310.5,1402.8\n";
//! let poses = parse_poses("robot1_poses.csv", text.as_bytes())?;
//! assert_eq!(poses[0].joints_deg[1], -80.0);
//! assert_eq!(parse_poses("again.csv", format_poses(&poses).as_bytes())?, poses);
//! let err = parse_poses("p.csv", b"name,a1,a2,a3,a4,a5,a6,x,y,z\nP1,1,2,3\n").unwrap_err();
//! assert_eq!(err.to_string(), "p.csv:2: expected 10 fields (name, a1..a6, x, y, z), found 4");
//! # Ok::<(), calib::poses::PoseFileError>(())
//! ```

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point3;

use crate::tracker::MAX_FILE_BYTES;

/// The header line of a pose file.
pub const HEADER: &str = "name,a1,a2,a3,a4,a5,a6,x,y,z";

const COLUMNS: [&str; 10] = ["name", "a1", "a2", "a3", "a4", "a5", "a6", "x", "y", "z"];

/// One measured pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseMeasurement {
    /// The pose's name.
    pub name: String,
    /// A1..A6 as the controller reports them (degrees).
    pub joints_deg: [f64; 6],
    /// The target's measured position in the robot's base frame (mm).
    pub target_in_base: Point3<f64>,
    /// The 1-based line it was read from (0 when not read from a file).
    pub line: usize,
}

/// Why a pose file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PoseFileError {
    /// The file could not be read, or has more than [`MAX_FILE_BYTES`].
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// The bytes given to [`parse_poses`] are more than [`MAX_FILE_BYTES`].
    #[error("{file}: file is {bytes} bytes, larger than the 64 MiB limit")]
    TooLarge {
        /// The file.
        file: String,
        /// Its size.
        bytes: u64,
    },
    /// No pose in the file.
    #[error("{file}: no poses found")]
    Empty {
        /// The file.
        file: String,
    },
    /// One line is wrong.
    #[error("{file}:{line}: {problem}")]
    Line {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// What is wrong.
        problem: String,
    },
}

/// Parses a pose file's bytes; `file` names it in errors.
///
/// # Errors
/// [`PoseFileError::TooLarge`], [`PoseFileError::Line`] (header, field
/// count, a bad or non-finite number, an empty name, not UTF-8) or
/// [`PoseFileError::Empty`].
pub fn parse_poses(file: &str, bytes: &[u8]) -> Result<Vec<PoseMeasurement>, PoseFileError> {
    let len = u64::try_from(bytes.len()).unwrap_or(u64::MAX);
    if len > MAX_FILE_BYTES {
        return Err(PoseFileError::TooLarge {
            file: file.into(),
            bytes: len,
        });
    }
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let bad = |line: usize, problem: String| PoseFileError::Line {
        file: file.into(),
        line,
        problem,
    };
    let mut poses = Vec::new();
    let mut header_seen = false;
    for (index, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = index.saturating_add(1);
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text =
            std::str::from_utf8(raw).map_err(|_| bad(line, "line is not valid UTF-8".into()))?;
        let content = text.trim();
        if content.is_empty() || content.starts_with('#') || content.starts_with("//") {
            continue;
        }
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        if !header_seen {
            header_seen = true;
            let names: Vec<String> = fields.iter().map(|f| f.to_ascii_lowercase()).collect();
            if names != COLUMNS {
                return Err(bad(
                    line,
                    format!("expected the header {HEADER:?}, found {content:?}"),
                ));
            }
            continue;
        }
        if fields.len() != COLUMNS.len() {
            return Err(bad(
                line,
                format!(
                    "expected 10 fields (name, a1..a6, x, y, z), found {}",
                    fields.len()
                ),
            ));
        }
        if fields[0].is_empty() {
            return Err(bad(line, "pose name is empty".into()));
        }
        let mut values = [0.0; 9];
        for (k, (v, t)) in values.iter_mut().zip(&fields[1..]).enumerate() {
            let column = COLUMNS[k + 1];
            *v = match t.parse::<f64>() {
                Ok(x) if x.is_finite() => x,
                Ok(_) => return Err(bad(line, format!("{column} is not finite: {t:?}"))),
                Err(_) => return Err(bad(line, format!("{column} is not a number: {t:?}"))),
            };
        }
        let mut joints_deg = [0.0; 6];
        joints_deg.copy_from_slice(&values[..6]);
        poses.push(PoseMeasurement {
            name: fields[0].to_owned(),
            joints_deg,
            target_in_base: Point3::new(values[6], values[7], values[8]),
            line,
        });
    }
    if poses.is_empty() {
        return Err(PoseFileError::Empty { file: file.into() });
    }
    Ok(poses)
}

/// Reads and parses a pose file, at most [`MAX_FILE_BYTES`] of it
/// ([`fileio::read_bytes`]).
///
/// # Errors
/// [`PoseFileError::Read`], otherwise as [`parse_poses`].
pub fn read_pose_file(path: &Path) -> Result<Vec<PoseMeasurement>, PoseFileError> {
    let limit = fileio::Limit::new("pose file", MAX_FILE_BYTES);
    let bytes = fileio::read_bytes(path, limit)?;
    parse_poses(&path.display().to_string(), &bytes)
}

/// The text of a pose file: `comment` as `#` lines (if any), the header,
/// one line per pose. Numbers are written in full (Rust's shortest
/// round-trip form), so [`parse_poses`] reads back the same values; the
/// line numbers are those of the new text.
pub fn format_poses_with(comment: &str, poses: &[PoseMeasurement]) -> String {
    let mut s = String::new();
    for c in comment.lines() {
        let _ = writeln!(s, "# {c}");
    }
    let _ = writeln!(s, "{HEADER}");
    for p in poses {
        let q = p.joints_deg;
        let t = p.target_in_base;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{}",
            p.name, q[0], q[1], q[2], q[3], q[4], q[5], t.x, t.y, t.z
        );
    }
    s
}

/// [`format_poses_with`] without a comment.
pub fn format_poses(poses: &[PoseMeasurement]) -> String {
    format_poses_with("", poses)
}
