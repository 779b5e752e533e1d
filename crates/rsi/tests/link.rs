//! The endpoint and the simulated controller: over loopback UDP (bounded
//! cycle counts, port 0), and the sans-IO parts on their own: the correction
//! delay, the late limit, stale answers, the limiter, the IPOC sequence, the
//! latency histogram and the shared pose.
#![allow(clippy::unwrap_used)]

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use geom::frame::Kuka;
use rsi::sim_link::{self, LinkEnd};
use rsi::{
    Answer, Correction, Cycle, Ended, Endpoint, EndpointConfig, IpocStep, IpocTracker, Label,
    LatencyHistogram, LatestPose, Limiter, Limits, Mode, Received, RobotDoc, RsiRobotSim, Sample,
    SimConfig, SimStop, ZeroCorrection,
};

fn loopback() -> std::net::SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn at_origin() -> SimConfig {
    SimConfig {
        start_pose: Kuka::default(),
        ..SimConfig::default()
    }
}

#[test]
fn every_document_is_answered_and_counted() {
    let cycles = 100;
    let config = EndpointConfig {
        count: Some(cycles),
        wait_for_robot: Some(Duration::from_secs(10)),
        ..EndpointConfig::default()
    };
    let endpoint = Endpoint::bind(loopback(), config).unwrap();
    let target = endpoint.local_addr().unwrap();
    let running = endpoint.spawn(ZeroCorrection).unwrap();
    let mut sim = RsiRobotSim::new(at_origin()).unwrap();
    let socket = UdpSocket::bind(loopback()).unwrap();
    let mut round_trips = LatencyHistogram::default();
    let end = sim_link::run(
        &mut sim,
        &socket,
        target,
        Some(cycles),
        &AtomicBool::new(false),
        &mut round_trips,
    )
    .unwrap();
    assert_eq!(end, LinkEnd::Count);
    let report = running.join().unwrap();
    assert_eq!(report.ended, Ended::Count);
    let s = &report.stats;
    assert_eq!((s.received, s.answered), (cycles, cycles));
    assert_eq!(
        (s.missing, s.not_later, s.undecodable, s.clamped),
        (0, 0, 0, 0)
    );
    assert_eq!(s.latency.count(), cycles);
    let sim_stats = sim.stats();
    assert_eq!(sim_stats.sent, cycles);
    assert_eq!(sim_stats.answered + sim_stats.late, cycles);
    assert_eq!(round_trips.count(), sim_stats.answered);
    assert_eq!(report.peer, Some(socket.local_addr().unwrap()));
}

#[test]
fn corrections_beyond_the_limits_are_clamped_and_counted() {
    let cycles = 40;
    let config = EndpointConfig {
        count: Some(cycles),
        wait_for_robot: Some(Duration::from_secs(10)),
        ..EndpointConfig::default()
    };
    let endpoint = Endpoint::bind(loopback(), config).unwrap();
    let target = endpoint.local_addr().unwrap();
    // 2 mm a cycle along the tool's X: four times the per-cycle limit.
    let running = endpoint
        .spawn(|_doc: &RobotDoc, out: &mut Correction| out.rkorr.x = 2.0)
        .unwrap();
    let mut sim = RsiRobotSim::new(at_origin()).unwrap();
    let socket = UdpSocket::bind(loopback()).unwrap();
    sim_link::run(
        &mut sim,
        &socket,
        target,
        Some(cycles),
        &AtomicBool::new(false),
        &mut LatencyHistogram::default(),
    )
    .unwrap();
    let report = running.join().unwrap();
    assert_eq!(report.stats.clamped, cycles);
    // 0.5 mm a cycle up to the 5 mm total. The controller applies what it
    // took in time: an answer it counted late is lost, so it may stand short
    // of the total, never beyond it, and in whole steps.
    let x = sim.pose().x;
    assert!(x <= Limits::TANDEM.total_mm + 1e-9, "x = {x}");
    assert!(((x / 0.5) - (x / 0.5).round()).abs() < 1e-9, "x = {x}");
    if sim.stats().late == 0 {
        assert!((x - Limits::TANDEM.total_mm).abs() < 1e-9, "x = {x}");
    }
}

#[test]
fn undecodable_datagrams_are_counted_not_answered() {
    let config = EndpointConfig {
        count: Some(1),
        wait_for_robot: Some(Duration::from_secs(10)),
        ..EndpointConfig::default()
    };
    let endpoint = Endpoint::bind(loopback(), config).unwrap();
    let target = endpoint.local_addr().unwrap();
    let running = endpoint.spawn(ZeroCorrection).unwrap();
    let socket = UdpSocket::bind(loopback()).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    socket.send_to(b"<Rob Type=\"KUKA\">", target).unwrap();
    let doc = RobotDoc {
        ipoc: 77,
        ..RobotDoc::default()
    };
    let mut buf = [0u8; 256];
    let n = doc.encode(&mut buf).unwrap();
    socket.send_to(&buf[..n], target).unwrap();
    let mut rx = [0u8; 1024];
    let (n, _) = socket.recv_from(&mut rx).unwrap();
    let mut answer = Answer::default();
    answer.decode(&rx[..n]).unwrap();
    assert_eq!(answer.ipoc, 77);
    assert_eq!(answer.rkorr, Some(Kuka::default()));
    assert_eq!((answer.dio, answer.stop), (Some(0), Some(false)));
    let report = running.join().unwrap();
    assert_eq!(report.stats.undecodable, 1);
    assert_eq!(report.stats.answered, 1);
    assert!(report.last_undecodable.is_some());
}

#[test]
fn a_robot_that_never_comes_ends_the_wait() {
    let config = EndpointConfig {
        wait_for_robot: Some(Duration::from_millis(100)),
        ..EndpointConfig::default()
    };
    let report = Endpoint::bind(loopback(), config)
        .unwrap()
        .spawn(ZeroCorrection)
        .unwrap()
        .join()
        .unwrap();
    assert_eq!(report.ended, Ended::NoRobot);
}

#[test]
fn bad_limits_are_refused() {
    let config = EndpointConfig {
        limits: Limits {
            total_mm: f64::NAN,
            ..Limits::TANDEM
        },
        ..EndpointConfig::default()
    };
    let e = Endpoint::bind(loopback(), config).unwrap_err();
    assert!(e.to_string().contains("total_mm"), "{e}");
}

/// One bound socket serves a run with the settings it was bound with, then
/// one with other settings (another count, wider limits): no correction is
/// cut to the bound limits in the second run, and unusable settings are
/// refused before anything is served.
#[test]
fn one_socket_serves_runs_with_other_settings() {
    let bound = EndpointConfig {
        count: Some(20),
        wait_for_robot: Some(Duration::from_secs(10)),
        ..EndpointConfig::default()
    };
    let endpoint = Arc::new(Endpoint::bind(loopback(), bound).unwrap());
    let target = endpoint.local_addr().unwrap();
    let wider = EndpointConfig {
        count: Some(30),
        limits: Limits::FOLLOW,
        ..endpoint.config().clone()
    };
    let bad = EndpointConfig {
        count: Some(0),
        ..wider.clone()
    };
    let e = endpoint
        .serve_with(&bad, &mut ZeroCorrection, &AtomicBool::new(false))
        .unwrap_err();
    assert!(e.to_string().contains("count"), "{e}");
    let step = Limits::TANDEM.per_cycle_mm * 2.0;
    assert!(
        step <= Limits::FOLLOW.per_cycle_mm,
        "the test needs a step the follow limits allow"
    );
    let mut counts = Vec::new();
    for config in [None, Some(wider)] {
        let ep = Arc::clone(&endpoint);
        let server = std::thread::spawn(move || {
            let mut corrector = |_doc: &RobotDoc, out: &mut Correction| out.rkorr.x = step;
            let stop = AtomicBool::new(false);
            match config {
                None => ep.serve(&mut corrector, &stop),
                Some(c) => ep.serve_with(&c, &mut corrector, &stop),
            }
        });
        let mut sim = RsiRobotSim::new(at_origin()).unwrap();
        let socket = UdpSocket::bind(loopback()).unwrap();
        let _ = sim_link::run(
            &mut sim,
            &socket,
            target,
            Some(if counts.is_empty() { 20 } else { 30 }),
            &AtomicBool::new(false),
            &mut LatencyHistogram::default(),
        )
        .unwrap();
        let report = server.join().unwrap().unwrap();
        assert_eq!(report.ended, Ended::Count);
        counts.push((report.stats.answered, report.stats.clamped));
    }
    assert_eq!(
        counts[0],
        (20, 20),
        "the bound (Tandem) limits cut every step"
    );
    assert_eq!(counts[1], (30, 0), "the follow limits cut none");
}

fn answer_for(sim: &RsiRobotSim, rkorr: Kuka) -> Vec<u8> {
    let a = Answer {
        sen_type: Label::new("Tandem").unwrap(),
        rkorr: Some(rkorr),
        ipoc: sim.ipoc(),
        ..Answer::default()
    };
    let mut buf = [0u8; 512];
    let n = a.encode(&mut buf).unwrap();
    buf[..n].to_vec()
}

fn sent_pose(buf: &[u8]) -> Kuka {
    let mut doc = RobotDoc::default();
    doc.decode(buf).unwrap();
    doc.r_ist.unwrap()
}

#[test]
fn corrections_take_effect_after_the_robot_delay() {
    let mut sim = RsiRobotSim::new(SimConfig {
        delay_cycles: 3,
        ..at_origin()
    })
    .unwrap();
    let mut buf = [0u8; 4096];
    let mut xs = Vec::new();
    for cycle in 0..6 {
        let n = sim.next_document(&mut buf).unwrap();
        xs.push(sent_pose(&buf[..n]).x);
        let dx = if cycle == 0 { 0.25 } else { 0.0 };
        let a = answer_for(
            &sim,
            Kuka {
                x: dx,
                ..Kuka::default()
            },
        );
        assert_eq!(sim.receive(&a), Received::OnTime);
        sim.end_cycle().unwrap();
    }
    assert_eq!(xs, [0.0, 0.0, 0.0, 0.25, 0.25, 0.25]);
}

#[test]
fn the_sim_stops_at_its_late_limit() {
    let mut sim = RsiRobotSim::new(SimConfig {
        late_limit: 5,
        ..at_origin()
    })
    .unwrap();
    let mut buf = [0u8; 4096];
    for _ in 0..4 {
        sim.next_document(&mut buf).unwrap();
        sim.end_cycle().unwrap();
    }
    sim.next_document(&mut buf).unwrap();
    assert_eq!(
        sim.end_cycle(),
        Err(SimStop::LateLimit { late: 5, limit: 5 })
    );
    // Each document reports the late count so far.
    let mut doc = RobotDoc::default();
    let n = sim.next_document(&mut buf).unwrap();
    doc.decode(&buf[..n]).unwrap();
    assert_eq!(doc.delay, Some(5));
}

#[test]
fn stale_and_duplicate_answers_do_not_count() {
    let mut sim = RsiRobotSim::new(at_origin()).unwrap();
    let mut buf = [0u8; 4096];
    sim.next_document(&mut buf).unwrap();
    let old = answer_for(&sim, Kuka::default());
    // Unanswered: one late, under the limit.
    assert_eq!(sim.end_cycle(), Ok(()));
    sim.next_document(&mut buf).unwrap();
    assert!(matches!(sim.receive(&old), Received::Stale { .. }));
    let now = answer_for(&sim, Kuka::default());
    assert_eq!(sim.receive(&now), Received::OnTime);
    assert_eq!(sim.receive(&now), Received::Duplicate);
    assert!(matches!(sim.receive(b"junk"), Received::Undecodable(_)));
    sim.end_cycle().unwrap();
    let s = sim.stats();
    assert_eq!(
        (s.sent, s.answered, s.late, s.stale, s.undecodable),
        (2, 1, 1, 1, 1)
    );
}

#[test]
fn a_stop_answer_ends_corrected_motion() {
    let mut sim = RsiRobotSim::new(at_origin()).unwrap();
    let mut buf = [0u8; 4096];
    sim.next_document(&mut buf).unwrap();
    let ipoc = sim.ipoc();
    let a = Answer {
        sen_type: Label::new("Tandem").unwrap(),
        stop: Some(true),
        ipoc,
        ..Answer::default()
    };
    let n = a.encode(&mut buf).unwrap();
    assert_eq!(sim.receive(&buf[..n]), Received::OnTime);
    assert_eq!(sim.end_cycle(), Err(SimStop::StopRequested { ipoc }));
}

#[test]
fn the_limiter_follows_the_sum_in_both_modes() {
    let limits = Limits {
        per_cycle_mm: 1.0,
        total_mm: 2.5,
        ..Limits::TANDEM
    };
    let mut rel = Limiter::new(limits, Mode::Relative);
    let mut sent = Vec::new();
    for _ in 0..4 {
        let mut v = [3.0, 0.5, 0.0, 0.0, 0.0, 0.0];
        let cut = rel.cartesian(&mut v);
        sent.push((v[0], v[1], cut));
    }
    assert_eq!(
        sent,
        [
            (1.0, 0.5, true),
            (1.0, 0.5, true),
            (0.5, 0.5, true),
            (0.0, 0.5, true)
        ]
    );
    assert_eq!(rel.cartesian_sum()[0], 2.5);
    let mut v = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(!rel.cartesian(&mut [-0.2, 0.0, 0.0, 0.0, 0.0, 0.0]));
    assert!(!rel.cartesian(&mut v));
    let mut nan = [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(rel.cartesian(&mut nan));
    assert_eq!(nan[0], 0.0);

    let mut abs = Limiter::new(limits, Mode::Absolute);
    let mut v = [3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(abs.cartesian(&mut v));
    assert_eq!(v[0], 1.0);
    let mut v = [3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    abs.cartesian(&mut v);
    abs.cartesian(&mut v);
    let mut v = [3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    abs.cartesian(&mut v);
    assert_eq!(v[0], 2.5);
    let mut axes = [0.05, -0.3, 0.0, 0.0, 0.0, 0.0];
    assert!(abs.axes(&mut axes));
    assert_eq!(axes[..2], [0.05, -0.1]);
}

#[test]
fn ipoc_gaps_count_missing_documents() {
    let mut t = IpocTracker::new(4);
    assert_eq!(t.observe(100), IpocStep::InSequence);
    assert_eq!(t.observe(104), IpocStep::InSequence);
    assert_eq!(t.observe(116), IpocStep::Missing(2));
    assert_eq!(t.observe(116), IpocStep::NotLater);
    assert_eq!(t.observe(112), IpocStep::NotLater);
    assert_eq!(t.observe(120), IpocStep::InSequence);
    assert_eq!(Cycle::from_ms(12).map(Cycle::ms), Some(12));
    assert_eq!(Cycle::from_ms(8), None);
}

#[test]
fn latency_quantiles_are_nearest_rank_per_microsecond() {
    let mut h = LatencyHistogram::default();
    assert_eq!(h.quantile(0.5), Duration::ZERO);
    for us in 1..=100u64 {
        h.record(Duration::from_micros(us) - Duration::from_nanos(500));
    }
    assert_eq!(h.count(), 100);
    assert_eq!(h.quantile(0.5), Duration::from_micros(50));
    assert_eq!(h.quantile(0.99), Duration::from_micros(99));
    assert_eq!(h.max(), Duration::from_nanos(99_500));
    assert_eq!(h.quantile(1.0), h.max());
    h.record(Duration::from_secs(1));
    assert_eq!(h.max(), Duration::from_secs(1));
    assert_eq!(h.quantile(1.0), Duration::from_secs(1));
}

#[test]
fn the_latest_pose_is_read_whole() {
    let shared = Arc::new(LatestPose::new());
    assert_eq!(shared.read(), None);
    let writer = {
        let shared = Arc::clone(&shared);
        std::thread::spawn(move || {
            for k in 1..=20_000u64 {
                let v = k as f64;
                let pose = Kuka {
                    x: v,
                    y: v,
                    z: v,
                    a: v,
                    b: v,
                    c: v,
                };
                let axes = (k % 2 == 0).then_some([v; 6]);
                shared.publish_sample(&Sample {
                    pose,
                    axes,
                    ipoc: k,
                    arrival_s: v,
                });
            }
        })
    };
    let mut last = 0;
    while !writer.is_finished() || last < 20_000 {
        if let Some(s) = shared.read_sample() {
            let (p, ipoc) = (s.pose, s.ipoc);
            let v = ipoc as f64;
            assert_eq!([p.x, p.y, p.z, p.a, p.b, p.c], [v; 6], "a torn read");
            assert_eq!(s.arrival_s, v, "a torn read");
            assert_eq!(s.axes, (ipoc % 2 == 0).then_some([v; 6]), "a torn read");
            assert_eq!(shared.read().map(|r| r.1 >= ipoc), Some(true));
            assert!(ipoc >= last);
            last = ipoc;
        }
    }
    writer.join().unwrap();
}

#[test]
fn a_measured_pose_is_reported_as_ist_and_the_set_point_as_sol() {
    let mut sim = RsiRobotSim::new(at_origin()).unwrap();
    let mut buf = [0u8; 4096];
    let lagging = Kuka {
        x: -0.123_44,
        ..Kuka::default()
    };
    sim.set_measured(Some((lagging, [1.0, 2.0, 3.0, 4.0, 5.0, 6.000_04])));
    let n = sim.next_document(&mut buf).unwrap();
    let mut doc = RobotDoc::default();
    doc.decode(&buf[..n]).unwrap();
    assert_eq!(doc.r_ist.unwrap().x, -0.1234, "rounded to the precision");
    assert_eq!(doc.r_sol.unwrap().x, 0.0);
    assert_eq!(doc.ai_pos.unwrap(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(doc.as_pos.unwrap(), at_origin().start_axes);
    sim.end_cycle().unwrap();
    sim.set_measured(None);
    let n = sim.next_document(&mut buf).unwrap();
    assert_eq!(sent_pose(&buf[..n]), Kuka::default());
}
