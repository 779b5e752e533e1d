//! A coordinated move through the cell: the master runs a LIN with RSI on
//! (`LeadLin`, no correction) while the slave is driven by `#ABSOLUTE`
//! corrections alone (`Follow`) from the master's actual pose, its tool
//! held coaxial to the master's ([`coordinated_lin`]).
//!
//! The sequence: the follow starts on both robots' [`RsiPort`]s
//! ([`coord::LiveFollow::spawn_on`]); one broadcast tells the master its
//! `LeadLin` and the slave its `Follow`, the slave's corrections on
//! [`FOLLOW_AFTER`] from now and the master's LIN [`LIN_AFTER`] from now
//! (the master's documents run from its `RSI_ON`, at the command, so the
//! corrector has the master's pose and both clocks before either moves);
//! the master's Done is waited for, then [`SETTLE`] for the slave to reach
//! the master's last pose, then the slave is told `EndFollow` and its Done
//! waited for. Both endpoints are stopped and joined on every path (an
//! error included: the slave is then told `EndFollow` too), and the follow
//! error is measured from the robots' reports ([`coord::trace`]).

use std::time::Duration;

use cell::hole::RobotId;
use comm::server::{Cell, CellEvent};
use coord::{Follow, FollowErrorMeasure, FollowStats, LiveFollow, RsiPort};
use geom::frame::Kuka;
use proto::msg::{Address, Command, FollowCommand, MotionType, MoveCommand, Section};
use tokio::sync::broadcast::error::RecvError;

use crate::RunnerError;

/// From the command to the slave's corrections switched on.
pub const FOLLOW_AFTER: Duration = Duration::from_millis(300);
/// From the command to the master's LIN starting.
pub const LIN_AFTER: Duration = Duration::from_millis(600);
/// From the master's Done to the slave's `EndFollow`: the corrections of
/// the master's last pose applied (a few cycles at 4 or 12 ms).
pub const SETTLE: Duration = Duration::from_millis(200);
/// How long the robots have to acknowledge a command.
const ACK_TIMEOUT: Duration = Duration::from_secs(5);

/// What a coordinated move did.
#[derive(Debug, Clone)]
pub struct CoordinatedReport {
    /// The master's LIN, start to Done, as it reported (us).
    pub lin_us: u64,
    /// The slave's follow, start to Done, as it reported (us).
    pub follow_us: u64,
    /// The master's endpoint (no correction answered).
    pub master: rsi::Report,
    /// The slave's endpoint (the follow corrections).
    pub slave: rsi::Report,
    /// The corrector's counts.
    pub corrector: FollowStats,
    /// The follow error as the controllers report their poses (`RIst`).
    pub follow_error: FollowErrorMeasure,
    /// The master's last `RIst` (flange in its base).
    pub master_last: Option<Kuka>,
    /// The slave's last `RIst` (flange in its base).
    pub slave_last: Option<Kuka>,
    /// Robot documents dropped from the recordings for want of room
    /// (master, slave).
    pub dropped: (u64, u64),
}

/// Moves `master` along the LIN `master_target` (its `move_id` the LIN's,
/// `move_id + 1` the slave's follow; its `start_at_us` replaced) with the
/// other robot following over RSI, driven by `follow`; `ports` are the
/// master's and the slave's. `timeout` bounds each wait for a Done.
///
/// # Errors
/// [`RunnerError::NotLin`] for a target that is not a LIN;
/// [`RunnerError::Rsi`] when an endpoint cannot run;
/// [`RunnerError::NoAck`], [`RunnerError::Robot`] (an error, or the slave's
/// follow ending before the master's LIN), [`RunnerError::RobotLost`] (a
/// robot lost or not connected) and
/// [`RunnerError::RobotTimeout`] naming the robot; [`RunnerError::Link`]
/// when the cell's server is gone.
pub async fn coordinated_lin(
    cell: &Cell,
    master: RobotId,
    master_target: MoveCommand,
    ports: (&RsiPort, &RsiPort),
    follow: Follow,
    timeout: Duration,
) -> Result<CoordinatedReport, RunnerError> {
    if master_target.motion != MotionType::Lin {
        return Err(RunnerError::NotLin {
            address: master.address(),
        });
    }
    let mut events = cell.events();
    let live =
        LiveFollow::spawn_on(ports.0, ports.1, follow).map_err(|source| RunnerError::Rsi {
            operation: "the coordinated move's endpoints".to_string(),
            source,
        })?;
    let ids = Ids {
        master: master.address(),
        slave: master.other().address(),
        lin: master_target.move_id,
        follow: master_target.move_id.wrapping_add(1),
    };
    let driven = drive(cell, &mut events, &ids, master_target, timeout).await;
    if driven.as_ref().is_err_and(|(followed, _)| *followed) {
        // The slave must not be left following a master that stopped.
        let _ = end_follow(cell, ids.slave).await;
    }
    live.stop();
    let joined = tokio::task::spawn_blocking(move || live.join())
        .await
        .map_err(|e| RunnerError::Link(format!("the coordinated move's endpoints: {e}")))?;
    let (lin_us, follow_us) = driven.map_err(|(_, e)| e)?;
    let r = joined.map_err(|source| RunnerError::Rsi {
        operation: "the coordinated move's endpoints".to_string(),
        source,
    })?;
    Ok(CoordinatedReport {
        lin_us,
        follow_us,
        corrector: r.follow,
        follow_error: r.follow_error,
        master_last: r.master_trace.last().map(|s| s.pose),
        slave_last: r.slave_trace.last().map(|s| s.pose),
        dropped: (r.master_trace.dropped(), r.slave_trace.dropped()),
        master: r.master,
        slave: r.slave,
    })
}

/// The robots and the moves.
struct Ids {
    master: Address,
    slave: Address,
    lin: u32,
    follow: u32,
}

/// The move itself: the LIN's and the follow's durations, or the error and
/// whether the slave had been told to follow.
async fn drive(
    cell: &Cell,
    events: &mut tokio::sync::broadcast::Receiver<CellEvent>,
    ids: &Ids,
    target: MoveCommand,
    timeout: Duration,
) -> Result<(u64, u64), (bool, RunnerError)> {
    let now = comm::clock::now_us();
    let after = |d: Duration| now + d.as_micros() as u64;
    let r = cell
        .broadcast(
            vec![
                Section {
                    address: ids.slave,
                    command: Command::Follow(FollowCommand {
                        move_id: ids.follow,
                        start_at_us: after(FOLLOW_AFTER),
                    }),
                },
                Section {
                    address: ids.master,
                    command: Command::LeadLin(MoveCommand {
                        start_at_us: after(LIN_AFTER),
                        ..target
                    }),
                },
            ],
            ACK_TIMEOUT,
        )
        .await
        .map_err(|e| (true, link_error(e)))?;
    if !r.missing.is_empty() {
        return Err((true, RunnerError::NoAck { missing: r.missing }));
    }
    let lin_us = wait_done(events, ids, ids.master, ids.lin, timeout)
        .await
        .map_err(|e| (true, e))?;
    tokio::time::sleep(SETTLE).await;
    end_follow(cell, ids.slave).await.map_err(|e| (true, e))?;
    let follow_us = wait_done(events, ids, ids.slave, ids.follow, timeout)
        .await
        .map_err(|e| (false, e))?;
    Ok((lin_us, follow_us))
}

/// A broadcast's failure: a robot not connected is named as lost.
fn link_error(e: comm::server::CommError) -> RunnerError {
    match e {
        comm::server::CommError::NotConnected(address) => RunnerError::RobotLost {
            address,
            reason: "not connected".to_string(),
        },
        e => RunnerError::Link(e.to_string()),
    }
}

/// Tells `slave` to end its follow.
async fn end_follow(cell: &Cell, slave: Address) -> Result<(), RunnerError> {
    let r = cell
        .broadcast(
            vec![Section {
                address: slave,
                command: Command::EndFollow,
            }],
            ACK_TIMEOUT,
        )
        .await
        .map_err(link_error)?;
    if r.missing.is_empty() {
        Ok(())
    } else {
        Err(RunnerError::NoAck { missing: r.missing })
    }
}

/// Waits for `address`'s Done of `move_id` (its duration, us); either
/// robot's error or loss, the slave's follow done first, or `timeout`, is
/// the error.
async fn wait_done(
    events: &mut tokio::sync::broadcast::Receiver<CellEvent>,
    ids: &Ids,
    address: Address,
    move_id: u32,
    timeout: Duration,
) -> Result<u64, RunnerError> {
    let ours = |a: Address| a == ids.master || a == ids.slave;
    let wait = async {
        loop {
            match events.recv().await {
                Ok(CellEvent::Done {
                    address: a,
                    move_id: m,
                    duration_us,
                    ..
                }) => {
                    if (a, m) == (address, move_id) {
                        return Ok(duration_us);
                    }
                    if (a, m) == (ids.slave, ids.follow) {
                        return Err(RunnerError::Robot {
                            address: a,
                            text: "its follow ended before the master's LIN".to_string(),
                        });
                    }
                }
                Ok(CellEvent::RobotError {
                    address: a,
                    move_id: m,
                    code,
                    text,
                }) if ours(a) => {
                    return Err(RunnerError::Robot {
                        address: a,
                        text: format!("move {m}: error {code}: {text}"),
                    });
                }
                Ok(CellEvent::Lost { address: a, reason }) if ours(a) => {
                    return Err(RunnerError::RobotLost { address: a, reason });
                }
                Ok(_) | Err(RecvError::Lagged(_)) => {}
                Err(RecvError::Closed) => {
                    return Err(RunnerError::Link("the cell's events ended".to_string()));
                }
            }
        }
    };
    tokio::time::timeout(timeout, wait)
        .await
        .unwrap_or(Err(RunnerError::RobotTimeout {
            address,
            move_id,
            timeout_s: timeout.as_secs_f64(),
        }))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use comm::server::ServerConfig;
    use coord::FollowConfig;
    use nalgebra::Isometry3;

    fn lin() -> MoveCommand {
        MoveCommand {
            move_id: 10,
            target: Kuka::default(),
            config: None,
            e1_mm: 0.0,
            motion: MotionType::Lin,
            speed: 0.5,
            start_at_us: 0,
        }
    }

    /// A cell without robots, two ports and a corrector; `f` runs on them.
    fn with_cell<F>(f: F)
    where
        F: AsyncFnOnce(&Cell, (&RsiPort, &RsiPort), Follow),
    {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let cell = Cell::start(
                tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap(),
                None,
                ServerConfig::default(),
            )
            .unwrap();
            let any = "127.0.0.1:0".parse().unwrap();
            let port = || RsiPort::bind(any, rsi::Cycle::Ms4, rsi::Realtime::default()).unwrap();
            let follow =
                Follow::new(FollowConfig::new(Isometry3::identity(), 300.0, 40.0, None)).unwrap();
            let (m, s) = (port(), port());
            tokio::time::timeout(Duration::from_secs(30), f(&cell, (&m, &s), follow))
                .await
                .unwrap();
        });
    }

    #[test]
    fn a_coordinated_move_leads_with_a_lin() {
        with_cell(async |cell, ports, follow| {
            let ptp = MoveCommand {
                motion: MotionType::Ptp,
                ..lin()
            };
            let e = coordinated_lin(
                cell,
                RobotId::Two,
                ptp,
                ports,
                follow,
                Duration::from_secs(1),
            )
            .await
            .unwrap_err();
            assert!(matches!(e, RunnerError::NotLin { address: 2 }), "{e}");
        });
    }

    /// Without robots the broadcast cannot be sent: the robot is named as
    /// lost, and the endpoints are stopped and joined (the call returns).
    #[test]
    fn a_robot_not_connected_is_named() {
        with_cell(async |cell, ports, follow| {
            let e = coordinated_lin(
                cell,
                RobotId::One,
                lin(),
                ports,
                follow,
                Duration::from_secs(1),
            )
            .await
            .unwrap_err();
            assert!(
                matches!(e, RunnerError::RobotLost { address: 1 | 2, .. }),
                "{e}"
            );
        });
    }
}
