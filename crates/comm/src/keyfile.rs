//! Robot key files: a binary robot's pre-shared key, read from its file
//! within [`MAX_KEY_FILE_BYTES`] and parsed by
//! [`Psk::parse_key_file`](proto::auth::Psk::parse_key_file) (hex digits,
//! blanks and `#` comments).
//!
//! One reader for the cell's side (`cellconfig`, `tandem ping --keys`) and
//! the robot's (`tandem robot-sim --key`): a path pointing at a device that
//! never ends, or at a huge file, fails at once instead of growing the
//! process.

use std::path::{Path, PathBuf};

use proto::auth::{AuthError, Psk};

/// The most bytes a key file may have: a key is at least 16 bytes (32 hex
/// digits), a few lines of hex and comments; 4 KiB leaves room for a long
/// comment and nothing else.
pub const MAX_KEY_FILE_BYTES: u64 = 4096;

/// Why a key file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyFileError {
    /// It could not be read, or is larger than [`MAX_KEY_FILE_BYTES`].
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// It holds no valid key.
    #[error("{}: {source}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: AuthError,
    },
}

impl KeyFileError {
    /// What is wrong, without the file's name (for messages that name it).
    pub fn problem(&self) -> String {
        match self {
            KeyFileError::Read(e) => e.problem.to_string(),
            KeyFileError::Invalid { source, .. } => source.to_string(),
        }
    }
}

/// The key in the key file at `path`.
///
/// # Errors
/// [`KeyFileError::Read`] if it cannot be read or is too large,
/// [`KeyFileError::Invalid`] if it holds no valid key.
pub fn read_key_file(path: &Path) -> Result<Psk, KeyFileError> {
    let text = fileio::read_text(path, fileio::Limit::new("key file", MAX_KEY_FILE_BYTES))?;
    Psk::parse_key_file(&text).map_err(|source| KeyFileError::Invalid {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_file_is_read_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("robot1.key");
        std::fs::write(&p, "# robot 1\n00112233445566778899aabbccddeeff\n").unwrap();
        assert_eq!(read_key_file(&p).unwrap().len(), 16);
        std::fs::write(&p, "0011zz\n").unwrap();
        let e = read_key_file(&p).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "{}: key file line 1, column 5: not a hex digit",
                p.display()
            )
        );
        assert_eq!(e.problem(), "key file line 1, column 5: not a hex digit");
    }

    #[cfg(unix)]
    #[test]
    fn an_endless_key_file_is_refused_at_the_limit() {
        let e = read_key_file(Path::new("/dev/zero")).unwrap_err();
        assert_eq!(
            e.problem(),
            format!("larger than {MAX_KEY_FILE_BYTES} bytes, the most a key file may have")
        );
    }
}
