//! The source paper's published numbers, checked against this crate.
//!
//! Read `shared/reference/paper-digest.md` ("Facts a careful reader finds"):
//! the printed BASE2 Y values have most likely lost their minus signs, and the
//! printed transform behaves as "BASE2 from BASE1" in frames mirrored in Y and Z.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use geom::{Point3, frame, register};
use nalgebra::{Rotation3, Vector3};

/// Table 1 as printed: (BASE1, BASE2).
const TABLE1: [([f64; 3], [f64; 3]); 3] = [
    ([1635.32, 5.08, 898.32], [2350.22, 4.05, 897.43]),
    ([1582.66, 140.63, 898.93], [2403.40, 139.40, 897.35]),
    ([2291.08, 323.59, 898.14], [1695.47, 325.12, 897.26]),
];

/// The transform as printed.
const PRINTED_T: [f64; 16] = [
    -1.0000, -0.0038, -0.0022, 3983.5904, //
    0.0039, -1.0000, -0.0043, -11.2395, //
    -0.0021, -0.0043, 1.0000, 4.2884, //
    0.0, 0.0, 0.0, 1.0,
];

/// Table 2, the rows the paper prints: (robot 1 in BASE1, robot 2 in BASE2).
const TABLE2: [([f64; 3], [f64; 3]); 4] = [
    ([1955.00, 349.71, 994.81], [2025.15, 357.60, 993.47]),
    ([1955.00, 349.71, 944.78], [2025.25, 357.39, 943.45]),
    ([1955.01, 349.72, 894.76], [2025.35, 357.18, 893.43]),
    ([1955.01, 249.75, 544.62], [2026.48, 255.71, 543.72]),
];

fn p(a: [f64; 3]) -> Point3 {
    Point3::new(a[0], a[1], a[2])
}

/// The printed matrix is rounded to 4 decimals, so it is only nearly orthonormal.
fn printed_t() -> (Rotation3<f64>, Vector3<f64>) {
    let m = nalgebra::Matrix4::from_row_slice(&PRINTED_T);
    let r: nalgebra::Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    (Rotation3::from_matrix(&r), t)
}

#[test]
fn table1_residuals_match_the_digest() {
    let base1: Vec<Point3> = TABLE1.iter().map(|(a, _)| p(*a)).collect();
    let base2: Vec<Point3> = TABLE1.iter().map(|(_, b)| p(*b)).collect();
    let base1_from_base2 = register::horn(&base2, &base1).unwrap();
    let res = register::residuals(&base1_from_base2, &base2, &base1);
    let expected = [0.070, 0.076, 0.146];
    for (r, e) in res.iter().zip(expected) {
        assert!((r - e).abs() < 0.0015, "residual {r:.4} vs {e}");
    }
    // The fit is a turn of about 180 degrees about Z, as the paper's T.
    assert!((frame::rotation_angle_deg(&base1_from_base2) - 180.0).abs() < 1.0);
}

#[test]
fn table1_reproduces_printed_t_with_signs_restored() {
    // Negate BASE2 Y (the lost minus signs), then mirror Y and Z in both frames.
    let mirror = |a: [f64; 3]| Point3::new(a[0], -a[1], -a[2]);
    let base1: Vec<Point3> = TABLE1.iter().map(|(a, _)| mirror(*a)).collect();
    let base2: Vec<Point3> = TABLE1
        .iter()
        .map(|(_, b)| mirror([b[0], -b[1], b[2]]))
        .collect();
    let base2_from_base1 = register::horn(&base1, &base2).unwrap();
    let (r, t) = printed_t();
    let fitted = base2_from_base1.rotation.to_rotation_matrix();
    let rot_err = (fitted.matrix() - r.matrix()).abs().max();
    let pos_err = (base2_from_base1.translation.vector - t).abs().max();
    assert!(rot_err < 1e-4, "rotation differs by {rot_err:.2e}");
    assert!(pos_err < 0.19, "translation differs by {pos_err:.3} mm");
}

#[test]
fn printed_t_maps_table2_robot1_onto_robot2_with_y_negated() {
    // Applied as printed (a 4-decimal matrix, not exactly orthonormal), as the paper did.
    let printed = nalgebra::Matrix4::from_row_slice(&PRINTED_T);
    let apply = |a: [f64; 3]| Point3::from_homogeneous(printed * p(a).to_homogeneous()).unwrap();
    for (a, b) in TABLE2 {
        let mapped = apply(a);
        let expected = Point3::new(b[0], -b[1], b[2]);
        let err = (mapped - expected).norm();
        assert!(err < 0.08, "row {a:?}: {err:.3} mm");
    }
    // And as printed (Y positive), it does not.
    let (a, b) = TABLE2[0];
    assert!((apply(a) - p(b)).norm() > 100.0);
}

#[test]
fn horn_and_svd_agree_on_the_paper_points() {
    let base1: Vec<Point3> = TABLE1.iter().map(|(a, _)| p(*a)).collect();
    let base2: Vec<Point3> = TABLE1.iter().map(|(_, b)| p(*b)).collect();
    let h = register::horn(&base2, &base1).unwrap();
    let s = register::svd(&base2, &base1).unwrap();
    assert!((h.to_homogeneous() - s.to_homogeneous()).abs().max() < 1e-9);
}
