//! The users file: who may log in to the HMI and the OPC UA server, with what
//! role. Passwords are stored only as Argon2id hashes (PHC strings).
//!
//! ```toml
//! [[user]]
//! name = "ana"
//! role = "operator"   # or "viewer"
//! password = "$argon2id$v=19$m=19456,t=2,p=1$..."
//! ```
//!
//! `tandem user add` writes entries; the file is read at start-up and errors
//! name the file, the line and the key.

use std::path::{Path, PathBuf};

use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::{Algorithm, Argon2, Params, Version};
use serde::{Deserialize, Serialize};

/// A user's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Reads everything, commands nothing.
    Viewer,
    /// May Start, Hold, Resume and Abort the cell.
    Operator,
}

impl Role {
    /// "viewer" or "operator".
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
        }
    }

    /// Parses "viewer" or "operator".
    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "viewer" => Some(Role::Viewer),
            "operator" => Some(Role::Operator),
            _ => None,
        }
    }
}

/// Errors of the users file.
#[derive(Debug, thiserror::Error)]
pub enum UsersError {
    /// The file could not be read (missing, unreadable, larger than
    /// [`MAX_FILE_BYTES`], not UTF-8).
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// The file could not be written.
    #[error(transparent)]
    Write(#[from] fileio::WriteError),
    /// The file is not a valid users file.
    #[error("{path}:{line}: {what}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when not known).
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A user name or password that cannot be used.
    #[error("{0}")]
    Bad(String),
}

/// The most bytes a users file may have: a user takes about 150 bytes
/// (name, role, Argon2id hash), so this is thousands of users.
pub const MAX_FILE_BYTES: u64 = 1024 * 1024;

/// One user.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct User {
    /// Login name.
    pub name: String,
    /// Role.
    pub role: Role,
    /// Argon2id PHC hash of the password.
    pub password: String,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    user: Vec<User>,
}

/// The users.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Users {
    users: Vec<User>,
}

/// The hash checked for an unknown user, so that a wrong name costs as much
/// time as a wrong password.
const DUMMY_HASH: &str = "$argon2id$v=19$m=19456,t=2,p=1$dGFuZGVtLWR1bW15LXNhbHQ$Qk2DLm3m0Ud0gn8D2Pyc0gYv7kDdkOkdYOIo7hXxNNQ";

fn argon2() -> Argon2<'static> {
    Argon2::new(Algorithm::Argon2id, Version::V0x13, Params::default())
}

/// Hashes a password with Argon2id (default parameters, fresh salt).
pub fn hash_password(password: &str) -> Result<String, UsersError> {
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).map_err(|e| UsersError::Bad(format!("no random salt: {e}")))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| UsersError::Bad(e.to_string()))?;
    argon2()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| UsersError::Bad(e.to_string()))
}

fn line_of(text: &str, offset: usize) -> usize {
    text.get(..offset.min(text.len()))
        .map(|t| t.matches('\n').count() + 1)
        .unwrap_or(0)
}

impl Users {
    /// Parses a users file's text; `path` is for the messages.
    pub fn parse(text: &str, path: &Path) -> Result<Users, UsersError> {
        let file: File = toml::from_str(text).map_err(|e| UsersError::Invalid {
            path: path.to_owned(),
            line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
            what: e.message().to_string(),
        })?;
        let mut seen = std::collections::HashSet::new();
        for u in &file.user {
            let line = text
                .find(&format!("\"{}\"", u.name))
                .map(|o| line_of(text, o))
                .unwrap_or(0);
            let bad = |what: String| UsersError::Invalid {
                path: path.to_owned(),
                line,
                what,
            };
            check_name(&u.name).map_err(|e| bad(e.to_string()))?;
            if !seen.insert(u.name.clone()) {
                return Err(bad(format!("user \"{}\" appears twice", u.name)));
            }
            PasswordHash::new(&u.password).map_err(|e| {
                bad(format!(
                    "user \"{}\": key password is not an Argon2 PHC hash ({e})",
                    u.name
                ))
            })?;
        }
        Ok(Users { users: file.user })
    }

    /// Reads a users file (at most [`MAX_FILE_BYTES`]).
    pub fn load(path: &Path) -> Result<Users, UsersError> {
        let limit = fileio::Limit::new("users file", MAX_FILE_BYTES);
        let text = fileio::read_text(path, limit)?;
        Users::parse(&text, path)
    }

    /// The users.
    pub fn users(&self) -> &[User] {
        &self.users
    }

    /// Adds or replaces a user (the password is hashed here).
    pub fn set(&mut self, name: &str, role: Role, password: &str) -> Result<(), UsersError> {
        check_name(name)?;
        if password.chars().count() < 8 {
            return Err(UsersError::Bad(
                "a password needs at least 8 characters".to_string(),
            ));
        }
        let hash = hash_password(password)?;
        self.users.retain(|u| u.name != name);
        self.users.push(User {
            name: name.to_string(),
            role,
            password: hash,
        });
        Ok(())
    }

    /// The users without `name`.
    pub fn without(&self, name: &str) -> Users {
        Users {
            users: self
                .users
                .iter()
                .filter(|u| u.name != name)
                .cloned()
                .collect(),
        }
    }

    /// The role of `name` when `password` is right; `None` otherwise (an
    /// unknown name and a wrong password take the same time).
    pub fn verify(&self, name: &str, password: &str) -> Option<Role> {
        let user = self.users.iter().find(|u| u.name == name);
        let hash = user.map(|u| u.password.as_str()).unwrap_or(DUMMY_HASH);
        let ok = PasswordHash::new(hash)
            .map(|h| argon2().verify_password(password.as_bytes(), &h).is_ok())
            .unwrap_or(false);
        match (user, ok) {
            (Some(u), true) => Some(u.role),
            _ => None,
        }
    }

    /// The file's text.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(&File {
            user: self.users.clone(),
        })
        .unwrap_or_default();
        format!(
            "# Tandem users: `tandem user add --users FILE --name NAME --role operator|viewer`.\n\
             # Passwords are Argon2id hashes; keep this file readable by the cell only.\n\n{body}"
        )
    }

    /// Writes the file atomically (a temporary file renamed into place),
    /// readable and writable by its owner only (mode 0600 on Unix, from the
    /// moment it exists).
    pub fn write(&self, path: &Path) -> Result<(), UsersError> {
        fileio::write_private(path, self.to_toml().as_bytes())?;
        Ok(())
    }
}

fn check_name(name: &str) -> Result<(), UsersError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c));
    if ok {
        Ok(())
    } else {
        Err(UsersError::Bad(format!(
            "user name \"{name}\": use 1 to 64 letters, digits, '.', '_' or '-'"
        )))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn verify_the_right_password_only() {
        let mut u = Users::default();
        u.set("ana", Role::Operator, "correct horse").unwrap();
        u.set("vic", Role::Viewer, "battery staple").unwrap();
        assert_eq!(u.verify("ana", "correct horse"), Some(Role::Operator));
        assert_eq!(u.verify("vic", "battery staple"), Some(Role::Viewer));
        assert_eq!(u.verify("ana", "battery staple"), None);
        assert_eq!(u.verify("nobody", "correct horse"), None);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("users.toml");
        u.write(&p).unwrap();
        let back = Users::load(&p).unwrap();
        assert_eq!(back, u);
        assert!(!u.to_toml().contains("correct horse"));
    }

    #[cfg(unix)]
    #[test]
    fn the_file_is_written_owner_only_and_never_through_a_planted_link() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("users.toml");
        std::fs::write(&p, "").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, "untouched").unwrap();
        std::os::unix::fs::symlink(&victim, dir.path().join("users.toml.tmp")).unwrap();
        let mut u = Users::default();
        u.set("ana", Role::Operator, "correct horse").unwrap();
        u.write(&p).unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "untouched");
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(Users::load(&p).unwrap(), u);
    }

    #[cfg(unix)]
    #[test]
    fn an_endless_file_is_refused_at_the_limit() {
        let e = Users::load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "/dev/zero: larger than {MAX_FILE_BYTES} bytes, the most a users file may have"
            )
        );
    }

    #[test]
    fn bad_files_name_the_line() {
        let p = Path::new("users.toml");
        let e = Users::parse(
            "[[user]]\nname = \"a\"\nrole = \"boss\"\npassword = \"x\"\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("users.toml:3:"), "{e}");
        let e = Users::parse(
            "[[user]]\nname = \"a\"\nrole = \"viewer\"\npassword = \"plain\"\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("not an Argon2"), "{e}");
        let e = Users::parse(
            "[[user]]\nname = \"a\"\nrole = \"viewer\"\npasword = \"x\"\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("pasword"), "{e}");
        assert!(Users::parse("", p).unwrap().users().is_empty());
    }

    #[test]
    fn names_and_passwords_are_checked() {
        let mut u = Users::default();
        assert!(u.set("a b", Role::Viewer, "long enough").is_err());
        assert!(u.set("ana", Role::Viewer, "short").is_err());
        assert!(PasswordHash::new(DUMMY_HASH).is_ok());
    }

    proptest::proptest! {
        #[test]
        fn parsing_never_panics(text in "\\PC{0,200}") {
            let _ = Users::parse(&text, Path::new("u.toml"));
        }
    }
}
