//! `tandem config twin`, and the cell description `demo`, `plan` and
//! `sim tracker-session` read: a cell config file given with `--config`, or
//! the shipped twin cell (`data/cell/twin.toml`, compiled in).

use std::path::{Path, PathBuf};

use cellconfig::CellConfig;
use clap::Subcommand;

use crate::Failure;

/// `tandem config`.
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the twin cell's description (`data/cell/twin.toml`), the one
    /// `tandem demo` uses without `--config`: a start for a cell of one's own.
    Twin,
}

/// Runs `tandem config`.
pub fn config_cmd(c: ConfigCommand) -> Result<(), Failure> {
    match c {
        ConfigCommand::Twin => out!("{}", sim::twin::TWIN_CELL_TOML),
    }
    Ok(())
}

/// Where the built-in twin cell says it comes from, in messages.
pub const TWIN_CELL_PATH: &str = "data/cell/twin.toml";

/// The cell description at `path`, or the shipped twin cell; with its text
/// (a demo journal keeps it, so that a resume works on the same cell).
pub fn cell_description(path: Option<&Path>) -> Result<(CellConfig, String), Failure> {
    let (text, path) = match path {
        Some(p) => {
            let text = CellConfig::read_text(p).map_err(Failure::input)?;
            (text, p.to_path_buf())
        }
        None => (
            sim::twin::TWIN_CELL_TOML.to_string(),
            PathBuf::from(TWIN_CELL_PATH),
        ),
    };
    let config = CellConfig::parse(&text, &path).map_err(Failure::input)?;
    Ok((config, text))
}
