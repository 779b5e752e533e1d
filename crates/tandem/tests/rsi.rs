//! KUKA RSI with real processes over loopback: `tandem ping --rsi` answering
//! `tandem robot-sim --rsi` for a bounded count, a robot-sim against an
//! endpoint that never answers stopping itself at its late limit, and a
//! coordinated move started through the cell server: two robot-sim
//! processes told `LeadLin` and `Follow`, `coord::LiveFollow` driving the
//! one from the other's RSI documents.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::io::Read;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

#[path = "support/lines.rs"]
mod lines;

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
    let rx = lines::read_stderr(&mut ping, "ping: ");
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
    // A cell robot's RSI object: checked before it connects; the options of
    // a robot-sim speaking RSI alone are refused.
    let cell_robot = ["robot-sim", "--server", "127.0.0.1:9", "--address", "1"];
    for (extra, says) in [
        (&["--delay-cycles", "0"][..], "correction delay"),
        (&["--count", "5"][..], "--count and --json"),
        (&["--rsi-mode", "absolute"][..], "--rsi-mode is for"),
    ] {
        let o = Command::new(BIN)
            .args(cell_robot)
            .args(["--encoding", "eki", "--rsi", "127.0.0.1:9"])
            .args(extra)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says), "{extra:?}: {err}");
    }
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
    let rx = lines::read_stderr(&mut follow, "follow: ");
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

/// A pose of the flange (mm, deg).
fn kuka(x: f64, y: f64, z: f64) -> proto::msg::Kuka {
    proto::msg::Kuka {
        x,
        y,
        z,
        a: 0.0,
        b: 0.0,
        c: 0.0,
    }
}

fn key_file(dir: &std::path::Path, name: &str, byte: u8) -> (std::path::PathBuf, proto::auth::Psk) {
    let text: String = std::iter::repeat_n(format!("{byte:02x}"), 32).collect();
    let path = dir.join(name);
    std::fs::write(&path, &text).unwrap();
    (path, proto::auth::Psk::parse_key_file(&text).unwrap())
}

/// The cell server starts a coordinated move on two robot-sim processes
/// (robot 1 over the binary link, robot 2 over EKI): robot 1 a 300 mm
/// `LeadLin`, robot 2 a `Follow` that `coord::LiveFollow` drives from robot
/// 1's RSI documents, ended by `EndFollow`. The slave must end where the
/// corrector puts it for the master's last pose (its tool on the master's
/// axis, the gap beyond), within 0.05 mm, having moved the LIN's 300 mm.
#[test]
fn the_cell_starts_a_coordinated_move_and_the_slave_follows() {
    use std::collections::HashMap;

    use comm::server::{Cell, CellEvent, ServerConfig};
    use coord::live::endpoint_configs;
    use coord::{Follow, FollowConfig, LiveFollow};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use proto::msg::{Command as Cmd, FollowCommand, MotionType, MoveCommand, Section};

    const TOOL_MM: f64 = 300.0;
    const GAP_MM: f64 = 40.0;
    // The slave's base faces the master's across the panel: turned half
    // about Z, 4040 mm along the master's X.
    let base1_from_base2 = Isometry3::from_parts(
        Translation3::new(4040.0, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let base2_from_base1 = base1_from_base2.inverse();
    let master_start = kuka(1700.0, -150.0, 1800.0);
    let master_end = kuka(1700.0, 150.0, 1800.0);
    let slave_for = |m: &proto::msg::Kuka| {
        cell::process::slave_pose(&m.to_isometry(), &base2_from_base1, TOOL_MM, GAP_MM)
    };
    let slave_start = proto::msg::Kuka::from_isometry(&slave_for(&master_start));

    let (mc, sc) = endpoint_configs(rsi::Cycle::Ms4);
    let with_wait = |mut c: rsi::EndpointConfig| {
        c.wait_for_robot = Some(Duration::from_secs(60));
        c.silent_after = Duration::from_secs(5);
        c
    };
    let any = "127.0.0.1:0".parse().unwrap();
    let master_ep = rsi::Endpoint::bind(any, with_wait(mc)).unwrap();
    let slave_ep = rsi::Endpoint::bind(any, with_wait(sc)).unwrap();
    let (master_rsi, slave_rsi) = (
        master_ep.local_addr().unwrap().to_string(),
        slave_ep.local_addr().unwrap().to_string(),
    );
    let follow = Follow::new(FollowConfig::new(base2_from_base1, TOOL_MM, GAP_MM, None)).unwrap();
    let live = LiveFollow::spawn(master_ep, slave_ep, follow).unwrap();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (master_final, slave_final, slave_done_us, during) = rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (key1, psk1) = key_file(dir.path(), "robot1.key", 0x11);
        let config = ServerConfig {
            keys: HashMap::from([(1, psk1)]),
            eki_allow: HashMap::from([("127.0.0.1".parse().unwrap(), 2)]),
            ..ServerConfig::default()
        };
        let cell = Cell::start(
            tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap(),
            Some(tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap()),
            config,
        )
        .unwrap();
        let mut ev = cell.events();
        let robot = |args: Vec<String>| {
            tokio::process::Command::new(BIN)
                .arg("robot-sim")
                .args(args)
                .kill_on_drop(true)
                .spawn()
                .unwrap()
        };
        let _master = robot(vec![
            "--address".into(),
            "1".into(),
            "--server".into(),
            cell.local_addr().to_string(),
            "--key".into(),
            key1.to_string_lossy().into_owned(),
            "--rsi".into(),
            master_rsi,
        ]);
        let _slave = robot(vec![
            "--address".into(),
            "2".into(),
            "--encoding".into(),
            "eki".into(),
            "--server".into(),
            cell.local_eki_addr().unwrap().to_string(),
            "--rsi".into(),
            slave_rsi,
        ]);
        cell.wait_for_robots(&[1, 2], Duration::from_secs(30))
            .await
            .unwrap();
        let mv = |id, target, motion| MoveCommand {
            move_id: id,
            target,
            config: None,
            e1_mm: 0.0,
            motion,
            speed: 1.0,
            start_at_us: 0,
        };
        // Both to the start: the slave where the corrector wants it.
        let r = cell
            .broadcast(
                vec![
                    Section {
                        address: 1,
                        command: Cmd::Move(mv(1, master_start, MotionType::Ptp)),
                    },
                    Section {
                        address: 2,
                        command: Cmd::Move(mv(2, slave_start, MotionType::Ptp)),
                    },
                ],
                Duration::from_secs(2),
            )
            .await
            .unwrap();
        assert!(r.missing.is_empty(), "{r:?}");
        // Events until the moves `ids` are done, the last status of each
        // robot kept and robot 2's poses appended to `trail`; a robot's
        // error or loss fails the test.
        let mut statuses: HashMap<u16, proto::msg::Status> = HashMap::new();
        let mut done: HashMap<u32, u64> = HashMap::new();
        let mut wait_for = async |ids: &[u32],
                                  done: &mut HashMap<u32, u64>,
                                  statuses: &mut HashMap<u16, proto::msg::Status>,
                                  trail: &mut Vec<proto::msg::Kuka>| {
            tokio::time::timeout(Duration::from_secs(30), async {
                while !ids.iter().all(|id| done.contains_key(id)) {
                    match ev.recv().await {
                        Ok(CellEvent::Done {
                            move_id,
                            duration_us,
                            ..
                        }) => {
                            done.insert(move_id, duration_us);
                        }
                        Ok(CellEvent::RobotError {
                            address,
                            move_id,
                            code,
                            text,
                        }) => {
                            panic!("robot {address}, move {move_id}: error {code} {text}")
                        }
                        Ok(CellEvent::Status { address, status }) => {
                            if address == 2 {
                                trail.push(status.pose);
                            }
                            statuses.insert(address, status);
                        }
                        Ok(CellEvent::Lost { address, reason }) => {
                            panic!("robot {address} lost: {reason}")
                        }
                        _ => {}
                    }
                }
            })
            .await
            .unwrap_or_else(|_| panic!("moves {ids:?} not done: {done:?}"));
        };
        wait_for(&[1, 2], &mut done, &mut statuses, &mut Vec::new()).await;
        // The coordinated move: the follow starts first, the LIN 0.3 s later.
        let now = comm::clock::now_us();
        let r = cell
            .broadcast(
                vec![
                    Section {
                        address: 2,
                        command: Cmd::Follow(FollowCommand {
                            move_id: 20,
                            start_at_us: now + 300_000,
                        }),
                    },
                    Section {
                        address: 1,
                        command: Cmd::LeadLin(MoveCommand {
                            speed: 0.5,
                            start_at_us: now + 600_000,
                            ..mv(10, master_end, MotionType::Lin)
                        }),
                    },
                ],
                Duration::from_secs(2),
            )
            .await
            .unwrap();
        assert!(r.missing.is_empty(), "{r:?}");
        // The slave's statuses while the master moves.
        let mut during = Vec::new();
        wait_for(&[10], &mut done, &mut statuses, &mut during).await;
        // The master stands; the slave settles on its last pose.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let r = cell
            .broadcast(
                vec![Section {
                    address: 2,
                    command: Cmd::EndFollow,
                }],
                Duration::from_secs(2),
            )
            .await
            .unwrap();
        assert!(r.missing.is_empty(), "{r:?}");
        wait_for(&[20], &mut done, &mut statuses, &mut Vec::new()).await;
        // The statuses after both ends (each robot sends one after its Done).
        statuses.clear();
        tokio::time::timeout(Duration::from_secs(10), async {
            while statuses.len() < 2 {
                if let Ok(CellEvent::Status { address, status }) = ev.recv().await {
                    statuses.insert(address, status);
                }
            }
        })
        .await
        .unwrap();
        eprintln!("LIN {} us, follow {} us", done[&10], done[&20]);
        (statuses[&1].pose, statuses[&2].pose, done[&20], during)
    });
    live.stop();
    let report = live.join().unwrap();
    let f = report.follow;
    eprintln!("follow: {f:?}");
    eprintln!("master endpoint: {:?}", report.master.stats.answered);
    eprintln!("slave endpoint: {:?}", report.slave.stats.answered);

    // The master ran its LIN, reported over RSI all the way.
    let moved = (master_final.to_isometry().translation.vector
        - master_start.to_isometry().translation.vector)
        .norm();
    assert!((moved - 300.0).abs() < 0.01, "master moved {moved} mm");
    assert!(f.master_documents > 200, "{f:?}");
    // The master's documents run from its RSI_ON, before the follow starts:
    // every slave cycle had a master pose (none held).
    assert_eq!(f.held, 0, "{f:?}");
    // Every correction had a solution, and none had to be cut to the
    // per-cycle limit: the slave kept up with the master all along.
    assert!(
        f.corrections > 200 && f.unreachable == 0 && f.clamped == 0,
        "{f:?}"
    );
    // The slave followed: it moved the LIN's length, ended where the
    // corrector wants it for the master's last pose, and followed for as
    // long as the master moved.
    let want = slave_for(&master_final);
    let got = slave_final.to_isometry();
    let off = (got.translation.vector - want.translation.vector).norm();
    let turned = got.rotation.angle_to(&want.rotation).to_degrees();
    let slave_moved =
        (got.translation.vector - slave_start.to_isometry().translation.vector).norm();
    eprintln!("slave: moved {slave_moved:.3} mm, {off:.4} mm and {turned:.5} deg from its target");
    assert!(
        off < 0.05 && turned < 0.01,
        "slave {off} mm, {turned} deg off"
    );
    assert!(
        (slave_moved - 300.0).abs() < 0.1,
        "slave moved {slave_moved} mm"
    );
    assert!(
        slave_done_us > 600_000,
        "the follow took {slave_done_us} us"
    );
    // Its statuses while the master moved report it on its way.
    let on_the_way = during.iter().any(|p| {
        let d = (p.to_isometry().translation.vector - slave_start.to_isometry().translation.vector)
            .norm();
        d > 1.0 && d < 299.0
    });
    assert!(
        on_the_way,
        "the slave's statuses during the LIN: {during:?}"
    );
}
