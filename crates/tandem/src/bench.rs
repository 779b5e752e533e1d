//! `tandem bench ...`: benchmarks that print measured figures as tables.

use calib::montecarlo::{self, AccuracyRow};
use clap::Subcommand;

use crate::Failure;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The hole journal's cost: each hole's commits (every step begun and
    /// finished, the hole completed; each commit sealed and synced), and
    /// opening (the structure check and the seal's digest of every row).
    Journal {
        /// Holes in the plan.
        #[arg(long, default_value_t = 10_000)]
        holes: usize,
        /// Holes run through every step (timed).
        #[arg(long, default_value_t = 200)]
        done: usize,
        /// Folder for the journal (default: a new temporary folder; give a
        /// folder on the cell's own disk to measure its fsync).
        #[arg(long)]
        dir: Option<std::path::PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The robot link through the whole stack (codec, authentication, server,
    /// robot-sim processes) against a raw TCP echo of the same size.
    Comm {
        /// Simulated robots (robot-sim processes).
        #[arg(long, default_value_t = 2)]
        robots: u16,
        /// Broadcast rounds.
        #[arg(long, default_value_t = 2000)]
        rounds: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Calibration on the digital twin: the calibrator's error against the
    /// twin's ground truth, next to the error it predicts.
    Twin {
        /// Tracker sessions (seeds 0..N).
        #[arg(long, default_value_t = 20)]
        sessions: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Dual-robot accuracy on the twin, across seeds: each way of placing
    /// the slave, the master's and the slave's hole position and the two
    /// tools' coaxiality against the twin's truth (the runner in process,
    /// the robots over loopback sockets, as `tandem demo` runs it).
    Accuracy {
        /// Twins (seeds 1..=N).
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        /// Production holes per run.
        #[arg(long, default_value_t = 120)]
        holes: usize,
        /// The cell description (default: the shipped twin cell).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Only these methods (`paper`, `kin`, `referenced`,
        /// `kin+referenced`, `tracked`; comma-separated or repeated; default
        /// all).
        #[arg(long, value_delimiter = ',')]
        method: Vec<String>,
        /// Twins with these groups of error sources switched off (an error
        /// budget: compare with the full twin's figures). Groups:
        /// kinematics, repeatability, rail-straightness, compliance,
        /// backlash, rail-drive, thermal, mounting, fixture, skin-shape,
        /// skin-deflection, sensor-noise.
        #[arg(long, value_delimiter = ',')]
        without: Vec<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// KUKA RSI answer latency on loopback: the endpoint answering the
    /// simulated controller every cycle, unloaded and (with --load) with
    /// busy threads loading the machine.
    Rsi {
        /// Cycles per run.
        #[arg(long, default_value_t = 10_000)]
        cycles: u64,
        /// The RSI cycle in ms (4 or 12).
        #[arg(long = "cycle-ms", default_value_t = 4)]
        cycle_ms: u64,
        /// Also run with this many busy threads.
        #[arg(long, default_value_t = 0)]
        load: usize,
        /// The answering thread's SCHED_FIFO priority (1-99).
        #[arg(long = "rt-priority")]
        rt_priority: Option<u8>,
        /// Pin the answering thread to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Coordinated motion on the twin: the follow error of the paper's
    /// cooperative-motion test against the RSI cycle (4 and 12 ms) and the
    /// network jitter, and the open loop (the paper's way) beside it.
    Follow {
        /// Seed of the twin.
        #[arg(long, default_value_t = 2016)]
        seed: u64,
        /// The cell whose twin to run (default: the shipped twin cell).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Means of the added jitter (ms), comma-separated.
        #[arg(long = "jitter-ms", value_delimiter = ',', default_values_t = [0.0, 0.1, 0.25, 0.5, 1.0])]
        jitter_ms: Vec<f64>,
        /// Path speed (mm/s).
        #[arg(long = "speed-mm-s", default_value_t = 100.0)]
        speed_mm_s: f64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Prediction honesty (Monte Carlo) and registration speed.
    Calib {
        /// Monte Carlo trials per point set.
        #[arg(long, default_value_t = 10_000)]
        trials: usize,
        /// Point pairs for the timing.
        #[arg(long, default_value_t = 1_000_000)]
        pairs: usize,
        /// Timing repetitions (the median is reported).
        #[arg(long, default_value_t = 5)]
        repetitions: usize,
        /// Seed.
        #[arg(long, default_value_t = 2016)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Runs a benchmark.
pub fn run(cmd: BenchCommand) -> Result<(), Failure> {
    match cmd {
        BenchCommand::Twin { sessions, json } => twin(sessions, json)?,
        BenchCommand::Journal {
            holes,
            done,
            dir,
            json,
        } => journal_bench(holes, done, dir, json)?,
        BenchCommand::Accuracy {
            seeds,
            holes,
            config,
            method,
            without,
            json,
        } => accuracy(
            &AccuracyOptions {
                seeds,
                holes,
                config,
                methods: method,
                without,
            },
            json,
        )?,
        BenchCommand::Comm {
            robots,
            rounds,
            json,
        } => comm(robots, rounds, json)?,
        BenchCommand::Rsi {
            cycles,
            cycle_ms,
            load,
            rt_priority,
            cpu,
            json,
        } => crate::rsi_cmd::bench(
            cycles,
            cycle_ms,
            load,
            rsi::Realtime {
                fifo_priority: rt_priority,
                cpu,
            },
            json,
        )?,
        BenchCommand::Follow {
            seed,
            config,
            jitter_ms,
            speed_mm_s,
            json,
        } => follow_bench(seed, config.as_deref(), &jitter_ms, speed_mm_s, json)?,
        BenchCommand::Calib {
            trials,
            pairs,
            repetitions,
            seed,
            json,
        } => calib_bench(trials, pairs, repetitions, seed, json)?,
    }
    Ok(())
}

/// Runs `sessions` twin tracker sessions through the calibration and prints
/// the errors against the truth beside the predictions.
fn twin(sessions: u64, json: bool) -> Result<(), Failure> {
    use crate::calib_cmd::cell_pair_options;
    use sim::session::{SessionSpec, common_points_in_base1, generate, write};

    if sessions == 0 {
        return Err(Failure::input("--sessions must be at least 1"));
    }
    let mut rows = Vec::new();
    if !json {
        outln!(
            "Calibration on the digital twin: {sessions} tracker sessions (seeds 0..{sessions})"
        );
    }
    if !json {
        outln!(
            "  {:>4} {:>10} {:>10} {:>13} {:>13} {:>15} {:>15}",
            "seed",
            "base1 mm",
            "base2 mm",
            "centroid mm",
            "predicted mm",
            "far corner mm",
            "predicted mm"
        );
    }
    let (mut s_c, mut s_f, mut p_c, mut p_f) = (0.0, 0.0, 0.0, 0.0);
    let (config, _) = crate::config_cmd::cell_description(None)?;
    for seed in 0..sessions {
        let (files, truth) =
            generate(&SessionSpec::for_cell(&config.layout, seed)).map_err(Failure::other)?;
        let dir =
            std::env::temp_dir().join(format!("tandem-bench-twin-{}-{seed}", std::process::id()));
        write(&dir, &files)?;
        let result = calib::session::calibrate_session(
            &dir,
            &cell_pair_options(&config.layout),
            "twin",
            "bench",
        );
        let _ = std::fs::remove_dir_all(&dir);
        let s = result?;
        let origin = |k: usize, t: &nalgebra::Isometry3<f64>| {
            s.bases[k]
                .as_ref()
                .map(|b| (b.tracker_from_base.translation.vector - t.translation.vector).norm())
                .unwrap_or(f64::NAN)
        };
        let pts = common_points_in_base1();
        let centroid = geom::Point3::from(
            pts.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f64>>() / pts.len() as f64,
        );
        let far = s.pair.workspace_worst_corner;
        let err = |p: &geom::Point3| {
            (s.pair.base1_from_base2 * (truth.base1_from_base2.inverse() * p) - p).norm()
        };
        let (ec, ef) = (err(&centroid), err(&far));
        s_c += ec * ec;
        s_f += ef * ef;
        p_c += s.pair.predicted_centroid_mm.powi(2);
        p_f += s.pair.predicted_workspace_worst_mm.powi(2);
        let (b1, b2) = (
            origin(0, &truth.tracker_from_base1),
            origin(1, &truth.tracker_from_base2),
        );
        rows.push(serde_json::json!({
            "seed": seed, "base1_mm": b1, "base2_mm": b2,
            "centroid_mm": ec, "centroid_predicted_mm": s.pair.predicted_centroid_mm,
            "far_corner_mm": ef, "far_corner_predicted_mm": s.pair.predicted_workspace_worst_mm,
        }));
        if json {
            continue;
        }
        outln!(
            "  {:>4} {:>10.4} {:>10.4} {:>13.4} {:>13.4} {:>15.4} {:>15.4}",
            seed,
            b1,
            b2,
            ec,
            s.pair.predicted_centroid_mm,
            ef,
            s.pair.predicted_workspace_worst_mm
        );
    }
    if json {
        let report = serde_json::json!({
            "sessions": rows,
            "rms": {
                "centroid_mm": (s_c / sessions as f64).sqrt(),
                "centroid_predicted_mm": (p_c / sessions as f64).sqrt(),
                "far_corner_mm": (s_f / sessions as f64).sqrt(),
                "far_corner_predicted_mm": (p_f / sessions as f64).sqrt(),
            },
        });
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "  RMS over sessions: centroid {:.4} mm (predicted {:.4}, ratio {:.2}); far corner {:.4} mm (predicted {:.4}, ratio {:.2})",
        (s_c / sessions as f64).sqrt(),
        (p_c / sessions as f64).sqrt(),
        (s_c / p_c).sqrt(),
        (s_f / sessions as f64).sqrt(),
        (p_f / sessions as f64).sqrt(),
        (s_f / p_f).sqrt()
    );
    outln!("  base1/base2: distance of each calibrated base origin from the true one");
    Ok(())
}

/// `tandem bench comm`.
fn comm(robots: u16, rounds: usize, json: bool) -> Result<(), Failure> {
    use comm::stats::summarize;
    use std::time::Duration;

    if robots == 0 || rounds == 0 {
        return Err(Failure::input("--robots and --rounds must be at least 1"));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let (stack, raw) = rt.block_on(async {
        let sim = crate::sim_robots::start(
            robots,
            comm::link::Encoding::Binary,
            &["--speed", "instant"],
            &[],
            &[],
            Duration::from_millis(100),
        )
        .await?;
        let addrs: Vec<u16> = (1..=robots).collect();
        let stack = sim
            .supervise(crate::comm_cmd::measure(sim.cell(), &addrs, rounds))
            .await?;
        drop(sim);
        let raw = raw_echo(robots, rounds, stack.frame_bytes).await?;
        Ok::<_, Failure>((stack, raw))
    })?;
    let b = summarize(&stack.broadcast);
    let r = summarize(&raw);
    let k = summarize(&stack.skew);
    let doc = serde_json::json!({
        "robots": robots,
        "rounds": rounds,
        "frame_bytes": stack.frame_bytes,
        "stack": {"p50_ms": b.p50, "p99_ms": b.p99, "mean_ms": b.mean, "max_ms": b.max},
        "raw_echo": {"p50_ms": r.p50, "p99_ms": r.p99, "mean_ms": r.mean, "max_ms": r.max},
        "stack_over_raw_p50": b.p50 / r.p50,
        "stack_over_raw_p99": b.p99 / r.p99,
        "skew_ms": {"p50": k.p50, "p99": k.p99, "max": k.max},
        "paper_ms": {"robot1_mean": 48.14, "robot2_mean": 60.76, "single_robot": 16.6},
    });
    if json {
        outln!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
    } else {
        outln!(
            "Robot link, {robots} robot-sim processes on loopback, {rounds} broadcast rounds, {}-byte frames",
            stack.frame_bytes
        );
        outln!(
            "  {:<34} {:>10} {:>10} {:>10} {:>10}",
            "broadcast round trip",
            "p50 ms",
            "p99 ms",
            "mean ms",
            "max ms"
        );
        outln!(
            "  {:<34} {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            "tandem stack (auth, server, sim)",
            b.p50,
            b.p99,
            b.mean,
            b.max
        );
        outln!(
            "  {:<34} {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            "raw TCP echo, same size",
            r.p50,
            r.p99,
            r.mean,
            r.max
        );
        outln!(
            "  stack_over_raw_p50 {:.2}, stack_over_raw_p99 {:.2}",
            b.p50 / r.p50,
            b.p99 / r.p99
        );
        outln!(
            "  start skew of synchronised moves: p50 {:.4} ms, p99 {:.4} ms, max {:.4} ms",
            k.p50,
            k.p99,
            k.max
        );
        outln!(
            "  the paper: 48.14 ms (robot 1) and 60.76 ms (robot 2) mean response, 16.6 ms for one robot"
        );
    }
    Ok(())
}

/// A raw TCP echo round: the same bytes to every echo process, until all came back.
async fn raw_echo(robots: u16, rounds: usize, size: usize) -> Result<Vec<f64>, Failure> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(Failure::other)?;
    let addr = listener.local_addr().map_err(Failure::other)?;
    let exe = std::env::current_exe().map_err(Failure::other)?;
    let mut children = Vec::new();
    for _ in 0..robots {
        children.push(
            tokio::process::Command::new(&exe)
                .args([
                    "robot-sim",
                    "--echo",
                    "--address",
                    "0",
                    "--server",
                    &addr.to_string(),
                ])
                .kill_on_drop(true)
                .spawn()
                .map_err(Failure::other)?,
        );
    }
    let mut conns = Vec::new();
    for _ in 0..robots {
        let (s, _) = tokio::time::timeout(std::time::Duration::from_secs(20), listener.accept())
            .await
            .map_err(|_| Failure::other("echo processes did not connect"))?
            .map_err(Failure::other)?;
        let _ = s.set_nodelay(true);
        conns.push(s.into_split());
    }
    let payload = vec![0x5au8; size.max(1)];
    let mut out = Vec::with_capacity(rounds);
    let (mut readers, mut writers): (Vec<_>, Vec<_>) = conns.into_iter().unzip();
    let _ = &mut readers;
    for round in 0..rounds + 20 {
        let t0 = std::time::Instant::now();
        for w in writers.iter_mut() {
            w.write_all(&payload).await.map_err(Failure::other)?;
        }
        // Read back in turn: all writes are out, so the last read ends when
        // the slowest echo has arrived (no task spawning inflates the floor).
        let mut buf = vec![0u8; payload.len()];
        for r in readers.iter_mut() {
            r.read_exact(&mut buf).await.map_err(Failure::other)?;
        }
        let last = t0.elapsed();
        if round >= 20 {
            out.push(last.as_secs_f64() * 1000.0);
        }
    }
    drop(children);
    Ok(out)
}

/// The mean and the largest of `v` (0 for none).
fn mean_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    (
        v.iter().sum::<f64>() / v.len() as f64,
        v.iter().copied().fold(f64::MIN, f64::max),
    )
}

/// What `tandem bench accuracy` runs.
#[derive(Debug)]
struct AccuracyOptions {
    seeds: u64,
    holes: usize,
    config: Option<std::path::PathBuf>,
    /// Method keys to run; empty: all.
    methods: Vec<String>,
    /// Groups of twin error sources switched off.
    without: Vec<String>,
}

/// `tandem bench accuracy`: every placement of the slave on the same twins.
fn accuracy(opts: &AccuracyOptions, json: bool) -> Result<(), Failure> {
    use cell::process::SlavePlacement;
    use serde_json::json;

    let (seeds, holes) = (opts.seeds, opts.holes);
    if seeds == 0 || holes == 0 {
        return Err(Failure::input("--seeds and --holes must be at least 1"));
    }
    let (base, _) = crate::config_cmd::cell_description(opts.config.as_deref())?;
    // Each robot identified from this many tracker-measured poses.
    const POSES: usize = 300;
    let all = [
        (
            "paper",
            "nominal robots, slave through the calibration (the paper's)",
            SlavePlacement::Calibration,
            None,
            false,
        ),
        (
            "kin",
            "+ kinematic calibration, slave through the calibration",
            SlavePlacement::Calibration,
            Some(POSES),
            false,
        ),
        (
            "referenced",
            "nominal robots, slave referenced from its side",
            SlavePlacement::Referenced,
            None,
            false,
        ),
        (
            "kin+referenced",
            "+ kinematic calibration, slave referenced from its side",
            SlavePlacement::Referenced,
            Some(POSES),
            false,
        ),
        (
            "tracked",
            "+ both tools tracker-guided onto the hole (two-stage)",
            SlavePlacement::Referenced,
            Some(POSES),
            true,
        ),
    ];
    for m in &opts.methods {
        if !all.iter().any(|(key, ..)| key == m) {
            let keys: Vec<&str> = all.iter().map(|(key, ..)| *key).collect();
            return Err(Failure::input(format!(
                "--method {m:?} is not one of {}",
                keys.join(", ")
            )));
        }
    }
    let methods: Vec<_> = all
        .into_iter()
        .filter(|(key, ..)| opts.methods.is_empty() || opts.methods.iter().any(|m| m == key))
        .map(|(_, name, placement, identify, tracked)| (name, placement, identify, tracked))
        .collect();
    let twin_spec = |seed: u64| -> Result<sim::twin::TwinSpec, Failure> {
        opts.without
            .iter()
            .try_fold(sim::twin::TwinSpec::new(seed), |spec, group| {
                spec.without(group)
                    .map_err(|e| Failure::input(format!("--without: {e}")))
            })
    };
    // Bad groups are refused before anything runs.
    twin_spec(1)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Failure::other(format!("the async runtime: {e}")))?;
    let mut rows = Vec::new();
    for (name, placement, identify, tracked) in methods {
        let (mut pos, mut slave, mut coax, mut coax_deg) = (vec![], vec![], vec![], vec![]);
        let mut held = Vec::new();
        let mut per_seed = Vec::new();
        for seed in 1..=seeds {
            let mut cfg = base.clone();
            cfg.slave_placement = placement;
            cfg.tracker_guided = tracked;
            let dir = tempfile::tempdir()
                .map_err(|e| Failure::other(format!("a temporary folder: {e}")))?;
            let spec = twin_spec(seed)?;
            let outcome = runtime
                .block_on(twin::trial::run_trial(
                    &cfg,
                    &spec,
                    holes,
                    identify,
                    dir.path(),
                ))
                .map_err(|e| Failure::other(format!("seed {seed}, {name}: {e}")))?;
            if let Some(h) = &outcome.held {
                held.push(json!({"seed": seed, "held": h}));
            }
            let scores: Vec<runner::Score> =
                outcome.results.iter().filter_map(|r| r.score).collect();
            let c: Vec<f64> = scores.iter().map(|s| s.coaxiality_mm).collect();
            let (c_mean, c_max) = mean_max(&c);
            per_seed.push(json!({"seed": seed, "holes": scores.len(), "coaxiality_mm": {"mean": c_mean, "max": c_max}}));
            pos.extend(scores.iter().map(|s| s.master.position_mm));
            slave.extend(scores.iter().map(|s| s.slave.position_mm));
            coax.extend(c);
            coax_deg.extend(scores.iter().map(|s| s.coaxiality_deg));
        }
        let stat = |v: &[f64]| {
            let (mean, max) = mean_max(v);
            json!({"mean": mean, "max": max})
        };
        rows.push(json!({
            "method": name,
            "slave_placement": placement.as_str(),
            "kinematic_calibration_poses": identify,
            "tracker_guided": tracked,
            "holes": pos.len(),
            "position_error_mm": stat(&pos),
            "slave_position_error_mm": stat(&slave),
            "coaxiality_mm": stat(&coax),
            "coaxiality_deg": stat(&coax_deg),
            "held": held,
            "seeds": per_seed,
        }));
    }
    if json {
        let report = json!({"seeds": seeds, "holes_per_run": holes, "cell": base.cell.name, "without": opts.without, "methods": rows});
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "Dual-robot accuracy on the twin of {:?}: seeds 1..={seeds}, {holes} holes each, against the twin's truth",
        base.cell.name
    );
    if !opts.without.is_empty() {
        outln!(
            "  twin error sources switched off: {}",
            opts.without.join(", ")
        );
    }
    outln!(
        "  {:<62} {:>6} {:>15} {:>15} {:>15} {:>9} {:>5}",
        "method",
        "holes",
        "master mm",
        "slave mm",
        "coaxial mm",
        "axes deg",
        "held"
    );
    let f = |v: &serde_json::Value, k: &str| -> String {
        format!(
            "{:.3} / {:.3}",
            v[k]["mean"].as_f64().unwrap_or(f64::NAN),
            v[k]["max"].as_f64().unwrap_or(f64::NAN)
        )
    };
    for r in &rows {
        outln!(
            "  {:<62} {:>6} {:>15} {:>15} {:>15} {:>9.3} {:>5}",
            r["method"].as_str().unwrap_or(""),
            r["holes"],
            f(r, "position_error_mm"),
            f(r, "slave_position_error_mm"),
            f(r, "coaxiality_mm"),
            r["coaxiality_deg"]["max"].as_f64().unwrap_or(f64::NAN),
            r["held"].as_array().map_or(0, Vec::len)
        );
    }
    outln!(
        "  figures are mean / max over every drilled hole of every seed; axes: the largest angle between the tools"
    );
    outln!("  the paper (second, tracker-corrected positioning): coaxiality 0.109 mean, 0.144 max");
    Ok(())
}

/// `tandem bench journal`: a plan of `holes` holes, `done` of them run
/// through every step, each timed; then the journal opened again.
fn journal_bench(
    holes: usize,
    done: usize,
    dir: Option<std::path::PathBuf>,
    json: bool,
) -> Result<(), Failure> {
    use journal::{Journal, Measurements, PlannedRow, RobotId, Step};
    use std::time::Instant;
    if done > holes || holes == 0 {
        return Err(Failure::input(
            "--holes must be at least 1 and at least --done",
        ));
    }
    let tmp = tempfile::Builder::new()
        .prefix("tandem-bench-journal-")
        .tempdir_in(dir.unwrap_or_else(std::env::temp_dir))
        .map_err(|e| Failure::input(format!("--dir: {e}")))?;
    let path = tmp.path().join("journal.sqlite");
    let plan: Vec<PlannedRow> = (0..holes)
        .map(|i| PlannedRow {
            id: format!("H{i:05}"),
            seq: i as i64,
            master: [RobotId::One, RobotId::Two][i % 2],
            e1_mm: [100.0 + i as f64; 2],
            fastener: "NAS1097AD5".into(),
            stack_mm: 3.2,
        })
        .collect();
    let mut j = Journal::open(&path).map_err(Failure::other)?;
    let t = Instant::now();
    j.plan_holes(&plan).map_err(Failure::other)?;
    let plan_s = t.elapsed().as_secs_f64();
    let measured = Measurements {
        drill_depth_mm: Some(3.4),
        tool_serial: Some("DRL-1".into()),
        ..Measurements::default()
    };
    let mut per_hole = Vec::with_capacity(done);
    for h in plan.iter().take(done) {
        let t = Instant::now();
        for step in Step::ALL {
            j.begin_step(&h.id, step, &serde_json::json!({ "step": step.as_str() }))
                .map_err(Failure::other)?;
            j.finish_step(&h.id, step, &measured)
                .map_err(Failure::other)?;
        }
        j.complete_hole(&h.id, "ok").map_err(Failure::other)?;
        per_hole.push(t.elapsed().as_secs_f64());
    }
    drop(j);
    let t = Instant::now();
    let j = Journal::open(&path).map_err(Failure::other)?;
    let open_s = t.elapsed().as_secs_f64();
    drop(j);
    let t = Instant::now();
    let j = Journal::open_for_reading(&path).map_err(Failure::other)?;
    let read_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let check = j.integrity_check().map_err(Failure::other)?;
    let integrity_s = t.elapsed().as_secs_f64();
    let commits = 2 * Step::ALL.len() + 1;
    if json {
        let mean = per_hole.iter().sum::<f64>() / per_hole.len().max(1) as f64;
        let max = per_hole.iter().copied().fold(0.0, f64::max);
        let report = serde_json::json!({
            "holes": holes,
            "done": done,
            "commits_per_hole": commits,
            "plan_ms": plan_s * 1e3,
            "per_hole_ms": {"mean": mean * 1e3, "max": max * 1e3},
            "open_to_write_ms": open_s * 1e3,
            "open_to_read_ms": read_s * 1e3,
            "integrity_check_ms": integrity_s * 1e3,
            "integrity_check": check,
        });
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "Hole journal: {holes} holes planned, {done} run through every step ({commits} sealed commits per hole)"
    );
    outln!("  plan: {:.1} ms", plan_s * 1e3);
    if !per_hole.is_empty() {
        let mean = per_hole.iter().sum::<f64>() / per_hole.len() as f64;
        let max = per_hole.iter().copied().fold(0.0, f64::max);
        outln!(
            "  per hole: mean {:.1} ms, max {:.1} ms ({:.2} ms per commit)",
            mean * 1e3,
            max * 1e3,
            mean * 1e3 / commits as f64
        );
    }
    outln!(
        "  open to write: {:.1} ms; open to read: {:.1} ms (integrity_check and the seal's digest of every row)",
        open_s * 1e3,
        read_s * 1e3
    );
    outln!(
        "  PRAGMA integrity_check alone: {:.1} ms ({})",
        integrity_s * 1e3,
        check.join("; ")
    );
    Ok(())
}

/// `tandem bench calib`: prediction honesty (Monte Carlo) and registration
/// speed.
fn calib_bench(
    trials: usize,
    pairs: usize,
    repetitions: usize,
    seed: u64,
    json: bool,
) -> Result<(), Failure> {
    if trials == 0 || pairs < 3 || repetitions == 0 {
        return Err(Failure::input(
            "--trials and --repetitions must be at least 1 and --pairs at least 3",
        ));
    }
    let mut rows: Vec<AccuracyRow> = Vec::new();
    rows.extend(
        montecarlo::accuracy(
            "paper Table 1 (coplanar)",
            &montecarlo::paper_points(),
            trials,
            seed,
        )
        .map_err(Failure::other)?,
    );
    rows.extend(
        montecarlo::accuracy(
            "12 spread, 4 x 3 x 1.8 m",
            &montecarlo::spread_points(),
            trials,
            seed + 1,
        )
        .map_err(Failure::other)?,
    );
    let timing = montecarlo::timing(pairs, repetitions, seed).map_err(Failure::other)?;
    let [s1, s2] = montecarlo::stations();
    if json {
        let report = serde_json::json!({
            "trials": trials,
            "stations_mm_in_base1": [[s1.x, s1.y, s1.z], [s2.x, s2.y, s2.z]],
            "accuracy": rows.iter().map(|r| serde_json::json!({
                "set": r.set, "points": r.points, "target": r.target,
                "distance_mm": r.distance_mm, "measured_rms_mm": r.measured_rms_mm,
                "predicted_rms_mm": r.predicted_rms_mm, "fitzpatrick_rms_mm": r.fitzpatrick_rms_mm,
                "ratio": r.ratio(),
            })).collect::<Vec<_>>(),
            "timing": timing.iter().map(|t| serde_json::json!({
                "method": t.method, "pairs": t.pairs, "median_ms": t.median_ms, "min_ms": t.min_ms,
            })).collect::<Vec<_>>(),
        });
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "Registration error: Monte Carlo, {trials} trials per set, tracker noise (AT500 MPE read as 2 sigma)"
    );
    outln!(
        "  both point sets noisy, measured from stations ({:.0}, {:.0}, {:.0}) and ({:.0}, {:.0}, {:.0}) mm in BASE1",
        s1.x,
        s1.y,
        s1.z,
        s2.x,
        s2.y,
        s2.z
    );
    outln!(
        "  {:<26} {:>3} {:<20} {:>10} {:>13} {:>13} {:>13} {:>7}",
        "point set",
        "n",
        "target",
        "dist m",
        "measured mm",
        "predicted mm",
        "Fitzpatr. mm",
        "ratio"
    );
    for r in &rows {
        outln!(
            "  {:<26} {:>3} {:<20} {:>10.1} {:>13.4} {:>13.4} {:>13.4} {:>7.3}",
            r.set,
            r.points,
            r.target,
            r.distance_mm / 1000.0,
            r.measured_rms_mm,
            r.predicted_rms_mm,
            r.fitzpatrick_rms_mm,
            r.ratio()
        );
    }
    outln!("  ratio = measured / predicted (first-order propagation of each point's covariance)");
    outln!();
    outln!(
        "Registration time, {pairs} point pairs, median of {repetitions} (input checks included)"
    );
    outln!("  {:<20} {:>12} {:>12}", "method", "median ms", "min ms");
    for t in &timing {
        outln!(
            "  {:<20} {:>12.2} {:>12.2}",
            t.method,
            t.median_ms,
            t.min_ms
        );
    }
    Ok(())
}

/// `bench follow`: the follow test on clones of one calibrated twin, for
/// each cycle and jitter with RSI, and the open loop without jitter.
fn follow_bench(
    seed: u64,
    config: Option<&std::path::Path>,
    jitters_ms: &[f64],
    speed_mm_s: f64,
    json: bool,
) -> Result<(), Failure> {
    use crate::experiment_cmd::{calibrated_twin, follow_json, follow_spec};
    let (twin, geometry, cell_name) = calibrated_twin(seed, config)?;
    let mut rows = Vec::new();
    let mut cases = Vec::new();
    for cycle_ms in [4, 12] {
        for &jitter in jitters_ms {
            cases.push((false, cycle_ms, jitter, 0.0));
        }
        cases.push((false, cycle_ms, 0.0, 0.01));
    }
    for cycle_ms in [4, 12] {
        cases.push((true, cycle_ms, 0.0, 0.0));
    }
    // RSI at each cycle and jitter, and with 1 % of the datagrams lost;
    // the open loop without either.
    for (open_loop, cycle_ms, jitter, loss) in cases {
        let spec = follow_spec(cycle_ms, jitter, loss, speed_mm_s, 1000.0, open_loop, seed)?;
        let mut t = twin.clone();
        let started = std::time::Instant::now();
        let r = sim::follow::run(&mut t, &geometry, &spec).map_err(Failure::input)?;
        rows.push((r, started.elapsed().as_secs_f64()));
    }
    if json {
        let out: Vec<_> = rows
            .iter()
            .map(|(r, s)| {
                let mut v = follow_json(r);
                v["run_s"] = serde_json::json!(s);
                v
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "seed": seed,
                "cell": cell_name,
                "rows": out,
            }))
            .unwrap_or_default()
        );
        return Ok(());
    }
    outln!(
        "follow error on the twin of {cell_name:?} (seed {seed}): 1000 mm along the panel at {speed_mm_s} mm/s, scored every 2 ms against the truth (mm, mean / max)"
    );
    outln!(
        "{:<10} {:>6} {:>8} {:>5} {:>15} {:>15} {:>15} {:>12} {:>8}  {}",
        "slave",
        "cycle",
        "jitter",
        "loss",
        "follow error",
        "motion's part",
        "kinematic part",
        "late 1 / 2",
        "run s",
        "stopped"
    );
    for (r, s) in &rows {
        let mm = |m: &sim::coincidence::MeanMax| format!("{:.3} / {:.3}", m.mean, m.max);
        outln!(
            "{:<10} {:>3} ms {:>5} ms {:>4}% {:>15} {:>15} {:>15} {:>12} {:>8.2}  {}",
            match r.mode {
                sim::follow::FollowMode::Rsi => "RSI",
                sim::follow::FollowMode::OpenLoop => "open loop",
            },
            r.cycle_ms,
            r.jitter_ms,
            r.loss * 100.0,
            mm(&r.follow_error_mm),
            mm(&r.dynamic_error_mm),
            mm(&r.static_error_mm),
            format!("{} / {}", r.late[0], r.late[1]),
            s,
            r.stopped.as_deref().unwrap_or("-")
        );
    }
    outln!(
        "(the paper's largest follow error: {} mm; jitter: the mean of an exponential delay added to every datagram each way; loss: the chance a datagram is lost; a controller stops at 100 late answers)",
        sim::follow::PAPER_MAX_MM
    );
    Ok(())
}
