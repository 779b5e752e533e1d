//! The transform between the two robots' base frames from common points
//! measured in both (`base1_from_base2`), with residuals, a robust mode, the
//! predicted error across the cell and warnings that say what to measure.
//!
//! The predicted error is first-order propagation ([`geom::uncertainty`]) of
//! two independent sources: the common points' noise through the fit, and,
//! when the points reached the fit through estimated base frames (the
//! paper's chain: tracker frame, then `calib base`'s frame), each base
//! frame's covariance ([`crate::base::BaseReport::covariance`]), which moves
//! every point of its set rigidly and so the fitted transform with it. The
//! points' noise is the instrument's stated figure unless a chi-squared test
//! ([`crate::noise`]) says the residuals exceed it (then the residuals', with
//! a warning): a prediction should never look better than the data.
//! This module owns the workflow; it reads no files.

use geom::diagnose::diagnose;
use geom::register::{self, RobustOptions};
use geom::uncertainty::{ChainUncertainty, FrameUncertainty, RegistrationUncertainty};
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix6};

use crate::CalibError;
use crate::matching::match_by_name;
use crate::noise::NoiseTest;
use crate::tracker::TrackerPoint;

/// The share of the part accuracy budget usually given to automation (mm).
pub const ACCURACY_BUDGET_MM: f64 = 0.25;

/// `mm` as text for a comparison with the budget: three decimals, or as many
/// more (up to six) as it takes for the printed figure to fall on the same
/// side of [`ACCURACY_BUDGET_MM`] as the value (0.2504 mm prints as
/// `0.2504`, not as a `0.250` that would read as within it).
pub fn mm_against_budget(mm: f64) -> String {
    let over = mm > ACCURACY_BUDGET_MM;
    (3..=6)
        .map(|d| format!("{mm:.d$}"))
        .find(|t| {
            t.parse::<f64>()
                .is_ok_and(|p| (p > ACCURACY_BUDGET_MM) == over)
        })
        .unwrap_or_else(|| format!("{mm}"))
}
/// Rail travel of the twin cell's robots, KR 500 on a 30 m seventh axis (mm).
pub const CELL_RAIL_TRAVEL_MM: (f64, f64) = (0.0, 30_000.0);
/// Rail position of the twin cell's calibration station: mid-rail (mm).
pub const CELL_STATION_E1_MM: f64 = 15_000.0;

/// An axis-aligned box in BASE1 (mm) over which the worst predicted error is reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Lower corner.
    pub min: Point3,
    /// Upper corner.
    pub max: Point3,
}

impl Workspace {
    /// The cell's rails seen from BASE1 at the calibration station: along
    /// BASE1's Y (the rail's direction, as in the twin cell) from the rail's
    /// start to its end measured from the station, both ways; across, X from
    /// -1 m to 5 m (the other robot about 4 m away, as in the paper's cell);
    /// the working height 0-3 m.
    pub fn along_rail(travel_mm: (f64, f64), station_e1_mm: f64) -> Workspace {
        Workspace {
            min: Point3::new(-1000.0, travel_mm.0 - station_e1_mm, 0.0),
            max: Point3::new(5000.0, travel_mm.1 - station_e1_mm, 3000.0),
        }
    }
}

impl Default for Workspace {
    /// The twin cell's 30 m rails seen from its calibration station at
    /// mid-rail: [`Workspace::along_rail`] of [`CELL_RAIL_TRAVEL_MM`] and
    /// [`CELL_STATION_E1_MM`], Y from -15 m to +15 m.
    fn default() -> Self {
        Workspace::along_rail(CELL_RAIL_TRAVEL_MM, CELL_STATION_E1_MM)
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
    /// Covariance of `[dt (mm); dw (rad)]` of the estimated BASE1 and BASE2
    /// frames the points were expressed through
    /// ([`crate::base::BaseReport::covariance`]); `None` for points given in
    /// a base frame directly, whose frame's error the prediction then
    /// cannot include.
    pub base_covariances: [Option<Matrix6<f64>>; 2],
}

impl Default for PairOptions {
    fn default() -> Self {
        PairOptions {
            robust: false,
            point_sigma_mm: crate::instrument::TrackerModel::at500()
                .isotropic_sigma_mm(crate::instrument::DEFAULT_RANGE_M),
            workspace: Workspace::default(),
            base_covariances: [None, None],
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
    /// Per-axis point noise the residuals imply (mm).
    pub sigma_from_residuals_mm: Option<f64>,
    /// The chi-squared test that chose `sigma_used_mm` (`None` with no
    /// residual degrees of freedom).
    pub noise_test: Option<NoiseTest>,
    /// Predicted RMS error at the common points' centroid (mm): the points'
    /// noise and the base frames' together.
    pub predicted_centroid_mm: f64,
    /// Predicted RMS error at the worst corner of the workspace (mm), likewise.
    pub predicted_workspace_worst_mm: f64,
    /// The base frames' share of the prediction at the centroid and at the
    /// worst corner (mm RMS; the points' share is the rest in quadrature).
    pub predicted_from_bases_mm: [f64; 2],
    /// Which base frames' covariances are in the prediction (BASE1, BASE2).
    pub bases_included: [bool; 2],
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

    // Noise the residuals imply: both files carry it, so each residual
    // component has variance 2 sigma^2; 3n - 6 degrees of freedom.
    let sum_sq: f64 = kept.iter().map(|r| r * r).sum();
    let noise_test = NoiseTest::new(
        sum_sq / 2.0,
        (3 * kept_points.len()).saturating_sub(6),
        sigma,
    );
    let sigma_from_residuals_mm = noise_test.map(|t| t.from_residuals_mm);
    let mut sigma_used_mm = sigma;
    if let Some(t) = noise_test
        && t.exceeds()
    {
        let s = t.from_residuals_mm;
        warnings.push(format!(
            "the residuals imply {s:.4} mm of noise per axis on each point, {:.2} times the \
             {sigma:.4} mm the instrument explains (chi-squared {:.1} on {} degrees of freedom, \
             over its 95 % quantile {:.1}): the points were not the same physical points to \
             tracker accuracy (robot-positioned, or a target moved), or the stated noise is too \
             low; predictions below use {s:.4} mm",
            s / sigma,
            t.chi_squared,
            t.dof,
            t.quantile
        ));
        sigma_used_mm = s;
    }
    let registration =
        RegistrationUncertainty::isotropic(&kept_points, sigma_used_mm * std::f64::consts::SQRT_2)
            .map_err(|e| CalibError::geometry(&files, e))?;
    // BASE1's error moves BASE1's points (a = f = BASE1); BASE2's moves
    // BASE2's, seen in BASE1 through the fitted transform.
    let [c1, c2] = options.base_covariances;
    let frames: Vec<FrameUncertainty> = [(c1, Isometry3::identity()), (c2, transform)]
        .into_iter()
        .filter_map(|(c, a_from_f)| {
            c.map(|covariance| FrameUncertainty {
                a_from_f,
                covariance,
            })
        })
        .collect();
    let uncertainty = ChainUncertainty {
        registration,
        frames,
    };
    let centroid = geom::Point3::from(
        kept_points
            .iter()
            .fold(Vector3::zeros(), |a, p| a + p.coords)
            / kept_points.len().max(1) as f64,
    );
    let predicted_centroid_mm = uncertainty.rms_at(&centroid);
    let (workspace_worst_corner, predicted_workspace_worst_mm) =
        uncertainty.worst_in_box(&options.workspace.min, &options.workspace.max);
    let predicted_from_bases_mm = [
        uncertainty.frames_rms_at(&centroid),
        uncertainty.frames_rms_at(&workspace_worst_corner),
    ];
    if predicted_workspace_worst_mm > ACCURACY_BUDGET_MM {
        let c = workspace_worst_corner;
        let bases = if c1.is_some() || c2.is_some() {
            format!(
                " ({:.3} mm of it from the base frames: measure them over a wider A1 arc and \
                 more circle points)",
                predicted_from_bases_mm[1]
            )
        } else {
            String::new()
        };
        warnings.push(format!(
            "predicted error at the far corner of the workspace ({:.0}, {:.0}, {:.0}) is \
             {} mm, over the {ACCURACY_BUDGET_MM} mm accuracy \
             budget{bases}: add common points that span the rail (both ends) and the working \
             height",
            c.x,
            c.y,
            c.z,
            mm_against_budget(predicted_workspace_worst_mm)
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
        noise_test,
        predicted_centroid_mm,
        predicted_workspace_worst_mm,
        predicted_from_bases_mm,
        bases_included: [c1.is_some(), c2.is_some()],
        workspace_worst_corner,
        workspace: options.workspace,
        translation_sigma_mm,
        rotation_sigma_deg,
        warnings,
        outliers,
    })
}
