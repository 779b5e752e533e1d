//! KUKA RSI with real processes over loopback: `tandem ping --rsi` answering
//! `tandem robot-sim --rsi` for a bounded count, a robot-sim against an
//! endpoint that never answers stopping itself at its late limit, a
//! coordinated move through the cell server by `runner::coordinated_lin`
//! (two robot-sim processes told `LeadLin` and `Follow`, `coord::LiveFollow`
//! driving the one from the other's RSI documents on their `RsiPort`s), and
//! `tandem experiment follow --live`, the cooperative-motion test so run.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::io::Read;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

#[path = "support/lines.rs"]
mod lines;
#[path = "support/link.rs"]
mod link;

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

/// The cell server starts a coordinated move on two robot-sim processes
/// (robot 1 over the binary link, robot 2 over EKI) through
/// `runner::coordinated_lin`: robot 1 a 300 mm `LeadLin`, robot 2 a
/// `Follow` that `coord::LiveFollow` drives from robot 1's RSI documents on
/// the robots' `RsiPort`s, ended by `EndFollow`. The slave must end where
/// the corrector puts it for the master's last pose (its tool on the
/// master's axis, the gap beyond), within 0.05 mm, having moved the LIN's
/// 300 mm, and the follow error measured from the robots' reports must be
/// small.
#[test]
fn the_cell_starts_a_coordinated_move_and_the_slave_follows() {
    use std::collections::HashMap;

    use cell::hole::RobotId;
    use comm::server::{Cell, CellEvent, ServerConfig};
    use coord::{Follow, FollowConfig, RsiPort};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use proto::msg::{Command as Cmd, MotionType, MoveCommand, Section};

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

    let any = "127.0.0.1:0".parse().unwrap();
    let port = || RsiPort::bind(any, rsi::Cycle::Ms4, rsi::Realtime::default()).unwrap();
    let (master_port, slave_port) = (port(), port());
    let (master_rsi, slave_rsi) = (
        master_port.local_addr().unwrap().to_string(),
        slave_port.local_addr().unwrap().to_string(),
    );
    // The robot-sim has no servo: its RIst is its set-point, reached the
    // cycle a correction is applied (no lead).
    let follow = Follow::new(FollowConfig {
        slave_lead_s: 0.0,
        ..FollowConfig::new(base2_from_base1, TOOL_MM, GAP_MM, None)
    })
    .unwrap();

    let rt = link::runtime();
    let (report, statuses, during) = rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (key1, psk1) = link::key_file(dir.path(), "robot1.key", 0x11);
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
        let mut done = Vec::new();
        tokio::time::timeout(Duration::from_secs(30), async {
            while done.len() < 2 {
                match ev.recv().await.unwrap() {
                    CellEvent::Done { move_id, .. } => done.push(move_id),
                    CellEvent::RobotError { address, text, .. } => {
                        panic!("robot {address}: {text}")
                    }
                    CellEvent::Lost { address, reason } => panic!("robot {address} lost: {reason}"),
                    _ => {}
                }
            }
        })
        .await
        .expect("both robots at the start");
        // The coordinated move; meanwhile robot 2's statuses during the
        // LIN, and each robot's last status: the one each sends after its
        // Done (the follow's, 11, is the later).
        let mut watch = cell.events();
        let collect = tokio::spawn(async move {
            let mut during = Vec::new();
            let mut statuses: HashMap<u16, proto::msg::Status> = HashMap::new();
            let (mut lin_done, mut follow_done) = (false, false);
            while let Ok(e) = watch.recv().await {
                match e {
                    CellEvent::Done { move_id: 10, .. } => lin_done = true,
                    CellEvent::Done { move_id: 11, .. } => follow_done = true,
                    CellEvent::Status { address, status } => {
                        if address == 2 && !lin_done {
                            during.push(status.pose);
                        }
                        statuses.insert(address, status);
                        if follow_done && address == 2 {
                            break;
                        }
                    }
                    _ => {}
                }
            }
            (statuses, during)
        });
        let report = runner::coordinated_lin(
            &cell,
            RobotId::One,
            MoveCommand {
                speed: 0.5,
                ..mv(10, master_end, MotionType::Lin)
            },
            (&master_port, &slave_port),
            follow,
            Duration::from_secs(30),
        )
        .await
        .unwrap();
        let (statuses, during) = tokio::time::timeout(Duration::from_secs(10), collect)
            .await
            .expect("both robots' statuses after their Done")
            .unwrap();
        (report, statuses, during)
    });
    let (master_final, slave_final) = (statuses[&1].pose, statuses[&2].pose);
    let f = report.corrector;
    eprintln!("LIN {} us, follow {} us", report.lin_us, report.follow_us);
    eprintln!("follow: {f:?}");
    eprintln!("follow error: {:?}", report.follow_error);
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
    // The follow (from its start, 0.3 s before the LIN's, to EndFollow
    // after the LIN's Done) outlasts the LIN.
    assert!(
        report.follow_us > report.lin_us,
        "the follow took {} us, the LIN {} us",
        report.follow_us,
        report.lin_us
    );
    // The last RIst of both is where their statuses say they ended.
    let last = report.slave_last.unwrap().to_isometry();
    assert!((last.translation.vector - got.translation.vector).norm() < 0.01);
    // The follow error from the robots' reports: every slave document
    // measured but those before the master's first, and small. A late
    // answer leaves the slave a cycle behind: 4 ms at the LIN's peak of
    // about 200 mm/s is 0.8 mm; the bound allows several in a row on a
    // loaded machine.
    let e = report.follow_error;
    assert!(e.samples > 200, "{e:?}");
    assert!(e.mm.unwrap().max < 5.0, "{e:?}");
    assert!(e.deg.unwrap().max < 0.01, "{e:?}");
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

/// `tandem experiment follow --live`: the cooperative-motion test through
/// the cell (two robot-sim processes in real time, `coordinated_lin`) in
/// the shipped twin cell's geometry, 200 mm at 100 mm/s, within two
/// minutes.
#[test]
fn the_live_follow_experiment_reports_the_follow_error() {
    let mut child = Command::new(BIN)
        .args([
            "experiment",
            "follow",
            "--live",
            "--length-mm",
            "200",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("experiment follow --live took longer than 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "{err}\n{out}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["mode"], "live");
    assert_eq!(v["geometry"], "twin");
    assert_eq!(v["cell"], "twin cell");
    for k in ["follow_error_mm", "follow_error_deg"] {
        for m in ["mean", "max"] {
            assert!(v[k][m].as_f64().is_some(), "{k}.{m} in {v}");
        }
    }
    for k in ["master", "slave"] {
        assert!(count(&v[k], "answered") > 0, "{k} in {v}");
    }
    let c = &v["corrector"];
    assert!(count(c, "corrections") > 200, "{v}");
    assert_eq!(count(c, "unreachable"), 0, "{v}");
    assert_eq!(v["paper_max_mm"].as_f64(), Some(8.25));
    // A late answer leaves the slave a cycle behind where the corrector
    // wants it: 4 ms at the LIN's peak of 150 mm/s (its mean 100 mm/s) is
    // 0.6 mm. 5 mm allows several in a row on a loaded machine and is
    // still below the paper's 8.25 mm.
    let max = v["follow_error_mm"]["max"].as_f64().unwrap();
    assert!(max < 5.0, "{v}");
    assert!(v["follow_error_deg"]["max"].as_f64().unwrap() < 0.05, "{v}");
    let slave = v["slave_moved_mm"].as_f64().unwrap();
    assert!(
        (slave - 200.0).abs() < 1.0,
        "the slave moved {slave} mm: {v}"
    );
}

#[test]
fn the_live_follow_experiment_refuses_the_twin_s_options_and_bad_figures() {
    for (extra, says) in [
        (&["--open-loop"][..], "--open-loop"),
        (&["--jitter-ms", "1"][..], "--jitter-ms"),
        (&["--speed-mm-s", "0"][..], "--speed-mm-s 0"),
        (&["--speed-mm-s", "600"][..], "mean speed of"),
        (&["--length-mm", "5000"][..], "at most 3000 mm"),
    ] {
        let o = Command::new(BIN)
            .args(["experiment", "follow", "--live"])
            .args(extra)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says), "{extra:?}: {err}");
    }
}
