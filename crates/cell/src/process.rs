//! The process geometry of one hole, as pure functions: referencing the panel
//! from measured datum holes, correcting the tool orientation to the measured
//! surface normal, and placing the slave from the master through the base
//! calibration.
//!
//! Frames: `world` is the master robot's rail frame; poses are flange poses
//! with KUKA's flange X axis pointing into the skin; the tool point (TCP) sits
//! `tool_length_mm` along flange X. This module owns the math; commanding the
//! robots and devices is the workflow's.

use geom::register;
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};

/// Why a referencing or correction step refused to proceed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProcessError {
    /// Too few datum holes were measured.
    #[error("referencing needs at least 3 measured datum holes, got {got}")]
    TooFewReferences {
        /// How many were measured.
        got: usize,
    },
    /// Datum holes disagree with the rigid best fit by more than
    /// [`ReferencingLimits::rigid_max_mm`], and leaving out more of them is
    /// not allowed (at most [`ReferencingLimits::max_excluded`], and never
    /// below [`MIN_KEPT`] left in the fit).
    #[error("{}", rigid_refusal(.over, .excluded, .limit_mm, .max_excluded))]
    ReferenceResidual {
        /// The datum holes over the limit against the last fit, worst
        /// first: id and residual (mm).
        over: Vec<(String, f64)>,
        /// The datum holes already left out, in the order they were left
        /// out: id and residual against the last fit (mm).
        excluded: Vec<(String, f64)>,
        /// The limit (mm).
        limit_mm: f64,
        /// The most that may be left out.
        max_excluded: usize,
    },
    /// A datum hole is off by more than
    /// [`ReferencingLimits::after_model_max_mm`] after the rigid fit and the
    /// residual model: the correction does not explain it.
    #[error(
        "referencing refused: datum hole {worst} is {max_mm:.3} mm off after the residual model, above the limit of {limit_mm} mm (RMS {rms_mm:.3} mm)"
    )]
    AfterModelResidual {
        /// The worst datum hole.
        worst: String,
        /// Its residual after the model (mm).
        max_mm: f64,
        /// RMS of the residuals after the model (mm).
        rms_mm: f64,
        /// The limit (mm).
        limit_mm: f64,
    },
    /// A limit is not a positive finite number.
    #[error("referencing limit {name} is {value}: must be a positive finite number")]
    BadLimit {
        /// Which limit.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The geometry of the datum holes is degenerate.
    #[error("referencing: {0}")]
    Geometry(String),
    /// The normal is still off after correction.
    #[error("normal deviation {deviation_deg:.3} deg exceeds the limit of {limit_deg} deg")]
    NormalDeviation {
        /// Remaining deviation.
        deviation_deg: f64,
        /// The limit.
        limit_deg: f64,
    },
}

/// A linear model of what the rigid fit leaves over the panel's surface:
/// `residual(p) = b + du * bu + dv * bv`, with `du, dv` the nominal point's
/// coordinates along the datum holes' two main in-plane directions. It takes
/// out what a rigid fit cannot: a robot whose Cartesian space is slightly
/// stretched or sheared over the pattern (its absolute accuracy varies
/// smoothly), and a panel that is not quite the nominal size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualModel {
    /// Centroid of the nominal datum holes.
    pub centre: Point3,
    /// First in-plane direction.
    pub u: Vector3,
    /// Second in-plane direction.
    pub v: Vector3,
    /// Residual at the centre (mm).
    pub b: Vector3,
    /// Change of the residual per mm along `u`.
    pub bu: Vector3,
    /// Change of the residual per mm along `v`.
    pub bv: Vector3,
}

/// Fewest datum holes a fit is made from after leaving out disagreeing
/// ones: a rigid fit needs 3, and with 3 a wrong hole bends the fit instead
/// of standing out, so a hole is only left out when 4 remain.
pub const MIN_KEPT: usize = 4;

/// How the slave's tool is placed at a hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SlavePlacement {
    /// From the master's corrected clamp pose through the calibrated relation
    /// of the two base frames (`base1_from_base2`): the source paper's
    /// method. The slave's error is the calibration's, both robots' absolute
    /// error and the rail's, added.
    Calibration,
    /// From the slave's own referencing: it measures the datum holes from its
    /// side with its own line scanner (as the master does from its side),
    /// corrects the hole's far-side position locally with that fit, and
    /// aligns its tool to the skin with its own laser sensors before it
    /// clamps. The base calibration is then only the starting point.
    #[default]
    Referenced,
}

impl SlavePlacement {
    /// The name in a cell config (`calibration`, `referenced`).
    pub fn as_str(self) -> &'static str {
        match self {
            SlavePlacement::Calibration => "calibration",
            SlavePlacement::Referenced => "referenced",
        }
    }

    /// The placement named `name` (`calibration` or `referenced`).
    pub fn from_name(name: &str) -> Option<SlavePlacement> {
        [SlavePlacement::Calibration, SlavePlacement::Referenced]
            .into_iter()
            .find(|p| p.as_str() == name)
    }
}

/// What [`reference()`] accepts.
///
/// A datum hole whose residual against the rigid best fit is above
/// [`rigid_max_mm`](Self::rigid_max_mm) disagrees with the others (a burr
/// the scanner took for the edge, a damaged or wrong datum hole, a
/// measurement from the wrong place): it is left out, the worst first, one
/// at a time, and the fit made again without it, at most
/// [`max_excluded`](Self::max_excluded) times and never below [`MIN_KEPT`]
/// holes. Every hole left out is named in [`Referencing::excluded`]. What the
/// rigid fit leaves is then modelled (see [`ResidualModel`]), and every datum
/// hole must be within [`after_model_max_mm`](Self::after_model_max_mm) of
/// the corrected position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferencingLimits {
    /// Largest residual of a datum hole against the rigid best fit (mm).
    /// Default 0.3 mm. A rigid fit also leaves the smooth error the residual
    /// model takes out (the robot's absolute error varying over the pattern,
    /// a panel slightly off its nominal size): on the twin that is 0.11 to
    /// 0.29 mm at the worst hole (40 seeds, both masters), so the limit sits
    /// just above it, and a datum hole off by more than about half a
    /// millimetre stands out. On a cell whose smooth error comes near the
    /// limit, good datum holes at the pattern's ends are the first left out:
    /// raise it there rather than let the fit lose its corners.
    pub rigid_max_mm: f64,
    /// Largest residual of a datum hole after the residual model (mm): how
    /// far the corrected position misses a datum hole. Default 0.15 mm. What
    /// is left there is the measurement's noise (line scanner about 0.02 mm
    /// per axis, robot repeatability about 0.03 mm per axis) and the part of
    /// the robot's absolute error a linear model cannot take out. On the twin
    /// (kinematic errors only) that is 0.05 to 0.08 mm RMS, at most 0.11 mm
    /// at one hole over 40 seeds and both masters, so 0.1 mm would refuse
    /// sound panels about one referencing in ten; 0.15 mm is some 2 RMS of
    /// the worst seen, and leaves 0.1 mm of the 0.25 mm hole position budget
    /// for the rest. A real cell does worse than the twin: set it from the
    /// cell's own referencings. Without a residual model (fewer than 5
    /// datum holes in the fit, or all in a line) the rigid residuals are
    /// what is left, and they are held to this limit too.
    pub after_model_max_mm: f64,
    /// The most datum holes left out as disagreeing. Default 2: of the
    /// usual 8, two wrong holes are plausible (a pair damaged together);
    /// more means the pattern or the panel's placement is wrong, which a
    /// person must look at.
    pub max_excluded: usize,
}

impl Default for ReferencingLimits {
    fn default() -> Self {
        ReferencingLimits {
            rigid_max_mm: 0.3,
            after_model_max_mm: 0.15,
            max_excluded: 2,
        }
    }
}

impl ReferencingLimits {
    fn check(&self) -> Result<(), ProcessError> {
        for (name, value) in [
            ("rigid_max_mm", self.rigid_max_mm),
            ("after_model_max_mm", self.after_model_max_mm),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ProcessError::BadLimit { name, value });
            }
        }
        Ok(())
    }
}

/// The message of [`ProcessError::ReferenceResidual`].
fn rigid_refusal(
    over: &[(String, f64)],
    excluded: &[(String, f64)],
    limit_mm: &f64,
    max_excluded: &usize,
) -> String {
    let list = |holes: &[(String, f64)]| {
        holes
            .iter()
            .map(|(id, r)| format!("{id} {r:.3} mm"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut text = format!(
        "referencing refused: datum hole{} {} off the rigid best fit by more than {limit_mm} mm",
        if over.len() == 1 { "" } else { "s" },
        list(over)
    );
    if excluded.is_empty() {
        text.push_str("; none left out");
    } else {
        text.push_str(&format!("; left out already: {}", list(excluded)));
    }
    if excluded.len() >= *max_excluded {
        text.push_str(&format!(" (at most {max_excluded} may be left out)"));
    } else {
        text.push_str(&format!(
            " (leaving out another would leave fewer than {MIN_KEPT} in the fit)"
        ));
    }
    text
}

/// The result of referencing.
#[derive(Debug, Clone, PartialEq)]
pub struct Referencing {
    /// The rigid part of the correction: `measured ~ correction * nominal`.
    pub measured_from_nominal: Isometry3<f64>,
    /// The in-plane linear model of the rigid fit's residuals (5 or more
    /// datum holes in the fit).
    pub residual_model: Option<ResidualModel>,
    /// RMS of what is left after the residual model (mm); the rigid RMS without one.
    pub rms_after_model_mm: f64,
    /// Largest residual after the residual model (mm); the rigid largest without one.
    pub max_after_model_mm: f64,
    /// Per datum hole in the fit: id and residual against the rigid fit (mm).
    pub residuals: Vec<(String, f64)>,
    /// Per datum hole in the fit: id and residual after the residual model (mm).
    pub residuals_after_model: Vec<(String, f64)>,
    /// The datum holes left out as disagreeing, in the order they were left
    /// out: id and residual against the final rigid fit (mm). Empty when
    /// every hole agreed.
    pub excluded: Vec<(String, f64)>,
    /// RMS residual of the rigid fit (mm).
    pub rms_mm: f64,
    /// Largest residual of the rigid fit (mm).
    pub max_mm: f64,
}

/// Best-fits the nominal datum holes to the measured ones (both in the world
/// frame, matched by id), by the geometry crate's rigid registration, leaving
/// out disagreeing datum holes and refusing as [`ReferencingLimits`] says.
///
/// # Errors
/// [`ProcessError::TooFewReferences`] below 3 matched datum holes;
/// [`ProcessError::ReferenceResidual`] when holes stay over the rigid limit
/// (naming them, and those left out); [`ProcessError::AfterModelResidual`]
/// when a hole is over the limit after the residual model;
/// [`ProcessError::BadLimit`]; [`ProcessError::Geometry`] for a degenerate
/// pattern.
pub fn reference(
    nominal: &[(String, Point3)],
    measured: &[(String, Point3)],
    limits: &ReferencingLimits,
) -> Result<Referencing, ProcessError> {
    limits.check()?;
    let mut from = Vec::new();
    let mut to = Vec::new();
    let mut ids = Vec::new();
    for (id, m) in measured {
        if let Some((_, n)) = nominal.iter().find(|(i, _)| i == id) {
            from.push(*n);
            to.push(*m);
            ids.push(id.clone());
        }
    }
    if from.len() < 3 {
        return Err(ProcessError::TooFewReferences { got: from.len() });
    }
    let fit = |kept: &[usize]| -> Result<(Isometry3<f64>, Vec<f64>), ProcessError> {
        let f: Vec<Point3> = kept.iter().map(|&i| from[i]).collect();
        let m: Vec<Point3> = kept.iter().map(|&i| to[i]).collect();
        let t = register::horn(&f, &m).map_err(|e| ProcessError::Geometry(e.to_string()))?;
        let res = register::residuals(&t, &f, &m);
        Ok((t, res))
    };
    let off = |t: &Isometry3<f64>, i: usize| (to[i] - t * from[i]).norm();
    let mut kept: Vec<usize> = (0..from.len()).collect();
    let mut left_out: Vec<usize> = Vec::new();
    let (t, res) = loop {
        let (t, res) = fit(&kept)?;
        let (worst, max) =
            res.iter().enumerate().fold(
                (0, 0.0f64),
                |(w, m), (k, r)| if *r > m { (k, *r) } else { (w, m) },
            );
        if max <= limits.rigid_max_mm {
            break (t, res);
        }
        if left_out.len() < limits.max_excluded && kept.len() > MIN_KEPT {
            left_out.push(kept.remove(worst));
            continue;
        }
        let mut over: Vec<(String, f64)> = kept
            .iter()
            .zip(&res)
            .filter(|(_, r)| **r > limits.rigid_max_mm)
            .map(|(&i, r)| (ids[i].clone(), *r))
            .collect();
        over.sort_by(|a, b| b.1.total_cmp(&a.1));
        return Err(ProcessError::ReferenceResidual {
            over,
            excluded: left_out
                .iter()
                .map(|&i| (ids[i].clone(), off(&t, i)))
                .collect(),
            limit_mm: limits.rigid_max_mm,
            max_excluded: limits.max_excluded,
        });
    };
    let kept_from: Vec<Point3> = kept.iter().map(|&i| from[i]).collect();
    let kept_to: Vec<Point3> = kept.iter().map(|&i| to[i]).collect();
    let residuals: Vec<(String, f64)> = kept
        .iter()
        .zip(&res)
        .map(|(&i, r)| (ids[i].clone(), *r))
        .collect();
    let rms_mm = geom::fit::rms(&res);
    let max_mm = res.iter().copied().fold(0.0, f64::max);
    let residual_model = residual_model(&t, &kept_from, &kept_to);
    let left: Vec<f64> = match &residual_model {
        Some(model) => kept_from
            .iter()
            .zip(&kept_to)
            .map(|(f, m)| (m - (t * f + model.at(f))).norm())
            .collect(),
        None => res.clone(),
    };
    let residuals_after_model: Vec<(String, f64)> = kept
        .iter()
        .zip(&left)
        .map(|(&i, r)| (ids[i].clone(), *r))
        .collect();
    let rms_after_model_mm = geom::fit::rms(&left);
    let (worst, max_after_model_mm) =
        residuals_after_model
            .iter()
            .fold((String::new(), 0.0f64), |(w, m), (id, r)| {
                if *r > m { (id.clone(), *r) } else { (w, m) }
            });
    if max_after_model_mm > limits.after_model_max_mm {
        return Err(ProcessError::AfterModelResidual {
            worst,
            max_mm: max_after_model_mm,
            rms_mm: rms_after_model_mm,
            limit_mm: limits.after_model_max_mm,
        });
    }
    Ok(Referencing {
        measured_from_nominal: t,
        residual_model,
        rms_after_model_mm,
        max_after_model_mm,
        residuals,
        residuals_after_model,
        excluded: left_out
            .iter()
            .map(|&i| (ids[i].clone(), off(&t, i)))
            .collect(),
        rms_mm,
        max_mm,
    })
}

impl ResidualModel {
    /// The modelled residual at a nominal point.
    pub fn at(&self, nominal: &Point3) -> Vector3 {
        let d = nominal - self.centre;
        self.b + self.bu * d.dot(&self.u) + self.bv * d.dot(&self.v)
    }
}

impl Referencing {
    /// A nominal point (world) corrected: the rigid fit plus the residual model.
    pub fn correct(&self, nominal: &Point3) -> Point3 {
        let p = self.measured_from_nominal * nominal;
        match &self.residual_model {
            Some(m) => p + m.at(nominal),
            None => p,
        }
    }
}

/// Least squares of the rigid fit's residuals against the in-plane
/// coordinates; needs 5 or more well-spread datum holes.
fn residual_model(t: &Isometry3<f64>, from: &[Point3], to: &[Point3]) -> Option<ResidualModel> {
    if from.len() < 5 {
        return None;
    }
    let axes = geom::fit::principal_axes(from).ok()?;
    if axes.spread_mm[1] < 1.0 {
        return None;
    }
    let (u, v) = (axes.axes[0].into_inner(), axes.axes[1].into_inner());
    let mut ata = nalgebra::Matrix3::zeros();
    let mut atb = nalgebra::Matrix3::zeros();
    for (f, m) in from.iter().zip(to) {
        let d = f - axes.centroid;
        let row = Vector3::new(1.0, d.dot(&u), d.dot(&v));
        let r = m - t * f;
        ata += row * row.transpose();
        atb += row * r.transpose();
    }
    let coeffs = ata.cholesky()?.solve(&atb);
    Some(ResidualModel {
        centre: axes.centroid,
        u,
        v,
        b: coeffs.row(0).transpose(),
        bu: coeffs.row(1).transpose(),
        bv: coeffs.row(2).transpose(),
    })
}

/// Turns the flange about the tool point so that the tool axis (flange X)
/// points along `-measured_normal_in_tool` (the normal expressed in the
/// current tool frame, pointing back at the tool). Returns the corrected pose
/// and the angle corrected (degrees).
pub fn correct_normal(
    flange_in_world: &Isometry3<f64>,
    measured_normal_in_tool: &Unit<Vector3>,
    tool_length_mm: f64,
) -> (Isometry3<f64>, f64) {
    let want_x_in_tool = -measured_normal_in_tool.into_inner();
    let turn = UnitQuaternion::rotation_between(&Vector3::x(), &want_x_in_tool)
        .unwrap_or_else(UnitQuaternion::identity);
    let tcp_in_flange = Translation3::new(tool_length_mm, 0.0, 0.0);
    // Rotate about the TCP: flange' = flange * tcp * turn * tcp^-1.
    let corrected = flange_in_world * tcp_in_flange * turn * tcp_in_flange.inverse();
    (corrected, turn.angle().to_degrees())
}

/// The slave's flange pose in its own base (BASE2) for a master tool pose in
/// BASE1: on the same tool axis, on the other side of the skin stack, facing
/// the master. `base2_from_base1` comes from the calibration file.
pub fn slave_pose(
    master_flange_in_base1: &Isometry3<f64>,
    base2_from_base1: &Isometry3<f64>,
    tool_length_mm: f64,
    stack_mm: f64,
) -> Isometry3<f64> {
    // The master's TCP and tool axis in BASE1.
    let axis = master_flange_in_base1.rotation * Vector3::x();
    let tcp = master_flange_in_base1 * Point3::new(tool_length_mm, 0.0, 0.0);
    // The slave's TCP is on the far face of the stack; its X points back along -axis.
    let slave_tcp = tcp + axis * stack_mm;
    let flip = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
    let slave_rot = master_flange_in_base1.rotation * flip;
    let slave_flange = slave_tcp + axis * tool_length_mm;
    base2_from_base1 * Isometry3::from_parts(Translation3::from(slave_flange.coords), slave_rot)
}

/// The surface normal in the tool frame from the pressure foot's laser
/// displacement sensors: each sensor sits at `offsets[i]` (tool frame) and
/// measures `distances[i]` along the tool's +X axis to the surface; the
/// least-squares plane through the four surface points gives the normal,
/// pointing back at the tool (negative X component).
pub fn normal_from_distances(
    offsets: &[Point3],
    distances: &[f64],
) -> Result<Unit<Vector3>, ProcessError> {
    if offsets.len() != distances.len() || offsets.len() < 3 {
        return Err(ProcessError::Geometry(format!(
            "{} sensor offsets and {} distances: need at least 3 of each, as many of one as of the other",
            offsets.len(),
            distances.len()
        )));
    }
    if let Some(d) = distances.iter().find(|d| !d.is_finite()) {
        return Err(ProcessError::Geometry(format!(
            "sensor distance {d} is not a number"
        )));
    }
    let points: Vec<Point3> = offsets
        .iter()
        .zip(distances)
        .map(|(o, d)| o + Vector3::x() * *d)
        .collect();
    let fit = geom::fit::fit_plane(&points).map_err(|e| ProcessError::Geometry(e.to_string()))?;
    let mut n = fit.plane.normal;
    if n.x > 0.0 {
        n = -n;
    }
    Ok(n)
}

/// The point of the surface the laser sensors see (see
/// [`normal_from_distances`]) on the line along the tool axis (tool X)
/// through `across_axis` (its X is ignored): where a line scanner's in-plane
/// reading lies on the skin, in the tool frame.
///
/// # Errors
/// As [`normal_from_distances`]; [`ProcessError::Geometry`] when the
/// surface is parallel to the tool axis.
pub fn surface_point(
    offsets: &[Point3],
    distances: &[f64],
    across_axis: &Point3,
) -> Result<Point3, ProcessError> {
    let n = normal_from_distances(offsets, distances)?;
    let feet: Vec<Point3> = offsets
        .iter()
        .zip(distances)
        .map(|(o, d)| o + Vector3::x() * *d)
        .collect();
    let centre = feet.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / feet.len() as f64;
    let start = Point3::new(0.0, across_axis.y, across_axis.z);
    let along = n.x;
    if along.abs() < 1e-6 {
        return Err(ProcessError::Geometry(
            "the surface the lasers see is parallel to the tool axis".into(),
        ));
    }
    let t = n.dot(&(centre - start.coords)) / along;
    Ok(start + Vector3::x() * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_from_four_sensors() {
        let offsets: Vec<Point3> = [
            (0.0, 40.0, 0.0),
            (0.0, -40.0, 0.0),
            (0.0, 0.0, 40.0),
            (0.0, 0.0, -40.0),
        ]
        .iter()
        .map(|(x, y, z)| Point3::new(*x, *y, *z))
        .collect();
        // A surface tilted 1 deg about Z: distance grows with y.
        let t = 1f64.to_radians().tan();
        let d: Vec<f64> = offsets.iter().map(|o| 30.0 + o.y * t).collect();
        let n = normal_from_distances(&offsets, &d).unwrap();
        let expected = Unit::new_normalize(Vector3::new(-1.0, t, 0.0));
        assert!(n.angle(&expected) < 1e-12);
        assert!(normal_from_distances(&offsets[..2], &d[..2]).is_err());
        assert!(normal_from_distances(&offsets, &[1.0, f64::NAN, 1.0, 1.0]).is_err());
        // The surface point at the tool axis is 30 mm out; 10 mm off along
        // +Y it is further by the tilt.
        let p = surface_point(&offsets, &d, &Point3::new(5.0, 0.0, 0.0)).unwrap();
        assert!((p - Point3::new(30.0, 0.0, 0.0)).norm() < 1e-9);
        let p = surface_point(&offsets, &d, &Point3::new(0.0, 10.0, 2.0)).unwrap();
        assert!((p - Point3::new(30.0 + 10.0 * t, 10.0, 2.0)).norm() < 1e-9);
    }

    /// The master's flange for a hole (the planner's tool frame).
    fn tool_pose(hole: &Point3, outward: &Unit<Vector3>, tool_mm: f64) -> Isometry3<f64> {
        let r = crate::plan::flange_rotation(&-outward.into_inner()).unwrap();
        Isometry3::from_parts(
            Translation3::from((hole + outward.into_inner() * tool_mm).coords),
            r,
        )
    }

    #[test]
    fn normal_correction_keeps_the_tool_point() {
        let n = Unit::new_normalize(Vector3::new(-1.0, 0.0, 0.0));
        let hole = Point3::new(2000.0, 0.0, 1000.0);
        let f = tool_pose(&hole, &n, 600.0);
        // Measured normal 0.5 deg off in the tool frame.
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5f64.to_radians());
        let measured = Unit::new_normalize(tilt * -Vector3::x());
        let (c, angle) = correct_normal(&f, &measured, 600.0);
        assert!((angle - 0.5).abs() < 1e-9);
        assert!(((c * Point3::new(600.0, 0.0, 0.0)) - hole).norm() < 1e-9);
        let x = c.rotation * Vector3::x();
        let want = f.rotation * (-measured.into_inner());
        assert!((x - want).norm() < 1e-12);
    }

    #[test]
    fn slave_faces_the_master_across_the_stack() {
        let n = Unit::new_normalize(Vector3::new(-1.0, 0.0, 0.0));
        let master = tool_pose(&Point3::new(2000.0, 0.0, 1000.0), &n, 600.0);
        let base2_from_base1 = Isometry3::from_parts(
            Translation3::new(3983.6, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        )
        .inverse();
        let s = slave_pose(&master, &base2_from_base1, 600.0, 5.0);
        let s_in_1 = base2_from_base1.inverse() * s;
        let sx = s_in_1.rotation * Vector3::x();
        let mx = master.rotation * Vector3::x();
        assert!((sx + mx).norm() < 1e-12, "tool axes oppose");
        let stcp = s_in_1 * Point3::new(600.0, 0.0, 0.0);
        assert!((stcp - Point3::new(2005.0, 0.0, 1000.0)).norm() < 1e-9);
    }

    #[test]
    fn the_residual_model_takes_out_a_stretch_along_the_panel() {
        // Eight datum holes on a 1200 x 300 mm patch; the "measured" space is
        // stretched by 2e-4 along Y (0.24 mm over the patch) and shifted.
        let mut nominal = Vec::new();
        for (i, y) in [-600.0, -200.0, 200.0, 600.0].iter().enumerate() {
            for (j, z) in [-150.0, 150.0].iter().enumerate() {
                nominal.push((format!("R{i}{j}"), Point3::new(0.0, *y, *z)));
            }
        }
        let warp = |p: &Point3| Point3::new(p.x + 0.3, p.y * (1.0 + 2e-4) - 0.5, p.z + 0.2);
        let measured: Vec<(String, Point3)> =
            nominal.iter().map(|(i, p)| (i.clone(), warp(p))).collect();
        let r = reference(&nominal, &measured, &ReferencingLimits::default()).unwrap();
        assert!(r.excluded.is_empty());
        assert!(r.residual_model.is_some());
        assert!(r.rms_after_model_mm < 1e-9, "{}", r.rms_after_model_mm);
        // A hole between the datum holes lands where the warped space puts it.
        let hole = Point3::new(0.0, 450.0, 40.0);
        assert!((r.correct(&hole) - warp(&hole)).norm() < 1e-9);
        // The rigid fit alone would be off by about the stretch.
        assert!((r.measured_from_nominal * hole - warp(&hole)).norm() > 0.05);
    }

    #[test]
    fn referencing_recovers_a_fixture_error_and_refuses_bad_fits() {
        let nominal: Vec<(String, Point3)> = [
            (0.0, 0.0, 0.0),
            (0.0, 1000.0, 0.0),
            (0.0, 0.0, 500.0),
            (0.0, 1000.0, 500.0),
        ]
        .iter()
        .enumerate()
        .map(|(i, (x, y, z))| (format!("REF{}", i + 1), Point3::new(*x, *y, *z)))
        .collect();
        let err = Isometry3::new(
            Vector3::new(1.2, -0.8, 0.5),
            Vector3::new(0.0, 0.0005, 0.001),
        );
        let measured: Vec<(String, Point3)> =
            nominal.iter().map(|(i, p)| (i.clone(), err * p)).collect();
        let tight = ReferencingLimits {
            rigid_max_mm: 0.1,
            ..Default::default()
        };
        let r = reference(&nominal, &measured, &tight).unwrap();
        assert!(
            (r.measured_from_nominal.to_homogeneous() - err.to_homogeneous())
                .abs()
                .max()
                < 1e-9
        );
        let mut bad = measured.clone();
        bad[2].1.x += 1.0;
        assert!(matches!(
            reference(&nominal, &bad, &tight),
            Err(ProcessError::ReferenceResidual { .. })
        ));
        assert!(matches!(
            reference(&nominal, &measured[..2], &tight),
            Err(ProcessError::TooFewReferences { got: 2 })
        ));
    }
}
