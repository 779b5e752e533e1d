//! KUKA RSI with real processes over loopback: `tandem ping --rsi` answering
//! `tandem robot-sim --rsi` for a bounded count, and a robot-sim against an
//! endpoint that never answers stopping itself at its late limit.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::mpsc::channel;
use std::time::Duration;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

fn count(v: &Value, k: &str) -> u64 {
    v[k].as_u64()
        .unwrap_or_else(|| panic!("{k} missing in {v}"))
}

#[test]
fn ping_answers_every_cycle_of_a_simulated_controller() {
    let cycles = 250u64;
    let mut ping = Command::new(BIN)
        .args([
            "ping",
            "--rsi",
            "--listen",
            "127.0.0.1:0",
            "--json",
            "--count",
        ])
        .arg(cycles.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = ping.stderr.take().unwrap();
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("ping: {line}");
            let _ = tx.send(line);
        }
    });
    let addr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("ping reports its address");
        if let Some(a) = line.strip_prefix("rsi: listening on ") {
            break a.to_string();
        }
    };
    let sim = Command::new(BIN)
        .args(["robot-sim", "--rsi", &addr, "--json", "--count"])
        .arg(cycles.to_string())
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let controller: Value = serde_json::from_slice(&sim.stdout).unwrap();
    let mut out = String::new();
    ping.stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(ping.wait().unwrap().success());
    let endpoint: Value = serde_json::from_str(&out).unwrap();

    assert_eq!(count(&controller, "sent"), cycles);
    assert_eq!(
        count(&controller, "answered") + count(&controller, "late"),
        cycles
    );
    assert_eq!(controller["ended"], "count");
    assert_eq!(count(&endpoint, "received"), cycles);
    assert_eq!(count(&endpoint, "answered"), cycles);
    for k in [
        "missing",
        "not_later",
        "undecodable",
        "clamped",
        "other_peers",
    ] {
        assert_eq!(count(&endpoint, k), 0, "{k}");
    }
    assert_eq!(endpoint["ended"], "count");
    assert_eq!(endpoint["cycle_ms"], 4);
    let l = &endpoint["latency_ms"];
    let (p50, p99, max) = (
        l["p50"].as_f64().unwrap(),
        l["p99"].as_f64().unwrap(),
        l["max"].as_f64().unwrap(),
    );
    assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{l}");
    // The robot reports its own late count in every document.
    assert!(endpoint["robot_late"].as_u64().is_some());
}

#[test]
fn robot_sim_against_a_silent_endpoint_stops_at_its_late_limit() {
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = silent.local_addr().unwrap().to_string();
    let o = Command::new(BIN)
        .args(["robot-sim", "--rsi", &addr, "--json"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(
            "RSI stopped: 100 answers were late or missing (the controller's limit is 100)"
        ),
        "{err}"
    );
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((count(&v, "sent"), count(&v, "late")), (100, 100));
    assert_eq!(v["ended"], "late limit");
    // Every document reached the endpoint's socket.
    let mut buf = [0u8; 4096];
    silent.set_nonblocking(true).unwrap();
    let mut got = 0;
    while silent.recv_from(&mut buf).is_ok() {
        got += 1;
    }
    assert_eq!(got, 100);
}

#[test]
fn bad_rsi_options_are_refused() {
    let o = Command::new(BIN)
        .args(["robot-sim", "--rsi", "127.0.0.1:9", "--cycle-ms", "8"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("RSI cycles are 4 or 12 ms"));
    let o = Command::new(BIN)
        .args(["robot-sim", "--rsi", "127.0.0.1:9", "--delay-cycles", "0"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("correction delay"));
}

/// A cell folder with the shipped twin cell and a calibration from the
/// sample tracker session.
fn twin_cell(dir: &std::path::Path) -> std::path::PathBuf {
    let config = Command::new(BIN).args(["config", "twin"]).output().unwrap();
    assert!(config.status.success());
    let path = dir.join("cell.toml");
    std::fs::write(&path, &config.stdout).unwrap();
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/sample");
    let cal = Command::new(BIN)
        .args(["calib", "session", sample, "--out"])
        .arg(dir.join("calibration.json"))
        .output()
        .unwrap();
    assert!(
        cal.status.success(),
        "{}",
        String::from_utf8_lossy(&cal.stderr)
    );
    path
}

#[test]
fn follow_drives_a_simulated_slave_from_a_simulated_master() {
    let dir = tempfile::tempdir().unwrap();
    let config = twin_cell(dir.path());
    let cycles = 150u64;
    let mut follow = Command::new(BIN)
        .args(["follow", "--config"])
        .arg(&config)
        .args([
            "--master-listen",
            "127.0.0.1:0",
            "--slave-listen",
            "127.0.0.1:0",
            "--wait-s",
            "30",
            "--json",
            "--count",
        ])
        .arg(cycles.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = follow.stderr.take().unwrap();
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("follow: {line}");
            let _ = tx.send(line);
        }
    });
    let (master, slave) = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("follow reports its addresses");
        if let Some(rest) = line.strip_prefix("follow: listening on ") {
            let words: Vec<&str> = rest.split_whitespace().collect();
            break (words[0].to_string(), words[5].to_string());
        }
    };
    let sim = |addr: &str, mode: &str| {
        Command::new(BIN)
            .args(["robot-sim", "--rsi", addr, "--rsi-mode", mode, "--json"])
            .args(["--count", "400"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let master_sim = sim(&master, "relative");
    let slave_sim = sim(&slave, "absolute");
    let mut out = String::new();
    follow
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(follow.wait().unwrap().success(), "{out}");
    let v: Value = serde_json::from_str(&out).unwrap();
    for mut p in [master_sim, slave_sim] {
        let _ = p.kill();
        let _ = p.wait();
    }
    assert_eq!(v["master"]["robot"], 1);
    assert_eq!(v["slave"]["robot"], 2);
    assert_eq!(count(&v["slave"]["endpoint"], "answered"), cycles);
    assert!(count(&v["master"]["endpoint"], "answered") > 0, "{v}");
    let c = &v["corrector"];
    assert!(count(c, "master_documents") > 0, "{v}");
    assert_eq!(count(c, "corrections") + count(c, "held"), cycles, "{v}");
    // Both simulated controllers start at the same default pose, so the
    // slave is far from where the master wants it: it is brought there a
    // cycle's limit at a time.
    assert!(count(c, "clamped") > 0, "{v}");
}

#[test]
fn follow_refuses_a_robot_the_cell_does_not_have() {
    let out = Command::new(BIN)
        .args([
            "follow",
            "--config",
            "cell.toml",
            "--master-listen",
            "127.0.0.1:0",
            "--slave-listen",
            "127.0.0.1:0",
            "--master",
            "3",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--master 3"));
}
