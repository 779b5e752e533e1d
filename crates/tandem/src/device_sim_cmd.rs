//! `tandem device-sim`: the cell's fieldbus devices (pressure feet, spindles,
//! lasers, line scanners, EMR guns, tool magazine, fastener feeder) as the
//! digital twin behind a Modbus TCP server, with the register map the Modbus
//! backend uses (the block rule, or a cell config's per-signal map), so that
//! a cell configured with `backend = "modbus"` runs against no hardware.
//! Also `tandem modbus-map`, which prints a cell's register map.

use std::net::SocketAddr;
use std::path::PathBuf;

use cellconfig::{CellConfig, DeviceBackend};
use clap::{Args, ValueEnum};
use devices::{ByteOrder, cell_layout};
use devices_modbus::map::{RegisterMap, markdown, packed, toml};
use devices_modbus::{ModbusConfig, register_map_markdown};
use devices_sim::modbus::{ModbusSim, SimClock};
use devices_sim::{SimBus, SimConfig};

use crate::Failure;

/// How fast the simulated devices work.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SpeedArg {
    /// Every operation completes in the poll that starts it; each poll is one
    /// simulator cycle (for tests and quick runs).
    Instant,
    /// Plausible durations on the wall clock: a clamp settles in about half
    /// a second, a drill stroke takes depth over feed, however often the
    /// controller polls.
    Real,
}

/// `tandem device-sim`.
#[derive(Debug, Args)]
pub struct DeviceSimArgs {
    /// Where to serve Modbus TCP, HOST:PORT (port 0 picks a free port; the
    /// address is printed on stderr as `device-sim: Modbus TCP on ADDR`).
    /// Default: the config's `devices.modbus.address` with `--config`,
    /// otherwise 127.0.0.1:1502.
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Serve the register map of this cell config's `[devices.modbus]`
    /// (its per-signal map, or its block starts).
    #[arg(long, conflicts_with_all = ["output_start", "input_start"])]
    config: Option<PathBuf>,
    /// Seed of the simulated devices' noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How fast the devices work.
    #[arg(long, value_enum, default_value_t = SpeedArg::Real)]
    speed: SpeedArg,
    /// First holding register of the outputs (the cell config's
    /// `devices.modbus.output_start`).
    #[arg(long = "output-start", default_value_t = 0)]
    output_start: u16,
    /// First input register of the inputs (the cell config's
    /// `devices.modbus.input_start`).
    #[arg(long = "input-start", default_value_t = 0)]
    input_start: u16,
}

/// The simulated devices standing on a flat skin square to the tool at the
/// cell's approach standoff: the lasers read their setback plus the
/// standoff, the scanner a hole on the tool axis (no robot or panel behind
/// them, no twin feeding them). `tandem device-sim` and `tandem run` on the
/// in-process `sim` backend.
pub fn on_flat_skin(config: SimConfig, ee: &cell::layout::EndEffectorGeometry) -> SimConfig {
    SimConfig {
        laser_mm: [ee.lasers_in_tool.map(|p| -p.x + ee.approach_standoff_mm); 2],
        ..config
    }
}

/// Runs `tandem device-sim`: serves until killed.
pub fn device_sim(args: DeviceSimArgs) -> Result<(), Failure> {
    let layout = cell_layout()
        .map_err(Failure::other)?
        .with_byte_order(ByteOrder::Big);
    let (config, clock) = match args.speed {
        SpeedArg::Instant => (SimConfig::instant(), SimClock::PerPoll),
        SpeedArg::Real => (SimConfig::default(), SimClock::Wall),
    };
    let (cell, _) = crate::config_cmd::cell_description(args.config.as_deref())?;
    let config = on_flat_skin(config, &cell.layout.end_effector);
    let bus = SimBus::new(&layout, config, args.seed).map_err(Failure::other)?;
    let (map, what) = match &args.config {
        Some(path) => (cell_modbus(&cell)?, format!("--config {}", path.display())),
        None => (
            ModbusConfig {
                output_start: args.output_start,
                input_start: args.input_start,
                ..ModbusConfig::new(DEFAULT_LISTEN.parse().map_err(Failure::other)?)
            },
            "--output-start/--input-start".to_owned(),
        ),
    };
    let listen = args.listen.unwrap_or(map.address);
    let sim = ModbusSim::new(&layout, bus, &map, clock)
        .map_err(|e| Failure::input(format!("{what}: {e}")))?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| Failure::other(format!("--listen {listen}: {e}")))?;
        let local = listener.local_addr().map_err(Failure::other)?;
        eprintln!("device-sim: Modbus TCP on {local}");
        sim.serve(listener)
            .await
            .map_err(|e| Failure::other(format!("device-sim on {local}: {e}")))
    })
}

/// Where `device-sim` listens without `--listen` or `--config`.
const DEFAULT_LISTEN: &str = "127.0.0.1:1502";

/// The `[devices.modbus]` of the cell config at `path` (parsed and checked,
/// the files it names not read).
fn cell_modbus(config: &CellConfig) -> Result<ModbusConfig, Failure> {
    match &config.devices {
        DeviceBackend::Modbus(m) => Ok(m.clone()),
        other => Err(Failure::input(config.error(
            "devices.backend",
            format!("the backend is \"{}\", not \"modbus\"", other.name()),
        ))),
    }
}

/// `tandem modbus-map`.
#[derive(Debug, Args)]
pub struct ModbusMapArgs {
    /// The cell config whose `[devices.modbus]` to print; without it, the
    /// block rule with both starts at 0.
    #[arg(long, conflicts_with = "template")]
    config: Option<PathBuf>,
    /// Print a `[devices.modbus.map]` table giving every signal of the cell
    /// its own address (bools on coils and discrete inputs, numbers in
    /// holding and input registers), to edit into a PLC's own map.
    #[arg(long)]
    template: bool,
}

/// Runs `tandem modbus-map`: prints where every signal of the cell is on
/// the Modbus server, as a Markdown table, or a map template as TOML.
pub fn modbus_map(args: ModbusMapArgs) -> Result<(), Failure> {
    let layout = cell_layout()
        .map_err(Failure::other)?
        .with_byte_order(ByteOrder::Big);
    if args.template {
        print!("{}", toml(&packed(&layout)));
        return Ok(());
    }
    let config = match &args.config {
        Some(path) => cell_modbus(&crate::config_cmd::cell_description(Some(path))?.0)?,
        None => ModbusConfig::new(DEFAULT_LISTEN.parse().map_err(Failure::other)?),
    };
    if config.map.is_empty() {
        print!("{}", register_map_markdown(&layout, &config));
    } else {
        // Checked by the config parse; a failure here is the map's own error.
        let map = RegisterMap::new(&layout, &config.map).map_err(Failure::input)?;
        print!("{}", markdown(&map));
    }
    Ok(())
}
