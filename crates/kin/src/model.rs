//! A six-axis KUKA robot with a spherical wrist, as data: the OPW parameters
//! (Brandstotter, Angerer, Hofbaur 2014), KUKA's joint sign and zero
//! conventions, joint limits, speeds and accelerations, link radii for
//! collision capsules, and the seventh axis (rail) it rides on.
//!
//! Another robot of this family is a new model file, not new code. This module
//! owns reading and checking the file; the kinematics are in [`crate::opw`].

use serde::{Deserialize, Serialize};

/// The `format` field of a model file.
pub const FORMAT: &str = "tandem-robot-model";
/// The model-file version this build reads.
pub const VERSION: u32 = 1;

/// The most bytes a robot model file may have (this one and the chain model
/// of [`crate::chain`] alike): a model is about 2 KiB of JSON, so 1 MiB
/// leaves room for any formatting. Readers refuse a larger file before
/// parsing it.
pub const MAX_FILE_BYTES: u64 = 1024 * 1024;

/// The KR 500 R2830 model shipped with Tandem.
pub const KR500_R2830_JSON: &str = include_str!("../models/kr500_r2830.json");

/// OPW geometry (mm): `a1` shoulder offset, `a2` elbow offset, `b` lateral
/// offset, `c1` base height, `c2` upper arm, `c3` forearm, `c4` wrist to flange.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Opw {
    /// Shoulder offset along X (mm).
    pub a1: f64,
    /// Elbow offset (mm).
    pub a2: f64,
    /// Lateral offset (mm).
    pub b: f64,
    /// Height of the shoulder (A2) axis above the base (mm).
    pub c1: f64,
    /// Upper arm length (mm).
    pub c2: f64,
    /// Forearm length (mm).
    pub c3: f64,
    /// Wrist centre to flange (mm).
    pub c4: f64,
}

/// The seventh axis: a linear rail the robot's base rides on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rail {
    /// Unit direction of travel, in the robot's base frame at `E1 = 0`.
    pub axis: [f64; 3],
    /// Lower travel limit (mm).
    pub min_mm: f64,
    /// Upper travel limit (mm).
    pub max_mm: f64,
    /// Speed limit (mm/s).
    pub speed_mm_s: f64,
    /// Acceleration limit (mm/s^2).
    pub accel_mm_s2: f64,
}

/// A robot model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotModel {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// The robot's name.
    pub name: String,
    /// Where the numbers come from.
    pub source: String,
    /// Geometry.
    pub opw_mm: Opw,
    /// Zero offsets: `internal = controller * sign - offset` (degrees).
    pub offsets_deg: [f64; 6],
    /// Direction of each controller axis against the OPW convention (+1 or -1).
    pub sign_corrections: [i8; 6],
    /// Software limits `[min, max]` per axis, as the controller shows them (degrees).
    pub limits_deg: [[f64; 2]; 6],
    /// Axis speed limits (deg/s).
    pub speed_deg_s: [f64; 6],
    /// Axis acceleration limits (deg/s^2).
    pub accel_deg_s2: [f64; 6],
    /// Capsule radii (mm): base column, upper arm, forearm, wrist, flange.
    pub link_radii_mm: [f64; 5],
    /// The rail, if the robot rides one.
    pub rail: Option<Rail>,
}

/// Why a model file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// Not JSON, or a field missing or of the wrong type.
    #[error("{file}: {message}")]
    Syntax {
        /// The file.
        file: String,
        /// serde's message, with line and column.
        message: String,
    },
    /// A value out of its range.
    #[error("{file}: {field}: {problem}")]
    Value {
        /// The file.
        file: String,
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

impl RobotModel {
    /// The shipped KR 500 R2830 model (checked like any other file; a test
    /// makes sure it parses).
    pub fn kr500_r2830() -> Result<Self, ModelError> {
        Self::parse("kr500_r2830.json", KR500_R2830_JSON)
    }

    /// Parses and checks a model file's text; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Self, ModelError> {
        let m: RobotModel = serde_json::from_str(text).map_err(|e| ModelError::Syntax {
            file: file.into(),
            message: e.to_string(),
        })?;
        m.check(file, "")?;
        Ok(m)
    }

    /// Checks every value of a model already in memory (what [`RobotModel::parse`]
    /// checks after reading); `file` names it in errors, `prefix` goes
    /// before each field's name (for a model inside another file).
    pub fn check(&self, file: &str, prefix: &str) -> Result<(), ModelError> {
        let m = self;
        let bad = |field: &str, problem: String| ModelError::Value {
            file: file.into(),
            field: format!("{prefix}{field}"),
            problem,
        };
        Self::check_fields(m, bad)
    }

    fn check_fields(
        m: &RobotModel,
        bad: impl Fn(&str, String) -> ModelError,
    ) -> Result<(), ModelError> {
        if m.format != FORMAT {
            return Err(bad(
                "format",
                format!("{:?}, expected {FORMAT:?}", m.format),
            ));
        }
        if m.version != VERSION {
            return Err(bad(
                "version",
                format!("{}; this build reads {VERSION}", m.version),
            ));
        }
        let o = m.opw_mm;
        for (name, v) in [
            ("a1", o.a1),
            ("a2", o.a2),
            ("b", o.b),
            ("c1", o.c1),
            ("c2", o.c2),
            ("c3", o.c3),
            ("c4", o.c4),
        ] {
            if !v.is_finite() {
                return Err(bad(&format!("opw_mm.{name}"), "not a finite number".into()));
            }
        }
        if o.c2 <= 0.0 || o.c3.hypot(o.a2) <= 0.0 {
            return Err(bad(
                "opw_mm",
                "upper arm c2 and forearm (c3, a2) must have length".into(),
            ));
        }
        for i in 0..6 {
            let axis = format!("A{}", i + 1);
            let [lo, hi] = m.limits_deg[i];
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(
                    &format!("limits_deg {axis}"),
                    format!("[{lo}, {hi}] is not an interval"),
                ));
            }
            if !(m.offsets_deg[i].is_finite() && m.offsets_deg[i].abs() <= 360.0) {
                return Err(bad(
                    &format!("offsets_deg {axis}"),
                    "must be within +/-360".into(),
                ));
            }
            if m.sign_corrections[i] != 1 && m.sign_corrections[i] != -1 {
                return Err(bad(
                    &format!("sign_corrections {axis}"),
                    "must be 1 or -1".into(),
                ));
            }
            if !(m.speed_deg_s[i].is_finite() && m.speed_deg_s[i] > 0.0) {
                return Err(bad(
                    &format!("speed_deg_s {axis}"),
                    "must be positive".into(),
                ));
            }
            if !(m.accel_deg_s2[i].is_finite() && m.accel_deg_s2[i] > 0.0) {
                return Err(bad(
                    &format!("accel_deg_s2 {axis}"),
                    "must be positive".into(),
                ));
            }
        }
        if m.link_radii_mm
            .iter()
            .any(|r| !(r.is_finite() && *r >= 0.0))
        {
            return Err(bad("link_radii_mm", "radii must be non-negative".into()));
        }
        if let Some(r) = &m.rail {
            let n = (r.axis[0].powi(2) + r.axis[1].powi(2) + r.axis[2].powi(2)).sqrt();
            if !n.is_finite() || (n - 1.0).abs() > 1e-6 {
                return Err(bad("rail.axis", format!("not a unit vector (length {n})")));
            }
            if !(r.min_mm.is_finite() && r.max_mm.is_finite() && r.min_mm <= r.max_mm) {
                return Err(bad("rail", "min_mm must be at most max_mm".into()));
            }
            if !(r.speed_mm_s > 0.0
                && r.accel_mm_s2 > 0.0
                && r.speed_mm_s.is_finite()
                && r.accel_mm_s2.is_finite())
            {
                return Err(bad(
                    "rail",
                    "speed and acceleration must be positive".into(),
                ));
            }
        }
        Ok(())
    }

    /// Whether controller joint values are within the software limits.
    pub fn within_limits(&self, joints_deg: &[f64; 6]) -> bool {
        joints_deg
            .iter()
            .zip(&self.limits_deg)
            .all(|(q, [lo, hi])| *q >= *lo - 1e-9 && *q <= *hi + 1e-9)
    }

    /// The smallest distance of any joint from its nearest limit (degrees; negative outside).
    pub fn limit_margin_deg(&self, joints_deg: &[f64; 6]) -> f64 {
        joints_deg
            .iter()
            .zip(&self.limits_deg)
            .map(|(q, [lo, hi])| (q - lo).min(hi - q))
            .fold(f64::INFINITY, f64::min)
    }
}
