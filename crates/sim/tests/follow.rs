//! The cooperative-motion test on the twin (`sim::follow`): the slave
//! driven over RSI from the master's actual pose, scored against truth.
#![allow(clippy::unwrap_used)]

use sim::follow::{FollowMode, FollowReport, FollowSpec, run};
use sim::robot::SimError;
use sim::twin::{Twin, TwinSpec};

/// The twin cell with its true base relation as the calibration.
fn calibrated(seed: u64) -> (Twin, cell::layout::CellGeometry) {
    let mut g = cellconfig::CellConfig::parse(
        sim::twin::TWIN_CELL_TOML,
        std::path::Path::new("data/cell/twin.toml"),
    )
    .unwrap()
    .layout;
    let twin = Twin::new(&g, &TwinSpec::new(seed)).unwrap();
    let e = g.station_e1_mm;
    let w1 = twin.robots[0].world_from_rail * twin.robots[0].nominal.rail_from_base(e);
    let w2 = twin.robots[1].world_from_rail * twin.robots[1].nominal.rail_from_base(e);
    g.base1_from_base2 = Some(w1.inverse() * w2);
    (twin, g)
}

/// A shorter move than the paper's, for the test's time.
fn short(spec: FollowSpec) -> FollowSpec {
    FollowSpec {
        length_mm: 300.0,
        ..spec
    }
}

fn follow(spec: &FollowSpec) -> FollowReport {
    let (mut twin, g) = calibrated(2016);
    run(&mut twin, &g, spec).unwrap()
}

#[test]
fn the_slave_holds_its_tool_on_the_master_s_axis_at_4_ms() {
    let r = follow(&short(FollowSpec::default()));
    assert_eq!(r.stopped, None);
    assert_eq!(r.late, [0, 0]);
    // Every sample of the move and its settling is scored.
    assert!(r.samples as f64 >= (r.move_s + 0.29) / 0.002, "{r:?}");
    let stats = r.follow.unwrap();
    assert_eq!(stats.clamped, 0);
    assert!(stats.corrections > 700, "{stats:?}");
    // Within the goal while the robots carry the slave 300 mm.
    assert!(r.follow_error_mm.max <= 0.5, "{r:?}");
    assert!(r.dynamic_error_mm.max < 0.45, "{r:?}");
    assert!(r.follow_error_mm.mean > 0.0);
}

#[test]
fn a_slower_cycle_follows_worse() {
    let fast = follow(&short(FollowSpec::default()));
    let slow = follow(&short(FollowSpec {
        cycle: rsi::Cycle::Ms12,
        ..FollowSpec::default()
    }));
    assert_eq!(slow.stopped, None);
    assert!(
        slow.dynamic_error_mm.max > fast.dynamic_error_mm.max,
        "12 ms {:?} against 4 ms {:?}",
        slow.dynamic_error_mm,
        fast.dynamic_error_mm
    );
}

#[test]
fn the_open_loop_slave_stays_behind_by_its_late_start() {
    // The paper's way: the slave runs its own LIN, started when its
    // command arrives and its next cycle comes; the start's offset stays as
    // a lag at cruise, which no feedback removes.
    let open = follow(&short(FollowSpec {
        mode: FollowMode::OpenLoop,
        cycle: rsi::Cycle::Ms12,
        sway_hz: [80.0, 80.0],
        ..FollowSpec::default()
    }));
    assert_eq!(open.follow, None);
    // 100 mm/s behind by a millisecond or more.
    assert!(open.dynamic_error_mm.mean > 0.1, "{open:?}");
}

#[test]
fn jitter_past_the_cycle_stops_corrected_motion_at_the_late_limit() {
    let r = follow(&short(FollowSpec {
        jitter_ms: 2.0,
        ..FollowSpec::default()
    }));
    let why = r.stopped.unwrap();
    assert!(why.contains("late"), "{why}");
    assert!(r.late.iter().any(|&n| n >= 100), "{:?}", r.late);
}

#[test]
fn lost_datagrams_are_late_answers_and_the_slave_still_follows() {
    let clean = follow(&short(FollowSpec::default()));
    let lossy = follow(&short(FollowSpec {
        loss: 0.01,
        ..FollowSpec::default()
    }));
    assert_eq!(lossy.stopped, None);
    // About 2 % of the cycles lose the document or the answer.
    assert!(lossy.late.iter().all(|&n| n > 0), "{:?}", lossy.late);
    assert!(lossy.late.iter().all(|&n| n < 100), "{:?}", lossy.late);
    // A lost answer is superseded by the next (#ABSOLUTE): the error grows
    // by no more than a cycle's motion (0.4 mm at 100 mm/s).
    assert!(
        lossy.follow_error_mm.max < clean.follow_error_mm.max + 0.4,
        "{:?} against {:?}",
        lossy.follow_error_mm,
        clean.follow_error_mm
    );
}

#[test]
fn runs_are_deterministic_under_the_seed() {
    let spec = short(FollowSpec {
        jitter_ms: 0.2,
        ..FollowSpec::default()
    });
    assert_eq!(follow(&spec), follow(&spec));
}

#[test]
fn bad_settings_are_named() {
    let (mut twin, g) = calibrated(1);
    let e = run(
        &mut twin,
        &g,
        &FollowSpec {
            speed_mm_s: 0.0,
            ..FollowSpec::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("speed_mm_s"), "{e}");
    let e = run(
        &mut twin,
        &g,
        &FollowSpec {
            delay_cycles: 0,
            ..FollowSpec::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("delay_cycles"), "{e}");
}

#[test]
fn a_cell_without_a_calibration_is_refused() {
    let (mut twin, mut g) = calibrated(1);
    g.base1_from_base2 = None;
    let e = run(&mut twin, &g, &FollowSpec::default()).unwrap_err();
    assert!(matches!(e, SimError::InvalidSpec { .. }), "{e}");
    assert!(e.to_string().contains("calibration"), "{e}");
}
