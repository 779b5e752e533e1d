//! `tandem robot-sim --rsi`, `tandem ping --rsi` and `tandem bench rsi`:
//! KUKA RSI on the command line. Glue: the codec, the endpoint and the
//! simulated controller are the `rsi` crate's.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Args;
use rsi::sim_link::{self, LinkEnd};
use rsi::{
    Cycle, CycleStats, Ended, Endpoint, EndpointConfig, LatencyHistogram, Realtime, Report,
    RsiRobotSim, SimConfig, SimStats, SimStop, ZeroCorrection,
};
use serde_json::json;

use crate::Failure;

/// The options of `tandem robot-sim --rsi`.
#[derive(Debug, Args)]
pub struct RsiSimArgs {
    /// Be a KUKA controller speaking RSI to the endpoint at this address
    /// (HOST:PORT) instead of a cell robot.
    #[arg(long, value_name = "ADDR")]
    pub rsi: Option<SocketAddr>,
    /// The RSI cycle in ms: 4, or 12 for older controllers (with --rsi).
    #[arg(long = "cycle-ms", default_value_t = 4, requires = "rsi")]
    pub cycle_ms: u64,
    /// Cycles from an answer to its correction's effect (with --rsi).
    #[arg(long = "delay-cycles", default_value_t = 2, requires = "rsi")]
    pub delay_cycles: usize,
    /// Late answers after which the controller stops, as the RSI Ethernet
    /// object's Timeout (with --rsi).
    #[arg(long = "late-limit", default_value_t = rsi::robot_sim::DEFAULT_LATE_LIMIT, requires = "rsi")]
    pub late_limit: u64,
    /// Send this many cycles, then end (with --rsi; default: until stopped).
    #[arg(long, requires = "rsi")]
    pub count: Option<u64>,
    /// `RSI_ON`'s correction mode: `relative` (each answer adds) or
    /// `absolute` (each answer is the whole correction, as `tandem follow`
    /// drives a slave) (with --rsi).
    #[arg(long = "rsi-mode", default_value = "relative", requires = "rsi")]
    pub rsi_mode: String,
    /// Print the controller's counts as JSON (with --rsi).
    #[arg(long, requires = "rsi")]
    pub json: bool,
}

/// The RSI options of `tandem ping`.
#[derive(Debug, Args)]
pub struct RsiPingArgs {
    /// Answer KUKA RSI documents on --listen (UDP) with zero corrections and
    /// print the cycle statistics.
    #[arg(long, requires = "listen")]
    pub rsi: bool,
    /// The robot's RSI cycle in ms: 4, or 12 (with --rsi).
    #[arg(long = "cycle-ms", default_value_t = 4, requires = "rsi")]
    pub cycle_ms: u64,
    /// Run the answering thread at this SCHED_FIFO priority, 1-99 (with
    /// --rsi; needs CAP_SYS_NICE, reported if refused).
    #[arg(long = "rt-priority", requires = "rsi")]
    pub rt_priority: Option<u8>,
    /// Pin the answering thread to this CPU (with --rsi).
    #[arg(long, requires = "rsi")]
    pub cpu: Option<usize>,
}

pub(crate) fn cycle(ms: u64) -> Result<Cycle, Failure> {
    Cycle::from_ms(ms)
        .ok_or_else(|| Failure::input(format!("--cycle-ms {ms}: RSI cycles are 4 or 12 ms")))
}

fn latency_json(l: &LatencyHistogram) -> serde_json::Value {
    json!({"p50": ms(l.quantile(0.5)), "p99": ms(l.quantile(0.99)), "max": ms(l.max()), "mean": ms(l.mean())})
}

fn sim_json(s: &SimStats, round_trips: &LatencyHistogram, ended: &str) -> serde_json::Value {
    json!({"sent": s.sent, "answered": s.answered, "late": s.late, "stale": s.stale, "undecodable": s.undecodable, "round_trip_ms": latency_json(round_trips), "ended": ended})
}

/// Runs `tandem robot-sim --rsi ADDR`.
pub fn robot_sim(args: &RsiSimArgs, target: SocketAddr) -> Result<(), Failure> {
    if args.count == Some(0) {
        return Err(Failure::input("--count must be at least 1"));
    }
    let mode = match args.rsi_mode.as_str() {
        "relative" => rsi::Mode::Relative,
        "absolute" => rsi::Mode::Absolute,
        other => {
            return Err(Failure::input(format!(
                "--rsi-mode {other:?}: relative or absolute"
            )));
        }
    };
    let config = SimConfig {
        cycle: cycle(args.cycle_ms)?,
        delay_cycles: args.delay_cycles,
        late_limit: args.late_limit,
        mode,
        ..SimConfig::default()
    };
    let mut sim = RsiRobotSim::new(config).map_err(Failure::input)?;
    let local: SocketAddr = if target.is_ipv4() {
        SocketAddr::from(([0, 0, 0, 0], 0))
    } else {
        SocketAddr::from(([0u16; 8], 0))
    };
    let socket = UdpSocket::bind(local).map_err(|e| Failure::other(format!("{local}: {e}")))?;
    let mut round_trips = LatencyHistogram::default();
    let end = sim_link::run(
        &mut sim,
        &socket,
        target,
        args.count,
        &AtomicBool::new(false),
        &mut round_trips,
    )
    .map_err(Failure::other)?;
    let s = sim.stats();
    let ended = match end {
        LinkEnd::Count => "count",
        LinkEnd::Stopped(SimStop::StopRequested { .. }) => "stop requested",
        LinkEnd::Stopped(SimStop::LateLimit { .. }) => "late limit",
        LinkEnd::Interrupted => "interrupted",
    };
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&sim_json(&s, &round_trips, ended)).unwrap_or_default()
        );
    } else {
        outln!(
            "RSI controller (simulated) to {target}: {} documents sent, {} answered in time, {} late, {} stale answers, {} undecodable; round trip p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            s.sent,
            s.answered,
            s.late,
            s.stale,
            s.undecodable,
            ms(round_trips.quantile(0.5)),
            ms(round_trips.quantile(0.99)),
            ms(round_trips.max())
        );
    }
    match end {
        LinkEnd::Stopped(stop @ SimStop::LateLimit { .. }) => Err(Failure::other(format!(
            "robot-sim: {stop}, after {} documents to {target}",
            s.sent
        ))),
        _ => Ok(()),
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

fn ended_name(e: Ended) -> &'static str {
    match e {
        Ended::Count => "count",
        Ended::Stopped => "stopped",
        Ended::RobotSilent => "robot silent",
        Ended::NoRobot => "no robot",
    }
}

fn stats_json(s: &CycleStats) -> serde_json::Value {
    let l = &s.latency;
    json!({
        "received": s.received,
        "answered": s.answered,
        "late": s.late,
        "missing": s.missing,
        "not_later": s.not_later,
        "undecodable": s.undecodable,
        "clamped": s.clamped,
        "other_peers": s.other_peers,
        "robot_late": s.robot_late,
        "latency_ms": latency_json(l),
    })
}

/// The `tandem ping --rsi` JSON document.
pub(crate) fn report_json(r: &Report, config: &EndpointConfig) -> serde_json::Value {
    let mut j = stats_json(&r.stats);
    j["cycle_ms"] = json!(config.cycle.ms());
    j["late_after_ms"] = json!(ms(config.late_after));
    j["peer"] = json!(r.peer.map(|p| p.to_string()));
    j["ended"] = json!(ended_name(r.ended));
    j["realtime"] = json!({"fifo": r.realtime.fifo.to_string(), "cpu": r.realtime.cpu.to_string()});
    j
}

pub(crate) fn print_report(r: &Report, config: &EndpointConfig, what: &str) {
    let s = &r.stats;
    let l = &s.latency;
    outln!(
        "RSI cycle statistics ({what}), robot {}",
        r.peer.map_or_else(|| "none".to_string(), |p| p.to_string())
    );
    outln!(
        "  documents {}, answered {}, late {} (answer after {:.1} ms), missing {}, not later {}, undecodable {}, other senders {}",
        s.received,
        s.answered,
        s.late,
        ms(config.late_after),
        s.missing,
        s.not_later,
        s.undecodable,
        s.other_peers
    );
    outln!(
        "  answer latency: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, mean {:.3} ms",
        ms(l.quantile(0.5)),
        ms(l.quantile(0.99)),
        ms(l.max()),
        ms(l.mean())
    );
    if let Some(d) = s.robot_late {
        outln!("  the robot's own count of late answers (Delay): {d}");
    }
    outln!(
        "  real time: SCHED_FIFO {}, CPU pinning {}",
        r.realtime.fifo,
        r.realtime.cpu
    );
}

/// Runs `tandem ping --rsi --listen ADDR`.
pub fn ping(
    args: &RsiPingArgs,
    listen: SocketAddr,
    count: Option<usize>,
    json: bool,
) -> Result<(), Failure> {
    if count == Some(0) {
        return Err(Failure::input("--count must be at least 1"));
    }
    let config = EndpointConfig {
        count: count.map(|c| c as u64),
        wait_for_robot: Some(Duration::from_secs(600)),
        realtime: Realtime {
            fifo_priority: args.rt_priority,
            cpu: args.cpu,
        },
        ..EndpointConfig::new(cycle(args.cycle_ms)?)
    };
    let endpoint = Endpoint::bind(listen, config.clone()).map_err(Failure::input)?;
    let bound = endpoint.local_addr().map_err(Failure::other)?;
    eprintln!("rsi: listening on {bound}");
    let report = endpoint
        .spawn(ZeroCorrection)
        .and_then(rsi::Running::join)
        .map_err(Failure::other)?;
    if report.ended == Ended::NoRobot {
        return Err(Failure::other(format!(
            "no robot sent an RSI document to {bound} within 600 s"
        )));
    }
    if json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&report_json(&report, &config)).unwrap_or_default()
        );
    } else {
        print_report(&report, &config, "answers with zero correction");
    }
    Ok(())
}

/// One run of `tandem bench rsi`.
struct BenchRun {
    load: usize,
    report: Report,
    sim: SimStats,
    round_trips: LatencyHistogram,
}

fn bench_once(
    cycles: u64,
    cycle: Cycle,
    load: usize,
    realtime: Realtime,
) -> Result<BenchRun, Failure> {
    let config = EndpointConfig {
        count: Some(cycles),
        wait_for_robot: Some(Duration::from_secs(10)),
        realtime,
        ..EndpointConfig::new(cycle)
    };
    let endpoint =
        Endpoint::bind(SocketAddr::from(([127, 0, 0, 1], 0)), config).map_err(Failure::other)?;
    let target = endpoint.local_addr().map_err(Failure::other)?;
    let stop = Arc::new(AtomicBool::new(false));
    let busy: Vec<_> = (0..load)
        .map(|_| {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                }
            })
        })
        .collect();
    let running = endpoint.spawn(ZeroCorrection).map_err(Failure::other)?;
    // The controller's side on a thread of its own, at the same SCHED_FIFO
    // priority as the endpoint (a controller's RSI runs in real time); not
    // pinned, so that it does not share the endpoint's CPU.
    let controller = std::thread::Builder::new()
        .name("rsi-controller".to_string())
        .spawn(move || {
            rsi::realtime::apply_to_current_thread(&Realtime {
                cpu: None,
                ..realtime
            });
            let mut sim = RsiRobotSim::new(SimConfig {
                cycle,
                late_limit: u64::MAX,
                ..SimConfig::default()
            })
            .map_err(Failure::other)?;
            let socket =
                UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0))).map_err(Failure::other)?;
            let mut round_trips = LatencyHistogram::default();
            sim_link::run(
                &mut sim,
                &socket,
                target,
                Some(cycles),
                &AtomicBool::new(false),
                &mut round_trips,
            )
            .map_err(Failure::other)?;
            Ok::<_, Failure>((sim.stats(), round_trips))
        })
        .map_err(Failure::other)?;
    let link = controller
        .join()
        .unwrap_or_else(|_| Err(Failure::other("the simulated controller's thread panicked")));
    running.stop();
    let report = running.join().map_err(Failure::other);
    stop.store(true, Ordering::Relaxed);
    for b in busy {
        let _ = b.join();
    }
    let (sim, round_trips) = link?;
    Ok(BenchRun {
        load,
        report: report?,
        sim,
        round_trips,
    })
}

/// Runs `tandem bench rsi`.
pub fn bench(
    cycles: u64,
    cycle_ms: u64,
    load: usize,
    realtime: Realtime,
    json: bool,
) -> Result<(), Failure> {
    if cycles == 0 {
        return Err(Failure::input("--cycles must be at least 1"));
    }
    let cycle = cycle(cycle_ms)?;
    let mut runs = vec![bench_once(cycles, cycle, 0, realtime)?];
    if load > 0 {
        runs.push(bench_once(cycles, cycle, load, realtime)?);
    }
    if json {
        let rows: Vec<_> = runs
            .iter()
            .map(|r| {
                let mut j = stats_json(&r.report.stats);
                j["busy_threads"] = json!(r.load);
                j["controller"] = sim_json(&r.sim, &r.round_trips, "count");
                j
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &json!({"cycles": cycles, "cycle_ms": cycle.ms(), "runs": rows})
            )
            .unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "RSI answer latency on loopback: {cycles} cycles of {} ms, the endpoint answering the simulated controller (receive to answer sent)",
        cycle.ms()
    );
    outln!(
        "  {:>7} | {:>8} {:>8} {:>8} {:>5} {:>7} | {:>8} {:>8} {:>8} {:>6}",
        "busy",
        "p50 ms",
        "p99 ms",
        "max ms",
        "late",
        "missing",
        "rt p50",
        "rt p99",
        "rt max",
        "late"
    );
    outln!(
        "  {:>7} | {:^40} | {:^34}",
        "threads",
        "endpoint: receive to answer sent",
        "controller: round trip"
    );
    for r in &runs {
        let s = &r.report.stats;
        let t = &r.round_trips;
        outln!(
            "  {:>7} | {:>8.3} {:>8.3} {:>8.3} {:>5} {:>7} | {:>8.3} {:>8.3} {:>8.3} {:>6}",
            r.load,
            ms(s.latency.quantile(0.5)),
            ms(s.latency.quantile(0.99)),
            ms(s.latency.max()),
            s.late,
            s.missing,
            ms(t.quantile(0.5)),
            ms(t.quantile(0.99)),
            ms(t.max()),
            r.sim.late
        );
    }
    outln!(
        "  endpoint late: answers sent more than {} ms after their document arrived; controller late: cycles without their answer in time; real time: SCHED_FIFO {}, CPU {}",
        cycle.ms(),
        runs[0].report.realtime.fifo,
        runs[0].report.realtime.cpu
    );
    Ok(())
}
