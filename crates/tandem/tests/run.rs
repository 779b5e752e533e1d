//! `tandem run` end to end on loopback: a cell config, two `tandem robot-sim`
//! processes as the robots, `tandem device-sim` as the Modbus TCP peer of the
//! end effectors, tool magazine and feeder; a short program completed and
//! journaled. Also `tandem run --check`, and bad configs refused with exit
//! code 2 before anything starts.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

#[path = "support/cell.rs"]
mod cell;
use cell::{
    Proc, cell_dir, cell_dir_in, device_sim, device_sim_with, free_port, http, layout_tables,
    robot_sim, short_program, state_until, wait,
};

/// The twin's layout moved: the panel 2 m further along the rails, robot 2's
/// rail 0.3 m further away and yawed 0.3 deg.
fn moved_layout_tables() -> String {
    let mut t = layout_tables();
    for (from, to) in [
        (
            "world_from_panel = { x = 1990.0, y = 15000.0,",
            "world_from_panel = { x = 1990.0, y = 17000.0,",
        ),
        (
            "{ x = 3983.59, y = 29988.76, z = 4.29, a = 179.77654645989898,",
            "{ x = 4283.59, y = 29988.76, z = 4.29, a = 180.07654645989898,",
        ),
    ] {
        assert!(t.contains(from), "the twin cell has no {from:?}");
        t = t.replacen(from, to, 1);
    }
    t
}

/// Runs `program` with the cell at `config` (robots from `dir/keys`, the
/// server on `port`) to the end, and returns the journal's holes.
fn run_to_the_end(dir: &Path, config: &Path, port: u16, program: &Path) -> Vec<Value> {
    let mut run = Command::new(BIN)
        .args([
            "run",
            "--start",
            "--json",
            "--connect-timeout",
            "30",
            "--config",
        ])
        .arg(config)
        .arg("--program")
        .arg(program)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _r1 = robot_sim(port, 1, &dir.join("keys/robot1.key"));
    let _r2 = robot_sim(port, 2, &dir.join("keys/robot2.key"));
    let status = wait(&mut run, Duration::from_secs(180));
    let mut stdout = String::new();
    let mut stderr = String::new();
    use std::io::Read;
    run.stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    run.stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert!(status.success(), "stdout: {stdout}\nstderr: {stderr}");
    let summary: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["holes_needing_inspection"], 0, "{summary}");
    assert_eq!(summary["holes_done"], summary["holes_total"], "{summary}");
    let o = Command::new(BIN)
        .args(["journal", "--json", "--db"])
        .arg(dir.join("journal.sqlite"))
        .output()
        .unwrap();
    assert!(o.status.success());
    let holes = serde_json::from_slice::<Value>(&o.stdout)
        .unwrap()
        .as_array()
        .unwrap()
        .clone();
    assert_eq!(summary["holes_total"], holes.len(), "{summary}");
    assert!(
        summary["response_ms"]["count"].as_u64().unwrap() > 0,
        "{summary}"
    );
    holes
}

/// Every hole done once, with clamp forces in the band and a rivet energy,
/// both read from the Modbus peer.
fn assert_done_through_the_peer(holes: &[Value]) {
    assert!(!holes.is_empty());
    for h in holes {
        assert_eq!(h["state"], "done", "{h}");
        assert_eq!(h["drill_count"], 1, "{h}");
        let f = h["clamp_force_robot1_n"].as_f64().unwrap();
        assert!((900.0..=1100.0).contains(&f), "{h}");
        assert!(h["rivet_energy_j"].as_f64().unwrap() > 0.0, "{h}");
    }
}

/// A `device-sim` on a free port and a cell in `dir` using it under the
/// block rule; the twin, the cell server's port and the config's path.
fn block_rule_cell(dir: &Path) -> (Proc, u16, PathBuf) {
    let (devices, modbus) = device_sim();
    let port = free_port();
    let config = cell_dir(
        dir,
        port,
        &format!("[devices]\nbackend = \"modbus\"\n\n[devices.modbus]\naddress = \"{modbus}\"\n"),
    );
    (devices, port, config)
}

#[test]
fn a_short_program_runs_to_the_end_over_modbus_and_is_journaled() {
    let dir = tempfile::tempdir().unwrap();
    let (_devices, port, config) = block_rule_cell(dir.path());
    let program = short_program(dir.path(), 3);
    let holes = run_to_the_end(dir.path(), &config, port, &program);
    assert!(holes.len() >= 2, "{holes:?}");
    assert_done_through_the_peer(&holes);
    // The same command again on the finished journal: nothing to do, said
    // in one line, exit 0, without waiting for robots.
    let o = Command::new(BIN)
        .args(["run", "--start", "--connect-timeout", "1", "--config"])
        .arg(&config)
        .arg("--program")
        .arg(&program)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(
        text.contains("every hole is finished") && text.contains("nothing to do"),
        "{text}"
    );
}

#[test]
fn a_short_program_runs_to_the_end_on_the_in_process_simulated_devices() {
    // `backend = "sim"`: the devices on a flat skin at the standoff, as
    // `tandem device-sim` serves them, without a Modbus peer.
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let config = cell_dir(
        dir.path(),
        port,
        "[devices]\nbackend = \"sim\"\n\n[devices.sim]\ninstant = true\n",
    );
    let program = short_program(dir.path(), 1);
    let holes = run_to_the_end(dir.path(), &config, port, &program);
    assert_eq!(holes.len(), 2, "{holes:?}");
    assert!(holes.iter().all(|h| h["state"] == "done"), "{holes:?}");
}

#[test]
fn a_short_program_runs_to_the_end_on_a_moved_cell() {
    // The panel 2 m further along the rails, the rails 0.3 m further apart,
    // robot 2's rail yawed 0.3 deg: planned, calibrated and drilled there.
    let dir = tempfile::tempdir().unwrap();
    let (_devices, modbus) = device_sim();
    let port = free_port();
    let config = cell_dir_in(
        dir.path(),
        port,
        &format!("[devices]\nbackend = \"modbus\"\n\n[devices.modbus]\naddress = \"{modbus}\"\n"),
        &moved_layout_tables(),
    );
    let program = short_program(dir.path(), 2);
    let holes = run_to_the_end(dir.path(), &config, port, &program);
    assert_eq!(holes.len(), 4, "{holes:?}");
    assert_done_through_the_peer(&holes);
    // The rail positions follow the panel: 2 m further along for robot 1.
    let e1: Vec<f64> = holes
        .iter()
        .map(|h| h["e1_robot1_mm"].as_f64().unwrap())
        .collect();
    assert!(e1.iter().all(|e| *e > 15500.0), "{e1:?}");
}

#[test]
fn a_plc_register_map_with_scaling_runs_the_program() {
    // The map template, with both feet's forces as i16 tenths of a newton
    // and the clamp commands as bits of one holding register.
    let o = Command::new(BIN)
        .args(["modbus-map", "--template"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let mut map = String::new();
    for line in String::from_utf8(o.stdout).unwrap().lines() {
        let name = line.split('"').nth(1).unwrap_or("");
        let line = match name {
            "foot1.force_set_n" | "foot2.force_set_n" => format!(
                "\"{name}\" = {{ table = \"holding\", address = {}, type = \"i16\", scale = 0.1, unit = \"N\" }}",
                if name.starts_with("foot1") {
                    1001
                } else {
                    1002
                }
            ),
            "foot1.force_n" | "foot2.force_n" => format!(
                "\"{name}\" = {{ table = \"input\", address = {}, type = \"i16\", scale = 0.1, unit = \"N\" }}",
                if name.starts_with("foot1") {
                    1001
                } else {
                    1002
                }
            ),
            "foot1.clamp" | "foot2.clamp" => format!(
                "\"{name}\" = {{ table = \"holding\", address = 1200, bit = {} }}",
                if name.starts_with("foot1") { 0 } else { 1 }
            ),
            _ => line.to_owned(),
        };
        map.push_str(&line);
        map.push('\n');
    }
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let modbus = format!("127.0.0.1:{}", free_port());
    let config = cell_dir(
        dir.path(),
        port,
        &format!(
            "[devices]\nbackend = \"modbus\"\n\n[devices.modbus]\naddress = \"{modbus}\"\n\n{map}"
        ),
    );
    // The twin serves the config's own map, where the config says.
    let (_devices, served) = device_sim_with(&["--config", config.to_str().unwrap()]);
    assert_eq!(served, modbus);
    let printed = Command::new(BIN)
        .args(["modbus-map", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let printed = String::from_utf8(printed.stdout).unwrap();
    assert!(
        printed.contains(
            "| `foot1.force_set_n` | f32 | holding (fn 16) | 1001 | 41002 |  | i16 | 0.1 | 0 | N |"
        ),
        "{printed}"
    );
    let program = short_program(dir.path(), 1);
    assert_done_through_the_peer(&run_to_the_end(dir.path(), &config, port, &program));
}

#[test]
fn check_reports_what_answers_and_moves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (_devices, port, config) = block_rule_cell(dir.path());
    // Robot 1 only: robot 2 is reported missing, exit code 1.
    let mut check = Command::new(BIN)
        .args(["run", "--check", "--connect-timeout", "3", "--config"])
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _r1 = robot_sim(port, 1, &dir.path().join("keys/robot1.key"));
    let status = wait(&mut check, Duration::from_secs(60));
    let mut stdout = String::new();
    use std::io::Read;
    check
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    assert_eq!(status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("ok   devices"), "{stdout}");
    assert!(stdout.contains("ok   robot 1"), "{stdout}");
    assert!(stdout.contains("FAIL robot 2"), "{stdout}");
    assert!(stdout.contains("(made by the first run)"), "{stdout}");
    // Nothing was created: no journal.
    assert!(!dir.path().join("journal.sqlite").exists());
}

#[test]
fn a_bad_config_is_refused_with_file_line_and_key_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let config = cell_dir(
        dir.path(),
        port,
        "[devices]\nbackend = \"modbus\"\n\n[devices.modbus]\naddress = \"127.0.0.1:1\"\n",
    );
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        text.replace("heartbeat_ms = 100", "heartbeat_ms = -5"),
    )
    .unwrap();
    let program = short_program(dir.path(), 1);
    // `run --start` exits 2; its standard error. Nothing started: no
    // journal was created.
    let refused = || {
        let o = Command::new(BIN)
            .args(["run", "--start", "--config"])
            .arg(&config)
            .arg("--program")
            .arg(&program)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        assert!(!dir.path().join("journal.sqlite").exists());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = refused();
    assert!(err.contains("cell.toml:"), "{err}");
    assert!(err.contains("heartbeat_ms"), "{err}");
    // Tracker guidance needs a tracker interface, which a real cell's run
    // does not have: refused before anything starts, naming the key.
    std::fs::write(
        &config,
        format!("{text}\n[process]\ntracker_guided = true\n"),
    )
    .unwrap();
    let err = refused();
    assert!(err.contains("tracker_guided"), "{err}");
    // A missing key file names the key.
    std::fs::write(&config, text.replace("keys/robot2.key", "keys/missing.key")).unwrap();
    let o = Command::new(BIN)
        .args(["run", "--check", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("key_file") && err.contains("missing.key"),
        "{err}"
    );
}

/// `run --check` on timing settings out of their ranges and on named files
/// without end: refused as bad input (exit 2), one line naming the key.
#[test]
fn run_check_refuses_timing_out_of_range_and_files_without_end() {
    let dir = tempfile::tempdir().unwrap();
    let config = cell_dir(dir.path(), free_port(), "[devices]\nbackend = \"sim\"\n");
    let text = std::fs::read_to_string(&config).unwrap();
    let check = |edited: String| {
        std::fs::write(&config, edited).unwrap();
        let started = std::time::Instant::now();
        let o = Command::new(BIN)
            .args(["run", "--check", "--config"])
            .arg(&config)
            .output()
            .unwrap();
        assert!(started.elapsed() < Duration::from_secs(30));
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        err
    };
    let cases = [
        (
            "heartbeat_ms = 100",
            "heartbeat_ms = 9223372036854775807\nlost_after_beats = 4294967295",
            "key server.heartbeat_ms: 9223372036854775807 ms is outside 5..=10000 ms",
        ),
        (
            "heartbeat_ms = 100",
            "heartbeat_ms = 1",
            "key server.heartbeat_ms: 1 ms",
        ),
        (
            "heartbeat_ms = 100",
            "heartbeat_ms = 100\nlost_after_beats = 4294967295",
            "key server.lost_after_beats: 4294967295",
        ),
        (
            "keys/robot1.key",
            "/dev/zero",
            "key robot[0].key_file: /dev/zero: larger than 4096 bytes",
        ),
        (
            "users.toml",
            "/dev/zero",
            "key cell.users: /dev/zero: larger than",
        ),
        (
            "calibration.json",
            "/dev/zero",
            "key cell.calibration: /dev/zero: larger than",
        ),
    ];
    for (old, new, says) in cases {
        let err = check(text.replace(old, new));
        assert!(err.contains(says), "{err}");
    }
    // Nothing was created.
    assert!(!dir.path().join("journal.sqlite").exists());
}

#[path = "support/lines.rs"]
mod lines;

#[test]
fn a_refused_robot_connection_is_reported_on_standard_error() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let (_devices, port, config) = block_rule_cell(dir.path());
    let program = short_program(dir.path(), 1);
    let (child, rx) = lines::spawn_reading_stderr(
        Command::new(BIN)
            .args(["run", "--start", "--connect-timeout", "20", "--config"])
            .arg(&config)
            .arg("--program")
            .arg(&program),
        "run: ",
    );
    let run = Proc(child);
    let server: std::net::SocketAddr = lines::first(&rx, Duration::from_secs(60), |l| {
        l.strip_prefix("tandem: robot server on ")
            .and_then(|a| a.trim().parse().ok())
    })
    .unwrap();
    assert_eq!(server.port(), port);
    // Someone who is not a configured robot: a hello for address code 9.
    let mut s = std::net::TcpStream::connect(server).unwrap();
    let mut link =
        comm::link::Link::new(comm::link::Encoding::Binary, comm::link::Side::Robot, 9, 0);
    let mut out = Vec::new();
    let nonce = proto::auth::nonce().unwrap();
    link.encode(0, &proto::Message::Hello { nonce }, &mut out)
        .unwrap();
    s.write_all(&out).unwrap();
    let line = lines::first(&rx, Duration::from_secs(20), |l| {
        l.contains("refused a connection from")
            .then(|| l.to_string())
    })
    .unwrap();
    assert!(line.contains("127.0.0.1:"), "{line}");
    assert!(line.contains("unknown address code 9"), "{line}");
    drop(run);
}

#[test]
fn jobs_are_chosen_at_the_hmi_and_each_panel_gets_its_journal() {
    let dir = tempfile::tempdir().unwrap();
    let (_devices, port, config) = block_rule_cell(dir.path());
    let hmi = format!("127.0.0.1:{}", free_port());
    let text = std::fs::read_to_string(&config).unwrap().replacen(
        "users = \"users.toml\"\n",
        &format!("users = \"users.toml\"\nhmi = \"{hmi}\"\n"),
        1,
    );
    std::fs::write(&config, text).unwrap();
    let programs = dir.path().join("programs");
    std::fs::create_dir_all(&programs).unwrap();
    std::fs::rename(short_program(dir.path(), 1), programs.join("wing.csv")).unwrap();
    std::fs::rename(short_program(dir.path(), 2), programs.join("flap.csv")).unwrap();
    std::fs::write(programs.join("notes.md"), "not a program").unwrap();
    let journals = dir.path().join("panels");
    let mut run = Proc(
        Command::new(BIN)
            .args(["run", "--json", "--connect-timeout", "30", "--config"])
            .arg(&config)
            .arg("--programs")
            .arg(&programs)
            .arg("--journals")
            .arg(&journals)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let _r1 = robot_sim(port, 1, &dir.path().join("keys/robot1.key"));
    let _r2 = robot_sim(port, 2, &dir.path().join("keys/robot2.key"));
    let limit = Duration::from_secs(120);
    let s = state_until(&hmi, limit, |s| {
        s["programs_offered"]
            .as_array()
            .is_some_and(|p| !p.is_empty())
    });
    assert_eq!(
        s["programs_offered"],
        serde_json::json!(["flap.csv", "wing.csv"])
    );
    assert_eq!(
        (s["state"].as_str(), s["program_loaded"].as_bool()),
        (Some("idle"), Some(false))
    );
    assert!(!journals.exists(), "nothing written before a job is chosen");

    let job = |cookie: &str, program: &str, serial: &str| {
        http(
            &hmi,
            "POST",
            "/api/job",
            cookie,
            Some(serde_json::json!({"program": program, "panel_serial": serial})),
        )
    };
    let (code, _) = job("", "wing.csv", "P-1");
    assert_eq!(code, 401, "a job needs a login");
    let (code, login) = http(
        &hmi,
        "POST",
        "/api/login",
        "",
        Some(serde_json::json!({"user": "ana", "password": "a long test password"})),
    );
    assert_eq!(code, 200, "{login}");
    let cookie = login["cookie"].as_str().unwrap().to_string();
    let command = |c: &str| {
        http(
            &hmi,
            "POST",
            "/api/command",
            &cookie,
            Some(serde_json::json!({ "command": c })),
        )
    };
    let (code, e) = command("start");
    assert_eq!(code, 409, "no job to start: {e}");
    assert!(
        e["error"].as_str().unwrap().contains("no job is loaded"),
        "{e}"
    );
    let (code, e) = job(&cookie, "wing.csv", "../P-1");
    assert_eq!(code, 422, "{e}");
    assert!(e["error"].as_str().unwrap().contains("character 1"), "{e}");
    let (code, e) = job(&cookie, "notes.md", "P-1");
    assert_eq!(code, 422, "{e}");

    // Panel P-1 with the wing program, to the end.
    let (code, r) = job(&cookie, "wing.csv", "P-1");
    assert_eq!(code, 200, "{r}");
    assert!(
        r["job"].as_str().unwrap().contains("wing.csv on panel P-1"),
        "{r}"
    );
    let (code, e) = job(&cookie, "flap.csv", "P-2");
    assert_eq!(code, 409, "a job is loaded: {e}");
    let s = state_until(&hmi, limit, |s| s["program_loaded"] == true);
    assert_eq!(s["panel_serial"], "P-1");
    assert!(s["holes"].as_array().unwrap().len() > 3);
    let (code, e) = command("start");
    assert_eq!(code, 200, "{e}");
    let s = state_until(&hmi, limit, |s| s["state"] == "finished");
    let summary = &s["summary"];
    assert_eq!(summary["outcome"], "finished", "{summary}");
    assert_eq!(
        summary["counts"]["done"], summary["counts"]["total"],
        "{summary}"
    );
    assert_eq!(summary["holes_worked"], 2, "{summary}");
    assert!(
        summary["cycle_s"]["mean"].as_f64().unwrap() > 0.0,
        "{summary}"
    );
    assert!(
        summary["master_position_mm"].is_null(),
        "a real cell knows no truth"
    );
    assert!(s["progress"].is_null(), "no estimate after the end");

    // The same panel again: nothing to do; another program on it: refused.
    let (code, e) = job(&cookie, "wing.csv", "P-1");
    assert_eq!(code, 409, "{e}");
    assert!(
        e["error"].as_str().unwrap().contains("nothing to do"),
        "{e}"
    );
    let (code, e) = job(&cookie, "flap.csv", "P-1");
    assert_eq!(code, 409, "{e}");
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("was planned from program wing.csv"),
        "{e}"
    );

    // Panel P-2 with the flap program: its own journal.
    let (code, r) = job(&cookie, "flap.csv", "P-2");
    assert_eq!(code, 200, "{r}");
    let s = state_until(&hmi, limit, |s| s["panel_serial"] == "P-2");
    assert!(
        s["summary"].is_null(),
        "the last run's summary goes with a new job"
    );
    let (code, e) = command("start");
    assert_eq!(code, 200, "{e}");
    let s = state_until(&hmi, limit, |s| s["state"] == "finished");
    assert_eq!(s["summary"]["holes_worked"], 4, "{}", s["summary"]);

    // An interrupt ends the cell: every job's report.
    let pid = run.0.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = wait(&mut run.0, Duration::from_secs(30));
    let mut stdout = String::new();
    use std::io::Read;
    run.0
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    assert!(status.success(), "{status:?} {stdout}");
    let all: Value = serde_json::from_str(&stdout).unwrap();
    let jobs = all["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 2, "{all}");
    assert_eq!(jobs[0]["panel_serial"], "P-1");
    assert_eq!(jobs[1]["panel_serial"], "P-2");
    for (serial, n) in [("P-1", 2), ("P-2", 4)] {
        let o = Command::new(BIN)
            .args(["journal", "--json", "--db"])
            .arg(journals.join(format!("{serial}.sqlite")))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let holes: Value = serde_json::from_slice(&o.stdout).unwrap();
        let holes = holes.as_array().unwrap();
        assert_eq!(holes.len(), n, "{serial}: {holes:?}");
        assert!(
            holes.iter().all(|h| h["state"] == "done"),
            "{serial}: {holes:?}"
        );
    }
}
