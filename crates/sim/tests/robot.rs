//! Tests of the simulated robot: the tuned error model, ISO 9283
//! repeatability, the base-frame construction, limits, durations and moves,
//! arm configurations of PTP moves, and LIN moves along their line.
#![allow(clippy::unwrap_used)]

use geom::Point3;
use kin::RobotModel;
use kin::config::ArmConfig;
use nalgebra::{Isometry3, Translation3, Vector3};
use sim::robot::{ErrorModel, HOME_DEG, LinLimits, SimError, SimRobot};

fn world_from_rail() -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(-2500.0, 500.0, 300.0),
        Vector3::new(0.0, 0.0, 0.02),
    )
}

fn robot(seed: u64) -> SimRobot {
    SimRobot::new(
        RobotModel::kr500_r2830().unwrap(),
        world_from_rail(),
        &ErrorModel::default(),
        seed,
    )
}

/// A working pose in front of the robot, clear of limits and singularities.
const WORK: [f64; 6] = [10.0, -70.0, 100.0, 20.0, 45.0, -30.0];

#[test]
fn default_error_model_gives_1_to_2_mm_rms_accuracy() {
    for seed in 1..=8 {
        let acc = robot(seed).absolute_accuracy_mm(500, 99);
        assert!((1.0..=2.0).contains(&acc), "seed {seed}: {acc} mm RMS");
    }
    // The population of simulated robots: most are in the paper's band.
    let mut all: Vec<f64> = (100..140)
        .map(|s| robot(s).absolute_accuracy_mm(300, 7))
        .collect();
    all.sort_by(f64::total_cmp);
    let median = all[all.len() / 2];
    let inside = all.iter().filter(|a| (1.0..=2.0).contains(*a)).count();
    assert!((1.2..=1.8).contains(&median), "median {median}");
    assert!(
        inside * 10 >= all.len() * 8,
        "{inside} of {} in [1, 2] mm",
        all.len()
    );
}

#[test]
fn no_errors_means_truth_is_nominal() {
    let mut r = SimRobot::new(
        RobotModel::kr500_r2830().unwrap(),
        world_from_rail(),
        &ErrorModel::none(),
        3,
    );
    assert_eq!(r.truth.opw_mm, r.nominal.opw_mm);
    assert_eq!(r.truth.offsets_deg, r.nominal.offsets_deg);
    assert_eq!(r.absolute_accuracy_mm(50, 1), 0.0);
    r.move_e1(17000.0).unwrap();
    r.move_joints(WORK).unwrap();
    assert_eq!(r.flange_in_world(), r.flange_in_world_exact());
    let d = r.flange_in_world_exact().translation.vector
        - r.nominal_flange_in_world().translation.vector;
    assert!(d.norm() < 1e-9);
}

#[test]
fn only_lengths_and_a2_to_a6_zeros_are_perturbed() {
    let r = robot(5);
    assert_eq!(r.truth.opw_mm.b, r.nominal.opw_mm.b);
    assert_eq!(r.truth.offsets_deg[0], r.nominal.offsets_deg[0]);
    assert_eq!(r.truth.sign_corrections, r.nominal.sign_corrections);
    assert_eq!(r.truth.limits_deg, r.nominal.limits_deg);
    assert_ne!(r.truth.opw_mm.c2, r.nominal.opw_mm.c2);
    for i in 1..6 {
        assert_ne!(
            r.truth.offsets_deg[i],
            r.nominal.offsets_deg[i],
            "A{}",
            i + 1
        );
    }
    // At E1 = 0 the true base deviates from the nominal one only by the rail's straightness.
    let dev =
        r.world_from_base().translation.vector - r.nominal_world_from_base().translation.vector;
    assert!(dev.norm() <= 2.0_f64.sqrt() * r.errors().rail_straightness_mm + 1e-9);
}

/// ISO 9283 RP = mean(l) + 3 S_l over 30 cycles.
fn iso_rp(r: &mut SimRobot, pose: [f64; 6]) -> f64 {
    let away = [
        pose[0] - 30.0,
        pose[1] + 10.0,
        pose[2] - 20.0,
        pose[3] + 40.0,
        pose[4] - 20.0,
        pose[5] + 60.0,
    ];
    let mut reached = Vec::new();
    for _ in 0..30 {
        r.move_joints(away).unwrap();
        r.move_joints(pose).unwrap();
        reached.push(Point3::from(r.flange_in_world().translation.vector));
    }
    let n = reached.len() as f64;
    let bary = reached.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let l: Vec<f64> = reached.iter().map(|p| (p.coords - bary).norm()).collect();
    let mean = l.iter().sum::<f64>() / n;
    let s = (l.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    mean + 3.0 * s
}

#[test]
fn iso_9283_repeatability_is_about_0_1_mm() {
    for seed in [1, 2, 3, 4, 5] {
        let mut r = robot(seed);
        let rp = iso_rp(&mut r, WORK);
        assert!((0.07..=0.13).contains(&rp), "seed {seed}: RP {rp} mm");
    }
}

#[test]
fn a1_circle_axis_is_the_true_base_z() {
    let mut r = robot(11);
    r.move_e1(12345.0).unwrap();
    let base = r.world_from_base();
    let mut points = Vec::new();
    for k in 0..13 {
        let mut q = WORK;
        q[0] = -150.0 + 25.0 * k as f64;
        r.move_joints(q).unwrap();
        points.push(Point3::from(r.flange_in_world_exact().translation.vector));
    }
    let fit = geom::fit::fit_circle(&points).unwrap();
    let z = base * Vector3::z();
    let angle = fit.circle.normal.cross(&z).norm();
    // Gravity pulls world-down on a base the rail tilts (by about 1e-4
    // rad), so the arm's sag turns a little with A1: nanoradians, and
    // hundredths of a micrometre off the axis.
    assert!(angle < 1e-8, "axis off by {angle} rad");
    // The centre lies on the base's Z axis.
    let origin = Point3::from(base.translation.vector);
    let off = (fit.circle.centre - origin) - z * (fit.circle.centre - origin).dot(&z);
    assert!(
        off.norm() < 1e-4,
        "centre {} mm off the base Z axis",
        off.norm()
    );
    // The rail's straightness error tilts that base against the nominal one.
    let tilt = (r.nominal_world_from_base() * Vector3::z())
        .cross(&z)
        .norm();
    assert!(
        tilt > 1e-7,
        "the true base should tilt with the rail ({tilt})"
    );
}

#[test]
fn move_joints_rejects_out_of_limit_joints_by_name() {
    let mut r = robot(1);
    let before = r.joints_deg();
    let mut q = WORK;
    q[2] = 150.0;
    let e = r.move_joints(q).unwrap_err();
    assert_eq!(
        e,
        SimError::JointOutOfLimits {
            joint: 3,
            value_deg: 150.0,
            min_deg: -100.0,
            max_deg: 144.0
        }
    );
    assert!(e.to_string().contains("A3"), "{e}");
    let mut q = WORK;
    q[4] = f64::NAN;
    assert!(matches!(
        r.move_joints(q),
        Err(SimError::JointOutOfLimits { joint: 5, .. })
    ));
    assert_eq!(r.joints_deg(), before);
    assert!(matches!(
        r.move_e1(30000.5),
        Err(SimError::RailOutOfLimits { .. })
    ));
    assert!(matches!(
        r.move_e1(f64::NAN),
        Err(SimError::RailOutOfLimits { .. })
    ));
    assert_eq!(r.e1_mm(), 0.0);
}

#[test]
fn durations_are_positive_and_scale_with_one_over_speed_factor() {
    let mut a = robot(1);
    let mut b = robot(1);
    b.speed_factor = 4.0;
    let ta = a.move_joints(WORK).unwrap();
    let tb = b.move_joints(WORK).unwrap();
    assert!(ta > 0.0);
    assert!((tb - ta / 4.0).abs() < 1e-12, "{ta} {tb}");
    let ra = a.move_e1(8000.0).unwrap();
    let rb = b.move_e1(8000.0).unwrap();
    // 8 m at 1 m/s and 0.5 m/s^2: T = d / v + v / a = 8 s + 2 s.
    assert!((ra - 10.0).abs() < 1e-9, "{ra}");
    assert!((rb - ra / 4.0).abs() < 1e-12);
    assert_eq!(a.move_joints(WORK).unwrap(), 0.0);
    b.speed_factor = 0.0;
    assert!(matches!(
        b.move_joints(HOME_DEG),
        Err(SimError::InvalidSpec { .. })
    ));
    b.speed_factor = f64::NAN;
    assert!(matches!(b.move_e1(0.0), Err(SimError::InvalidSpec { .. })));
    assert_eq!(b.joints_deg(), WORK);
}

#[test]
fn move_to_reaches_the_pose_in_the_nominal_model_and_near_it_in_truth() {
    let mut r = robot(21);
    let acc = r.absolute_accuracy_mm(1000, 5);
    let targets: Vec<([f64; 6], f64)> = vec![
        (WORK, 4000.0),
        ([-20.0, -60.0, 80.0, -40.0, 60.0, 10.0], 15000.0),
        ([35.0, -85.0, 110.0, 90.0, -50.0, 120.0], 29000.0),
        ([0.0, -45.0, 60.0, 0.0, 30.0, 0.0], 22000.0),
    ];
    let mut sum = 0.0;
    for (q, e1) in &targets {
        let target = r.nominal_world_from_base_at(*e1) * r.nominal.forward(q);
        let t = r.move_to(&target, Some(*e1)).unwrap();
        assert!(t > 0.0);
        assert_eq!(r.e1_mm(), *e1);
        let reached = r.nominal_flange_in_world();
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-6);
        assert!(reached.rotation.angle_to(&target.rotation) < 1e-9);
        let err = (r.flange_in_world_exact().translation.vector - target.translation.vector).norm();
        assert!(
            err > 0.0 && err < 3.0 * acc + 2.0 * r.errors().rail_straightness_mm,
            "{err} mm vs {acc}"
        );
        sum += err * err;
    }
    let rms = (sum / targets.len() as f64).sqrt();
    assert!(rms < 2.0 * acc, "{rms} mm RMS vs accuracy {acc}");
    // Staying put: the closest solution is the current one, no time.
    let here = r.nominal_flange_in_world();
    let q = r.joints_deg();
    assert!(r.move_to(&here, None).unwrap() < 1e-3);
    for (a, b) in q.iter().zip(r.joints_deg()) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn move_to_refuses_what_it_cannot_reach() {
    let mut r = robot(2);
    let far = Isometry3::translation(50_000.0, 0.0, 0.0);
    assert!(matches!(
        r.move_to(&far, None),
        Err(SimError::Unreachable { .. })
    ));
    let target = r.nominal_world_from_base_at(0.0) * r.nominal.forward(&WORK);
    assert!(matches!(
        r.move_to(&target, Some(-1.0)),
        Err(SimError::RailOutOfLimits { .. })
    ));
    let mut bad = target;
    bad.translation.vector.x = f64::INFINITY;
    assert!(matches!(
        r.move_to(&bad, None),
        Err(SimError::NotFinite { .. })
    ));
    assert_eq!(r.joints_deg(), HOME_DEG);
}

#[test]
fn same_seed_same_robot_and_noise_different_seed_different() {
    let (mut a, mut b, mut c) = (robot(7), robot(7), robot(8));
    assert_eq!(a.truth, b.truth);
    assert_ne!(a.truth, c.truth);
    for r in [&mut a, &mut b, &mut c] {
        r.move_joints(WORK).unwrap();
    }
    for _ in 0..5 {
        assert_eq!(a.flange_in_world(), b.flange_in_world());
    }
    assert_ne!(a.flange_in_world(), c.flange_in_world());
    assert_eq!(
        a.absolute_accuracy_mm(100, 1),
        b.absolute_accuracy_mm(100, 1)
    );
}

#[test]
fn rail_straightness_is_smooth_and_of_the_given_amplitude() {
    let r = robot(4);
    let amp = r.errors().rail_straightness_mm;
    let mut max_sag: f64 = 0.0;
    let mut max_wave: f64 = 0.0;
    let mut prev = r.rail_deviation_mm(0.0);
    for k in 1..=300 {
        let d = r.rail_deviation_mm(100.0 * k as f64);
        max_sag = max_sag.max(d.z.abs());
        max_wave = max_wave.max(d.x.abs());
        assert!((d - prev).norm() < 0.05, "jump at {k}");
        prev = d;
    }
    assert!(
        (max_sag - amp).abs() < 1e-3 && (max_wave - amp).abs() < 0.01,
        "{max_sag} {max_wave}"
    );
}

mod no_panics {
    use super::*;
    use proptest::prelude::*;

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![-400.0..400.0, proptest::num::f64::ANY]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn moves_never_panic(q in proptest::array::uniform6(any_f64()), e1 in any_f64(),
                             xyz in proptest::array::uniform3(any_f64()), rot in proptest::array::uniform3(any_f64())) {
            let mut r = robot(1);
            let ok = r.nominal.within_limits(&q) && q.iter().all(|v| v.is_finite());
            prop_assert_eq!(r.move_joints(q).is_ok(), ok);
            let _ = r.move_e1(e1 * 100.0);
            let pose = Isometry3::new(Vector3::new(xyz[0] * 10.0, xyz[1] * 10.0, xyz[2] * 10.0), Vector3::new(rot[0], rot[1], rot[2]));
            let _ = r.move_to(&pose, Some(e1 * 100.0));
            let _ = r.move_to(&pose, None);
            prop_assert!(r.nominal.within_limits(&r.joints_deg()));
            let _ = r.flange_in_world();
        }

        #[test]
        fn odd_error_models_never_panic(a in any_f64(), b in any_f64(), c in any_f64(), d in any_f64()) {
            let e = ErrorModel { link_sigma_mm: a, joint_zero_sigma_deg: b, repeatability_sigma_mm: c, rail_straightness_mm: d, ..ErrorModel::default() };
            let mut r = SimRobot::new(RobotModel::kr500_r2830().unwrap(), world_from_rail(), &e, 3);
            let _ = r.move_joints(WORK);
            let _ = r.move_e1(1000.0);
            let _ = r.flange_in_world();
            let _ = r.absolute_accuracy_mm(3, 1);
        }
    }
}

fn close(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
}

#[test]
fn a_ptp_with_a_configuration_takes_exactly_that_solution() {
    let mut r = robot(3);
    let target = r.nominal_world_from_base_at(2000.0) * r.nominal.forward(&WORK);
    let base = r.nominal_world_from_base_at(2000.0);
    let solutions = r.nominal.inverse(&(base.inverse() * target));
    let others: Vec<_> = solutions
        .iter()
        .filter(|s| s.within_limits && !close(&s.joints_deg, &WORK, 1e-6))
        .collect();
    assert!(others.len() >= 3, "{solutions:?}");
    // From home, every in-limit solution is reached by its own configuration,
    // whichever is nearest.
    for s in others.iter().map(|s| s.joints_deg).chain([WORK]) {
        r.move_joints(HOME_DEG).unwrap();
        let c = r.nominal.arm_config(&s);
        r.move_ptp(&target, Some(2000.0), Some(c)).unwrap();
        assert!(
            close(&r.joints_deg(), &s, 1e-6),
            "{c}: {:?}",
            r.joints_deg()
        );
        assert_eq!(r.nominal.arm_config(&r.joints_deg()), c);
    }
    // Without a configuration: the nearest, as move_to.
    r.move_joints(WORK).unwrap();
    r.move_ptp(&target, Some(2000.0), None).unwrap();
    assert!(close(&r.joints_deg(), &WORK, 1e-6));
}

#[test]
fn a_ptp_refuses_a_configuration_without_a_solution_within_limits() {
    let mut r = robot(4);
    // A1 = 170: its other turn, -190, is outside the +/-185 limit.
    let q = [170.0, -70.0, 100.0, 20.0, 45.0, -30.0];
    let target = r.nominal_world_from_base_at(0.0) * r.nominal.forward(&q);
    let mine = r.nominal.arm_config(&q);
    let turned = ArmConfig::new(mine.status(), mine.turn() | 1).unwrap();
    let err = r.move_ptp(&target, Some(0.0), Some(turned)).unwrap_err();
    match &err {
        SimError::Unreachable { reason } => {
            assert!(
                reason.contains("no solution in configuration S"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(r.joints_deg(), HOME_DEG);
    // In its own configuration the robot goes (to A1 = 170).
    r.move_ptp(&target, Some(0.0), Some(mine)).unwrap();
    assert!(close(&r.joints_deg(), &q, 1e-6));
}

/// A robot with no errors, at `q` on E1 = 1000.
fn exact_at(q: [f64; 6]) -> SimRobot {
    let mut r = SimRobot::new(
        RobotModel::kr500_r2830().unwrap(),
        world_from_rail(),
        &ErrorModel::none(),
        1,
    );
    r.move_e1(1000.0).unwrap();
    r.move_joints(q).unwrap();
    r
}

#[test]
fn a_lin_goes_along_its_line_in_the_modelled_time() {
    let mut r = exact_at(WORK);
    // 200 mm back along the flange's X axis (the tool axis), same orientation.
    let start = r.nominal_flange_in_world();
    let target = start * Translation3::new(-200.0, 0.0, 0.0);
    let c = r.nominal.arm_config(&WORK);
    let t = r.move_lin(&target, None, Some(c)).unwrap();
    let l = LinLimits::default();
    let expected = kin::motion::linear_duration(
        200.0,
        0.0,
        l.speed_mm_s,
        l.accel_mm_s2,
        l.rot_speed_deg_s,
        l.rot_accel_deg_s2,
    )
    .unwrap();
    assert!((t - expected).abs() < 1e-9, "{t} vs {expected}");
    let reached = r.nominal_flange_in_world();
    assert!((reached.translation.vector - target.translation.vector).norm() < 1e-6);
    assert_eq!(r.nominal.arm_config(&r.joints_deg()), c);
    // And back, without a configuration: the continuous solution, WORK again.
    r.move_lin(&start, None, None).unwrap();
    assert!(close(&r.joints_deg(), &WORK, 1e-6), "{:?}", r.joints_deg());
    // A LIN with the rail moving: the flange stays, the rail takes the time.
    let here = r.nominal_flange_in_world();
    let t = r.move_lin(&here, Some(1300.0), None).unwrap();
    assert_eq!(r.e1_mm(), 1300.0);
    let rail = r.nominal.rail.unwrap();
    let rail_t = kin::motion::rail_duration(300.0, rail.speed_mm_s, rail.accel_mm_s2).unwrap();
    assert!((t - rail_t).abs() < 1e-9);
    assert!(
        (r.nominal_flange_in_world().translation.vector - here.translation.vector).norm() < 1e-6
    );
}

#[test]
fn a_lin_refuses_to_change_the_status() {
    // Through the wrist singularity: A5 from +5 to -5 deg (only the flange turns).
    let from = [10.0, -80.0, 100.0, 20.0, 5.0, 30.0];
    let to = [10.0, -80.0, 100.0, 20.0, -5.0, 30.0];
    let mut r = exact_at(from);
    let target = r.nominal_world_from_base_at(1000.0) * r.nominal.forward(&to);
    let err = r.move_lin(&target, None, None).unwrap_err();
    match &err {
        SimError::LinPath { reason } => {
            assert!(reason.contains("Status changes from 2 to 6"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(r.joints_deg(), from);
    // A PTP may: it takes the solution of the configuration asked for.
    r.move_ptp(&target, None, Some(r.nominal.arm_config(&to)))
        .unwrap();
    assert!(close(&r.joints_deg(), &to, 1e-6));
    // A LIN asked for another Status than the current one is refused at once.
    let mut r = exact_at(WORK);
    let here = r.nominal_flange_in_world();
    let c = r.nominal.arm_config(&WORK);
    let flipped = ArmConfig::new(c.status() ^ 4, c.turn() ^ 16).unwrap();
    assert!(matches!(
        r.move_lin(&here, None, Some(flipped)),
        Err(SimError::LinPath { .. })
    ));
    assert_eq!(r.joints_deg(), WORK);
}

#[test]
fn a_lin_follows_the_turn_bits_and_must_end_in_its_configuration() {
    // A6 from +5 to -5 deg: no singularity, but Turn bit 5 changes on the way.
    let from = [10.0, -80.0, 100.0, 20.0, 40.0, 5.0];
    let to = [10.0, -80.0, 100.0, 20.0, 40.0, -5.0];
    let mut r = exact_at(from);
    let target = r.nominal_world_from_base_at(1000.0) * r.nominal.forward(&to);
    // Asked to end in the start's configuration (A6 >= 0): it cannot.
    let err = r
        .move_lin(&target, None, Some(r.nominal.arm_config(&from)))
        .unwrap_err();
    assert!(
        matches!(&err, SimError::LinPath { reason } if reason.contains("ends in")),
        "{err:?}"
    );
    assert_eq!(r.joints_deg(), from);
    let t = r
        .move_lin(&target, None, Some(r.nominal.arm_config(&to)))
        .unwrap();
    assert!(close(&r.joints_deg(), &to, 1e-6), "{:?}", r.joints_deg());
    // 10 deg about the flange's own axis at 70 deg/s and 140 deg/s^2.
    let expected = kin::motion::linear_duration(0.0, 10.0, 500.0, 1000.0, 70.0, 140.0).unwrap();
    assert!((t - expected).abs() < 1e-6, "{t} vs {expected}");
}

#[test]
fn a_lin_refuses_a_line_that_leaves_the_limits_or_the_reach() {
    // A5 = 115 and turning further: the line would take A5 past its 120 deg limit.
    let from = [0.0, -80.0, 100.0, 0.0, 115.0, 0.0];
    let to = [0.0, -80.0, 100.0, 0.0, 125.0, 0.0];
    let mut r = exact_at(from);
    let model = r.nominal.clone();
    let target = r.nominal_world_from_base_at(1000.0) * model.forward(&to);
    let err = r.move_lin(&target, None, None).unwrap_err();
    assert!(
        matches!(&err, SimError::LinPath { reason } if reason.contains("A5")),
        "{err:?}"
    );
    // Far out of reach along the way.
    let far = r.nominal_flange_in_world() * Translation3::new(6000.0, 0.0, 0.0);
    assert!(matches!(
        r.move_lin(&far, None, None),
        Err(SimError::LinPath { .. })
    ));
    assert_eq!(r.joints_deg(), from);
}
