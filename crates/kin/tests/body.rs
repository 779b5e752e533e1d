//! The robot body as capsules: placement, and robot-robot and robot-panel distances.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use kin::RobotModel;
use kin::body::EndEffector;
use kin::collision::min_distance;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const HOME: [f64; 6] = [0.0, -90.0, 90.0, 0.0, 0.0, 0.0];

#[test]
fn capsules_follow_the_arm() {
    let m = RobotModel::kr500_r2830().unwrap();
    let ee = EndEffector {
        length_mm: 600.0,
        radius_mm: 200.0,
    };
    let caps = m.capsules(&HOME, &Isometry3::identity(), Some(ee)).unwrap();
    assert_eq!(caps.len(), 6);
    let flange = m.forward(&HOME).translation.vector;
    assert!((caps[4].b.coords - flange).norm() < 1e-9);
    assert!((caps[5].b.coords - (flange + Vector3::new(600.0, 0.0, 0.0))).norm() < 1e-9);
    // Consecutive capsules are joined.
    for w in caps.windows(2).take(4) {
        assert!((w[0].b - w[1].a).norm() < 1e-9);
    }
    // Moving the base moves every capsule.
    let world_from_base = Isometry3::translation(100.0, 2000.0, 0.0);
    let moved = m.capsules(&HOME, &world_from_base, None).unwrap();
    assert!((moved[2].a - (caps[2].a + Vector3::new(100.0, 2000.0, 0.0))).norm() < 1e-9);
}

#[test]
fn two_robots_facing_each_other() {
    // Two robots at home facing each other along X, as across the paper's
    // panel: the closest parts are the end-effector tips, so the distance is
    // the gap between the tips minus both end-effector radii.
    let m = RobotModel::kr500_r2830().unwrap();
    let ee = EndEffector {
        length_mm: 500.0,
        radius_mm: 150.0,
    };
    let reach = m.forward(&HOME).translation.vector.x + ee.length_mm;
    let mut last = f64::INFINITY;
    for separation in [8000.0, 7000.0, 6000.0, 5000.0] {
        let base2 = Isometry3::from_parts(
            Translation3::new(separation, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        let c1 = m.capsules(&HOME, &Isometry3::identity(), Some(ee)).unwrap();
        let c2 = m.capsules(&HOME, &base2, Some(ee)).unwrap();
        let (d, i, j) = min_distance(&c1, &c2).unwrap();
        let brute = c1
            .iter()
            .flat_map(|a| c2.iter().map(move |b| a.distance(b)))
            .fold(f64::INFINITY, f64::min);
        assert!((d - brute).abs() < 1e-9);
        assert_eq!((i, j), (5, 5), "the tips are closest");
        assert!(
            (d - (separation - 2.0 * reach - 2.0 * ee.radius_mm)).abs() < 1e-6,
            "{d}"
        );
        assert!(d < last);
        last = d;
    }
    // Overlapping bodies give a negative distance.
    let base2 = Isometry3::from_parts(
        Translation3::new(4000.0, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let c1 = m.capsules(&HOME, &Isometry3::identity(), Some(ee)).unwrap();
    let c2 = m.capsules(&HOME, &base2, Some(ee)).unwrap();
    assert!(min_distance(&c1, &c2).unwrap().0 < 0.0);
}
