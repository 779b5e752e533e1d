//! The robot session generator: it measures the twin's own robots, its
//! points come through the session's estimated base, and identifying from
//! it makes the model far more accurate than the nominal one on an
//! independent check set.

#![allow(clippy::unwrap_used)]

use calib::poses::parse_poses;
use calib::robot::{IdOptions, fit_target, identify, validate_model};
use kin::chain::ChainModel;
use sim::robot_session::{RobotSessionSpec, generate_robot_session};
use sim::twin::{TWIN_CELL_TOML, Twin, TwinSpec};

fn geometry() -> cell::layout::CellGeometry {
    cellconfig::CellConfig::parse(TWIN_CELL_TOML, std::path::Path::new("data/cell/twin.toml"))
        .unwrap()
        .layout
}

#[test]
fn the_session_measures_the_twins_own_robot_through_the_estimated_base() {
    let g = geometry();
    let s = generate_robot_session(&g, &RobotSessionSpec::new(2, 30, 10, 77)).unwrap();
    let twin = Twin::new(&g, &TwinSpec::new(77)).unwrap();
    assert_eq!(s.truth, twin.robots[1].truth);
    assert_eq!((s.poses.len(), s.check.len()), (30, 10));
    // The estimated base is close to the true one, but not equal.
    let e = s.tracker_from_base_true.inverse() * s.tracker_from_base_estimated;
    let (t, r) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
    assert!(t > 1e-4 && t < 1.0, "base error {t} mm");
    assert!(r < 0.05, "base error {r} deg");
    // The files read back as written.
    let (name, text) = &s.files[0];
    assert_eq!(name, "robot2_poses.csv");
    let back = parse_poses(name, text.as_bytes()).unwrap();
    assert_eq!(back.len(), 30);
    assert_eq!(back[3].joints_deg, s.poses[3].joints_deg);
    assert_eq!(back[3].target_in_base, s.poses[3].target_in_base);
    let names: Vec<&str> = s.files.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["robot2_poses.csv", "robot2_check.csv", "robot2_truth.json"]
    );
    // Deterministic under the seed.
    let again = generate_robot_session(&g, &RobotSessionSpec::new(2, 30, 10, 77)).unwrap();
    assert_eq!(again, s);
    assert!(generate_robot_session(&g, &RobotSessionSpec::new(3, 30, 10, 77)).is_err());
}

#[test]
fn identification_on_twin_data_beats_the_nominal_model_on_the_check_set() {
    let g = geometry();
    for robot in [1, 2] {
        let s = generate_robot_session(&g, &RobotSessionSpec::new(robot, 150, 60, 2016)).unwrap();
        let r = identify("poses.csv", &s.poses, &g.model, &IdOptions::default()).unwrap();
        let nominal = ChainModel::from_nominal(&g.model);
        let v = validate_model(&r.model, &r.target_in_flange_mm, &s.check);
        let v0 = validate_model(&nominal, &fit_target(&nominal, &s.poses), &s.check);
        eprintln!(
            "robot {robot}: rms {:.4} -> {:.4} mm; check mean {:.4} max {:.4} mm, nominal mean {:.4} max {:.4} mm; unidentifiable {:?}",
            r.rms_before_mm,
            r.rms_after_mm,
            v.mean_mm,
            v.max_mm,
            v0.mean_mm,
            v0.max_mm,
            r.unidentifiable
        );
        assert!(r.unidentifiable.is_empty(), "{:?}", r.unidentifiable);
        // The full twin's joints give under gravity and turn through their
        // gearboxes' lost motion, which a geometric model cannot follow: on
        // seed 2016 robot 1 goes from 1.98 to 0.35 mm RMS, its check set
        // from 2.04 to 0.30 mm mean (0.06 mm with kinematic errors only).
        assert!(r.rms_after_mm < 0.5, "rms after {}", r.rms_after_mm);
        assert!(v0.mean_mm > 0.5, "nominal mean {}", v0.mean_mm);
        assert!(v.mean_mm < v0.mean_mm / 4.0, "{v:?} vs {v0:?}");
        assert!(v.max_mm < 1.0, "{v:?}");
    }
}
