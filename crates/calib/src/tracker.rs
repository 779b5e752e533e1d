//! Reading laser-tracker point files: `name,x,y,z` per line, millimetres.
//!
//! This module owns turning the bytes of a tracker export (SpatialAnalyzer,
//! PolyWorks, a hand-written CSV) into [`TrackerPoint`]s, and saying exactly
//! which line is wrong and why when it cannot. [`parse_tracker`] is pure: it
//! takes bytes and does no I/O; [`read_tracker_file`] is the thin wrapper that
//! reads a file from disk first.
//!
//! It does **not** convert units (coordinates are taken as millimetres, as
//! written), transform frames, fit anything, match measured points to nominal
//! ones or write files; those belong to the calibration workflows and to
//! `geom`. It does not reject repeated names either, because repeated
//! measurements of one target are legal in some workflows: call
//! [`require_unique`] where they are not.
//!
//! # Format
//!
//! * One point per line: `name, x, y, z`. The delimiter is chosen per line: `;`
//!   if the line has one, else `,` if it has one, else a tab if it has one, else
//!   runs of whitespace. Fields are trimmed; there must be exactly four.
//! * The first content line is a header, and skipped, when none of its fields
//!   parses as a number (`name,x,y,z`, `Point X Y Z`, any field count). A header
//!   anywhere else is an error.
//! * `#` and `//` start a comment at the start of a line (after optional
//!   blanks) or where they follow whitespace, `,` or `;`. So `P1,1,2,3 # note`
//!   and `P1 1 2 3 // note` drop the comment, but `Hole#12,1,2,3` keeps the name
//!   `Hole#12`. A `,` or `;` just before a trailing comment goes with it, so
//!   `P1,1,2,3,# note` has four fields. Comments are removed before the
//!   delimiter is chosen, so a comment may contain any delimiter. Blank lines
//!   are ignored.
//! * A UTF-8 byte-order mark at the start is skipped; LF and CRLF line endings
//!   are both accepted. Every line must be valid UTF-8.
//! * Numbers use Rust's `f64` syntax (`12.5`, `+1e3`, `-.5`) and must be finite.
//! * SpatialAnalyzer names such as `Collection::Group::Target` are kept whole in
//!   [`TrackerPoint::name`]; [`TrackerPoint::target`] is the part after the last
//!   `::`.
//! * Files over [`MAX_FILE_BYTES`] and files with no points are errors.
//!
//! Every error displays as one line, `FILE:LINE: what is wrong` or
//! `FILE: what is wrong`.
//!
//! ```
//! use calib::tracker::{parse_tracker, require_unique};
//!
//! let text = "\u{feff}name,x,y,z\r\n\
//!             // base 1, nest points\r\n\
//!             Base1::Nest::P1, 1200.5, -30.25, 4.0\r\n\
//!             P2;+1e3;0;-2.5 // re-shot after warm-up\r\n";
//! let points = parse_tracker("base1.csv", text.as_bytes())?;
//! assert_eq!(points.len(), 2);
//! assert_eq!(points[0].name, "Base1::Nest::P1");
//! assert_eq!(points[0].target, "P1");
//! assert_eq!(points[0].line, 3);
//! assert_eq!(points[1].position.x, 1000.0);
//! require_unique("base1.csv", &points)?;
//!
//! let err = parse_tracker("base1.csv", b"P1,1,12.3.4,3\n").unwrap_err();
//! assert_eq!(err.to_string(), r#"base1.csv:1: y is not a number: "12.3.4""#);
//! assert_eq!(err.line(), Some(1));
//! # Ok::<(), calib::tracker::TrackerError>(())
//! ```

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use nalgebra::Point3;

/// Largest file accepted, in bytes (64 MiB). Larger inputs are refused with
/// [`TrackerError::TooLarge`] before any parsing.
pub const MAX_FILE_BYTES: u64 = 64 * 1024 * 1024;

/// The read limit of a tracker file.
const LIMIT: fileio::Limit = fileio::Limit::new("tracker file", MAX_FILE_BYTES);

/// One measured point from a tracker file.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerPoint {
    /// The point's full name as written, trimmed (for SpatialAnalyzer this is
    /// `Collection::Group::Target`). Never empty.
    pub name: String,
    /// The part of [`name`](Self::name) after its last `::`; the whole name if
    /// it has no `::` or nothing follows the last one.
    pub target: String,
    /// The measured position, in millimetres, in the tracker's frame. All
    /// coordinates are finite.
    pub position: Point3<f64>,
    /// The 1-based line of the file the point was read from.
    pub line: usize,
}

/// Why a tracker file could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackerError {
    /// The file could not be opened or read, or has more than
    /// [`MAX_FILE_BYTES`] (checked while reading: at most that many bytes
    /// and one more are read).
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// The bytes given to [`parse_tracker`] are more than [`MAX_FILE_BYTES`].
    #[error("{file}: file is {bytes} bytes, larger than the 64 MiB limit")]
    TooLarge {
        /// The file, as named in messages.
        file: String,
        /// Its size in bytes (for a file that grew while being read, at least
        /// this many).
        bytes: u64,
    },
    /// The file holds no points: only blank lines, comments and a header.
    #[error("{file}: no points found")]
    Empty {
        /// The file, as named in messages.
        file: String,
    },
    /// One line could not be read as a point.
    #[error("{file}:{line}: {problem}")]
    Line {
        /// The file, as named in messages.
        file: String,
        /// The 1-based line number.
        line: usize,
        /// What is wrong with the line.
        problem: LineProblem,
    },
    /// Two points share a name (only reported by [`require_unique`]).
    #[error("{file}:{line}: duplicate point name {name:?} (first on line {first_line})")]
    Duplicate {
        /// The file, as named in messages.
        file: String,
        /// The repeated name.
        name: String,
        /// The 1-based line where the name first appears.
        first_line: usize,
        /// The 1-based line of the repeat.
        line: usize,
    },
}

impl TrackerError {
    /// The 1-based line the error is about, if it is about one line.
    #[must_use]
    pub fn line(&self) -> Option<usize> {
        match self {
            Self::Line { line, .. } | Self::Duplicate { line, .. } => Some(*line),
            Self::Read(_) | Self::TooLarge { .. } | Self::Empty { .. } => None,
        }
    }
}

/// What is wrong with one line of a tracker file.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum LineProblem {
    /// The line is not valid UTF-8.
    NotUtf8,
    /// The line does not split into exactly four fields.
    FieldCount {
        /// How many fields it has.
        found: usize,
    },
    /// The name field is empty.
    EmptyName,
    /// A coordinate field is not a number.
    BadNumber {
        /// The coordinate: `"x"`, `"y"` or `"z"`.
        column: &'static str,
        /// The field as written (trimmed).
        text: String,
    },
    /// A coordinate is NaN or infinite (including values too large for `f64`).
    NotFinite {
        /// The coordinate: `"x"`, `"y"` or `"z"`.
        column: &'static str,
        /// The field as written (trimmed).
        text: String,
    },
    /// A coordinate is beyond [`MAX_COORDINATE_MM`].
    OutOfRange {
        /// The coordinate: `"x"`, `"y"` or `"z"`.
        column: &'static str,
        /// The field as written (trimmed).
        text: String,
    },
}

/// The largest coordinate a tracker point may have (mm): a kilometre, beyond
/// any tracker's range.
pub const MAX_COORDINATE_MM: f64 = 1_000_000.0;

impl fmt::Display for LineProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Texts are printed with `{:?}` so that control characters are escaped
        // and the message stays on one line.
        match self {
            Self::NotUtf8 => f.write_str("line is not valid UTF-8"),
            Self::FieldCount { found } => {
                write!(f, "expected 4 fields (name, x, y, z), found {found}")
            }
            Self::EmptyName => f.write_str("point name is empty"),
            Self::BadNumber { column, text } => write!(f, "{column} is not a number: {text:?}"),
            Self::NotFinite { column, text } => write!(f, "{column} is not finite: {text:?}"),
            Self::OutOfRange { column, text } => write!(
                f,
                "{column} = {text:?} mm is beyond +-{MAX_COORDINATE_MM} mm (no tracker reaches \
                 that far)"
            ),
        }
    }
}

/// Parses the bytes of a tracker point file.
///
/// `file` is only used to name the file in error messages. Returns the points
/// in file order; repeated names are allowed (see [`require_unique`]). Fails on
/// the first bad line, on input over [`MAX_FILE_BYTES`], and on input with no
/// points. The format is described in the [module documentation](self).
///
/// # Errors
///
/// [`TrackerError::TooLarge`], [`TrackerError::Line`] or
/// [`TrackerError::Empty`].
pub fn parse_tracker(file: &str, bytes: &[u8]) -> Result<Vec<TrackerPoint>, TrackerError> {
    let len = u64::try_from(bytes.len()).unwrap_or(u64::MAX);
    if len > MAX_FILE_BYTES {
        return Err(TrackerError::TooLarge {
            file: file.to_owned(),
            bytes: len,
        });
    }
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let line_error = |line: usize, problem: LineProblem| TrackerError::Line {
        file: file.to_owned(),
        line,
        problem,
    };

    let mut points = Vec::new();
    let mut seen_content = false;
    for (index, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = index.saturating_add(1);
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text = std::str::from_utf8(raw).map_err(|_| line_error(line, LineProblem::NotUtf8))?;
        let content = strip_comment(text);
        if content.trim_start().is_empty() {
            continue;
        }
        let fields = split_fields(content);
        let first_content = !seen_content;
        seen_content = true;
        if first_content && fields.iter().all(|f| f.parse::<f64>().is_err()) {
            continue; // header
        }
        let point = parse_fields(&fields, line).map_err(|problem| line_error(line, problem))?;
        points.push(point);
    }
    if points.is_empty() {
        return Err(TrackerError::Empty {
            file: file.to_owned(),
        });
    }
    Ok(points)
}

/// Reads and parses a tracker point file from disk.
///
/// The file is read through [`fileio::read_bytes`]: its size is checked
/// against [`MAX_FILE_BYTES`] before it is read, and at most one byte more
/// than the limit is ever read. Messages name the file by `path` as
/// displayed.
///
/// # Errors
///
/// [`TrackerError::Read`] if the file cannot be opened or read or is too
/// large, otherwise as [`parse_tracker`].
pub fn read_tracker_file(path: &Path) -> Result<Vec<TrackerPoint>, TrackerError> {
    let bytes = fileio::read_bytes(path, LIMIT)?;
    parse_tracker(&path.display().to_string(), &bytes)
}

/// Checks that no two points share a [`name`](TrackerPoint::name).
///
/// `file` is only used to name the file in the error message. Names are
/// compared exactly (case-sensitive, full SpatialAnalyzer path).
///
/// # Errors
///
/// [`TrackerError::Duplicate`] for the first point, in slice order, whose name
/// was already seen, naming both its line and the line of the first.
pub fn require_unique(file: &str, points: &[TrackerPoint]) -> Result<(), TrackerError> {
    let mut first_lines: HashMap<&str, usize> = HashMap::with_capacity(points.len());
    for point in points {
        if let Some(&first_line) = first_lines.get(point.name.as_str()) {
            return Err(TrackerError::Duplicate {
                file: file.to_owned(),
                name: point.name.clone(),
                first_line,
                line: point.line,
            });
        }
        first_lines.insert(&point.name, point.line);
    }
    Ok(())
}

/// Removes a comment (`#` or `//` at the start of the line or after
/// whitespace, `,` or `;`) together with the blanks and the one `,` or `;` that
/// introduce it, and trailing blanks.
fn strip_comment(text: &str) -> &str {
    let mut prev: Option<char> = None;
    for (i, c) in text.char_indices() {
        let marker = c == '#' || (c == '/' && text.get(i..).is_some_and(|s| s.starts_with("//")));
        if marker && prev.is_none_or(|p| p.is_whitespace() || p == ',' || p == ';') {
            let before = text.get(..i).unwrap_or(text).trim_end();
            return before.strip_suffix([',', ';']).unwrap_or(before).trim_end();
        }
        prev = Some(c);
    }
    text.trim_end()
}

/// Splits a comment-free, non-blank line into trimmed fields.
fn split_fields(content: &str) -> Vec<&str> {
    let delimiter = [';', ',', '\t'].into_iter().find(|&d| content.contains(d));
    match delimiter {
        Some(d) => content.split(d).map(str::trim).collect(),
        None => content.split_whitespace().collect(),
    }
}

/// Turns the fields of one data line into a point.
fn parse_fields(fields: &[&str], line: usize) -> Result<TrackerPoint, LineProblem> {
    let &[name, x, y, z] = fields else {
        return Err(LineProblem::FieldCount {
            found: fields.len(),
        });
    };
    if name.is_empty() {
        return Err(LineProblem::EmptyName);
    }
    let target = match name.rsplit_once("::") {
        Some((_, target)) if !target.is_empty() => target,
        _ => name,
    };
    Ok(TrackerPoint {
        name: name.to_owned(),
        target: target.to_owned(),
        position: Point3::new(
            parse_coordinate("x", x)?,
            parse_coordinate("y", y)?,
            parse_coordinate("z", z)?,
        ),
        line,
    })
}

/// Parses one coordinate field, which must be a finite number.
fn parse_coordinate(column: &'static str, text: &str) -> Result<f64, LineProblem> {
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() && value.abs() > MAX_COORDINATE_MM => {
            Err(LineProblem::OutOfRange {
                column,
                text: text.to_owned(),
            })
        }
        Ok(value) if value.is_finite() => Ok(value),
        Ok(_) => Err(LineProblem::NotFinite {
            column,
            text: text.to_owned(),
        }),
        Err(_) => Err(LineProblem::BadNumber {
            column,
            text: text.to_owned(),
        }),
    }
}
