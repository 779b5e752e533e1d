//! The coincidence test (the source paper's Fig. 7): both robots driven to the
//! same commanded points, each measured in its own base frame, the robot-2
//! points mapped into BASE1 by the calibration, and the difference reported per
//! axis, as the paper's sum of the three axes, and as a distance.
//!
//! Where a point name repeats (the same pose measured in several cycles), ISO
//! 9283 figures are added per point: pose repeatability `RP = mean(l) + 3 S_l`
//! of each robot about its own barycentre, and, as pose accuracy, the distance
//! between the two robots' barycentres. (ISO 9283's AP is measured against the
//! commanded pose; tracker files carry no commanded pose, so the other robot
//! is the reference here, which is what a coincidence test is about.) This
//! module owns those figures; it reads no files.

use geom::{Point3, Vector3};
use nalgebra::Isometry3;

use crate::CalibError;
use crate::matching::match_by_name;
use crate::pair::{ACCURACY_BUDGET_MM, mm_against_budget};
use crate::tracker::TrackerPoint;

/// One coincidence measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Coincidence {
    /// Target name.
    pub name: String,
    /// 1-based cycle number of this name.
    pub cycle: usize,
    /// `p_in_base1 - base1_from_base2 * p_in_base2`, BASE1 axes (mm).
    pub delta_mm: Vector3,
    /// `|dx| + |dy| + |dz|`, the paper's figure (mm).
    pub sum_abs_mm: f64,
    /// Euclidean distance (mm).
    pub distance_mm: f64,
}

/// ISO 9283 figures for a point measured in several cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct Iso9283 {
    /// Target name.
    pub name: String,
    /// Cycles measured.
    pub cycles: usize,
    /// Distance between the two robots' barycentres, in BASE1 (mm).
    pub ap_mm: f64,
    /// Robot 1 pose repeatability, `mean(l) + 3 S_l` (mm).
    pub rp_base1_mm: f64,
    /// Robot 2 pose repeatability (mm).
    pub rp_base2_mm: f64,
}

/// The coincidence test's result.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidateReport {
    /// Every measurement, in the first file's order.
    pub points: Vec<Coincidence>,
    /// Largest sum of the three axes (mm).
    pub max_sum_abs_mm: f64,
    /// Mean sum of the three axes (mm).
    pub mean_sum_abs_mm: f64,
    /// Largest distance (mm).
    pub max_distance_mm: f64,
    /// Mean distance (mm).
    pub mean_distance_mm: f64,
    /// Per repeated point, ISO 9283 figures.
    pub iso9283: Vec<Iso9283>,
    /// What exceeds the accuracy budget ([`ACCURACY_BUDGET_MM`]): the
    /// largest distance, compared as it is, unrounded.
    pub warnings: Vec<String>,
}

/// Runs the coincidence test with a calibration's `base1_from_base2`.
pub fn validate(
    base1_file: &str,
    base1: &[TrackerPoint],
    base2_file: &str,
    base2: &[TrackerPoint],
    base1_from_base2: &Isometry3<f64>,
) -> Result<ValidateReport, CalibError> {
    let matched = match_by_name(base1_file, base1, base2_file, base2, false)?;
    let mut points = Vec::new();
    let mut iso9283 = Vec::new();
    for m in &matched {
        let mapped: Vec<Point3> = m
            .second
            .iter()
            .map(|p| base1_from_base2 * p.position)
            .collect();
        let own: Vec<Point3> = m.first.iter().map(|p| p.position).collect();
        for (cycle, (p1, p2)) in own.iter().zip(&mapped).enumerate() {
            let delta_mm = p1 - p2;
            points.push(Coincidence {
                name: m.name.clone(),
                cycle: cycle + 1,
                sum_abs_mm: delta_mm.abs().sum(),
                distance_mm: delta_mm.norm(),
                delta_mm,
            });
        }
        if own.len() >= 2 {
            let (b1, rp1) = barycentre_and_rp(&own);
            let (b2, rp2) = barycentre_and_rp(&mapped);
            iso9283.push(Iso9283 {
                name: m.name.clone(),
                cycles: own.len(),
                ap_mm: (b1 - b2).norm(),
                rp_base1_mm: rp1,
                rp_base2_mm: rp2,
            });
        }
    }
    if points.is_empty() {
        return Err(CalibError::Input {
            file: base1_file.into(),
            problem: "no common points".into(),
        });
    }
    let n = points.len() as f64;
    let worst = points
        .iter()
        .max_by(|a, b| a.distance_mm.total_cmp(&b.distance_mm))
        .filter(|p| p.distance_mm > ACCURACY_BUDGET_MM);
    let warnings = worst
        .map(|p| {
            format!(
                "the largest coincidence distance, {} mm at {} (cycle {}), exceeds the \
                 {ACCURACY_BUDGET_MM} mm accuracy budget",
                mm_against_budget(p.distance_mm),
                p.name,
                p.cycle
            )
        })
        .into_iter()
        .collect();
    Ok(ValidateReport {
        max_sum_abs_mm: points.iter().map(|p| p.sum_abs_mm).fold(0.0, f64::max),
        mean_sum_abs_mm: points.iter().map(|p| p.sum_abs_mm).sum::<f64>() / n,
        max_distance_mm: points.iter().map(|p| p.distance_mm).fold(0.0, f64::max),
        mean_distance_mm: points.iter().map(|p| p.distance_mm).sum::<f64>() / n,
        points,
        iso9283,
        warnings,
    })
}

/// ISO 9283: barycentre of attained positions and `RP = mean(l) + 3 S_l`.
pub fn barycentre_and_rp(attained: &[Point3]) -> (Point3, f64) {
    let n = attained.len().max(1) as f64;
    let bary = Point3::from(attained.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n);
    let l: Vec<f64> = attained.iter().map(|p| (p - bary).norm()).collect();
    let mean = l.iter().sum::<f64>() / n;
    let s = if l.len() > 1 {
        (l.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (bary, mean + 3.0 * s)
}
