//! A general serial-chain model of a six-axis robot that can carry real
//! geometric errors: every joint axis placed and tilted on its own, a zero
//! offset per joint, a base correction and the flange. Made from a
//! [`RobotModel`] ([`ChainModel::from_nominal`]), whose OPW forward
//! kinematics it then reproduces exactly; identification
//! (`calib::robot`) moves its parameters.
//!
//! # The chain
//!
//! `flange_in_base = base_from_root * L1 * Rot(u1, t1) * ... * L6 * Rot(u6, t6) * F`,
//! where `base_from_root` is the base correction, `Li` is joint `i`'s frame in
//! the previous joint's moving frame (a translation `position_mm`, then
//! `Rx(a) Ry(b) Rz(c)` of `tilt_deg`), `ui` its axis (local X, Y or Z), `F`
//! the flange in joint 6's moving frame, and `ti = Ai * sign_i - zero_i` the
//! joint's angle from the controller's value `Ai` (degrees) with the nominal
//! model's sign correction and the chain's zero. Nominally the frames are
//! those of the OPW chain `Rz(t1) T(a1, b, c1) Ry(t2) T(0, 0, c2) Ry(t3)
//! T(a2, 0, c3) Rz(t4) Ry(t5) Rz(t6) T(0, 0, c4)` with every tilt zero, so a
//! tilt is an axis misalignment that OPW lengths cannot express.
//!
//! # Parameters
//!
//! [`ChainParam`] names each number of the chain (54 in all: base 6, per
//! joint position 3, tilt 3 and zero 1, flange 6); [`ChainModel::point_jacobian`]
//! gives the derivative of a point on the flange with respect to each, per
//! unit of the parameter (mm per mm, mm per degree). Which of them a set of
//! measurements can identify is for the identification to decide; this
//! module owns the model, its forward kinematics, its Jacobians and its
//! inverse kinematics (Newton iteration from the nominal OPW solution of the
//! requested arm configuration, so Status and Turn are kept).

use nalgebra::{
    Isometry3, Matrix3xX, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use serde::{Deserialize, Serialize};

use crate::config::ArmConfig;
use crate::model::{ModelError, RobotModel};

/// The `format` field of a chain model file.
pub const CHAIN_FORMAT: &str = "tandem-chain-model";
/// The chain-model file version this build reads.
pub const CHAIN_VERSION: u32 = 1;

/// Largest Newton iterations of [`ChainModel::refine`].
pub const IK_MAX_ITERATIONS: usize = 50;
/// Position tolerance of the inverse kinematics (mm).
pub const IK_TOLERANCE_MM: f64 = 1e-9;
/// Orientation tolerance of the inverse kinematics (rad).
pub const IK_TOLERANCE_RAD: f64 = 1e-12;

/// A joint's axis in its own frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// The frame's X axis.
    X,
    /// The frame's Y axis.
    Y,
    /// The frame's Z axis.
    Z,
}

impl Axis {
    /// The axis as a unit vector.
    pub fn unit(self) -> Vector3<f64> {
        match self {
            Axis::X => Vector3::x(),
            Axis::Y => Vector3::y(),
            Axis::Z => Vector3::z(),
        }
    }

    /// Its index (0 for X, 1 for Y, 2 for Z).
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// A fixed frame: a translation, then `Rx(a) Ry(b) Rz(c)` (mm, degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FixedFrame {
    /// Origin in the parent frame (mm).
    pub position_mm: [f64; 3],
    /// Rotations about the parent's X, then the new Y, then the new Z (degrees).
    pub rotation_deg: [f64; 3],
}

impl FixedFrame {
    /// The identity.
    pub const IDENTITY: FixedFrame = FixedFrame {
        position_mm: [0.0; 3],
        rotation_deg: [0.0; 3],
    };

    /// `parent_from_frame`.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.position_mm;
        Isometry3::from_parts(Translation3::new(x, y, z), euler(&self.rotation_deg))
    }
}

/// One joint of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChainJoint {
    /// The joint's frame in the previous joint's moving frame (in the root
    /// frame for A1); its rotation is the axis' tilt.
    pub frame: FixedFrame,
    /// The axis the joint turns about, in its frame.
    pub axis: Axis,
    /// `angle = controller * sign - zero` (degrees).
    pub zero_deg: f64,
}

/// A six-axis robot as a general serial chain (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainModel {
    /// Always [`CHAIN_FORMAT`].
    pub format: String,
    /// Always [`CHAIN_VERSION`].
    pub version: u32,
    /// The robot's name.
    pub name: String,
    /// Where the numbers come from (an identification, a data sheet).
    pub source: String,
    /// The chain's root in the robot's base frame (the base correction).
    pub base_from_root: FixedFrame,
    /// A1..A6.
    pub joints: [ChainJoint; 6],
    /// The flange (KUKA's flange frame) in A6's moving frame.
    pub flange: FixedFrame,
    /// The model the controller believes: sign corrections, limits, and the
    /// closed-form solutions that seed the inverse kinematics.
    pub nominal: RobotModel,
}

/// One number of a [`ChainModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ChainParam {
    /// Base correction translation along X, Y or Z (0..3; mm).
    BasePosition(usize),
    /// Base correction rotation, `Rx Ry Rz` component (0..3; degrees).
    BaseRotation(usize),
    /// Joint `j`'s (0-based) frame origin component (mm).
    JointPosition(usize, usize),
    /// Joint `j`'s frame rotation component (degrees).
    JointTilt(usize, usize),
    /// Joint `j`'s zero (degrees).
    JointZero(usize),
    /// The flange's origin component in A6's frame (mm).
    FlangePosition(usize),
    /// The flange's rotation component (degrees).
    FlangeRotation(usize),
}

const XYZ: [&str; 3] = ["x", "y", "z"];

impl ChainParam {
    /// Every parameter, in a fixed order.
    pub fn all() -> Vec<ChainParam> {
        let mut v = Vec::with_capacity(54);
        v.extend((0..3).map(ChainParam::BasePosition));
        v.extend((0..3).map(ChainParam::BaseRotation));
        for j in 0..6 {
            v.extend((0..3).map(|c| ChainParam::JointPosition(j, c)));
            v.extend((0..3).map(|c| ChainParam::JointTilt(j, c)));
            v.push(ChainParam::JointZero(j));
        }
        v.extend((0..3).map(ChainParam::FlangePosition));
        v.extend((0..3).map(ChainParam::FlangeRotation));
        v
    }

    /// Its name: `base x`, `base rx`, `A2 x`, `A2 tilt x`, `A2 zero`,
    /// `flange z`, `flange rx`.
    pub fn name(&self) -> String {
        match *self {
            ChainParam::BasePosition(c) => format!("base {}", XYZ[c]),
            ChainParam::BaseRotation(c) => format!("base r{}", XYZ[c]),
            ChainParam::JointPosition(j, c) => format!("A{} {}", j + 1, XYZ[c]),
            ChainParam::JointTilt(j, c) => format!("A{} tilt {}", j + 1, XYZ[c]),
            ChainParam::JointZero(j) => format!("A{} zero", j + 1),
            ChainParam::FlangePosition(c) => format!("flange {}", XYZ[c]),
            ChainParam::FlangeRotation(c) => format!("flange r{}", XYZ[c]),
        }
    }

    /// The parameter named `name` ([`ChainParam::name`]), if any.
    pub fn from_name(name: &str) -> Option<ChainParam> {
        ChainParam::all().into_iter().find(|p| p.name() == name)
    }

    /// Whether the parameter is an angle (degrees) rather than a length (mm).
    pub fn is_angle(&self) -> bool {
        matches!(
            self,
            ChainParam::BaseRotation(_)
                | ChainParam::JointTilt(..)
                | ChainParam::JointZero(_)
                | ChainParam::FlangeRotation(_)
        )
    }

    /// `mm` or `deg`.
    pub fn unit(&self) -> &'static str {
        if self.is_angle() { "deg" } else { "mm" }
    }
}

/// Why the chain's inverse kinematics found no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ChainIkError {
    /// The nominal model has no solution to start from (out of reach, or no
    /// solution in the configuration asked for within the limits).
    #[error("no nominal solution to start from{}", config_suffix(.config))]
    NoSeed {
        /// The configuration asked for, if one was.
        config: Option<ArmConfig>,
    },
    /// Newton's iteration did not reach the tolerance.
    #[error("the iteration stopped {position_mm:.3e} mm and {angle_rad:.3e} rad from the pose")]
    NotConverged {
        /// Position error left (mm).
        position_mm: f64,
        /// Orientation error left (rad).
        angle_rad: f64,
    },
    /// The solution leaves the joint limits or its arm configuration.
    #[error("the solution {joints_deg:?} {problem}")]
    Rejected {
        /// The joints found (degrees).
        joints_deg: [f64; 6],
        /// What is wrong with them.
        problem: String,
    },
}

fn config_suffix(c: &Option<ArmConfig>) -> String {
    c.map(|c| format!(" in configuration {c}"))
        .unwrap_or_default()
}

/// `Rx(a) Ry(b) Rz(c)`, degrees.
fn euler(deg: &[f64; 3]) -> UnitQuaternion<f64> {
    let [a, b, c] = deg.map(f64::to_radians);
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c)
}

/// The axes (world) of the three rotations of a fixed frame whose parent has
/// rotation `parent`: X of the parent, then Y and Z as turned so far.
fn euler_axes(parent: &UnitQuaternion<f64>, deg: &[f64; 3]) -> [Vector3<f64>; 3] {
    let [a, b, _] = deg.map(f64::to_radians);
    let ra = parent * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a);
    let rb = ra * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b);
    [parent * Vector3::x(), ra * Vector3::y(), rb * Vector3::z()]
}

/// Where each frame of the chain is for given joints (world = base frame).
struct Frames {
    /// Rotation of the base frame (identity) and of each joint's parent.
    parent: [UnitQuaternion<f64>; 8],
    /// Origin of the base correction, each joint frame and the flange.
    origin: [Vector3<f64>; 8],
    /// World axis of each joint.
    axis: [Vector3<f64>; 6],
    /// The flange.
    flange: Isometry3<f64>,
}

impl ChainModel {
    /// The chain of `nominal`'s OPW geometry: its forward kinematics equal
    /// [`RobotModel::forward`] to rounding.
    pub fn from_nominal(nominal: &RobotModel) -> ChainModel {
        let o = nominal.opw_mm;
        let joint = |position_mm: [f64; 3], axis: Axis, i: usize| ChainJoint {
            frame: FixedFrame {
                position_mm,
                rotation_deg: [0.0; 3],
            },
            axis,
            zero_deg: nominal.offsets_deg[i],
        };
        ChainModel {
            format: CHAIN_FORMAT.into(),
            version: CHAIN_VERSION,
            name: nominal.name.clone(),
            source: format!("the nominal model's OPW geometry ({})", nominal.name),
            base_from_root: FixedFrame::IDENTITY,
            joints: [
                joint([0.0, 0.0, 0.0], Axis::Z, 0),
                joint([o.a1, o.b, o.c1], Axis::Y, 1),
                joint([0.0, 0.0, o.c2], Axis::Y, 2),
                joint([o.a2, 0.0, o.c3], Axis::Z, 3),
                joint([0.0, 0.0, 0.0], Axis::Y, 4),
                joint([0.0, 0.0, 0.0], Axis::Z, 5),
            ],
            // KUKA's flange: the OPW tool0 frame at c4, turned -90 deg about Y.
            flange: FixedFrame {
                position_mm: [0.0, 0.0, o.c4],
                rotation_deg: [0.0, -90.0, 0.0],
            },
            nominal: nominal.clone(),
        }
    }

    /// Parses and checks a chain model file's text; `file` names it in errors,
    /// which name the field.
    pub fn parse(file: &str, text: &str) -> Result<ChainModel, ModelError> {
        let m: ChainModel = serde_json::from_str(text).map_err(|e| ModelError::Syntax {
            file: file.into(),
            message: e.to_string(),
        })?;
        m.check(file)?;
        Ok(m)
    }

    /// Checks a model in memory: format, version, finite numbers, the nominal model.
    pub fn check(&self, file: &str) -> Result<(), ModelError> {
        let bad = |field: String, problem: &str| ModelError::Value {
            file: file.into(),
            field,
            problem: problem.into(),
        };
        if self.format != CHAIN_FORMAT {
            return Err(bad(
                "format".into(),
                &format!("{:?}, expected {CHAIN_FORMAT:?}", self.format),
            ));
        }
        if self.version != CHAIN_VERSION {
            return Err(bad(
                "version".into(),
                &format!("{}; this build reads {CHAIN_VERSION}", self.version),
            ));
        }
        let finite = |f: &FixedFrame, field: &str| -> Result<(), ModelError> {
            for (k, v) in f.position_mm.iter().enumerate() {
                if !v.is_finite() {
                    return Err(bad(
                        format!("{field}.position_mm[{k}]"),
                        "not a finite number",
                    ));
                }
            }
            for (k, v) in f.rotation_deg.iter().enumerate() {
                if !(v.is_finite() && v.abs() <= 360.0) {
                    return Err(bad(
                        format!("{field}.rotation_deg[{k}]"),
                        "must be a finite angle within +/-360",
                    ));
                }
            }
            Ok(())
        };
        finite(&self.base_from_root, "base_from_root")?;
        finite(&self.flange, "flange")?;
        for (i, j) in self.joints.iter().enumerate() {
            finite(&j.frame, &format!("joints[{i}].frame"))?;
            if !(j.zero_deg.is_finite() && j.zero_deg.abs() <= 360.0) {
                return Err(bad(
                    format!("joints[{i}].zero_deg"),
                    "must be a finite angle within +/-360",
                ));
            }
        }
        self.nominal.check(file, "nominal.")
    }

    /// The model as pretty JSON text (what [`ChainModel::parse`] reads).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// Joint angles (radians) of the chain for controller joints (degrees).
    fn angles(&self, joints_deg: &[f64; 6]) -> [f64; 6] {
        let mut t = [0.0; 6];
        for i in 0..6 {
            t[i] = (joints_deg[i] * f64::from(self.nominal.sign_corrections[i])
                - self.joints[i].zero_deg)
                .to_radians();
        }
        t
    }

    fn frames(&self, joints_deg: &[f64; 6]) -> Frames {
        let t = self.angles(joints_deg);
        let mut parent = [UnitQuaternion::identity(); 8];
        let mut origin = [Vector3::zeros(); 8];
        let mut axis = [Vector3::zeros(); 6];
        let b = self.base_from_root.isometry();
        origin[0] = b.translation.vector;
        let mut pose = b;
        for (i, j) in self.joints.iter().enumerate() {
            parent[i + 1] = pose.rotation;
            pose *= j.frame.isometry();
            origin[i + 1] = pose.translation.vector;
            let u = j.axis.unit();
            axis[i] = pose.rotation * u;
            pose *= UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(u), t[i]);
        }
        parent[7] = pose.rotation;
        let flange = pose * self.flange.isometry();
        origin[7] = flange.translation.vector;
        Frames {
            parent,
            origin,
            axis,
            flange,
        }
    }

    /// `flange_in_base` for controller joints A1..A6 (degrees).
    pub fn forward(&self, joints_deg: &[f64; 6]) -> Isometry3<f64> {
        self.frames(joints_deg).flange
    }

    /// The value of a parameter (mm or degrees).
    pub fn get(&self, p: ChainParam) -> f64 {
        match p {
            ChainParam::BasePosition(c) => self.base_from_root.position_mm[c],
            ChainParam::BaseRotation(c) => self.base_from_root.rotation_deg[c],
            ChainParam::JointPosition(j, c) => self.joints[j].frame.position_mm[c],
            ChainParam::JointTilt(j, c) => self.joints[j].frame.rotation_deg[c],
            ChainParam::JointZero(j) => self.joints[j].zero_deg,
            ChainParam::FlangePosition(c) => self.flange.position_mm[c],
            ChainParam::FlangeRotation(c) => self.flange.rotation_deg[c],
        }
    }

    /// Sets a parameter (mm or degrees).
    pub fn set(&mut self, p: ChainParam, value: f64) {
        let slot = match p {
            ChainParam::BasePosition(c) => &mut self.base_from_root.position_mm[c],
            ChainParam::BaseRotation(c) => &mut self.base_from_root.rotation_deg[c],
            ChainParam::JointPosition(j, c) => &mut self.joints[j].frame.position_mm[c],
            ChainParam::JointTilt(j, c) => &mut self.joints[j].frame.rotation_deg[c],
            ChainParam::JointZero(j) => &mut self.joints[j].zero_deg,
            ChainParam::FlangePosition(c) => &mut self.flange.position_mm[c],
            ChainParam::FlangeRotation(c) => &mut self.flange.rotation_deg[c],
        };
        *slot = value;
    }

    /// A point fixed on the flange (`point_in_flange`, mm) in the base frame,
    /// and its derivative with respect to each of `params`: one column per
    /// parameter, mm per mm or mm per degree. Derivatives are exact (the
    /// rotations are the Euler components' own axes).
    pub fn point_jacobian(
        &self,
        joints_deg: &[f64; 6],
        point_in_flange: &Point3<f64>,
        params: &[ChainParam],
    ) -> (Point3<f64>, Matrix3xX<f64>) {
        let f = self.frames(joints_deg);
        let p = f.flange * point_in_flange;
        let deg = std::f64::consts::PI / 180.0;
        let turn = |axis: Vector3<f64>, at: Vector3<f64>| axis.cross(&(p.coords - at)) * deg;
        let mut jac = Matrix3xX::zeros(params.len());
        for (k, param) in params.iter().enumerate() {
            let col = match *param {
                ChainParam::BasePosition(c) => Vector3::ith(c, 1.0),
                ChainParam::BaseRotation(c) => turn(
                    euler_axes(&f.parent[0], &self.base_from_root.rotation_deg)[c],
                    f.origin[0],
                ),
                ChainParam::JointPosition(j, c) => f.parent[j + 1] * Vector3::ith(c, 1.0),
                ChainParam::JointTilt(j, c) => turn(
                    euler_axes(&f.parent[j + 1], &self.joints[j].frame.rotation_deg)[c],
                    f.origin[j + 1],
                ),
                ChainParam::JointZero(j) => -turn(f.axis[j], f.origin[j + 1]),
                ChainParam::FlangePosition(c) => f.parent[7] * Vector3::ith(c, 1.0),
                ChainParam::FlangeRotation(c) => turn(
                    euler_axes(&f.parent[7], &self.flange.rotation_deg)[c],
                    f.origin[7],
                ),
            };
            jac.set_column(k, &col);
        }
        (p, jac)
    }

    /// The flange's velocity per joint (6x6: rows linear mm, then angular,
    /// per radian of each controller axis).
    fn joint_jacobian(&self, joints_deg: &[f64; 6]) -> (Isometry3<f64>, Matrix6<f64>) {
        let f = self.frames(joints_deg);
        let p = f.flange.translation.vector;
        let mut jac = Matrix6::zeros();
        for i in 0..6 {
            let w = f.axis[i] * f64::from(self.nominal.sign_corrections[i]);
            let v = w.cross(&(p - f.origin[i + 1]));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
        }
        (f.flange, jac)
    }

    /// Newton's iteration from `seed_deg` (controller degrees) to the joints
    /// whose flange is `flange_in_base`; no limit or configuration check.
    ///
    /// # Errors
    /// [`ChainIkError::NotConverged`] when [`IK_MAX_ITERATIONS`] do not reach
    /// [`IK_TOLERANCE_MM`] and [`IK_TOLERANCE_RAD`].
    pub fn refine(
        &self,
        flange_in_base: &Isometry3<f64>,
        seed_deg: &[f64; 6],
    ) -> Result<[f64; 6], ChainIkError> {
        let mut q = *seed_deg;
        let mut last = (f64::INFINITY, f64::INFINITY);
        for _ in 0..IK_MAX_ITERATIONS {
            let (pose, jac) = self.joint_jacobian(&q);
            let dp = flange_in_base.translation.vector - pose.translation.vector;
            let dr = (flange_in_base.rotation * pose.rotation.inverse()).scaled_axis();
            last = (dp.norm(), dr.norm());
            if last.0 < IK_TOLERANCE_MM && last.1 < IK_TOLERANCE_RAD {
                return Ok(q);
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            // Damped least squares: exact Newton away from singularities,
            // bounded steps near them.
            let lambda = 1e-9;
            let a = jac.transpose() * jac + Matrix6::identity() * lambda;
            let Some(step) = a.cholesky().map(|c| c.solve(&(jac.transpose() * e))) else {
                break;
            };
            for i in 0..6 {
                q[i] += step[i].to_degrees();
            }
        }
        Err(ChainIkError::NotConverged {
            position_mm: last.0,
            angle_rad: last.1,
        })
    }

    /// The joints (controller degrees) that put this chain's flange at
    /// `flange_in_base` in arm configuration `config`: the nominal model's
    /// closed-form solution of that configuration (the one nearest
    /// `near_deg` at a singularity) refined by [`ChainModel::refine`].
    ///
    /// # Errors
    /// [`ChainIkError::NoSeed`] without a nominal solution;
    /// [`ChainIkError::NotConverged`]; [`ChainIkError::Rejected`] when the
    /// refined joints leave the limits or the configuration.
    pub fn inverse_in_config(
        &self,
        flange_in_base: &Isometry3<f64>,
        config: ArmConfig,
        near_deg: &[f64; 6],
    ) -> Result<[f64; 6], ChainIkError> {
        let seed = self
            .nominal
            .inverse_in_config(flange_in_base, config, near_deg)
            .ok_or(ChainIkError::NoSeed {
                config: Some(config),
            })?;
        let q = self.refine(flange_in_base, &seed.joints_deg)?;
        if !self.nominal.within_limits(&q) {
            return Err(ChainIkError::Rejected {
                joints_deg: q,
                problem: "is outside the joint limits".into(),
            });
        }
        if !self.nominal.matches_config(&q, config) {
            return Err(ChainIkError::Rejected {
                joints_deg: q,
                problem: format!(
                    "is in configuration {}, not {config}",
                    self.nominal.arm_config(&q)
                ),
            });
        }
        Ok(q)
    }

    /// Every within-limit solution for `flange_in_base`: each nominal
    /// closed-form solution refined, kept when it converges, stays within
    /// the limits and keeps its arm configuration.
    pub fn inverse(&self, flange_in_base: &Isometry3<f64>) -> Vec<[f64; 6]> {
        let mut out: Vec<[f64; 6]> = Vec::new();
        for s in self.nominal.inverse(flange_in_base) {
            let Ok(q) = self.refine(flange_in_base, &s.joints_deg) else {
                continue;
            };
            let config = self.nominal.arm_config(&s.joints_deg);
            if self.nominal.within_limits(&q)
                && self.nominal.matches_config(&q, config)
                && !out
                    .iter()
                    .any(|o| o.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-7))
            {
                out.push(q);
            }
        }
        out
    }
}
