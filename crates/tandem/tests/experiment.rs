//! `tandem experiment coincidence`: the paper's coincidence test on the twin.
//! The second (tracker-corrected) positioning must beat the first, and the
//! JSON keys scripts read must be there.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::process::Command;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

fn figure(v: &Value, positioning: &str, key: &str, stat: &str) -> f64 {
    v[positioning][key][stat]
        .as_f64()
        .unwrap_or_else(|| panic!("{positioning}.{key}.{stat} missing in {v}"))
}

#[test]
fn coincidence_second_positioning_beats_the_first_and_reports_the_keys() {
    let out = Command::new(BIN)
        .args(["experiment", "coincidence", "--seed", "7", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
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
