//! The transform between the two robots' base frames from common points
//! measured in both (`base1_from_base2`), with residuals, a robust mode, the
//! predicted error across the cell and warnings that say what to measure.
//!
//! The predicted error is first-order propagation of the point noise
//! ([`geom::uncertainty`]). It uses the instrument's stated noise, unless the
//! residuals show the points are noisier than that (then the residual-based
//! figure, with a warning): a prediction should never look better than the data.
//! This module owns the workflow; it reads no files.

use geom::diagnose::diagnose;
use geom::register::{self, RobustOptions};
use geom::uncertainty::{RegistrationUncertainty, fle_from_residuals};
use geom::{Point3, Vector3};
use nalgebra::Isometry3;

use crate::CalibError;
use crate::matching::match_by_name;
use crate::tracker::TrackerPoint;

/// The share of the part accuracy budget usually given to automation (mm).
pub const ACCURACY_BUDGET_MM: f64 = 0.25;
/// Residuals this many times what the instrument explains trigger a warning.
pub const NOISE_RATIO_WARNING: f64 = 2.0;

/// An axis-aligned box in BASE1 (mm) over which the worst predicted error is reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Lower corner.
    pub min: Point3,
    /// Upper corner.
    pub max: Point3,
}

impl Default for Workspace {
    /// The 30 m rail cell seen from BASE1: the other robot about 4 m away along
    /// X (as in the paper's cell), the rail along +Y from the calibration
    /// station to its far end 30 m away, the working height 0-3 m.
    fn default() -> Self {
        Workspace {
            min: Point3::new(-1000.0, -1000.0, 0.0),
            max: Point3::new(5000.0, 30000.0, 3000.0),
        }
    }
}

/// Settings of [`calibrate_pair`].
#[derive(Debug, Clone, PartialEq)]
pub struct PairOptions {
    /// Reject outliers (least median of squares, then refit).
    pub robust: bool,
    /// Per-axis standard deviation of one measured point, in each file (mm).
    pub point_sigma_mm: f64,
    /// Where to report the worst predicted error.
    pub workspace: Workspace,
}

impl Default for PairOptions {
    fn default() -> Self {
        PairOptions {
            robust: false,
            point_sigma_mm: crate::instrument::TrackerModel::at500()
                .isotropic_sigma_mm(crate::instrument::DEFAULT_RANGE_M),
            workspace: Workspace::default(),
        }
    }
}

/// One common point's fit.
#[derive(Debug, Clone, PartialEq)]
pub struct PointResidual {
    /// The target name.
    pub name: String,
    /// `p_in_base1 - base1_from_base2 * p_in_base2`, in BASE1 axes (mm).
    pub delta_mm: Vector3,
    /// Its length (mm).
    pub error_mm: f64,
    /// Rejected by the robust fit.
    pub outlier: bool,
}

/// Everything [`calibrate_pair`] finds.
#[derive(Debug, Clone, PartialEq)]
pub struct PairReport {
    /// The transform mapping BASE2 coordinates to BASE1 coordinates.
    pub base1_from_base2: Isometry3<f64>,
    /// One entry per common point, in the first file's order.
    pub residuals: Vec<PointResidual>,
    /// RMS of the inliers' residuals (mm).
    pub rms_mm: f64,
    /// Largest inlier residual (mm).
    pub max_mm: f64,
    /// Per-axis point noise the prediction assumed (each file, mm).
    pub sigma_used_mm: f64,
    /// Per-axis point noise the instrument's specification gives (mm).
    pub sigma_instrument_mm: f64,
    /// Per-axis point noise the residuals imply, when there are more than 3 points (mm).
    pub sigma_from_residuals_mm: Option<f64>,
    /// Predicted RMS error at the common points' centroid (mm).
    pub predicted_centroid_mm: f64,
    /// Predicted RMS error at the worst corner of the workspace (mm).
    pub predicted_workspace_worst_mm: f64,
    /// That corner, in BASE1.
    pub workspace_worst_corner: Point3,
    /// The workspace box.
    pub workspace: Workspace,
    /// One-sigma uncertainty of the translation (mm, at BASE1's origin).
    pub translation_sigma_mm: [f64; 3],
    /// One-sigma uncertainty of the rotation about BASE1's axes (degrees).
    pub rotation_sigma_deg: [f64; 3],
    /// What weakens this calibration, in words.
    pub warnings: Vec<String>,
    /// Names of the points the robust fit rejected.
    pub outliers: Vec<String>,
}

/// Fits `base1_from_base2` to points measured in both frames, matched by name.
pub fn calibrate_pair(
    base1_file: &str,
    base1: &[TrackerPoint],
    base2_file: &str,
    base2: &[TrackerPoint],
    options: &PairOptions,
) -> Result<PairReport, CalibError> {
    let files = format!("{base1_file} and {base2_file}");
    let matched = match_by_name(base1_file, base1, base2_file, base2, true)?;
    let names: Vec<String> = matched.iter().map(|m| m.name.clone()).collect();
    let in1: Vec<Point3> = matched
        .iter()
        .filter_map(|m| m.first.first().map(|p| p.position))
        .collect();
    let in2: Vec<Point3> = matched
        .iter()
        .filter_map(|m| m.second.first().map(|p| p.position))
        .collect();

    let mut warnings: Vec<String> = Vec::new();
    let layout = diagnose(&in1).map_err(|e| CalibError::geometry(&files, e))?;
    warnings.extend(layout.warnings.iter().map(|w| w.to_string()));

    let sigma = options.point_sigma_mm;
    // Both files carry noise: the residual's per-axis deviation is sqrt(2) sigma.
    let combined = sigma * std::f64::consts::SQRT_2;
    let (transform, inliers) = if options.robust {
        let fit = register::robust(
            &in2,
            &in1,
            &RobustOptions {
                sigma_mm: combined,
                ..RobustOptions::default()
            },
        )
        .map_err(|e| CalibError::geometry(&files, e))?;
        (fit.transform, fit.inliers)
    } else {
        (
            register::horn(&in2, &in1).map_err(|e| CalibError::geometry(&files, e))?,
            vec![true; in1.len()],
        )
    };

    let residuals: Vec<PointResidual> = names
        .iter()
        .zip(in1.iter().zip(&in2))
        .zip(&inliers)
        .map(|((name, (p1, p2)), keep)| {
            let delta_mm = p1 - transform * p2;
            PointResidual {
                name: name.clone(),
                error_mm: delta_mm.norm(),
                delta_mm,
                outlier: !keep,
            }
        })
        .collect();
    let kept: Vec<f64> = residuals
        .iter()
        .filter(|r| !r.outlier)
        .map(|r| r.error_mm)
        .collect();
    let kept_points: Vec<Point3> = in1
        .iter()
        .zip(&inliers)
        .filter_map(|(p, keep)| keep.then_some(*p))
        .collect();
    let outliers: Vec<String> = residuals
        .iter()
        .filter(|r| r.outlier)
        .map(|r| r.name.clone())
        .collect();
    if !outliers.is_empty() {
        warnings.push(format!(
            "robust fit rejected {} of {} points: {}; re-measure them or find out why they moved",
            outliers.len(),
            residuals.len(),
            outliers.join(", ")
        ));
        if let Ok(d) = diagnose(&kept_points) {
            for w in d.warnings {
                let text = format!("after rejecting outliers: {w}");
                if !warnings.contains(&text) {
                    warnings.push(text);
                }
            }
        }
    }

    // Noise the residuals imply (3D FLE of the combined error -> per axis, per file).
    // Three points leave only 3 degrees of freedom: still an estimate, a rough one.
    let sigma_from_residuals_mm =
        fle_from_residuals(&kept).map(|fle| fle / 3f64.sqrt() / std::f64::consts::SQRT_2);
    let mut sigma_used_mm = sigma;
    if let Some(s) = sigma_from_residuals_mm
        && s > NOISE_RATIO_WARNING * sigma
    {
        warnings.push(format!(
            "the residuals imply {s:.4} mm of noise per axis on each point, {:.1} times the \
                 {sigma:.4} mm the instrument explains: the points were not the same physical \
                 points to tracker accuracy (robot-positioned, or a target moved), or the stated \
                 noise is too low; predictions below use {s:.4} mm",
            s / sigma
        ));
        sigma_used_mm = s;
    }
    let uncertainty =
        RegistrationUncertainty::isotropic(&kept_points, sigma_used_mm * std::f64::consts::SQRT_2)
            .map_err(|e| CalibError::geometry(&files, e))?;
    let centroid = geom::Point3::from(
        kept_points
            .iter()
            .fold(Vector3::zeros(), |a, p| a + p.coords)
            / kept_points.len().max(1) as f64,
    );
    let predicted_centroid_mm = uncertainty.rms_at(&centroid);
    let (workspace_worst_corner, predicted_workspace_worst_mm) =
        uncertainty.worst_in_box(&options.workspace.min, &options.workspace.max);
    if predicted_workspace_worst_mm > ACCURACY_BUDGET_MM {
        let c = workspace_worst_corner;
        warnings.push(format!(
            "predicted error at the far corner of the workspace ({:.0}, {:.0}, {:.0}) is \
             {predicted_workspace_worst_mm:.3} mm, over the {ACCURACY_BUDGET_MM} mm accuracy \
             budget: add common points that span the rail (both ends) and the working height",
            c.x, c.y, c.z
        ));
    }
    let (translation_sigma_mm, rotation_sigma_deg) = uncertainty.transform_sigmas();
    Ok(PairReport {
        base1_from_base2: transform,
        rms_mm: geom::fit::rms(&kept),
        max_mm: kept.iter().copied().fold(0.0, f64::max),
        residuals,
        sigma_used_mm,
        sigma_instrument_mm: sigma,
        sigma_from_residuals_mm,
        predicted_centroid_mm,
        predicted_workspace_worst_mm,
        workspace_worst_corner,
        workspace: options.workspace,
        translation_sigma_mm,
        rotation_sigma_deg,
        warnings,
        outliers,
    })
}
