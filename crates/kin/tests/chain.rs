//! The serial-chain model: its nominal chain is the OPW model, its parameter
//! Jacobian is the derivative of its forward kinematics, its inverse
//! kinematics round-trips on a perturbed chain in the requested arm
//! configuration, and its file is checked field by field.

#![allow(clippy::unwrap_used)]

use kin::RobotModel;
use kin::chain::{ChainModel, ChainParam};
use nalgebra::Point3;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn model() -> RobotModel {
    RobotModel::kr500_r2830().unwrap()
}

fn random_joints(m: &RobotModel, rng: &mut ChaCha8Rng) -> [f64; 6] {
    let mut q = [0.0; 6];
    for (qi, [lo, hi]) in q.iter_mut().zip(&m.limits_deg) {
        *qi = rng.random_range(*lo..*hi);
    }
    q
}

/// Every parameter moved: lengths by up to 1 mm, angles by up to 0.05 deg.
fn perturbed(seed: u64) -> ChainModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut c = ChainModel::from_nominal(&model());
    for p in ChainParam::all() {
        let d = if p.is_angle() { 0.05 } else { 1.0 };
        c.set(p, c.get(p) + rng.random_range(-d..d));
    }
    c
}

#[test]
fn nominal_chain_reproduces_the_opw_forward_kinematics() {
    let m = model();
    let c = ChainModel::from_nominal(&m);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..2000 {
        let q = random_joints(&m, &mut rng);
        let a = m.forward(&q);
        let b = c.forward(&q);
        let dp = (a.translation.vector - b.translation.vector).norm();
        let dr = a.rotation.angle_to(&b.rotation);
        assert!(dp < 1e-9 && dr < 1e-12, "q {q:?}: {dp} mm, {dr} rad");
    }
}

#[test]
fn point_jacobian_is_the_derivative_of_the_forward_kinematics() {
    let c = perturbed(3);
    let params = ChainParam::all();
    let target = Point3::new(40.0, 150.0, -20.0);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..20 {
        let q = random_joints(&c.nominal, &mut rng);
        let (p0, jac) = c.point_jacobian(&q, &target, &params);
        assert!((p0 - c.forward(&q) * target).norm() < 1e-9);
        for (k, p) in params.iter().enumerate() {
            let h = 1e-5;
            let mut plus = c.clone();
            plus.set(*p, c.get(*p) + h);
            let mut minus = c.clone();
            minus.set(*p, c.get(*p) - h);
            let numeric = (plus.forward(&q) * target - minus.forward(&q) * target) / (2.0 * h);
            let err = (numeric - jac.column(k)).norm();
            assert!(
                err < 1e-5,
                "{}: analytic {} numeric {numeric}",
                p.name(),
                jac.column(k)
            );
        }
    }
}

#[test]
fn inverse_in_config_round_trips_on_a_perturbed_chain() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut tested = 0;
    for seed in 0..10 {
        let c = perturbed(seed);
        for _ in 0..100 {
            let q = random_joints(&c.nominal, &mut rng);
            // Away from the wrist singularity and the limits, where a nominal
            // seed of the same configuration exists.
            if q[4].abs() < 2.0 || c.nominal.limit_margin_deg(&q) < 1.0 {
                continue;
            }
            let pose = c.forward(&q);
            let config = c.nominal.arm_config(&q);
            let Ok(found) = c.inverse_in_config(&pose, config, &q) else {
                continue;
            };
            let back = c.forward(&found);
            let dp = (back.translation.vector - pose.translation.vector).norm();
            let dr = back.rotation.angle_to(&pose.rotation);
            assert!(dp < 1e-6 && dr < 1e-9, "q {q:?}: {dp} mm {dr} rad");
            assert_eq!(c.nominal.arm_config(&found), config);
            assert!(
                found.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-6),
                "{found:?} vs {q:?}"
            );
            tested += 1;
        }
    }
    assert!(tested > 700, "only {tested} poses had a seed");
}

#[test]
fn inverse_lists_the_solutions_of_a_perturbed_chain() {
    let c = perturbed(21);
    let q = [20.0, -70.0, 100.0, 30.0, 40.0, -20.0];
    let pose = c.forward(&q);
    let all = c.inverse(&pose);
    assert!(all.len() >= 2);
    assert!(
        all.iter()
            .any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-6))
    );
    for s in &all {
        let d = (c.forward(s).translation.vector - pose.translation.vector).norm();
        assert!(d < 1e-6);
    }
}

#[test]
fn chain_file_round_trips_and_names_bad_fields() {
    let c = perturbed(1);
    let text = c.to_json();
    assert_eq!(ChainModel::parse("robot1.json", &text).unwrap(), c);

    let err = ChainModel::parse("robot1.json", "{")
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("robot1.json: "), "{err}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["joints"][2]["zero_deg"] = serde_json::json!(1000.0);
    let err = ChainModel::parse("robot1.json", &v.to_string())
        .unwrap_err()
        .to_string();
    assert!(err.contains("robot1.json: joints[2].zero_deg"), "{err}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["nominal"]["sign_corrections"][0] = serde_json::json!(2);
    let err = ChainModel::parse("robot1.json", &v.to_string())
        .unwrap_err()
        .to_string();
    assert!(err.contains("nominal.sign_corrections A1"), "{err}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["format"] = serde_json::json!("something else");
    let err = ChainModel::parse("robot1.json", &v.to_string())
        .unwrap_err()
        .to_string();
    assert!(err.contains("robot1.json: format"), "{err}");
}

#[test]
fn parameter_names_are_unique_and_read_back() {
    let all = ChainParam::all();
    assert_eq!(all.len(), 54);
    for p in &all {
        assert_eq!(ChainParam::from_name(&p.name()), Some(*p));
    }
}

proptest! {
    #[test]
    fn parse_never_panics(text in ".{0,400}") {
        let _ = ChainModel::parse("x.json", &text);
    }
}
