//! A child process's standard error, line by line, for tests that wait for
//! what it prints (an address, a state).

#![allow(dead_code)] // each test file uses its part

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// Spawns `cmd` with its standard output discarded and its standard error
/// read line by line ([`read_stderr`]).
pub fn spawn_reading_stderr(cmd: &mut Command, prefix: &'static str) -> (Child, Receiver<String>) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the command starts");
    let rx = read_stderr(&mut child, prefix);
    (child, rx)
}

/// Reads a child's piped standard error line by line: a thread reads it to
/// the end (so that the child never blocks on a full pipe), echoes each
/// line to the test's standard error after `prefix` and sends it on.
pub fn read_stderr(child: &mut Child, prefix: &'static str) -> Receiver<String> {
    let stderr = child.stderr.take().expect("the child's stderr is piped");
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{prefix}{line}");
            let _ = tx.send(line);
        }
    });
    rx
}

/// The first line within `limit` that `pick` makes something of, or every
/// line seen before the time ran out (or the child's stderr closed).
pub fn first<T>(
    rx: &Receiver<String>,
    limit: Duration,
    mut pick: impl FnMut(&str) -> Option<T>,
) -> Result<T, Vec<String>> {
    let deadline = Instant::now() + limit;
    let mut seen = Vec::new();
    while let Ok(line) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        if let Some(t) = pick(&line) {
            return Ok(t);
        }
        seen.push(line);
    }
    Err(seen)
}
