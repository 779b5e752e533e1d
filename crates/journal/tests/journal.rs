//! Tests of the hole journal: the life of a hole, the transition rules,
//! reopening, recovery, schema versions, corrupt files, and crash safety
//! with a real writer process killed by SIGKILL.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use journal::{
    Disposition, HOLE_COLUMNS, HoleState, Journal, JournalError, Measurements, Phase, PlannedRow,
    RobotId, Step, to_csv,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// The environment variable that turns the test binary into the crash-test
/// writer (its value is the journal path).
const CHILD_ENV: &str = "TANDEM_JOURNAL_CHILD";
/// Holes in the crash-test plan (more than the child can reach).
const CHILD_HOLES: i64 = 3000;

fn plan(n: i64) -> Vec<PlannedRow> {
    (0..n)
        .map(|i| PlannedRow {
            id: format!("H{i:05}"),
            seq: i,
            master: if i % 2 == 0 {
                RobotId::One
            } else {
                RobotId::Two
            },
            e1_mm: [100.0 + i as f64, 2500.5 - i as f64],
            fastener: "NAS1097AD5".into(),
            stack_mm: 3.2,
        })
        .collect()
}

fn new_journal(dir: &tempfile::TempDir, n: i64) -> Journal {
    let mut j = Journal::open(&dir.path().join("journal.sqlite")).unwrap();
    j.plan_holes(&plan(n)).unwrap();
    j
}

fn measurements(step: Step) -> Measurements {
    let mut m = Measurements::default();
    match step {
        Step::Approach => {
            m.e1_robot1_mm = Some(100.25);
            m.e1_robot2_mm = Some(2500.75);
        }
        Step::Reference => m.corrected = Some([10.0, 20.5, -0.25]),
        Step::FootChange => {}
        Step::Normal => {
            m.normal = Some([0.0, 0.0, 1.0]);
            m.normal_deviation_deg = Some(0.4);
        }
        Step::Clamp => {
            m.clamp_force_robot1_n = Some(1500.0);
            m.clamp_force_robot2_n = Some(1490.5);
            m.stack_mm = Some(3.21);
        }
        Step::Drill => {
            m.drill_depth_mm = Some(3.4);
            m.tool_serial = Some("DRL-0042".into());
            m.truth_coaxiality_mm = Some(0.0625);
        }
        Step::Countersink => m.countersink_depth_mm = Some(0.9),
        Step::Insert => m.fastener = Some("NAS1097AD5".into()),
        Step::Rivet => {
            m.rivet_energy_j = Some(12.5);
            m.head_serial = Some("HEAD-7".into());
        }
        Step::Unclamp => {}
    }
    m
}

fn run_steps(j: &mut Journal, id: &str, steps: &[Step]) {
    for &s in steps {
        j.begin_step(id, s, &json!({ "cmd": s.as_str() })).unwrap();
        j.finish_step(id, s, &measurements(s)).unwrap();
    }
}

fn expect_illegal(r: Result<(), JournalError>, needle: &str) -> String {
    match r {
        Err(e @ JournalError::IllegalTransition { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains(needle),
                "message {msg:?} should mention {needle:?}"
            );
            msg
        }
        other => panic!("expected an illegal transition mentioning {needle:?}, got {other:?}"),
    }
}

#[test]
fn full_life_of_a_hole() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 3);
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00000"));
    run_steps(&mut j, "H00000", &Step::ALL);
    j.complete_hole("H00000", "ok").unwrap();
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00001"));

    let h = j.hole("H00000").unwrap();
    assert_eq!(h.state, HoleState::Done);
    assert_eq!(h.drill_count, 1);
    assert_eq!(h.master, RobotId::One);
    assert_eq!(h.e1_robot1_mm, Some(100.25));
    assert_eq!(h.corrected_y, Some(20.5));
    assert_eq!(h.normal_z, Some(1.0));
    assert_eq!(h.clamp_force_robot2_n, Some(1490.5));
    assert_eq!(h.stack_mm, Some(3.21));
    assert_eq!(h.drill_depth_mm, Some(3.4));
    assert_eq!(h.countersink_depth_mm, Some(0.9));
    assert_eq!(h.rivet_energy_j, Some(12.5));
    assert_eq!(h.tool_serial.as_deref(), Some("DRL-0042"));
    assert_eq!(h.head_serial.as_deref(), Some("HEAD-7"));
    assert_eq!(h.truth_coaxiality_mm, Some(0.0625));
    assert_eq!(h.result.as_deref(), Some("ok"));
    assert!(h.started_at.is_some() && h.finished_at.is_some());
    assert!(h.started_at <= h.finished_at);

    let steps = j.steps("H00000").unwrap();
    assert_eq!(steps.len(), 2 * Step::ALL.len());
    for (i, s) in steps.iter().enumerate() {
        assert_eq!(s.step, Step::ALL[i / 2]);
        assert_eq!(
            s.phase,
            if i % 2 == 0 {
                Phase::Begun
            } else {
                Phase::Done
            }
        );
    }
    assert!(
        steps
            .windows(2)
            .all(|w| w[0].seq < w[1].seq && w[0].at <= w[1].at)
    );
    assert_eq!(steps[0].detail, json!({ "cmd": "approach" }));
    assert_eq!(steps[17].detail["rivet_energy_j"], json!(12.5));

    let records = j.holes().unwrap();
    assert_eq!(records.len(), 3);
    let v = serde_json::to_value(&records).unwrap();
    assert_eq!(v[0]["id"], "H00000");
    assert_eq!(v[0]["state"], "done");
    assert_eq!(v[0]["drill_count"], 1);
    assert_eq!(v[1]["state"], "planned");
    assert_eq!(v[1]["drill_count"], 0);
    assert_eq!(v[0].as_object().unwrap().len(), HOLE_COLUMNS.len());

    let csv = to_csv(&records);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0], HOLE_COLUMNS.join(","));
    assert!(lines[1].starts_with("H00000,0,done,1,100.25,2500.75,"));
    assert_eq!(lines[1].split(',').count(), HOLE_COLUMNS.len());
}

#[test]
fn csv_quotes_text() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 1);
    j.skip_hole("H00000", "burr, \"edge\" too close").unwrap();
    let csv = to_csv(&j.holes().unwrap());
    assert!(csv.contains(",\"burr, \"\"edge\"\" too close\","), "{csv}");
}

#[test]
fn illegal_transitions_are_refused_without_writing() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 4);
    let d = json!({});

    assert!(
        matches!(j.begin_step("NOPE", Step::Drill, &d), Err(JournalError::UnknownHole(id)) if id == "NOPE")
    );
    expect_illegal(
        j.finish_step("H00000", Step::Drill, &Measurements::default()),
        "not in_progress",
    );
    expect_illegal(
        j.begin_step("H00000", Step::Rivet, &d),
        "drill step is not done",
    );
    expect_illegal(j.complete_hole("H00000", "ok"), "not in_progress");

    j.begin_step("H00000", Step::Approach, &d).unwrap();
    expect_illegal(
        j.begin_step("H00000", Step::Clamp, &d),
        "approach is still open",
    );
    expect_illegal(
        j.finish_step("H00000", Step::Clamp, &Measurements::default()),
        "open step is approach",
    );
    let nan = Measurements {
        stack_mm: Some(f64::NAN),
        ..Default::default()
    };
    assert!(matches!(
        j.finish_step("H00000", Step::Approach, &nan),
        Err(JournalError::InvalidValue(_))
    ));
    j.finish_step("H00000", Step::Approach, &Measurements::default())
        .unwrap();
    run_steps(&mut j, "H00000", &[Step::Clamp, Step::Drill]);
    expect_illegal(
        j.begin_step("H00000", Step::Drill, &d),
        "never drilled twice",
    );
    expect_illegal(
        j.begin_step("H00000", Step::Approach, &d),
        "drilling has begun",
    );
    expect_illegal(
        j.begin_step("H00000", Step::Rivet, &d),
        "insert step is not done",
    );
    expect_illegal(j.complete_hole("H00000", "ok"), "rivet step is not done");
    expect_illegal(j.skip_hole("H00000", "x"), "drilling has begun");
    run_steps(&mut j, "H00000", &[Step::Insert]);
    expect_illegal(
        j.begin_step("H00000", Step::Countersink, &d),
        "insert has already begun",
    );
    run_steps(&mut j, "H00000", &[Step::Rivet, Step::Unclamp]);
    expect_illegal(
        j.begin_step("H00000", Step::Rivet, &d),
        "unclamped after drilling",
    );
    j.complete_hole("H00000", "ok").unwrap();

    let before = j.steps("H00000").unwrap().len();
    let msg = expect_illegal(j.begin_step("H00000", Step::Drill, &d), "the hole is done");
    assert!(
        msg.contains("H00000") && msg.contains("begin drill"),
        "{msg}"
    );
    expect_illegal(j.complete_hole("H00000", "again"), "the hole is done");
    expect_illegal(j.skip_hole("H00000", "x"), "the hole is done");
    assert_eq!(
        j.steps("H00000").unwrap().len(),
        before,
        "a refused call wrote nothing"
    );
    assert_eq!(j.hole("H00000").unwrap().drill_count, 1);

    // A failed drill: needs inspection, never drilled again.
    run_steps(&mut j, "H00001", &[Step::Approach, Step::Clamp]);
    j.begin_step("H00001", Step::Drill, &d).unwrap();
    j.fail_step("H00001", Step::Drill, "spindle stall").unwrap();
    assert_eq!(j.hole("H00001").unwrap().state, HoleState::NeedsInspection);
    expect_illegal(j.begin_step("H00001", Step::Drill, &d), "needs_inspection");
    expect_illegal(
        j.fail_step("H00001", Step::Drill, "again"),
        "not in_progress",
    );

    // A failed pre-drill step: back to planned, retryable or skippable.
    j.begin_step("H00002", Step::Normal, &d).unwrap();
    j.fail_step("H00002", Step::Normal, "deviation 4.1 deg")
        .unwrap();
    assert_eq!(j.hole("H00002").unwrap().state, HoleState::Planned);
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00002"));
    j.skip_hole("H00002", "normal out of tolerance").unwrap();
    expect_illegal(j.begin_step("H00002", Step::Approach, &d), "skipped");
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00003"));

    assert!(matches!(
        j.set_meta("journal.plan", "x"),
        Err(JournalError::ReservedKey(_))
    ));
}

#[test]
fn drill_count_increments_on_begin() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 1);
    run_steps(&mut j, "H00000", &[Step::Approach, Step::Clamp]);
    assert_eq!(j.hole("H00000").unwrap().drill_count, 0);
    j.begin_step("H00000", Step::Drill, &json!({ "feed": 0.05 }))
        .unwrap();
    let h = j.hole("H00000").unwrap();
    assert_eq!(h.drill_count, 1);
    assert_eq!(h.state, HoleState::InProgress);
}

#[test]
fn plan_is_checked_against_the_journal() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 3);
    j.plan_holes(&plan(3)).unwrap();
    let mut other = plan(3);
    other[1].seq = 7;
    let e = j.plan_holes(&other).unwrap_err();
    assert!(matches!(e, JournalError::PlanMismatch(_)));
    assert!(
        e.to_string().contains("H00001") && e.to_string().contains("seq"),
        "{e}"
    );
    let e = j.plan_holes(&plan(4)).unwrap_err().to_string();
    assert!(
        e.contains("H00003") && e.contains("not in the journal"),
        "{e}"
    );
    let e = j.plan_holes(&plan(2)).unwrap_err().to_string();
    assert!(
        e.contains("H00002") && e.contains("not in the new plan"),
        "{e}"
    );
    // Measured values do not make the plan look different.
    run_steps(&mut j, "H00000", &[Step::Approach, Step::Clamp]);
    j.plan_holes(&plan(3)).unwrap();

    let mut dup = plan(2);
    dup[1].id = dup[0].id.clone();
    let fresh = tempfile::tempdir().unwrap();
    let mut k = Journal::open(&fresh.path().join("j.sqlite")).unwrap();
    assert!(matches!(
        k.plan_holes(&dup),
        Err(JournalError::InvalidPlan(_))
    ));
    assert!(
        k.holes().unwrap().is_empty(),
        "an invalid plan writes nothing"
    );
}

#[test]
fn second_open_sees_everything() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("journal.sqlite");
    let before;
    let steps_before;
    {
        let mut j = Journal::open(&path).unwrap();
        j.plan_holes(&plan(5)).unwrap();
        j.set_meta("program_source", "panel_a.csv").unwrap();
        j.set_meta("seed", "42").unwrap();
        j.set_meta("seed", "43").unwrap();
        run_steps(&mut j, "H00000", &Step::ALL);
        j.complete_hole("H00000", "ok").unwrap();
        run_steps(&mut j, "H00001", &[Step::Approach]);
        before = j.holes().unwrap();
        steps_before = j.steps("H00000").unwrap();
    }
    let j = Journal::open(&path).unwrap();
    assert_eq!(j.holes().unwrap(), before);
    assert_eq!(j.steps("H00000").unwrap(), steps_before);
    assert_eq!(
        j.get_meta("program_source").unwrap().as_deref(),
        Some("panel_a.csv")
    );
    assert_eq!(j.get_meta("seed").unwrap().as_deref(), Some("43"));
    assert_eq!(j.get_meta("absent").unwrap(), None);
    assert_eq!(j.integrity_check().unwrap(), vec!["ok".to_string()]);
}

#[test]
fn recover_classifies_holes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("journal.sqlite");
    {
        let mut j = Journal::open(&path).unwrap();
        j.plan_holes(&plan(6)).unwrap();
        // H0: done.
        run_steps(&mut j, "H00000", &Step::ALL);
        j.complete_hole("H00000", "ok").unwrap();
        // H1: drill begun, crash while drilling.
        run_steps(
            &mut j,
            "H00001",
            &[Step::Approach, Step::Normal, Step::Clamp],
        );
        j.begin_step("H00001", Step::Drill, &json!({})).unwrap();
        // H2: approach only.
        run_steps(&mut j, "H00002", &[Step::Approach]);
        // H3: riveted but never completed.
        run_steps(
            &mut j,
            "H00003",
            &[
                Step::Approach,
                Step::Clamp,
                Step::Drill,
                Step::Insert,
                Step::Rivet,
            ],
        );
        // H4: clamp open at the crash.
        run_steps(&mut j, "H00004", &[Step::Approach]);
        j.begin_step("H00004", Step::Clamp, &json!({})).unwrap();
        // H5: untouched. The journal is dropped without any clean-up: a crash.
    }
    let mut j = Journal::open(&path).unwrap();
    let r = j.recover().unwrap();
    assert_eq!(r.needs_inspection, vec!["H00001", "H00003"]);
    assert_eq!(r.replanned, vec!["H00002", "H00004"]);
    assert_eq!(
        r.interrupted,
        vec![
            ("H00001".to_string(), Step::Drill),
            ("H00004".to_string(), Step::Clamp)
        ]
    );
    let state = |j: &Journal, id: &str| j.hole(id).unwrap().state;
    assert_eq!(state(&j, "H00000"), HoleState::Done);
    assert_eq!(state(&j, "H00001"), HoleState::NeedsInspection);
    assert_eq!(state(&j, "H00002"), HoleState::Planned);
    assert_eq!(state(&j, "H00003"), HoleState::NeedsInspection);
    assert_eq!(state(&j, "H00004"), HoleState::Planned);
    assert_eq!(state(&j, "H00005"), HoleState::Planned);
    let last = j.steps("H00001").unwrap().pop().unwrap();
    assert_eq!((last.step, last.phase), (Step::Drill, Phase::Failed));
    assert!(
        last.detail["reason"]
            .as_str()
            .unwrap()
            .contains("interrupted")
    );

    // Never drilled again automatically; replanned holes restart cleanly.
    expect_illegal(
        j.begin_step("H00001", Step::Drill, &json!({})),
        "needs_inspection",
    );
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00002"));
    run_steps(&mut j, "H00002", &Step::ALL);
    j.complete_hole("H00002", "ok").unwrap();

    // Idempotent.
    let again = j.recover().unwrap();
    assert!(
        again.needs_inspection.is_empty()
            && again.replanned.is_empty()
            && again.interrupted.is_empty()
    );
}

#[test]
fn refuses_a_newer_schema() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("journal.sqlite");
    drop(new_journal(&dir, 2));
    // The last connection closed: the WAL is checkpointed into the main file,
    // whose header holds user_version (big-endian u32 at byte 60).
    let mut bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..16], b"SQLite format 3\0");
    let ours = journal::SCHEMA_VERSION as u32;
    assert_eq!(&bytes[60..64], &ours.to_be_bytes());
    bytes[60..64].copy_from_slice(&(ours + 1).to_be_bytes());
    std::fs::write(&path, &bytes).unwrap();
    match Journal::open(&path) {
        Err(
            e @ JournalError::NewerSchema {
                found, supported, ..
            },
        ) => {
            assert_eq!((found, supported), (ours as i64 + 1, ours as i64));
            assert!(e.to_string().contains("newer"), "{e}");
        }
        other => panic!("expected NewerSchema, got {other:?}"),
    }
}

#[test]
fn corrupt_files_give_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for i in 0..24 {
        let path = dir.path().join(format!("corrupt{i}.sqlite"));
        let len = rng.random_range(1..16384);
        let mut bytes = vec![0u8; len];
        rng.fill_bytes(&mut bytes);
        std::fs::write(&path, &bytes).unwrap();
        let r = Journal::open(&path);
        assert!(r.is_err(), "{len} random bytes opened as a journal");
    }
    // A real journal with its pages overwritten past the header.
    let path = dir.path().join("journal.sqlite");
    drop(new_journal(&dir, 50));
    let mut bytes = std::fs::read(&path).unwrap();
    for b in bytes.iter_mut().skip(100) {
        *b = rng.random();
    }
    std::fs::write(&path, &bytes).unwrap();
    if let Ok(j) = Journal::open(&path) {
        let holes = j.holes();
        let check = j.integrity_check();
        assert!(
            holes.is_err() || check.map(|c| c != ["ok"]).unwrap_or(true),
            "damage went unnoticed"
        );
    }
    // A directory that does not exist.
    assert!(matches!(
        Journal::open(&dir.path().join("no/such/dir/j.sqlite")),
        Err(JournalError::Open { .. })
    ));
}

/// Not a test on its own: with [`CHILD_ENV`] set, the crash-test writer that
/// runs holes as fast as it can and prints each committed step.
#[test]
fn crash_child_writer() {
    let Some(path) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    // libtest has printed "test crash_child_writer ... " without a newline.
    writeln!(out).unwrap();
    let mut say = |line: String| {
        writeln!(out, "J {line}").unwrap();
        out.flush().unwrap();
    };
    let run = |say: &mut dyn FnMut(String)| -> Result<(), JournalError> {
        let mut j = Journal::open(Path::new(&path))?;
        j.recover()?;
        j.plan_holes(&plan(CHILD_HOLES))?;
        say("R".into());
        while let Some(id) = j.next_hole()? {
            let seq: i64 = id[1..].parse().unwrap();
            for step in Step::ALL {
                j.begin_step(&id, step, &json!({ "seq": seq }))?;
                say(format!("B {id} {step}"));
                if seq % 10 == 3 && step == Step::Normal {
                    j.fail_step(&id, step, "normal out of tolerance")?;
                    say(format!("F {id} {step}"));
                    j.skip_hole(&id, "normal out of tolerance")?;
                    say(format!("S {id}"));
                    break;
                }
                j.finish_step(&id, step, &measurements(step))?;
                say(format!("D {id} {step}"));
            }
            if j.hole(&id)?.state == HoleState::InProgress {
                j.complete_hole(&id, "ok")?;
                say(format!("C {id}"));
            }
        }
        say("END".into());
        Ok(())
    };
    if let Err(e) = run(&mut say) {
        say(format!("E {e}"));
        std::process::exit(3);
    }
}

/// What the child reported, over every run.
#[derive(Default)]
struct Reported {
    begun: BTreeSet<(String, String)>,
    done: BTreeSet<(String, String)>,
    completed: BTreeSet<String>,
    skipped: BTreeSet<String>,
}

#[test]
fn crash_safety_under_sigkill() {
    if std::env::var_os(CHILD_ENV).is_some() {
        return;
    }
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("journal.sqlite");
    let exe = std::env::current_exe().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut rep = Reported::default();
    let mut total_lines = 0usize;
    let mut mid_hole_kills = 0usize;

    for round in 0..20 {
        let mut child = Command::new(&exe)
            .args([
                "crash_child_writer",
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, &path)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel::<String>();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut lines = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let line = rx.recv_timeout(deadline.saturating_duration_since(Instant::now()));
            let Ok(line) = line else {
                let _ = child.kill();
                panic!("round {round}: the writer never became ready");
            };
            let ready = line == "J R";
            lines.push(line);
            if ready {
                break;
            }
        }
        // Long enough for a few sealed commits (each synced three times) on a
        // loaded machine, short enough to land mid-hole.
        std::thread::sleep(Duration::from_millis(rng.random_range(2..1500)));
        child.kill().unwrap();
        let status = child.wait().unwrap();
        reader.join().unwrap();
        lines.extend(rx.try_iter());
        total_lines += lines.len();

        for line in &lines {
            let words: Vec<&str> = line.split(' ').collect();
            match words.as_slice() {
                ["J", "E", ..] => panic!("round {round}: the writer failed: {line}"),
                ["J", "B", id, step] => {
                    rep.begun.insert((id.to_string(), step.to_string()));
                }
                ["J", "D", id, step] => {
                    rep.done.insert((id.to_string(), step.to_string()));
                }
                ["J", "C", id] => {
                    rep.completed.insert(id.to_string());
                }
                ["J", "S", id] => {
                    rep.skipped.insert(id.to_string());
                }
                _ => {}
            }
        }
        assert!(
            !status.success() || lines.iter().any(|l| l == "J END"),
            "round {round}: {status}"
        );

        let mut j = Journal::open(&path).unwrap();
        let r = j.recover().unwrap();
        if !(r.needs_inspection.is_empty() && r.replanned.is_empty()) {
            mid_hole_kills += 1;
        }
        check_invariants(&j, &rep, round);
    }
    assert!(
        rep.completed.len() >= 3,
        "the writer completed only {} holes",
        rep.completed.len()
    );
    assert!(
        mid_hole_kills >= 10,
        "only {mid_hole_kills} of 20 kills landed in the middle of a hole"
    );
    eprintln!(
        "crash test: 20 kills ({mid_hole_kills} mid-hole), {} lines, {} holes completed, {} skipped, {:.1} s",
        total_lines,
        rep.completed.len(),
        rep.skipped.len(),
        started.elapsed().as_secs_f64()
    );
}

fn check_invariants(j: &Journal, rep: &Reported, round: usize) {
    assert_eq!(
        j.integrity_check().unwrap(),
        vec!["ok".to_string()],
        "round {round}"
    );
    let holes: BTreeMap<String, _> = j
        .holes()
        .unwrap()
        .into_iter()
        .map(|h| (h.id.clone(), h))
        .collect();
    assert_eq!(
        holes.len() as i64,
        CHILD_HOLES,
        "round {round}: the plan is whole"
    );
    for h in holes.values() {
        assert!(
            h.drill_count <= 1,
            "round {round}: {} drilled {} times",
            h.id,
            h.drill_count
        );
        assert_ne!(
            h.state,
            HoleState::InProgress,
            "round {round}: {} still in progress after recover",
            h.id
        );
        if h.state == HoleState::Planned {
            assert_eq!(
                h.drill_count, 0,
                "round {round}: planned hole {} was drilled",
                h.id
            );
        }
    }
    for id in &rep.completed {
        assert_eq!(
            holes[id].state,
            HoleState::Done,
            "round {round}: {id} reported done"
        );
    }
    for id in &rep.skipped {
        assert_eq!(
            holes[id].state,
            HoleState::Skipped,
            "round {round}: {id} reported skipped"
        );
    }
    let touched: BTreeSet<&String> = rep.begun.iter().map(|(id, _)| id).collect();
    for id in touched {
        let log = j.steps(id).unwrap();
        let has = |step: &str, phase: Phase| {
            log.iter()
                .any(|s| s.step.as_str() == step && s.phase == phase)
        };
        for (_, step) in rep
            .begun
            .range((id.clone(), String::new())..)
            .take_while(|(i, _)| i == id)
        {
            assert!(
                has(step, Phase::Begun),
                "round {round}: {id} {step} begun was reported but lost"
            );
        }
        for (_, step) in rep
            .done
            .range((id.clone(), String::new())..)
            .take_while(|(i, _)| i == id)
        {
            assert!(
                has(step, Phase::Done),
                "round {round}: {id} {step} done was reported but lost"
            );
        }
        let h = &holes[id];
        let drill_begun = rep.begun.contains(&(id.clone(), "drill".into()));
        if drill_begun {
            assert_eq!(h.drill_count, 1, "round {round}: {id}");
        }
        if drill_begun && !rep.done.contains(&(id.clone(), "rivet".into())) {
            assert!(
                matches!(h.state, HoleState::NeedsInspection | HoleState::Done),
                "round {round}: {id} drilled, not riveted, is {}",
                h.state
            );
            if h.state == HoleState::Done {
                assert!(
                    has("rivet", Phase::Done),
                    "round {round}: {id} done without its rivet commit"
                );
            }
        }
    }
}

/// A journal in `dir` whose recent history is in its WAL only, as a killed
/// writer leaves it: `checkpointed` holes done and closed (the WAL copied
/// into the main file), then `in_wal` more done by a writer that is never
/// closed (forgotten, so nothing is checkpointed); the journal, its WAL and
/// its seal are copied into `dir/copy` while that writer is still open.
/// Returns the copy's journal path and the holes it holds done.
fn journal_with_history_in_the_wal(
    dir: &tempfile::TempDir,
    checkpointed: i64,
    in_wal: i64,
) -> (std::path::PathBuf, usize) {
    let path = dir.path().join("journal.sqlite");
    let mut j = new_journal(dir, checkpointed + in_wal + 2);
    let hole = |j: &mut Journal| {
        let id = j.next_hole().unwrap().unwrap();
        run_steps(j, &id, &Step::ALL);
        j.complete_hole(&id, "ok").unwrap();
    };
    for _ in 0..checkpointed {
        hole(&mut j);
    }
    drop(j);
    let mut j = Journal::open(&path).unwrap();
    for _ in 0..in_wal {
        hole(&mut j);
    }
    let copy = dir.path().join("copy");
    std::fs::create_dir(&copy).unwrap();
    for f in [
        "journal.sqlite",
        "journal.sqlite-wal",
        "journal.sqlite.seal",
    ] {
        std::fs::copy(dir.path().join(f), copy.join(f)).unwrap();
    }
    std::mem::forget(j);
    let wal = std::fs::metadata(copy.join("journal.sqlite-wal"))
        .unwrap()
        .len();
    assert!(wal > 0, "the WAL holds no history");
    (
        copy.join("journal.sqlite"),
        (checkpointed + in_wal) as usize,
    )
}

fn done(j: &Journal) -> usize {
    j.holes()
        .unwrap()
        .iter()
        .filter(|h| h.state == HoleState::Done)
        .count()
}

/// Opening the journal at `path` (to write, and to read) is refused as
/// incomplete, naming the file, and the refusal writes nothing.
fn expect_incomplete(path: &Path) {
    let files = [
        journal::seal_path(path),
        path.to_owned(),
        path.with_file_name("journal.sqlite-wal"),
    ];
    // (An empty WAL SQLite leaves is no WAL.)
    let read = || {
        files
            .each_ref()
            .map(|f| std::fs::read(f).ok().filter(|b| !b.is_empty()))
    };
    let before = read();
    for r in [Journal::open(path), Journal::open_for_reading(path)] {
        match r {
            Err(
                e @ JournalError::Incomplete {
                    expected, found, ..
                },
            ) => {
                assert!(found < expected, "{e}");
                let msg = e.to_string();
                assert!(msg.contains(&path.display().to_string()), "{msg}");
                assert!(msg.contains("incomplete"), "{msg}");
            }
            other => panic!("expected Incomplete, got {other:?}"),
        }
    }
    assert!(read() == before, "a refusal changed the journal's files");
}

#[test]
fn a_whole_copy_with_its_wal_opens_with_all_its_holes() {
    let dir = tempfile::tempdir().unwrap();
    let (path, holes) = journal_with_history_in_the_wal(&dir, 2, 3);
    assert_eq!(done(&Journal::open_for_reading(&path).unwrap()), holes);
    let mut j = Journal::open(&path).unwrap();
    assert_eq!(done(&j), holes);
    // And goes on.
    let id = j.next_hole().unwrap().unwrap();
    run_steps(&mut j, &id, &Step::ALL);
    j.complete_hole(&id, "ok").unwrap();
    drop(j);
    assert_eq!(done(&Journal::open(&path).unwrap()), holes + 1);
}

#[test]
fn a_journal_copied_without_its_wal_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = journal_with_history_in_the_wal(&dir, 2, 3);
    std::fs::remove_file(path.with_file_name("journal.sqlite-wal")).unwrap();
    expect_incomplete(&path);
}

#[test]
fn a_journal_whose_wal_is_cut_in_half_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = journal_with_history_in_the_wal(&dir, 2, 3);
    let wal = path.with_file_name("journal.sqlite-wal");
    let len = std::fs::metadata(&wal).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&wal)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    expect_incomplete(&path);
}

#[test]
fn a_journal_with_eight_bytes_of_its_wal_flipped_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = journal_with_history_in_the_wal(&dir, 2, 3);
    let wal = path.with_file_name("journal.sqlite-wal");
    let mut bytes = std::fs::read(&wal).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 8] {
        *b = !*b;
    }
    std::fs::write(&wal, &bytes).unwrap();
    expect_incomplete(&path);
}

/// Opening the journal at `path` is refused as damaged or not matching
/// its seal, naming the file.
fn expect_damaged(path: &Path) {
    for r in [Journal::open(path), Journal::open_for_reading(path)] {
        match r {
            Err(e @ (JournalError::Damaged { .. } | JournalError::Tampered { .. })) => {
                assert!(e.to_string().contains(&path.display().to_string()), "{e}");
            }
            other => panic!("expected Damaged or Tampered, got {other:?}"),
        }
    }
}

/// A closed journal of five holes (everything in the main file).
fn closed_journal(dir: &tempfile::TempDir) -> std::path::PathBuf {
    let mut j = new_journal(dir, 5);
    for _ in 0..5 {
        let id = j.next_hole().unwrap().unwrap();
        run_steps(&mut j, &id, &Step::ALL);
        j.complete_hole(&id, "ok").unwrap();
    }
    let path = j.path().to_owned();
    drop(j);
    assert!(!path.with_file_name("journal.sqlite-wal").exists());
    path
}

#[test]
fn a_journal_with_a_row_altered_in_its_main_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = closed_journal(&dir);
    // Every copy of the drill's tool serial, in the holes and in the steps'
    // details, one letter changed: the rows are altered, the file's
    // structure is not.
    let mut bytes = std::fs::read(&path).unwrap();
    let needle = b"DRL-0042";
    let mut hits = 0;
    for i in 0..bytes.len() - needle.len() {
        if &bytes[i..i + needle.len()] == needle {
            bytes[i + 7] = b'3';
            hits += 1;
        }
    }
    assert!(hits >= 5, "{hits}");
    std::fs::write(&path, &bytes).unwrap();
    expect_damaged(&path);
}

#[test]
fn a_journal_with_a_page_flipped_in_its_main_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = closed_journal(&dir);
    let mut bytes = std::fs::read(&path).unwrap();
    let page = u16::from_be_bytes([bytes[16], bytes[17]]) as usize;
    let pages = bytes.len() / page;
    assert!(pages >= 4, "{pages} pages");
    // Every page but the first (the header and the schema) with eight bytes
    // of its b-tree header flipped.
    for p in 1..pages {
        for b in &mut bytes[p * page..p * page + 8] {
            *b = !*b;
        }
    }
    std::fs::write(&path, &bytes).unwrap();
    expect_damaged(&path);
}

#[test]
fn a_sealed_journal_without_its_seal_or_with_an_old_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = closed_journal(&dir);
    let seal = journal::seal_path(&path);
    let old = std::fs::read(&seal).unwrap();
    std::fs::remove_file(&seal).unwrap();
    for r in [Journal::open(&path), Journal::open_for_reading(&path)] {
        match r {
            Err(e @ JournalError::Unsealed { .. }) => {
                assert!(e.to_string().contains(&path.display().to_string()), "{e}")
            }
            other => panic!("expected Unsealed, got {other:?}"),
        }
    }
    // A seal from earlier in the same journal's life.
    std::fs::write(&seal, &old).unwrap();
    let mut j = Journal::open(&path).unwrap();
    j.set_meta("operator", "x").unwrap();
    j.set_meta("operator", "y").unwrap();
    drop(j);
    std::fs::write(&seal, &old).unwrap();
    match Journal::open(&path) {
        Err(e @ JournalError::Tampered { .. }) => {
            assert!(e.to_string().contains("older"), "{e}")
        }
        other => panic!("expected Tampered, got {other:?}"),
    }
    // A journal file gone, its seal left: not a new journal.
    std::fs::remove_file(&path).unwrap();
    std::fs::write(&seal, &old).unwrap();
    assert!(matches!(
        Journal::open(&path),
        Err(JournalError::Incomplete { found: 0, .. })
    ));
}

/// Hole `id` drilled and interrupted: `needs_inspection`.
fn drilled_and_failed(j: &mut Journal, id: &str) {
    run_steps(j, id, &[Step::Approach, Step::Normal, Step::Clamp]);
    j.begin_step(id, Step::Drill, &json!({})).unwrap();
    j.fail_step(id, Step::Drill, "spindle stalled").unwrap();
    assert_eq!(j.hole(id).unwrap().state, HoleState::NeedsInspection);
}

const BY: &str = "ana (operator, hmi)";

#[test]
fn an_inspected_hole_is_accepted_redone_or_scrapped_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 4);
    for id in ["H00000", "H00001", "H00002"] {
        drilled_and_failed(&mut j, id);
    }

    // Accept: done, the reason in the result, who and when recorded.
    let to = j
        .dispose(
            "H00000",
            Disposition::Accept,
            "bore gauged: in tolerance",
            BY,
        )
        .unwrap();
    assert_eq!(to, HoleState::Done);
    let h = j.hole("H00000").unwrap();
    assert_eq!(h.state, HoleState::Done);
    assert_eq!(h.disposition, Some(Disposition::Accept));
    assert_eq!(h.disposition_by.as_deref(), Some(BY));
    assert_eq!(
        h.disposition_reason.as_deref(),
        Some("bore gauged: in tolerance")
    );
    assert!(h.disposition_at.is_some() && h.finished_at.is_some());
    assert_eq!(
        h.result.as_deref(),
        Some("accepted at inspection: bore gauged: in tolerance")
    );

    // Scrap: a terminal state, never begun again.
    assert_eq!(
        j.dispose("H00001", Disposition::Scrap, "burr through the skin", BY)
            .unwrap(),
        HoleState::Scrapped
    );
    expect_illegal(
        j.begin_step("H00001", Step::Approach, &json!({})),
        "the hole is scrapped",
    );
    expect_illegal(j.skip_hole("H00001", "x"), "the hole is scrapped");

    // Redo: planned again, the next hole to work, drilled once more from
    // its first step; the earlier attempt stays in the log.
    let before = j.steps("H00002").unwrap().len();
    assert_eq!(
        j.dispose("H00002", Disposition::Redo, "pilot only, drill again", BY)
            .unwrap(),
        HoleState::Planned
    );
    let h = j.hole("H00002").unwrap();
    assert_eq!((h.state, h.drill_count), (HoleState::Planned, 0));
    assert_eq!(h.result, None);
    assert_eq!(
        h.redo_after_step,
        j.steps("H00002").unwrap().last().map(|s| s.seq)
    );
    assert_eq!(j.next_hole().unwrap().as_deref(), Some("H00002"));
    run_steps(&mut j, "H00002", &Step::ALL);
    j.complete_hole("H00002", "ok").unwrap();
    let h = j.hole("H00002").unwrap();
    assert_eq!((h.state, h.drill_count), (HoleState::Done, 1));
    assert_eq!(
        j.steps("H00002").unwrap().len(),
        before + 2 * Step::ALL.len()
    );

    // Each disposition is an event: what, from and to which state, who, why.
    let events: Vec<serde_json::Value> = j
        .events()
        .unwrap()
        .into_iter()
        .filter(|(_, kind, _)| kind == "disposition")
        .map(|(_, _, d)| serde_json::from_str(&d).unwrap())
        .collect();
    assert_eq!(events.len(), 3);
    assert_eq!(
        events[1],
        json!({"hole": "H00001", "disposition": "scrap", "from": "needs_inspection",
               "to": "scrapped", "by": BY, "reason": "burr through the skin"})
    );
    // Sealed like every commit: it opens again, the state kept.
    drop(j);
    let j = Journal::open(&dir.path().join("journal.sqlite")).unwrap();
    assert_eq!(j.hole("H00001").unwrap().state, HoleState::Scrapped);
    assert!(to_csv(&j.holes().unwrap()).contains(",scrapped,"));
}

#[test]
fn a_disposition_is_refused_for_another_state_or_without_a_good_reason() {
    let dir = tempfile::tempdir().unwrap();
    let mut j = new_journal(&dir, 3);
    drilled_and_failed(&mut j, "H00000");
    run_steps(&mut j, "H00001", &Step::ALL);
    j.complete_hole("H00001", "ok").unwrap();
    let events = j.events().unwrap().len();
    for (id, d, reason, needle) in [
        (
            "H00001",
            Disposition::Scrap,
            "why",
            "the hole is done, not needs_inspection",
        ),
        (
            "H00002",
            Disposition::Accept,
            "why",
            "the hole is planned, not needs_inspection",
        ),
        (
            "H00000",
            Disposition::Accept,
            "  \n ",
            "the reason is empty",
        ),
        (
            "H00000",
            Disposition::Redo,
            "bad\u{7}bell",
            "control character",
        ),
        ("H09999", Disposition::Accept, "why", "not in the plan"),
    ] {
        let e = j.dispose(id, d, reason, BY).unwrap_err();
        assert!(e.to_string().contains(needle), "{id} {d}: {e}");
    }
    let long = "x".repeat(journal::REASON_MAX_CHARS + 1);
    let e = j
        .dispose("H00000", Disposition::Accept, &long, BY)
        .unwrap_err();
    assert!(e.to_string().contains("more than the 500"), "{e}");
    let e = j
        .dispose("H00000", Disposition::Accept, "why", " ")
        .unwrap_err();
    assert!(e.to_string().contains("who made it"), "{e}");
    // Nothing was written by any refusal.
    assert_eq!(j.events().unwrap().len(), events);
    let h = j.hole("H00000").unwrap();
    assert_eq!((h.state, h.disposition), (HoleState::NeedsInspection, None));
    // A reason of exactly the limit, in any script, is taken.
    let limit = "é".repeat(journal::REASON_MAX_CHARS);
    j.dispose("H00000", Disposition::Accept, &limit, BY)
        .unwrap();
}
