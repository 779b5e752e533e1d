//! `tandem bench ...`: benchmarks that print measured figures as tables.

use calib::montecarlo::{self, AccuracyRow};
use clap::Subcommand;

use crate::Failure;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Prediction honesty (Monte Carlo) and registration speed.
    Calib {
        /// Monte Carlo trials per point set.
        #[arg(long, default_value_t = 10_000)]
        trials: usize,
        /// Point pairs for the timing.
        #[arg(long, default_value_t = 1_000_000)]
        pairs: usize,
        /// Timing repetitions (the median is reported).
        #[arg(long, default_value_t = 5)]
        repetitions: usize,
        /// Seed.
        #[arg(long, default_value_t = 2016)]
        seed: u64,
    },
}

/// Runs a benchmark.
pub fn run(cmd: BenchCommand) -> Result<(), Failure> {
    match cmd {
        BenchCommand::Calib {
            trials,
            pairs,
            repetitions,
            seed,
        } => {
            if trials == 0 || pairs < 3 || repetitions == 0 {
                return Err(Failure::input(
                    "--trials and --repetitions must be at least 1 and --pairs at least 3",
                ));
            }
            let [s1, s2] = montecarlo::stations();
            outln!(
                "Registration error: Monte Carlo, {trials} trials per set, tracker noise (AT500 MPE read as 2 sigma)"
            );
            outln!(
                "  both point sets noisy, measured from stations ({:.0}, {:.0}, {:.0}) and ({:.0}, {:.0}, {:.0}) mm in BASE1",
                s1.x,
                s1.y,
                s1.z,
                s2.x,
                s2.y,
                s2.z
            );
            outln!(
                "  {:<26} {:>3} {:<20} {:>10} {:>13} {:>13} {:>13} {:>7}",
                "point set",
                "n",
                "target",
                "dist m",
                "measured mm",
                "predicted mm",
                "Fitzpatr. mm",
                "ratio"
            );
            let mut rows: Vec<AccuracyRow> = Vec::new();
            rows.extend(
                montecarlo::accuracy(
                    "paper Table 1 (coplanar)",
                    &montecarlo::paper_points(),
                    trials,
                    seed,
                )
                .map_err(Failure::other)?,
            );
            rows.extend(
                montecarlo::accuracy(
                    "12 spread, 4 x 3 x 1.8 m",
                    &montecarlo::spread_points(),
                    trials,
                    seed + 1,
                )
                .map_err(Failure::other)?,
            );
            for r in &rows {
                outln!(
                    "  {:<26} {:>3} {:<20} {:>10.1} {:>13.4} {:>13.4} {:>13.4} {:>7.3}",
                    r.set,
                    r.points,
                    r.target,
                    r.distance_mm / 1000.0,
                    r.measured_rms_mm,
                    r.predicted_rms_mm,
                    r.fitzpatrick_rms_mm,
                    r.ratio()
                );
            }
            outln!(
                "  ratio = measured / predicted (first-order propagation of each point's covariance)"
            );
            outln!();
            outln!(
                "Registration time, {pairs} point pairs, median of {repetitions} (input checks included)"
            );
            outln!("  {:<20} {:>12} {:>12}", "method", "median ms", "min ms");
            for t in montecarlo::timing(pairs, repetitions, seed).map_err(Failure::other)? {
                outln!(
                    "  {:<20} {:>12.2} {:>12.2}",
                    t.method,
                    t.median_ms,
                    t.min_ms
                );
            }
        }
    }
    Ok(())
}
