//! `tandem demo`: the cell's main job on the digital twin, end to end.
//!
//! It reads a cell description (`--config`, else the shipped twin cell
//! `data/cell/twin.toml`), builds the twin of that cell (`sim::twin`: the
//! robots with their errors, the panel with a fixture error, the sensors),
//! calibrates the base frames from a tracker session measured on the twin's
//! own robots, plans the twin's hole program on the cell geometry, starts the
//! cell server and two `tandem robot-sim` processes on loopback, and runs the
//! program with the runner (`runner`), the same hole cycle `tandem run`
//! drives on a real cell. The devices are the simulated bus, fed by the twin
//! with what the laser sensors and the line scanner see; every hole is scored
//! against the twin's truth.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use cell::layout::CellGeometry;
use cell::plan::{PlanOptions, plan};
use clap::Args;
use devices::{Devices, cell_layout};
use devices_sim::{SimBus, SimConfig};
use journal::Journal;
use runner::{Outcome, Pace, Runner};
use serde_json::json;
use sim::twin::{Twin, TwinSpec};
use twin::{Injection, TwinWorld};

use crate::Failure;

/// `tandem demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Production holes to drill (taken from the panel's pattern, both sides).
    #[arg(long, default_value_t = 24)]
    holes: usize,
    /// Seed of the twin.
    #[arg(long, default_value_t = 2016)]
    seed: u64,
    /// Folder for the journal, the report and the plots (default: a new
    /// folder `demo-runs/<UTC time>` in the current directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Simulated speed: a factor on real time, or "max" (moves take no wall time).
    #[arg(long, default_value = "max")]
    speed: String,
    /// Continue an interrupted demo from the journal in this folder (on the
    /// cell description it started with).
    #[arg(long, conflicts_with_all = ["holes", "config"])]
    resume: Option<PathBuf>,
    /// The cell description to build the twin of (the cell config `tandem
    /// run` reads; its layout, end effector and tolerances are used).
    /// Default: the shipped twin cell, `tandem config twin`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Wait for an operator's Start (HMI or OPC UA) instead of starting at once.
    #[arg(long)]
    wait_start: bool,
    /// The operator interfaces.
    #[command(flatten)]
    operator: crate::operator::OperatorArgs,
    /// Fault injection for tests: KIND@N with KIND spindle-jam, feeder-empty,
    /// clamp-lost or robot-lost, before the N-th hole (0-based) of this run;
    /// or rsi-down: robot 2's RSI documents go where nothing answers (its
    /// RSI network down), from the start.
    #[arg(long, hide = true)]
    inject: Vec<String>,
    /// Print the report (what `report.json` holds) on standard output
    /// instead of the summary.
    #[arg(long)]
    json: bool,
}

/// The fault of robot 2's RSI network down (`--inject rsi-down`).
const RSI_DOWN: &str = "rsi-down";

fn parse_injection(s: &str) -> Result<(usize, Injection), Failure> {
    let (kind, at) = s
        .split_once('@')
        .ok_or_else(|| Failure::input(format!("--inject {s}: expected KIND@N")))?;
    let at: usize = at
        .parse()
        .map_err(|_| Failure::input(format!("--inject {s}: \"{at}\" is not a hole number")))?;
    let what = match kind {
        "spindle-jam" => Injection::Device(devices_sim::Fault::SpindleJam(devices::RobotId::One)),
        "feeder-empty" => Injection::Device(devices_sim::Fault::FeederEmpty),
        "clamp-lost" => Injection::Device(devices_sim::Fault::ClampLost(devices::RobotId::Two)),
        "robot-lost" => Injection::RobotLost,
        other => {
            return Err(Failure::input(format!(
                "--inject {s}: unknown fault \"{other}\""
            )));
        }
    };
    Ok((at, what))
}

/// Calibrates the twin's bases from a tracker session measured on its own
/// robots; writes the session and `calibration.json` into `out`; the cell
/// geometry with that calibration, the pair's report and the calibration.
pub(crate) fn calibrate_twin(
    twin: &mut Twin,
    config: &cellconfig::CellConfig,
    out: &Path,
) -> Result<
    (
        CellGeometry,
        serde_json::Value,
        calib::calfile::CalibrationFile,
    ),
    Failure,
> {
    let (files, _truth) = twin.tracker_session().map_err(Failure::other)?;
    let session_dir = out.join("tracker-session");
    sim::session::write(&session_dir, &files)?;
    let s = calib::session::calibrate_session(
        &session_dir,
        &crate::calib_cmd::cell_pair_options(&config.layout),
        "twin tracker (AT500 model)",
        &humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
    )?;
    let cal_path = out.join("calibration.json");
    s.calibration.write(&cal_path)?;
    let geometry = config
        .geometry_from(&s.calibration, &cal_path)
        .map_err(Failure::input)?;
    Ok((geometry, calib::report::pair_json(&s.pair), s.calibration))
}

/// Runs `tandem demo`.
pub fn demo(args: DemoArgs) -> Result<(), Failure> {
    let out = match (&args.resume, &args.out) {
        (Some(r), _) => r.clone(),
        (None, Some(o)) => o.clone(),
        (None, None) => {
            let stamp = humantime::format_rfc3339_seconds(std::time::SystemTime::now())
                .to_string()
                .replace(':', "-");
            PathBuf::from("demo-runs").join(stamp)
        }
    };
    // The operator interfaces' ports first: a busy one writes nothing.
    let reserved = args.operator.reserve(&out.display().to_string())?;
    let db = out.join("journal.sqlite");
    let resuming = args.resume.is_some();
    if resuming && !db.is_file() {
        return Err(Failure::input(format!(
            "{}: no journal to resume",
            db.display()
        )));
    }
    if resuming {
        let holes = Journal::open_for_reading(&db)
            .and_then(|j| j.holes())
            .map_err(|e| Failure::input(format!("{}: {e}", db.display())))?;
        if let Some(line) = finished(&db, &holes) {
            if args.json {
                outln!("{}", json!({ "nothing_to_do": line }));
            } else {
                outln!("{line}");
            }
            return Ok(());
        }
    }
    if !resuming && db.exists() {
        return Err(Failure::input(format!(
            "{} already holds a journal: resume it with --resume {}, or choose another --out",
            out.display(),
            out.display()
        )));
    }
    // A fresh run reads its cell description first: a bad one writes nothing.
    let fresh_description = if resuming {
        None
    } else {
        Some(crate::config_cmd::cell_description(args.config.as_deref())?)
    };
    // A fresh run builds its twin now: a panel with fewer holes than asked
    // for is bad input, refused before anything is written.
    let fresh_twin = match &fresh_description {
        Some((config, _)) => {
            let twin =
                Twin::new(&config.layout, &TwinSpec::new(args.seed)).map_err(Failure::input)?;
            let available = twin.panel.production_holes().count();
            if args.holes > available {
                return Err(Failure::input(format!(
                    "--holes {}: the panel has {available} production holes; ask for at most {available}",
                    args.holes
                )));
            }
            Some(twin)
        }
        None => None,
    };
    std::fs::create_dir_all(&out).map_err(|e| Failure::other(format!("{}: {e}", out.display())))?;
    if let Some((_, text)) = &fresh_description {
        // The demo's settings go into a new journal under a temporary name,
        // which is renamed into place only once they are durable: a journal
        // at `db` always knows how to resume, however early a run was killed.
        let fresh = out.join("journal.sqlite.new");
        for f in ["", "-wal", "-shm", ".seal"] {
            let _ = std::fs::remove_file(out.join(format!("journal.sqlite.new{f}")));
        }
        {
            let mut j = Journal::open(&fresh).map_err(Failure::input)?;
            let settings =
                json!({"seed": args.seed, "holes": args.holes, "config": text}).to_string();
            j.set_meta("demo", &settings).map_err(Failure::other)?;
        }
        for f in ["-wal", "-shm", ".seal"] {
            let side = out.join(format!("journal.sqlite.new{f}"));
            if side.exists() {
                std::fs::rename(&side, out.join(format!("journal.sqlite{f}")))
                    .map_err(|e| Failure::other(format!("{}: {e}", side.display())))?;
            }
        }
        std::fs::rename(&fresh, &db)
            .map_err(|e| Failure::other(format!("{}: {e}", db.display())))?;
    }
    let mut journal = Journal::open(&db).map_err(Failure::input)?;
    let settings: serde_json::Value = journal
        .get_meta("demo")
        .map_err(Failure::other)?
        .and_then(|s| serde_json::from_str(&s).ok())
        .ok_or_else(|| {
            Failure::input(format!(
                "{}: not a demo journal (no demo settings)",
                db.display()
            ))
        })?;
    let (seed, holes) = match (settings["seed"].as_u64(), settings["holes"].as_u64()) {
        (Some(s), Some(h)) => (s, h as usize),
        _ => {
            return Err(Failure::input(format!(
                "{}: the demo settings are incomplete",
                db.display()
            )));
        }
    };
    // The cell description the run started with (a resume works on the same
    // cell); journals from before it was kept are the shipped twin's.
    let config = match fresh_description {
        Some((config, _)) => config,
        None => {
            let text = settings["config"]
                .as_str()
                .unwrap_or(sim::twin::TWIN_CELL_TOML);
            cellconfig::CellConfig::parse(text, &db.with_extension("sqlite (its cell)"))
                .map_err(Failure::input)?
        }
    };
    let (speed, factor) = match args.speed.as_str() {
        "max" => ("instant".to_string(), None),
        s => match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => (s.to_string(), Some(f)),
            _ => {
                return Err(Failure::input(format!(
                    "--speed: \"{s}\" is neither a positive number nor \"max\""
                )));
            }
        },
    };
    if args.wait_start && !args.operator.any() {
        return Err(Failure::input(
            "--wait-start needs an operator interface to start from: add --hmi or --opcua",
        ));
    }
    let rsi_down = args.inject.iter().any(|s| s == RSI_DOWN);
    let injections: Vec<(usize, Injection)> = args
        .inject
        .iter()
        .filter(|s| *s != RSI_DOWN)
        .map(|s| parse_injection(s))
        .collect::<Result<_, _>>()?;
    let wall = Instant::now();
    let mut twin = match fresh_twin {
        Some(t) => t,
        None => Twin::new(&config.layout, &TwinSpec::new(seed)).map_err(Failure::input)?,
    };
    let (geometry, pair_report, _) = calibrate_twin(&mut twin, &config, &out)?;
    let program = twin.program(holes);
    cell::program::require_references(&program, 3).map_err(Failure::input)?;
    calib::calfile::write_atomic(
        &out.join("program.csv"),
        cell::program::to_csv(&program).as_bytes(),
    )?;
    let times = PlanOptions::default();
    let plan = plan(&program, &geometry, &times).map_err(Failure::input)?;
    // Plan the holes into the journal: on a resume this is a no-op when the
    // plan is already there (and completes it when a run died before).
    let rows = runner::planned_rows(&plan, &program);
    journal.plan_holes(&rows).map_err(Failure::other)?;
    let recovery = if resuming {
        Some(journal.recover().map_err(Failure::other)?)
    } else {
        None
    };

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let layout = cell_layout().map_err(Failure::other)?;
    // The twin feeds the lasers and the scanner (with its sensor models'
    // noise); the bus passes their readings on as they are.
    let bus_config = SimConfig {
        stack_mm: geometry.panel.thickness_mm,
        ..SimConfig::instant()
    };
    let bus = SimBus::new(&layout, bus_config, seed).map_err(Failure::other)?;
    let devices = Devices::new(&layout, bus).map_err(Failure::other)?;
    let hub = control::Hub::new(crate::operator::initial_snapshot(
        &program,
        &geometry,
        "twin panel",
        Some(crate::operator::calibration_view(pair_report).map_err(Failure::other)?),
    ));
    hub.set_journal(Some(db.clone()));
    if !args.wait_start {
        hub.command(control::Command::Start, &control::Identity::local())
            .map_err(Failure::other)?;
    }
    let outcome = rt.block_on(async {
        let servers = crate::operator::start(&args.operator, reserved, &hub, &out, None).await?;
        // The robots' RSI ports for fine corrections, where the config has
        // them: each robot-sim is told its own.
        let ports = crate::fine_rsi::bind(&config)?;
        let mut rsi_args = crate::fine_rsi::robot_sim_args(&ports)?;
        // Robot 2's RSI network down: its documents go to a socket that
        // reads nothing (kept open for the run).
        let unanswered = match rsi_down {
            true => Some(std::net::UdpSocket::bind("127.0.0.1:0").map_err(Failure::other)?),
            false => None,
        };
        if let (Some(u), Some(args)) = (&unanswered, rsi_args.get_mut(1))
            && args.len() >= 2
        {
            args[1] = u.local_addr().map_err(Failure::other)?.to_string();
        }
        let sim = crate::sim_robots::start(
            2,
            comm::link::Encoding::Binary,
            &["--speed", &speed],
            &rsi_args,
            &[],
            Duration::from_millis(100),
        )
        .await?;
        let cell = sim.cell();
        crate::operator::watch_robots(cell, &hub);
        crate::operator::interrupt_aborts(&hub);
        if args.wait_start {
            eprintln!("tandem: waiting for an operator's Start (HMI or OPC UA)");
        }
        let twin_errors = twin.error_sources();
        // Losing robot 2: its robot-sim process dies (as a controller crash
        // would); any other exit of a robot process stops the run.
        let mut world = TwinWorld::new(twin, injections, sim.killer(2));
        if config.tracker_guided {
            world = world.with_trackers();
        }
        let accuracy = world.accuracy();
        let mut run = Runner::new(
            cell,
            devices,
            world,
            hub.clone(),
            geometry,
            config.tolerances,
            times,
            Pace::from_speed(factor),
        )
        .with_slave_placement(config.slave_placement)
        .with_tracker_guidance(config.tracker_guided)
        .with_rsi(ports);
        let bar = indicatif::ProgressBar::new(plan.steps.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} holes {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_position(
            journal
                .holes()
                .map(|r| {
                    r.iter()
                        .filter(|h| h.state != journal::HoleState::Planned)
                        .count() as u64
                })
                .unwrap_or(0),
        );
        let outcome = sim
            .supervise(async {
                run.run_program(&mut journal, &plan, &program, |id, r| {
                    if let Some(s) = r.and_then(|r| r.score) {
                        bar.set_message(format!(
                            "{id} at {:.3} mm, tools {:.3} mm apart",
                            s.master.position_mm, s.coaxiality_mm
                        ));
                    }
                    bar.inc(1);
                })
                .await
                .map_err(Failure::from)
            })
            .await?;
        bar.finish_and_clear();
        Ok::<_, Failure>((outcome, twin_errors, accuracy.summary(), servers))
    })?;
    // The job's wall time: serving on afterwards is not part of it.
    let wall_s = wall.elapsed().as_secs_f64();
    let (outcome, twin_errors, [abs1, abs2], servers) = outcome;
    // The summary and the report come when the job ends; with
    // --keep-serving the operator interfaces then serve on (the runtime's
    // workers keep their tasks going) until interrupted.
    let serve_on = || servers.serve_on(&rt, args.operator.keep_serving);
    let Outcome {
        results,
        references,
        held,
        holds,
        loop_s,
        response_ms,
        fine,
    } = outcome;
    let overhead_ms = if results.is_empty() {
        0.0
    } else {
        loop_s * 1000.0 / results.len() as f64
    };
    let records = journal.holes().map_err(Failure::other)?;
    let count = |s: journal::HoleState| records.iter().filter(|r| r.state == s).count();
    // The truth of every drilled hole, from the journal (a resumed run
    // counts the holes drilled before the stop too), in drilling order.
    let truth = |f: fn(&journal::HoleRecord) -> Option<f64>| -> Vec<f64> {
        records.iter().filter_map(f).collect()
    };
    let pos = truth(|r| r.truth_position_mm);
    let nrm = truth(|r| r.truth_normal_deg);
    let slave_pos = truth(|r| r.truth_slave_position_mm);
    let slave_nrm = truth(|r| r.truth_slave_normal_deg);
    let coax = truth(|r| r.truth_coaxiality_mm);
    let coax_deg = truth(|r| r.truth_coaxiality_deg);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let cycle: Vec<f64> = results.iter().map(|r| r.modelled_s).collect();
    let journal_cycle: Vec<f64> = results.iter().filter_map(|r| r.journal_s).collect();
    let resp = comm::stats::summarize(&response_ms);
    let report = json!({
        "holes_total": records.len(),
        "holes_done": count(journal::HoleState::Done),
        "holes_needing_inspection": count(journal::HoleState::NeedsInspection),
        "holes_skipped": count(journal::HoleState::Skipped),
        "holes_scrapped": count(journal::HoleState::Scrapped),
        "position_error_mm": {"mean": mean(&pos), "max": max(&pos)},
        "normal_error_deg": {"mean": mean(&nrm), "max": max(&nrm)},
        "slave_position_error_mm": {"mean": mean(&slave_pos), "max": max(&slave_pos)},
        "slave_normal_error_deg": {"mean": mean(&slave_nrm), "max": max(&slave_nrm)},
        "coaxiality_mm": {"mean": mean(&coax), "max": max(&coax)},
        "coaxiality_deg": {"mean": mean(&coax_deg), "max": max(&coax_deg)},
        "cycle_s_mean": mean(&cycle),
        "cycle_s_journal_mean": mean(&journal_cycle),
        "cell": config.cell.name,
        "role_switches": plan.role_switches,
        "referencing": references,
        "response_ms": {"mean": resp.mean, "p50": resp.p50, "p99": resp.p99, "max": resp.max, "count": resp.count},
        "fine_corrections": crate::fine_rsi::report_json(&fine),
        "calibration": twin_calibration(&out)?,
        "resumed": recovery.as_ref().map(|r| json!({"needs_inspection": r.needs_inspection, "replanned": r.replanned})),
        "seed": seed,
        "wall_s": wall_s,
        "controller_ms_per_hole": overhead_ms,
        "held": held,
        "holds": holds,
        "twin_errors": twin_errors,
        "absolute_error_mm": {
            "robot1": {"mean": abs1.mean, "max": abs1.max},
            "robot2": {"mean": abs2.mean, "max": abs2.max},
        },
    });
    calib::calfile::write_atomic(
        &out.join("report.json"),
        (serde_json::to_string_pretty(&report).unwrap_or_default() + "\n").as_bytes(),
    )?;
    if !pos.is_empty() {
        let numbered = |v: &[f64]| -> Vec<(f64, f64)> {
            v.iter()
                .enumerate()
                .map(|(i, v)| (i as f64 + 1.0, *v))
                .collect()
        };
        let (master_pts, slave_pts, coax_pts) =
            (numbered(&pos), numbered(&slave_pos), numbered(&coax));
        plot::line_chart(
            &out.join("position_error.png"),
            "Hole position error against the twin's truth",
            "hole (drilling order)",
            "error (mm)",
            &[
                plot::LineSeries {
                    label: "master (drilling side)",
                    points: &master_pts,
                },
                plot::LineSeries {
                    label: "slave (far side)",
                    points: &slave_pts,
                },
            ],
            &[plot::Limit {
                label: "0.25 mm budget",
                value: 0.25,
            }],
        )
        .map_err(|e| Failure::other(format!("plot: {e}")))?;
        plot::line_chart(
            &out.join("coaxiality.png"),
            "Coaxiality of the two tools against the twin's truth",
            "hole (drilling order)",
            "slave axis from the master's tool point (mm)",
            &[plot::LineSeries {
                label: "coaxiality",
                points: &coax_pts,
            }],
            &[plot::Limit {
                label: "paper: 0.144 mm max",
                value: 0.144,
            }],
        )
        .map_err(|e| Failure::other(format!("plot: {e}")))?;
    }
    if let Some(h) = &held {
        let message = format!(
            "{h}; the cell is stopped with all outputs off; resume with `tandem demo --resume {}`",
            out.display()
        );
        if args.operator.keep_serving {
            eprintln!("tandem: {message}");
        }
        serve_on();
        return Err(Failure::other(message));
    }
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        serve_on();
        return Ok(());
    }
    outln!(
        "Tandem demo on the digital twin (seed {seed}), results in {}",
        out.display()
    );
    outln!(
        "  holes: {} total, {} done, {} needing inspection, {} skipped",
        records.len(),
        count(journal::HoleState::Done),
        count(journal::HoleState::NeedsInspection),
        count(journal::HoleState::Skipped)
    );
    outln!(
        "  hole position error against truth: mean {:.3} mm, max {:.3} mm",
        mean(&pos),
        max(&pos)
    );
    outln!(
        "  normal error against truth: mean {:.3} deg, max {:.3} deg",
        mean(&nrm),
        max(&nrm)
    );
    outln!(
        "  slave (far side) position error against truth: mean {:.3} mm, max {:.3} mm; axis mean {:.3} deg, max {:.3} deg",
        mean(&slave_pos),
        max(&slave_pos),
        mean(&slave_nrm),
        max(&slave_nrm)
    );
    outln!(
        "  coaxiality of the two tools: mean {:.3} mm, max {:.3} mm (paper: 0.109 mean, 0.144 max); axes mean {:.3} deg, max {:.3} deg apart",
        mean(&coax),
        max(&coax),
        mean(&coax_deg),
        max(&coax_deg)
    );
    outln!(
        "  modelled cycle per hole: {:.1} s ({:.1} s from the journal's timestamps, scaled back); master/slave switches: {}",
        mean(&cycle),
        mean(&journal_cycle),
        plan.role_switches
    );
    outln!(
        "  robot link response: mean {:.3} ms, p99 {:.3} ms ({} commands)",
        resp.mean,
        resp.p99,
        resp.count
    );
    for line in crate::fine_rsi::report_lines(&fine) {
        outln!("  {line}");
    }
    let cal = &report["calibration"];
    outln!(
        "  base calibration: {} common points, RMS {:.4} mm; predicted error {:.4} mm at the points, {:.3} mm at the far end of the rail",
        cal["points"],
        cal["rms_mm"].as_f64().unwrap_or(f64::NAN),
        cal["predicted_error_mm"]["centroid"]
            .as_f64()
            .unwrap_or(f64::NAN),
        cal["predicted_error_mm"]["workspace_worst"]
            .as_f64()
            .unwrap_or(f64::NAN)
    );
    outln!(
        "  wall time {:.1} s; controller time per hole {:.1} ms (moves {})",
        wall_s,
        overhead_ms,
        if speed == "instant" {
            "instant"
        } else {
            "in scaled real time"
        }
    );
    serve_on();
    Ok(())
}

/// The line saying there is nothing to do when every hole of the journal
/// at `db` is finished (done, skipped, scrapped or needing inspection);
/// `None` when a hole is left to drill (or the journal has no plan yet).
pub(crate) fn finished(db: &Path, holes: &[journal::HoleRecord]) -> Option<String> {
    use journal::HoleState::{Done, NeedsInspection, Scrapped, Skipped};
    let count = |s: journal::HoleState| holes.iter().filter(|h| h.state == s).count();
    let (done, skipped, inspect) = (count(Done), count(Skipped), count(NeedsInspection));
    let scrapped = count(Scrapped);
    (!holes.is_empty() && done + skipped + inspect + scrapped == holes.len()).then(|| {
        let scrapped = if scrapped > 0 {
            format!(", {scrapped} scrapped")
        } else {
            String::new()
        };
        format!(
            "{}: every hole is finished ({done} done, {inspect} needing inspection, {skipped} skipped{scrapped}); nothing to do",
            db.display()
        )
    })
}

fn twin_calibration(out: &Path) -> Result<serde_json::Value, Failure> {
    let cal = calib::calfile::CalibrationFile::read(&out.join("calibration.json"))?;
    Ok(serde_json::to_value(cal.pair).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_scrapped_hole_is_finished() {
        let hole = |id: &str, state: &str| -> journal::HoleRecord {
            serde_json::from_value(serde_json::json!({
                "id": id, "seq": 0, "state": state, "master": 1, "drill_count": 0,
            }))
            .unwrap()
        };
        let db = Path::new("journal.sqlite");
        let holes = [hole("H1", "scrapped"), hole("H2", "planned")];
        assert_eq!(finished(db, &holes), None, "H2 is planned");
        let holes = [hole("H1", "scrapped"), hole("H2", "skipped")];
        let line = finished(db, &holes).unwrap();
        assert!(
            line.contains("(0 done, 0 needing inspection, 1 skipped, 1 scrapped); nothing to do"),
            "{line}"
        );
    }
}
