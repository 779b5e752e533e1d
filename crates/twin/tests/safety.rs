//! The safety states on the twin, in process: an E-stop pressed or a guard
//! opened during the job holds the cell in its safe state with a message
//! saying what to do, Resume is refused until the circuit is closed, and the
//! interrupted hole is worked again; a robot in a manual mode refuses Start.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::Path;
use std::time::Duration;

use cellconfig::CellConfig;
use control::{AlarmState, CellState, Command, Identity, Refusal};
use devices_sim::Fault;
use journal::HoleState;
use proto::msg::OperatingMode;
use sim::twin::{TWIN_CELL_TOML, TwinSpec};
use twin::Injection;
use twin::trial::{TrialError, TrialOptions, run_trial_with};

fn config() -> CellConfig {
    CellConfig::parse(TWIN_CELL_TOML, Path::new("cell.toml")).unwrap()
}

/// `holes` holes of the twin cell (seed 2016) under `options`, in the
/// temporary folder returned with the outcome.
async fn trial(
    holes: usize,
    options: TrialOptions,
) -> (
    tempfile::TempDir,
    Result<twin::trial::TrialOutcome, TrialError>,
) {
    let dir = tempfile::tempdir().unwrap();
    let r = run_trial_with(
        &config(),
        &TwinSpec::new(2016),
        holes,
        None,
        dir.path(),
        options,
    )
    .await;
    (dir, r)
}

/// Runs 3 holes with `fault` injected before the second; an operator waits
/// for the hold, tries Resume (refused), closes the circuit and resumes.
/// Returns the hold's message and the alarms after the run.
async fn held_and_resumed(fault: Fault, cause: &'static str) -> (String, Vec<control::Alarm>) {
    let options = TrialOptions {
        injections: vec![(1, Injection::Device(fault))],
        ..TrialOptions::default()
    };
    let hub = options.hub.clone();
    let panel = options.safety.clone();
    let operator = tokio::spawn(async move {
        let mut rx = hub.subscribe();
        let held = rx.wait_for(|s| s.state == CellState::Held);
        tokio::time::timeout(Duration::from_secs(300), held)
            .await
            .expect("the cell holds")
            .unwrap();
        let message = hub.snapshot().message.clone();
        let s = hub.snapshot();
        assert!(!s.protective_stop, "a safety hold is not a fault");
        assert!(
            s.alarms
                .iter()
                .any(|a| a.cause.as_deref() == Some(cause) && a.cause_present()),
            "{:?}",
            s.alarms
        );
        let refused = hub.command(Command::Resume, &Identity::local());
        assert!(
            matches!(refused, Err(Refusal::NotReady { .. })),
            "{refused:?}"
        );
        panel.set_emergency_stop(false);
        panel.set_guard_open(false);
        // The runner reads the inputs while it waits and publishes them.
        let closed =
            rx.wait_for(|s| s.emergency_stop == Some(false) && s.guard_open == Some(false));
        tokio::time::timeout(Duration::from_secs(30), closed)
            .await
            .expect("the release is published")
            .unwrap();
        hub.command(Command::Resume, &Identity::local()).unwrap();
        (message, hub)
    });
    let (_dir, outcome) = trial(3, options).await;
    let outcome = outcome.unwrap();
    let (message, hub) = operator.await.unwrap();
    assert_eq!(outcome.held, None, "the job went on to the end");
    let records = outcome.journal.holes().unwrap();
    assert_eq!(records.len(), 3);
    for r in &records {
        assert_eq!(r.state, HoleState::Done, "{}", r.id);
        assert_eq!(r.drill_count, 1, "{} drilled once", r.id);
    }
    assert_eq!(hub.snapshot().state, CellState::Finished);
    (message, hub.snapshot().alarms.clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_e_stop_during_a_hole_holds_the_cell_and_the_hole_is_worked_again_after_resume() {
    let (message, alarms) = held_and_resumed(Fault::EmergencyStop, "emergency_stop").await;
    for words in [
        "held at hole",
        "safety circuit open: emergency stop pressed",
        "To resume: release the emergency stop, reset the safety circuit",
        "then Resume",
        "is worked again from its approach",
    ] {
        assert!(message.contains(words), "{words:?} not in {message:?}");
    }
    let estop: Vec<_> = alarms
        .iter()
        .filter(|a| a.cause.as_deref() == Some("emergency_stop"))
        .collect();
    assert_eq!(estop.len(), 1, "{alarms:?}");
    assert!(estop[0].cleared_at_us.is_some() && estop[0].resettable());
    assert_eq!(
        estop[0].state,
        AlarmState::Active,
        "until an operator acknowledges"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_guard_during_a_hole_holds_the_cell_until_it_is_closed() {
    let (message, _) = held_and_resumed(Fault::GuardOpen, "guard").await;
    assert!(
        message.contains("guard open (safety door or light curtain)")
            && message.contains("close the guard"),
        "{message}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_in_t1_refuses_start_naming_the_robot_and_the_mode() {
    let options = TrialOptions {
        modes: [
            OperatingMode::AutomaticExternal,
            OperatingMode::ManualReducedSpeed,
        ],
        ..TrialOptions::default()
    };
    let hub = options.hub.clone();
    let (_dir, r) = trial(2, options).await;
    let Err(TrialError::Hub(why)) = r else {
        panic!("Start was not refused: {:?}", r.map(|o| o.held));
    };
    assert!(
        why.contains("start refused: robot 2 is in MANUAL_REDUCED_SPEED (T1)")
            && why.contains("switch it to AUTOMATIC (AUT) or AUTOMATIC_EXTERNAL (EXT)"),
        "{why}"
    );
    let s = hub.snapshot();
    assert_eq!(s.state, CellState::Idle);
    assert_eq!(
        s.operational_mode.as_deref(),
        Some("robots differ: robot 1 AUTOMATIC_EXTERNAL, robot 2 MANUAL_REDUCED_SPEED")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_device_fault_raises_the_devices_alarm_beside_the_cells() {
    let options = TrialOptions {
        injections: vec![(0, Injection::Device(Fault::FeederEmpty))],
        ..TrialOptions::default()
    };
    let hub = options.hub.clone();
    let (_dir, outcome) = trial(2, options).await;
    let outcome = outcome.unwrap();
    let held = outcome.held.unwrap();
    assert!(held.contains("fastener feeder is empty"), "{held}");
    let s = hub.snapshot();
    assert_eq!(s.state, CellState::Faulted);
    let sources: Vec<(&str, &str)> = s
        .alarms
        .iter()
        .map(|a| (a.source.as_str(), a.text.as_str()))
        .collect();
    assert_eq!(
        sources[0],
        ("fastener feed", "fastener feeder is empty"),
        "{sources:?}"
    );
    assert_eq!(sources[1].0, "cell", "{sources:?}");
    assert!(
        s.alarms.iter().all(|a| a.cause.is_none()),
        "events, not conditions"
    );
}
