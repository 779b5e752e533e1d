//! A cell for `tandem run` on loopback, shared by the tests that run one: a
//! cell folder (keys, users, a calibration from a tracker session measured
//! on the cell's twin, `cell.toml`), short programs, robot processes, and a
//! plain HTTP client for the HMI.

#![allow(dead_code)] // each test file uses its part
#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

/// A child killed when dropped.
pub struct Proc(pub Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts `tandem device-sim` and returns it with its address.
pub fn device_sim() -> (Proc, String) {
    device_sim_with(&["--listen", "127.0.0.1:0"])
}

/// Starts `tandem device-sim --speed instant` with `args` and returns it
/// with its address.
pub fn device_sim_with(args: &[&str]) -> (Proc, String) {
    let mut child = Command::new(BIN)
        .args(["device-sim", "--speed", "instant"])
        .args(args)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(a) = line.strip_prefix("device-sim: Modbus TCP on ") {
                let _ = tx.send(a.trim().to_string());
            }
        }
    });
    let addr = rx.recv_timeout(Duration::from_secs(20)).unwrap();
    (Proc(child), addr)
}

/// The shipped twin cell's `[layout]` and `[end_effector]` tables.
pub fn layout_tables() -> String {
    let t = sim::twin::TWIN_CELL_TOML;
    let (a, b) = (t.find("[layout]").unwrap(), t.find("[tolerances]").unwrap());
    t[a..b].to_string()
}

/// A cell folder: keys, users, calibration (from the sample tracker
/// session), the program, and `cell.toml` with the given devices table.
pub fn cell_dir(dir: &Path, listen_port: u16, devices: &str) -> PathBuf {
    cell_dir_in(dir, listen_port, devices, &layout_tables())
}

/// As [`cell_dir`] on the given layout, calibrated from a tracker session
/// measured on that cell's twin.
pub fn cell_dir_in(dir: &Path, listen_port: u16, devices: &str, layout: &str) -> PathBuf {
    std::fs::create_dir_all(dir.join("keys")).unwrap();
    for a in [1, 2] {
        let key: String = (0..32)
            .map(|i| format!("{:02x}", (i * 7 + a * 13) % 256))
            .collect();
        std::fs::write(dir.join(format!("keys/robot{a}.key")), key + "\n").unwrap();
    }
    let o = Command::new(BIN)
        .args(["user", "add", "--users"])
        .arg(dir.join("users.toml"))
        .args(["--name", "ana", "--role", "operator"])
        .env("TANDEM_PASSWORD", "a long test password")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = format!(
        r#"[cell]
name = "loopback cell"
journal = "journal.sqlite"
calibration = "calibration.json"
users = "users.toml"

[server]
listen = "127.0.0.1:{listen_port}"
heartbeat_ms = 100

[[robot]]
address = 1
encoding = "binary"
key_file = "keys/robot1.key"
controller = "127.0.0.1"

[[robot]]
address = 2
encoding = "binary"
key_file = "keys/robot2.key"
controller = "127.0.0.1"

{devices}

[tolerances]
clamp_force_n = 1000.0
clamp_band_n = [900.0, 1100.0]
normal_limit_deg = 0.5
best_fit_limit_mm = 0.3

{layout}"#
    );
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).unwrap();
    let session = dir.join("session");
    let o = Command::new(BIN)
        .args(["sim", "tracker-session", "--out"])
        .arg(&session)
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(BIN)
        .args(["calib", "session"])
        .arg(&session)
        .arg("--out")
        .arg(dir.join("calibration.json"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    path
}

/// The sample program cut to its datum holes and the first `n` production
/// holes of each side (columns: id,x,y,z,nx,ny,nz,diameter_mm,fastener,
/// stack_mm,side,reference).
pub fn short_program(dir: &Path, n: usize) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/programs/sample.csv");
    let text = std::fs::read_to_string(src).unwrap();
    let mut out = String::new();
    let mut per_side = [0usize; 2];
    for line in text.lines() {
        let cols: Vec<&str> = line.split(',').collect();
        if line.starts_with('#') || cols.len() != 12 || cols[0] == "id" {
            out.push_str(line);
            out.push('\n');
            continue;
        }
        let side: usize = cols[10].parse().unwrap();
        if cols[11] == "true" || per_side[side - 1] < n {
            if cols[11] != "true" {
                per_side[side - 1] += 1;
            }
            out.push_str(line);
            out.push('\n');
        }
    }
    assert_eq!(per_side, [n, n]);
    let path = dir.join("program.csv");
    std::fs::write(&path, out).unwrap();
    path
}

pub fn robot_sim(port: u16, address: u16, key: &Path) -> Proc {
    Proc(
        Command::new(BIN)
            .args(["robot-sim", "--server"])
            .arg(format!("127.0.0.1:{port}"))
            .args([
                "--address",
                &address.to_string(),
                "--speed",
                "instant",
                "--key",
            ])
            .arg(key)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

pub fn wait(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(t0.elapsed() < limit, "no exit within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// One HTTP/1.1 request to the HMI at `addr` (the connection closed after
/// it): the status and the JSON body.
pub fn http(
    addr: &str,
    method: &str,
    path: &str,
    cookie: &str,
    body: Option<Value>,
) -> (u16, Value) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if method == "POST" {
        head.push_str("Content-Type: application/json\r\n");
    }
    if !cookie.is_empty() {
        head.push_str(&format!("Cookie: {cookie}\r\n"));
    }
    s.write_all(format!("{head}\r\n{body}").as_bytes()).unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).unwrap();
    let status: u16 = answer[9..12].parse().unwrap();
    let (headers, text) = answer.split_once("\r\n\r\n").unwrap();
    // The session cookie of a login comes back in the "body" as a header.
    if let Some(c) = headers.lines().find_map(|l| {
        l.strip_prefix("set-cookie: ")
            .or(l.strip_prefix("Set-Cookie: "))
    }) {
        let pair = c.split(';').next().unwrap().to_string();
        return (status, serde_json::json!({ "cookie": pair }));
    }
    (status, serde_json::from_str(text).unwrap_or(Value::Null))
}

/// Polls the HMI's snapshot until `done` holds for it (at most `limit`).
pub fn state_until(addr: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        if std::net::TcpStream::connect(addr).is_ok() {
            let (code, s) = http(addr, "GET", "/api/state", "", None);
            if code == 200 && done(&s) {
                return s;
            }
        }
        assert!(
            t0.elapsed() < limit,
            "the HMI's state never came within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
