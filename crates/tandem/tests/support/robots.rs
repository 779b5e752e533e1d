//! The robot-sim processes a `tandem` process started, found through
//! `/proc` (Linux): their ids, their command lines, the key files those
//! name.

#![allow(dead_code)] // each test file uses its part

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A robot-sim child process.
pub struct RobotProc {
    /// Its process id.
    pub pid: u32,
    /// Its address code (`--address`).
    pub address: u16,
    /// Its key file (`--key`), if any.
    pub key: Option<PathBuf>,
}

fn parent_of(pid: &str) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) state ppid ...`: the name may hold spaces, so split after ')'.
    stat.rsplit_once(')')?
        .1
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// The robot-sim children of `parent` now.
pub fn robot_children(parent: u32) -> Vec<RobotProc> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.bytes().all(|b| b.is_ascii_digit()) || parent_of(&name) != Some(parent) {
            continue;
        }
        let Ok(cmdline) = std::fs::read(format!("/proc/{name}/cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if !args.iter().any(|a| a == "robot-sim") {
            continue;
        }
        let value = |flag: &str| {
            args.iter()
                .position(|a| a == flag)
                .and_then(|i| args.get(i + 1))
                .cloned()
        };
        let (Ok(pid), Some(Ok(address))) = (name.parse(), value("--address").map(|a| a.parse()))
        else {
            continue;
        };
        out.push(RobotProc {
            pid,
            address,
            key: value("--key").map(PathBuf::from),
        });
    }
    out.sort_by_key(|r| r.address);
    out
}

/// Waits (up to 30 s) until `parent` has `n` robot-sim children.
pub fn wait_for_robots(parent: u32, n: usize) -> Vec<RobotProc> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let found = robot_children(parent);
        if found.len() == n {
            return found;
        }
        assert!(
            Instant::now() < deadline,
            "{} of {n} robot processes after 30 s",
            found.len()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills process `pid` with SIGKILL.
pub fn kill(pid: u32) {
    let st = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success());
}

/// The permission bits of `p`.
pub fn mode(p: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).unwrap().permissions().mode() & 0o777
}

/// Waits (up to 30 s) for `child` to end; its exit code and standard error.
pub fn finish(mut child: std::process::Child) -> (Option<i32>, String) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the process did not stop within 30 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}
