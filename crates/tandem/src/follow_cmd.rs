//! `tandem follow`: the cell PC's side of coordinated motion on real
//! sockets. Glue: the corrector and its two endpoints are `coord`'s, the
//! geometry the cell config's with its calibration.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use cell::hole::RobotId;
use clap::Args;
use coord::live::endpoint_configs;
use coord::{Follow, FollowConfig, LiveFollow};
use rsi::{Endpoint, Realtime};
use serde_json::json;

use crate::Failure;
use crate::rsi_cmd::{cycle, print_report, report_json};

/// The options of `tandem follow`.
#[derive(Debug, Args)]
pub struct FollowArgs {
    /// The cell config (its calibration and end effector are used).
    #[arg(long)]
    pub config: PathBuf,
    /// Where the master's RSI documents come (UDP, HOST:PORT).
    #[arg(long = "master-listen")]
    pub master_listen: SocketAddr,
    /// Where the slave's RSI documents come (UDP, HOST:PORT).
    #[arg(long = "slave-listen")]
    pub slave_listen: SocketAddr,
    /// The master robot (1 or 2); the other is driven.
    #[arg(long, default_value_t = 1)]
    pub master: u8,
    /// Both robots' rail positions during the move (mm, robot 1 then 2;
    /// default: both at the calibration station).
    #[arg(long, value_delimiter = ',', num_args = 2, value_name = "E1,E2")]
    pub e1: Option<Vec<f64>>,
    /// The slave's tool point beyond the master's along its tool axis (mm;
    /// default: the panel's thickness and 20 mm stand-off each side).
    #[arg(long = "gap-mm")]
    pub gap_mm: Option<f64>,
    /// From the slave's applying a correction to its tool's reaching it
    /// (ms; default: one cycle of fine interpolation and a 6 ms servo lag),
    /// as identified on the cell.
    #[arg(long = "lead-ms")]
    pub lead_ms: Option<f64>,
    /// Both robots' RSI cycle in ms (4 or 12).
    #[arg(long = "cycle-ms", default_value_t = 4)]
    pub cycle_ms: u64,
    /// Cycles from an answer to the slave's applying it.
    #[arg(long = "delay-cycles", default_value_t = 2)]
    pub delay_cycles: u32,
    /// End after answering this many slave documents (default: until a
    /// robot is silent for 1 s).
    #[arg(long)]
    pub count: Option<u64>,
    /// End if a robot has not sent within this long (s).
    #[arg(long = "wait-s", default_value_t = 60.0)]
    pub wait_s: f64,
    /// Run both answering threads at this SCHED_FIFO priority, 1-99.
    #[arg(long = "rt-priority")]
    pub rt_priority: Option<u8>,
    /// Pin both answering threads to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `tandem follow`.
/// The follow corrector's counts as JSON, as `tandem follow --json` and
/// `tandem experiment follow --json` print them.
pub fn corrector_json(f: &coord::FollowStats) -> serde_json::Value {
    serde_json::json!({
        "master_documents": f.master_documents,
        "corrections": f.corrections,
        "held": f.held,
        "clamped": f.clamped,
        "unreachable": f.unreachable,
        "extrapolation_capped": f.extrapolation_capped,
        "max_extrapolation_ms": f.max_extrapolation_s * 1000.0,
    })
}

pub fn follow(args: &FollowArgs) -> Result<(), Failure> {
    let master = RobotId::from_number(args.master)
        .ok_or_else(|| Failure::input(format!("--master {}: robot 1 or 2", args.master)))?;
    let cycle = cycle(args.cycle_ms)?;
    if args.count == Some(0) {
        return Err(Failure::input("--count must be at least 1"));
    }
    if !(args.wait_s.is_finite() && args.wait_s > 0.0 && args.wait_s <= 86_400.0) {
        return Err(Failure::input(format!(
            "--wait-s {}: a time of up to a day",
            args.wait_s
        )));
    }
    let text = cellconfig::CellConfig::read_text(&args.config).map_err(Failure::input)?;
    let config = cellconfig::CellConfig::parse(&text, &args.config).map_err(Failure::input)?;
    let cal_path = &config.cell.calibration;
    let calibration = calib::calfile::CalibrationFile::read(cal_path).map_err(Failure::input)?;
    let geometry = config
        .geometry_from(&calibration, cal_path)
        .map_err(Failure::input)?;
    let e1 = match &args.e1 {
        Some(v) => [v[0], v[1]],
        None => [geometry.station_e1_mm; 2],
    };
    let slave = master.other();
    let slave_base_from_master_base = geometry
        .base_from_base(
            slave.index(),
            e1[slave.index()],
            master.index(),
            e1[master.index()],
        )
        .map_err(Failure::input)?;
    let gap_mm = args
        .gap_mm
        .unwrap_or(geometry.panel.thickness_mm + 2.0 * 20.0);
    let mut fc = FollowConfig::new(
        slave_base_from_master_base,
        geometry.end_effector.tool_length_mm,
        gap_mm,
        None,
    );
    fc.master = master;
    fc.slave_cycle = cycle;
    fc.slave_delay_cycles = args.delay_cycles;
    fc.slave_lead_s = args
        .lead_ms
        .map_or(cycle.duration().as_secs_f64() + 0.006, |ms| ms / 1000.0);
    fc.clock_window = (1000 / cycle.ms()) as u32;
    if geometry.identified_models.iter().all(Option::is_some) {
        fc.identified = Some(geometry.clone());
    }
    let follow = Follow::new(fc).map_err(Failure::input)?;
    let realtime = Realtime {
        fifo_priority: args.rt_priority,
        cpu: args.cpu,
    };
    let (mut mc, mut sc) = endpoint_configs(cycle);
    for c in [&mut mc, &mut sc] {
        c.wait_for_robot = Some(Duration::from_secs_f64(args.wait_s));
        c.realtime = realtime;
    }
    sc.count = args.count;
    let master_ep = Endpoint::bind(args.master_listen, mc.clone()).map_err(Failure::input)?;
    let slave_ep = Endpoint::bind(args.slave_listen, sc.clone()).map_err(Failure::input)?;
    let addr = |e: &Endpoint, asked: SocketAddr| e.local_addr().unwrap_or(asked);
    // On standard error, as `ping --rsi` says where it listens (a port 0
    // is chosen by the system).
    eprintln!(
        "follow: listening on {} (robot {}, master) and {} (robot {}, driven)",
        addr(&master_ep, args.master_listen),
        master.number(),
        addr(&slave_ep, args.slave_listen),
        slave.number()
    );
    let live = LiveFollow::spawn(master_ep, slave_ep, follow).map_err(Failure::other)?;
    // When one endpoint ends (its robot silent or gone, the count reached)
    // the other is stopped: the slave must not be driven from a master
    // that is gone, and the master's pose is of no use without a slave.
    while !live.any_finished() {
        std::thread::sleep(Duration::from_millis(20));
    }
    live.stop();
    let report = live.join().map_err(Failure::other)?;
    let f = report.follow;
    if args.json {
        let out = json!({
            "master": {"robot": master.number(), "endpoint": report_json(&report.master, &mc)},
            "slave": {"robot": slave.number(), "endpoint": report_json(&report.slave, &sc)},
            "corrector": corrector_json(&f),
            "identified_models": geometry.identified_models.iter().all(Option::is_some),
        });
        outln!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    } else {
        print_report(&report.master, &mc, "master, answered with no correction");
        print_report(
            &report.slave,
            &sc,
            "driven robot, answered with the follow correction",
        );
        outln!(
            "corrector: {} master documents, {} corrections, {} held (no master pose yet), {} clamped, {} without a solution, longest extrapolation {:.1} ms",
            f.master_documents,
            f.corrections,
            f.held,
            f.clamped,
            f.unreachable,
            f.max_extrapolation_s * 1000.0
        );
    }
    Ok(())
}
