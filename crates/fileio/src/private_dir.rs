//! Private temporary folders: [`PrivateDir`].
//!
//! A private folder is created fresh (never an existing one: a folder
//! planted under its name by someone else makes the creation fail) with mode
//! 0700, so only its owner can list it or reach the files in it, whatever
//! their own modes. Its name is `PREFIX-PID-RANDOM`: the prefix says which
//! part of Tandem made it, the process id whose run it belongs to.
//!
//! A run killed before it could remove its folder leaves it behind. When a
//! new one is made, the folders of earlier runs are removed: those beside it
//! whose name has the same prefix, that are folders (not links) owned by the
//! same user, and whose process is gone. Whether a process is gone is read
//! from `/proc`; where there is none, nothing is removed.

use std::path::{Path, PathBuf};

/// A private folder that could not be made: `FOLDER: cannot create: cause`.
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot create a private folder: {source}", path.display())]
pub struct DirError {
    /// The folder.
    pub path: PathBuf,
    /// The cause.
    #[source]
    pub source: std::io::Error,
}

/// A fresh folder only its owner can enter, removed with everything in it
/// when dropped.
#[derive(Debug)]
pub struct PrivateDir {
    path: PathBuf,
}

impl PrivateDir {
    /// A new private folder `PREFIX-PID-RANDOM` in the system's temporary
    /// folder (`TMPDIR`, else `/tmp`), after removing the stale folders of
    /// earlier runs with `prefix` there.
    ///
    /// # Errors
    /// [`DirError`] if the folder cannot be created.
    pub fn new(prefix: &str) -> Result<PrivateDir, DirError> {
        PrivateDir::new_in(&std::env::temp_dir(), prefix)
    }

    /// As [`PrivateDir::new`], in `parent`.
    ///
    /// # Errors
    /// [`DirError`] if the folder cannot be created.
    pub fn new_in(parent: &Path, prefix: &str) -> Result<PrivateDir, DirError> {
        let mut random = [0u8; 6];
        let path = parent.join(prefix);
        getrandom::fill(&mut random).map_err(|e| DirError {
            path: path.clone(),
            source: std::io::Error::other(format!("no random name: {e}")),
        })?;
        let suffix: String = random.iter().map(|b| format!("{b:02x}")).collect();
        let path = parent.join(format!("{prefix}-{}-{suffix}", std::process::id()));
        let err = |source| DirError {
            path: path.clone(),
            source,
        };
        create_private(&path).map_err(err)?;
        let dir = PrivateDir { path };
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            // Our own folder says who we are.
            if let Ok(meta) = std::fs::metadata(&dir.path) {
                remove_stale(parent, prefix, meta.uid());
            }
        }
        Ok(dir)
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Removes the stale folders `PREFIX-PID-RANDOM` beside this one that
    /// have another `prefix` (the names an earlier version gave its
    /// folders), on the same terms as [`PrivateDir::new`]; returns them.
    pub fn remove_stale_beside(&self, prefix: &str) -> Vec<PathBuf> {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            if let (Some(parent), Ok(meta)) = (self.path.parent(), std::fs::metadata(&self.path)) {
                return remove_stale(parent, prefix, meta.uid());
            }
        }
        let _ = prefix;
        Vec::new()
    }
}

impl Drop for PrivateDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Creates `path` (not its parents; an existing one is an error) with mode
/// 0700: the creation mode is at most that (the umask only takes bits
/// away), then it is set to exactly that.
fn create_private(path: &Path) -> std::io::Result<()> {
    let mut builder = std::fs::DirBuilder::new();
    #[cfg(unix)]
    {
        use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
        builder.mode(0o700);
        builder.create(path)?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700))
    }
    #[cfg(not(unix))]
    builder.create(path)
}

/// Whether process `pid` runs; `None` where `/proc` cannot tell.
fn process_alive(pid: u32) -> Option<bool> {
    if !Path::new("/proc/self").exists() {
        return None;
    }
    Some(Path::new("/proc").join(pid.to_string()).exists())
}

/// The process id in a folder name `PREFIX-PID-RANDOM`.
fn pid_of(name: &str, prefix: &str) -> Option<u32> {
    let rest = name.strip_prefix(prefix)?.strip_prefix('-')?;
    let (pid, random) = rest.split_once('-')?;
    if random.is_empty() || !random.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    pid.parse().ok()
}

/// Removes the folders `PREFIX-PID-RANDOM` in `parent` owned by `uid`
/// whose process is gone; returns them.
#[cfg(unix)]
fn remove_stale(parent: &Path, prefix: &str, uid: u32) -> Vec<PathBuf> {
    use std::os::unix::fs::MetadataExt;
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(parent) else {
        return removed;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(|n| pid_of(n, prefix)) else {
            continue;
        };
        if pid == std::process::id() || process_alive(pid) != Some(false) {
            continue;
        }
        let path = entry.path();
        // Not followed: a link is never a stale folder of ours.
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.is_dir() && meta.uid() == uid && std::fs::remove_dir_all(&path).is_ok() {
            removed.push(path);
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_only_with_the_prefix_a_pid_and_a_hex_suffix() {
        assert_eq!(pid_of("tandem-keys-123-0a1b2c", "tandem-keys"), Some(123));
        assert_eq!(pid_of("tandem-keys-123-", "tandem-keys"), None);
        assert_eq!(pid_of("tandem-keys-123-xyz", "tandem-keys"), None);
        assert_eq!(pid_of("tandem-keysx-123-0a", "tandem-keys"), None);
        assert_eq!(pid_of("tandem-123-0a", "tandem-keys"), None);
        assert_eq!(pid_of("other-keys-123-0a", "tandem-keys"), None);
    }

    #[cfg(unix)]
    #[test]
    fn a_private_dir_is_owner_only_and_removed_on_drop() {
        use std::os::unix::fs::PermissionsExt;
        let parent = tempfile::tempdir().unwrap();
        let d = PrivateDir::new_in(parent.path(), "tandem-test").unwrap();
        let mode = std::fs::metadata(d.path()).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        let name = d.path().file_name().unwrap().to_str().unwrap().to_owned();
        assert_eq!(pid_of(&name, "tandem-test"), Some(std::process::id()));
        std::fs::write(d.path().join("robot1.key"), b"k").unwrap();
        let path = d.path().to_owned();
        drop(d);
        assert!(!path.exists());
    }

    /// The id of a process that has exited.
    fn gone_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn stale_folders_of_gone_processes_are_removed_and_nothing_else() {
        let parent = tempfile::tempdir().unwrap();
        let p = parent.path();
        let gone = gone_pid();
        let stale = p.join(format!("tandem-test-{gone}-0a0b0c"));
        std::fs::create_dir(&stale).unwrap();
        std::fs::write(stale.join("robot1.key"), b"k").unwrap();
        // A live process's folder, another prefix, a file and a link stay.
        let live = p.join(format!("tandem-test-{}-0a0b0c", std::process::id()));
        let alive = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let running = p.join(format!("tandem-test-{}-0d0e0f", alive.id()));
        let other = p.join(format!("tandem-other-{gone}-0a0b0c"));
        let file = p.join(format!("tandem-test-{gone}-0e0e0e"));
        let target = tempfile::tempdir().unwrap();
        let link = p.join(format!("tandem-test-{gone}-0f0f0f"));
        for d in [&live, &running, &other] {
            std::fs::create_dir(d).unwrap();
        }
        std::fs::write(&file, b"x").unwrap();
        std::os::unix::fs::symlink(target.path(), &link).unwrap();
        std::fs::write(target.path().join("kept"), b"x").unwrap();
        let d = PrivateDir::new_in(p, "tandem-test").unwrap();
        let mut alive = alive;
        let _ = alive.kill();
        let _ = alive.wait();
        assert!(!stale.exists(), "the stale folder is removed");
        for kept in [&live, &running, &other, &file, &link, &d.path().to_owned()] {
            assert!(
                kept.symlink_metadata().is_ok(),
                "{} is kept",
                kept.display()
            );
        }
        assert!(target.path().join("kept").exists());
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn stale_folders_of_another_prefix_are_removed_on_request() {
        let parent = tempfile::tempdir().unwrap();
        let gone = gone_pid();
        let old = parent.path().join(format!("tandem-{gone}-0a0b0c"));
        std::fs::create_dir(&old).unwrap();
        let d = PrivateDir::new_in(parent.path(), "tandem-keys").unwrap();
        assert!(old.exists(), "another prefix is left alone by new_in");
        assert_eq!(d.remove_stale_beside("tandem"), vec![old.clone()]);
        assert!(!old.exists() && d.path().exists());
    }

    #[cfg(unix)]
    #[test]
    fn an_existing_folder_under_the_name_is_never_taken_over() {
        let parent = tempfile::tempdir().unwrap();
        let planted = parent.path().join("planted");
        std::fs::create_dir(&planted).unwrap();
        assert_eq!(
            create_private(&planted).unwrap_err().kind(),
            std::io::ErrorKind::AlreadyExists
        );
    }
}
