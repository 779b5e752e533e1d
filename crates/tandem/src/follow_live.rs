//! `tandem experiment follow --live`: the cooperative-motion test through
//! the real cell. Glue: a loopback cell server with two robot-sim processes
//! in real time ([`crate::sim_robots`]), each robot's RSI port bound here
//! and named to it (`--rsi`), both moved to the start by PTP, then
//! `runner::coordinated_lin` along the panel; the follow error is what the
//! simulated controllers report (`RIst`), measured by `coord::trace`.
//!
//! The geometry is the twin cell's, as `tandem experiment follow` runs it
//! in process: the cell description (the shipped twin cell by default) and
//! the calibration the cell makes on its twin (a tracker session), the move
//! `sim::follow::follow_move`'s (past the production hole nearest the
//! panel's middle, along the panel, both robots at their planned rail
//! positions and arm configurations). Each robot-sim is a nominal KR 500
//! R2830 (the twin cell's robot; a cell description with another model is
//! not what the robot-sim moves) in its own base (no rail, no errors): the
//! poses are commanded in the bases, the slave's base from the master's as
//! calibrated.

use std::time::Duration;

use cell::hole::RobotId;
use comm::server::{Cell, CellEvent};
use coord::live::endpoint_configs;
use coord::{Follow, FollowConfig, RsiPort};
use geom::summary::MeanMax;
use nalgebra::{Isometry3, Translation3};
use proto::msg::{ArmConfig, Command, Kuka, MotionType, MoveCommand, Section};
use rsi::{Cycle, Realtime};
use serde_json::json;

use crate::Failure;

/// The RSI cycle of both simulated controllers.
const CYCLE: Cycle = Cycle::Ms4;
/// The least speed share a robot-sim takes (it raises a smaller one).
const MIN_SHARE: f64 = 0.01;
/// How long either robot has for a move (beyond the move's own time).
const MOVE_SLACK: Duration = Duration::from_secs(30);

/// Runs the experiment on the twin of `config` (default: the shipped twin
/// cell) under `seed`: `length_mm` at a mean of `speed_mm_s`.
pub fn run(
    seed: u64,
    config: Option<&std::path::Path>,
    length_mm: f64,
    speed_mm_s: f64,
    json: bool,
) -> Result<(), Failure> {
    let lin = sim::robot::LinLimits::default();
    if !(speed_mm_s.is_finite() && speed_mm_s > 0.0) {
        return Err(Failure::input(format!(
            "--speed-mm-s {speed_mm_s}: a speed above 0"
        )));
    }
    let spec = sim::follow::FollowSpec {
        length_mm,
        speed_mm_s,
        cycle: CYCLE,
        seed,
        ..sim::follow::FollowSpec::default()
    };
    if !(length_mm.is_finite() && length_mm > 0.0) {
        return Err(Failure::input(format!(
            "--length-mm {length_mm}: a length above 0"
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
    let share = full_s * speed_mm_s / length_mm;
    if !(MIN_SHARE..=1.0).contains(&share) {
        return Err(Failure::input(format!(
            "--speed-mm-s {speed_mm_s}: a LIN of {length_mm} mm has a mean speed of {:.1} to {:.1} mm/s (its speed share {MIN_SHARE} to 1)",
            MIN_SHARE * length_mm / full_s,
            length_mm / full_s
        )));
    }
    let lin_s = full_s / share;

    let (twin, geometry, cell_name) = crate::experiment_cmd::calibrated_twin(seed, config)?;
    let fm = sim::follow::follow_move(&twin, &geometry, &spec).map_err(Failure::input)?;
    let master_start = Kuka::from_isometry(&fm.start);
    let master_end = Kuka::from_isometry(&Isometry3::from_parts(
        Translation3::from(fm.start.translation.vector + fm.direction * length_mm),
        fm.start.rotation,
    ));
    let mut fc = FollowConfig::new(fm.base2_from_base1, fm.tool_length_mm, fm.gap_mm, None);
    fc.master = RobotId::One;
    fc.slave_cycle = CYCLE;
    // The robot-sim has neither fine interpolation nor a servo: its RIst is
    // its set-point, reached the cycle the correction is applied; and no
    // kinematic errors (the controllers' models are exact: no identified
    // models).
    fc.slave_lead_s = 0.0;
    fc.clock_window = (1000 / CYCLE.ms()) as u32;
    let follow = Follow::new(fc).map_err(Failure::input)?;
    let slave_start = Kuka::from_isometry(&follow.slave_target_in_slave_base(&fm.start));
    let configs = [0, 1].map(|k| geometry.model.arm_config(&fm.joints_deg[k]));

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
            to_start(cell, [master_start, slave_start], configs).await?;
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
            "geometry": "twin",
            "cell": cell_name,
            "seed": seed,
            "hole": fm.hole,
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
        "Cooperative-motion test through the cell on the twin of {cell_name:?}'s geometry, seed {seed}: two robot-sim processes in real time, robot 1 a {length_mm:.0} mm LIN along the panel past hole {} at a mean of {speed_mm_s:.0} mm/s with RSI on, robot 2 driven over RSI every {} ms from its documents through the calibration",
        fm.hole,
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

/// Both robots to their start by PTP in their arm configurations (robot
/// 1's first), in one broadcast, and their Done.
async fn to_start(cell: &Cell, targets: [Kuka; 2], configs: [ArmConfig; 2]) -> Result<(), Failure> {
    let mut events = cell.events();
    let mv = |k: usize| MoveCommand {
        move_id: k as u32 + 1,
        target: targets[k],
        config: Some(configs[k]),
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
                    command: Command::Move(mv(0)),
                },
                Section {
                    address: 2,
                    command: Command::Move(mv(1)),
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
