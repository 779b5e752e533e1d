//! Corrected motion that the controller ends by itself, through the cell
//! server on loopback: a `tandem robot-sim` whose RSI documents go where
//! nothing answers (its RSI network down) stops a lead LIN at its late
//! limit and reports error 16 (`RsiFailure::Ended`), standing where it
//! stopped, and answers a fine correction (`Correct`) the same way.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::collections::HashMap;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use comm::server::{CellEvent, ServerConfig};
use proto::msg::{
    Command as Cmd, FollowCommand, Kuka, MotionType, MoveCommand, RsiFailure, Section,
};

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

#[path = "support/link.rs"]
mod link;

fn kuka(x: f64, y: f64, z: f64) -> Kuka {
    Kuka {
        x,
        y,
        z,
        a: 0.0,
        b: 90.0,
        c: 0.0,
    }
}

/// Events until `id` is done or fails: its Done's duration, or the error's
/// code and text; robot 1's last status pose after it.
async fn outcome(
    ev: &mut tokio::sync::broadcast::Receiver<CellEvent>,
    id: u32,
) -> (Result<u64, (u16, String)>, Kuka) {
    tokio::time::timeout(Duration::from_secs(30), async {
        let mut result = None;
        loop {
            match ev.recv().await {
                Ok(CellEvent::Done {
                    move_id,
                    duration_us,
                    ..
                }) if move_id == id => result = Some(Ok(duration_us)),
                Ok(CellEvent::RobotError {
                    move_id,
                    code,
                    text,
                    ..
                }) if move_id == id => result = Some(Err((code, text))),
                Ok(CellEvent::Status { status, .. }) => {
                    if let Some(r) = result.take() {
                        return (r, status.pose);
                    }
                }
                Ok(CellEvent::Lost { reason, .. }) => panic!("robot lost: {reason}"),
                _ => {}
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("move {id}: no end"))
}

#[test]
fn a_robot_whose_rsi_is_not_answered_stops_at_its_late_limit_with_error_16() {
    // Where the robot's documents go: a socket that reads nothing.
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    let rsi_to = silent.local_addr().unwrap().to_string();
    let rt = link::runtime();
    rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (key, psk) = link::key_file(dir.path(), "robot1.key", 0x5a);
        let config = ServerConfig {
            keys: HashMap::from([(1, psk)]),
            ..ServerConfig::default()
        };
        let cell = link::cell(config).await;
        let mut ev = cell.events();
        let _robot = tokio::process::Command::new(BIN)
            .arg("robot-sim")
            .args(["--address", "1", "--server"])
            .arg(cell.local_addr().to_string())
            .arg("--key")
            .arg(&key)
            .args(["--rsi", &rsi_to])
            .kill_on_drop(true)
            .spawn()
            .unwrap();
        cell.wait_for_robots(&[1], Duration::from_secs(30))
            .await
            .unwrap();
        let send = |command| {
            let cell = &cell;
            async move {
                let r = cell
                    .broadcast(
                        vec![Section {
                            address: 1,
                            command,
                        }],
                        Duration::from_secs(2),
                    )
                    .await
                    .unwrap();
                assert!(r.missing.is_empty(), "{r:?}");
            }
        };
        let mv = |id, target, motion, speed| MoveCommand {
            move_id: id,
            target,
            config: None,
            e1_mm: 0.0,
            motion,
            speed,
            start_at_us: 0,
        };
        let (from, to) = (kuka(1700.0, -400.0, 1600.0), kuka(1700.0, 400.0, 1600.0));
        send(Cmd::Move(mv(1, from, MotionType::Ptp, 1.0))).await;
        assert!(outcome(&mut ev, 1).await.0.is_ok());
        // An 800 mm LIN at a fifth of the speed takes seconds; the late
        // limit (100 cycles of 4 ms) ends it within the first half second.
        let t0 = Instant::now();
        send(Cmd::LeadLin(mv(2, to, MotionType::Lin, 0.2))).await;
        let (result, pose) = outcome(&mut ev, 2).await;
        let took = t0.elapsed();
        let (code, text) = result.unwrap_err();
        assert_eq!(code, RsiFailure::Ended.code(), "{text}");
        assert!(text.contains("late"), "{text}");
        assert!(took < Duration::from_secs(3), "took {took:?}");
        // It stands where it stopped: on the line, short of the target.
        let y = pose.y;
        assert!(
            (pose.x - 1700.0).abs() < 0.01 && (pose.z - 1600.0).abs() < 0.01,
            "{pose:?}"
        );
        assert!((-400.0..0.0).contains(&y), "stopped at y = {y}");
        // A fine correction with its documents unanswered ends the same way.
        send(Cmd::Correct(FollowCommand {
            move_id: 3,
            start_at_us: 0,
        }))
        .await;
        let (result, after) = outcome(&mut ev, 3).await;
        assert_eq!(result.unwrap_err().0, RsiFailure::Ended.code());
        let moved =
            (after.to_isometry().translation.vector - pose.to_isometry().translation.vector).norm();
        assert!(moved < 0.01, "moved {moved} mm");
    });
}
