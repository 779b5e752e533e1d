//! `tandem experiment follow --live`: the cooperative-motion test through
//! the real cell. Glue: a loopback cell server with two robot-sim processes
//! in real time ([`crate::sim_robots`]), each robot's RSI port bound here
//! and named to it (`--rsi`), both moved to the start by PTP, then
//! `runner::coordinated_lin` along the panel; the follow error is what the
//! simulated controllers report (`RIst`), measured by `coord::trace`.
//!
//! The geometry is a simple one, not the twin cell's: the slave's base faces
//! the master's across the panel (turned half about Z, [`BASE_DISTANCE_MM`]
//! along the master's X), a [`TOOL_MM`] tool on each flange and a
//! [`GAP_MM`] gap between the tool points; the master's LIN runs along
//! its base's Y at [`LINE_X_MM`], [`LINE_Z_MM`], centred on its X axis.
//! The robot-sim is the twin's nominal KR 500 without its errors.

use std::time::Duration;

use cell::hole::RobotId;
use comm::server::{Cell, CellEvent};
use coord::live::endpoint_configs;
use coord::{Follow, FollowConfig, MeanMax, RsiPort};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proto::msg::{Command, Kuka, MotionType, MoveCommand, Section};
use rsi::{Cycle, Realtime};
use serde_json::json;

use crate::Failure;

/// The slave's base from the master's, along the master's X (mm).
pub const BASE_DISTANCE_MM: f64 = 4040.0;
/// Each tool's length along its flange's X (mm).
pub const TOOL_MM: f64 = 300.0;
/// The slave's tool point beyond the master's (mm): a skin stack and two
/// stand-offs.
pub const GAP_MM: f64 = 40.0;
/// The master's line: X in its base (mm).
pub const LINE_X_MM: f64 = 1700.0;
/// The master's line: Z in its base (mm).
pub const LINE_Z_MM: f64 = 1800.0;

/// The RSI cycle of both simulated controllers.
const CYCLE: Cycle = Cycle::Ms4;
/// How long either robot has for a move (beyond the move's own time).
const MOVE_SLACK: Duration = Duration::from_secs(30);

/// Runs the experiment: `length_mm` at a mean of `speed_mm_s`.
pub fn run(length_mm: f64, speed_mm_s: f64, json: bool) -> Result<(), Failure> {
    let lin = sim::robot::LinLimits::default();
    if !(length_mm.is_finite() && length_mm > 0.0 && length_mm <= 2000.0) {
        return Err(Failure::input(format!(
            "--length-mm {length_mm}: more than 0 and up to 2000 mm (the simple geometry's reach)"
        )));
    }
    if !(speed_mm_s.is_finite() && speed_mm_s > 0.0 && speed_mm_s <= lin.speed_mm_s) {
        return Err(Failure::input(format!(
            "--speed-mm-s {speed_mm_s}: more than 0 and up to the LIN speed, {} mm/s",
            lin.speed_mm_s
        )));
    }
    // The robot-sim's LIN takes its time at full speed divided by the
    // command's speed share: the share that gives the asked mean speed.
    let full_s = kin::motion::linear_duration(
        length_mm,
        0.0,
        lin.speed_mm_s,
        lin.accel_mm_s2,
        lin.rot_speed_deg_s,
        lin.rot_accel_deg_s2,
    )
    .map_err(Failure::input)?;
    let share = (full_s * speed_mm_s / length_mm).clamp(0.01, 1.0);
    let lin_s = full_s / share;

    let base2_from_base1 = Isometry3::from_parts(
        Translation3::new(BASE_DISTANCE_MM, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    )
    .inverse();
    let master_start = Kuka {
        x: LINE_X_MM,
        y: -length_mm / 2.0,
        z: LINE_Z_MM,
        a: 0.0,
        b: 0.0,
        c: 0.0,
    };
    let master_end = Kuka {
        y: length_mm / 2.0,
        ..master_start
    };
    let mut fc = FollowConfig::new(base2_from_base1, TOOL_MM, GAP_MM, None);
    fc.master = RobotId::One;
    fc.slave_cycle = CYCLE;
    // The robot-sim has neither fine interpolation nor a servo: its RIst is
    // its set-point, reached the cycle the correction is applied.
    fc.slave_lead_s = 0.0;
    fc.clock_window = (1000 / CYCLE.ms()) as u32;
    let follow = Follow::new(fc).map_err(Failure::input)?;
    let slave_start =
        Kuka::from_isometry(&follow.slave_target_in_slave_base(&master_start.to_isometry()));

    let any = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    let bind = |robot: u8| {
        RsiPort::bind(any, CYCLE, Realtime::default())
            .map_err(|e| Failure::other(format!("robot {robot}'s RSI port: {e}")))
    };
    let ports = [Some(bind(1)?), Some(bind(2)?)];
    let per_robot = crate::fine_rsi::robot_sim_args(&ports)?;
    let [Some(master_port), Some(slave_port)] = ports else {
        return Err(Failure::other("the RSI ports"));
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let report = rt.block_on(async {
        let sim = crate::sim_robots::start(
            2,
            comm::link::Encoding::Binary,
            &["--speed", "1"],
            &per_robot,
            &[],
            Duration::from_millis(100),
        )
        .await?;
        sim.supervise(async {
            let cell = sim.cell();
            to_start(cell, master_start, slave_start).await?;
            runner::coordinated_lin(
                cell,
                RobotId::One,
                MoveCommand {
                    move_id: 10,
                    target: master_end,
                    config: None,
                    e1_mm: 0.0,
                    motion: MotionType::Lin,
                    speed: share,
                    start_at_us: 0,
                },
                (&master_port, &slave_port),
                follow,
                Duration::from_secs_f64(lin_s) + MOVE_SLACK,
            )
            .await
            .map_err(Failure::other)
        })
        .await
    })?;

    let slave_moved = report.slave_last.map(|p| {
        (p.to_isometry().translation.vector - slave_start.to_isometry().translation.vector).norm()
    });
    let master_moved = report.master_last.map(|p| {
        (p.to_isometry().translation.vector - master_start.to_isometry().translation.vector).norm()
    });
    let e = report.follow_error;
    let (mc, sc) = endpoint_configs(CYCLE);
    let mm = |m: Option<MeanMax>| m.map(|m| json!({"mean": m.mean, "max": m.max}));
    if json {
        let out = json!({
            "mode": "live",
            "geometry": "simple",
            "cycle_ms": CYCLE.ms(),
            "length_mm": length_mm,
            "speed_mm_s": speed_mm_s,
            "lin_s": report.lin_us as f64 * 1e-6,
            "follow_s": report.follow_us as f64 * 1e-6,
            "follow_error_mm": mm(e.mm),
            "follow_error_deg": mm(e.deg),
            "samples": e.samples,
            "unmatched": e.unmatched,
            "dropped": {"master": report.dropped.0, "slave": report.dropped.1},
            "master_moved_mm": master_moved,
            "slave_moved_mm": slave_moved,
            "master": crate::rsi_cmd::report_json(&report.master, &mc),
            "slave": crate::rsi_cmd::report_json(&report.slave, &sc),
            "corrector": crate::follow_cmd::corrector_json(&report.corrector),
            "paper_max_mm": sim::follow::PAPER_MAX_MM,
        });
        outln!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
        return Ok(());
    }
    let pair = |m: Option<MeanMax>| {
        m.map_or_else(
            || "none".to_string(),
            |m| format!("{:.3} / {:.3}", m.mean, m.max),
        )
    };
    outln!(
        "Cooperative-motion test through the cell: two robot-sim processes in real time, robot 1 a {length_mm:.0} mm LIN at a mean of {speed_mm_s:.0} mm/s with RSI on, robot 2 driven over RSI every {} ms from its documents (a simple geometry: bases {BASE_DISTANCE_MM:.0} mm apart facing, {TOOL_MM:.0} mm tools, {GAP_MM:.0} mm gap)",
        CYCLE.ms()
    );
    outln!("  {:<44} {:>15}", "", "mean / max");
    outln!(
        "  {:<44} {:>15} mm",
        "follow error (the controllers' RIst)",
        pair(e.mm)
    );
    outln!("  {:<44} {:>15} deg", "tool axis turned", pair(e.deg));
    outln!(
        "  {:<44} {:>15} mm",
        "the paper's largest follow error",
        format!("{:.3}", sim::follow::PAPER_MAX_MM)
    );
    outln!(
        "  LIN {:.2} s, follow {:.2} s; robot 1 moved {:.1} mm, robot 2 {:.1} mm; {} slave documents measured, {} not",
        report.lin_us as f64 * 1e-6,
        report.follow_us as f64 * 1e-6,
        master_moved.unwrap_or(0.0),
        slave_moved.unwrap_or(0.0),
        e.samples,
        e.unmatched
    );
    let c = &report.corrector;
    outln!(
        "  corrector: {} master documents, {} corrections, {} held, {} clamped, longest extrapolation {:.1} ms",
        c.master_documents,
        c.corrections,
        c.held,
        c.clamped,
        c.max_extrapolation_s * 1000.0
    );
    for (name, r) in [("robot 1", &report.master), ("robot 2", &report.slave)] {
        let s = &r.stats;
        outln!(
            "  {name}'s endpoint: {} documents, {} answered, {} late, {} missing, answer p99 {:.3} ms",
            s.received,
            s.answered,
            s.late,
            s.missing,
            s.latency.quantile(0.99).as_secs_f64() * 1000.0
        );
    }
    outln!(
        "  follow error: as the simulated controllers report their poses (RIst), the slave's tool point against where the corrector puts it for the master's RIst at the same instant, not against a tracker's truth; the robot-sim leaves out the servo lag, the structure's sway and kinematic errors (those are in the in-process `tandem experiment follow`)"
    );
    Ok(())
}

/// Both robots to the start by PTP, in one broadcast, and their Done.
async fn to_start(cell: &Cell, master: Kuka, slave: Kuka) -> Result<(), Failure> {
    let mut events = cell.events();
    let mv = |id, target| MoveCommand {
        move_id: id,
        target,
        config: None,
        e1_mm: 0.0,
        motion: MotionType::Ptp,
        speed: 1.0,
        start_at_us: comm::clock::now_us() + 2_000,
    };
    let r = cell
        .broadcast(
            vec![
                Section {
                    address: 1,
                    command: Command::Move(mv(1, master)),
                },
                Section {
                    address: 2,
                    command: Command::Move(mv(2, slave)),
                },
            ],
            Duration::from_secs(5),
        )
        .await
        .map_err(Failure::other)?;
    if !r.missing.is_empty() {
        return Err(Failure::other(format!(
            "robots {:?} did not acknowledge the moves to the start",
            r.missing
        )));
    }
    let mut waiting = vec![(1u16, 1u32), (2, 2)];
    tokio::time::timeout(MOVE_SLACK, async {
        while !waiting.is_empty() {
            match events.recv().await {
                Ok(CellEvent::Done {
                    address, move_id, ..
                }) => waiting.retain(|w| *w != (address, move_id)),
                Ok(CellEvent::RobotError { address, text, .. }) => {
                    return Err(Failure::other(format!(
                        "robot {address}: the move to the start: {text}"
                    )));
                }
                Ok(CellEvent::Lost { address, reason }) => {
                    return Err(Failure::other(format!("robot {address} lost: {reason}")));
                }
                Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                    return Err(Failure::other("the cell's events ended"));
                }
            }
        }
        Ok(())
    })
    .await
    .map_err(|_| Failure::other("the robots did not reach the start within 30 s"))?
}
