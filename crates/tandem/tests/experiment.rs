//! `tandem experiment ...`: the paper's coincidence and cooperative-motion
//! tests on the twin. The second (tracker-corrected) positioning must beat
//! the first, the follow error must be within reach of the goal, and the
//! JSON keys scripts read must be there.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::process::Command;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

/// Runs `tandem` with `args`, which must succeed, and parses its JSON.
fn json_of(args: &[&str]) -> Value {
    let out = Command::new(BIN).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn figure(v: &Value, positioning: &str, key: &str, stat: &str) -> f64 {
    v[positioning][key][stat]
        .as_f64()
        .unwrap_or_else(|| panic!("{positioning}.{key}.{stat} missing in {v}"))
}

#[test]
fn coincidence_second_positioning_beats_the_first_and_reports_the_keys() {
    let v = json_of(&["experiment", "coincidence", "--seed", "7", "--json"]);
    assert_eq!(v["seed"], 7);
    // 30 points, V01 and V30 in 5 cycles each.
    assert_eq!(v["points"], 38);
    assert_eq!(v["paper"]["max_mm"], 0.144);
    assert_eq!(v["paper"]["mean_mm"], 0.109);
    for p in ["first", "second"] {
        for k in ["sum_of_axes_mm", "distance_mm", "measured_sum_of_axes_mm"] {
            for s in ["mean", "max"] {
                let x = figure(&v, p, k, s);
                assert!(x.is_finite() && x >= 0.0, "{p}.{k}.{s} = {x}");
            }
        }
    }
    for k in ["sum_of_axes_mm", "distance_mm", "measured_sum_of_axes_mm"] {
        for s in ["mean", "max"] {
            let (first, second) = (figure(&v, "first", k, s), figure(&v, "second", k, s));
            assert!(
                second < first,
                "{k}.{s}: the second positioning ({second} mm) is not better than the first ({first} mm)"
            );
        }
    }
    // The measured figure is what a cell would report: it must not be the
    // truth itself (the trackers and the calibration are in between).
    assert_ne!(
        figure(&v, "second", "sum_of_axes_mm", "mean"),
        figure(&v, "second", "measured_sum_of_axes_mm", "mean")
    );
}

#[test]
fn follow_reports_the_follow_error_beside_the_paper_s() {
    let v = json_of(&[
        "experiment",
        "follow",
        "--seed",
        "7",
        "--length-mm",
        "200",
        "--json",
    ]);
    assert_eq!(v["seed"], 7);
    assert_eq!(v["mode"], "rsi");
    assert_eq!(v["cycle_ms"], 4);
    assert_eq!(v["paper_max_mm"], 8.25);
    for k in ["follow_error_mm", "dynamic_error_mm", "static_error_mm"] {
        for s in ["mean", "max"] {
            let x = v[k][s].as_f64().unwrap();
            assert!(x.is_finite() && x > 0.0, "{k}.{s} = {x}");
        }
    }
    assert!(v["follow_error_mm"]["max"].as_f64().unwrap() < 1.0, "{v}");
    assert_eq!(v["stopped"], Value::Null);
    assert!(v["corrector"]["corrections"].as_u64().unwrap() > 500, "{v}");
}

#[test]
fn follow_refuses_a_cycle_rsi_does_not_have() {
    let out = Command::new(BIN)
        .args(["experiment", "follow", "--cycle-ms", "8"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--cycle-ms 8"), "{err}");
}
