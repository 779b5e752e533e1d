//! Kinematics of the shipped KR 500 R2830 model: KUKA conventions, FK/IK round
//! trips over the joint space and near singularities, and agreement with the
//! independent rs-opw-kinematics solver.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use kin::RobotModel;
use kin::model::{KR500_R2830_JSON, ModelError};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use rs_opw_kinematics::kinematic_traits::Kinematics;
use rs_opw_kinematics::kinematics_impl::OPWKinematics;
use rs_opw_kinematics::parameters::opw_kinematics::Parameters;

fn model() -> RobotModel {
    RobotModel::kr500_r2830().unwrap()
}

fn reference(m: &RobotModel) -> OPWKinematics {
    let o = m.opw_mm;
    let mut p = Parameters::new();
    p.a1 = o.a1 / 1000.0;
    p.a2 = o.a2 / 1000.0;
    p.b = o.b / 1000.0;
    p.c1 = o.c1 / 1000.0;
    p.c2 = o.c2 / 1000.0;
    p.c3 = o.c3 / 1000.0;
    p.c4 = o.c4 / 1000.0;
    p.offsets = m.offsets_deg.map(f64::to_radians);
    p.sign_corrections = m.sign_corrections;
    OPWKinematics::new(p)
}

fn pose_diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

fn joints_close(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
}

#[test]
fn shipped_model_parses() {
    let m = model();
    assert_eq!(m.name, "KUKA KR 500 R2830");
    assert_eq!(m.sign_corrections, [-1, 1, 1, -1, 1, -1]);
}

#[test]
fn home_position_in_kuka_conventions() {
    // KUKA home (0, -90, 90, 0, 0, 0): arm up, forearm forward, flange frame
    // parallel to the base frame with X out of the flange.
    let m = model();
    let f = m.forward(&[0.0, -90.0, 90.0, 0.0, 0.0, 0.0]);
    let o = m.opw_mm;
    let expected = Vector3::new(o.a1 + o.c3 + o.c4, 0.0, o.c1 + o.c2 - o.a2);
    assert!(
        (f.translation.vector - expected).norm() < 1e-9,
        "{:?}",
        f.translation.vector
    );
    assert!(f.rotation.angle() < 1e-12);
    // A5 = 90 deg points the flange down: KUKA B = 90.
    let down = geom::frame::Kuka::from_isometry(&m.forward(&[0.0, -90.0, 90.0, 0.0, 90.0, 0.0]));
    assert!((down.b - 90.0).abs() < 1e-9, "{down:?}");
    // Positive A1 turns the arm clockwise seen from above (KUKA), to -Y.
    let turned = m.forward(&[30.0, -90.0, 90.0, 0.0, 0.0, 0.0]);
    assert!(turned.translation.vector.y < -100.0);
}

#[test]
fn forward_matches_rs_opw_kinematics() {
    let m = model();
    let r = reference(&m);
    let mut rng_state = 12345u64;
    let mut next = || {
        rng_state = rng_state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (rng_state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..500 {
        let mut q = [0.0; 6];
        for (i, v) in q.iter_mut().enumerate() {
            let [lo, hi] = m.limits_deg[i];
            *v = lo + (hi - lo) * next();
        }
        let ours = m.forward_tool0(&q);
        let theirs = r.forward(&q.map(f64::to_radians));
        let t = theirs.translation;
        let qr = theirs.rotation;
        let theirs_iso = Isometry3::from_parts(
            Translation3::new(t.x * 1000.0, t.y * 1000.0, t.z * 1000.0),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qr.w, qr.x, qr.y, qr.z)),
        );
        let (dp, dr) = pose_diff(&ours, &theirs_iso);
        assert!(dp < 1e-6 && dr < 1e-9, "q {q:?}: {dp} mm, {dr} rad");
    }
}

#[test]
fn inverse_matches_rs_opw_kinematics() {
    let m = model();
    let r = reference(&m);
    for q in [
        [10.0, -80.0, 100.0, 20.0, 40.0, -30.0],
        [-120.0, -45.0, 60.0, -150.0, -75.0, 170.0],
        [170.0, -110.0, 130.0, 300.0, 100.0, -300.0],
        [0.0, -90.0, 90.0, 0.0, 30.0, 0.0],
    ] {
        let ours = m.inverse(&m.forward(&q));
        let theirs = r.inverse(&r.forward(&q.map(f64::to_radians)));
        // Every reference solution, wrapped into (-180, 180], is one of ours.
        for t in &theirs {
            let t_deg = t.map(|v| geom::frame::wrap_deg(v.to_degrees()));
            assert!(
                ours.iter().any(|s| joints_close(
                    &s.joints_deg.map(geom::frame::wrap_deg),
                    &t_deg,
                    1e-6
                )),
                "reference solution {t_deg:?} missing for {q:?}"
            );
        }
        assert!(!theirs.is_empty());
    }
}

fn joint_strategy() -> impl Strategy<Value = [f64; 6]> {
    (
        -185.0..185.0f64,
        -130.0..20.0f64,
        -100.0..144.0f64,
        -350.0..350.0f64,
        -120.0..120.0f64,
        -350.0..350.0f64,
    )
        .prop_map(|(a, b, c, d, e, f)| [a, b, c, d, e, f])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn ik_of_fk_contains_the_joints(q in joint_strategy()) {
        let m = model();
        let pose = m.forward(&q);
        let sols = m.inverse(&pose);
        // Away from the wrist singularity the original joints are among the solutions.
        if q[4].abs() > 1e-3 {
            prop_assert!(sols.iter().any(|s| joints_close(&s.joints_deg, &q, 1e-6)), "q {:?} not in {:?}", q, sols);
        }
        for s in &sols {
            let (dp, dr) = pose_diff(&m.forward(&s.joints_deg), &pose);
            prop_assert!(dp < 1e-6 && dr < 1e-9);
            prop_assert_eq!(s.within_limits, m.within_limits(&s.joints_deg));
        }
        // Limit-respecting solutions come first.
        let first_out = sols.iter().position(|s| !s.within_limits).unwrap_or(sols.len());
        prop_assert!(sols[first_out..].iter().all(|s| !s.within_limits));
    }

    #[test]
    fn wrist_singularity_keeps_the_pose(q in joint_strategy(), a5 in -1e-7..1e-7f64) {
        let m = model();
        let mut q = q;
        q[4] = a5;
        let pose = m.forward(&q);
        let sols = m.inverse(&pose);
        prop_assert!(!sols.is_empty());
        for s in &sols {
            let (dp, dr) = pose_diff(&m.forward(&s.joints_deg), &pose);
            prop_assert!(dp < 1e-6 && dr < 1e-9);
        }
        // A4 + A6 (with their signs) is what matters at A5 = 0.
        let sum = |j: &[f64; 6]| geom::frame::wrap_deg(-(j[3] + j[5]));
        prop_assert!(sols.iter().any(|s| (geom::frame::wrap_deg(sum(&s.joints_deg) - sum(&q))).abs() < 1e-4));
    }
}

#[test]
fn out_of_reach_gives_no_solution() {
    let m = model();
    let far = Isometry3::translation(5000.0, 0.0, 1000.0);
    assert!(m.inverse(&far).is_empty());
    let nan = Isometry3::translation(f64::NAN, 0.0, 1000.0);
    assert!(m.inverse(&nan).is_empty());
}

#[test]
fn stretched_elbow_and_shoulder_singularity() {
    let m = model();
    // Elbow stretched: forearm in line with the upper arm (internal q3 = -psi3).
    let psi3 = m.opw_mm.a2.atan2(m.opw_mm.c3).to_degrees();
    let q = [20.0, -60.0, -psi3, 10.0, 30.0, 5.0];
    let pose = m.forward(&q);
    let sols = m.inverse(&pose);
    assert!(
        sols.iter().any(|s| joints_close(&s.joints_deg, &q, 1e-4)),
        "{sols:?}"
    );
    // Wrist centre on the A1 axis.
    let mut found = false;
    for (a2, a3) in (-130..=20).flat_map(|a2| (-100..=144).map(move |a3| (a2, a3))) {
        let q = [0.0, a2 as f64, a3 as f64, 0.0, 45.0, 0.0];
        let wc = m.wrist_centre(&q);
        if wc.x.hypot(wc.y) < 20.0 {
            found = true;
            for s in m.inverse(&m.forward(&q)) {
                let (dp, dr) = pose_diff(&m.forward(&s.joints_deg), &m.forward(&q));
                assert!(dp < 1e-6 && dr < 1e-9);
            }
        }
    }
    assert!(found, "no shoulder-singular configuration in the sweep");
}

#[test]
fn bad_model_files_are_named() {
    let err = RobotModel::parse("m.json", "{").unwrap_err();
    assert!(matches!(err, ModelError::Syntax { .. }));
    let swap = |from: &str, to: &str| KR500_R2830_JSON.replacen(from, to, 1);
    for (text, field) in [
        (swap("\"tandem-robot-model\"", "\"other\""), "format"),
        (swap("\"version\": 1", "\"version\": 9"), "version"),
        (
            swap("[-1, 1, 1, -1, 1, -1]", "[-1, 2, 1, -1, 1, -1]"),
            "sign_corrections A2",
        ),
        (swap("[-185.0, 185.0]", "[185.0, -185.0]"), "limits_deg A1"),
        (swap("80.0, 75.0", "-80.0, 75.0"), "speed_deg_s A1"),
        (
            swap("\"axis\": [0.0, 1.0, 0.0]", "\"axis\": [0.0, 2.0, 0.0]"),
            "rail.axis",
        ),
    ] {
        match RobotModel::parse("m.json", &text) {
            Err(ModelError::Value { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// The model-file decoder never panics: on arbitrary text, and on the
    /// shipped file with a stretch of it replaced by arbitrary text.
    #[test]
    fn model_parser_never_panics(text in ".{0,400}", at in 0usize..1400, cut in 0usize..40, insert in ".{0,20}") {
        let _ = RobotModel::parse("m.json", &text);
        let s = KR500_R2830_JSON;
        let mut start = at.min(s.len());
        while !s.is_char_boundary(start) {
            start -= 1;
        }
        let mut end = (start + cut).min(s.len());
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        let mutated = format!("{}{}{}", &s[..start], insert, &s[end..]);
        if let Err(e) = RobotModel::parse("m.json", &mutated) {
            prop_assert!(e.to_string().starts_with("m.json: "));
        }
    }
}
