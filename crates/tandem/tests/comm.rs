//! The robot link end to end with real processes: `tandem ping --sim N`
//! starting robot-sim processes over loopback, the EKI encoding, clock
//! synchronisation, a robot process killed mid-move, a wrong key, and a
//! robot-sim honouring and refusing arm configurations on both encodings.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::collections::HashMap;
use std::process::Command;
use std::time::{Duration, Instant};

use comm::link::Encoding;
use comm::server::{Cell, CellEvent, ServerConfig};
use kin::RobotModel;
use proto::msg::{ArmConfig, Command as Cmd, Kuka, MotionType, MoveCommand, Section};
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

#[path = "support/link.rs"]
mod link;
#[cfg(target_os = "linux")]
#[path = "support/robots.rs"]
mod robots;

fn ping(args: &[&str]) -> Value {
    let o = Command::new(BIN)
        .arg("ping")
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn f(v: &Value, k: &str) -> f64 {
    v.get(k)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{k} missing in {v}"))
}

#[test]
fn ping_two_simulated_robots_reports_the_documented_keys() {
    let v = ping(&["--sim", "2", "--count", "100"]);
    let robots = v["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 2);
    for (i, r) in robots.iter().enumerate() {
        assert_eq!(r["address"], (i + 1) as u64);
        assert_eq!(r["count"], 100);
        for k in ["mean_ms", "min_ms", "max_ms", "p50_ms", "p99_ms"] {
            let x = f(r, k);
            assert!(x > 0.0 && x < 1000.0, "{k} {x}");
        }
        assert!(
            f(r, "min_ms") <= f(r, "p50_ms")
                && f(r, "p50_ms") <= f(r, "p99_ms")
                && f(r, "p99_ms") <= f(r, "max_ms")
        );
    }
    for k in ["mean_ms", "p50_ms", "p99_ms"] {
        assert!(f(&v["broadcast"], k) > 0.0);
    }
    assert!(f(&v["skew_ms"], "p50") >= 0.0 && f(&v["skew_ms"], "p99") >= f(&v["skew_ms"], "p50"));
}

#[test]
fn ping_sixteen_robot_processes() {
    let v = ping(&["--sim", "16", "--count", "20"]);
    assert_eq!(v["robots"].as_array().unwrap().len(), 16);
}

#[test]
fn eki_robot_over_loopback() {
    let v = ping(&["--sim", "1", "--encoding", "eki", "--count", "30"]);
    assert_eq!(v["robots"].as_array().unwrap().len(), 1);
}

#[test]
fn clock_offsets_are_estimated_and_starts_stay_together() {
    let v = ping(&[
        "--sim",
        "2",
        "--count",
        "50",
        "--clock-offsets-ms",
        "50,-30",
    ]);
    let robots = v["robots"].as_array().unwrap();
    let est: Vec<f64> = robots.iter().map(|r| f(r, "clock_offset_ms")).collect();
    assert!((est[0] - 50.0).abs() < 5.0, "{est:?}");
    assert!((est[1] + 30.0).abs() < 5.0, "{est:?}");
    // Without the conversion the starts would be 80 ms apart.
    assert!(f(&v["skew_ms"], "p50") < 5.0, "{v}");
}

#[test]
fn a_robot_process_killed_mid_move_is_lost_within_the_watchdog_bound() {
    let rt = link::runtime();
    rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (path, psk) = link::key_file(dir.path(), "robot1.key", 0x11);
        let heartbeat = Duration::from_millis(100);
        let config = ServerConfig {
            keys: HashMap::from([(1, psk)]),
            heartbeat,
            ..ServerConfig::default()
        };
        let cell = link::cell(config).await;
        let mut child = tokio::process::Command::new(BIN)
            .args([
                "robot-sim",
                "--address",
                "1",
                "--speed",
                "1",
                "--server",
                &cell.local_addr().to_string(),
            ])
            .arg("--key")
            .arg(&path)
            .kill_on_drop(true)
            .spawn()
            .unwrap();
        cell.wait_for_robots(&[1], Duration::from_secs(20))
            .await
            .unwrap();
        let mut ev = cell.events();
        // A long rail move (20 m at 1 m/s), in real time.
        let mv = Section {
            address: 1,
            command: Cmd::Move(MoveCommand {
                move_id: 9,
                target: Kuka {
                    x: 1815.0,
                    y: 0.0,
                    z: 2290.0,
                    a: 0.0,
                    b: 0.0,
                    c: 0.0,
                },
                config: None,
                e1_mm: 20000.0,
                motion: MotionType::Ptp,
                speed: 1.0,
                start_at_us: 0,
            }),
        };
        let r = cell
            .broadcast(vec![mv], Duration::from_secs(2))
            .await
            .unwrap();
        assert!(r.missing.is_empty());
        tokio::time::sleep(Duration::from_millis(200)).await;
        child.kill().await.unwrap();
        let killed = Instant::now();
        let reason = tokio::time::timeout(Duration::from_secs(3), async {
            loop {
                match ev.recv().await {
                    Ok(CellEvent::Lost { address: 1, reason }) => return reason,
                    Ok(CellEvent::Done { address: 1, .. }) => {
                        panic!("the move cannot have finished")
                    }
                    _ => {}
                }
            }
        })
        .await
        .unwrap();
        assert!(
            killed.elapsed() <= heartbeat * 3 + Duration::from_millis(200),
            "lost after {:?}: {reason}",
            killed.elapsed()
        );
        assert!(cell.robots().is_empty());
    });
}

#[test]
fn a_robot_with_the_wrong_key_is_refused_and_says_so() {
    let rt = link::runtime();
    rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (_, psk) = link::key_file(dir.path(), "server.key", 0x22);
        let (wrong, _) = link::key_file(dir.path(), "robot.key", 0x33);
        let config = ServerConfig {
            keys: HashMap::from([(1, psk)]),
            ..ServerConfig::default()
        };
        let cell = link::cell(config).await;
        let mut ev = cell.events();
        let out = tokio::process::Command::new(BIN)
            .args([
                "robot-sim",
                "--address",
                "1",
                "--server",
                &cell.local_addr().to_string(),
            ])
            .arg("--key")
            .arg(&wrong)
            .output()
            .await
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("refused"), "{err}");
        let refused = tokio::time::timeout(Duration::from_secs(2), async {
            loop {
                if let Ok(CellEvent::Refused { peer, reason }) = ev.recv().await {
                    return (peer, reason);
                }
            }
        })
        .await
        .unwrap();
        assert!(refused.0.ip().is_loopback());
        assert!(refused.1.contains("authentication failed"), "{}", refused.1);
        assert!(cell.robots().is_empty());
    });
}

#[test]
fn ping_draws_its_plot() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("ping.png");
    let o = Command::new(BIN)
        .args(["ping", "--sim", "1", "--count", "20", "--plot"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(String::from_utf8_lossy(&o.stdout).contains("48.14"));
}

/// One robot-sim (instant moves) joined to a fresh cell on loopback.
async fn one_robot(encoding: Encoding, dir: &std::path::Path) -> (Cell, tokio::process::Child) {
    let (path, psk) = link::key_file(dir, "robot1.key", 0x44);
    let mut config = ServerConfig {
        keys: HashMap::from([(1, psk)]),
        ..ServerConfig::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let eki = match encoding {
        Encoding::Binary => None,
        Encoding::Eki => {
            config.eki_allow.insert([127, 0, 0, 1].into(), 1);
            Some(tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap())
        }
    };
    let cell = Cell::start(listener, eki, config).unwrap();
    let server = match encoding {
        Encoding::Binary => cell.local_addr(),
        Encoding::Eki => cell.local_eki_addr().unwrap(),
    };
    let mut cmd = tokio::process::Command::new(BIN);
    cmd.args(["robot-sim", "--address", "1", "--speed", "instant"])
        .arg("--server")
        .arg(server.to_string())
        .arg("--encoding")
        .arg(encoding.to_string())
        .kill_on_drop(true);
    if encoding == Encoding::Binary {
        cmd.arg("--key").arg(&path);
    }
    let child = cmd.spawn().unwrap();
    cell.wait_for_robots(&[1], Duration::from_secs(20))
        .await
        .unwrap();
    (cell, child)
}

/// Sends one move to robot 1; its joints after the move, or its error text.
async fn send_move(
    cell: &Cell,
    move_id: u32,
    target: Kuka,
    config: Option<ArmConfig>,
    motion: MotionType,
) -> Result<[f64; 6], String> {
    let mut ev = cell.events();
    let mv = Section {
        address: 1,
        command: Cmd::Move(MoveCommand {
            move_id,
            target,
            config,
            e1_mm: 0.0,
            motion,
            speed: 1.0,
            start_at_us: 0,
        }),
    };
    let r = cell
        .broadcast(vec![mv], Duration::from_secs(2))
        .await
        .unwrap();
    assert!(r.missing.is_empty());
    tokio::time::timeout(Duration::from_secs(5), async {
        let mut done = false;
        loop {
            match ev.recv().await {
                Ok(CellEvent::Done { move_id: id, .. }) if id == move_id => done = true,
                // The status the robot sends right after Done.
                Ok(CellEvent::Status { status, .. }) if done => return Ok(status.joints_deg),
                Ok(CellEvent::RobotError {
                    move_id: id, text, ..
                }) if id == move_id => return Err(text),
                _ => {}
            }
        }
    })
    .await
    .unwrap()
}

fn close(a: &[f64; 6], b: &[f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
}

#[test]
fn robot_sim_honours_and_refuses_arm_configurations() {
    let rt = link::runtime();
    let model = RobotModel::kr500_r2830().unwrap();
    // A working position and, for the same flange pose, the flipped wrist.
    let q = [10.0, -70.0, 100.0, 20.0, 45.0, -30.0];
    let pose = model.forward(&q);
    let flipped = [10.0, -70.0, 100.0, -160.0, -45.0, 150.0];
    assert!((model.forward(&flipped).translation.vector - pose.translation.vector).norm() < 1e-6);
    let target = geom::frame::Kuka::from_isometry(&pose);
    for encoding in [Encoding::Binary, Encoding::Eki] {
        rt.block_on(async {
            let dir = tempfile::tempdir().unwrap();
            let (cell, _child) = one_robot(encoding, dir.path()).await;
            // Asked for the flipped wrist, the robot takes it...
            let c_flipped = model.arm_config(&flipped);
            let j = send_move(&cell, 1, target, Some(c_flipped), MotionType::Ptp).await;
            assert!(close(&j.clone().unwrap(), &flipped), "{encoding}: {j:?}");
            // ...and back in q's configuration, although the nearest solution
            // to where it is now is the flipped one.
            let c = model.arm_config(&q);
            let j = send_move(&cell, 2, target, Some(c), MotionType::Ptp).await;
            assert!(close(&j.clone().unwrap(), &q), "{encoding}: {j:?}");
            // Without a configuration it stays in the nearest (the current) one.
            let j = send_move(&cell, 3, target, None, MotionType::Ptp).await;
            assert!(close(&j.clone().unwrap(), &q), "{encoding}: {j:?}");
            // A configuration whose solution is outside the limits is refused:
            // A1 = 170 turned to -190.
            let far = [170.0, -70.0, 100.0, 20.0, 45.0, -30.0];
            let mine = model.arm_config(&far);
            let turned = ArmConfig::new(mine.status(), mine.turn() | 1).unwrap();
            let far_target = geom::frame::Kuka::from_isometry(&model.forward(&far));
            let e = send_move(&cell, 4, far_target, Some(turned), MotionType::Ptp).await;
            assert!(
                e.as_ref()
                    .is_err_and(|t| t.contains("no solution in configuration")),
                "{encoding}: {e:?}"
            );
            // A LIN keeps the Status: 150 mm back along the tool axis in q's
            // configuration goes; asked for the flipped wrist's, it is refused.
            let back = geom::frame::Kuka::from_isometry(
                &(pose * nalgebra::Translation3::new(-150.0, 0.0, 0.0)),
            );
            let e = send_move(&cell, 5, back, Some(c_flipped), MotionType::Lin).await;
            assert!(
                e.as_ref().is_err_and(|t| t.contains("LIN")),
                "{encoding}: {e:?}"
            );
            let j = send_move(&cell, 6, back, Some(c), MotionType::Lin)
                .await
                .unwrap();
            assert_eq!(model.arm_config(&j), c, "{encoding}");
            let reached = model.forward(&j).translation.vector;
            let want = back.to_isometry().translation.vector;
            assert!((reached - want).norm() < 1e-6, "{encoding}");
        });
    }
}

/// `ping --sim` keeps its robots' keys where only its user can read them,
/// removes the key folders killed runs left behind (and only those), and
/// stops with an error naming the robot when one of its robot processes
/// exits.
#[cfg(target_os = "linux")]
#[test]
fn ping_keys_are_private_and_a_robot_process_that_exits_stops_it() {
    let tmp = tempfile::tempdir().unwrap();
    // The folders of runs that are gone, of this version and an earlier
    // one, and what must stay: a running process's, and other names.
    let mut gone = Command::new("true").spawn().unwrap();
    let gone_pid = gone.id();
    gone.wait().unwrap();
    let stale = [
        tmp.path()
            .join(format!("tandem-keys-{gone_pid}-0a0b0c0d0e0f")),
        tmp.path().join(format!("tandem-{gone_pid}-0a0b0c0d0e0f")),
    ];
    let kept = [
        tmp.path()
            .join(format!("tandem-keys-{}-0a0b0c0d0e0f", std::process::id())),
        tmp.path().join(format!("mine-{gone_pid}-0a0b0c0d0e0f")),
    ];
    for d in stale.iter().chain(&kept) {
        std::fs::create_dir(d).unwrap();
        std::fs::write(d.join("robot1.key"), "00").unwrap();
    }
    let child = Command::new(BIN)
        .args(["ping", "--sim", "2", "--count", "1000000"])
        .env("TMPDIR", tmp.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let found = robots::wait_for_robots(child.id(), 2);
    for r in &found {
        let key = r.key.as_ref().unwrap();
        let folder = key.parent().unwrap();
        assert_eq!(folder.parent(), Some(tmp.path()), "{}", key.display());
        assert_eq!(robots::mode(folder), 0o700, "{}", folder.display());
        assert_eq!(robots::mode(key), 0o600, "{}", key.display());
    }
    for d in &stale {
        assert!(!d.exists(), "{} is stale", d.display());
    }
    for d in &kept {
        assert!(d.join("robot1.key").exists(), "{} is kept", d.display());
    }
    let folder = found[0].key.as_ref().unwrap().parent().unwrap().to_owned();
    // Into the rounds (the robots join within milliseconds).
    std::thread::sleep(Duration::from_millis(500));
    robots::kill(found[1].pid);
    let (code, err) = robots::finish(child);
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("robot 2: its robot-sim process exited (signal: 9 (SIGKILL))"),
        "{err}"
    );
    assert!(!folder.exists(), "the key folder is removed at the end");
}
