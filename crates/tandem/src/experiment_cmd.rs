//! `tandem experiment ...`: the paper's experiments run on the twin, as a
//! cell would run them, scored against the twin's truth.

use std::path::PathBuf;

use clap::Subcommand;
use serde_json::json;
use sim::coincidence::{self, CoincidenceSpec, PAPER_MAX_MM, PAPER_MEAN_MM, Summary};
use sim::follow::{FollowMode, FollowReport, FollowSpec};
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
    /// The paper's cooperative-motion test: both robots move together 1 m
    /// along the panel, the slave driven every RSI cycle from the master's
    /// actual pose, its tool held coaxial to the master's; the follow error
    /// against the twin's truth beside the paper's 8.25 mm.
    Follow {
        /// Seed of the twin.
        #[arg(long, default_value_t = 2016)]
        seed: u64,
        /// The cell whose twin to run (default: the shipped twin cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Both controllers' RSI cycle in ms (4 or 12).
        #[arg(long = "cycle-ms", default_value_t = 4)]
        cycle_ms: u64,
        /// Mean of the network jitter added to every datagram (ms).
        #[arg(long = "jitter-ms", default_value_t = 0.0)]
        jitter_ms: f64,
        /// The chance that a datagram is lost, each way (0 to 1).
        #[arg(long, default_value_t = 0.0)]
        loss: f64,
        /// Path speed (mm/s).
        #[arg(long = "speed-mm-s", default_value_t = 100.0)]
        speed_mm_s: f64,
        /// The move's length along the panel (mm).
        #[arg(long = "length-mm", default_value_t = 1000.0)]
        length_mm: f64,
        /// Move the slave the paper's way instead: its own LIN, started
        /// when its command arrives.
        #[arg(long = "open-loop")]
        open_loop: bool,
        /// Run it through the real cell instead: a loopback cell server,
        /// two robot-sim processes in real time over RSI, the move by
        /// `runner::coordinated_lin`, the follow error as the simulated
        /// controllers report it (the twin cell's geometry and calibration).
        #[arg(long, conflicts_with_all = ["open_loop", "jitter_ms", "loss", "cycle_ms"])]
        live: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// The settings of `experiment follow` (and of `bench follow`'s rows).
pub(crate) fn follow_spec(
    cycle_ms: u64,
    jitter_ms: f64,
    loss: f64,
    speed_mm_s: f64,
    length_mm: f64,
    open_loop: bool,
    seed: u64,
) -> Result<FollowSpec, Failure> {
    let cycle = rsi::Cycle::from_ms(cycle_ms).ok_or_else(|| {
        Failure::input(format!("--cycle-ms {cycle_ms}: an RSI cycle is 4 or 12 ms"))
    })?;
    Ok(FollowSpec {
        mode: if open_loop {
            FollowMode::OpenLoop
        } else {
            FollowMode::Rsi
        },
        cycle,
        jitter_ms,
        loss,
        speed_mm_s,
        length_mm,
        seed,
        ..FollowSpec::default()
    })
}

/// The twin of the cell and its geometry with the calibration the cell
/// makes on it (a tracker session measured on the twin's robots).
pub(crate) fn calibrated_twin(
    seed: u64,
    config: Option<&std::path::Path>,
) -> Result<(Twin, cell::layout::CellGeometry, String), Failure> {
    let (config, _) = crate::config_cmd::cell_description(config)?;
    let mut twin = Twin::new(&config.layout, &TwinSpec::new(seed)).map_err(Failure::input)?;
    let dir =
        tempfile::tempdir().map_err(|e| Failure::other(format!("a temporary folder: {e}")))?;
    let (geometry, _, _) = crate::demo::calibrate_twin(&mut twin, &config, dir.path())?;
    Ok((twin, geometry, config.cell.name))
}

/// A follow report as JSON (the keys `experiment follow --json` documents).
pub(crate) fn follow_json(r: &FollowReport) -> serde_json::Value {
    let mm = |m: &coincidence::MeanMax| json!({"mean": m.mean, "max": m.max});
    json!({
        "mode": r.mode,
        "cycle_ms": r.cycle_ms,
        "speed_mm_s": r.speed_mm_s,
        "length_mm": r.length_mm,
        "jitter_ms": r.jitter_ms,
        "loss": r.loss,
        "hole": r.hole,
        "follow_error_mm": mm(&r.follow_error_mm),
        "follow_error_deg": mm(&r.follow_error_deg),
        "dynamic_error_mm": mm(&r.dynamic_error_mm),
        "dynamic_worst_s": r.dynamic_worst_s,
        "static_error_mm": mm(&r.static_error_mm),
        "coaxiality_mm": mm(&r.coaxiality_mm),
        "rest_coaxiality_mm": r.rest_coaxiality_mm,
        "samples": r.samples,
        "move_s": r.move_s,
        "late": r.late,
        "stopped": r.stopped,
        "corrector": r.follow.as_ref().map(crate::follow_cmd::corrector_json),
        "paper_max_mm": sim::follow::PAPER_MAX_MM,
    })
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
        ExperimentCommand::Follow {
            seed,
            config,
            cycle_ms,
            jitter_ms,
            loss,
            speed_mm_s,
            length_mm,
            open_loop,
            live,
            json,
        } => {
            if live {
                return crate::follow_live::run(
                    seed,
                    config.as_deref(),
                    length_mm,
                    speed_mm_s,
                    json,
                );
            }
            let spec = follow_spec(
                cycle_ms, jitter_ms, loss, speed_mm_s, length_mm, open_loop, seed,
            )?;
            follow_cmd(seed, config.as_deref(), &spec, json)
        }
    }
}

/// The goal of the follow error at 4 ms with RSI (mm).
pub(crate) const FOLLOW_GOAL_MM: f64 = 0.5;

fn follow_cmd(
    seed: u64,
    config: Option<&std::path::Path>,
    spec: &FollowSpec,
    json: bool,
) -> Result<(), Failure> {
    let (mut twin, geometry, cell_name) = calibrated_twin(seed, config)?;
    let r = sim::follow::run(&mut twin, &geometry, spec).map_err(Failure::input)?;
    if json {
        let mut out = follow_json(&r);
        out["seed"] = json!(seed);
        out["cell"] = json!(cell_name);
        outln!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
        return Ok(());
    }
    let how = match r.mode {
        FollowMode::Rsi => format!(
            "the slave driven over RSI every {} ms from the master's actual pose",
            r.cycle_ms
        ),
        FollowMode::OpenLoop => format!(
            "the slave on its own LIN, started when its command arrives ({} ms cycle)",
            r.cycle_ms
        ),
    };
    outln!(
        "Cooperative-motion test on the twin of {cell_name:?}, seed {seed}: both robots {:.0} mm along the panel at {:.0} mm/s past hole {}, {how}, network jitter {} ms, {} % of datagrams lost",
        r.length_mm,
        r.speed_mm_s,
        r.hole,
        r.jitter_ms,
        r.loss * 100.0
    );
    let mm = |m: &coincidence::MeanMax| format!("{:.3} / {:.3}", m.mean, m.max);
    outln!("  {:<44} {:>15}", "", "mean / max");
    outln!("  {:<44} {:>15} mm", "follow error", mm(&r.follow_error_mm));
    outln!(
        "  {:<44} {:>15} mm (worst {:.2} s into the move)",
        "  of it the motion's (delays, servo, sway)",
        mm(&r.dynamic_error_mm),
        r.dynamic_worst_s
    );
    outln!(
        "  {:<44} {:>15} mm",
        "  of it the kinematic errors along the path",
        mm(&r.static_error_mm)
    );
    outln!(
        "  {:<44} {:>15} deg",
        "tool axis turned",
        mm(&r.follow_error_deg)
    );
    outln!(
        "  {:<44} {:>15} mm (at rest before: {:.3} mm)",
        "coaxiality, absolute",
        mm(&r.coaxiality_mm),
        r.rest_coaxiality_mm
    );
    outln!(
        "  {:<44} {:>15} mm",
        "the paper's largest follow error",
        format!("{:.3}", sim::follow::PAPER_MAX_MM)
    );
    outln!(
        "  late answers: robot 1 {}, robot 2 {}; {} samples over {:.2} s of move and 0.3 s settling",
        r.late[0],
        r.late[1],
        r.samples,
        r.move_s
    );
    if let Some(f) = r.follow {
        outln!(
            "  corrector: {} corrections, {} held, {} clamped, longest extrapolation {:.1} ms",
            f.corrections,
            f.held,
            f.clamped,
            f.max_extrapolation_s * 1000.0
        );
    }
    if let Some(why) = &r.stopped {
        outln!("  STOPPED: {why}");
    }
    if r.mode == FollowMode::Rsi && r.cycle_ms == 4 {
        let met = r.stopped.is_none() && r.follow_error_mm.max <= FOLLOW_GOAL_MM;
        outln!(
            "  goal (RSI at 4 ms, max {FOLLOW_GOAL_MM} mm or less): {}",
            if met { "met" } else { "missed" }
        );
    }
    outln!(
        "  follow error: the slave's true tool point from where it stood relative to the master's true tool frame at rest; the twin leaves out the controllers' own path deviation beyond the servo lag, vibration modes but one per robot, and the robots' repeatability along the path"
    );
    Ok(())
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
