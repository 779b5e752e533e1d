//! Kinematic identification (`calib::robot`) and its pose file
//! (`calib::poses`): exact recovery of a perturbed chain from noise-free
//! data, the parameters a degenerate pose set cannot identify, refused
//! inputs, and the parser's properties.

#![allow(clippy::unwrap_used)]

use calib::poses::{PoseMeasurement, format_poses, parse_poses};
use calib::robot::{IdOptions, identify, validate_model};
use kin::RobotModel;
use kin::chain::{ChainModel, ChainParam};
use nalgebra::{Point3, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn nominal() -> RobotModel {
    RobotModel::kr500_r2830().unwrap()
}

fn random_joints(m: &RobotModel, rng: &mut ChaCha8Rng) -> [f64; 6] {
    let mut q = [0.0; 6];
    for (qi, [lo, hi]) in q.iter_mut().zip(&m.limits_deg) {
        *qi = rng.random_range(*lo..*hi);
    }
    q
}

fn measure(truth: &ChainModel, target: &Vector3<f64>, joints: &[[f64; 6]]) -> Vec<PoseMeasurement> {
    joints
        .iter()
        .enumerate()
        .map(|(i, q)| PoseMeasurement {
            name: format!("P{:03}", i + 1),
            joints_deg: *q,
            target_in_base: truth.forward(q) * Point3::from(*target),
            line: i + 2,
        })
        .collect()
}

#[test]
fn noise_free_data_give_back_the_perturbed_parameters() {
    let m = nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let joints: Vec<[f64; 6]> = (0..150).map(|_| random_joints(&m, &mut rng)).collect();
    let target = Vector3::new(40.0, 150.0, 20.0);
    // Which parameters the identification keeps, learnt on the nominal chain.
    let exact = measure(&ChainModel::from_nominal(&m), &target, &joints);
    let first = identify("nominal.csv", &exact, &m, &IdOptions::default()).unwrap();
    assert!(
        first.unidentifiable.is_empty(),
        "{:?}",
        first.unidentifiable
    );
    assert!(first.rms_after_mm < 1e-9);
    // Perturb exactly those: lengths by up to 1 mm, angles by up to 0.05 deg.
    let mut truth = ChainModel::from_nominal(&m);
    let mut kept = Vec::new();
    for p in &first.parameters {
        if let Some(c) = ChainParam::from_name(&p.name) {
            let d = if c.is_angle() { 0.05 } else { 1.0 };
            truth.set(c, truth.get(c) + rng.random_range(-d..d));
            kept.push(c);
        }
    }
    assert_eq!(kept.len(), 24, "the minimal chain for points on the flange");
    let data = measure(&truth, &target, &joints);
    let r = identify("truth.csv", &data, &m, &IdOptions::default()).unwrap();
    assert!(r.rms_before_mm > 0.5, "rms before {}", r.rms_before_mm);
    assert!(r.rms_after_mm < 1e-8, "rms after {}", r.rms_after_mm);
    for c in &kept {
        let p = r.parameters.iter().find(|p| p.name == c.name()).unwrap();
        assert!(
            (p.identified - truth.get(*c)).abs() < 1e-7,
            "{}: identified {} truth {}",
            p.name,
            p.identified,
            truth.get(*c)
        );
    }
    assert!((r.target_in_flange_mm - target).norm() < 1e-7);
    // And the model predicts new poses exactly.
    let fresh: Vec<[f64; 6]> = (0..100).map(|_| random_joints(&m, &mut rng)).collect();
    let check = validate_model(
        &r.model,
        &r.target_in_flange_mm,
        &measure(&truth, &target, &fresh),
    );
    assert!(check.max_mm < 1e-7, "{check:?}");
    assert!(r.observability.o1 > 0.0 && r.observability.condition_number >= 1.0);
    assert_eq!(r.observability.parameters, r.parameters.len());
    // The parameters no point measurement separates are named.
    for name in ["A6 zero", "base rz", "flange z", "A6 z"] {
        assert!(
            r.redundant.iter().any(|n| n == name),
            "{name}: {:?}",
            r.redundant
        );
    }
}

#[test]
fn a_pose_set_that_never_moves_a6_names_what_it_cannot_identify() {
    let m = nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let joints: Vec<[f64; 6]> = (0..120)
        .map(|_| {
            let mut q = random_joints(&m, &mut rng);
            q[5] = 30.0;
            q
        })
        .collect();
    let mut truth = ChainModel::from_nominal(&m);
    truth.set(
        ChainParam::JointZero(2),
        truth.get(ChainParam::JointZero(2)) + 0.02,
    );
    let data = measure(&truth, &Vector3::new(40.0, 150.0, 20.0), &joints);
    let r = identify("a6_fixed.csv", &data, &m, &IdOptions::default()).unwrap();
    // A6's axis cannot be placed without turning it (its zero is always
    // the target's angle about it, so never in the minimal set).
    for name in ["A6 x", "A6 tilt x"] {
        assert!(
            r.unidentifiable.iter().any(|n| n == name),
            "{name}: {:?}",
            r.unidentifiable
        );
    }
    assert!(
        r.parameters
            .iter()
            .all(|p| !r.unidentifiable.contains(&p.name))
    );
    // What it can identify still fits.
    assert!(r.rms_after_mm < 1e-8, "{}", r.rms_after_mm);
}

#[test]
fn too_few_poses_and_poses_outside_the_limits_are_refused() {
    let m = nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let joints: Vec<[f64; 6]> = (0..5).map(|_| random_joints(&m, &mut rng)).collect();
    let data = measure(
        &ChainModel::from_nominal(&m),
        &Vector3::new(0.0, 150.0, 0.0),
        &joints,
    );
    let err = identify("few.csv", &data, &m, &IdOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("few.csv: 5 poses give 15 equations"),
        "{err}"
    );

    let mut bad = data.clone();
    bad[2].joints_deg[1] = 50.0;
    let err = identify("bad.csv", &bad, &m, &IdOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("bad.csv: line 4: pose \"P003\""), "{err}");
}

#[test]
fn bad_rows_are_named_by_file_and_line() {
    let cases: [(&str, &str); 5] = [
        (
            "name,a1,a2,a3,a4,a5,a6,x,y\n",
            "p.csv:1: expected the header",
        ),
        (
            "name,a1,a2,a3,a4,a5,a6,x,y,z\n# c\nP1,0,0,0,0,0,0,1,2\n",
            "p.csv:3: expected 10 fields",
        ),
        (
            "name,a1,a2,a3,a4,a5,a6,x,y,z\nP1,0,0,zero,0,0,0,1,2,3\n",
            "p.csv:2: a3 is not a number: \"zero\"",
        ),
        (
            "name,a1,a2,a3,a4,a5,a6,x,y,z\nP1,0,0,0,0,0,0,1,inf,3\n",
            "p.csv:2: y is not finite",
        ),
        ("name,a1,a2,a3,a4,a5,a6,x,y,z\n\n", "p.csv: no poses found"),
    ];
    for (text, want) in cases {
        let err = parse_poses("p.csv", text.as_bytes())
            .unwrap_err()
            .to_string();
        assert!(err.starts_with(want), "{err:?} should start with {want:?}");
    }
    let err = parse_poses(
        "p.csv",
        b"name,a1,a2,a3,a4,a5,a6,x,y,z\n,1,2,3,4,5,6,7,8,9\n",
    )
    .unwrap_err()
    .to_string();
    assert_eq!(err, "p.csv:2: pose name is empty");
}

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e6..1e6f64,
        Just(0.0),
        Just(-0.0),
        Just(1e-300),
        Just(f64::MAX)
    ]
}

fn pose() -> impl Strategy<Value = PoseMeasurement> {
    (
        "[A-Za-z0-9_:.-]{1,12}",
        proptest::array::uniform6(finite()),
        proptest::array::uniform3(finite()),
    )
        .prop_map(|(name, joints_deg, [x, y, z])| PoseMeasurement {
            name,
            joints_deg,
            target_in_base: Point3::new(x, y, z),
            line: 0,
        })
}

proptest! {
    #[test]
    fn parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = parse_poses("fuzz.csv", &bytes);
    }

    #[test]
    fn parser_never_panics_on_near_valid_text(
        rows in proptest::collection::vec("[A-Za-z0-9,.eE+ -]{0,60}", 0..8)
    ) {
        let text = format!("name,a1,a2,a3,a4,a5,a6,x,y,z\n{}", rows.join("\n"));
        if let Err(e) = parse_poses("fuzz.csv", text.as_bytes()) {
            prop_assert!(e.to_string().starts_with("fuzz.csv"));
        }
    }

    #[test]
    fn format_then_parse_round_trips(poses in proptest::collection::vec(pose(), 1..20)) {
        let back = parse_poses("rt.csv", format_poses(&poses).as_bytes()).unwrap();
        prop_assert_eq!(back.len(), poses.len());
        for (i, (a, b)) in back.iter().zip(&poses).enumerate() {
            prop_assert_eq!(&a.name, &b.name);
            prop_assert_eq!(a.joints_deg, b.joints_deg);
            prop_assert_eq!(a.target_in_base, b.target_in_base);
            prop_assert_eq!(a.line, i + 2);
        }
    }
}

#[test]
fn a_known_target_makes_the_flange_offset_and_a6_zero_identifiable() {
    let m = nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let joints: Vec<[f64; 6]> = (0..150).map(|_| random_joints(&m, &mut rng)).collect();
    let target = Vector3::new(60.0, 150.0, 0.0);
    let mut truth = ChainModel::from_nominal(&m);
    let flange_z = ChainParam::FlangePosition(2);
    let a6_zero = ChainParam::JointZero(5);
    let a3_z = ChainParam::JointPosition(2, 2);
    truth.set(flange_z, truth.get(flange_z) + 0.7);
    truth.set(a6_zero, truth.get(a6_zero) + 0.02);
    truth.set(a3_z, truth.get(a3_z) - 0.5);
    let data = measure(&truth, &target, &joints);
    let options = IdOptions {
        known_target_mm: Some([60.0, 150.0, 0.0]),
        ..IdOptions::default()
    };
    let r = identify("known.csv", &data, &m, &options).unwrap();
    assert!(r.parameters.iter().all(|p| !p.name.starts_with("target")));
    for c in [flange_z, a6_zero, a3_z] {
        let p = r.parameters.iter().find(|p| p.name == c.name()).unwrap();
        assert!(
            (p.identified - truth.get(c)).abs() < 1e-7,
            "{}: {} vs {}",
            p.name,
            p.identified,
            truth.get(c)
        );
    }
    assert_eq!(r.target_in_flange_mm, target);
    assert!(r.rms_after_mm < 1e-8);
}
