//! `tandem plan` and `tandem journal`: the upper planning layer's programs,
//! plans and hole journal on the command line.

use std::path::PathBuf;

use cell::plan::{PlanOptions, plan, plan_json, plan_text};
use cell::program;
use clap::Args;

use crate::Failure;

/// `tandem plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// The hole program (CSV, CATIA Fastening neutral text or JSON; by extension or content).
    #[arg(long)]
    program: PathBuf,
    /// The cell config whose layout and end effector to plan in (default:
    /// the shipped twin cell, `tandem config twin`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Plans a program in a cell's geometry and prints the plan.
pub fn plan_cmd(args: PlanArgs) -> Result<(), Failure> {
    let (config, _) = crate::config_cmd::cell_description(args.config.as_deref())?;
    let program = program::read(&args.program).map_err(Failure::input)?;
    let layout = config.layout;
    let p = plan(&program, &layout, &PlanOptions::default()).map_err(Failure::input)?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&plan_json(&p)).unwrap_or_default()
        );
    } else {
        out!("{}", plan_text(&p));
    }
    Ok(())
}

/// `tandem journal`.
#[derive(Debug, Args)]
pub struct JournalArgs {
    /// The journal (SQLite file).
    #[arg(long)]
    db: PathBuf,
    /// Print JSON (an array of per-hole objects).
    #[arg(long, conflicts_with = "csv")]
    json: bool,
    /// Print CSV.
    #[arg(long)]
    csv: bool,
    /// Print the event log (operator commands, accepted and refused) instead
    /// of the holes, one line per event: time, kind, JSON detail.
    #[arg(long, conflicts_with_all = ["json", "csv"])]
    events: bool,
}

/// Prints a hole journal.
pub fn journal_cmd(args: JournalArgs) -> Result<(), Failure> {
    use journal::{Journal, to_csv};
    if !args.db.is_file() {
        return Err(Failure::input(format!(
            "{}: no such journal",
            args.db.display()
        )));
    }
    let j = Journal::open_for_reading(&args.db).map_err(Failure::input)?;
    if args.events {
        for (at, kind, detail) in j.events().map_err(Failure::input)? {
            outln!("{at}\t{kind}\t{detail}");
        }
        return Ok(());
    }
    let holes = j.holes().map_err(Failure::input)?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&holes).unwrap_or_default()
        );
    } else if args.csv {
        out!("{}", to_csv(&holes));
    } else {
        outln!(
            "{:<16} {:<17} {:>6} {:>11} {:<24}",
            "hole",
            "state",
            "master",
            "drill_count",
            "result"
        );
        for h in &holes {
            outln!(
                "{:<16} {:<17} {:>6} {:>11} {:<24}",
                h.id,
                h.state.to_string(),
                h.master,
                h.drill_count,
                h.result.clone().unwrap_or_default()
            );
        }
        outln!("{} holes", holes.len());
    }
    Ok(())
}
