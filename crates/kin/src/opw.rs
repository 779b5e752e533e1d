//! Forward and inverse kinematics of a [`RobotModel`] in KUKA's conventions.
//!
//! Joints are the controller's A1..A6 in degrees; the flange pose is in the
//! robot's base frame, mm, as a rigid transform (`flange_in_base`; convert with
//! [`geom::frame::Kuka`] for X Y Z A B C). KUKA's flange frame has X pointing
//! out of the flange; it is the OPW `tool0` frame turned -90 deg about its Y
//! axis. At KUKA's home position (0, -90, 90, 0, 0, 0) it is parallel to the
//! base frame.
//!
//! The solver is the closed-form OPW one (Brandstotter, Angerer, Hofbaur,
//! "An analytical solution of the inverse kinematics problem of industrial
//! serial manipulators with an ortho-parallel basis and a spherical wrist",
//! 2014): up to 8 solutions per pose; for axes whose range exceeds 360 deg (A4
//! and A6 on the KR 500) the turns that stay within limits are added. At the
//! wrist singularity (A5 = 0) only A4 + A6 is defined; the solver then keeps the
//! OPW theta4 at 0 and puts the rotation in A6. This module owns
//! the kinematics; rail placement is in [`crate::rail`].

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::model::RobotModel;

/// Below this |sin theta5| the wrist counts as singular (A4 and A6 aligned):
/// only then is theta4 fixed at 0. Above it the ZYZ angles are read directly,
/// which stays exact because sin theta5 is taken from the off-diagonal terms.
pub const WRIST_SINGULAR_RAD: f64 = 1e-12;

/// One inverse-kinematics solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Controller joint values A1..A6 (degrees).
    pub joints_deg: [f64; 6],
    /// Whether every joint is within its software limit.
    pub within_limits: bool,
}

/// `tool0_from_flange`: the OPW tool frame seen from KUKA's flange frame.
fn flange_to_tool0() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2)
}

impl RobotModel {
    fn internal(&self, joints_deg: &[f64; 6]) -> [f64; 6] {
        let mut q = [0.0; 6];
        for i in 0..6 {
            q[i] = (joints_deg[i] * f64::from(self.sign_corrections[i]) - self.offsets_deg[i])
                .to_radians();
        }
        q
    }

    fn external(&self, q: &[f64; 6]) -> [f64; 6] {
        let mut j = [0.0; 6];
        for i in 0..6 {
            j[i] = geom::frame::wrap_deg(
                (q[i].to_degrees() + self.offsets_deg[i]) * f64::from(self.sign_corrections[i]),
            );
        }
        j
    }

    /// The OPW `tool0` pose and the wrist centre for internal angles (radians).
    fn forward_internal(&self, q: &[f64; 6]) -> (Matrix3<f64>, Vector3<f64>, Vector3<f64>) {
        let p = self.opw_mm;
        let psi3 = p.a2.atan2(p.c3);
        let k = p.a2.hypot(p.c3);
        let cx1 = p.c2 * q[1].sin() + k * (q[1] + q[2] + psi3).sin() + p.a1;
        let cy1 = p.b;
        let cz1 = p.c2 * q[1].cos() + k * (q[1] + q[2] + psi3).cos();
        let (s1, c1) = q[0].sin_cos();
        let c0 = Vector3::new(cx1 * c1 - cy1 * s1, cx1 * s1 + cy1 * c1, cz1 + p.c1);
        let (s2, c2) = q[1].sin_cos();
        let (s3, c3) = q[2].sin_cos();
        let (s4, c4) = q[3].sin_cos();
        let (s5, c5) = q[4].sin_cos();
        let (s6, c6) = q[5].sin_cos();
        let r0c = Matrix3::new(
            c1 * c2 * c3 - c1 * s2 * s3,
            -s1,
            c1 * c2 * s3 + c1 * s2 * c3,
            s1 * c2 * c3 - s1 * s2 * s3,
            c1,
            s1 * c2 * s3 + s1 * s2 * c3,
            -s2 * c3 - c2 * s3,
            0.0,
            -s2 * s3 + c2 * c3,
        );
        let rce = Matrix3::new(
            c4 * c5 * c6 - s4 * s6,
            -c4 * c5 * s6 - s4 * c6,
            c4 * s5,
            s4 * c5 * c6 + c4 * s6,
            -s4 * c5 * s6 + c4 * c6,
            s4 * s5,
            -s5 * c6,
            s5 * s6,
            c5,
        );
        let r0e = r0c * rce;
        let tool0 = c0 + r0e * Vector3::z() * p.c4;
        (r0e, tool0, c0)
    }

    /// The OPW `tool0` pose for controller joints (for cross-checks with other OPW solvers).
    pub fn forward_tool0(&self, joints_deg: &[f64; 6]) -> Isometry3<f64> {
        let (r, t, _) = self.forward_internal(&self.internal(joints_deg));
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// `flange_in_base` for controller joints A1..A6 (degrees).
    pub fn forward(&self, joints_deg: &[f64; 6]) -> Isometry3<f64> {
        let tool0 = self.forward_tool0(joints_deg);
        tool0 * UnitQuaternion::from_rotation_matrix(&flange_to_tool0().inverse())
    }

    /// The wrist centre (intersection of A4, A5, A6) in the base frame (mm).
    pub fn wrist_centre(&self, joints_deg: &[f64; 6]) -> Vector3<f64> {
        self.forward_internal(&self.internal(joints_deg)).2
    }

    /// Points along the arm for collision capsules, base frame (mm): base, shoulder (A2),
    /// elbow (A3), forearm end (at the wrist offset), wrist centre, flange.
    pub fn arm_points(&self, joints_deg: &[f64; 6]) -> [Vector3<f64>; 6] {
        let q = self.internal(joints_deg);
        let p = self.opw_mm;
        let (s1, c1) = q[0].sin_cos();
        let rot = |x: f64, y: f64, z: f64| Vector3::new(x * c1 - y * s1, x * s1 + y * c1, z);
        let shoulder = rot(p.a1, p.b, p.c1);
        let elbow = rot(p.a1 + p.c2 * q[1].sin(), p.b, p.c1 + p.c2 * q[1].cos());
        // The forearm's offset a2 is perpendicular to it at the elbow.
        let phi = q[1] + q[2];
        let forearm_start = elbow + rot(p.a2 * phi.cos(), 0.0, -p.a2 * phi.sin());
        let (_, tool0, wrist) = self.forward_internal(&q);
        [
            Vector3::zeros(),
            shoulder,
            elbow,
            forearm_start,
            wrist,
            tool0,
        ]
    }

    /// All inverse-kinematics solutions for `flange_in_base`, each marked within
    /// limits or not, limit-respecting ones first. Empty when out of reach.
    pub fn inverse(&self, flange_in_base: &Isometry3<f64>) -> Vec<IkSolution> {
        let tool0 = flange_in_base * UnitQuaternion::from_rotation_matrix(&flange_to_tool0());
        let m = tool0.rotation.to_rotation_matrix().into_inner();
        let pos = tool0.translation.vector;
        if !(m.iter().all(|v| v.is_finite()) && pos.iter().all(|v| v.is_finite())) {
            return Vec::new();
        }
        let mut out: Vec<IkSolution> = Vec::new();
        for q in self.opw_solutions(&m, &pos) {
            let base = self.external(&q);
            // Check the solution really reaches the pose (drops numerical junk).
            let reached = self.forward(&base);
            let dp = (reached.translation.vector - flange_in_base.translation.vector).norm();
            let dr = reached.rotation.angle_to(&flange_in_base.rotation);
            if !(dp < 1e-6 && dr < 1e-9) {
                continue;
            }
            for joints in self.turn_variants(&base) {
                if out.iter().any(|s| same_joints(&s.joints_deg, &joints)) {
                    continue;
                }
                out.push(IkSolution {
                    joints_deg: joints,
                    within_limits: self.within_limits(&joints),
                });
            }
        }
        out.sort_by_key(|s| !s.within_limits);
        out
    }

    /// The 8 closed-form OPW solutions (internal radians); unreachable branches are skipped.
    fn opw_solutions(&self, m: &Matrix3<f64>, pos: &Vector3<f64>) -> Vec<[f64; 6]> {
        let p = self.opw_mm;
        let c = pos - m * Vector3::z() * p.c4;
        let (cx0, cy0, cz0) = (c.x, c.y, c.z);
        let nx1_sq = cx0 * cx0 + cy0 * cy0 - p.b * p.b;
        if nx1_sq < 0.0 {
            return Vec::new();
        }
        let nx1 = nx1_sq.sqrt() - p.a1;
        let tmp1 = cy0.atan2(cx0);
        let tmp2 = p.b.atan2(nx1 + p.a1);
        let theta1_i = tmp1 - tmp2;
        let theta1_ii = tmp1 + tmp2 - std::f64::consts::PI;
        let tmp3 = cz0 - p.c1;
        let s1_2 = nx1 * nx1 + tmp3 * tmp3;
        let tmp4 = nx1 + 2.0 * p.a1;
        let s2_2 = tmp4 * tmp4 + tmp3 * tmp3;
        let kappa_2 = p.a2 * p.a2 + p.c3 * p.c3;
        let c2_2 = p.c2 * p.c2;
        let s1 = s1_2.sqrt();
        let s2 = s2_2.sqrt();
        let psi3 = p.a2.atan2(p.c3);
        // Shoulder and elbow, front (i, ii) and back (iii, iv) branches.
        let mut arm: Vec<(f64, f64, f64)> = Vec::with_capacity(4);
        let front = (s1_2 + c2_2 - kappa_2) / (2.0 * s1 * p.c2);
        let back = (s2_2 + c2_2 - kappa_2) / (2.0 * s2 * p.c2);
        let elbow_front = (s1_2 - c2_2 - kappa_2) / (2.0 * p.c2 * kappa_2.sqrt());
        let elbow_back = (s2_2 - c2_2 - kappa_2) / (2.0 * p.c2 * kappa_2.sqrt());
        let tol = 1e-12;
        if front.abs() <= 1.0 + tol && elbow_front.abs() <= 1.0 + tol {
            let t13 = front.clamp(-1.0, 1.0).acos();
            let t14 = nx1.atan2(tmp3);
            let e = elbow_front.clamp(-1.0, 1.0).acos();
            arm.push((theta1_i, -t13 + t14, e - psi3));
            arm.push((theta1_i, t13 + t14, -e - psi3));
        }
        if back.abs() <= 1.0 + tol && elbow_back.abs() <= 1.0 + tol {
            let t15 = back.clamp(-1.0, 1.0).acos();
            let t16 = (nx1 + 2.0 * p.a1).atan2(tmp3);
            let e = elbow_back.clamp(-1.0, 1.0).acos();
            arm.push((theta1_ii, -t15 - t16, e - psi3));
            arm.push((theta1_ii, t15 - t16, -e - psi3));
        }
        let mut sols = Vec::with_capacity(8);
        for (t1, t2, t3) in arm {
            let (sin1, cos1) = t1.sin_cos();
            let (s23, c23) = (t2 + t3).sin_cos();
            // The wrist's rotation R_ce = R_0c^T R = Rz(theta4) Ry(theta5) Rz(theta6),
            // read as ZYZ angles. theta5 comes from atan2(sin, cos) with the sine
            // taken from the off-diagonal terms, which stays exact for small
            // angles (the cosine alone loses half the digits near the singularity).
            let r0c = Matrix3::new(
                cos1 * c23,
                -sin1,
                cos1 * s23, //
                sin1 * c23,
                cos1,
                sin1 * s23, //
                -s23,
                0.0,
                c23,
            );
            let rce = r0c.transpose() * m;
            let s5 = rce[(0, 2)].hypot(rce[(1, 2)]);
            let t5 = s5.atan2(rce[(2, 2)]);
            // theta4 from the third column (0 at the singularity, where only
            // theta4 + theta6 is defined); theta6 then from
            // Rz(theta6) = Ry(-theta5) Rz(-theta4) R_ce, which absorbs any error
            // in theta4, so the solution reproduces R_ce to rounding even
            // within a hair of the singularity.
            let t4 = if s5 < WRIST_SINGULAR_RAD {
                0.0
            } else {
                rce[(1, 2)].atan2(rce[(0, 2)])
            };
            let rz6 = Rotation3::from_axis_angle(&Vector3::y_axis(), -t5).matrix()
                * Rotation3::from_axis_angle(&Vector3::z_axis(), -t4).matrix()
                * rce;
            let t6 = rz6[(1, 0)].atan2(rz6[(0, 0)]);
            sols.push([t1, t2, t3, t4, t5, t6]);
            // The flipped wrist (the same rotation, theta5 mirrored).
            sols.push([
                t1,
                t2,
                t3,
                t4 + std::f64::consts::PI,
                -t5,
                t6 - std::f64::consts::PI,
            ]);
        }
        sols
    }

    /// The joint values equal to `joints` modulo 360 deg on each axis whose
    /// range allows, within limits; `joints` itself always included.
    fn turn_variants(&self, joints: &[f64; 6]) -> Vec<[f64; 6]> {
        let mut out = vec![*joints];
        for axis in 0..6 {
            let [lo, hi] = self.limits_deg[axis];
            let mut next = Vec::new();
            for j in &out {
                for turn in [-720.0, -360.0, 360.0, 720.0] {
                    let v = j[axis] + turn;
                    if v >= lo - 1e-9 && v <= hi + 1e-9 {
                        let mut k = *j;
                        k[axis] = v;
                        next.push(k);
                    }
                }
            }
            out.extend(next);
        }
        out
    }
}

fn same_joints(a: &[f64; 6], b: &[f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-7)
}
