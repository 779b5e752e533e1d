//! Frames and poses: KUKA `X Y Z A B C` both ways, KUKA's arm configuration
//! (Status and Turn), and 4x4 row-major matrices.
//!
//! KUKA's convention: `A` about Z, `B` about Y, `C` about X, applied Z-Y-X, so
//! `R = Rz(A) * Ry(B) * Rx(C)`; lengths in mm, angles in degrees. This module
//! owns the conversions and their behaviour at the gimbal lock (`B = +/-90 deg`);
//! it does not know which frame a pose is expressed in (that is the caller's
//! name: `flange_in_base`, `base1_from_base2`). [`ArmConfig`] is the `S` and
//! `T` of a KUKA `E6POS` as data; which joints have which configuration is
//! robot geometry, in `kin::config`.

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::GeomError;

/// A KUKA frame: position in mm, orientation `A B C` in degrees. The default
/// is the identity (all zero).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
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

    /// The six values `X Y Z A B C`.
    pub fn values(&self) -> [f64; 6] {
        [self.x, self.y, self.z, self.a, self.b, self.c]
    }

    /// The frame of six values `X Y Z A B C`.
    pub fn from_values(v: [f64; 6]) -> Self {
        let [x, y, z, a, b, c] = v;
        Kuka { x, y, z, a, b, c }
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

/// KUKA's arm configuration of a Cartesian target: Status and Turn, the `S`
/// and `T` of an `E6POS`, which pick one of the joint solutions that reach
/// the same flange pose.
///
/// From the KSS 8 system integrator manual's "Status" and "Turn" sections
/// (as SINUMERIK's and Beckhoff's KUKA-style transformations repeat them):
///
/// - Status bit 0: the wrist root point (where A4, A5 and A6 meet) in the
///   "A1 coordinate system" (the robot root frame turned with A1): 0 when its
///   X is positive (basic area), 1 when negative (overhead area);
/// - Status bit 1: the position of A3: 0 when A3 is below, 1 when at or above
///   the angle where the forearm is in line with the upper arm (0 deg for a
///   robot whose A3 and A4 intersect; shifted by the forearm offset otherwise);
/// - Status bit 2: A5: 0 when A5 >= 0 deg, 1 when A5 < 0 deg;
/// - Turn bit `i` (0..=5): 1 when axis `A(i+1)` < 0 deg, 0 when >= 0 deg.
///
/// Status bits 3 and 4 (unused; "taught with an absolutely accurate robot")
/// and Turn bits of external axes are not carried: a Status above 7 or a
/// Turn above 63 is refused. Computing the configuration of joint values
/// needs the robot's geometry (`kin::config`); this type is only the bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ArmConfig {
    status: u8,
    turn: u8,
}

impl ArmConfig {
    /// The Status bits carried (0..=2).
    pub const STATUS_MASK: u8 = 0b111;
    /// The Turn bits carried (A1..A6).
    pub const TURN_MASK: u8 = 0b11_1111;

    /// A configuration from KUKA's Status and Turn values.
    ///
    /// # Errors
    /// [`GeomError::BadArmConfig`] when `status` has a bit above bit 2 or
    /// `turn` a bit above bit 5.
    pub fn new(status: u8, turn: u8) -> Result<ArmConfig, GeomError> {
        if status & !Self::STATUS_MASK != 0 || turn & !Self::TURN_MASK != 0 {
            return Err(GeomError::BadArmConfig { status, turn });
        }
        Ok(ArmConfig { status, turn })
    }

    /// A configuration from its bits: `overhead` (Status bit 0), `a3_bit`
    /// (Status bit 1), and the axes A1..A6 that are negative (Turn; A5's entry
    /// is also Status bit 2).
    pub fn from_bits(overhead: bool, a3_bit: bool, negative: [bool; 6]) -> ArmConfig {
        let mut turn = 0u8;
        for (i, n) in negative.iter().enumerate() {
            if *n {
                turn |= 1 << i;
            }
        }
        let status = u8::from(overhead) | u8::from(a3_bit) << 1 | u8::from(negative[4]) << 2;
        ArmConfig { status, turn }
    }

    /// KUKA's Status (`S`), 0..=7.
    pub fn status(&self) -> u8 {
        self.status
    }

    /// KUKA's Turn (`T`), 0..=63.
    pub fn turn(&self) -> u8 {
        self.turn
    }

    /// Status bit 0: the wrist root point is in the overhead area.
    pub fn overhead(&self) -> bool {
        self.status & 1 != 0
    }

    /// Status bit 1: A3 at or above the angle of the stretched forearm.
    pub fn a3_bit(&self) -> bool {
        self.status & 2 != 0
    }

    /// Status bit 2: A5 < 0 deg.
    pub fn a5_negative(&self) -> bool {
        self.status & 4 != 0
    }

    /// Turn bit `axis` (0 = A1 .. 5 = A6): that axis is < 0 deg. False for an
    /// `axis` above 5.
    pub fn negative(&self, axis: usize) -> bool {
        axis < 6 && self.turn & (1 << axis) != 0
    }
}

impl std::fmt::Display for ArmConfig {
    /// `S 2 T 10`, with the bits as KRL writes them: `S 'B010' T 'B001010'`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "S {} T {} (S 'B{:03b}' T 'B{:06b}')",
            self.status, self.turn, self.status, self.turn
        )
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
    fn arm_config_bits() {
        let home = ArmConfig::from_bits(false, true, [false, true, false, false, false, false]);
        assert_eq!((home.status(), home.turn()), (2, 2));
        assert_eq!(home.to_string(), "S 2 T 2 (S 'B010' T 'B000010')");
        let c = ArmConfig::from_bits(true, false, [true, true, false, false, true, true]);
        assert_eq!((c.status(), c.turn()), (0b101, 0b110011));
        assert!(c.overhead() && !c.a3_bit() && c.a5_negative());
        assert!(c.negative(0) && !c.negative(2) && c.negative(5) && !c.negative(6));
        assert_eq!(ArmConfig::new(5, 51), Ok(c));
        assert_eq!(
            ArmConfig::new(8, 0),
            Err(GeomError::BadArmConfig { status: 8, turn: 0 })
        );
        assert!(ArmConfig::new(7, 64).is_err());
        assert!(ArmConfig::new(7, 63).is_ok());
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
