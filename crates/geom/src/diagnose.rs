//! Geometry diagnostics for a set of common points: what the point layout can
//! and cannot determine, said in terms of what to measure instead.
//!
//! Collinear points are an error (the rotation about their line is undefined);
//! three points, nearly collinear or nearly coplanar points are warnings. This
//! module judges layout only; how large the resulting error is at a given place
//! is [`crate::uncertainty`]'s job.

use std::fmt;

use crate::fit::{PrincipalAxes, principal_axes};
use crate::{GeomError, Point3};

/// Spread ratio (second to first principal axis) at or below which points are collinear.
pub const COLLINEAR_RATIO: f64 = 1e-6;
/// Spread ratio below which points are reported as nearly collinear.
pub const NEARLY_COLLINEAR_RATIO: f64 = 0.05;
/// Spread ratio (third to first principal axis) below which points are nearly coplanar.
pub const NEARLY_COPLANAR_RATIO: f64 = 0.1;

/// A property of the point layout that weakens a registration.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum GeometryWarning {
    /// Exactly three points: a registration fits them almost exactly whatever their error.
    ThreePoints,
    /// The points lie close to a line.
    NearlyCollinear {
        /// RMS distance off the best-fit line (mm).
        off_line_mm: f64,
        /// RMS spread along it (mm).
        along_mm: f64,
    },
    /// The points lie close to a plane.
    NearlyCoplanar {
        /// RMS distance off the best-fit plane (mm).
        off_plane_mm: f64,
        /// RMS spread along the plane's first axis (mm).
        in_plane_mm: f64,
    },
}

impl fmt::Display for GeometryWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GeometryWarning::ThreePoints => write!(
                f,
                "only 3 common points: any 3 points fit almost exactly (the residuals are about \
                 sqrt(1/3) of the point error), so the residuals cannot reveal a bad point; \
                 measure at least 6 points spread in all three directions"
            ),
            GeometryWarning::NearlyCollinear {
                off_line_mm,
                along_mm,
            } => write!(
                f,
                "points are nearly collinear (RMS {off_line_mm:.1} mm off their line, \
                 {along_mm:.0} mm along it): the rotation about that line is weakly determined; \
                 add points at least {:.0} mm off the line",
                0.3 * along_mm
            ),
            GeometryWarning::NearlyCoplanar {
                off_plane_mm,
                in_plane_mm,
            } => write!(
                f,
                "points are nearly coplanar (RMS {off_plane_mm:.1} mm off their plane, \
                 {in_plane_mm:.0} mm in it): the tilt about the in-plane axes is weakly \
                 determined; add points at least {:.0} mm above and below that plane",
                0.3 * in_plane_mm
            ),
        }
    }
}

/// The layout of a point set and its warnings.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnosis {
    /// Principal axes and spreads.
    pub axes: PrincipalAxes,
    /// What weakens a registration on these points.
    pub warnings: Vec<GeometryWarning>,
}

/// Diagnoses the layout of common points; collinear or coincident points are an error.
pub fn diagnose(points: &[Point3]) -> Result<Diagnosis, GeomError> {
    if points.len() < 3 {
        return Err(GeomError::TooFewPoints {
            what: "rigid registration",
            needed: 3,
            got: points.len(),
        });
    }
    let axes = check_not_collinear("rigid registration", points)?;
    let [s0, s1, s2] = axes.spread_mm;
    let mut warnings = Vec::new();
    if points.len() == 3 {
        warnings.push(GeometryWarning::ThreePoints);
    }
    if s1 < NEARLY_COLLINEAR_RATIO * s0 {
        warnings.push(GeometryWarning::NearlyCollinear {
            off_line_mm: s1,
            along_mm: s0,
        });
    } else if s2 < NEARLY_COPLANAR_RATIO * s0 {
        warnings.push(GeometryWarning::NearlyCoplanar {
            off_plane_mm: s2,
            in_plane_mm: s0,
        });
    }
    Ok(Diagnosis { axes, warnings })
}

/// Errors when the points coincide or lie on one line; returns their principal axes.
pub(crate) fn check_not_collinear(
    what: &'static str,
    points: &[Point3],
) -> Result<PrincipalAxes, GeomError> {
    let axes = principal_axes(points)?;
    crate::fit::check_not_degenerate(what, &axes)?;
    Ok(axes)
}
