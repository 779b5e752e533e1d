//! A single robot's base frame in the tracker's frame, as the source paper
//! builds it (its Fig. 5): a plane fitted to points on the base mounting
//! surface, a circle traced by a flange target while only A1 turns, and a
//! point in the flange's mounting hole with the robot at `Y = 0`.
//!
//! The circle's axis is the base Z axis; where it meets the base plane is the
//! origin; the mounting-hole point, projected onto the plane through the origin
//! normal to Z, gives X. Z points to the side of the plane the flange is on.
//! The frame's covariance is first order: the construction is differentiated
//! numerically with respect to every measured coordinate and the Jacobian
//! carries each point's noise (the instrument's, or a measurement's own
//! residuals' where a chi-squared test says they exceed it: robot-positioned
//! targets repeat only to the robot's repeatability). What no residual can
//! show is not in it: a mounting-hole point off `Y = 0` by the robot's A4
//! zero error, a plate that is not flat under the base.
//! This module owns that construction and its quality figures; it does not
//! read files (callers pass parsed points) or decide what to do with a warning.

use geom::fit::{fit_circle, fit_plane};
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector6};

use crate::CalibError;
use crate::noise::NoiseTest;
use crate::tracker::TrackerPoint;

/// Below this arc the circle centre, and so the origin, is weakly determined.
pub const MIN_GOOD_ARC_DEG: f64 = 60.0;
/// Above this angle between the A1 axis and the plane normal, a warning.
pub const MAX_AXIS_TILT_DEG: f64 = 0.2;

/// The three point sets of a base-frame measurement, with the file each came from.
#[derive(Debug, Clone, Copy)]
pub struct BaseInput<'a> {
    /// Points on the base mounting plane, and their file.
    pub plane: (&'a str, &'a [TrackerPoint]),
    /// Flange target while A1 alone turns, and its file.
    pub circle: (&'a str, &'a [TrackerPoint]),
    /// Mounting-hole point(s) at `Y = 0`, and their file (repeats are averaged).
    pub x_point: (&'a str, &'a [TrackerPoint]),
    /// Per-axis noise of one measured point the instrument explains (mm):
    /// the frame's covariance uses it, or a measurement's own residuals
    /// where the chi-squared test ([`crate::noise`]) says they exceed it.
    pub point_sigma_mm: f64,
}

/// The noise tests of the three measurements (`None` where a fit has no
/// degrees of freedom left, e.g. 3 plane points or one mounting-hole shot;
/// the instrument's figure is used there).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseNoise {
    /// The plane points' distances from their plane.
    pub plane: Option<NoiseTest>,
    /// The circle points' radial and off-plane distances.
    pub circle: Option<NoiseTest>,
    /// The mounting-hole shots about their mean.
    pub x_point: Option<NoiseTest>,
}

/// The base frame and how well the measurements support it.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseReport {
    /// The base frame in the tracker's frame.
    pub tracker_from_base: Isometry3<f64>,
    /// First-order covariance of the frame's error motion `[dt (mm); dw
    /// (rad)]` in base coordinates (the estimate is the truth times
    /// `exp([dt; dw])`, as [`geom::uncertainty::FrameUncertainty`]): the
    /// construction's Jacobian with respect to every measured coordinate,
    /// by central differences, times each measurement's noise (see `noise`).
    pub covariance: Matrix6<f64>,
    /// Which noise each measurement's share of `covariance` assumed.
    pub noise: BaseNoise,
    /// Plane points used.
    pub plane_points: usize,
    /// RMS distance of the plane points from the fitted plane (mm).
    pub plane_rms_mm: f64,
    /// Peak-to-valley of the plane residuals (mm).
    pub plane_flatness_mm: f64,
    /// Circle points used.
    pub circle_points: usize,
    /// Geometric circle radius (mm).
    pub circle_radius_mm: f64,
    /// RMS radial residual of the circle fit (mm).
    pub circle_rms_mm: f64,
    /// RMS distance of the circle points from the circle's own plane (mm).
    pub circle_plane_rms_mm: f64,
    /// Arc of A1 rotation the circle points cover (degrees).
    pub arc_deg: f64,
    /// Angle between the A1 axis (circle normal) and the base plane normal (degrees).
    pub axis_tilt_deg: f64,
    /// Height of the circle's plane above the base plane, along Z (mm).
    pub circle_height_mm: f64,
    /// Mounting-hole measurements averaged.
    pub x_points: usize,
    /// Largest distance of a mounting-hole measurement from their mean (mm).
    pub x_point_spread_mm: f64,
    /// What weakens this frame, in words.
    pub warnings: Vec<String>,
}

/// Step of the central differences that give the construction's Jacobian (mm).
const JACOBIAN_STEP_MM: f64 = 1e-3;

/// The frame and the fits it came from.
struct Construction {
    tracker_from_base: Isometry3<f64>,
    plane_fit: geom::fit::PlaneFit,
    circle_fit: geom::fit::CircleFit,
    axis_tilt_deg: f64,
    circle_height_mm: f64,
}

/// The paper's construction on plain points (the files only name errors).
fn construct(
    files: (&str, &str, &str),
    plane_pts: &[Point3],
    circle_pts: &[Point3],
    xs: &[Point3],
) -> Result<Construction, CalibError> {
    let (plane_file, circle_file, x_file) = files;
    let plane_fit = fit_plane(plane_pts).map_err(|e| CalibError::geometry(plane_file, e))?;
    let circle_fit = fit_circle(circle_pts).map_err(|e| CalibError::geometry(circle_file, e))?;
    let x_mean = mean(xs);

    // Z: the A1 axis, pointing to the flange's side of the base plane.
    let circle = circle_fit.circle;
    let mut plane = plane_fit.plane;
    if plane.signed_distance(&circle.centre) < 0.0 {
        plane.normal = -plane.normal;
    }
    let mut z = circle.normal.into_inner();
    if z.dot(&plane.normal) < 0.0 {
        z = -z;
    }
    let axis_tilt_deg = z.dot(&plane.normal).clamp(-1.0, 1.0).acos().to_degrees();
    if axis_tilt_deg > 45.0 {
        return Err(CalibError::Input {
            file: format!("{plane_file} and {circle_file}"),
            problem: format!(
                "the A1 circle's axis is {axis_tilt_deg:.1} deg from the base plane's normal: \
                 these are not a base plane and an A1 circle of one robot"
            ),
        });
    }
    let origin = plane
        .intersect_line(&circle.centre, &z)
        .ok_or_else(|| CalibError::Input {
            file: circle_file.into(),
            problem: "the A1 axis is parallel to the base plane".into(),
        })?;
    let circle_height_mm = (circle.centre - origin).dot(&z);

    // X: the mounting-hole point projected onto the plane through O normal to Z.
    let to_x = x_mean - origin;
    let x_in_plane = to_x - z * to_x.dot(&z);
    if x_in_plane.norm() < 50.0 {
        return Err(CalibError::Input {
            file: x_file.into(),
            problem: format!(
                "the mounting-hole point is only {:.1} mm from the A1 axis; X is undefined \
                 (measure it with the arm stretched out along X)",
                x_in_plane.norm()
            ),
        });
    }
    let x = x_in_plane.normalize();
    let y = z.cross(&x);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Ok(Construction {
        tracker_from_base: Isometry3::from_parts(
            Translation3::from(origin.coords),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
        plane_fit,
        circle_fit,
        axis_tilt_deg,
        circle_height_mm,
    })
}

fn mean(points: &[Point3]) -> Point3 {
    Point3::from(
        points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len().max(1) as f64,
    )
}

/// First-order covariance of the frame: the construction's Jacobian with
/// respect to every measured coordinate (central differences of
/// [`construct`]) times each point's isotropic noise, `sigmas_mm` for the
/// plane, circle and mounting-hole points.
fn frame_covariance(
    files: (&str, &str, &str),
    sets: [&[Point3]; 3],
    sigmas_mm: [f64; 3],
    nominal: &Isometry3<f64>,
) -> Result<Matrix6<f64>, CalibError> {
    let inverse = nominal.inverse();
    let motion = |pts: [&[Point3]; 3]| -> Result<Vector6<f64>, CalibError> {
        let c = construct(files, pts[0], pts[1], pts[2])?;
        let d = inverse * c.tracker_from_base;
        let w = d.rotation.scaled_axis();
        let t = d.translation.vector;
        Ok(Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z))
    };
    let mut covariance = Matrix6::zeros();
    for (set, sigma) in sigmas_mm.into_iter().enumerate() {
        let mut perturbed: [Vec<Point3>; 3] = sets.map(|s| s.to_vec());
        for i in 0..sets[set].len() {
            for axis in 0..3 {
                let original = perturbed[set][i][axis];
                perturbed[set][i][axis] = original + JACOBIAN_STEP_MM;
                let plus = motion([&perturbed[0], &perturbed[1], &perturbed[2]])?;
                perturbed[set][i][axis] = original - JACOBIAN_STEP_MM;
                let minus = motion([&perturbed[0], &perturbed[1], &perturbed[2]])?;
                perturbed[set][i][axis] = original;
                let column = (plus - minus) / (2.0 * JACOBIAN_STEP_MM);
                covariance += column * column.transpose() * (sigma * sigma);
            }
        }
    }
    Ok(covariance)
}

/// Builds the base frame from the three measurements, and its covariance.
pub fn calibrate_base(input: &BaseInput<'_>) -> Result<BaseReport, CalibError> {
    let (plane_file, plane_pts) = input.plane;
    let (circle_file, circle_pts) = input.circle;
    let (x_file, x_pts) = input.x_point;
    let files = (plane_file, circle_file, x_file);
    let positions = |pts: &[TrackerPoint]| pts.iter().map(|p| p.position).collect::<Vec<_>>();
    let (plane_xyz, circle_xyz, xs) = (
        positions(plane_pts),
        positions(circle_pts),
        positions(x_pts),
    );
    if xs.is_empty() {
        return Err(CalibError::Input {
            file: x_file.into(),
            problem: "no mounting-hole point".into(),
        });
    }
    let built = construct(files, &plane_xyz, &circle_xyz, &xs)?;
    let Construction {
        tracker_from_base,
        plane_fit,
        circle_fit,
        axis_tilt_deg,
        circle_height_mm,
    } = built;
    let circle = circle_fit.circle;
    let x_mean = mean(&xs);
    let x_spread = xs.iter().map(|p| (p - x_mean).norm()).fold(0.0, f64::max);

    // Each measurement's residuals against the instrument: the plane's
    // distances (3 parameters), the circle's radial and off-plane distances
    // (3 + 3), the mounting-hole shots about their mean (3).
    let sigma = input.point_sigma_mm;
    let n_plane = plane_xyz.len();
    let n_circle = circle_xyz.len();
    let plane_noise = NoiseTest::new(
        plane_fit.residuals_mm.iter().map(|r| r * r).sum(),
        n_plane.saturating_sub(3),
        sigma,
    );
    let circle_noise = NoiseTest::new(
        n_circle as f64 * (circle_fit.rms_mm.powi(2) + circle_fit.plane_rms_mm.powi(2)),
        (2 * n_circle).saturating_sub(6),
        sigma,
    );
    let x_noise = NoiseTest::new(
        xs.iter().map(|p| (p - x_mean).norm_squared()).sum(),
        3 * (xs.len() - 1),
        sigma,
    );
    let used = |t: &Option<NoiseTest>| t.map_or(sigma, |t| t.used_mm());
    let covariance = frame_covariance(
        files,
        [&plane_xyz, &circle_xyz, &xs],
        [used(&plane_noise), used(&circle_noise), used(&x_noise)],
        &tracker_from_base,
    )?;

    let mut warnings = Vec::new();
    if circle_fit.arc_deg < MIN_GOOD_ARC_DEG {
        warnings.push(format!(
            "{circle_file}: the circle covers only {:.0} deg of A1 rotation; its centre, and so \
             the origin, is weakly determined: turn A1 over {MIN_GOOD_ARC_DEG:.0} deg or more if \
             the cell allows",
            circle_fit.arc_deg
        ));
    }
    if circle_pts.len() < 5 {
        warnings.push(format!(
            "{circle_file}: only {} circle points; 3 always fit a circle exactly, so the fit \
             cannot show a bad one: measure 8 or more",
            circle_pts.len()
        ));
    }
    if plane_pts.len() < 5 {
        warnings.push(format!(
            "{plane_file}: only {} plane points: measure 8 or more, spread over the base",
            plane_pts.len()
        ));
    }
    if axis_tilt_deg > MAX_AXIS_TILT_DEG {
        warnings.push(format!(
            "the A1 axis is {axis_tilt_deg:.2} deg from the base plane normal: the plane points \
             may not lie on the mounting surface, or the robot is not seated square on it; the \
             frame follows the A1 axis"
        ));
    }
    Ok(BaseReport {
        tracker_from_base,
        covariance,
        noise: BaseNoise {
            plane: plane_noise,
            circle: circle_noise,
            x_point: x_noise,
        },
        plane_points: plane_pts.len(),
        plane_rms_mm: plane_fit.rms_mm,
        plane_flatness_mm: plane_fit.flatness_mm,
        circle_points: circle_pts.len(),
        circle_radius_mm: circle.radius,
        circle_rms_mm: circle_fit.rms_mm,
        circle_plane_rms_mm: circle_fit.plane_rms_mm,
        arc_deg: circle_fit.arc_deg,
        axis_tilt_deg,
        circle_height_mm,
        x_points: xs.len(),
        x_point_spread_mm: x_spread,
        warnings,
    })
}
