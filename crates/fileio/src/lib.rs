//! Tandem's file boundary: how every crate reads the files it is given and
//! writes the files others must not see.
//!
//! - [`read`](mod@read): every input file (a config, a key, the users, a calibration,
//!   a robot model, a hole program, a tracker or pose file) is read through
//!   [`read_bytes`] or [`read_text`] with the [`Limit`] of its kind: at most
//!   `limit + 1` bytes are ever read, so a file that points at `/dev/zero`
//!   or a runaway log fails at once with [`ReadError`] naming the file and
//!   the limit, instead of growing the process.
//! - [`write`](mod@write): [`write_atomic`] replaces a file through a temporary file
//!   and a rename (readers see the old file or the new one, never a part),
//!   [`write_private`] does the same with a file only its owner can read
//!   or write (mode 0600 from its creation, not changed afterwards).
//! - [`private_dir`]: [`PrivateDir`], a fresh folder only its owner can
//!   enter (mode 0700), removed when dropped; [`PrivateDir::new`] first
//!   removes the folders of earlier runs with the same prefix whose process
//!   is gone (a run killed before it could clean up).
//!
//! The crate owns no file format: each format's crate chooses its limit and
//! parses the bytes.
//!
//! ```
//! let dir = tempfile::tempdir()?;
//! let key = dir.path().join("robot1.key");
//! fileio::write_private(&key, b"00112233445566778899aabbccddeeff\n")?;
//! let text = fileio::read_text(&key, fileio::Limit::new("key file", 4096))?;
//! assert!(text.starts_with("0011"));
//!
//! let err = fileio::read_bytes(std::path::Path::new("/dev/zero"), fileio::Limit::new("key file", 4096))
//!     .unwrap_err();
//! assert_eq!(err.to_string(), "/dev/zero: larger than 4096 bytes, the most a key file may have");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod private_dir;
pub mod read;
pub mod write;

pub use private_dir::PrivateDir;
pub use read::{Limit, ReadError, ReadProblem, read_bytes, read_text};
pub use write::{WriteError, write_atomic, write_private};
