//! Tests of the end effector's sensors: the laser normal (noiseless, with
//! noise, with correction), range errors, the line scanner's noise, determinism.
#![allow(clippy::unwrap_used)]

use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Rotation3, Translation3, Unit, UnitQuaternion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::panel::{PanelSpec, SimPanel};
use sim::robot::SimError;
use sim::sensors::{LaserSensors, LineScanner, angle_between_deg};

fn panel() -> SimPanel {
    let w = Isometry3::new(
        Vector3::new(2500.0, 15000.0, 1600.0),
        Vector3::new(0.05, -0.1, 3.0),
    );
    SimPanel::new(PanelSpec::default(), w, 1.5, 0.2, 4).unwrap()
}

/// A tool with its TCP at `tcp` and X along `x` (Y as close to `y_hint` as possible).
fn tool(tcp: Point3, x: Vector3, y_hint: Vector3) -> Isometry3<f64> {
    let x = x.normalize();
    let y = (y_hint - x * y_hint.dot(&x)).normalize();
    let z = x.cross(&y);
    let r = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(tcp.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The tool perpendicular on a hole's true position, pointing into the skin.
fn tool_on(p: &SimPanel, id: &str) -> Isometry3<f64> {
    let (c, n) = p.hole_true_in_world(id).unwrap();
    tool(c, -n.into_inner(), p.world_from_panel_true * Vector3::y())
}

fn tilted(t: &Isometry3<f64>, about_y_deg: f64, about_z_deg: f64) -> Isometry3<f64> {
    t * UnitQuaternion::from_euler_angles(0.0, about_y_deg.to_radians(), about_z_deg.to_radians())
}

fn noiseless() -> LaserSensors {
    LaserSensors {
        sigma_mm: 0.0,
        ..LaserSensors::default()
    }
}

#[test]
fn noiseless_normal_of_a_perpendicular_tool_is_exact() {
    let p = panel();
    let s = noiseless();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for id in ["R01C001", "R02C024", "R04C048", "REF3"] {
        let t = tool_on(&p, id);
        let d = s.measure(&mut rng, &t, &p).unwrap();
        for di in d {
            assert!((di - 30.0).abs() < 0.5, "{di}");
        }
        let n = s.surface_normal(&d).unwrap();
        assert!(n.x < 0.0, "the normal points back at the tool");
        let err = s.normal_error_deg(&n, &t, &p).unwrap();
        assert!(err < 1e-6, "{id}: {err} deg");
    }
}

#[test]
fn noiseless_normal_of_a_tilted_tool_converges_under_correction() {
    let p = panel();
    let s = noiseless();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for (ay, az) in [(3.0, 0.0), (0.0, -5.0), (7.0, 7.0), (-10.0, 2.0)] {
        let mut t = tilted(&tool_on(&p, "R03C030"), ay, az);
        let d = s.measure(&mut rng, &t, &p).unwrap();
        let n = s.surface_normal(&d).unwrap();
        let first = s.normal_error_deg(&n, &t, &p).unwrap();
        // The plane through four points of a curved skin: a small bias that
        // grows with the tilt (curvature x sag x tilt).
        assert!(first < 0.005, "tilt ({ay}, {az}): {first} deg");
        // Normal correction about the TCP, twice.
        let mut err = first;
        for _ in 0..2 {
            let d = s.measure(&mut rng, &t, &p).unwrap();
            let n = s.surface_normal(&d).unwrap();
            let turn = UnitQuaternion::rotation_between(&Vector3::x(), &-n.into_inner()).unwrap();
            t = Isometry3::from_parts(t.translation, t.rotation * turn);
            let d = s.measure(&mut rng, &t, &p).unwrap();
            err = s
                .normal_error_deg(&s.surface_normal(&d).unwrap(), &t, &p)
                .unwrap();
        }
        assert!(
            err < 1e-6,
            "tilt ({ay}, {az}): {first} deg, after correction {err} deg"
        );
        // And the tool is then perpendicular to the true skin.
        let truth = s.true_normal_at_foot(&t, &p).unwrap();
        assert!(angle_between_deg(&truth, &-Vector3::x_axis()) < 1e-6);
    }
}

#[test]
fn default_noise_gives_a_normal_well_within_the_requirement() {
    let p = panel();
    let s = LaserSensors::default();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for t in [
        tool_on(&p, "R02C010"),
        tilted(&tool_on(&p, "R03C040"), 4.0, -3.0),
    ] {
        let mut sum = 0.0;
        for _ in 0..1000 {
            let d = s.measure(&mut rng, &t, &p).unwrap();
            let e = s
                .normal_error_deg(&s.surface_normal(&d).unwrap(), &t, &p)
                .unwrap();
            sum += e * e;
        }
        let rms = (sum / 1000.0).sqrt();
        // Field requirement 0.5 deg, good systems 0.2 deg; the lasers alone are far better.
        assert!(rms < 0.05, "{rms} deg RMS");
        assert!(rms > 0.001, "noise should show: {rms}");
    }
}

#[test]
fn out_of_range_and_blind_sensors_give_typed_errors() {
    let p = panel();
    let s = LaserSensors::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let on = tool_on(&p, "R02C020");
    // 30 mm back from the surface: each laser would read about 60 mm.
    let back = on * Isometry3::translation(-30.0, 0.0, 0.0);
    match s.measure(&mut rng, &back, &p) {
        Err(SimError::SensorOutOfRange {
            sensor,
            value_mm,
            min_mm,
            max_mm,
        }) => {
            assert_eq!(sensor, "laser 1");
            assert!((value_mm - 60.0).abs() < 1.0 && min_mm == 20.0 && max_mm == 45.0);
        }
        other => panic!("{other:?}"),
    }
    // Too close.
    let close = on * Isometry3::translation(15.0, 0.0, 0.0);
    assert!(matches!(
        s.measure(&mut rng, &close, &p),
        Err(SimError::SensorOutOfRange { .. })
    ));
    // 100 mm out, turned away from the panel.
    let away = on
        * Isometry3::translation(-100.0, 0.0, 0.0)
        * UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI);
    assert!(matches!(
        s.measure(&mut rng, &away, &p),
        Err(SimError::NothingSeen { .. })
    ));
    // Bad inputs.
    let mut nan = on;
    nan.translation.vector.y = f64::NAN;
    assert!(matches!(
        s.measure(&mut rng, &nan, &p),
        Err(SimError::NotFinite { .. })
    ));
    assert!(matches!(
        s.surface_normal(&[30.0, f64::NAN, 30.0, 30.0]),
        Err(SimError::NotFinite { .. })
    ));
    let mut line = s;
    line.offsets_mm = [
        Point3::new(-30.0, -40.0, 0.0),
        Point3::new(-30.0, -10.0, 0.0),
        Point3::new(-30.0, 10.0, 0.0),
        Point3::new(-30.0, 40.0, 0.0),
    ];
    assert!(matches!(
        line.surface_normal(&[30.0; 4]),
        Err(SimError::InvalidSpec { .. })
    ));
}

#[test]
fn a_tool_inside_the_fuselage_sees_the_inner_skin() {
    let p = panel();
    let s = noiseless();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (c, n) = p.hole_true_in_world("R02C020").unwrap();
    let inner = c - n.into_inner() * p.spec.thickness_mm;
    let t = tool(
        inner,
        n.into_inner(),
        p.world_from_panel_true * Vector3::y(),
    );
    let d = s.measure(&mut rng, &t, &p).unwrap();
    assert!(d.iter().all(|di| (di - 30.0).abs() < 0.5), "{d:?}");
    let err = s
        .normal_error_deg(&s.surface_normal(&d).unwrap(), &t, &p)
        .unwrap();
    assert!(err < 1e-6, "{err}");
    let found = LineScanner::default()
        .exact_hole(&t, &p, "R02C020")
        .unwrap();
    assert!(found.coords.norm() < 1e-9, "{found}");
}

#[test]
fn line_scanner_noise_lies_in_the_surface_plane_with_its_sigma() {
    let p = panel();
    let scanner = LineScanner::default();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // The tool a little off the hole and tilted: the hole is still in view.
    let t = tilted(&tool_on(&p, "R03C012"), 2.0, -1.5) * Isometry3::translation(-2.0, 3.0, -4.0);
    let exact = scanner.exact_hole(&t, &p, "R03C012").unwrap();
    let (c, n) = p.hole_true_in_world("R03C012").unwrap();
    assert!((t * exact - c).norm() < 1e-9);
    let n_tool: Unit<Vector3> = Unit::new_normalize(t.inverse_transform_vector(&n));
    let axial = t.inverse_transform_vector(&(p.world_from_panel_true * Vector3::y()));
    let u1 = (axial - n_tool.into_inner() * axial.dot(&n_tool)).normalize();
    let u2 = n_tool.cross(&u1);
    let count = 4000;
    let (mut e1, mut e2) = (Vec::new(), Vec::new());
    for _ in 0..count {
        let e = scanner.find_hole(&mut rng, &t, &p, "R03C012").unwrap() - exact;
        assert!(e.dot(&n_tool).abs() < 1e-9, "noise off the surface plane");
        e1.push(e.dot(&u1));
        e2.push(e.dot(&u2));
    }
    for e in [e1, e2] {
        let mean = e.iter().sum::<f64>() / count as f64;
        let sd = (e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (count as f64 - 1.0)).sqrt();
        assert!((sd / scanner.sigma_mm - 1.0).abs() < 0.05, "sd {sd}");
        assert!(
            mean.abs() < 3.0 * scanner.sigma_mm / (count as f64).sqrt(),
            "bias {mean}"
        );
    }
}

#[test]
fn line_scanner_refuses_holes_it_cannot_see() {
    let p = panel();
    let scanner = LineScanner::default();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let t = tool_on(&p, "R02C020") * Isometry3::translation(0.0, 25.0, 0.0);
    match scanner.find_hole(&mut rng, &t, &p, "R02C020") {
        Err(SimError::SensorOutOfRange {
            sensor,
            value_mm,
            max_mm,
            ..
        }) => {
            assert_eq!(sensor, "line scanner");
            assert!((value_mm - 25.0).abs() < 1e-6 && max_mm == 20.0);
        }
        other => panic!("{other:?}"),
    }
    // 15 mm off is still in view; the neighbouring hole one pitch (25 mm) away is not.
    let near = tool_on(&p, "R02C020") * Isometry3::translation(0.0, 0.0, 15.0);
    assert!(scanner.find_hole(&mut rng, &near, &p, "R02C020").is_ok());
    assert!(
        scanner
            .find_hole(&mut rng, &tool_on(&p, "R02C021"), &p, "R02C020")
            .is_err()
    );
    assert!(matches!(
        scanner.find_hole(&mut rng, &t, &p, "X1"),
        Err(SimError::UnknownHole { .. })
    ));
    let steep = tilted(&tool_on(&p, "R02C020"), 45.0, 0.0);
    assert!(matches!(
        scanner.find_hole(&mut rng, &steep, &p, "R02C020"),
        Err(SimError::NothingSeen { .. })
    ));
}

#[test]
fn same_seed_same_readings() {
    let p = panel();
    let s = LaserSensors::default();
    let scanner = LineScanner::default();
    let t = tilted(&tool_on(&p, "R01C005"), 1.0, 2.0);
    let run = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d: Vec<[f64; 4]> = (0..5)
            .map(|_| s.measure(&mut rng, &t, &p).unwrap())
            .collect();
        let h: Vec<Point3> = (0..5)
            .map(|_| scanner.find_hole(&mut rng, &t, &p, "R01C005").unwrap())
            .collect();
        (d, h)
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
}

mod no_panics {
    use super::*;
    use proptest::prelude::*;

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![-100.0..100.0, proptest::num::f64::ANY]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn sensors_never_panic(d in proptest::array::uniform4(any_f64()), shift in proptest::array::uniform3(any_f64()),
                               turn in proptest::array::uniform3(any_f64())) {
            let p = panel();
            let s = LaserSensors::default();
            let _ = s.surface_normal(&d);
            let t = tool_on(&p, "R02C020")
                * Isometry3::new(Vector3::new(shift[0], shift[1], shift[2]), Vector3::new(turn[0], turn[1], turn[2]) * 0.01);
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            if let Ok(d) = s.measure(&mut rng, &t, &p) {
                prop_assert!(s.surface_normal(&d).is_ok());
            }
            let _ = s.true_normal_at_foot(&t, &p);
            let _ = LineScanner::default().find_hole(&mut rng, &t, &p, "R02C020");
        }
    }
}
