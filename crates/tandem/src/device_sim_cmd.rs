//! `tandem device-sim`: the cell's fieldbus devices (pressure feet, spindles,
//! lasers, line scanners, EMR guns, tool magazine, fastener feeder) as the
//! digital twin behind a Modbus TCP server, with the register map the Modbus
//! backend uses, so that a cell configured with `backend = "modbus"` runs
//! against no hardware.

use std::net::SocketAddr;

use clap::{Args, ValueEnum};
use devices::modbus::ModbusConfig;
use devices::modbus_sim::{ModbusSim, SimClock};
use devices::{ByteOrder, SimBus, SimConfig, cell_layout};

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
    #[arg(long, default_value = "127.0.0.1:1502")]
    listen: SocketAddr,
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

/// Runs `tandem device-sim`: serves until killed.
pub fn device_sim(args: DeviceSimArgs) -> Result<(), Failure> {
    let layout = cell_layout()
        .map_err(Failure::other)?
        .with_byte_order(ByteOrder::Big);
    let (config, clock) = match args.speed {
        SpeedArg::Instant => (SimConfig::instant(), SimClock::PerPoll),
        SpeedArg::Real => (SimConfig::default(), SimClock::Wall),
    };
    let bus = SimBus::new(&layout, config, args.seed).map_err(Failure::other)?;
    let map = ModbusConfig {
        output_start: args.output_start,
        input_start: args.input_start,
        ..ModbusConfig::new(args.listen)
    };
    let sim = ModbusSim::new(&layout, bus, &map, clock)
        .map_err(|e| Failure::input(format!("--output-start/--input-start: {e}")))?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .map_err(|e| Failure::other(format!("--listen {}: {e}", args.listen)))?;
        let local = listener.local_addr().map_err(Failure::other)?;
        eprintln!("device-sim: Modbus TCP on {local}");
        sim.serve(listener)
            .await
            .map_err(|e| Failure::other(format!("device-sim on {local}: {e}")))
    })
}
