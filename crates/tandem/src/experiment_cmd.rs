//! `tandem experiment ...`: the paper's experiments run on the twin, as a
//! cell would run them, scored against the twin's truth.

use std::path::PathBuf;

use clap::Subcommand;
use serde_json::json;
use sim::coincidence::{self, CoincidenceSpec, PAPER_MAX_MM, PAPER_MEAN_MM, Summary};
use sim::twin::{Twin, TwinSpec};

use crate::Failure;

/// Experiments.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// The paper's coincidence test (Fig. 7): both robots to 30 common
    /// points through the calibration, first positioning, each corrected
    /// once by its tracker's measurement, second positioning.
    Coincidence {
        /// Seed of the twin (the one `tandem demo --seed` drills with).
        #[arg(long, default_value_t = 2016)]
        seed: u64,
        /// The cell whose twin to run (default: the shipped twin cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Correct each robot straight from its first position (a small
        /// move) instead of approaching the corrected point from home as
        /// the first positioning approached its point.
        #[arg(long)]
        direct: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Runs an experiment.
pub fn run(cmd: ExperimentCommand) -> Result<(), Failure> {
    match cmd {
        ExperimentCommand::Coincidence {
            seed,
            config,
            direct,
            json,
        } => coincidence_cmd(seed, config.as_deref(), direct, json),
    }
}

fn coincidence_cmd(
    seed: u64,
    config: Option<&std::path::Path>,
    direct: bool,
    json: bool,
) -> Result<(), Failure> {
    let (config, _) = crate::config_cmd::cell_description(config)?;
    let mut twin = Twin::new(&config.layout, &TwinSpec::new(seed)).map_err(Failure::input)?;
    let dir =
        tempfile::tempdir().map_err(|e| Failure::other(format!("a temporary folder: {e}")))?;
    let (geometry, _, calibration) = crate::demo::calibrate_twin(&mut twin, &config, dir.path())?;
    let trackers =
        coincidence::estimated_tracker_from_base(&calibration).map_err(Failure::input)?;
    let spec = CoincidenceSpec {
        reapproach: !direct,
        ..CoincidenceSpec::default()
    };
    let report =
        coincidence::run(&mut twin, &geometry, &trackers, &spec).map_err(Failure::other)?;
    let summary = |s: &Summary| {
        json!({
            "sum_of_axes_mm": s.sum_of_axes_mm,
            "distance_mm": s.distance_mm,
            "measured_sum_of_axes_mm": s.measured_sum_of_axes_mm,
            "measured_distance_mm": s.measured_distance_mm,
            "robot1_error_mm": s.robot1_error_mm,
            "robot2_error_mm": s.robot2_error_mm,
        })
    };
    if json {
        let out = json!({
            "seed": seed,
            "second_approach": if direct { "direct" } else { "from home" },
            "cell": config.cell.name,
            "points": report.results.len(),
            "first": summary(&report.first),
            "second": summary(&report.second),
            "paper": {"max_mm": PAPER_MAX_MM, "mean_mm": PAPER_MEAN_MM},
            "duration_s": report.duration_s,
            "results": report.results,
        });
        outln!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
        return Ok(());
    }
    outln!(
        "Coincidence test (the paper's Fig. 7) on the twin of {:?}, seed {seed}: {} positionings of both robots at 30 points",
        config.cell.name,
        report.results.len()
    );
    outln!(
        "  {:<30} {:>17} {:>17} {:>17} {:>17}",
        "mean / max, mm",
        "sum of axes",
        "distance",
        "measured sum",
        "measured dist."
    );
    let mm = |m: &coincidence::MeanMax| format!("{:.3} / {:.3}", m.mean, m.max);
    for (name, s) in [
        ("first positioning", &report.first),
        (
            if direct {
                "second (corrected, direct)"
            } else {
                "second (corrected, from home)"
            },
            &report.second,
        ),
    ] {
        outln!(
            "  {:<30} {:>17} {:>17} {:>17} {:>17}",
            name,
            mm(&s.sum_of_axes_mm),
            mm(&s.distance_mm),
            mm(&s.measured_sum_of_axes_mm),
            mm(&s.measured_distance_mm)
        );
    }
    outln!(
        "  {:<30} {:>17}",
        "the paper (second)",
        format!("{PAPER_MEAN_MM:.3} / {PAPER_MAX_MM:.3}")
    );
    outln!(
        "  each robot's true error, mean / max mm: first {} and {}, second {} and {}",
        mm(&report.first.robot1_error_mm),
        mm(&report.first.robot2_error_mm),
        mm(&report.second.robot1_error_mm),
        mm(&report.second.robot2_error_mm)
    );
    outln!(
        "  sum of axes: |dx| + |dy| + |dz| of the two true flange points (BASE1 axes); measured: as the trackers saw them, through the calibration"
    );
    Ok(())
}
