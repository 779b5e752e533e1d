//! `tandem plan`: the upper planning layer's programs and plans on the
//! command line.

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
    // The datum holes are measured at referencing, never drilled: the
    // sequence leaves them out, and says how many.
    let datum = program.reference_holes().count();
    if args.json {
        let mut v = plan_json(&p);
        v["datum_holes_left_out"] = datum.into();
        outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        out!("{}", plan_text(&p));
        outln!(
            "datum holes: {datum} left out of the sequence (measured at referencing, not drilled)"
        );
    }
    Ok(())
}
