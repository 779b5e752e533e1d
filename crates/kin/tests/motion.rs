//! Motion durations against hand-computed values, and the invariants of the
//! profiles (limits respected, ends exact, joints synchronised, duration
//! minimal) checked by sampling, with property tests over random moves.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use kin::motion::{JointMove, MotionError, Profile, linear_duration, rail_duration};
use proptest::prelude::*;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// Samples `n + 1` instants over `[0, duration]`; checks the profile stays
/// within its limits, moves monotonically, and that finite differences of
/// the position agree with the limits.
fn check_profile_limits(p: &Profile, v_max: f64, a_max: f64) {
    let n = 1000;
    let tt = p.duration();
    let d = p.distance();
    let dt = tt / n as f64;
    let mut prev = p.at(0.0).0;
    let positions: Vec<f64> = (0..=n).map(|k| p.at(k as f64 * dt).0).collect();
    let round = 8.0 * f64::EPSILON * (d.abs() + 1.0);
    for k in 0..=n {
        let (s, v) = p.at(k as f64 * dt);
        assert!(
            v.abs() <= v_max * (1.0 + 1e-12),
            "|v| {v} > {v_max} at sample {k}"
        );
        assert!(v * d >= 0.0, "velocity {v} against the direction of {d}");
        // Monotone towards the target.
        assert!(
            (s - prev) * d.signum() >= -round,
            "position went back at sample {k}"
        );
        prev = s;
    }
    if dt > 0.0 {
        for k in 1..n {
            let vel = (positions[k + 1] - positions[k - 1]) / (2.0 * dt);
            assert!(vel.abs() <= v_max * (1.0 + 1e-9) + round / dt);
            let acc = (positions[k + 1] - 2.0 * positions[k] + positions[k - 1]) / (dt * dt);
            assert!(
                acc.abs() <= a_max * (1.0 + 1e-6) + 4.0 * round / (dt * dt),
                "|a| {acc} > {a_max} at sample {k}"
            );
        }
    }
}

#[test]
fn trapezoid_hand_values() {
    // 1000 mm at 500 mm/s and 1000 mm/s²: 0.5 s up, 1.5 s cruise, 0.5 s down.
    let p = Profile::new(1000.0, 500.0, 1000.0).unwrap();
    assert!(close(p.duration(), 2.5, 1e-12));
    assert!(close(p.accel_time(), 0.5, 1e-12));
    assert!(close(p.peak_velocity(), 500.0, 1e-9));
    assert!(close(p.acceleration(), 1000.0, 1e-9));
    assert!(!p.is_triangular());
    // Phase boundaries: 125 mm after the ramp, 875 mm when braking starts.
    assert!(close(p.at(0.5).0, 125.0, 1e-9));
    assert!(close(p.at(2.0).0, 875.0, 1e-9));
    assert!(close(p.at(1.25).0, 500.0, 1e-9));
    assert!(close(p.at(1.25).1, 500.0, 1e-9));
    // Negative distance: same timing, mirrored.
    let n = Profile::new(-1000.0, 500.0, 1000.0).unwrap();
    assert_eq!(n.duration(), p.duration());
    assert!(close(n.at(0.5).0, -125.0, 1e-9));
    assert!(close(n.at(1.0).1, -500.0, 1e-9));
    assert_eq!(n.at(n.duration()), (-1000.0, 0.0));
}

#[test]
fn triangle_hand_values() {
    // 100 mm < v²/a = 250 mm: triangle, ta = sqrt(100/1000) s, peak sqrt(1e5) mm/s.
    let p = Profile::new(100.0, 500.0, 1000.0).unwrap();
    assert!(p.is_triangular());
    assert!(close(p.accel_time(), 0.1f64.sqrt(), 1e-12));
    assert!(close(p.duration(), 2.0 * 0.1f64.sqrt(), 1e-12));
    assert!(close(p.peak_velocity(), 1e5f64.sqrt(), 1e-9));
    assert!(close(p.at(p.accel_time()).0, 50.0, 1e-9));
    assert!(close(p.at(p.accel_time()).1, 1e5f64.sqrt(), 1e-9));
}

#[test]
fn triangle_trapezoid_switch_point() {
    // v²/a = 250: both shapes coincide, T = 250/500 + 0.5 = 2 sqrt(0.25) = 1 s.
    let (v, a) = (500.0, 1000.0);
    let switch = v * v / a;
    let at = Profile::new(switch, v, a).unwrap();
    assert!(close(at.duration(), 1.0, 1e-12));
    assert!(close(at.accel_time(), 0.5, 1e-12));
    assert!(close(at.peak_velocity(), v, 1e-9));
    let below = Profile::new(switch * (1.0 - 1e-6), v, a).unwrap();
    let above = Profile::new(switch * (1.0 + 1e-6), v, a).unwrap();
    assert!(below.is_triangular());
    assert!(!above.is_triangular());
    assert!(below.peak_velocity() < v);
    assert!(close(above.peak_velocity(), v, 1e-12));
    // The duration is continuous through the switch.
    assert!(close(below.duration(), 1.0, 1e-6));
    assert!(close(above.duration(), 1.0, 1e-6));
    // Triangle formula below, trapezoid formula above.
    assert!(close(
        below.duration(),
        2.0 * (switch * (1.0 - 1e-6) / a).sqrt(),
        1e-12
    ));
    assert!(close(
        above.duration(),
        switch * (1.0 + 1e-6) / v + v / a,
        1e-12
    ));
}

#[test]
fn profile_ends_and_clamping() {
    for d in [1000.0, 100.0, -37.5, 250.0] {
        let p = Profile::new(d, 500.0, 1000.0).unwrap();
        assert_eq!(p.at(0.0), (0.0, 0.0));
        assert_eq!(p.at(p.duration()), (d, 0.0));
        assert_eq!(p.at(-5.0), (0.0, 0.0));
        assert_eq!(p.at(p.duration() + 5.0), (d, 0.0));
        assert_eq!(p.at(f64::INFINITY), (d, 0.0));
        assert_eq!(p.at(f64::NEG_INFINITY), (0.0, 0.0));
        assert_eq!(p.at(f64::NAN), (0.0, 0.0));
        // Just before the end: close to the target, slow.
        let (s, v) = p.at(p.duration() * (1.0 - 1e-9));
        assert!(close(s, d, 1e-6) && v.abs() < 1e-3);
    }
}

#[test]
fn profile_limits_sampled() {
    for (d, v, a) in [
        (1000.0, 500.0, 1000.0),
        (100.0, 500.0, 1000.0),
        (-3.0, 1.0, 1.0),
        (250.0, 500.0, 1000.0),
    ] {
        check_profile_limits(&Profile::new(d, v, a).unwrap(), v, a);
    }
}

#[test]
fn zero_length_moves_take_no_time() {
    let p = Profile::new(0.0, 500.0, 1000.0).unwrap();
    assert_eq!(p.duration(), 0.0);
    assert_eq!(p.at(0.0), (0.0, 0.0));
    assert_eq!(p.at(1.0), (0.0, 0.0));
    assert_eq!(rail_duration(0.0, 1000.0, 500.0).unwrap(), 0.0);
    assert_eq!(
        linear_duration(0.0, 0.0, 200.0, 1000.0, 60.0, 120.0).unwrap(),
        0.0
    );
    let q = [10.0, -20.0, 30.0, 0.0, 45.0, -90.0];
    let m = JointMove::new(&q, &q, &[100.0; 6], &[200.0; 6], 1.0).unwrap();
    assert_eq!(m.duration(), 0.0);
    assert_eq!(m.leading_joint(), None);
    assert_eq!(m.at(0.0), q);
    assert_eq!(m.at(1.0), q);
    assert_eq!(m.velocities_at(0.0), [0.0; 6]);
}

#[test]
fn profile_errors() {
    let bad_limit =
        |r: Result<Profile, MotionError>| matches!(r, Err(MotionError::BadLimit { .. }));
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0] {
        assert!(bad_limit(Profile::new(10.0, bad, 1.0)), "speed {bad}");
        assert!(
            bad_limit(Profile::new(10.0, 1.0, bad)),
            "acceleration {bad}"
        );
    }
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(matches!(
            Profile::new(bad, 1.0, 1.0),
            Err(MotionError::NotFinite {
                what: "distance",
                ..
            })
        ));
    }
    assert_eq!(
        Profile::new(1e300, 1e-300, 1.0),
        Err(MotionError::DurationOverflow)
    );
    let msg = Profile::new(1.0, -2.0, 1.0).unwrap_err().to_string();
    assert!(msg.contains("speed") && msg.contains("-2"), "{msg}");
}

#[test]
fn rail_hand_values() {
    // 30 m of rail at 1000 mm/s and 500 mm/s²: 2 s up, 28 s cruise, 2 s down.
    assert!(close(
        rail_duration(30_000.0, 1000.0, 500.0).unwrap(),
        32.0,
        1e-12
    ));
    assert!(close(
        rail_duration(-30_000.0, 1000.0, 500.0).unwrap(),
        32.0,
        1e-12
    ));
    // 500 mm < v²/a = 2000 mm: triangle, 2 sqrt(500/500) = 2 s.
    assert!(close(
        rail_duration(500.0, 1000.0, 500.0).unwrap(),
        2.0,
        1e-12
    ));
    assert!(rail_duration(f64::NAN, 1000.0, 500.0).is_err());
    assert!(rail_duration(100.0, -1000.0, 500.0).is_err());
    assert!(rail_duration(100.0, 1000.0, 0.0).is_err());
}

#[test]
fn linear_hand_values() {
    // Translation dominates: 300 mm at 200 mm/s, 1000 mm/s²: 1.5 + 0.2 = 1.7 s;
    // 5 degrees at 60 deg/s, 120 deg/s²: triangle 2 sqrt(5/120) = 0.41 s.
    let t = linear_duration(300.0, 5.0, 200.0, 1000.0, 60.0, 120.0).unwrap();
    assert!(close(t, 1.7, 1e-12));
    // Rotation dominates: 90 degrees: 1.5 + 0.5 = 2 s.
    let t = linear_duration(300.0, 90.0, 200.0, 1000.0, 60.0, 120.0).unwrap();
    assert!(close(t, 2.0, 1e-12));
    // Pure reorientation.
    let t = linear_duration(0.0, -90.0, 200.0, 1000.0, 60.0, 120.0).unwrap();
    assert!(close(t, 2.0, 1e-12));
    // Errors: every limit is checked, even for a zero distance.
    assert!(matches!(
        linear_duration(f64::NAN, 0.0, 200.0, 1000.0, 60.0, 120.0),
        Err(MotionError::NotFinite { .. })
    ));
    assert!(matches!(
        linear_duration(10.0, f64::INFINITY, 200.0, 1000.0, 60.0, 120.0),
        Err(MotionError::NotFinite {
            what: "rotation",
            ..
        })
    ));
    assert!(matches!(
        linear_duration(10.0, 0.0, 200.0, 1000.0, 0.0, 120.0),
        Err(MotionError::BadLimit {
            what: "rotation speed",
            ..
        })
    ));
    assert!(matches!(
        linear_duration(10.0, 1.0, 200.0, 1000.0, 60.0, f64::NAN),
        Err(MotionError::BadLimit {
            what: "rotation acceleration",
            ..
        })
    ));
    assert!(matches!(
        linear_duration(0.0, 1.0, -200.0, 1000.0, 60.0, 120.0),
        Err(MotionError::BadLimit { what: "speed", .. })
    ));
}

#[test]
fn joint_move_single_joint_is_the_profile() {
    let from = [0.0; 6];
    let mut to = [0.0; 6];
    to[2] = 120.0;
    let speed = [100.0, 100.0, 80.0, 100.0, 100.0, 100.0];
    let accel = [200.0, 200.0, 160.0, 200.0, 200.0, 200.0];
    let m = JointMove::new(&from, &to, &speed, &accel, 1.0).unwrap();
    let p = Profile::new(120.0, 80.0, 160.0).unwrap();
    assert!(close(m.duration(), p.duration(), 1e-12));
    assert!(close(m.accel_time(), p.accel_time(), 1e-12));
    assert_eq!(m.leading_joint(), Some(2));
    for k in 0..=100 {
        let t = m.duration() * k as f64 / 100.0;
        assert!(close(m.at(t)[2], p.at(t).0, 1e-9));
        assert_eq!(m.at(t)[0], 0.0);
    }
}

#[test]
fn joint_move_speed_and_acceleration_limited_by_different_joints() {
    // A1: 100 deg at 100 deg/s, 100 deg/s²: alone 1 + 1 = 2 s.
    // A2: 100 deg at 50 deg/s, 1000 deg/s²: alone 2 + 0.05 = 2.05 s (leading).
    // Together: c = max(1, 2, sqrt(1)) = 2, ta = 1/2: T = 2.5 s.
    let from = [0.0; 6];
    let to = [100.0, 100.0, 0.0, 0.0, 0.0, 0.0];
    let speed = [100.0, 50.0, 100.0, 100.0, 100.0, 100.0];
    let accel = [100.0, 1000.0, 100.0, 100.0, 100.0, 100.0];
    let m = JointMove::new(&from, &to, &speed, &accel, 1.0).unwrap();
    assert!(close(m.duration(), 2.5, 1e-12));
    assert!(close(m.accel_time(), 0.5, 1e-12));
    assert_eq!(m.leading_joint(), Some(1));
    // A1 accelerates at its limit; A2 cruises at its limit.
    assert!(close(m.profile(0).unwrap().acceleration(), 100.0, 1e-9));
    assert!(close(m.profile(1).unwrap().peak_velocity(), 50.0, 1e-9));
    assert!(m.profile(6).is_none());
}

#[test]
fn joint_move_triangle_hand_values() {
    // Short moves: 4 deg at 100 deg/s, 100 deg/s² (alone a triangle 2 sqrt(0.04) = 0.4 s),
    // 1 deg at 100 deg/s, 400 deg/s². Together: c = sqrt(0.04) = 0.2 = ta, T = 0.4 s.
    let from = [0.0; 6];
    let to = [4.0, -1.0, 0.0, 0.0, 0.0, 0.0];
    let speed = [100.0; 6];
    let accel = [100.0, 400.0, 100.0, 100.0, 100.0, 100.0];
    let m = JointMove::new(&from, &to, &speed, &accel, 1.0).unwrap();
    assert!(close(m.duration(), 0.4, 1e-12));
    assert!(close(m.accel_time(), 0.2, 1e-12));
    assert!(m.profile(0).unwrap().is_triangular());
}

#[test]
fn override_scales_duration_inversely() {
    // speed * ovr and accel * ovr² scale both time bounds by 1/ovr.
    let from = [0.0, 10.0, -20.0, 0.0, 5.0, 0.0];
    let to = [90.0, -45.0, 30.0, 170.0, 10.0, 350.0];
    let speed = [100.0, 90.0, 90.0, 150.0, 150.0, 200.0];
    let accel = [200.0, 180.0, 180.0, 300.0, 300.0, 400.0];
    let full = JointMove::new(&from, &to, &speed, &accel, 1.0).unwrap();
    for ovr in [0.5, 0.1, 0.01] {
        let slow = JointMove::new(&from, &to, &speed, &accel, ovr).unwrap();
        assert!(close(
            slow.duration(),
            full.duration() / ovr,
            1e-9 * slow.duration()
        ));
        assert!(close(
            slow.accel_time(),
            full.accel_time() / ovr,
            1e-9 * slow.duration()
        ));
        assert_eq!(slow.leading_joint(), full.leading_joint());
    }
}

#[test]
fn joint_move_ends_exact() {
    let from = [1.5, 10.0, -20.0, 0.3, 5.0, -170.0];
    let to = [90.1, -45.7, 30.0, 170.0, 10.0, 179.9];
    let m = JointMove::new(&from, &to, &[100.0; 6], &[300.0; 6], 0.7).unwrap();
    assert_eq!(m.at(0.0), from);
    assert_eq!(m.at(-1.0), from);
    assert_eq!(m.at(f64::NAN), from);
    assert_eq!(m.at(m.duration()), to);
    assert_eq!(m.at(m.duration() + 1.0), to);
    assert_eq!(m.from(), &from);
    assert_eq!(m.to(), &to);
    assert_eq!(m.velocities_at(0.0), [0.0; 6]);
    assert_eq!(m.velocities_at(m.duration()), [0.0; 6]);
}

#[test]
fn joint_move_is_generic_over_axis_count() {
    // Six joints and the rail (E1, mm) as one synchronised move.
    let from = [0.0; 7];
    let to = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3000.0];
    let speed = [100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 1000.0];
    let accel = [200.0, 200.0, 200.0, 200.0, 200.0, 200.0, 500.0];
    let m = JointMove::new(&from, &to, &speed, &accel, 1.0).unwrap();
    assert_eq!(m.leading_joint(), Some(6));
    assert!(close(
        m.duration(),
        rail_duration(3000.0, 1000.0, 500.0).unwrap(),
        1e-12
    ));
    assert_eq!(m.at(m.duration()), to);
}

#[test]
fn joint_move_errors() {
    let ok = [1.0; 6];
    let with = |j: usize, v: f64| {
        let mut a = ok;
        a[j] = v;
        a
    };
    for ovr in [0.0, -0.5, 1.0 + 1e-12, 2.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            JointMove::new(&ok, &ok, &ok, &ok, ovr),
            Err(MotionError::BadOverride { .. })
        ));
    }
    assert!(JointMove::new(&ok, &ok, &ok, &ok, 1.0).is_ok());
    assert!(JointMove::new(&ok, &ok, &ok, &ok, 1e-9).is_ok());
    for bad in [f64::NAN, f64::INFINITY] {
        assert!(matches!(
            JointMove::new(&with(3, bad), &ok, &ok, &ok, 1.0),
            Err(MotionError::JointNotFinite {
                joint: 3,
                what: "start position",
                ..
            })
        ));
        assert!(matches!(
            JointMove::new(&ok, &with(4, bad), &ok, &ok, 1.0),
            Err(MotionError::JointNotFinite {
                joint: 4,
                what: "target position",
                ..
            })
        ));
    }
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        // Checked even for joints that do not move.
        assert!(matches!(
            JointMove::new(&ok, &ok, &with(2, bad), &ok, 1.0),
            Err(MotionError::JointBadLimit {
                joint: 2,
                what: "speed",
                ..
            })
        ));
        assert!(matches!(
            JointMove::new(&ok, &ok, &ok, &with(5, bad), 1.0),
            Err(MotionError::JointBadLimit {
                joint: 5,
                what: "acceleration",
                ..
            })
        ));
    }
    assert!(matches!(
        JointMove::new(&with(0, -1e308), &with(0, 1e308), &ok, &ok, 1.0),
        Err(MotionError::JointNotFinite {
            joint: 0,
            what: "distance",
            ..
        })
    ));
    assert_eq!(
        JointMove::new(&with(0, 0.0), &with(0, 1e300), &with(0, 1e-300), &ok, 1.0),
        Err(MotionError::DurationOverflow)
    );
    let msg = JointMove::new(&ok, &ok, &with(2, -3.0), &ok, 1.0)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("A3") && msg.contains("speed"), "{msg}");
}

/// Checks a synchronised move by sampling 1000 instants: every joint within
/// its scaled limits, all joints at the same fraction of their distance at
/// every instant, the duration no shorter than any joint's own, and minimal.
fn check_joint_move(from: &[f64; 6], to: &[f64; 6], speed: &[f64; 6], accel: &[f64; 6], ovr: f64) {
    let m = JointMove::new(from, to, speed, accel, ovr).unwrap();
    let tt = m.duration();
    assert_eq!(m.at(0.0), *from);
    assert_eq!(m.at(tt), *to);
    let v_lim: Vec<f64> = speed.iter().map(|s| s * ovr).collect();
    let a_lim: Vec<f64> = accel.iter().map(|a| a * ovr * ovr).collect();
    let dist: Vec<f64> = (0..6).map(|j| to[j] - from[j]).collect();
    let moving: Vec<usize> = (0..6).filter(|&j| dist[j] != 0.0).collect();
    if moving.is_empty() {
        assert_eq!(tt, 0.0);
        return;
    }
    assert!(tt > 0.0);

    // No joint's own time-optimal move is longer than the synchronised one;
    // the leading joint has the longest.
    let own: Vec<f64> = (0..6)
        .map(|j| {
            Profile::new(dist[j], v_lim[j], a_lim[j])
                .unwrap()
                .duration()
        })
        .collect();
    for (j, o) in own.iter().enumerate() {
        assert!(o <= &(tt * (1.0 + 1e-12)), "joint {j} alone {o} > {tt}");
    }
    let lead = m.leading_joint().unwrap();
    assert!(own.iter().all(|&o| o <= own[lead]));

    let n = 1000;
    let dt = tt / n as f64;
    let samples: Vec<[f64; 6]> = (0..=n).map(|k| m.at(k as f64 * dt)).collect();
    for (k, q) in samples.iter().enumerate() {
        let t = k as f64 * dt;
        let v = m.velocities_at(t);
        let lead_frac = (q[lead] - from[lead]) / dist[lead];
        for &j in &moving {
            assert!(
                v[j].abs() <= v_lim[j] * (1.0 + 1e-9),
                "joint {j} |v| {} > {}",
                v[j],
                v_lim[j]
            );
            // Phase synchronous: every joint at the same fraction of its way.
            let frac = (q[j] - from[j]) / dist[j];
            assert!(
                close(frac, lead_frac, 1e-9),
                "joint {j} at {frac}, leading at {lead_frac}"
            );
        }
        for j in 0..6 {
            if dist[j] == 0.0 {
                assert_eq!(q[j], from[j]);
            }
        }
    }
    for j in 0..6 {
        let round = 8.0 * f64::EPSILON * (from[j].abs() + to[j].abs() + 1.0);
        for k in 1..n {
            let (a, b, c) = (samples[k - 1][j], samples[k][j], samples[k + 1][j]);
            let vel = (c - a) / (2.0 * dt);
            assert!(
                vel.abs() <= v_lim[j] * (1.0 + 1e-9) + round / dt,
                "joint {j} fd |v| {vel}"
            );
            let acc = (c - 2.0 * b + a) / (dt * dt);
            assert!(
                acc.abs() <= a_lim[j] * (1.0 + 1e-6) + 4.0 * round / (dt * dt),
                "joint {j} fd |a| {acc} > {}",
                a_lim[j]
            );
        }
    }

    // Minimal: some joint uses its full acceleration, and, when the move
    // cruises, some joint uses its full speed.
    let accel_use = moving
        .iter()
        .map(|&j| m.profile(j).unwrap().acceleration() / a_lim[j])
        .fold(0.0, f64::max);
    let speed_use = moving
        .iter()
        .map(|&j| m.profile(j).unwrap().peak_velocity() / v_lim[j])
        .fold(0.0, f64::max);
    assert!(close(accel_use, 1.0, 1e-9), "acceleration use {accel_use}");
    if tt - 2.0 * m.accel_time() > 1e-9 * tt {
        assert!(close(speed_use, 1.0, 1e-9), "speed use {speed_use}");
    }
    // And by brute force: 0.1 % faster, no shared acceleration time works.
    let short = tt * 0.999;
    for k in 1..=400 {
        let ta = 0.5 * short * k as f64 / 400.0;
        let c = short - ta;
        let feasible = moving
            .iter()
            .all(|&j| dist[j].abs() / c <= v_lim[j] && dist[j].abs() / (c * ta) <= a_lim[j]);
        assert!(!feasible, "a {short} s move with ta = {ta} s would do");
    }
}

#[test]
fn joint_move_examples_sampled() {
    let speed = [100.0, 90.0, 90.0, 150.0, 150.0, 200.0];
    let accel = [200.0, 180.0, 180.0, 300.0, 300.0, 400.0];
    let from = [0.0, -90.0, 90.0, 0.0, 0.0, 0.0];
    for to in [
        [90.0, -45.0, 30.0, 0.0, 10.0, 180.0],
        [1.0, -90.5, 90.2, 0.0, 0.0, 0.0],
        [0.0, -90.0, 90.0, 0.0, 0.0, 350.0],
        [-170.0, -5.0, 150.0, 300.0, -120.0, -350.0],
    ] {
        for ovr in [1.0, 0.3] {
            check_joint_move(&from, &to, &speed, &accel, ovr);
        }
    }
}

fn joint_delta() -> impl Strategy<Value = f64> {
    prop_oneof![1 => Just(0.0), 1 => -2.0..2.0f64, 4 => -350.0..350.0f64]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn profile_properties(d in -5000.0..5000.0f64, v in 1.0..2000.0f64, a in 1.0..5000.0f64) {
        let p = Profile::new(d, v, a).unwrap();
        prop_assert_eq!(p.at(0.0), (0.0, 0.0));
        prop_assert_eq!(p.at(p.duration()), (d, 0.0));
        // The closed forms.
        let expect = if d.abs() < v * v / a { 2.0 * (d.abs() / a).sqrt() } else { d.abs() / v + v / a };
        prop_assert!(close(p.duration(), expect, 1e-9 * expect));
        prop_assert!(p.duration() >= 2.0 * p.accel_time() - 1e-12);
        check_profile_limits(&p, v, a);
    }

    #[test]
    fn synchronised_moves(
        from in prop::array::uniform6(-180.0..180.0f64),
        delta in prop::array::uniform6(joint_delta()),
        speed in prop::array::uniform6(10.0..300.0f64),
        accel in prop::array::uniform6(20.0..1500.0f64),
        ovr in prop_oneof![Just(1.0), 0.01..1.0f64],
    ) {
        let mut to = from;
        for j in 0..6 {
            to[j] += delta[j];
        }
        check_joint_move(&from, &to, &speed, &accel, ovr);
    }
}
