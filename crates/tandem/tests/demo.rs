//! `tandem demo` end to end on the twin, and its crash safety: the controller
//! killed with SIGKILL at random moments and resumed from its journal, with no
//! hole drilled twice and none lost.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

#[cfg(target_os = "linux")]
#[path = "support/lines.rs"]
mod lines;
#[path = "support/robots.rs"]
mod robots;

fn journal(dir: &std::path::Path) -> Vec<Value> {
    let o = Command::new(BIN)
        .args(["journal", "--json", "--db"])
        .arg(dir.join("journal.sqlite"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice::<Value>(&o.stdout)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

#[test]
fn demo_drills_every_hole_once_within_the_normal_limit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args(["demo", "--holes", "12", "--seed", "3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["holes_total"], 12);
    assert_eq!(report["holes_done"], 12);
    assert_eq!(report["holes_needing_inspection"], 0);
    assert!(report["role_switches"].as_u64().unwrap() >= 1);
    let n = report["normal_error_deg"]["max"].as_f64().unwrap();
    assert!(n < 0.5, "normal error {n} deg");
    // The whole chain's position error against the twin's truth
    // (calibration, referencing, robot accuracy, compliance and backlash,
    // repeatability, the skin's shape), both tools: on the full twin up to
    // 0.27 mm over 600 holes and five seeds (README).
    let p = report["position_error_mm"]["max"].as_f64().unwrap();
    assert!(p > 0.0 && p < 0.35, "position error {p} mm");
    let c = report["coaxiality_mm"]["max"].as_f64().unwrap();
    assert!(c > 0.0 && c < 0.35, "coaxiality {c} mm");
    // What the twin includes, and how far its robots are from their models.
    let sources = report["twin_errors"].as_array().unwrap();
    assert!(sources.len() >= 15, "{sources:?}");
    for s in sources {
        assert_eq!(s["enabled"], true, "{s}");
        assert!(!s["source"].as_str().unwrap().is_empty(), "{s}");
        assert!(!s["magnitude"].as_array().unwrap().is_empty(), "{s}");
    }
    for r in ["robot1", "robot2"] {
        let a = &report["absolute_error_mm"][r];
        let (mean, max) = (a["mean"].as_f64().unwrap(), a["max"].as_f64().unwrap());
        assert!(0.3 < mean && mean <= max && max < 5.0, "{r}: {a}");
    }
    assert!(report["cycle_s_mean"].as_f64().unwrap() > 10.0);
    // The normal corrections went over RSI (both robot-sims have an RSI
    // object): each robot made some, none without RSI.
    for r in ["robot1", "robot2"] {
        let f = &report["fine_corrections"][r];
        let n = |k: &str| f[k].as_u64().unwrap();
        assert!(n("rsi") > 0, "{r}: {f}");
        assert_eq!(n("eki_no_rsi"), 0, "{r}: {f}");
        assert!(n("rsi_cycles") >= n("rsi"), "{r}: {f}");
        assert!(f["rsi_ms_max"].as_f64().unwrap() > 0.0, "{r}: {f}");
    }
    // The README lists every key of the report.
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let listed = readme
        .split("`DIR/report.json` (")
        .nth(1)
        .and_then(|s| s.split("`DIR/program.csv`").next())
        .unwrap();
    for k in report.as_object().unwrap().keys() {
        assert!(
            listed.contains(&format!("`{k}`")),
            "README does not list report key {k}"
        );
    }
    for h in journal(&out) {
        assert_eq!(h["state"], "done", "{h}");
        assert_eq!(h["drill_count"], 1, "{h}");
    }
    assert!(out.join("calibration.json").is_file());
    assert!(out.join("position_error.png").is_file());
    // The same folder again without --resume is refused.
    let o = Command::new(BIN)
        .args(["demo", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    // Resuming the finished job: nothing to do, said in one line, exit 0,
    // the report left as it was.
    let report_before = std::fs::read(out.join("report.json")).unwrap();
    let o = Command::new(BIN)
        .args(["demo", "--resume"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.lines().count(), 1, "{text}");
    assert!(
        text.contains("every hole is finished (12 done") && text.contains("nothing to do"),
        "{text}"
    );
    assert_eq!(
        std::fs::read(out.join("report.json")).unwrap(),
        report_before
    );
}

/// Robot 2's RSI network down: its fine corrections over RSI end at the
/// controller's late limit (error 16), are made as EKI moves instead, and
/// after three failures in a row RSI is given up for the run; every hole
/// is still done, robot 1's corrections still over RSI.
#[test]
fn with_one_robots_rsi_down_its_fine_corrections_are_eki_moves() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args([
            "demo", "--holes", "8", "--seed", "5", "--inject", "rsi-down", "--json", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["holes_done"], 8, "{report}");
    let f = &report["fine_corrections"];
    let n = |r: &str, k: &str| f[r][k].as_u64().unwrap();
    assert!(n("robot1", "rsi") > 0, "{f}");
    let total = n("robot2", "eki_after_rsi_failed") + n("robot2", "eki_rsi_given_up");
    assert!(total > 0, "{f}");
    assert_eq!(n("robot2", "rsi"), 0, "{f}");
    assert_eq!(n("robot2", "eki_after_rsi_failed"), total.min(3), "{f}");
    let reasons = f["fallbacks"].as_array().unwrap();
    assert!(
        reasons.iter().any(|r| {
            let r = r.as_str().unwrap();
            r.starts_with("robot 2: robot error 16") && r.contains("late")
        }),
        "{f}"
    );
    if total > 3 {
        assert!(
            reasons.iter().any(|r| r
                .as_str()
                .unwrap()
                .contains("EKI moves for the rest of the run")),
            "{f}"
        );
    }
}

/// More holes than the panel has: refused naming how many it has, before
/// anything is written.
#[test]
fn more_holes_than_the_panel_has_is_refused_naming_its_count() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args(["demo", "--holes", "100000", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("error: --holes 100000: the panel has ")
            && err.contains("production holes"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!out.exists());
}

/// `--wait-start` says, on standard error, that the cell waits for an
/// operator's Start; an interrupt then ends the demo.
#[test]
fn wait_start_says_that_it_waits_for_start() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let (mut child, rx) = lines::spawn_reading_stderr(
        Command::new(BIN)
            .args(["demo", "--holes", "2", "--hmi", "127.0.0.1:0"])
            .args(["--wait-start", "--out"])
            .arg(&out),
        "demo: ",
    );
    let mut seen = Vec::new();
    let waiting = lines::first(&rx, Duration::from_secs(120), |line| {
        seen.push(line.to_string());
        line.contains("waiting for an operator's Start")
            .then_some(())
    });
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let _ = child.wait();
    assert!(waiting.is_ok(), "no waiting line; stderr: {seen:?}");
    assert!(
        seen.iter().any(|l| l.starts_with("HMI: http://")),
        "{seen:?}"
    );
}

#[test]
fn demo_on_a_moved_cell_description_holds_its_accuracy() {
    // `tandem config twin`, moved: the panel 2 m further along the rails,
    // robot 2's rail 0.3 m further away and yawed 0.3 deg.
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(BIN).args(["config", "twin"]).output().unwrap();
    assert!(o.status.success());
    let mut text = String::from_utf8(o.stdout).unwrap();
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
        assert!(text.contains(from), "the twin cell has no {from:?}");
        text = text.replacen(from, to, 1);
    }
    let config = dir.path().join("moved.toml");
    std::fs::write(&config, &text).unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args(["demo", "--holes", "8", "--seed", "5", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["holes_done"], 8);
    let p = report["position_error_mm"]["max"].as_f64().unwrap();
    assert!(p > 0.0 && p < 0.35, "position error {p} mm");
    // The rails follow the panel: robot 1 drills 2 m further along.
    let e1: Vec<f64> = journal(&out)
        .iter()
        .map(|h| h["e1_robot1_mm"].as_f64().unwrap())
        .collect();
    assert!(e1.iter().all(|e| *e > 15500.0), "{e1:?}");
    // A resume keeps the cell it started on, and a bad description is refused.
    let o = Command::new(BIN)
        .args(["demo", "--resume"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        text.replace("tool_length_mm = 600.0", "tool_length_mm = -1.0"),
    )
    .unwrap();
    let o = Command::new(BIN)
        .args(["demo", "--config"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("never"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.toml:") && err.contains("end_effector.tool_length_mm"),
        "{err}"
    );
    assert!(!dir.path().join("never").join("journal.sqlite").exists());
}

#[test]
fn killed_at_random_moments_and_resumed_no_hole_is_drilled_twice_or_lost() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut state = 0x5eedu64;
    let mut kills = 0;
    let mut attempts = 0;
    while kills < 20 && attempts < 60 {
        attempts += 1;
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let delay = Duration::from_millis(100 + (state >> 33) % 1900);
        let mut cmd = Command::new(BIN);
        // Moves at 40 times real time, so that a run lasts long enough to be
        // interrupted anywhere: referencing, moves, device steps, journal writes.
        cmd.args(["demo", "--speed", "40"])
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        if out.join("journal.sqlite").is_file() {
            cmd.arg("--resume").arg(&out);
        } else {
            cmd.args(["--holes", "190", "--seed", "5", "--out"])
                .arg(&out);
        }
        let mut child = cmd.spawn().unwrap();
        std::thread::sleep(delay);
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            kills += 1;
        }
        let _ = child.wait();
    }
    // Finish the job.
    let o = Command::new(BIN)
        .arg("demo")
        .arg("--resume")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let holes = journal(&out);
    assert_eq!(holes.len(), 190, "no hole lost from the plan");
    let mut inspection = 0;
    for h in &holes {
        let drills = h["drill_count"].as_u64().unwrap();
        assert!(drills <= 1, "hole drilled twice: {h}");
        match h["state"].as_str().unwrap() {
            "done" => assert_eq!(drills, 1, "{h}"),
            "needs_inspection" => inspection += 1,
            other => panic!("hole left {other}: {h}"),
        }
    }
    assert!(
        inspection <= kills,
        "{inspection} holes need inspection after {kills} kills"
    );
    assert!(kills >= 20, "only {kills} runs were killed mid-way");
}

/// Runs a demo with an injected fault: it must hold (exit 1, one line naming
/// the hole and the cause). Returns its folder (in the temporary one).
fn held_by(fault: &str, cause: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args([
            "demo", "--holes", "8", "--seed", "7", "--inject", fault, "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "{fault}: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    let last = err.trim().lines().last().unwrap_or_default().to_string();
    assert!(
        last.contains("held at hole") && last.contains(cause) && last.contains("--resume"),
        "{fault}: {err}"
    );
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert!(report["held"].as_str().unwrap().contains(cause));
    (dir, out)
}

/// [`held_by`], and a resume must finish the job.
fn fault_then_resume(fault: &str, cause: &str) -> Vec<Value> {
    let (_dir, out) = held_by(fault, cause);
    let o = Command::new(BIN)
        .args(["demo", "--resume"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{fault}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let holes = journal(&out);
    assert_eq!(holes.len(), 8);
    for h in &holes {
        assert!(h["drill_count"].as_u64().unwrap() <= 1, "{h}");
        assert!(
            h["state"] == "done" || h["state"] == "needs_inspection",
            "{h}"
        );
    }
    holes
}

fn count(holes: &[Value], state: &str) -> usize {
    holes.iter().filter(|h| h["state"] == state).count()
}

#[test]
fn a_spindle_jam_holds_the_cell_and_the_hole_needs_inspection() {
    let holes = fault_then_resume("spindle-jam@2", "spindle");
    assert_eq!(count(&holes, "needs_inspection"), 1);
    assert_eq!(count(&holes, "done"), 7);
}

#[test]
fn an_empty_feeder_after_drilling_sends_the_hole_to_inspection() {
    let holes = fault_then_resume("feeder-empty@1", "feeder");
    assert_eq!(count(&holes, "needs_inspection"), 1);
}

#[test]
fn a_lost_clamp_before_drilling_leaves_the_hole_to_be_drilled_on_resume() {
    let holes = fault_then_resume("clamp-lost@1", "clamp");
    assert_eq!(count(&holes, "done"), 8);
}

#[test]
fn a_robot_process_killed_mid_hole_holds_the_cell() {
    let holes = fault_then_resume("robot-lost@3", "lost");
    assert!(count(&holes, "done") >= 7);
}

#[test]
fn a_hole_redone_after_inspection_is_drilled_again_on_resume() {
    let (_dir, out) = held_by("spindle-jam@2", "spindle");
    let db = out.join("journal.sqlite");
    let id = {
        let mut j = journal::Journal::open(&db).unwrap();
        let id = j
            .holes()
            .unwrap()
            .into_iter()
            .find(|h| h.state == journal::HoleState::NeedsInspection)
            .unwrap()
            .id;
        let to = j
            .dispose(
                &id,
                journal::Disposition::Redo,
                "pilot hole only: drill it again",
                "ana (operator, hmi)",
            )
            .unwrap();
        assert_eq!(to, journal::HoleState::Planned);
        id
    };
    let holes = resume(&out);
    assert!(holes.iter().all(|h| h["state"] == "done"), "{holes:?}");
    let h = holes.iter().find(|h| h["id"] == id.as_str()).unwrap();
    assert_eq!(h["drill_count"], 1, "{h}");
    assert_eq!(h["disposition"], "redo");
    let j = journal::Journal::open_for_reading(&db).unwrap();
    let drills = j
        .steps(&id)
        .unwrap()
        .into_iter()
        .filter(|s| s.step == journal::Step::Drill && s.phase == journal::Phase::Begun)
        .count();
    assert_eq!(drills, 2, "the jammed drill and the one after the redo");
}

#[test]
fn a_bad_fault_spec_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(BIN)
        .args(["demo", "--inject", "meteor@1", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("meteor"));
}

/// Resumes the demo in `out`, which must succeed; its journal then.
fn resume(out: &std::path::Path) -> Vec<Value> {
    let o = Command::new(BIN)
        .args(["demo", "--resume"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    journal(out)
}

/// A demo of 40 holes at 5 times real time into `out` (long enough to be
/// interrupted), its standard error piped.
fn slow_demo(out: &std::path::Path) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.args([
        "demo", "--holes", "40", "--speed", "5", "--seed", "9", "--out",
    ])
    .arg(out)
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    cmd
}

#[test]
fn an_operator_interrupt_holds_the_cell_between_holes_and_resume_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let child = slow_demo(&out).spawn().unwrap();
    // Wait for the first hole to be done, then interrupt (SIGINT, as Ctrl-C).
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        assert!(std::time::Instant::now() < deadline, "no hole done in time");
        if out.join("journal.sqlite").is_file() {
            let o = Command::new(BIN)
                .args(["journal", "--json", "--db"])
                .arg(out.join("journal.sqlite"))
                .output()
                .unwrap();
            if o.status.success()
                && serde_json::from_slice::<Value>(&o.stdout)
                    .map(|v| {
                        v.as_array()
                            .is_some_and(|a| a.iter().any(|h| h["state"] == "done"))
                    })
                    .unwrap_or(false)
            {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("held by the operator") && err.contains("--resume"),
        "{err}"
    );
    let holes = journal(&out);
    assert!(
        count(&holes, "planned") > 0,
        "the interrupt came too late to test anything"
    );
    assert_eq!(
        count(&holes, "needs_inspection"),
        0,
        "a hold between holes leaves nothing half done"
    );
    assert_eq!(count(&resume(&out), "done"), 40);
}

/// A robot process of the demo's own that exits while the run goes on (as
/// it does when its address was taken by another connection) stops the
/// demo with an error naming it; its keys were for its user only; a resume
/// finishes the job.
#[cfg(target_os = "linux")]
#[test]
fn a_robot_process_that_exits_stops_the_demo_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let child = slow_demo(&out).env("TMPDIR", tmp.path()).spawn().unwrap();
    let found = robots::wait_for_robots(child.id(), 2);
    for r in &found {
        let key = r.key.as_ref().unwrap();
        assert_eq!(robots::mode(key.parent().unwrap()), 0o700);
        assert_eq!(robots::mode(key), 0o600);
    }
    // Into the holes (moves at 5 times real time take seconds each).
    std::thread::sleep(Duration::from_millis(1500));
    robots::kill(found[0].pid);
    let (code, err) = robots::finish(child);
    assert_eq!(code, Some(1), "{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(
        last.contains("robot 1: its robot-sim process exited (signal: 9 (SIGKILL))"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "the key folder is removed"
    );
    let holes = resume(&out);
    assert_eq!(holes.len(), 40);
    for h in &holes {
        assert!(h["drill_count"].as_u64().unwrap() <= 1, "{h}");
    }
}

/// Ctrl-C at the terminal interrupts the whole process group: the demo
/// holds the cell as for an operator's interrupt, and its robot processes,
/// in a group of their own, are not hit by it (no robot-exit error).
#[cfg(target_os = "linux")]
#[test]
fn an_interrupt_of_the_process_group_holds_the_demo_not_its_robots() {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let child = slow_demo(&out).process_group(0).spawn().unwrap();
    robots::wait_for_robots(child.id(), 2);
    std::thread::sleep(Duration::from_millis(1500));
    let st = Command::new("kill")
        .args(["-INT", "--", &format!("-{}", child.id())])
        .status()
        .unwrap();
    assert!(st.success());
    let (code, err) = robots::finish(child);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("held by the operator") && err.contains("--resume"),
        "{err}"
    );
    assert!(!err.contains("robot-sim process exited"), "{err}");
}

/// Copies the files of the demo folder `from` into a new folder `to`, the
/// SQLite shared-memory index left out (as a copy by hand would).
fn copy_run(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if e.file_type().unwrap().is_file() && !name.to_string_lossy().ends_with("-shm") {
            std::fs::copy(e.path(), to.join(&name)).unwrap();
        }
    }
}

/// Runs a demo until it has done three holes and kills it (SIGKILL): the
/// journal's recent history is then in `journal.sqlite-wal` only.
fn killed_after_three_holes(out: &std::path::Path) {
    let mut child = Command::new(BIN)
        .args([
            "demo", "--holes", "30", "--speed", "40", "--seed", "5", "--out",
        ])
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let db = out.join("journal.sqlite");
    let deadline = std::time::Instant::now() + Duration::from_secs(180);
    loop {
        assert!(
            std::time::Instant::now() < deadline,
            "the demo did not do three holes"
        );
        assert!(child.try_wait().unwrap().is_none(), "the demo ended early");
        let done = journal::Journal::open_for_reading(&db)
            .and_then(|j| j.holes())
            .map(|h| {
                h.iter()
                    .filter(|h| h.state == journal::HoleState::Done)
                    .count()
            })
            .unwrap_or(0);
        if done >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn a_journal_with_its_history_lost_or_damaged_is_refused_and_nothing_is_drilled_again() {
    let dir = tempfile::tempdir().unwrap();
    let killed = dir.path().join("killed");
    killed_after_three_holes(&killed);
    assert!(
        std::fs::metadata(killed.join("journal.sqlite-wal"))
            .unwrap()
            .len()
            > 0,
        "no history in the WAL"
    );

    // Each way of losing or damaging the history, on its own copy.
    type Damage = fn(&std::path::Path);
    let cases: [(&str, Damage); 4] = [
        ("wal-deleted", |d| {
            std::fs::remove_file(d.join("journal.sqlite-wal")).unwrap()
        }),
        ("wal-truncated", |d| {
            let wal = d.join("journal.sqlite-wal");
            let len = std::fs::metadata(&wal).unwrap().len();
            std::fs::OpenOptions::new()
                .write(true)
                .open(&wal)
                .unwrap()
                .set_len(len / 2)
                .unwrap();
        }),
        ("wal-flipped", |d| {
            let wal = d.join("journal.sqlite-wal");
            let mut bytes = std::fs::read(&wal).unwrap();
            let mid = bytes.len() / 2;
            for b in &mut bytes[mid..mid + 8] {
                *b = !*b;
            }
            std::fs::write(&wal, &bytes).unwrap();
        }),
        ("page-flipped", |d| {
            // Closed cleanly first (the WAL checkpointed into the main
            // file), then eight bytes of every page but the first flipped.
            let db = d.join("journal.sqlite");
            drop(journal::Journal::open(&db).unwrap());
            assert!(!d.join("journal.sqlite-wal").exists());
            let mut bytes = std::fs::read(&db).unwrap();
            let page = u16::from_be_bytes([bytes[16], bytes[17]]) as usize;
            for p in 1..bytes.len() / page {
                for b in &mut bytes[p * page..p * page + 8] {
                    *b = !*b;
                }
            }
            std::fs::write(&db, &bytes).unwrap();
        }),
    ];
    for (name, damage) in cases {
        let run = dir.path().join(name);
        copy_run(&killed, &run);
        damage(&run);
        let db = run.join("journal.sqlite");
        let seal = std::fs::read(run.join("journal.sqlite.seal")).unwrap();
        let main = std::fs::read(&db).unwrap();
        for args in [
            vec![
                "demo".into(),
                "--resume".into(),
                run.clone().into_os_string(),
            ],
            vec!["journal".into(), "--db".into(), db.clone().into_os_string()],
        ] {
            let o = Command::new(BIN).args(&args).output().unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{name} {args:?}: {err}");
            assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
            assert!(
                err.contains(&db.display().to_string()) && err.contains("refusing"),
                "{name}: {err}"
            );
        }
        // Refused before anything ran: the journal and its seal as they were.
        assert_eq!(
            std::fs::read(run.join("journal.sqlite.seal")).unwrap(),
            seal
        );
        assert_eq!(std::fs::read(&db).unwrap(), main, "{name}");
    }

    // The killed journal itself, whole, resumes: no hole drilled twice.
    let o = Command::new(BIN)
        .args(["demo", "--resume"])
        .arg(&killed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let holes = journal(&killed);
    assert_eq!(holes.len(), 30);
    assert!(
        holes
            .iter()
            .all(|h| h["drill_count"].as_u64().unwrap() <= 1)
    );
}

#[test]
fn demo_json_prints_the_report_it_writes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Command::new(BIN)
        .args(["demo", "--holes", "2", "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let printed: Value = serde_json::from_slice(&o.stdout).unwrap();
    let written: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(printed, written);
    assert_eq!(printed["holes_done"], 2);
    // Once finished, a resume says so in JSON too.
    let o = Command::new(BIN)
        .args(["demo", "--json", "--resume"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        again["nothing_to_do"]
            .as_str()
            .unwrap()
            .contains("nothing to do"),
        "{again}"
    );
}
