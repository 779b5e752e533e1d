//! Size-limited reading of input files.
//!
//! [`read_bytes`] opens the file, refuses it at once when its metadata says
//! it is larger than the limit, and otherwise reads at most `limit + 1`
//! bytes ([`std::io::Read::take`]): a device or a pipe that never ends
//! (`/dev/zero`) is refused after `limit + 1` bytes, whatever its metadata
//! says. [`read_text`] also requires UTF-8 and names the first line that
//! is not.

use std::io::Read;
use std::path::{Path, PathBuf};

/// The most bytes a kind of file may have, and its name for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limit {
    /// What the file is, for messages: `key file`, `cell config`.
    pub kind: &'static str,
    /// The most bytes it may have.
    pub bytes: u64,
}

impl Limit {
    /// A limit of `bytes` for files of `kind`.
    pub const fn new(kind: &'static str, bytes: u64) -> Limit {
        Limit { kind, bytes }
    }
}

/// What went wrong reading a file, without the file's name (for messages
/// that name it already).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadProblem {
    /// The file could not be opened or read.
    #[error("cannot read: {0}")]
    Io(#[source] std::io::Error),
    /// The file has more bytes than its kind may have.
    #[error("larger than {} bytes, the most a {} may have", limit.bytes, limit.kind)]
    TooLarge {
        /// The limit it broke.
        limit: Limit,
    },
    /// The file is not UTF-8 text.
    #[error("line {line}: not UTF-8 text (byte {byte})")]
    NotUtf8 {
        /// 1-based line of the first byte that is not UTF-8.
        line: usize,
        /// Its 0-based offset in the file.
        byte: usize,
    },
}

/// A file that could not be read: `FILE: problem`. Its
/// [`source`](std::error::Error::source) is the I/O error, if there is one.
#[derive(Debug)]
pub struct ReadError {
    /// The file, as given.
    pub path: PathBuf,
    /// What went wrong.
    pub problem: ReadProblem,
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.problem)
    }
}

impl std::error::Error for ReadError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.problem {
            ReadProblem::Io(e) => Some(e),
            _ => None,
        }
    }
}

/// The bytes of the file at `path`, at most `limit.bytes` of them.
///
/// # Errors
/// [`ReadProblem::Io`] if it cannot be opened or read,
/// [`ReadProblem::TooLarge`] if it has more than `limit.bytes` bytes.
pub fn read_bytes(path: &Path, limit: Limit) -> Result<Vec<u8>, ReadError> {
    let err = |problem| ReadError {
        path: path.to_owned(),
        problem,
    };
    let file = std::fs::File::open(path).map_err(|e| err(ReadProblem::Io(e)))?;
    let len = file.metadata().map_err(|e| err(ReadProblem::Io(e)))?.len();
    if len > limit.bytes {
        return Err(err(ReadProblem::TooLarge { limit }));
    }
    // A regular file's length is a good first guess; a device says 0.
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(limit.bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| err(ReadProblem::Io(e)))?;
    if bytes.len() as u64 > limit.bytes {
        return Err(err(ReadProblem::TooLarge { limit }));
    }
    Ok(bytes)
}

/// The text of the file at `path`, at most `limit.bytes` bytes of UTF-8.
///
/// # Errors
/// As [`read_bytes`], and [`ReadProblem::NotUtf8`] naming the line and
/// the offset of the first byte that is not UTF-8.
pub fn read_text(path: &Path, limit: Limit) -> Result<String, ReadError> {
    let bytes = read_bytes(path, limit)?;
    String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..valid]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        ReadError {
            path: path.to_owned(),
            problem: ReadProblem::NotUtf8 { line, byte: valid },
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: Limit = Limit::new("test file", 8);

    #[test]
    fn a_file_at_the_limit_is_read_whole() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, b"12345678").unwrap();
        assert_eq!(read_bytes(&p, SMALL).unwrap(), b"12345678");
    }

    #[test]
    fn one_byte_over_the_limit_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, b"123456789").unwrap();
        let e = read_bytes(&p, SMALL).unwrap_err();
        assert!(matches!(e.problem, ReadProblem::TooLarge { limit } if limit == SMALL));
        assert_eq!(
            e.to_string(),
            format!(
                "{}: larger than 8 bytes, the most a test file may have",
                p.display()
            )
        );
    }

    #[cfg(unix)]
    #[test]
    fn an_endless_device_is_refused_after_the_limit() {
        let started = std::time::Instant::now();
        let e = read_bytes(Path::new("/dev/zero"), Limit::new("key file", 4096)).unwrap_err();
        assert!(matches!(e.problem, ReadProblem::TooLarge { .. }), "{e}");
        assert!(started.elapsed() < std::time::Duration::from_secs(5));
    }

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        let e = read_bytes(Path::new("/no/such/file"), SMALL).unwrap_err();
        assert!(matches!(e.problem, ReadProblem::Io(_)));
        assert!(
            e.to_string().starts_with("/no/such/file: cannot read: "),
            "{e}"
        );
    }

    #[test]
    fn text_that_is_not_utf8_names_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, b"ok\nok\n\xffno\n").unwrap();
        let e = read_text(&p, Limit::new("test file", 100)).unwrap_err();
        assert!(
            matches!(e.problem, ReadProblem::NotUtf8 { line: 3, byte: 6 }),
            "{e}"
        );
        std::fs::write(&p, "ok\n").unwrap();
        assert_eq!(read_text(&p, Limit::new("test file", 100)).unwrap(), "ok\n");
    }
}
