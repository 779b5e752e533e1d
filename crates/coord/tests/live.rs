//! `coord::live` on loopback: two simulated RSI controllers over UDP in
//! real time, the master moving along a line, the slave driven from it.
#![allow(clippy::unwrap_used)]

use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use coord::live::endpoint_configs;
use coord::{Follow, FollowConfig, LiveFollow};
use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rsi::sim_link::{self, LinkEnd};
use rsi::{Cycle, Endpoint, LatencyHistogram, Mode, RsiRobotSim, SimConfig};

/// The master's flange at `t` s: standing 0.2 s, then 60 mm along Y in
/// 0.6 s (a smooth step: 150 mm/s and 1000 mm/s^2 at most), then standing.
fn master_at(t: f64) -> Isometry3<f64> {
    let u = ((t - 0.2) / 0.6).clamp(0.0, 1.0);
    let s = 60.0 * u * u * (3.0 - 2.0 * u);
    Isometry3::from_parts(
        Translation3::new(1800.0, -300.0 + s, 1200.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    )
}

fn slave_base_from_master_base() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(3600.0, 150.0, -20.0),
        UnitQuaternion::from_euler_angles(0.001, -0.002, std::f64::consts::PI),
    )
}

/// A simulated controller (`config`) on its own loopback socket sending to
/// `to` for `cycles`, `on_cycle` each cycle; returns it and how it ended.
fn controller(
    config: SimConfig,
    to: std::net::SocketAddr,
    cycles: u64,
    stop: &AtomicBool,
    on_cycle: &mut dyn FnMut(&mut RsiRobotSim, u64),
) -> (RsiRobotSim, LinkEnd) {
    let mut sim = RsiRobotSim::new(config).unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut h = LatencyHistogram::default();
    let end =
        sim_link::run_moving(&mut sim, &socket, to, Some(cycles), stop, &mut h, on_cycle).unwrap();
    (sim, end)
}

#[test]
fn the_slave_follows_the_master_over_udp() {
    let cycles = 300u64;
    let mut config = FollowConfig::new(slave_base_from_master_base(), 400.0, 30.0, None);
    // The simulated controller has no servo: a correction is where the
    // slave stands once applied.
    config.slave_lead_s = 0.0;
    config.one_way_s = 5e-5;
    let follow = Follow::new(config).unwrap();
    let target = |m: &Isometry3<f64>| follow.slave_target_in_slave_base(m);
    // The slave programmed 2 mm off where it should start.
    let slave_start = target(&master_at(0.0)) * Translation3::new(0.0, 2.0, 0.0);
    let final_target = target(&master_at(10.0));

    let (mc, sc) = endpoint_configs(Cycle::Ms4);
    let loopback = "127.0.0.1:0".parse().unwrap();
    let master_ep = Endpoint::bind(loopback, mc).unwrap();
    let slave_ep = Endpoint::bind(loopback, sc).unwrap();
    let (m_addr, s_addr) = (
        master_ep.local_addr().unwrap(),
        slave_ep.local_addr().unwrap(),
    );
    let live = LiveFollow::spawn(master_ep, slave_ep, follow.clone()).unwrap();

    let stop = AtomicBool::new(false);
    let epoch = Instant::now();
    let (master_log, slave_log, slave_end) = std::thread::scope(|scope| {
        let master = scope.spawn(|| {
            let config = SimConfig {
                start_pose: Kuka::from_isometry(&master_at(0.0)),
                ..SimConfig::default()
            };
            let mut log = Vec::new();
            let (_, end) = controller(config, m_addr, cycles, &stop, &mut |sim, k| {
                // The controller's pose at its own tick, as its IPOC says;
                // logged at the wall time the cycle ran.
                let pose = master_at(k as f64 * 0.004);
                sim.set_programmed(Kuka::from_isometry(&pose));
                log.push((epoch.elapsed().as_secs_f64(), pose));
            });
            assert_eq!(end, LinkEnd::Count);
            log
        });
        let slave = scope.spawn(|| {
            let config = SimConfig {
                start_pose: Kuka::from_isometry(&slave_start),
                mode: Mode::Absolute,
                ..SimConfig::default()
            };
            let mut log = Vec::new();
            let (sim, end) = controller(config, s_addr, cycles, &stop, &mut |sim, _| {
                log.push((epoch.elapsed().as_secs_f64(), sim.pose()))
            });
            (log, end, sim.pose(), sim.stats())
        });
        let master_log = master.join().unwrap();
        let (slave_log, end, pose, stats) = slave.join().unwrap();
        (master_log, slave_log, (end, pose, stats))
    });
    live.stop();
    let report = live.join().unwrap();
    let (end, last_pose, sim_stats) = slave_end;
    assert_eq!(end, LinkEnd::Count);
    assert!(
        report.follow.corrections > cycles / 2,
        "{:?}",
        report.follow
    );
    assert!(
        report.slave.stats.answered > cycles / 2,
        "{:?}",
        report.slave.stats
    );
    assert_eq!(report.follow.clamped, 0, "{:?}", report.follow);
    // The master stood still at the end: the slave is where it should be,
    // its 2 mm start offset corrected.
    let last = last_pose.to_isometry();
    let off = (last.translation.vector - final_target.translation.vector).norm();
    assert!(
        off < 0.01,
        "the slave ended {off} mm from its target ({sim_stats:?})"
    );
    // While moving, the slave stood where the master then wanted it (the
    // master's newest cycle before the slave's): the median over the move,
    // loose for a loaded machine (about 7 ms at the move's speed).
    let mut errors: Vec<f64> = slave_log
        .iter()
        .filter(|(t, _)| (0.3..0.7).contains(t))
        .filter_map(|(t, pose)| {
            let i = master_log
                .partition_point(|(tm, _)| tm <= t)
                .checked_sub(1)?;
            let want = target(&master_log[i].1);
            Some((pose.to_isometry().translation.vector - want.translation.vector).norm())
        })
        .collect();
    assert!(
        errors.len() > 50,
        "{} slave cycles in the move",
        errors.len()
    );
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    assert!(
        median < 1.0,
        "median follow error {median} mm over the move"
    );
    assert!(master_log.len() as u64 == cycles);
}

/// On two robots' `RsiPort`s the follow runs twice, one after the other on
/// the same sockets, and each run's follow error is measured from the
/// robots' reports: small, the slave starting where it should.
#[test]
fn the_follow_runs_on_the_robots_ports_again_and_again() {
    let cycles = 250u64;
    let loopback = "127.0.0.1:0".parse().unwrap();
    let port = || coord::RsiPort::bind(loopback, Cycle::Ms4, rsi::Realtime::default()).unwrap();
    let (master_port, slave_port) = (port(), port());
    let (m_addr, s_addr) = (
        master_port.local_addr().unwrap(),
        slave_port.local_addr().unwrap(),
    );
    for run in 0..2 {
        let mut config = FollowConfig::new(slave_base_from_master_base(), 400.0, 30.0, None);
        config.slave_lead_s = 0.0;
        config.one_way_s = 5e-5;
        let follow = Follow::new(config).unwrap();
        let slave_start = follow.slave_target_in_slave_base(&master_at(0.0));
        let live = LiveFollow::spawn_on(&master_port, &slave_port, follow).unwrap();
        let stop = AtomicBool::new(false);
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let config = SimConfig {
                    start_pose: Kuka::from_isometry(&master_at(0.0)),
                    ..SimConfig::default()
                };
                controller(config, m_addr, cycles, &stop, &mut |sim, k| {
                    sim.set_programmed(Kuka::from_isometry(&master_at(k as f64 * 0.004)));
                });
            });
            scope.spawn(|| {
                let config = SimConfig {
                    start_pose: Kuka::from_isometry(&slave_start),
                    mode: Mode::Absolute,
                    ..SimConfig::default()
                };
                controller(config, s_addr, cycles, &stop, &mut |_, _| {});
            });
        });
        live.stop();
        let report = live.join().unwrap();
        assert!(
            report.slave.stats.answered > cycles / 2,
            "run {run}: {report:?}"
        );
        assert_eq!(
            report.master_trace.samples().len() as u64,
            cycles,
            "run {run}"
        );
        let e = report.follow_error;
        assert!(e.samples > cycles / 2, "run {run}: {e:?}");
        // A late answer leaves the slave a cycle behind: 4 ms at the move's
        // 150 mm/s is 0.6 mm; loose for a loaded machine.
        let mm = e.mm.unwrap();
        assert!(mm.max < 3.0 && mm.mean < 0.5, "run {run}: {e:?}");
    }
}
