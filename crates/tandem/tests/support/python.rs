//! The Python test peers (pymodbus for the Modbus tests, asyncua for the
//! OPC UA tests): whether `python3` has one, and what a test does when it
//! has not. `./test` at the repository root makes a virtual environment
//! with both, at pinned versions, and puts it first on PATH; the tests run
//! the `python3` they find on PATH.
//!
//! Shared by path (`#[path]`) by the tests of `devices-modbus`, `ua` and
//! `tandem`.

#![allow(dead_code)]

use std::collections::HashMap;
use std::io::Write as _;
use std::process::Command;
use std::sync::{LazyLock, Mutex};

/// What `python3 -c "import MODULE"` answered, per module, once per test
/// binary: `None` when it imports, else why not.
static CHECKED: LazyLock<Mutex<HashMap<&'static str, Option<String>>>> =
    LazyLock::new(Mutex::default);

fn why_missing(module: &str) -> Option<String> {
    match Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
    {
        Ok(o) if o.status.success() => None,
        Ok(o) => {
            let err = String::from_utf8_lossy(&o.stderr);
            let last = err.lines().last().unwrap_or("").trim().to_string();
            Some(format!("`python3 -c \"import {module}\"` failed: {last}"))
        }
        Err(e) => Some(format!("python3 is not on PATH ({e})")),
    }
}

/// Whether `python3` on PATH imports `module`, the peer these tests need.
/// When it does not, the test fails naming the module and `./test`, unless
/// `skip_var` is `1`: then this says loudly that the test is skipped (past
/// the test harness's output capture, so that a skip is seen even when the
/// test "passes") and returns false.
pub fn ready(module: &'static str, skip_var: &str) -> bool {
    let missing = CHECKED
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .entry(module)
        .or_insert_with(|| why_missing(module))
        .clone();
    let Some(why) = missing else {
        return true;
    };
    if std::env::var(skip_var).is_ok_and(|v| v == "1") {
        let _ = std::io::stderr().write_all(
            format!(
                "\n*** {skip_var}=1: a test that needs Python's {module} is SKIPPED; nothing was checked against it ({why}) ***\n\n"
            )
            .as_bytes(),
        );
        return false;
    }
    panic!(
        "{module} is missing: this test needs python3 with {module} ({why}). \
         Run the tests with `./test` at the repository root, which sets up the peers \
         in target/test-peers, or set {skip_var}=1 to skip the tests that need {module}"
    );
}
