//! Behaviour tests of the calibration workflows against synthetic ground truth:
//! base frame, robot pair, rail, coincidence test, a whole session (the sample
//! data) and the Monte Carlo check of the error prediction.
#![allow(clippy::unwrap_used)]

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use calib::CalibError;
use calib::base::{BaseInput, BaseReport, calibrate_base};
use calib::calfile::{CalibrationFile, Matrix4Rows, from_rows, rows};
use calib::montecarlo;
use calib::pair::{ACCURACY_BUDGET_MM, PairOptions, PairReport, Workspace, calibrate_pair};
use calib::rail::calibrate_rail;
use calib::session::calibrate_session;
use calib::tracker::{TrackerError, TrackerPoint, parse_tracker};
use calib::validate::validate;
use geom::{GeomError, Point3, Vector3};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

// ---------------------------------------------------------------- helpers

/// A tracker point as the reader would make it (target = part after the last `::`).
fn point(name: &str, position: Point3, line: usize) -> TrackerPoint {
    let target = match name.rsplit_once("::") {
        Some((_, t)) if !t.is_empty() => t,
        _ => name,
    };
    TrackerPoint {
        name: name.to_owned(),
        target: target.to_owned(),
        position,
        line,
    }
}

/// Points named `{prefix}01`, `{prefix}02`, ... on lines 1, 2, ...
fn named(prefix: &str, positions: &[Point3]) -> Vec<TrackerPoint> {
    positions
        .iter()
        .enumerate()
        .map(|(i, p)| point(&format!("{prefix}{:02}", i + 1), *p, i + 1))
        .collect()
}

/// Tracker file text, `name,x,y,z` with a header, full precision.
fn tracker_text(points: &[(String, Point3)]) -> String {
    let mut s = String::from("name,x,y,z\n");
    for (name, p) in points {
        s.push_str(&format!("{name},{:?},{:?},{:?}\n", p.x, p.y, p.z));
    }
    s
}

fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3 {
    if sigma == 0.0 {
        return Vector3::zeros();
    }
    let n = Normal::new(0.0, sigma).unwrap();
    Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng))
}

fn random_unit(rng: &mut ChaCha8Rng) -> Unit<Vector3> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// Any rotation, any translation within a few metres.
fn random_isometry(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let axis = random_unit(rng);
    let angle = rng.random_range(-PI..PI);
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-5000.0..5000.0),
            rng.random_range(-5000.0..5000.0),
            rng.random_range(-2000.0..2000.0),
        ),
        UnitQuaternion::from_axis_angle(&axis, angle),
    )
}

/// A robot base seen by a levelled tracker: any yaw, tilt under 0.05 deg,
/// a few metres away.
fn random_tracker_from_base(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let yaw = rng.random_range(-PI..PI);
    let tilt = rng.random_range(0.0..0.05f64).to_radians();
    let tilt_dir = rng.random_range(0.0..2.0 * PI);
    let tilt_axis = Unit::new_normalize(Vector3::new(tilt_dir.cos(), tilt_dir.sin(), 0.0));
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&tilt_axis, tilt);
    let translation = Translation3::new(
        rng.random_range(-4000.0..4000.0),
        rng.random_range(-4000.0..4000.0),
        rng.random_range(-2000.0..-500.0),
    );
    Isometry3::from_parts(translation, rotation)
}

fn rotation_error_rad(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation)
}

fn origin_error_mm(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

fn expect_err<T: std::fmt::Debug>(result: Result<T, CalibError>) -> CalibError {
    match result {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e,
    }
}

// ---------------------------------------------------------------- base frame

const FLANGE_RADIUS: f64 = 2450.0;
const FLANGE_HEIGHT: f64 = 1800.0;

/// `n` points on the base plane `z = 0`, a ring of radius 600-900 mm.
fn plane_in_base(n: usize, rng: &mut ChaCha8Rng) -> Vec<Point3> {
    (0..n)
        .map(|k| {
            let a = 2.0 * PI * k as f64 / n as f64 + rng.random_range(-0.1..0.1);
            let r = rng.random_range(600.0..900.0);
            Point3::new(r * a.cos(), r * a.sin(), 0.0)
        })
        .collect()
}

/// `n` flange positions while A1 turns over `arc_deg` from `start_deg`.
fn circle_in_base(n: usize, start_deg: f64, arc_deg: f64) -> Vec<Point3> {
    (0..n)
        .map(|k| {
            let a = (start_deg + arc_deg * k as f64 / (n - 1) as f64).to_radians();
            Point3::new(
                FLANGE_RADIUS * a.cos(),
                FLANGE_RADIUS * a.sin(),
                FLANGE_HEIGHT,
            )
        })
        .collect()
}

fn x_point_in_base() -> Point3 {
    Point3::new(2300.0, 0.0, 1500.0)
}

/// Maps base-frame points into the tracker's frame and adds noise.
fn measure(
    prefix: &str,
    tracker_from_base: &Isometry3<f64>,
    in_base: &[Point3],
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<TrackerPoint> {
    let measured: Vec<Point3> = in_base
        .iter()
        .map(|p| tracker_from_base * p + gaussian(rng, sigma))
        .collect();
    named(prefix, &measured)
}

fn run_base(
    plane: &[TrackerPoint],
    circle: &[TrackerPoint],
    x_point: &[TrackerPoint],
) -> Result<BaseReport, CalibError> {
    calibrate_base(&BaseInput {
        plane: ("plane.csv", plane),
        circle: ("circle.csv", circle),
        x_point: ("xpoint.csv", x_point),
        point_sigma_mm: 0.01,
    })
}

/// A standard base measurement: 8 plane points, 9 circle points over
/// `arc_deg`, one x point.
fn base_measurement(
    seed: u64,
    arc_deg: f64,
    sigma: f64,
) -> (
    Isometry3<f64>,
    Vec<TrackerPoint>,
    Vec<TrackerPoint>,
    Vec<TrackerPoint>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = random_tracker_from_base(&mut rng);
    let start = rng.random_range(-180.0..180.0);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), sigma, &mut rng);
    let circle = measure(
        "C",
        &truth,
        &circle_in_base(9, start, arc_deg),
        sigma,
        &mut rng,
    );
    let x = measure("L", &truth, &[x_point_in_base()], sigma, &mut rng);
    (truth, plane, circle, x)
}

#[test]
fn base_exact_on_noiseless_data() {
    for seed in 0..10 {
        let (truth, plane, circle, x) = base_measurement(seed, 120.0, 0.0);
        let r = run_base(&plane, &circle, &x).unwrap();
        assert!(
            origin_error_mm(&r.tracker_from_base, &truth) < 1e-6,
            "seed {seed}"
        );
        assert!(
            rotation_error_rad(&r.tracker_from_base, &truth) < 1e-9,
            "seed {seed}"
        );
        assert!((r.circle_radius_mm - FLANGE_RADIUS).abs() < 1e-6);
        assert!((r.circle_height_mm - FLANGE_HEIGHT).abs() < 1e-6);
        assert!((r.arc_deg - 120.0).abs() < 1e-6, "arc {}", r.arc_deg);
        assert!(r.plane_rms_mm < 1e-6 && r.circle_rms_mm < 1e-6);
        assert!(r.axis_tilt_deg < 1e-6);
        assert_eq!((r.plane_points, r.circle_points, r.x_points), (8, 9, 1));
        assert_eq!(r.x_point_spread_mm, 0.0);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        // The x point maps back onto the base's XZ half-plane with +X.
        let x_in_base = r.tracker_from_base.inverse() * x[0].position;
        assert!((x_in_base - x_point_in_base()).norm() < 1e-6);
    }
}

#[test]
fn base_recovers_random_frames_from_noisy_120_deg_arcs() {
    // 13 circle points, 10 deg apart. On a 120 deg arc the centre's one-sigma
    // error along the arc's bisector is about 1.6 sigma, the radius' 1.3 sigma.
    let trials = 20;
    let (mut sum_de2, mut sum_dr2) = (0.0, 0.0);
    for seed in 100..100 + trials {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sigma = rng.random_range(0.01..0.02);
        let truth = random_tracker_from_base(&mut rng);
        let start = rng.random_range(-180.0..180.0);
        let plane = measure("P", &truth, &plane_in_base(8, &mut rng), sigma, &mut rng);
        let circle = measure(
            "C",
            &truth,
            &circle_in_base(13, start, 120.0),
            sigma,
            &mut rng,
        );
        let x = measure("L", &truth, &[x_point_in_base()], sigma, &mut rng);
        let r = run_base(&plane, &circle, &x).unwrap();
        let de = origin_error_mm(&r.tracker_from_base, &truth);
        let dr = rotation_error_rad(&r.tracker_from_base, &truth);
        let dradius = r.circle_radius_mm - FLANGE_RADIUS;
        sum_de2 += de * de;
        sum_dr2 += dradius * dradius;
        assert!(de < 0.15, "seed {seed}: origin off by {de} mm");
        assert!(dr < 1e-4, "seed {seed}: rotation off by {dr} rad");
        assert!(
            dradius.abs() < 0.12,
            "seed {seed}: radius off by {dradius} mm"
        );
        assert!((r.circle_height_mm - FLANGE_HEIGHT).abs() < 0.1);
        assert!((r.arc_deg - 120.0).abs() < 0.01, "arc {}", r.arc_deg);
        for rms in [r.plane_rms_mm, r.circle_rms_mm, r.circle_plane_rms_mm] {
            assert!(
                rms > 0.2 * sigma && rms < 2.0 * sigma,
                "rms {rms}, sigma {sigma}"
            );
        }
        assert!(r.plane_flatness_mm > r.plane_rms_mm && r.plane_flatness_mm < 8.0 * sigma);
        assert!(r.axis_tilt_deg < 0.01, "tilt {}", r.axis_tilt_deg);
        assert_eq!((r.plane_points, r.circle_points, r.x_points), (8, 13, 1));
        assert!(r.warnings.is_empty(), "seed {seed}: {:?}", r.warnings);
    }
    let rms_de = (sum_de2 / trials as f64).sqrt();
    let rms_dradius = (sum_dr2 / trials as f64).sqrt();
    assert!(rms_de < 0.06, "RMS origin error {rms_de} mm");
    assert!(rms_dradius < 0.05, "RMS radius error {rms_dradius} mm");
}

#[test]
fn base_from_parsed_tracker_text() {
    let (truth, plane, circle, x) = base_measurement(7, 120.0, 0.015);
    // Through the reader, with SpatialAnalyzer names.
    let text = |pts: &[TrackerPoint], group: &str| {
        let named: Vec<(String, Point3)> = pts
            .iter()
            .map(|p| (format!("Robot1::{group}::{}", p.name), p.position))
            .collect();
        tracker_text(&named)
    };
    let plane2 = parse_tracker("plane.csv", text(&plane, "Plane").as_bytes()).unwrap();
    let circle2 = parse_tracker("circle.csv", text(&circle, "A1").as_bytes()).unwrap();
    let x2 = parse_tracker("xpoint.csv", text(&x, "Flange").as_bytes()).unwrap();
    let direct = run_base(&plane, &circle, &x).unwrap();
    let parsed = run_base(&plane2, &circle2, &x2).unwrap();
    assert!(origin_error_mm(&parsed.tracker_from_base, &direct.tracker_from_base) < 1e-9);
    assert!(origin_error_mm(&parsed.tracker_from_base, &truth) < 0.1);
}

#[test]
fn base_averages_repeated_x_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), 0.0, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, -60.0, 120.0), 0.0, &mut rng);
    let xp = x_point_in_base();
    let shots = [
        xp + Vector3::new(0.0, 0.3, 0.0),
        xp + Vector3::new(0.0, -0.3, 0.0),
        xp,
    ];
    let x = measure("L", &truth, &shots, 0.0, &mut rng);
    let r = run_base(&plane, &circle, &x).unwrap();
    assert_eq!(r.x_points, 3);
    assert!((r.x_point_spread_mm - 0.3).abs() < 1e-9);
    // The mean is the true x point, so the frame is exact.
    assert!(rotation_error_rad(&r.tracker_from_base, &truth) < 1e-9);
}

#[test]
fn base_warns_on_a_30_deg_arc() {
    let (truth, plane, circle, x) = base_measurement(11, 30.0, 0.015);
    let r = run_base(&plane, &circle, &x).unwrap();
    assert!((r.arc_deg - 30.0).abs() < 0.01);
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(
        r.warnings[0].starts_with("circle.csv: the circle covers only 30 deg"),
        "{}",
        r.warnings[0]
    );
    // Still a usable frame, if a weaker one.
    assert!(origin_error_mm(&r.tracker_from_base, &truth) < 5.0);
}

#[test]
fn base_warns_on_few_circle_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), 0.01, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(4, 0.0, 120.0), 0.01, &mut rng);
    let x = measure("L", &truth, &[x_point_in_base()], 0.01, &mut rng);
    let r = run_base(&plane, &circle, &x).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].starts_with("circle.csv: only 4 circle points"));
    assert_eq!(r.circle_points, 4);
}

#[test]
fn base_warns_on_few_plane_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(4, &mut rng), 0.01, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, 0.0, 120.0), 0.01, &mut rng);
    let x = measure("L", &truth, &[x_point_in_base()], 0.01, &mut rng);
    let r = run_base(&plane, &circle, &x).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].starts_with("plane.csv: only 4 plane points"));
    assert_eq!(r.plane_points, 4);
}

#[test]
fn base_with_tilted_plane_warns_and_follows_the_a1_axis() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let truth = random_tracker_from_base(&mut rng);
    // The plane points lie on a plane 0.5 deg off square to A1, through the origin.
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.5f64.to_radians());
    let tilted: Vec<Point3> = plane_in_base(8, &mut rng)
        .iter()
        .map(|p| tilt * p)
        .collect();
    let plane = measure("P", &truth, &tilted, 0.0, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, 0.0, 120.0), 0.0, &mut rng);
    let x = measure("L", &truth, &[x_point_in_base()], 0.0, &mut rng);
    let r = run_base(&plane, &circle, &x).unwrap();
    assert!(
        (r.axis_tilt_deg - 0.5).abs() < 1e-6,
        "tilt {}",
        r.axis_tilt_deg
    );
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].contains("0.50 deg from the base plane normal"));
    assert!(rotation_error_rad(&r.tracker_from_base, &truth) < 1e-9);
    assert!(origin_error_mm(&r.tracker_from_base, &truth) < 1e-6);
}

#[test]
fn base_rejects_collinear_plane_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let truth = random_tracker_from_base(&mut rng);
    let line: Vec<Point3> = (0..6)
        .map(|k| Point3::new(-600.0 + 300.0 * k as f64, 0.0, 0.0))
        .collect();
    let plane = measure("P", &truth, &line, 0.0, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, 0.0, 120.0), 0.01, &mut rng);
    let x = measure("L", &truth, &[x_point_in_base()], 0.01, &mut rng);
    match expect_err(run_base(&plane, &circle, &x)) {
        CalibError::Geometry { file, source } => {
            assert_eq!(file, "plane.csv");
            assert!(matches!(source, GeomError::Collinear { .. }), "{source:?}");
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn base_rejects_x_point_on_the_a1_axis() {
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), 0.01, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, 0.0, 120.0), 0.01, &mut rng);
    let x = measure(
        "L",
        &truth,
        &[Point3::new(20.0, 10.0, 1500.0)],
        0.01,
        &mut rng,
    );
    match expect_err(run_base(&plane, &circle, &x)) {
        CalibError::Input { file, problem } => {
            assert_eq!(file, "xpoint.csv");
            assert!(problem.contains("mm from the A1 axis"), "{problem}");
        }
        other => panic!("unexpected {other:?}"),
    }
    // 60 mm off the axis is enough.
    let x = measure(
        "L",
        &truth,
        &[Point3::new(60.0, 0.0, 1500.0)],
        0.0,
        &mut rng,
    );
    run_base(&plane, &circle, &x).unwrap();
}

#[test]
fn base_rejects_a_circle_not_about_the_plane_normal() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), 0.01, &mut rng);
    // A circle in the base's vertical XZ plane: its axis is horizontal.
    let vertical: Vec<Point3> = (0..9)
        .map(|k| {
            let a = (-60.0 + 15.0 * k as f64).to_radians();
            Point3::new(1000.0 * a.cos(), 0.0, FLANGE_HEIGHT + 1000.0 * a.sin())
        })
        .collect();
    let circle = measure("C", &truth, &vertical, 0.01, &mut rng);
    let x = measure("L", &truth, &[x_point_in_base()], 0.01, &mut rng);
    match expect_err(run_base(&plane, &circle, &x)) {
        CalibError::Input { file, problem } => {
            assert_eq!(file, "plane.csv and circle.csv");
            assert!(
                problem.contains("not a base plane and an A1 circle"),
                "{problem}"
            );
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn base_rejects_an_empty_x_point_list() {
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let truth = random_tracker_from_base(&mut rng);
    let plane = measure("P", &truth, &plane_in_base(8, &mut rng), 0.01, &mut rng);
    let circle = measure("C", &truth, &circle_in_base(9, 0.0, 120.0), 0.01, &mut rng);
    match expect_err(run_base(&plane, &circle, &[])) {
        CalibError::Input { file, problem } => {
            assert_eq!(file, "xpoint.csv");
            assert_eq!(problem, "no mounting-hole point");
        }
        other => panic!("unexpected {other:?}"),
    }
}

// ---------------------------------------------------------------- pair

fn pair_options(sigma: f64) -> PairOptions {
    PairOptions {
        robust: false,
        point_sigma_mm: sigma,
        workspace: Workspace::default(),
        base_covariances: [None, None],
    }
}

/// Common points measured in both frames: `(base1 file, base2 file)`.
fn pair_files(
    in_base1: &[Point3],
    base1_from_base2: &Isometry3<f64>,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> (Vec<TrackerPoint>, Vec<TrackerPoint>) {
    let inv = base1_from_base2.inverse();
    let m1: Vec<Point3> = in_base1.iter().map(|p| p + gaussian(rng, sigma)).collect();
    let m2: Vec<Point3> = in_base1
        .iter()
        .map(|p| inv * p + gaussian(rng, sigma))
        .collect();
    (named("N", &m1), named("N", &m2))
}

fn run_pair(
    b1: &[TrackerPoint],
    b2: &[TrackerPoint],
    options: &PairOptions,
) -> Result<PairReport, CalibError> {
    calibrate_pair("base1.csv", b1, "base2.csv", b2, options)
}

/// Error of the fitted transform at a BASE1 location.
fn error_at(fitted: &Isometry3<f64>, truth: &Isometry3<f64>, at_in_base1: &Point3) -> f64 {
    let in2 = truth.inverse() * at_in_base1;
    (fitted * in2 - at_in_base1).norm()
}

fn centroid(points: &[Point3]) -> Point3 {
    Point3::from(points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64)
}

#[test]
fn pair_exact_on_noiseless_data() {
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let mut truths = vec![montecarlo::cell_base1_from_base2()];
    truths.extend((0..5).map(|_| random_isometry(&mut rng)));
    let pts = montecarlo::spread_points();
    for truth in &truths {
        let (b1, b2) = pair_files(&pts, truth, 0.0, &mut rng);
        let r = run_pair(&b1, &b2, &pair_options(0.02)).unwrap();
        assert!(origin_error_mm(&r.base1_from_base2, truth) < 1e-8);
        assert!(rotation_error_rad(&r.base1_from_base2, truth) < 1e-12);
        assert!(r.rms_mm < 1e-9 && r.max_mm < 1e-9);
        assert_eq!(r.residuals.len(), pts.len());
        let names: Vec<&str> = r.residuals.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names[0], "N01");
        assert_eq!(names[11], "N12");
        assert!(r.residuals.iter().all(|p| !p.outlier && p.error_mm < 1e-9));
        assert!(r.outliers.is_empty());
        assert_eq!(r.sigma_used_mm, 0.02);
        assert_eq!(r.sigma_instrument_mm, 0.02);
        assert!(r.sigma_from_residuals_mm.unwrap() < 1e-9);
        assert!(r.predicted_centroid_mm > 0.0);
        assert!(r.predicted_workspace_worst_mm > r.predicted_centroid_mm);
    }
}

#[test]
fn pair_prediction_matches_measured_error() {
    let truth = montecarlo::cell_base1_from_base2();
    let pts = montecarlo::spread_points();
    let c = centroid(&pts);
    let sigma = 0.02;
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let trials = 200;
    let mut switched = 0;
    let (mut err_c, mut pred_c, mut err_w, mut pred_w) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..trials {
        let (b1, b2) = pair_files(&pts, &truth, sigma, &mut rng);
        let r = run_pair(&b1, &b2, &pair_options(sigma)).unwrap();
        if r.sigma_used_mm != sigma {
            switched += 1;
        }
        err_c += error_at(&r.base1_from_base2, &truth, &c).powi(2);
        pred_c += r.predicted_centroid_mm.powi(2);
        err_w += error_at(&r.base1_from_base2, &truth, &r.workspace_worst_corner).powi(2);
        pred_w += r.predicted_workspace_worst_mm.powi(2);
    }
    let ratio_c = (err_c / pred_c).sqrt();
    let ratio_w = (err_w / pred_w).sqrt();
    // Noise as stated: the chi-squared test switches in about 5 % of trials.
    assert!(
        switched <= 20,
        "{switched} of {trials} switched to the residuals"
    );
    assert!((0.8..1.25).contains(&ratio_c), "centroid ratio {ratio_c}");
    assert!((0.8..1.25).contains(&ratio_w), "workspace ratio {ratio_w}");
    // The two predictions are of different size: the corner is much worse.
    assert!(pred_w > 4.0 * pred_c);
}

#[test]
fn pair_unmatched_names_are_listed_per_file() {
    let pts = montecarlo::spread_points();
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let (mut b1, mut b2) = pair_files(&pts, &montecarlo::cell_base1_from_base2(), 0.0, &mut rng);
    b1[3] = point("X1", b1[3].position, 4);
    b2.push(point("Y1", Point3::new(1.0, 2.0, 3.0), 13));
    b2.push(point("Y2", Point3::new(1.0, 2.0, 4.0), 14));
    let err = expect_err(calibrate_pair(
        "a.csv",
        &b1,
        "b.csv",
        &b2,
        &pair_options(0.02),
    ));
    match &err {
        CalibError::Unmatched {
            first,
            only_in_first,
            second,
            only_in_second,
        } => {
            assert_eq!(first, "a.csv");
            assert_eq!(second, "b.csv");
            assert_eq!(only_in_first, &["X1"]);
            assert_eq!(only_in_second, &["N04", "Y1", "Y2"]);
        }
        other => panic!("unexpected {other:?}"),
    }
    let text = err.to_string();
    assert!(!text.contains('\n'));
    assert!(text.contains("only in a.csv: X1"), "{text}");
    assert!(text.contains("only in b.csv: N04, Y1, Y2"), "{text}");
}

#[test]
fn pair_rejects_duplicate_names() {
    let pts = montecarlo::spread_points();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let (mut b1, b2) = pair_files(&pts, &montecarlo::cell_base1_from_base2(), 0.0, &mut rng);
    b1[5] = point("N02", b1[5].position, 6);
    match expect_err(run_pair(&b1, &b2, &pair_options(0.02))) {
        CalibError::Tracker(TrackerError::Duplicate {
            file,
            name,
            first_line,
            line,
        }) => {
            assert_eq!((file.as_str(), name.as_str()), ("base1.csv", "N02"));
            assert_eq!((first_line, line), (2, 6));
        }
        other => panic!("unexpected {other:?}"),
    }
    // Two collections with the same target name are the same target.
    let (b1, mut b2) = pair_files(&pts, &montecarlo::cell_base1_from_base2(), 0.0, &mut rng);
    b2[0] = point("A::N05", b2[0].position, 1);
    b2[1] = point("B::N05", b2[1].position, 2);
    match expect_err(run_pair(&b1, &b2, &pair_options(0.02))) {
        CalibError::Tracker(TrackerError::Duplicate { file, name, .. }) => {
            assert_eq!((file.as_str(), name.as_str()), ("base2.csv", "N05"));
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn pair_matches_spatial_analyzer_names_by_target() {
    let truth = montecarlo::cell_base1_from_base2();
    let pts = montecarlo::spread_points();
    let text1: Vec<(String, Point3)> = pts
        .iter()
        .enumerate()
        .map(|(i, p)| (format!("A::B::P{}", i + 1), *p))
        .collect();
    // The second file in another order and another collection.
    let mut text2: Vec<(String, Point3)> = pts
        .iter()
        .enumerate()
        .map(|(i, p)| (format!("C::D::P{}", i + 1), truth.inverse() * p))
        .collect();
    text2.reverse();
    let b1 = parse_tracker("base1.csv", tracker_text(&text1).as_bytes()).unwrap();
    let b2 = parse_tracker("base2.csv", tracker_text(&text2).as_bytes()).unwrap();
    let r = run_pair(&b1, &b2, &pair_options(0.02)).unwrap();
    assert!(origin_error_mm(&r.base1_from_base2, &truth) < 1e-8);
    assert!(rotation_error_rad(&r.base1_from_base2, &truth) < 1e-12);
    assert_eq!(r.residuals[0].name, "P1");
    assert_eq!(r.residuals[11].name, "P12");
    assert!(r.rms_mm < 1e-9);
}

#[test]
fn pair_robust_names_injected_outliers() {
    let truth = montecarlo::cell_base1_from_base2();
    for seed in 0..5u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(240 + seed);
        let pts: Vec<Point3> = (0..20)
            .map(|_| {
                Point3::new(
                    rng.random_range(0.0..4000.0),
                    rng.random_range(-1500.0..1500.0),
                    rng.random_range(100.0..1900.0),
                )
            })
            .collect();
        let (mut b1, mut b2) = pair_files(&pts, &truth, 0.01, &mut rng);
        let mut idx: Vec<usize> = (0..20).collect();
        idx.shuffle(&mut rng);
        let mut bad: Vec<usize> = idx[..4].to_vec();
        bad.sort_unstable();
        for (k, &i) in bad.iter().enumerate() {
            let offset = random_unit(&mut rng).into_inner() * rng.random_range(1.0..20.0);
            if k % 2 == 0 {
                b1[i].position += offset;
            } else {
                b2[i].position += offset;
            }
        }
        let expected: Vec<String> = bad.iter().map(|&i| format!("N{:02}", i + 1)).collect();
        let options = PairOptions {
            robust: true,
            ..pair_options(0.01)
        };
        let r = run_pair(&b1, &b2, &options).unwrap();
        assert_eq!(r.outliers, expected, "seed {seed}");
        let flagged: Vec<String> = r
            .residuals
            .iter()
            .filter(|p| p.outlier)
            .map(|p| p.name.clone())
            .collect();
        assert_eq!(flagged, expected);
        let warning = r
            .warnings
            .iter()
            .find(|w| w.starts_with("robust fit rejected 4 of 20 points"))
            .unwrap_or_else(|| panic!("no rejection warning in {:?}", r.warnings));
        for name in &expected {
            assert!(warning.contains(name.as_str()), "{warning}");
        }
        assert!(r.rms_mm < 0.05, "rms {}", r.rms_mm);
        assert!(error_at(&r.base1_from_base2, &truth, &centroid(&pts)) < 0.05);
        assert!(
            r.residuals
                .iter()
                .filter(|p| p.outlier)
                .all(|p| p.error_mm > 0.5)
        );

        // Without the robust mode the outliers spoil the fit and are not named.
        let plain = run_pair(&b1, &b2, &pair_options(0.01)).unwrap();
        assert!(plain.outliers.is_empty());
        assert!(plain.rms_mm > 10.0 * r.rms_mm);
    }
}

fn noise_warning(r: &PairReport) -> Option<&String> {
    r.warnings
        .iter()
        .find(|w| w.starts_with("the residuals imply"))
}

#[test]
fn pair_noise_ratio_warning_uses_the_residual_noise() {
    let truth = montecarlo::cell_base1_from_base2();
    let pts = montecarlo::spread_points();
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let stated = 0.01;
    let (b1, b2) = pair_files(&pts, &truth, 5.0 * stated, &mut rng);
    let r = run_pair(&b1, &b2, &pair_options(stated)).unwrap();
    let s = r.sigma_from_residuals_mm.unwrap();
    assert!((0.035..0.07).contains(&s), "residual sigma {s}");
    assert_eq!(r.sigma_used_mm, s);
    assert_eq!(r.sigma_instrument_mm, stated);
    let w = noise_warning(&r).unwrap_or_else(|| panic!("{:?}", r.warnings));
    assert!(w.contains(&format!("{s:.4} mm")), "{w}");
    // The prediction is the one for the residual-based noise.
    let again = run_pair(&b1, &b2, &pair_options(s)).unwrap();
    assert!(noise_warning(&again).is_none());
    assert!((again.predicted_centroid_mm - r.predicted_centroid_mm).abs() < 1e-12);
    assert!((again.predicted_workspace_worst_mm - r.predicted_workspace_worst_mm).abs() < 1e-12);
    // Noise as stated: no warning, the stated figure is used.
    let (b1, b2) = pair_files(&pts, &truth, stated, &mut rng);
    let r = run_pair(&b1, &b2, &pair_options(stated)).unwrap();
    assert!(noise_warning(&r).is_none(), "{:?}", r.warnings);
    assert_eq!(r.sigma_used_mm, stated);
    let s = r.sigma_from_residuals_mm.unwrap();
    assert!((0.006..0.014).contains(&s), "residual sigma {s}");
}

fn budget_warning(r: &PairReport) -> Option<&String> {
    r.warnings.iter().find(|w| w.contains("accuracy budget"))
}

#[test]
fn pair_budget_warning_for_three_coplanar_points() {
    let truth = montecarlo::cell_base1_from_base2();
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let (b1, b2) = pair_files(&montecarlo::paper_points(), &truth, 0.0, &mut rng);
    let r = run_pair(&b1, &b2, &pair_options(0.02)).unwrap();
    assert!(r.predicted_workspace_worst_mm > ACCURACY_BUDGET_MM);
    assert!(budget_warning(&r).is_some(), "{:?}", r.warnings);
    assert!(
        r.warnings
            .iter()
            .any(|w| w.starts_with("only 3 common points"))
    );
    // The corner reported is one of the workspace's corners.
    let (lo, hi, c) = (r.workspace.min, r.workspace.max, r.workspace_worst_corner);
    for k in 0..3 {
        assert!(c[k] == lo[k] || c[k] == hi[k]);
    }
    assert!(r.sigma_from_residuals_mm.unwrap() < 1e-9);
}

#[test]
fn pair_no_budget_warning_for_a_good_layout() {
    let truth = montecarlo::cell_base1_from_base2();
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    let (b1, b2) = pair_files(&montecarlo::spread_points(), &truth, 0.005, &mut rng);
    let options = PairOptions {
        robust: false,
        point_sigma_mm: 0.005,
        workspace: Workspace {
            min: Point3::new(-500.0, -2000.0, 0.0),
            max: Point3::new(4500.0, 2000.0, 2000.0),
        },
        base_covariances: [None, None],
    };
    let r = run_pair(&b1, &b2, &options).unwrap();
    assert!(r.predicted_workspace_worst_mm < ACCURACY_BUDGET_MM);
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    // The same points with the 30 m default workspace and a poor instrument do warn.
    let r = run_pair(&b1, &b2, &pair_options(0.2)).unwrap();
    assert!(budget_warning(&r).is_some(), "{:?}", r.warnings);
}

#[test]
fn pair_residuals_at_one_and_a_half_times_the_instrument_switch_at_one_do_not() {
    let truth = montecarlo::cell_base1_from_base2();
    let pts = montecarlo::spread_points();
    let mut rng = ChaCha8Rng::seed_from_u64(28);
    let (b1, b2) = pair_files(&pts, &truth, 0.02, &mut rng);
    // The residuals' own noise figure does not depend on the stated one.
    let s = run_pair(&b1, &b2, &pair_options(0.02))
        .unwrap()
        .sigma_from_residuals_mm
        .unwrap();
    // 12 points: 30 degrees of freedom; chi-squared is 30 (s / stated)^2
    // against the 95 % quantile 43.77: 67.5 at 1.5 times, 30 at 1.0 times.
    let high = run_pair(&b1, &b2, &pair_options(s / 1.5)).unwrap();
    let t = high.noise_test.unwrap();
    assert_eq!(t.dof, 30);
    assert!((t.chi_squared - 67.5).abs() < 1e-9, "{t:?}");
    assert!((t.quantile - 43.773).abs() < 0.05, "{t:?}");
    assert!(t.exceeds());
    assert_eq!(high.sigma_used_mm, s);
    assert!(noise_warning(&high).is_some(), "{:?}", high.warnings);
    let same = run_pair(&b1, &b2, &pair_options(s)).unwrap();
    let t = same.noise_test.unwrap();
    assert!((t.chi_squared - 30.0).abs() < 1e-9 && !t.exceeds(), "{t:?}");
    assert_eq!(same.sigma_used_mm, s);
    assert!(noise_warning(&same).is_none(), "{:?}", same.warnings);
    // The old rule (switch only above twice the instrument) kept 1.5 times silent.
    assert!(
        t.explain().contains("within its 95 % quantile"),
        "{}",
        t.explain()
    );
    assert!(
        high.noise_test
            .unwrap()
            .explain()
            .contains("over its 95 % quantile")
    );
}

#[test]
fn pair_budget_warning_fires_when_the_prediction_crosses_the_budget() {
    let truth = montecarlo::cell_base1_from_base2();
    let pts = montecarlo::spread_points();
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    // Noise-free points: the residuals never switch the noise, and the
    // prediction is proportional to the stated sigma.
    let (b1, b2) = pair_files(&pts, &truth, 0.0, &mut rng);
    let unit = run_pair(&b1, &b2, &pair_options(0.01)).unwrap();
    let at_budget = 0.01 * ACCURACY_BUDGET_MM / unit.predicted_workspace_worst_mm;
    let over = run_pair(&b1, &b2, &pair_options(at_budget * 1.02)).unwrap();
    assert!(over.predicted_workspace_worst_mm > ACCURACY_BUDGET_MM);
    assert!(budget_warning(&over).is_some(), "{:?}", over.warnings);
    let under = run_pair(&b1, &b2, &pair_options(at_budget * 0.98)).unwrap();
    assert!(under.predicted_workspace_worst_mm < ACCURACY_BUDGET_MM);
    assert!(budget_warning(&under).is_none(), "{:?}", under.warnings);
    // The same points under the budget, with base frames whose yaw is known
    // to 2e-5 rad: their share carries the prediction over, and the warning says so.
    let mut yaw = nalgebra::Matrix6::zeros();
    yaw[(5, 5)] = 2e-5f64.powi(2);
    let options = PairOptions {
        base_covariances: [Some(yaw), Some(yaw)],
        ..pair_options(at_budget * 0.98)
    };
    let chained = run_pair(&b1, &b2, &options).unwrap();
    assert_eq!(chained.bases_included, [true, true]);
    assert!(
        chained.predicted_from_bases_mm[1] > 0.3,
        "{:?}",
        chained.predicted_from_bases_mm
    );
    let w = budget_warning(&chained).unwrap_or_else(|| panic!("{:?}", chained.warnings));
    assert!(w.contains("from the base frames"), "{w}");
    // Independent parts add in quadrature.
    let c = chained.workspace_worst_corner;
    let points_only = run_pair(
        &b1,
        &b2,
        &PairOptions {
            workspace: Workspace { min: c, max: c },
            ..pair_options(at_budget * 0.98)
        },
    )
    .unwrap()
    .predicted_workspace_worst_mm;
    let total = (points_only.powi(2) + chained.predicted_from_bases_mm[1].powi(2)).sqrt();
    assert!((total - chained.predicted_workspace_worst_mm).abs() < 1e-9);
}

#[test]
fn workspace_default_is_the_rails_seen_from_the_station_both_ways() {
    let w = Workspace::default();
    assert_eq!(w.min, Point3::new(-1000.0, -15000.0, 0.0));
    assert_eq!(w.max, Point3::new(5000.0, 15000.0, 3000.0));
    let moved = Workspace::along_rail((0.0, 30000.0), 5000.0);
    assert_eq!((moved.min.y, moved.max.y), (-5000.0, 25000.0));
}

#[test]
fn base_covariance_matches_the_scatter_of_repeated_measurements() {
    // One base, measured again and again with fresh noise: the frame's error
    // motion scatters as the first-order covariance says.
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    let truth = random_tracker_from_base(&mut rng);
    let plane_ideal = plane_in_base(12, &mut rng);
    let circle_ideal = circle_in_base(13, -60.0, 120.0);
    let x_ideal = [x_point_in_base(); 3];
    let sigma = 0.02;
    let trials = 300;
    let (mut measured, mut predicted) = ([0.0; 6], [0.0; 6]);
    for _ in 0..trials {
        let plane = measure("P", &truth, &plane_ideal, sigma, &mut rng);
        let circle = measure("C", &truth, &circle_ideal, sigma, &mut rng);
        let x = measure("L", &truth, &x_ideal, sigma, &mut rng);
        let r = calibrate_base(&BaseInput {
            plane: ("plane.csv", &plane),
            circle: ("circle.csv", &circle),
            x_point: ("xpoint.csv", &x),
            point_sigma_mm: sigma,
        })
        .unwrap();
        let d = truth.inverse() * r.tracker_from_base;
        let w = d.rotation.scaled_axis();
        let e = [
            d.translation.vector.x,
            d.translation.vector.y,
            d.translation.vector.z,
            w.x,
            w.y,
            w.z,
        ];
        for k in 0..6 {
            measured[k] += e[k] * e[k];
            predicted[k] += r.covariance[(k, k)];
        }
    }
    for k in 0..6 {
        let ratio = (measured[k] / predicted[k]).sqrt();
        assert!(
            (0.85..1.15).contains(&ratio),
            "component {k}: measured/predicted {ratio}"
        );
    }
}

// ---------------------------------------------------------------- rail
// ---------------------------------------------------------------- rail

/// Rail positions every 2500 mm over 30 m along `direction`, with a vertical
/// sag and a lateral wave of the given peak-to-valley; returns the points and
/// the injected (vertical, lateral) deviations.
fn rail_points(
    start: Point3,
    direction: &Unit<Vector3>,
    sag_pv: f64,
    wave_pv: f64,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> (Vec<TrackerPoint>, Vec<(f64, f64)>) {
    let d = direction.into_inner();
    let up = Vector3::z();
    let vertical = (up - d * up.dot(&d)).normalize();
    let lateral = vertical.cross(&d);
    let length = 30000.0;
    let mut pts = Vec::new();
    let mut injected = Vec::new();
    for k in 0..=12 {
        let s = 2500.0 * k as f64;
        // Symmetric about mid-travel, so the fitted line is the nominal one.
        let v = -sag_pv * (PI * s / length).sin();
        let l = wave_pv / 2.0 * (2.0 * PI * s / length).cos();
        pts.push(start + d * s + vertical * v + lateral * l + gaussian(rng, sigma));
        injected.push((v, l));
    }
    let names: Vec<TrackerPoint> = pts
        .iter()
        .enumerate()
        .map(|(i, p)| point(&format!("Rail::E1_{:05}", 2500 * i), *p, i + 1))
        .collect();
    (names, injected)
}

#[test]
fn rail_direction_and_straightness() {
    let mut rng = ChaCha8Rng::seed_from_u64(30);
    for _ in 0..5 {
        let yaw = rng.random_range(-PI..PI);
        let incline: f64 = rng.random_range(-0.002..0.002);
        let d = Unit::new_normalize(Vector3::new(yaw.cos(), yaw.sin(), incline));
        let start = Point3::new(
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-500.0..0.0),
        );
        let sigma = 0.01;
        let (sag, wave) = (0.5, 0.4);
        let (pts, injected) = rail_points(start, &d, sag, wave, sigma, &mut rng);
        let r = calibrate_rail("rail.csv", &pts).unwrap();
        assert!(
            (r.direction - d.into_inner()).norm() < 1e-5,
            "{:?}",
            r.direction
        );
        assert!((r.incline_deg - incline.asin().to_degrees()).abs() < 1e-3);
        assert!((r.length_mm - 30000.0).abs() < 0.1);
        assert!((r.straightness_vertical_mm - sag).abs() < 6.0 * sigma);
        assert!((r.straightness_lateral_mm - wave).abs() < 6.0 * sigma);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert_eq!(r.points.len(), 13);
        assert_eq!(r.points[0].along_mm, 0.0);
        assert_eq!(r.points[3].name, "Rail::E1_07500");
        // Per point, the deviations follow the injected shape and sign
        // (up is vertical +, lateral is vertical x direction).
        let (v0, l0) = injected[0];
        for (p, (v, l)) in r.points.iter().zip(&injected) {
            assert!(((p.vertical_mm - r.points[0].vertical_mm) - (v - v0)).abs() < 6.0 * sigma);
            assert!(((p.lateral_mm - r.points[0].lateral_mm) - (l - l0)).abs() < 6.0 * sigma);
        }
        for (k, p) in r.points.iter().enumerate() {
            assert!((p.along_mm - 2500.0 * k as f64).abs() < 0.1);
        }
        // The origin is the first point's foot on the axis.
        assert!((r.origin - start).norm() < 1.0);
        let rms = (r
            .points
            .iter()
            .map(|p| p.vertical_mm.powi(2) + p.lateral_mm.powi(2))
            .sum::<f64>()
            / 13.0)
            .sqrt();
        assert!((r.rms_mm - rms).abs() < 1e-9);
    }
}

#[test]
fn rail_direction_follows_the_file_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let d = Unit::new_normalize(Vector3::new(-0.5, 0.866, 0.0005));
    let (mut pts, _) = rail_points(
        Point3::new(100.0, 200.0, -250.0),
        &d,
        0.0,
        0.0,
        0.01,
        &mut rng,
    );
    let forward = calibrate_rail("rail.csv", &pts).unwrap();
    assert!(forward.direction.dot(&d) > 0.999_999);
    pts.reverse();
    let backward = calibrate_rail("rail.csv", &pts).unwrap();
    assert!(backward.direction.dot(&d) < -0.999_999);
    assert!(backward.warnings.is_empty(), "{:?}", backward.warnings);
    // The origin is now at the other end.
    assert!((backward.origin - forward.origin).norm() > 29_999.0);
    assert!(forward.straightness_vertical_mm < 0.06 && forward.straightness_lateral_mm < 0.06);
}

#[test]
fn rail_rejects_coincident_points() {
    let p = Point3::new(1000.0, 2000.0, -300.0);
    let pts = named("R", &[p, p, p, p, p]);
    match expect_err(calibrate_rail("rail.csv", &pts)) {
        CalibError::Geometry { file, source } => {
            assert_eq!(file, "rail.csv");
            assert!(matches!(source, GeomError::Coincident { .. }), "{source:?}");
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn rail_warns_on_out_of_order_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let d = Unit::new_normalize(Vector3::new(1.0, 0.0, 0.0));
    let (mut pts, _) = rail_points(Point3::origin(), &d, 0.0, 0.0, 0.01, &mut rng);
    pts.swap(4, 5);
    let r = calibrate_rail("rail.csv", &pts).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].contains("not in order of travel"));
    assert!(r.direction.x > 0.999_999);
}

#[test]
fn rail_warns_on_few_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let d = Unit::new_normalize(Vector3::new(0.0, 1.0, 0.0));
    let (pts, _) = rail_points(Point3::origin(), &d, 0.0, 0.0, 0.01, &mut rng);
    let r = calibrate_rail("rail.csv", &pts[..4]).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].starts_with("rail.csv: only 4 rail positions"));
    let r = calibrate_rail("rail.csv", &pts[..5]).unwrap();
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
}

// ---------------------------------------------------------------- validate

#[test]
fn validate_exact_transform_gives_zero_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    let truth = random_isometry(&mut rng);
    let pts = montecarlo::spread_points();
    let (b1, b2) = pair_files(&pts, &truth, 0.0, &mut rng);
    let r = validate("v1.csv", &b1, "v2.csv", &b2, &truth).unwrap();
    assert_eq!(r.points.len(), 12);
    assert!(
        r.points
            .iter()
            .all(|p| p.cycle == 1 && p.distance_mm < 1e-9)
    );
    assert!(r.max_distance_mm < 1e-9 && r.max_sum_abs_mm < 2e-9);
    assert!(r.iso9283.is_empty());
    // The wrong transform shows.
    let off = Isometry3::translation(0.0, 0.0, 0.1) * truth;
    let r = validate("v1.csv", &b1, "v2.csv", &b2, &off).unwrap();
    assert!(r.points.iter().all(|p| (p.delta_mm.z + 0.1).abs() < 1e-9));
}

#[test]
fn validate_known_offsets() {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let truth = random_isometry(&mut rng);
    let in1 = [
        Point3::new(1000.0, 0.0, 500.0),
        Point3::new(2000.0, 300.0, 800.0),
        Point3::new(1500.0, -400.0, 1200.0),
    ];
    let offsets = [
        Vector3::new(0.1, -0.2, 0.05),
        Vector3::new(0.0, 0.3, -0.4),
        Vector3::new(-0.05, 0.0, 0.0),
    ];
    let b1 = named("V", &in1);
    let in2: Vec<Point3> = in1
        .iter()
        .zip(&offsets)
        .map(|(p, o)| truth.inverse() * (p - o))
        .collect();
    let b2 = named("V", &in2);
    let r = validate("v1.csv", &b1, "v2.csv", &b2, &truth).unwrap();
    let sums = [0.35, 0.7, 0.05];
    let dists = [0.0525f64.sqrt(), 0.5, 0.05];
    for (k, p) in r.points.iter().enumerate() {
        assert_eq!(p.name, format!("V{:02}", k + 1));
        assert!((p.delta_mm - offsets[k]).norm() < 1e-9, "{:?}", p.delta_mm);
        assert!((p.sum_abs_mm - sums[k]).abs() < 1e-9);
        assert!((p.distance_mm - dists[k]).abs() < 1e-9);
    }
    assert!((r.max_sum_abs_mm - 0.7).abs() < 1e-9);
    assert!((r.mean_sum_abs_mm - 1.1 / 3.0).abs() < 1e-9);
    assert!((r.max_distance_mm - 0.5).abs() < 1e-9);
    assert!((r.mean_distance_mm - (dists[0] + 0.55) / 3.0).abs() < 1e-9);
}

#[test]
fn validate_iso9283_by_hand() {
    let truth = Isometry3::from_parts(
        Translation3::new(4000.0, 10.0, -5.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI - 0.004),
    );
    let p = Point3::new(1000.0, 0.0, 0.0);
    let q = Point3::new(1500.0, 200.0, 900.0);
    // Robot 1: three cycles at p, p, p + 0.3 x; and q once.
    let b1 = vec![
        point("V1", p, 1),
        point("V2", q, 2),
        point("V1", p, 3),
        point("V1", p + Vector3::new(0.3, 0.0, 0.0), 4),
        point("V3", q, 5),
        point("V3", q + Vector3::new(0.0, 0.2, 0.0), 6),
    ];
    // Robot 2 (seen in BASE1): p, p, p + 0.9 z; and q once.
    let inv = truth.inverse();
    let b2 = vec![
        point("R2::V1", inv * p, 1),
        point("R2::V1", inv * p, 2),
        point("R2::V1", inv * (p + Vector3::new(0.0, 0.0, 0.9)), 3),
        point("R2::V2", inv * q, 4),
        point("R2::V3", inv * q, 5),
        point("R2::V3", inv * q, 6),
    ];
    let r = validate("v1.csv", &b1, "v2.csv", &b2, &truth).unwrap();
    // Cycles are numbered per name in file order.
    let order: Vec<(&str, usize)> = r
        .points
        .iter()
        .map(|c| (c.name.as_str(), c.cycle))
        .collect();
    assert_eq!(
        order,
        [
            ("V1", 1),
            ("V1", 2),
            ("V1", 3),
            ("V2", 1),
            ("V3", 1),
            ("V3", 2)
        ]
    );
    assert!((r.points[2].delta_mm - Vector3::new(0.3, 0.0, -0.9)).norm() < 1e-9);
    // V2 is measured once: no ISO 9283 figures.
    let names: Vec<&str> = r.iso9283.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, ["V1", "V3"]);
    let iso = &r.iso9283[0];
    assert_eq!((iso.name.as_str(), iso.cycles), ("V1", 3));
    // Robot 1: barycentre p + 0.1 x; l = 0.1, 0.1, 0.2; mean 2/15;
    // S_l = sqrt(((1/30)^2 * 2 + (2/30)^2) / 2) = sqrt(1/300).
    let rp1 = 2.0 / 15.0 + 3.0 * (1.0f64 / 300.0).sqrt();
    // Robot 2: l = 0.3, 0.3, 0.6; mean 0.4; S_l = sqrt(0.03).
    let rp2 = 0.4 + 3.0 * 0.03f64.sqrt();
    assert!((iso.rp_base1_mm - rp1).abs() < 1e-9, "{}", iso.rp_base1_mm);
    assert!((iso.rp_base2_mm - rp2).abs() < 1e-9, "{}", iso.rp_base2_mm);
    // AP: barycentres p + (0.1, 0, 0) and p + (0, 0, 0.3).
    assert!((iso.ap_mm - 0.1f64.sqrt()).abs() < 1e-9, "{}", iso.ap_mm);
    // Two cycles, robot 1 at q and q + 0.2 y: l = 0.1, 0.1, S_l = 0; robot 2
    // at q twice: RP 0; barycentres 0.1 mm apart.
    let iso = &r.iso9283[1];
    assert_eq!(iso.cycles, 2);
    assert!((iso.rp_base1_mm - 0.1).abs() < 1e-9, "{}", iso.rp_base1_mm);
    assert!(iso.rp_base2_mm.abs() < 1e-9, "{}", iso.rp_base2_mm);
    assert!((iso.ap_mm - 0.1).abs() < 1e-9, "{}", iso.ap_mm);
}

#[test]
fn validate_rejects_different_repeat_counts() {
    let t = Isometry3::identity();
    let p = Point3::new(1.0, 2.0, 3.0);
    let b1 = vec![point("V1", p, 1), point("V1", p, 2), point("V1", p, 3)];
    let b2 = vec![point("V1", p, 1), point("V1", p, 2)];
    match expect_err(validate("v1.csv", &b1, "v2.csv", &b2, &t)) {
        CalibError::RepeatMismatch {
            first,
            second,
            name,
            count_first,
            count_second,
        } => {
            assert_eq!((first.as_str(), second.as_str()), ("v1.csv", "v2.csv"));
            assert_eq!(name, "V1");
            assert_eq!((count_first, count_second), (3, 2));
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn validate_rejects_unmatched_names() {
    let t = Isometry3::identity();
    let p = Point3::new(1.0, 2.0, 3.0);
    let b1 = vec![point("V1", p, 1), point("V2", p, 2), point("V3", p, 3)];
    let b2 = vec![point("V2", p, 1), point("V4", p, 2)];
    match expect_err(validate("v1.csv", &b1, "v2.csv", &b2, &t)) {
        CalibError::Unmatched {
            only_in_first,
            only_in_second,
            ..
        } => {
            assert_eq!(only_in_first, ["V1", "V3"]);
            assert_eq!(only_in_second, ["V4"]);
        }
        other => panic!("unexpected {other:?}"),
    }
}

// ---------------------------------------------------------------- session

fn sample_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/sample"))
}

fn truth_json() -> serde_json::Value {
    let text = std::fs::read_to_string(sample_dir().join("truth.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn truth_rows(v: &serde_json::Value, key: &str) -> Matrix4Rows {
    serde_json::from_value(v[key].clone()).unwrap()
}

fn truth_vector(v: &serde_json::Value, key: &str) -> Vector3 {
    let a: [f64; 3] = serde_json::from_value(v[key].clone()).unwrap();
    Vector3::from(a)
}

/// Two JSON values are equal, numbers to within a few ulps.
fn assert_same_json(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            let close = x == y || (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs());
            assert!(close, "{at}: {x:?} != {y:?}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                assert_same_json(u, v, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}"
            );
            for (k, u) in x {
                assert_same_json(u, &y[k], &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

/// A copy of the sample session without the named files.
fn sample_copy_without(skip: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(sample_dir()).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name().to_string_lossy().into_owned();
        if !skip.contains(&name.as_str()) {
            std::fs::copy(entry.path(), dir.path().join(&name)).unwrap();
        }
    }
    dir
}

fn run_session(dir: &Path) -> Result<calib::session::SessionReport, CalibError> {
    calibrate_session(
        dir,
        &PairOptions::default(),
        "Leica AT500",
        "2024-05-01T12:00:00Z",
    )
}

#[test]
fn session_on_the_sample_matches_the_truth() {
    let truth = truth_json();
    let s = run_session(&sample_dir()).unwrap();

    let fitted = rows(&s.pair.base1_from_base2);
    let expected = truth_rows(&truth, "base1_from_base2");
    // Through the estimated base frames (the paper's chain) the transform is
    // off by their error too: within four of its predicted sigmas.
    let sigma = s.pair.translation_sigma_mm;
    for k in 0..3 {
        let d = (fitted[k][3] - expected[k][3]).abs();
        assert!(
            d < 4.0 * sigma[k],
            "translation {k} off by {d} mm, sigma {}",
            sigma[k]
        );
        for j in 0..3 {
            let d = (fitted[k][j] - expected[k][j]).abs();
            assert!(d < 1e-4, "rotation ({k}, {j}) off by {d}");
        }
    }
    assert_eq!(s.calibration.base1_from_base2, fitted);

    for (n, key) in [(0, "tracker_from_base1"), (1, "tracker_from_base2")] {
        let t = from_rows(&truth_rows(&truth, key)).unwrap();
        let base = s.bases[n].as_ref().unwrap();
        let de = origin_error_mm(&base.tracker_from_base, &t);
        let dr = rotation_error_rad(&base.tracker_from_base, &t);
        assert!(de < 0.3, "{key}: origin off by {de} mm");
        assert!(dr < 1e-4, "{key}: rotation off by {dr} rad");
        let record = &s.calibration.robots[n];
        assert_eq!(record.id, n as u32 + 1);
        assert_eq!(
            record.tracker_from_base,
            Some(rows(&base.tracker_from_base))
        );
    }
    for (n, key) in [
        (0, "rail1_direction_in_base1"),
        (1, "rail2_direction_in_base2"),
    ] {
        let rail = s.calibration.robots[n].rail.as_ref().unwrap();
        let d = Vector3::from(rail.direction_in_base.unwrap());
        let e = truth_vector(&truth, key);
        assert!((d - e).norm() < 1e-4, "{key}: {d:?} vs {e:?}");
        assert!((rail.length_mm - 30000.0).abs() < 1.0);
    }
    let v = s.validation.as_ref().unwrap();
    let repeated: Vec<(&str, usize)> = v
        .iso9283
        .iter()
        .map(|i| (i.name.as_str(), i.cycles))
        .collect();
    assert_eq!(repeated, [("V01", 5), ("V30", 5)]);
    assert_eq!(v.points.len(), 38);
    assert_eq!(s.calibration.created, "2024-05-01T12:00:00Z");
    assert_eq!(s.calibration.instrument.name, "Leica AT500");
    let pair = s.calibration.pair.as_ref().unwrap();
    assert_eq!(pair.points, 12);
    assert_eq!(
        pair.predicted_error_mm.centroid,
        s.pair.predicted_centroid_mm
    );
}

#[test]
fn session_calibration_file_round_trips() {
    let s = run_session(&sample_dir()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calibration.json");
    s.calibration.write(&path).unwrap();
    let back = CalibrationFile::read(&path).unwrap();
    // Equal to the last few bits: serde_json, as this crate builds it (without
    // its `float_roundtrip` feature), may read a written f64 back one ulp off.
    assert_same_json(
        &serde_json::to_value(&back).unwrap(),
        &serde_json::to_value(&s.calibration).unwrap(),
        "",
    );
    assert_eq!(back.robots.len(), 2);
    assert_eq!(back.pair.is_some(), s.calibration.pair.is_some());
    let read_back = back.base1_from_base2().unwrap();
    assert!(origin_error_mm(&read_back, &s.pair.base1_from_base2) < 1e-9);
    assert!(rotation_error_rad(&read_back, &s.pair.base1_from_base2) < 1e-12);
}

#[test]
fn session_names_a_missing_base_file() {
    let dir = sample_copy_without(&["robot1_circle.csv"]);
    match expect_err(run_session(dir.path())) {
        CalibError::Input { file, problem } => {
            assert!(file.ends_with("robot1_circle.csv"), "{file}");
            assert!(problem.contains("robot 1"), "{problem}");
        }
        other => panic!("unexpected {other:?}"),
    }
}

/// Writes `points` (name, position) as a tracker file.
fn write_points(path: &Path, points: &[TrackerPoint]) {
    let text: Vec<(String, Point3)> = points
        .iter()
        .map(|p| (p.name.clone(), p.position))
        .collect();
    std::fs::write(path, tracker_text(&text)).unwrap();
}

#[test]
fn session_points_in_a_tracker_frame_need_that_robots_base() {
    let dir = sample_copy_without(&["robot1_plane.csv", "robot1_circle.csv", "robot1_xpoint.csv"]);
    match expect_err(run_session(dir.path())) {
        CalibError::Input { file, problem } => {
            assert!(file.ends_with("common1.csv"), "{file}");
            assert!(problem.contains("robot 1's base measurement"), "{problem}");
        }
        other => panic!("unexpected {other:?}"),
    }
    // Both forms of one robot's points is ambiguous, and said so.
    let dir = sample_copy_without(&[]);
    std::fs::copy(dir.path().join("common2.csv"), dir.path().join("base2.csv")).unwrap();
    match expect_err(run_session(dir.path())) {
        CalibError::Input { file, problem } => {
            assert!(file.ends_with("common2.csv"), "{file}");
            assert!(
                problem.contains("base2.csv") && problem.contains("keep one"),
                "{problem}"
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    // Neither form: named.
    let dir = sample_copy_without(&["common2.csv"]);
    match expect_err(run_session(dir.path())) {
        CalibError::Input { file, problem } => {
            assert!(file.ends_with("common2.csv"), "{file}");
            assert!(problem.contains("base2.csv"), "{problem}");
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn session_without_robot_files_still_calibrates_the_pair() {
    // Robot 1's common points given in BASE1 (here through the true base),
    // so its base files may be left out; its base error is then not predicted.
    let dir = sample_copy_without(&[
        "robot1_plane.csv",
        "robot1_circle.csv",
        "robot1_xpoint.csv",
        "robot2_rail.csv",
        "common1.csv",
        "validate1.csv",
        "validate2.csv",
    ]);
    let truth = from_rows(&truth_rows(&truth_json(), "tracker_from_base1")).unwrap();
    let common1 = calib::tracker::read_tracker_file(&sample_dir().join("common1.csv")).unwrap();
    write_points(
        &dir.path().join("base1.csv"),
        &calib::session::through_base(common1, &truth),
    );
    let s = run_session(dir.path()).unwrap();
    assert_eq!(s.pair.bases_included, [false, true]);
    assert!(s.bases[0].is_none() && s.bases[1].is_some());
    assert!(s.rails[0].is_some() && s.rails[1].is_none());
    let r1 = &s.calibration.robots[0];
    assert!(r1.tracker_from_base.is_none() && r1.base.is_none());
    // The rail is known in the tracker's frame only.
    assert!(r1.rail.as_ref().unwrap().direction_in_base.is_none());
    assert!(s.calibration.robots[1].rail.is_none());
}

#[test]
fn session_needs_both_validation_files() {
    for (present, missing) in [
        ("validate1.csv", "validate2.csv"),
        ("validate2.csv", "validate1.csv"),
    ] {
        let dir = sample_copy_without(&[missing]);
        let err = expect_err(run_session(dir.path()));
        match &err {
            CalibError::Input { file, problem } => {
                assert!(file.ends_with(present), "{file}");
                assert!(problem.contains(missing), "{problem}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    // Neither is fine.
    let dir = sample_copy_without(&["validate1.csv", "validate2.csv"]);
    assert!(run_session(dir.path()).unwrap().validation.is_none());
}

#[test]
fn session_chain_carries_a_biased_base_into_the_pair() {
    // Robot 1's base plate measured 0.5 mm high (a target seated on a chip):
    // the estimated BASE1 is 0.5 mm up, so every common point reaches the
    // pair fit 0.5 mm low in BASE1, and base1_from_base2 moves with it.
    let plain = run_session(&sample_dir()).unwrap();
    let dir = sample_copy_without(&["robot1_plane.csv"]);
    let plane = calib::tracker::read_tracker_file(&sample_dir().join("robot1_plane.csv")).unwrap();
    let raised: Vec<TrackerPoint> = plane
        .into_iter()
        .map(|p| TrackerPoint {
            position: p.position + Vector3::new(0.0, 0.0, 0.5),
            ..p
        })
        .collect();
    write_points(&dir.path().join("robot1_plane.csv"), &raised);
    let biased = run_session(dir.path()).unwrap();
    let shift = biased.pair.base1_from_base2.translation.vector
        - plain.pair.base1_from_base2.translation.vector;
    assert!((shift.z + 0.5).abs() < 0.01, "BASE1 shift {shift:?}");
    assert!(shift.x.abs() < 0.01 && shift.y.abs() < 0.01, "{shift:?}");
    // Both bases' covariances are in the prediction, and they dominate the far corner.
    assert_eq!(plain.pair.bases_included, [true, true]);
    let [at_centroid, at_corner] = plain.pair.predicted_from_bases_mm;
    assert!(0.0 < at_centroid && at_centroid < plain.pair.predicted_centroid_mm);
    assert!(at_corner > 0.5 * plain.pair.predicted_workspace_worst_mm);
    let record = plain.calibration.robots[0].base.as_ref().unwrap();
    let stored = record.covariance.unwrap();
    let back = calib::calfile::covariance_from_mm_deg(&stored);
    let original = &plain.bases[0].as_ref().unwrap().covariance;
    assert!((back - original).norm() <= 1e-12 * original.norm());
}

// ---------------------------------------------------------------- Monte Carlo

#[test]
fn montecarlo_prediction_matches_measurement() {
    for (set, pts, seed) in [
        ("paper", montecarlo::paper_points(), 1),
        ("spread", montecarlo::spread_points(), 2),
    ] {
        let rows = montecarlo::accuracy(set, &pts, 2000, seed).unwrap();
        assert_eq!(rows.len(), 2);
        for row in &rows {
            assert_eq!((row.set, row.points), (set, pts.len()));
            let ratio = row.ratio();
            assert!(
                (0.9..1.1).contains(&ratio),
                "{set} {}: ratio {ratio}",
                row.target
            );
            assert!(row.fitzpatrick_rms_mm > 0.0);
        }
        assert_eq!(rows[0].distance_mm, 0.0);
        assert!((rows[1].distance_mm - 30000.0).abs() < 1e-9);
        assert!(rows[1].predicted_rms_mm > rows[0].predicted_rms_mm);
    }
}

#[test]
fn montecarlo_timing_rows() {
    let rows = montecarlo::timing(1000, 3, 1).unwrap();
    assert_eq!(rows.len(), 2);
    assert_ne!(rows[0].method, rows[1].method);
    for row in &rows {
        assert_eq!(row.pairs, 1000);
        assert!(row.min_ms > 0.0 && row.median_ms >= row.min_ms, "{row:?}");
    }
}

#[test]
fn a_figure_over_the_budget_never_prints_as_within_it() {
    use calib::pair::mm_against_budget;
    assert_eq!(mm_against_budget(0.2504), "0.2504");
    assert_eq!(mm_against_budget(0.250_000_4), "0.2500004");
    assert_eq!(mm_against_budget(0.25), "0.250");
    assert_eq!(mm_against_budget(0.2496), "0.250");
    assert_eq!(mm_against_budget(1.12), "1.120");
}
