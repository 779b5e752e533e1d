//! Frames and poses: KUKA `X Y Z A B C` both ways, and 4x4 row-major matrices.
//!
//! KUKA's convention: `A` about Z, `B` about Y, `C` about X, applied Z-Y-X, so
//! `R = Rz(A) * Ry(B) * Rx(C)`; lengths in mm, angles in degrees. This module
//! owns the conversions and their behaviour at the gimbal lock (`B = +/-90 deg`);
//! it does not know which frame a pose is expressed in (that is the caller's
//! name: `flange_in_base`, `base1_from_base2`).

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::GeomError;

/// A KUKA frame: position in mm, orientation `A B C` in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Kuka {
    /// X in mm.
    pub x: f64,
    /// Y in mm.
    pub y: f64,
    /// Z in mm.
    pub z: f64,
    /// Rotation about Z in degrees, applied first.
    pub a: f64,
    /// Rotation about the new Y in degrees, in `[-90, 90]`.
    pub b: f64,
    /// Rotation about the new X in degrees, applied last.
    pub c: f64,
}

impl Kuka {
    /// The frame as a rigid transform (`frame_from_child` in the caller's names).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let rotation = rotation_from_abc(self.a, self.b, self.c);
        Isometry3::from_parts(
            Translation3::new(self.x, self.y, self.z),
            UnitQuaternion::from_rotation_matrix(&rotation),
        )
    }

    /// The KUKA frame of a rigid transform.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let [a, b, c] = abc_from_rotation(&iso.rotation.to_rotation_matrix());
        let t = iso.translation.vector;
        Kuka {
            x: t.x,
            y: t.y,
            z: t.z,
            a,
            b,
            c,
        }
    }
}

/// `Rz(a) * Ry(b) * Rx(c)`, angles in degrees.
pub fn rotation_from_abc(a_deg: f64, b_deg: f64, c_deg: f64) -> Rotation3<f64> {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), a_deg.to_radians());
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), b_deg.to_radians());
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), c_deg.to_radians());
    rz * ry * rx
}

/// `[A, B, C]` in degrees of a rotation, with `A, C` in `(-180, 180]` and `B` in
/// `[-90, 90]`.
///
/// A is taken from the first column; C and B are then read from `Rz(-A) * R`,
/// which stays accurate as `B` approaches `+/-90 deg` (the first column then
/// shrinks, but whatever error A has is absorbed into C, so the matrix is still
/// reproduced to rounding). At exactly `B = +/-90 deg` A is undefined and comes
/// out as 0, with all of the rotation about the vertical in C.
pub fn abc_from_rotation(r: &Rotation3<f64>) -> [f64; 3] {
    let m = r.matrix();
    let a = if m[(0, 0)].hypot(m[(1, 0)]) < 1e-12 {
        0.0
    } else {
        m[(1, 0)].atan2(m[(0, 0)])
    };
    let rz_inv = Rotation3::from_axis_angle(&Vector3::z_axis(), -a);
    let n = rz_inv.matrix() * m;
    // n = Ry(B) * Rx(C) = [[cB, sB sC, sB cC], [0, cC, -sC], [-sB, cB sC, cB cC]]
    let c = (-n[(1, 2)]).atan2(n[(1, 1)]);
    let b = (-n[(2, 0)]).atan2(n[(0, 0)]);
    [
        wrap_deg(a.to_degrees()),
        b.to_degrees(),
        wrap_deg(c.to_degrees()),
    ]
}

/// Wraps an angle in degrees into `(-180, 180]`.
pub fn wrap_deg(angle: f64) -> f64 {
    let mut w = angle % 360.0;
    if w <= -180.0 {
        w += 360.0;
    } else if w > 180.0 {
        w -= 360.0;
    }
    w
}

/// The 16 elements of a transform's homogeneous matrix, row by row.
pub fn to_row_major(iso: &Isometry3<f64>) -> [f64; 16] {
    let m = iso.to_homogeneous();
    let mut out = [0.0; 16];
    for (i, v) in out.iter_mut().enumerate() {
        *v = m[(i / 4, i % 4)];
    }
    out
}

/// Reads a row-major homogeneous matrix back into a rigid transform.
///
/// The bottom row must be `0 0 0 1`, the rotation block orthonormal within
/// `tolerance` (max element of `R^T R - I`) and right-handed; the rotation is
/// then re-orthonormalised so that rounding in a stored file does not creep in.
pub fn from_row_major(m: &[f64; 16], tolerance: f64) -> Result<Isometry3<f64>, GeomError> {
    if let Some(i) = m.iter().position(|v| !v.is_finite()) {
        return Err(GeomError::NotRigid {
            reason: format!(
                "element {i} (row {}, column {}) is not finite",
                i / 4 + 1,
                i % 4 + 1
            ),
        });
    }
    let h = Matrix4::from_row_slice(m);
    let bottom = [h[(3, 0)], h[(3, 1)], h[(3, 2)], h[(3, 3)]];
    if bottom != [0.0, 0.0, 0.0, 1.0] {
        return Err(GeomError::NotRigid {
            reason: format!("bottom row is {bottom:?}, expected [0, 0, 0, 1]"),
        });
    }
    let r: Matrix3<f64> = h.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > tolerance {
        return Err(GeomError::NotRigid {
            reason: format!(
                "rotation block is not orthonormal (max |R^T R - I| = {err:.3e}, tolerance {tolerance:.1e})"
            ),
        });
    }
    if r.determinant() < 0.0 {
        return Err(GeomError::NotRigid {
            reason: "rotation block is a reflection (determinant -1)".into(),
        });
    }
    let rotation = UnitQuaternion::from_matrix(&r);
    Ok(Isometry3::from_parts(
        Translation3::new(h[(0, 3)], h[(1, 3)], h[(2, 3)]),
        rotation,
    ))
}

/// Rotation angle of a transform in degrees (`0..=180`).
pub fn rotation_angle_deg(iso: &Isometry3<f64>) -> f64 {
    iso.rotation.angle().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn abc_round_trip_at_gimbal_lock() {
        for b in [90.0, -90.0, 89.999_999, -89.999_999, 89.9] {
            let r = rotation_from_abc(30.0, b, -40.0);
            let [a2, b2, c2] = abc_from_rotation(&r);
            let r2 = rotation_from_abc(a2, b2, c2);
            assert!((r.matrix() - r2.matrix()).abs().max() < 1e-12, "b = {b}");
        }
    }

    #[test]
    fn matches_nalgebra_euler_angles() {
        let r = rotation_from_abc(120.0, 35.0, -170.0);
        let (roll, pitch, yaw) = r.euler_angles();
        let [a, b, c] = abc_from_rotation(&r);
        assert!((yaw.to_degrees() - a).abs() < 1e-9);
        assert!((pitch.to_degrees() - b).abs() < 1e-9);
        assert!((roll.to_degrees() - c).abs() < 1e-9);
    }

    #[test]
    fn paper_orientation() {
        // The paper's tool orientation (180, 0, 180) is a 180 deg turn about Y.
        let r = rotation_from_abc(180.0, 0.0, 180.0);
        let expected = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
        assert!((r.matrix() - expected.matrix()).abs().max() < 1e-12);
    }

    #[test]
    fn row_major_rejects_bad_matrices() {
        let mut m = to_row_major(&Isometry3::identity());
        m[15] = 2.0;
        assert!(matches!(
            from_row_major(&m, 1e-6),
            Err(GeomError::NotRigid { .. })
        ));
        let mut m = to_row_major(&Isometry3::identity());
        m[0] = -1.0; // reflection
        assert!(from_row_major(&m, 1e-6).is_err());
        let mut m = to_row_major(&Isometry3::identity());
        m[1] = 0.1;
        assert!(from_row_major(&m, 1e-6).is_err());
        let mut m = to_row_major(&Isometry3::identity());
        m[3] = f64::NAN;
        assert!(from_row_major(&m, 1e-6).is_err());
    }
}
