//! The rail (seventh axis): its direction and straightness from one target
//! measured at several rail positions.
//!
//! Straightness is reported the way machine-tool practice (ISO 230-1) does: the
//! peak-to-valley deviation from the fitted line in two directions across it,
//! here "vertical" (in the plane of the rail and the measuring frame's +Z, which
//! is up for a levelled tracker) and "lateral". This module owns the fit and its
//! figures; it does not relate rail positions to E1 readings.

use geom::Point3;
use geom::Vector3;
use geom::fit::{fit_line, peak_to_valley};

use crate::CalibError;
use crate::tracker::TrackerPoint;

/// One rail position's deviation from the fitted line.
#[derive(Debug, Clone, PartialEq)]
pub struct RailPoint {
    /// Target name.
    pub name: String,
    /// Position along the rail from the first point's foot (mm).
    pub along_mm: f64,
    /// Deviation across the rail, vertical direction (mm).
    pub vertical_mm: f64,
    /// Deviation across the rail, lateral direction (mm).
    pub lateral_mm: f64,
}

/// The fitted rail axis and its quality.
#[derive(Debug, Clone, PartialEq)]
pub struct RailReport {
    /// Unit direction of travel, first point towards last, in the measuring frame.
    pub direction: Vector3,
    /// The first point's foot on the line, in the measuring frame.
    pub origin: Point3,
    /// Travel covered by the points (mm).
    pub length_mm: f64,
    /// Per point, in file order.
    pub points: Vec<RailPoint>,
    /// RMS distance from the line (mm).
    pub rms_mm: f64,
    /// Largest distance from the line (mm).
    pub max_mm: f64,
    /// Vertical straightness, peak to valley (mm).
    pub straightness_vertical_mm: f64,
    /// Lateral straightness, peak to valley (mm).
    pub straightness_lateral_mm: f64,
    /// Angle of the rail to the measuring frame's XY plane (degrees).
    pub incline_deg: f64,
    /// What weakens the result, in words.
    pub warnings: Vec<String>,
}

/// Fits the rail axis to points measured at several rail positions.
pub fn calibrate_rail(file: &str, points: &[TrackerPoint]) -> Result<RailReport, CalibError> {
    let pos: Vec<Point3> = points.iter().map(|p| p.position).collect();
    let fit = fit_line(&pos).map_err(|e| CalibError::geometry(file, e))?;
    let dir = fit.line.direction.into_inner();
    let up = Vector3::z();
    let vertical = {
        let v = up - dir * up.dot(&dir);
        if v.norm() > 1e-6 {
            v.normalize()
        } else {
            let x = Vector3::x();
            (x - dir * x.dot(&dir)).normalize()
        }
    };
    let lateral = vertical.cross(&dir);
    let first_along = pos.first().map(|p| fit.line.along(p)).unwrap_or(0.0);
    let rail_points: Vec<RailPoint> = points
        .iter()
        .map(|p| {
            let off = fit.line.offset(&p.position);
            RailPoint {
                name: p.name.clone(),
                along_mm: fit.line.along(&p.position) - first_along,
                vertical_mm: off.dot(&vertical),
                lateral_mm: off.dot(&lateral),
            }
        })
        .collect();
    let along: Vec<f64> = rail_points.iter().map(|p| p.along_mm).collect();
    let length_mm = peak_to_valley(&along);
    let mut warnings = Vec::new();
    if points.len() < 5 {
        warnings.push(format!(
            "{file}: only {} rail positions: straightness needs 5 or more, spread over the travel",
            points.len()
        ));
    }
    if !along.windows(2).all(|w| w[1] > w[0]) {
        warnings.push(format!(
            "{file}: the points are not in order of travel; check the file is one run along the rail"
        ));
    }
    Ok(RailReport {
        direction: dir,
        origin: fit.line.point + dir * first_along,
        length_mm,
        straightness_vertical_mm: peak_to_valley(
            &rail_points
                .iter()
                .map(|p| p.vertical_mm)
                .collect::<Vec<_>>(),
        ),
        straightness_lateral_mm: peak_to_valley(
            &rail_points.iter().map(|p| p.lateral_mm).collect::<Vec<_>>(),
        ),
        points: rail_points,
        rms_mm: fit.rms_mm,
        max_mm: fit.max_mm,
        incline_deg: dir.z.clamp(-1.0, 1.0).asin().to_degrees(),
        warnings,
    })
}
