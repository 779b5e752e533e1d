//! The runner in process against the twin: the cell server on port 0, two
//! robot clients as tasks (simulated robots answering over real loopback
//! sockets), the simulated bus fed by the twin; no binary spawned. On the
//! shipped twin cell and on a moved one (the panel 2 m further along the
//! rails, the rails 0.3 m further apart, robot 2's rail yawed 0.3 deg).
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::Path;

use cellconfig::CellConfig;
use journal::{HoleState, Step};
use sim::twin::{TWIN_CELL_TOML, TwinSpec};
use twin::trial::run_trial;

/// The moved cell: the twin's text with the panel 2 m further along the
/// rails, robot 2's rail 0.3 m further away and yawed 0.3 deg.
pub fn moved_twin_text() -> String {
    let t = TWIN_CELL_TOML;
    let edits = [
        (
            "world_from_panel = { x = 1990.0, y = 15000.0,",
            "world_from_panel = { x = 1990.0, y = 17000.0,",
        ),
        (
            "{ x = 3983.59, y = 29988.76, z = 4.29, a = 179.77654645989898,",
            "{ x = 4283.59, y = 29988.76, z = 4.29, a = 180.07654645989898,",
        ),
    ];
    let mut out = t.to_string();
    for (from, to) in edits {
        assert!(out.contains(from), "the twin cell has no {from:?}");
        out = out.replacen(from, to, 1);
    }
    out
}

async fn run_cell(
    dir: &tempfile::TempDir,
    text: &str,
    holes: usize,
    seed: u64,
    identify: Option<usize>,
) -> twin::trial::TrialOutcome {
    let config = CellConfig::parse(text, Path::new("cell.toml")).unwrap();
    let outcome = run_trial(&config, &TwinSpec::new(seed), holes, identify, dir.path())
        .await
        .unwrap();
    assert_eq!(outcome.held, None);
    assert_eq!(
        outcome.references.len(),
        4,
        "one referencing per robot and batch"
    );
    outcome
}

fn check(outcome: &twin::trial::TrialOutcome, holes: usize) {
    let journal = &outcome.journal;
    let results = &outcome.results;
    let records = journal.holes().unwrap();
    assert_eq!(records.len(), holes);
    assert!(records.iter().all(|r| r.state == HoleState::Done));
    assert!(records.iter().all(|r| r.drill_count == 1));
    assert_eq!(results.len(), holes);
    for r in results {
        let s = r.score.unwrap().master;
        // The full twin, 600 holes over five seeds: up to 0.27 mm (README).
        assert!(s.position_mm < 0.35, "position error {} mm", s.position_mm);
        assert!(s.normal_deg < 0.1, "normal error {} deg", s.normal_deg);
        assert!(r.modelled_s > 10.0, "modelled cycle {} s", r.modelled_s);
    }
    // Both tools are scored while clamped, and the scores are journaled.
    for (r, rec) in results.iter().zip(&records) {
        let s = r.score.unwrap();
        assert!(s.slave.position_mm.is_finite() && s.coaxiality_mm.is_finite());
        assert!(
            s.coaxiality_deg < 1.0,
            "tool axes {} deg apart",
            s.coaxiality_deg
        );
        assert_eq!(rec.truth_coaxiality_mm, Some(s.coaxiality_mm));
        assert_eq!(rec.truth_slave_position_mm, Some(s.slave.position_mm));
    }
    // A master/slave switch changes the feet: a journaled step on the first
    // hole of the new side, before its referencing.
    let switch = records
        .windows(2)
        .find(|w| w[0].master != w[1].master)
        .map(|w| &w[1].id);
    if let Some(id) = switch {
        let steps: Vec<Step> = journal.steps(id).unwrap().iter().map(|s| s.step).collect();
        assert_eq!(
            &steps[..4],
            &[
                Step::FootChange,
                Step::FootChange,
                Step::Reference,
                Step::Reference
            ]
        );
    }
    // Each move along a rail is shown as the phase until it ends; the arm's
    // moves after it show none (a journal step says what the cell does).
    let phases = &outcome.phases;
    assert!(
        phases[0].starts_with("rail travel: robot ") && phases[0].ends_with(" mm"),
        "the first move travels from an unknown rail position: {:?}",
        phases[0]
    );
    let travels = phases
        .iter()
        .filter(|p| p.starts_with("rail travel"))
        .count();
    assert!(travels >= 2, "both robots travel: {phases:?}");
    assert!(
        phases.iter().filter(|p| p.is_empty()).count() > travels,
        "the phase is cleared after the travel: {phases:?}"
    );
    assert!(
        phases
            .iter()
            .all(|p| p.is_empty() || p.starts_with("rail travel"))
    );
    // Referencing is journaled on each batch's first hole, before its approach.
    let first = &records[0].id;
    let steps = journal.steps(first).unwrap();
    assert_eq!(steps[0].step, Step::Reference);
    assert!(steps.iter().any(|s| s.step == Step::Approach));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runner_drills_the_twin_cell_in_process() {
    let dir = tempfile::tempdir().unwrap();
    check(&run_cell(&dir, TWIN_CELL_TOML, 4, 2016, None).await, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runner_drills_a_moved_cell_in_process() {
    let dir = tempfile::tempdir().unwrap();
    check(&run_cell(&dir, &moved_twin_text(), 4, 7, None).await, 4);
}

/// The mean and the largest coaxiality offset of a run (mm).
fn coaxiality(outcome: &twin::trial::TrialOutcome) -> (f64, f64) {
    let v: Vec<f64> = outcome
        .results
        .iter()
        .map(|r| r.score.unwrap().coaxiality_mm)
        .collect();
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (mean, v.iter().copied().fold(0.0, f64::max))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slave_that_references_itself_meets_the_master_where_the_calibration_alone_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let referenced = run_cell(&dir, TWIN_CELL_TOML, 6, 2016, None).await;
    let dir = tempfile::tempdir().unwrap();
    let text = TWIN_CELL_TOML.replace(
        "slave_placement = \"referenced\"",
        "slave_placement = \"calibration\"",
    );
    let config = CellConfig::parse(&text, Path::new("cell.toml")).unwrap();
    let by_calibration = run_trial(&config, &TwinSpec::new(2016), 6, None, dir.path())
        .await
        .unwrap();
    assert_eq!(by_calibration.held, None);
    assert_eq!(
        by_calibration.references.len(),
        2,
        "the slave placed through the calibration does not reference itself"
    );
    let (ref_mean, ref_max) = coaxiality(&referenced);
    let (cal_mean, _) = coaxiality(&by_calibration);
    // Through the calibration the slave carries both robots' absolute error
    // (1-2 mm each on the twin); referenced from its own side it does not.
    assert!(cal_mean > 0.5, "through the calibration: {cal_mean} mm");
    assert!(ref_max < 0.3, "referenced: up to {ref_max} mm");
    assert!(
        ref_mean < cal_mean / 3.0,
        "{ref_mean} against {cal_mean} mm"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runner_drills_with_identified_robot_models() {
    let dir = tempfile::tempdir().unwrap();
    let outcome = run_cell(&dir, TWIN_CELL_TOML, 4, 2016, Some(200)).await;
    check(&outcome, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tracker_guided_tools_are_brought_onto_each_hole_from_both_sides() {
    // Without the robots' repeatability a tracker correction lands where it
    // is sent, so what the trackers bring must show: both tools registered
    // to the panel by their trackers, each brought onto the hole.
    let text = TWIN_CELL_TOML.replace(
        "slave_placement = \"referenced\"",
        "slave_placement = \"referenced\"\ntracker_guided = true",
    );
    let config = CellConfig::parse(&text, Path::new("cell.toml")).unwrap();
    assert!(config.tracker_guided);
    let spec = TwinSpec::new(2016).without("repeatability").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let tracked = run_trial(&config, &spec, 6, None, dir.path())
        .await
        .unwrap();
    assert_eq!(tracked.held, None);
    let trackers = tracked
        .references
        .iter()
        .filter(|r| r["role"] == "tracker")
        .count();
    assert_eq!(trackers, 2, "one registration per tracker and run");
    let (mean, max) = coaxiality(&tracked);
    assert!(max < 0.2, "tracker-guided: up to {max} mm (mean {mean})");
    for r in &tracked.results {
        let s = r.score.unwrap();
        assert!(s.master.position_mm < 0.2, "{s:?}");
        assert!(s.slave.position_mm < 0.2, "{s:?}");
    }
}
