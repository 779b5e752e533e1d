//! Turning reports into the charts `--plot FILE.png` draws.

use std::path::Path;

use calib::base::BaseReport;
use calib::pair::PairReport;
use calib::rail::RailReport;
use calib::validate::ValidateReport;
use plot::{BarSeries, Limit, LineSeries, bar_chart, line_chart};

use crate::Failure;

fn fail(path: &Path, e: plot::PlotError) -> Failure {
    Failure::other(format!("{}: cannot draw the plot: {e}", path.display()))
}

/// Residuals of the common points, per axis and as a distance.
pub fn pair(path: &Path, r: &PairReport) -> Result<(), Failure> {
    let names: Vec<String> = r
        .residuals
        .iter()
        .map(|p| {
            if p.outlier {
                format!("{} (outlier)", p.name)
            } else {
                p.name.clone()
            }
        })
        .collect();
    let dx: Vec<f64> = r.residuals.iter().map(|p| p.delta_mm.x).collect();
    let dy: Vec<f64> = r.residuals.iter().map(|p| p.delta_mm.y).collect();
    let dz: Vec<f64> = r.residuals.iter().map(|p| p.delta_mm.z).collect();
    let d: Vec<f64> = r.residuals.iter().map(|p| p.error_mm).collect();
    bar_chart(
        path,
        "Common-point residuals after the pair fit (BASE1 axes)",
        "residual (mm)",
        &names,
        &[
            BarSeries {
                label: "dx",
                values: &dx,
            },
            BarSeries {
                label: "dy",
                values: &dy,
            },
            BarSeries {
                label: "dz",
                values: &dz,
            },
            BarSeries {
                label: "|d|",
                values: &d,
            },
        ],
        &[Limit {
            label: "RMS",
            value: r.rms_mm,
        }],
    )
    .map_err(|e| fail(path, e))
}

/// Coincidence errors, as the paper's Fig. 7 (sum of axes) and as distances.
pub fn validate(path: &Path, r: &ValidateReport) -> Result<(), Failure> {
    let names: Vec<String> = r
        .points
        .iter()
        .map(|p| {
            if p.cycle > 1 {
                format!("{}#{}", p.name, p.cycle)
            } else {
                p.name.clone()
            }
        })
        .collect();
    let sum: Vec<f64> = r.points.iter().map(|p| p.sum_abs_mm).collect();
    let dist: Vec<f64> = r.points.iter().map(|p| p.distance_mm).collect();
    bar_chart(
        path,
        "Coincidence error: robot 1 against robot 2 mapped into BASE1",
        "error (mm)",
        &names,
        &[
            BarSeries {
                label: "|dx|+|dy|+|dz|",
                values: &sum,
            },
            BarSeries {
                label: "distance",
                values: &dist,
            },
        ],
        &[
            Limit {
                label: "mean sum",
                value: r.mean_sum_abs_mm,
            },
            Limit {
                label: "paper: max sum 0.144 mm",
                value: 0.144,
            },
        ],
    )
    .map_err(|e| fail(path, e))
}

/// Straightness profile of the rail.
pub fn rail(path: &Path, r: &RailReport) -> Result<(), Failure> {
    let v: Vec<(f64, f64)> = r
        .points
        .iter()
        .map(|p| (p.along_mm / 1000.0, p.vertical_mm))
        .collect();
    let l: Vec<(f64, f64)> = r
        .points
        .iter()
        .map(|p| (p.along_mm / 1000.0, p.lateral_mm))
        .collect();
    line_chart(
        path,
        "Rail straightness: deviation from the fitted axis",
        "travel (m)",
        "deviation (mm)",
        &[
            LineSeries {
                label: "vertical",
                points: &v,
            },
            LineSeries {
                label: "lateral",
                points: &l,
            },
        ],
        &[],
    )
    .map_err(|e| fail(path, e))
}

/// Plane and circle residuals of a base-frame measurement.
pub fn base(path: &Path, r: &BaseReport, plane: &[f64], circle: &[f64]) -> Result<(), Failure> {
    let p: Vec<(f64, f64)> = plane
        .iter()
        .enumerate()
        .map(|(i, v)| (i as f64 + 1.0, *v))
        .collect();
    let c: Vec<(f64, f64)> = circle
        .iter()
        .enumerate()
        .map(|(i, v)| (i as f64 + 1.0, *v))
        .collect();
    let title = format!(
        "Base frame fit: plane RMS {:.4} mm, A1 circle RMS {:.4} mm over {:.0} deg",
        r.plane_rms_mm, r.circle_rms_mm, r.arc_deg
    );
    line_chart(
        path,
        &title,
        "point (file order)",
        "residual (mm)",
        &[
            LineSeries {
                label: "plane: distance from plane",
                points: &p,
            },
            LineSeries {
                label: "A1 circle: radial residual",
                points: &c,
            },
        ],
        &[],
    )
    .map_err(|e| fail(path, e))
}
