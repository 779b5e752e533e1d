//! `coord::port` on loopback: a simulated controller under `#ABSOLUTE`
//! (`RSI_MOVE` in `TandemRsi`) moved by a fine correction served on an
//! `RsiPort` over UDP in real time, to the target and stopped by the
//! PC's answer; one beyond the context's limits not moved; a port whose
//! robot never comes.
#![allow(clippy::unwrap_used)]

use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use coord::correct::END_FLAG;
use coord::{CorrectionConfig, FineCorrection, NotReached, RsiPort};
use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rsi::sim_link::{self, LinkEnd};
use rsi::{Cycle, LatencyHistogram, Mode, Realtime, RsiRobotSim, SimConfig, SimStop};

fn start() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1750.0, 120.0, 1450.0),
        UnitQuaternion::from_euler_angles(0.05, 1.5, -0.2),
    )
}

/// The controller at `RSI_ON(#ABSOLUTE)` standing at [`start`], sending to
/// `port` until an answer stops it (or 2000 cycles); its end and pose.
fn controller(port: &RsiPort) -> (LinkEnd, Kuka) {
    let mut sim = RsiRobotSim::new(SimConfig {
        mode: Mode::Absolute,
        start_pose: Kuka::from_isometry(&start()),
        pos_corr_limits: Some((5.0, 2.0)),
        ..SimConfig::default()
    })
    .unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut h = LatencyHistogram::default();
    let stop = AtomicBool::new(false);
    let end = sim_link::run_moving(
        &mut sim,
        &socket,
        port.local_addr().unwrap(),
        Some(2000),
        &stop,
        &mut h,
        &mut |_, _| {},
    )
    .unwrap();
    (end, sim.pose())
}

#[test]
fn a_fine_correction_over_udp_reaches_its_target_and_stops_the_robot() {
    let port = RsiPort::bind(
        "127.0.0.1:0".parse().unwrap(),
        Cycle::Ms4,
        Realtime::default(),
    )
    .unwrap();
    assert_eq!(port.cycle(), Cycle::Ms4);
    let offset = Isometry3::from_parts(
        Translation3::new(0.6, -0.2, 0.1),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3f64.to_radians()),
    );
    let target = start() * offset;
    let live = port
        .start(FineCorrection::new(CorrectionConfig::new(
            target,
            Cycle::Ms4,
        )))
        .unwrap();
    let t0 = Instant::now();
    let (end, pose) = controller(&port);
    assert!(
        matches!(end, LinkEnd::Stopped(SimStop::StopRequested { .. })),
        "{end:?}"
    );
    // The thread ends itself once the ending answer is out.
    while !live.is_finished() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(live.is_finished());
    let (outcome, report) = live.finish().unwrap();
    assert_eq!(outcome.result, Ok(()));
    let reached = outcome.pose_in_base.unwrap().to_isometry();
    let off = (reached.translation.vector - target.translation.vector).norm();
    assert!(off < 0.002, "{off} mm from the target");
    // The controller stands where its last document said.
    let stood = (pose.to_isometry().translation.vector - target.translation.vector).norm();
    assert!(stood < 0.002, "the controller stands {stood} mm off");
    // 0.3 deg at 5 deg/s is 60 ms, 15 cycles, then the delay.
    assert_eq!(outcome.ramp_cycles, 15);
    assert!(
        outcome.cycles >= 15 && outcome.cycles < 15 + 100,
        "{outcome:?}"
    );
    assert_eq!(report.stats.answered, outcome.cycles, "{:?}", report.stats);
    assert_eq!(END_FLAG, 1);
}

#[test]
fn one_beyond_the_context_limits_moves_nothing_and_ends_at_once() {
    let port = RsiPort::bind(
        "127.0.0.1:0".parse().unwrap(),
        Cycle::Ms4,
        Realtime::default(),
    )
    .unwrap();
    let target = start() * Translation3::new(0.0, 0.0, 7.5);
    let live = port
        .start(FineCorrection::new(CorrectionConfig::new(
            target,
            Cycle::Ms4,
        )))
        .unwrap();
    let (end, pose) = controller(&port);
    assert!(
        matches!(end, LinkEnd::Stopped(SimStop::StopRequested { .. })),
        "{end:?}"
    );
    let (outcome, _) = live.finish().unwrap();
    assert!(
        matches!(outcome.result, Err(NotReached::BeyondLimits { mm, .. }) if (mm - 7.5).abs() < 1e-3),
        "{outcome:?}"
    );
    assert_eq!(outcome.cycles, 1);
    let moved = (pose.to_isometry().translation.vector - start().translation.vector).norm();
    assert!(moved < 1e-3, "moved {moved} mm");
    // The port serves the next correction on the same socket.
    let live = port
        .start(FineCorrection::new(CorrectionConfig::new(
            start() * Translation3::new(0.2, 0.0, 0.0),
            Cycle::Ms4,
        )))
        .unwrap();
    let (end, _) = controller(&port);
    assert!(
        matches!(end, LinkEnd::Stopped(SimStop::StopRequested { .. })),
        "{end:?}"
    );
    assert_eq!(live.finish().unwrap().0.result, Ok(()));
}

#[test]
fn a_robot_that_never_sends_leaves_the_correction_without_a_pose() {
    let port = RsiPort::bind(
        "127.0.0.1:0".parse().unwrap(),
        Cycle::Ms12,
        Realtime::default(),
    )
    .unwrap();
    let live = port
        .start(FineCorrection::new(CorrectionConfig::new(
            start(),
            Cycle::Ms12,
        )))
        .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let (outcome, report) = live.finish().unwrap();
    assert_eq!(outcome.result, Err(NotReached::NoPose));
    assert_eq!(outcome.cycles, 0);
    assert_eq!(report.peer, None);
}
