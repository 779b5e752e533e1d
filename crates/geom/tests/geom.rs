//! Synthetic ground truth for the geometry crate: frames, fits, registration,
//! robust registration and uncertainty, with property tests for the invariants.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use geom::diagnose::{GeometryWarning, diagnose};
use geom::fit::{fit_circle, fit_line, fit_plane};
use geom::frame::{Kuka, abc_from_rotation, from_row_major, rotation_from_abc, to_row_major};
use geom::register::{self, RobustOptions};
use geom::uncertainty::{RegistrationUncertainty, fitzpatrick_tre, fle_from_residuals};
use geom::{GeomError, Point3, Vector3};
use nalgebra::{Isometry3, Rotation3, Translation3, Unit, UnitQuaternion};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn random_rotation(r: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
    let v: [f64; 3] = UnitSphere.sample(r);
    let angle = r.random_range(0.0..std::f64::consts::PI);
    UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::from(v)), angle)
}

fn random_transform(r: &mut ChaCha8Rng) -> Isometry3<f64> {
    let t = Vector3::new(
        r.random_range(-20000.0..20000.0),
        r.random_range(-20000.0..20000.0),
        r.random_range(-3000.0..3000.0),
    );
    Isometry3::from_parts(Translation3::from(t), random_rotation(r))
}

fn random_points(r: &mut ChaCha8Rng, n: usize, half: [f64; 3]) -> Vec<Point3> {
    (0..n)
        .map(|_| {
            Point3::new(
                r.random_range(-half[0]..half[0]),
                r.random_range(-half[1]..half[1]),
                r.random_range(-half[2]..half[2]),
            )
        })
        .collect()
}

fn add_noise(r: &mut ChaCha8Rng, pts: &[Point3], sigma: f64) -> Vec<Point3> {
    let n = Normal::new(0.0, sigma).unwrap();
    pts.iter()
        .map(|p| p + Vector3::new(n.sample(r), n.sample(r), n.sample(r)))
        .collect()
}

fn max_abs_diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max()
}

// ---------- frames ----------

proptest! {
    #[test]
    fn kuka_frame_round_trip(x in -5e4..5e4f64, y in -5e4..5e4f64, z in -5e4..5e4f64,
                             a in -180.0..180.0f64, b in -90.0..90.0f64, c in -180.0..180.0f64) {
        let k = Kuka { x, y, z, a, b, c };
        let iso = k.to_isometry();
        let back = Kuka::from_isometry(&iso);
        prop_assert!(max_abs_diff(&iso, &back.to_isometry()) < 1e-9);
        prop_assert!(back.b >= -90.0 && back.b <= 90.0);
        prop_assert!(back.a > -180.0 && back.a <= 180.0 && back.c > -180.0 && back.c <= 180.0);
        // Away from the lock the angles themselves come back.
        if b.abs() < 89.0 && a.abs() < 179.9 && c.abs() < 179.9 {
            prop_assert!((back.a - a).abs() < 1e-8 && (back.b - b).abs() < 1e-8 && (back.c - c).abs() < 1e-8);
        }
    }

    #[test]
    fn abc_near_gimbal_lock(a in -180.0..180.0f64, db in -1e-3..1e-3f64, c in -180.0..180.0f64, sign in prop::bool::ANY) {
        let b = if sign { 90.0 - db.abs() } else { -90.0 + db.abs() };
        let r = rotation_from_abc(a, b, c);
        let [a2, b2, c2] = abc_from_rotation(&r);
        prop_assert!((rotation_from_abc(a2, b2, c2).matrix() - r.matrix()).abs().max() < 1e-12);
    }

    #[test]
    fn row_major_round_trip(seed in any::<u64>()) {
        let t = random_transform(&mut rng(seed));
        let back = from_row_major(&to_row_major(&t), 1e-9).unwrap();
        prop_assert!(max_abs_diff(&t, &back) < 1e-9);
    }

    #[test]
    fn inverse_composes_to_identity(seed in any::<u64>()) {
        let t = random_transform(&mut rng(seed));
        prop_assert!(max_abs_diff(&(t.inverse() * t), &Isometry3::identity()) < 1e-9);
    }
}

// ---------- registration ----------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn horn_matches_svd_and_truth(seed in any::<u64>(), n in 3usize..200) {
        let mut r = rng(seed);
        let truth = random_transform(&mut r);
        let from = random_points(&mut r, n, [2000.0, 1500.0, 900.0]);
        let to: Vec<Point3> = add_noise(&mut r, &from.iter().map(|p| truth * p).collect::<Vec<_>>(), 0.01);
        let h = register::horn(&from, &to).unwrap();
        let s = register::svd(&from, &to).unwrap();
        prop_assert!(max_abs_diff(&h, &s) < 1e-7, "horn vs svd {}", max_abs_diff(&h, &s));
        // Noise 10 um over a metre-scale spread: within a fraction of a mm everywhere in the box.
        prop_assert!((h.translation.vector - truth.translation.vector).norm() < 2.0);
        prop_assert!(h.rotation.angle_to(&truth.rotation) < 1e-4);
    }

    #[test]
    fn registration_invariants(seed in any::<u64>()) {
        let mut r = rng(seed);
        let truth = random_transform(&mut r);
        let from = random_points(&mut r, 8, [1000.0, 1000.0, 1000.0]);
        let to = add_noise(&mut r, &from.iter().map(|p| truth * p).collect::<Vec<_>>(), 0.05);
        let fwd = register::horn(&from, &to).unwrap();
        let back = register::horn(&to, &from).unwrap();
        // Swapping the sets gives the inverse.
        prop_assert!(max_abs_diff(&(fwd * back), &Isometry3::identity()) < 1e-8);
        // Moving one set rigidly moves the result by the same motion.
        let g = random_transform(&mut r);
        let moved: Vec<Point3> = to.iter().map(|p| g * p).collect();
        let fwd2 = register::horn(&from, &moved).unwrap();
        prop_assert!(max_abs_diff(&fwd2, &(g * fwd)) < 1e-6);
        // The result is a proper rotation.
        prop_assert!((fwd.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn rotations_near_180_degrees() {
    let mut r = rng(7);
    for k in 0..200i32 {
        let axis: [f64; 3] = UnitSphere.sample(&mut r);
        let angle = std::f64::consts::PI - 10f64.powi(-(k % 10)) * r.random_range(0.0..1.0);
        let truth = Isometry3::from_parts(
            Translation3::new(3983.59, -11.24, 4.29),
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle),
        );
        let from = random_points(&mut r, 3 + (k as usize) % 7, [1500.0, 1500.0, 500.0]);
        let to: Vec<Point3> = from.iter().map(|p| truth * p).collect();
        let h = register::horn(&from, &to).unwrap();
        let s = register::svd(&from, &to).unwrap();
        assert!(max_abs_diff(&h, &truth) < 1e-8, "horn at {angle}");
        assert!(
            max_abs_diff(&s, &truth) < 1e-7,
            "svd at {angle}: {}",
            max_abs_diff(&s, &truth)
        );
    }
}

#[test]
fn exactly_180_degrees_about_z_as_in_the_paper() {
    let truth = Isometry3::from_parts(
        Translation3::new(3983.5904, -11.2395, 4.2884),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let from = vec![
        Point3::new(1635.32, 5.08, 898.32),
        Point3::new(1582.66, 140.63, 898.93),
        Point3::new(2291.08, 323.59, 898.14),
    ];
    let to: Vec<Point3> = from.iter().map(|p| truth * p).collect();
    assert!(max_abs_diff(&register::horn(&from, &to).unwrap(), &truth) < 1e-8);
}

#[test]
fn paper_equation_8_matches_nalgebra() {
    let mut r = rng(3);
    for _ in 0..100 {
        let q = random_rotation(&mut r);
        let m = register::rotation_from_quaternion([q.w, q.i, q.j, q.k]);
        assert!((m - q.to_rotation_matrix().matrix()).abs().max() < 1e-12);
    }
}

#[test]
fn thousand_points_with_tracker_noise() {
    let mut r = rng(11);
    let truth = random_transform(&mut r);
    let from = random_points(&mut r, 1000, [15000.0, 2000.0, 1000.0]);
    let to = add_noise(
        &mut r,
        &from.iter().map(|p| truth * p).collect::<Vec<_>>(),
        0.015,
    );
    let h = register::horn(&from, &to).unwrap();
    let res = register::residuals(&h, &from, &to);
    let rms = geom::fit::rms(&res);
    // 3D residual RMS of per-axis 15 um noise: sqrt(3) * 15 um * sqrt(1 - 2/N).
    assert!(
        (rms / (0.015 * 3f64.sqrt()) - 1.0).abs() < 0.08,
        "rms {rms}"
    );
}

#[test]
fn weights_switch_points_off() {
    let mut r = rng(5);
    let truth = random_transform(&mut r);
    let from = random_points(&mut r, 10, [1000.0, 1000.0, 1000.0]);
    let mut to: Vec<Point3> = from.iter().map(|p| truth * p).collect();
    to[3] += Vector3::new(50.0, -20.0, 10.0);
    let mut w = vec![1.0; 10];
    w[3] = 0.0;
    let fit = register::horn_weighted(&from, &to, &w).unwrap();
    assert!(max_abs_diff(&fit, &truth) < 1e-8);
    // Uniform weights equal the unweighted fit.
    let fit2 = register::horn_weighted(&from, &to, &[2.5; 10]).unwrap();
    assert!(max_abs_diff(&fit2, &register::horn(&from, &to).unwrap()) < 1e-9);
    // Bad weights are named.
    w[4] = -1.0;
    assert!(matches!(
        register::horn_weighted(&from, &to, &w),
        Err(GeomError::BadWeight { index: 4, .. })
    ));
    assert!(matches!(
        register::horn_weighted(&from, &to, &[0.0; 10]),
        Err(GeomError::BadWeight { .. })
    ));
    assert!(register::horn_weighted(&from, &to, &[1.0; 9]).is_err());
}

#[test]
fn robust_mode_names_twenty_percent_outliers() {
    for (seed, n) in [(1u64, 10usize), (2, 20), (3, 50), (4, 200), (5, 1000)] {
        let mut r = rng(seed);
        let truth = random_transform(&mut r);
        let from = random_points(&mut r, n, [3000.0, 2000.0, 1000.0]);
        let mut to = add_noise(
            &mut r,
            &from.iter().map(|p| truth * p).collect::<Vec<_>>(),
            0.02,
        );
        let bad: Vec<usize> = (0..n).filter(|i| i % 5 == 2).collect();
        for &i in &bad {
            let dir: [f64; 3] = UnitSphere.sample(&mut r);
            to[i] += Vector3::from(dir) * r.random_range(0.5..50.0);
        }
        let fit = register::robust(
            &from,
            &to,
            &RobustOptions {
                sigma_mm: 0.02 * 2f64.sqrt(),
                ..Default::default()
            },
        )
        .unwrap();
        let found = fit.outliers();
        for i in &bad {
            assert!(
                found.contains(i),
                "n={n}: outlier {i} missed; found {found:?}"
            );
        }
        // False alarms at a 99.9 % threshold: at most a handful.
        let false_alarms = found.len() - bad.len();
        assert!(
            false_alarms <= 1 + n / 200,
            "n={n}: {false_alarms} false alarms"
        );
        assert!(max_abs_diff(&fit.transform, &truth) < 0.05, "n={n}");
        // The plain fit is visibly pulled by the outliers.
        assert!(
            max_abs_diff(&register::horn(&from, &to).unwrap(), &truth)
                > max_abs_diff(&fit.transform, &truth)
        );
    }
}

#[test]
fn robust_mode_is_repeatable_and_bounded() {
    let mut r = rng(9);
    let truth = random_transform(&mut r);
    let from = random_points(&mut r, 400, [3000.0, 2000.0, 1000.0]);
    let mut to = add_noise(
        &mut r,
        &from.iter().map(|p| truth * p).collect::<Vec<_>>(),
        0.02,
    );
    for p in to.iter_mut().take(80) {
        *p += Vector3::new(5.0, 0.0, 0.0);
    }
    let a = register::robust(&from, &to, &RobustOptions::default()).unwrap();
    let b = register::robust(&from, &to, &RobustOptions::default()).unwrap();
    assert_eq!(a, b);
    // Too few points for robust mode.
    assert!(matches!(
        register::robust(&from[..3], &to[..3], &RobustOptions::default()),
        Err(GeomError::TooFewPoints { needed: 4, .. })
    ));
}

#[test]
fn robust_mode_reports_the_scale_of_sets_that_do_not_agree() {
    // Unrelated point sets: the robust scale shows it (the calibration layer warns on it).
    let mut r = rng(13);
    let from = random_points(&mut r, 20, [1000.0, 1000.0, 1000.0]);
    let to = random_points(&mut r, 20, [1000.0, 1000.0, 1000.0]);
    let fit = register::robust(
        &from,
        &to,
        &RobustOptions {
            sigma_mm: 0.01,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(fit.scale_mm > 100.0 * 0.01, "scale {}", fit.scale_mm);
}

#[test]
fn degenerate_sets() {
    let line: Vec<Point3> = (0..5)
        .map(|i| Point3::new(i as f64 * 100.0, 2.0 * i as f64, 0.0))
        .collect();
    assert!(matches!(
        register::horn(&line, &line),
        Err(GeomError::Collinear { .. })
    ));
    assert!(matches!(diagnose(&line), Err(GeomError::Collinear { .. })));
    let same = vec![Point3::new(1.0, 2.0, 3.0); 4];
    assert!(matches!(
        register::horn(&same, &same),
        Err(GeomError::Coincident { .. })
    ));
    let two = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)];
    assert!(matches!(
        register::horn(&two, &two),
        Err(GeomError::TooFewPoints { .. })
    ));
    let three = vec![
        Point3::origin(),
        Point3::new(1.0, 0.0, 0.0),
        Point3::new(0.0, 1.0, 0.0),
    ];
    assert!(matches!(
        register::horn(&three, &three[..2]),
        Err(GeomError::LengthMismatch { .. })
    ));
    let mut nan = three.clone();
    nan[1].y = f64::NAN;
    assert!(matches!(
        register::horn(&nan, &three),
        Err(GeomError::NotFinite { index: 1 })
    ));
}

#[test]
fn diagnostics_warn_about_weak_layouts() {
    let paper = vec![
        Point3::new(1635.32, 5.08, 898.32),
        Point3::new(1582.66, 140.63, 898.93),
        Point3::new(2291.08, 323.59, 898.14),
    ];
    let d = diagnose(&paper).unwrap();
    assert!(d.warnings.contains(&GeometryWarning::ThreePoints));
    assert!(
        d.warnings
            .iter()
            .any(|w| matches!(w, GeometryWarning::NearlyCoplanar { .. }))
    );
    let text: Vec<String> = d.warnings.iter().map(|w| w.to_string()).collect();
    assert!(text.iter().any(|t| t.contains("measure at least 6 points")));
    assert!(text.iter().any(|t| t.contains("above and below")));

    let nearly_line: Vec<Point3> = (0..6)
        .map(|i| {
            Point3::new(
                i as f64 * 500.0,
                if i % 2 == 0 { 5.0 } else { -5.0 },
                (i % 3) as f64 * 4.0,
            )
        })
        .collect();
    let d = diagnose(&nearly_line).unwrap();
    assert!(
        d.warnings
            .iter()
            .any(|w| matches!(w, GeometryWarning::NearlyCollinear { .. }))
    );

    let mut r = rng(1);
    let good = random_points(&mut r, 12, [2000.0, 1500.0, 900.0]);
    assert!(diagnose(&good).unwrap().warnings.is_empty());
}

// ---------- uncertainty ----------

#[test]
fn propagation_equals_fitzpatrick_for_isotropic_noise() {
    let mut r = rng(21);
    for n in [3usize, 4, 12, 50] {
        let fid = random_points(&mut r, n, [2000.0, 1500.0, 900.0]);
        let sigma = 0.01;
        let u = RegistrationUncertainty::isotropic(&fid, sigma).unwrap();
        for target in [
            Point3::origin(),
            Point3::new(0.0, 30000.0, 0.0),
            Point3::new(4000.0, -3000.0, 2000.0),
        ] {
            let a = u.rms_at(&target);
            let b = fitzpatrick_tre(&fid, sigma * 3f64.sqrt(), &target).unwrap();
            assert!((a / b - 1.0).abs() < 1e-9, "n={n}: {a} vs {b}");
        }
    }
}

#[test]
fn prediction_is_honest_in_monte_carlo() {
    // Anisotropic, point-dependent noise on both sets; 3000 trials.
    let mut r = rng(42);
    let truth = random_transform(&mut r);
    let from = random_points(&mut r, 6, [2000.0, 1500.0, 300.0]);
    let to_true: Vec<Point3> = from.iter().map(|p| truth * p).collect();
    let sig_from = Vector3::new(0.03, 0.01, 0.02);
    let sig_to = Vector3::new(0.01, 0.04, 0.01);
    let cov: Vec<_> = to_true
        .iter()
        .map(|_| {
            let cf = nalgebra::Matrix3::from_diagonal(&sig_from.component_mul(&sig_from));
            let ct = nalgebra::Matrix3::from_diagonal(&sig_to.component_mul(&sig_to));
            let rm = truth.rotation.to_rotation_matrix();
            ct + rm.matrix() * cf * rm.matrix().transpose()
        })
        .collect();
    let u = RegistrationUncertainty::new(&to_true, &cov, None).unwrap();
    let far = truth * Point3::new(0.0, 30000.0, 0.0);
    let std = Normal::new(0.0, 1.0).unwrap();
    let mut sum2 = 0.0;
    let trials = 3000;
    for _ in 0..trials {
        let f: Vec<Point3> = from
            .iter()
            .map(|p| {
                p + Vector3::new(std.sample(&mut r), std.sample(&mut r), std.sample(&mut r))
                    .component_mul(&sig_from)
            })
            .collect();
        let t: Vec<Point3> = to_true
            .iter()
            .map(|p| {
                p + Vector3::new(std.sample(&mut r), std.sample(&mut r), std.sample(&mut r))
                    .component_mul(&sig_to)
            })
            .collect();
        let est = register::horn(&f, &t).unwrap();
        sum2 += (est * Point3::new(0.0, 30000.0, 0.0) - far).norm_squared();
    }
    let measured = (sum2 / trials as f64).sqrt();
    let ratio = measured / u.rms_at(&far);
    assert!(
        (0.93..1.07).contains(&ratio),
        "measured/predicted = {ratio}"
    );
}

#[test]
fn worst_corner_and_transform_covariance() {
    let mut r = rng(8);
    let fid = random_points(&mut r, 12, [2000.0, 1500.0, 900.0]);
    let u = RegistrationUncertainty::isotropic(&fid, 0.01).unwrap();
    let (corner, worst) = u.worst_in_box(
        &Point3::new(-500.0, 0.0, 0.0),
        &Point3::new(4500.0, 30000.0, 3000.0),
    );
    assert!((corner.y - 30000.0).abs() < 1e-9);
    for _ in 0..200 {
        let p = Point3::new(
            r.random_range(-500.0..4500.0),
            r.random_range(0.0..30000.0),
            r.random_range(0.0..3000.0),
        );
        assert!(u.rms_at(&p) <= worst + 1e-12);
    }
    // Translation sigma at the origin equals the TRE of the origin point.
    let (t_sig, _) = u.transform_sigmas();
    let t_rms = (t_sig[0].powi(2) + t_sig[1].powi(2) + t_sig[2].powi(2)).sqrt();
    assert!((t_rms - u.rms_at(&Point3::origin())).abs() < 1e-12);
}

#[test]
fn fle_estimate_from_residuals() {
    let mut r = rng(17);
    let truth = random_transform(&mut r);
    let from = random_points(&mut r, 500, [2000.0, 1500.0, 900.0]);
    let to = add_noise(
        &mut r,
        &from.iter().map(|p| truth * p).collect::<Vec<_>>(),
        0.02,
    );
    let h = register::horn(&from, &to).unwrap();
    let fle = fle_from_residuals(&register::residuals(&h, &from, &to)).unwrap();
    assert!((fle / (0.02 * 3f64.sqrt()) - 1.0).abs() < 0.06, "{fle}");
    assert!(fle_from_residuals(&[0.1, 0.2]).is_none());
}

// ---------- fits ----------

#[test]
fn plane_fit_recovers_a_tilted_plane() {
    let mut r = rng(31);
    let rot = random_rotation(&mut r);
    let origin = Point3::new(100.0, -50.0, 900.0);
    let pts: Vec<Point3> = (0..40)
        .map(|_| {
            origin
                + rot
                    * Vector3::new(
                        r.random_range(-800.0..800.0),
                        r.random_range(-800.0..800.0),
                        0.0,
                    )
        })
        .collect();
    let noisy = add_noise(&mut r, &pts, 0.01);
    let fit = fit_plane(&noisy).unwrap();
    let n_true = rot * Vector3::z();
    assert!(fit.plane.normal.dot(&n_true).abs() > 1.0 - 1e-9);
    assert!(fit.rms_mm < 0.02 && fit.flatness_mm < 0.1 && fit.flatness_mm > fit.rms_mm);
    assert!(matches!(
        fit_plane(&pts[..2]),
        Err(GeomError::TooFewPoints { .. })
    ));
    let line: Vec<Point3> = (0..4).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
    assert!(matches!(fit_plane(&line), Err(GeomError::Collinear { .. })));
}

#[test]
fn line_fit_direction_and_straightness() {
    let dir = Vector3::new(0.01, 1.0, -0.002).normalize();
    let pts: Vec<Point3> = (0..30)
        .map(|i| {
            let s = i as f64 * 1000.0;
            Point3::new(10.0, 20.0, 30.0)
                + dir * s
                + Vector3::new(0.0, 0.0, 0.05 * (s / 30000.0 * 3.0).sin())
        })
        .collect();
    let fit = fit_line(&pts).unwrap();
    assert!(fit.line.direction.dot(&dir) > 1.0 - 1e-8);
    assert!(fit.max_mm < 0.06 && fit.max_mm > 0.01);
    let same = vec![Point3::new(1.0, 1.0, 1.0); 3];
    assert!(matches!(fit_line(&same), Err(GeomError::Coincident { .. })));
}

fn arc_points(
    r: &mut ChaCha8Rng,
    radius: f64,
    arc_deg: f64,
    n: usize,
    sigma: f64,
) -> (Vec<Point3>, Point3, Vector3) {
    let rot = random_rotation(r);
    let centre = Point3::new(500.0, -200.0, 1045.0);
    let start = r.random_range(0.0..360.0f64);
    let pts: Vec<Point3> = (0..n)
        .map(|i| {
            let a = (start + arc_deg * i as f64 / (n - 1) as f64).to_radians();
            centre + rot * Vector3::new(radius * a.cos(), radius * a.sin(), 0.0)
        })
        .collect();
    (add_noise(r, &pts, sigma), centre, rot * Vector3::z())
}

#[test]
fn circle_fit_is_unbiased_on_short_arcs_where_kasa_is_not() {
    // A 30 degree arc with noise large against its sagitta: Kasa's fit shrinks
    // the circle by tens of mm on average; the geometric fit stays centred on
    // the truth (its mean error is within a few standard errors of zero).
    let mut r = rng(77);
    let trials = 2000;
    let (mut geo, mut geo2, mut kasa) = (0.0, 0.0, 0.0);
    for _ in 0..trials {
        let (pts, _, normal) = arc_points(&mut r, 1000.0, 30.0, 20, 2.0);
        let fit = fit_circle(&pts).unwrap();
        geo += fit.circle.radius - 1000.0;
        geo2 += (fit.circle.radius - 1000.0).powi(2);
        kasa += fit.algebraic.radius - 1000.0;
        assert!(fit.circle.normal.dot(&normal).abs() > 0.99);
        assert!((fit.arc_deg - 30.0).abs() < 10.0, "arc {}", fit.arc_deg);
    }
    let t = trials as f64;
    let (geo_mean, kasa_mean) = (geo / t, kasa / t);
    let standard_error = ((geo2 / t - geo_mean * geo_mean) / t).sqrt();
    assert!(kasa_mean < -15.0, "kasa bias {kasa_mean}");
    assert!(
        geo_mean.abs() < 4.0 * standard_error,
        "geometric bias {geo_mean} (se {standard_error})"
    );
}

#[test]
fn circle_fit_on_a_30_degree_arc_with_tracker_noise() {
    // An A1 circle of a KR 500 flange target (r ~ 2.5 m) over 30 degrees, 12
    // points, 20 um noise: the centre, which sets the base origin, within 1 mm.
    let mut r = rng(79);
    for _ in 0..100 {
        let (pts, centre, normal) = arc_points(&mut r, 2500.0, 30.0, 12, 0.02);
        let fit = fit_circle(&pts).unwrap();
        assert!(
            (fit.circle.centre - centre).norm() < 2.0,
            "{}",
            (fit.circle.centre - centre).norm()
        );
        assert!((fit.circle.radius - 2500.0).abs() < 2.0);
        assert!(fit.circle.normal.dot(&normal).abs() > 1.0 - 1e-6);
        assert!((fit.arc_deg - 30.0).abs() < 0.05);
        assert!(fit.rms_mm < 0.04);
    }
}

#[test]
fn circle_fit_full_circle_and_exact_points() {
    let mut r = rng(78);
    let (pts, centre, _) = arc_points(&mut r, 1800.0, 300.0, 24, 0.0);
    let fit = fit_circle(&pts).unwrap();
    assert!((fit.circle.radius - 1800.0).abs() < 1e-6);
    assert!((fit.circle.centre - centre).norm() < 1e-6);
    assert!((fit.arc_deg - 300.0).abs() < 1e-6);
    let three = [pts[0], pts[5], pts[11]];
    let fit3 = fit_circle(&three).unwrap();
    assert!((fit3.circle.radius - 1800.0).abs() < 1e-6);
    let line: Vec<Point3> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
    assert!(matches!(
        fit_circle(&line),
        Err(GeomError::Collinear { .. })
    ));
}

#[test]
fn rotation_helpers_agree() {
    let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3);
    let [a, b, c] = abc_from_rotation(&r);
    assert!(a.abs() < 1e-12 && (b - 0.3f64.to_degrees()).abs() < 1e-12 && c.abs() < 1e-12);
}

// ---------------------------------------------------------------- stats

#[test]
fn normal_quantile_matches_the_table() {
    use geom::stats::normal_quantile;
    for (p, z) in [
        (0.5, 0.0),
        (0.95, 1.644_853_627),
        (0.975, 1.959_963_985),
        (0.99, 2.326_347_874),
        (0.01, -2.326_347_874),
        (0.001, -3.090_232_306),
    ] {
        let got = normal_quantile(p).unwrap();
        assert!((got - z).abs() < 1e-8, "p {p}: {got} vs {z}");
    }
    for bad in [0.0, 1.0, -0.1, f64::NAN] {
        assert!(matches!(
            normal_quantile(bad),
            Err(GeomError::OutOfDomain { .. })
        ));
    }
}

#[test]
fn chi_squared_quantile_matches_the_table_within_wilson_hilferty() {
    use geom::stats::chi_squared_quantile;
    // Upper 95 % points of chi-squared (statistical tables), and the
    // approximation's documented bound at each.
    for (dof, exact, tolerance) in [
        (1, 3.841, 0.025),
        (3, 7.815, 0.006),
        (6, 12.592, 0.003),
        (10, 18.307, 0.001),
        (20, 31.410, 0.001),
        (30, 43.773, 0.001),
        (100, 124.342, 0.001),
    ] {
        let got = chi_squared_quantile(0.95, dof).unwrap();
        let rel = (got - exact).abs() / exact;
        assert!(rel < tolerance, "dof {dof}: {got} vs {exact} ({rel})");
    }
    // 99 %, 30 degrees of freedom: 50.892.
    let got = chi_squared_quantile(0.99, 30).unwrap();
    assert!((got - 50.892).abs() / 50.892 < 0.001, "{got}");
    assert!(matches!(
        chi_squared_quantile(0.95, 0),
        Err(GeomError::OutOfDomain { .. })
    ));
}

// ---------------------------------------------------------------- chained uncertainty

#[test]
fn frame_uncertainty_is_the_displacement_of_a_small_frame_error() {
    use geom::uncertainty::FrameUncertainty;
    use nalgebra::{Matrix6, Vector6};
    let a_from_f = Isometry3::new(
        Vector3::new(3983.6, -11.2, 4.3),
        Vector3::new(0.001, -0.002, 3.1),
    );
    // A rank-one covariance along one small motion: the predicted covariance
    // at a target is the outer product of that motion's displacement there.
    let motion = Vector6::new(0.05, -0.02, 0.03, 1e-5, -2e-5, 3e-5);
    let cov: Matrix6<f64> = motion * motion.transpose();
    let u = FrameUncertainty {
        a_from_f,
        covariance: cov,
    };
    let delta = Isometry3::new(
        Vector3::new(motion[0], motion[1], motion[2]),
        Vector3::new(motion[3], motion[4], motion[5]),
    );
    for target in [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(-1000.0, -15000.0, 0.0),
        Point3::new(5000.0, 15000.0, 3000.0),
    ] {
        // The point fixed in F, seen through the moved frame.
        let x = a_from_f.inverse() * target;
        let moved = a_from_f * delta * x;
        let d = moved - target;
        let expected = d * d.transpose();
        let got = u.covariance_at(&target);
        assert!(
            (got - expected).norm() < 1e-3 * expected.norm() + 1e-12,
            "at {target}: {got} vs {expected}"
        );
    }
    // The same motion seen as a motion of A (translation at A's origin).
    let c = u.covariance_in_a();
    let moved_origin = a_from_f * delta * (a_from_f.inverse() * Point3::origin());
    assert!((c[(0, 0)].sqrt() - moved_origin.x.abs()).abs() < 1e-3 * moved_origin.coords.norm());
}
