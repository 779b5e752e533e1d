//! Renders sample charts for eyeballing the layout.
//!
//! `cargo run -p plot --example sample [OUT_DIR] [CATEGORIES]` writes
//! `plot-sample-bar.png` and `plot-sample-line.png` to `OUT_DIR`
//! (default: the system temp directory).

use std::path::PathBuf;

use plot::{BarSeries, Limit, LineSeries};

fn main() -> Result<(), plot::PlotError> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().map_or_else(std::env::temp_dir, PathBuf::from);
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(12);

    let categories: Vec<String> = (0..n).map(|i| format!("hole H{:03}", i + 1)).collect();
    let before: Vec<f64> = (0..n)
        .map(|i| 0.35 + 0.25 * ((i as f64) * 0.7).sin())
        .collect();
    let after: Vec<f64> = (0..n)
        .map(|i| 0.06 + 0.04 * ((i as f64) * 1.3).cos() - if i % 7 == 3 { 0.15 } else { 0.0 })
        .collect();
    let bar = dir.join("plot-sample-bar.png");
    plot::bar_chart(
        &bar,
        "Hole position error before and after calibration",
        "position error [mm]",
        &categories,
        &[
            BarSeries {
                label: "before calibration",
                values: &before,
            },
            BarSeries {
                label: "after calibration",
                values: &after,
            },
        ],
        &[
            Limit {
                label: "tolerance +0.20 mm",
                value: 0.2,
            },
            Limit {
                label: "tolerance -0.10 mm",
                value: -0.1,
            },
        ],
    )?;

    let cost: Vec<(f64, f64)> = (0..25)
        .map(|i| (i as f64, 4.0 * (-(i as f64) / 4.0).exp() + 0.05))
        .collect();
    let step: Vec<(f64, f64)> = (0..25)
        .map(|i| (i as f64, 2.5 * (-(i as f64) / 3.0).exp()))
        .collect();
    let line = dir.join("plot-sample-line.png");
    plot::line_chart(
        &line,
        "Solver convergence",
        "iteration",
        "value",
        &[
            LineSeries {
                label: "cost [mm²]",
                points: &cost,
            },
            LineSeries {
                label: "step norm [mm]",
                points: &step,
            },
        ],
        &[Limit {
            label: "stop threshold",
            value: 0.1,
        }],
    )?;
    println!("wrote {} and {}", bar.display(), line.display());
    Ok(())
}
