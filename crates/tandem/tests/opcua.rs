//! `tandem demo --opcua` end to end with a third-party OPC UA client
//! (Python `asyncua` through `crates/ua/tests/ua_client.py`; `./test` at the
//! repository root sets it up, or set `TANDEM_SKIP_OPCUA=1` to skip): a
//! subscription sees HolesDone rise during the run, an anonymous Hold is
//! refused, an operator's Hold over SignAndEncrypt holds the cell,
//! and an Abort ends the run. The twin runs at twice real time (`--speed 2`,
//! about 2 s a hole) so that the run outlasts the client's steps.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

#[path = "support/lines.rs"]
mod lines;
#[path = "support/python.rs"]
mod python;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use control::{Role, Users};
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");
/// Bound on one client run, and on the demo's steps.
const LIMIT: Duration = Duration::from_secs(180);

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../ua/tests/ua_client.py")
}

/// Whether python3 with asyncua is here; fails the test naming it and
/// `./test` unless TANDEM_SKIP_OPCUA=1 says to skip.
fn python_ready() -> bool {
    python::ready("asyncua", "TANDEM_SKIP_OPCUA")
}

/// Waits for `child` at most `limit`; kills it after that.
fn wait_bounded(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return Some(status);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs the client; the JSON result line it printed last.
fn client(args: &[&str]) -> Value {
    let mut child = Command::new("python3")
        .arg(script())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map(|l| l.unwrap())
            .collect::<Vec<String>>()
    });
    let status = wait_bounded(&mut child, LIMIT)
        .unwrap_or_else(|| panic!("ua_client.py {args:?} did not finish"));
    let lines = reader.join().unwrap();
    assert!(
        status.success(),
        "ua_client.py {args:?}: {status}\n{}",
        lines.join("\n")
    );
    serde_json::from_str(lines.last().unwrap()).unwrap()
}

/// The demo, its stderr read on a thread that hands over the OPC UA line.
struct Demo {
    child: Child,
    url: String,
}

impl Demo {
    fn start(dir: &Path, users: &Path) -> Demo {
        let out = dir.join("run");
        let (child, rx) = lines::spawn_reading_stderr(
            Command::new(BIN)
                .args(["demo", "--opcua", "127.0.0.1:0", "--opcua-trust-clients"])
                .args(["--speed", "2", "--holes", "24", "--users"])
                .arg(users)
                .arg("--out")
                .arg(&out),
            "demo: ",
        );
        let url = lines::first(&rx, LIMIT, |line| {
            line.strip_prefix("OPC UA: ").map(|u| u.trim().to_string())
        })
        .expect("the demo never printed its OPC UA endpoint");
        assert!(url.starts_with("opc.tcp://127.0.0.1:"), "{url}");
        Demo { child, url }
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn a_plant_client_watches_holds_and_aborts_a_demo_run() {
    if !python_ready() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let users_file = dir.path().join("users.toml");
    let mut users = Users::default();
    users.set("ana", Role::Operator, "correct horse").unwrap();
    users.set("vic", Role::Viewer, "battery staple").unwrap();
    users.write(&users_file).unwrap();
    let cert = dir
        .path()
        .join("client")
        .join("cert.der")
        .display()
        .to_string();
    let key = dir
        .path()
        .join("client")
        .join("key.pem")
        .display()
        .to_string();
    client(&["gen-cert", "--cert", &cert, "--key", &key]);

    let mut demo = Demo::start(dir.path(), &users_file);
    let url = demo.url.clone();
    let secure = |user: &'static str, password: &'static str| -> Vec<String> {
        [
            "--mode",
            "SignAndEncrypt",
            "--cert",
            &cert,
            "--key",
            &key,
            "--user",
            user,
            "--password",
            password,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };

    // HolesDone rises during the run.
    let watched = client(&[
        "watch",
        &url,
        "--node",
        "ns=2;s=Cell.HolesDone",
        "--rise",
        "2",
        "--wait",
        "170",
    ]);
    assert_eq!(watched["status"], "Good", "{watched}");
    let values: Vec<u64> = watched["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(values.windows(2).all(|w| w[0] < w[1]), "rising: {values:?}");
    assert!(values.len() >= 2, "changes seen during the run: {values:?}");
    assert!(*values.last().unwrap() >= values[0] + 2, "{values:?}");

    // Anonymous (over None) and viewer Holds are refused; the run goes on.
    let anonymous = client(&["call", &url, "--method", "Hold"]);
    assert_eq!(anonymous["status"], "BadUserAccessDenied", "{anonymous}");
    let mut args: Vec<String> = vec!["call".into(), url.clone(), "--method".into(), "Hold".into()];
    args.extend(secure("vic", "battery staple"));
    let viewer = client(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(viewer["status"], "BadUserAccessDenied", "{viewer}");

    // The operator's Hold over SignAndEncrypt holds the cell after the hole
    // in progress.
    let mut args: Vec<String> = vec!["call".into(), url.clone(), "--method".into(), "Hold".into()];
    args.extend(secure("ana", "correct horse"));
    let hold = client(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(hold["status"], "Good", "{hold}");
    assert_eq!(hold["output"], "holding");
    let held = client(&[
        "watch",
        &url,
        "--node",
        "ns=2;s=Cell.State",
        "--equals",
        "held",
        "--wait",
        "170",
    ]);
    assert_eq!(held["status"], "Good", "{held}");
    let done_at_hold = client(&["read", &url, "--node", "ns=2;s=Cell.HolesDone"]);
    let done_at_hold = done_at_hold["values"]["ns=2;s=Cell.HolesDone"]
        .as_u64()
        .unwrap();
    assert!(done_at_hold < 24, "held before the end: {done_at_hold}");

    // Abort ends the run; the demo exits.
    let mut args: Vec<String> = vec![
        "call".into(),
        url.clone(),
        "--method".into(),
        "Abort".into(),
    ];
    args.extend(secure("ana", "correct horse"));
    let abort = client(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(abort["status"], "Good", "{abort}");
    assert_eq!(abort["output"], "aborting");
    let status = wait_bounded(&mut demo.child, LIMIT);
    assert!(status.is_some(), "the demo did not end after Abort");

    // The journal's event log holds every command with its identity.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["journal", "--events", "--json", "--db"])
        .arg(dir.path().join("run").join("journal.sqlite"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let events: Vec<Value> = serde_json::from_slice::<Value>(&o.stdout)
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["detail"].clone())
        .collect();
    let refused: Vec<&Value> = events
        .iter()
        .filter(|e| e["channel"] == "opcua" && e["command"] == "hold" && e["accepted"] == false)
        .collect();
    assert!(
        refused.iter().any(|e| e["user"] == "") && refused.iter().any(|e| e["user"] == "vic"),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|e| e["user"] == "ana" && e["command"] == "abort" && e["accepted"] == true),
        "{events:?}"
    );
}
