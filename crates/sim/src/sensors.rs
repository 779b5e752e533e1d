//! The end effector's perception: the pressure foot's laser displacement
//! sensors (surface normal) and the 2D line scanner (hole centres).
//!
//! This module owns what the sensors read off the TRUE panel
//! ([`crate::panel::SimPanel`]) for a tool pose in the world, with their noise,
//! and the normal estimate from the laser distances. Frames: the tool frame
//! follows KUKA's convention, X pointing out of the tool towards the work; the
//! lasers measure along the tool's +X. Randomness comes from the caller's
//! [`ChaCha8Rng`], so a seeded caller gets the same readings every run.
//!
//! It does not own the normal correction (turning the tool about its TCP)
//! or the hole-matching logic: those are the controller's, and it does not
//! model sensor dropouts, surface reflectivity, or the scanner's sweep.

use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Unit};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::panel::SimPanel;
use crate::robot::SimError;

/// Default distance of the lasers behind the tool's TCP along -X (mm): with
/// the TCP on the surface and the tool perpendicular, each reads this.
pub const DEFAULT_LASER_SETBACK_MM: f64 = 30.0;

/// Default distance of each laser from the tool axis (mm).
pub const DEFAULT_LASER_RADIUS_MM: f64 = 40.0;

/// The line scanner finds a hole only when the surface normal there is within
/// this angle of the tool axis (degrees).
pub const LINE_SCANNER_MAX_TILT_DEG: f64 = 30.0;

/// Four laser displacement sensors on the pressure foot, measuring along the
/// tool's +X.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserSensors {
    /// Where each laser's beam starts, tool frame (mm). Default: a square of
    /// radius [`DEFAULT_LASER_RADIUS_MM`] around the tool axis, corners on
    /// +Y, +Z, -Y, -Z, set back [`DEFAULT_LASER_SETBACK_MM`] along -X.
    pub offsets_mm: [Point3; 4],
    /// Measuring range `(min, max)` (mm); default (20, 45).
    pub range_mm: (f64, f64),
    /// Standard deviation of one reading (mm); default 0.003.
    pub sigma_mm: f64,
}

impl Default for LaserSensors {
    fn default() -> Self {
        let (r, x) = (DEFAULT_LASER_RADIUS_MM, -DEFAULT_LASER_SETBACK_MM);
        LaserSensors {
            offsets_mm: [
                Point3::new(x, r, 0.0),
                Point3::new(x, 0.0, r),
                Point3::new(x, -r, 0.0),
                Point3::new(x, 0.0, -r),
            ],
            range_mm: (20.0, 45.0),
            sigma_mm: 0.003,
        }
    }
}

impl LaserSensors {
    /// The four distances (mm) along the tool's +X from each laser to the
    /// TRUE skin (outer or inner, whichever each beam meets first), each with
    /// normal noise of `sigma_mm`.
    ///
    /// # Errors
    /// [`SimError::NothingSeen`] when a beam meets no skin;
    /// [`SimError::SensorOutOfRange`] when the true distance is outside
    /// `range_mm` (the first such laser is named, "laser 1" .. "laser 4");
    /// [`SimError::NotFinite`] for a non-finite tool pose.
    pub fn measure(
        &self,
        rng: &mut ChaCha8Rng,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
    ) -> Result<[f64; 4], SimError> {
        let exact = self.exact_distances(tool_in_world, panel)?;
        let mut out = [0.0; 4];
        for (o, d) in out.iter_mut().zip(exact) {
            let z: f64 = rng.sample(StandardNormal);
            *o = d + self.sigma_mm * z;
        }
        Ok(out)
    }

    /// The noiseless distances, with the checks of [`LaserSensors::measure`].
    ///
    /// # Errors
    /// As [`LaserSensors::measure`].
    pub fn exact_distances(
        &self,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
    ) -> Result<[f64; 4], SimError> {
        if !finite_iso(tool_in_world) {
            return Err(SimError::NotFinite {
                what: "tool pose".into(),
            });
        }
        let beam = tool_in_world * Vector3::x();
        let mut out = [0.0; 4];
        for (k, (o, offset)) in out.iter_mut().zip(&self.offsets_mm).enumerate() {
            let sensor = format!("laser {}", k + 1);
            let start = tool_in_world * offset;
            let hit =
                panel
                    .true_surface_hit(&start, &beam)
                    .ok_or_else(|| SimError::NothingSeen {
                        sensor: sensor.clone(),
                        reason: "its beam meets no skin of the panel section".into(),
                    })?;
            let (lo, hi) = self.range_mm;
            if !(hit.distance_mm >= lo && hit.distance_mm <= hi) {
                return Err(SimError::SensorOutOfRange {
                    sensor,
                    value_mm: hit.distance_mm,
                    min_mm: lo,
                    max_mm: hi,
                });
            }
            *o = hit.distance_mm;
        }
        Ok(out)
    }

    /// The measured surface points in the tool frame: each laser's offset
    /// plus its distance along +X.
    pub fn points_in_tool(&self, distances: &[f64; 4]) -> [Point3; 4] {
        let mut p = self.offsets_mm;
        for (pi, d) in p.iter_mut().zip(distances) {
            pi.x += d;
        }
        p
    }

    /// The surface normal in the tool frame from four distances, pointing
    /// back towards the tool (negative X component: `(-1, 0, 0)` when the
    /// tool is perpendicular to the surface).
    ///
    /// The plane `x = a + b y + c z` is fitted by least squares along the
    /// beams (the direction the readings' noise is in) through the measured
    /// points ([`LaserSensors::points_in_tool`]); its normal is `(-1, b, c)`
    /// normalised. On a curved skin four points are not coplanar and the
    /// fitted plane is their best compromise: exact by symmetry when the tool
    /// is perpendicular, off by about `kappa * sag * tilt` otherwise (0.002
    /// deg at 10 deg tilt with the default layout on a 2 m radius), which a
    /// normal-correction iteration removes.
    ///
    /// # Errors
    /// [`SimError::NotFinite`] for a non-finite distance;
    /// [`SimError::InvalidSpec`] when the lasers' (Y, Z) offsets are
    /// collinear, so no plane is defined.
    pub fn surface_normal(&self, distances: &[f64; 4]) -> Result<Unit<Vector3>, SimError> {
        if !distances.iter().all(|d| d.is_finite()) {
            return Err(SimError::NotFinite {
                what: "laser distance".into(),
            });
        }
        let mut normal_matrix = Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        for p in self.points_in_tool(distances) {
            let row = Vector3::new(1.0, p.y, p.z);
            normal_matrix += row * row.transpose();
            rhs += row * p.x;
        }
        let collinear = || SimError::InvalidSpec {
            field: "laser offsets".into(),
            problem: "their (Y, Z) positions are collinear: no plane through the readings".into(),
        };
        // Scale-aware singularity check before solving.
        let scale = normal_matrix
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()))
            .max(1.0);
        if normal_matrix.determinant().abs() <= 1e-12 * scale.powi(3) {
            return Err(collinear());
        }
        let coef = normal_matrix.lu().solve(&rhs).ok_or_else(collinear)?;
        let n = Vector3::new(-1.0, coef.y, coef.z);
        if !n.iter().all(|v| v.is_finite()) {
            return Err(collinear());
        }
        Ok(Unit::new_normalize(n))
    }

    /// The true surface normal where the tool axis meets the TRUE skin, in
    /// the tool frame, facing the tool. The axis is cast along +X from
    /// `range_mm.1` behind the tool's origin, so a TCP slightly past the
    /// surface still finds it.
    ///
    /// # Errors
    /// [`SimError::NothingSeen`] when the axis meets no skin;
    /// [`SimError::NotFinite`] for a non-finite tool pose.
    pub fn true_normal_at_foot(
        &self,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
    ) -> Result<Unit<Vector3>, SimError> {
        if !finite_iso(tool_in_world) {
            return Err(SimError::NotFinite {
                what: "tool pose".into(),
            });
        }
        let back = self.range_mm.1.abs();
        let start = tool_in_world * Point3::new(-back, 0.0, 0.0);
        let hit = panel
            .true_surface_hit(&start, &(tool_in_world * Vector3::x()))
            .ok_or_else(|| SimError::NothingSeen {
                sensor: "tool axis".into(),
                reason: "the tool axis meets no skin of the panel section".into(),
            })?;
        Ok(Unit::new_normalize(
            tool_in_world.inverse_transform_vector(&hit.normal),
        ))
    }

    /// The angle (degrees) between a measured normal (tool frame, as from
    /// [`LaserSensors::surface_normal`]) and the true one at the foot.
    ///
    /// # Errors
    /// As [`LaserSensors::true_normal_at_foot`].
    pub fn normal_error_deg(
        &self,
        measured_in_tool: &Unit<Vector3>,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
    ) -> Result<f64, SimError> {
        let truth = self.true_normal_at_foot(tool_in_world, panel)?;
        Ok(angle_between_deg(measured_in_tool, &truth))
    }
}

/// The angle between two unit vectors (degrees, 0..180), accurate for small
/// angles (atan2 of the cross and dot products).
pub fn angle_between_deg(a: &Unit<Vector3>, b: &Unit<Vector3>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b)).to_degrees()
}

/// A 2D laser line scanner that finds hole centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineScanner {
    /// Standard deviation of a found centre, per axis in the surface plane
    /// (mm); default 0.02.
    pub sigma_mm: f64,
    /// Width of the field of view (mm); a hole is found when its centre is
    /// within half of it from the tool axis. Default 40.
    pub field_mm: f64,
}

impl Default for LineScanner {
    fn default() -> Self {
        LineScanner {
            sigma_mm: 0.02,
            field_mm: 40.0,
        }
    }
}

impl LineScanner {
    /// The centre of hole `hole_id` in the tool frame as the scanner finds it:
    /// the true centre plus normal noise of `sigma_mm` along two directions
    /// in the surface plane (along the panel's axis and around it), none
    /// along the normal.
    ///
    /// The scanner sees the side of the skin it faces: the centre on the
    /// outer surface when the hole's outward normal points back at the tool,
    /// on the inner surface (one thickness in) when it points away (a tool
    /// inside the fuselage). Two normal draws per successful call.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`]; [`SimError::SensorOutOfRange`] (sensor
    /// "line scanner", the centre's distance from the tool axis against
    /// `[0, field_mm / 2]`); [`SimError::NothingSeen`] when the surface is
    /// tilted more than [`LINE_SCANNER_MAX_TILT_DEG`] from the tool axis;
    /// [`SimError::NotFinite`] for a non-finite tool pose.
    pub fn find_hole(
        &self,
        rng: &mut ChaCha8Rng,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
        hole_id: &str,
    ) -> Result<Point3, SimError> {
        let exact = self.exact_hole(tool_in_world, panel, hole_id)?;
        let (_, normal) = panel.hole_true_in_world(hole_id)?;
        let axial = panel.world_from_panel_true * Vector3::y();
        let t1 = (axial - normal.into_inner() * axial.dot(&normal)).normalize();
        let t2 = normal.cross(&t1);
        let z1: f64 = rng.sample(StandardNormal);
        let z2: f64 = rng.sample(StandardNormal);
        let noise_world = (t1 * z1 + t2 * z2) * self.sigma_mm;
        Ok(exact + tool_in_world.inverse_transform_vector(&noise_world))
    }

    /// The true centre the scanner would find (no noise), tool frame, with
    /// the checks of [`LineScanner::find_hole`].
    ///
    /// # Errors
    /// As [`LineScanner::find_hole`].
    pub fn exact_hole(
        &self,
        tool_in_world: &Isometry3<f64>,
        panel: &SimPanel,
        hole_id: &str,
    ) -> Result<Point3, SimError> {
        if !finite_iso(tool_in_world) {
            return Err(SimError::NotFinite {
                what: "tool pose".into(),
            });
        }
        let (centre, normal) = panel.hole_true_in_world(hole_id)?;
        let axis = tool_in_world * Vector3::x();
        let facing = normal.dot(&axis);
        let cos_max = LINE_SCANNER_MAX_TILT_DEG.to_radians().cos();
        if facing.abs() < cos_max {
            return Err(SimError::NothingSeen {
                sensor: "line scanner".into(),
                reason: format!(
                    "hole {hole_id}'s surface is tilted {:.1} deg from the tool axis (at most {LINE_SCANNER_MAX_TILT_DEG})",
                    facing.abs().clamp(0.0, 1.0).acos().to_degrees()
                ),
            });
        }
        let seen = if facing < 0.0 {
            centre
        } else {
            centre - normal.into_inner() * panel.spec.thickness_mm
        };
        let in_tool = tool_in_world.inverse_transform_point(&seen);
        let lateral = in_tool.y.hypot(in_tool.z);
        let half = self.field_mm / 2.0;
        if lateral.is_nan() || lateral > half {
            return Err(SimError::SensorOutOfRange {
                sensor: "line scanner".into(),
                value_mm: lateral,
                min_mm: 0.0,
                max_mm: half,
            });
        }
        Ok(in_tool)
    }
}

fn finite_iso(iso: &Isometry3<f64>) -> bool {
    iso.translation.vector.iter().all(|v| v.is_finite())
        && iso.rotation.coords.iter().all(|v| v.is_finite())
}
