//! `tandem`: the command line of the Tandem cell controller.
//!
//! Glue only: parse arguments, call the library crates, print reports, map
//! errors to exit codes (2 for bad input such as a malformed file, 1 for any
//! other failure). The work lives in the library crates.

/// `print!` to standard output through [`say`].
macro_rules! out {
    ($($t:tt)*) => { $crate::say(&format!($($t)*)) };
}

/// `println!` to standard output through [`say`].
macro_rules! outln {
    () => { $crate::say("\n") };
    ($($t:tt)*) => { $crate::say(&format!("{}\n", format_args!($($t)*))) };
}

mod bench;
mod calib_cmd;
mod cell_cmd;
mod comm_cmd;
mod config_cmd;
mod demo;
mod device_sim_cmd;
mod experiment_cmd;
mod fine_rsi;
mod follow_cmd;
mod follow_live;
mod journal_cmd;
mod kin_cmd;
mod operator;
mod plots;
mod robot_rsi;
mod rsi_cmd;
mod run_cmd;
mod sim_cmd;
mod sim_robots;
mod user_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Tandem: open cell controller for dual-robot aircraft drilling and riveting.
#[derive(Debug, Parser)]
#[command(name = "tandem", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Laser-tracker calibration: base frames, robot pair, rail, validation.
    #[command(subcommand)]
    Calib(calib_cmd::CalibCommand),
    /// Robot kinematics: forward, inverse, rail placement.
    #[command(subcommand)]
    Kin(kin_cmd::KinCommand),
    /// The digital twin: simulated measurements with ground truth.
    #[command(subcommand)]
    Sim(sim_cmd::SimCommand),
    /// The main job on the digital twin: calibrate, plan, drill and rivet, report.
    Demo(demo::DemoArgs),
    /// Run a real cell (or twin processes standing in for one) from a cell
    /// config file and a hole program; `--check` reports what answers.
    Run(run_cmd::RunArgs),
    /// The end effectors, tool magazine and fastener feeder of the digital
    /// twin, as a Modbus TCP server.
    DeviceSim(device_sim_cmd::DeviceSimArgs),
    /// Where every signal of the cell is on its Modbus server, or a
    /// per-signal map to start a PLC's own from.
    ModbusMap(device_sim_cmd::ModbusMapArgs),
    /// Plan a hole program: rail positions, roles, sequence, cycle time.
    Plan(cell_cmd::PlanArgs),
    /// Print the hole journal.
    Journal(journal_cmd::JournalArgs),
    /// A simulated robot from the digital twin, as a client of the cell
    /// server, or (`--rsi`) a simulated KUKA controller speaking RSI.
    RobotSim(comm_cmd::RobotSimArgs),
    /// Response times of the robot link, as the paper's Fig. 4 measures
    /// them, or (`--rsi`) RSI cycle statistics against a controller.
    Ping(comm_cmd::PingArgs),
    /// Drive the slave from the master over RSI: one endpoint per
    /// controller, the slave's corrections every cycle from the master's
    /// actual pose through the cell's calibration.
    Follow(follow_cmd::FollowArgs),
    /// Users of the HMI and the OPC UA server: operators and viewers.
    #[command(subcommand)]
    User(user_cmd::UserCommand),
    /// The OPC UA server's certificate store.
    #[command(subcommand)]
    Opcua(user_cmd::OpcuaCommand),
    /// Cell descriptions: `tandem config twin` prints the twin cell's.
    #[command(subcommand)]
    Config(config_cmd::ConfigCommand),
    /// Benchmarks that print measured figures.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// The paper's experiments on the twin, scored against its truth.
    #[command(subcommand)]
    Experiment(experiment_cmd::ExperimentCommand),
}

/// An error and the exit code it maps to.
#[derive(Debug)]
pub struct Failure {
    /// 2 for bad input, 1 otherwise.
    pub code: u8,
    /// One line.
    pub message: String,
}

impl Failure {
    /// Bad input: a file, a value, a layout that cannot give a result.
    pub fn input(message: impl std::fmt::Display) -> Self {
        Failure {
            code: 2,
            message: message.to_string(),
        }
    }

    /// Anything else (an output that cannot be written, a plot that fails).
    pub fn other(message: impl std::fmt::Display) -> Self {
        Failure {
            code: 1,
            message: message.to_string(),
        }
    }
}

impl From<calib::CalibError> for Failure {
    fn from(e: calib::CalibError) -> Self {
        match e {
            calib::CalibError::Write { .. } => Failure::other(e),
            _ => Failure::input(e),
        }
    }
}

impl From<runner::RunnerError> for Failure {
    fn from(e: runner::RunnerError) -> Self {
        Failure::other(e)
    }
}

/// Writes to standard output. A reader that went away (`tandem ... | head`)
/// ends the program quietly with success, as for any Unix filter; any other
/// write failure is reported and exits with 1.
pub fn say(text: &str) {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: cannot write to standard output: {e}");
        std::process::exit(1);
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calib(c) => calib_cmd::run(c),
        Command::Kin(k) => kin_cmd::run(k),
        Command::Sim(c) => sim_cmd::run(c),
        Command::Demo(a) => demo::demo(a),
        Command::Run(a) => run_cmd::run(a),
        Command::DeviceSim(a) => device_sim_cmd::device_sim(a),
        Command::ModbusMap(a) => device_sim_cmd::modbus_map(a),
        Command::Plan(a) => cell_cmd::plan_cmd(a),
        Command::Journal(a) => journal_cmd::journal_cmd(a),
        Command::RobotSim(a) => comm_cmd::robot_sim(a),
        Command::Ping(a) => comm_cmd::ping(a),
        Command::Follow(a) => follow_cmd::follow(&a),
        Command::User(c) => user_cmd::run(c),
        Command::Opcua(c) => user_cmd::opcua(c),
        Command::Config(c) => config_cmd::config_cmd(c),
        Command::Bench(b) => bench::run(b),
        Command::Experiment(e) => experiment_cmd::run(e),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            // One line, whatever the error's own formatting.
            let line = f.message.replace('\n', " ");
            eprintln!("error: {line}");
            ExitCode::from(f.code)
        }
    }
}
