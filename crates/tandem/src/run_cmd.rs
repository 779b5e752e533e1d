//! `tandem run`: the controller on a real cell (or on twin processes standing
//! in for one), from a cell config file and a hole program.
//!
//! Everything is read and checked before anything starts: the config and
//! every file it names, the program, the plan. Then the robot server listens
//! and waits for both robots, the device bus answers one cycle, the HMI and
//! OPC UA start, and the cell waits for an operator's Start (or starts at once
//! with `--start`). The hole cycle is the demo's ([`runner`]), on the cell's
//! own geometry (the config's layout with its calibration); the laser
//! distances and the scanner's hole centres come from the device bus.
//!
//! `tandem run --check` connects to everything and reports what answers,
//! without moving anything.

use std::path::{Path, PathBuf};
use std::time::Duration;

use cell::plan::{PlanOptions, plan};
use cellconfig::{CellConfig, DeviceBackend, LoadedConfig};
use clap::Args;
use comm::server::Cell;
use devices::{Backend, Devices, cell_layout};
use devices_sim::{SimBus, SimConfig};
use journal::Journal;
use runner::{Pace, RealCell, Runner};

use crate::Failure;

/// `tandem run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The cell config file (docs/cell-config.md).
    #[arg(long)]
    config: PathBuf,
    /// The hole program (CSV, CATIA Fastening text or JSON).
    #[arg(long, required_unless_present = "check")]
    program: Option<PathBuf>,
    /// Connect to everything and report what answers; move nothing.
    #[arg(long)]
    check: bool,
    /// Start at once instead of waiting for an operator's Start.
    #[arg(long)]
    start: bool,
    /// How long to wait for both robots to connect (s).
    #[arg(long, default_value_t = 30.0)]
    connect_timeout: f64,
    /// After the job ends (finished, aborted or held), keep serving the HMI
    /// and OPC UA until interrupted, so that the operator sees the result.
    #[arg(long)]
    keep_serving: bool,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    json: bool,
}

/// The device bus the config names, and the process-image layout it carries
/// (big-endian on Modbus, the bus's little-endian otherwise).
fn backend(loaded: &LoadedConfig) -> Result<(devices::Layout, Box<dyn Backend>), Failure> {
    let layout = cell_layout().map_err(Failure::other)?;
    let where_ = || format!("{}: devices", loaded.config.path.display());
    match &loaded.config.devices {
        DeviceBackend::Modbus(m) => {
            let layout = layout.with_byte_order(devices::ByteOrder::Big);
            let b = devices_modbus::ModbusBackend::new(&layout, m.clone())
                .map_err(|e| Failure::input(format!("{}: {e}", where_())))?;
            // The Modbus client blocks: it runs on its own thread.
            let b =
                devices::on_thread::OnThread::new(b, m.timeout * 4 + Duration::from_millis(100));
            Ok((layout, Box::new(b)))
        }
        DeviceBackend::Sim(s) => {
            let config = if s.instant {
                SimConfig::instant()
            } else {
                SimConfig::default()
            };
            let bus = SimBus::new(&layout, config, s.seed).map_err(Failure::other)?;
            Ok((layout, Box::new(bus)))
        }
        DeviceBackend::Ethercat(table) => {
            let b = ethercat(table, &layout, &where_())?;
            Ok((layout, b))
        }
    }
}

#[cfg(feature = "ethercat")]
fn ethercat(
    table: &toml::Table,
    layout: &devices::Layout,
    where_: &str,
) -> Result<Box<dyn Backend>, Failure> {
    let config: devices_ethercat::EthercatConfig = table
        .clone()
        .try_into()
        .map_err(|e| Failure::input(format!("{where_}.ethercat: {e}")))?;
    // Brings the bus up to OP (or says why not); the cyclic task runs on
    // its own thread from here on.
    let b = devices_ethercat::EthercatBackend::open(layout, config)
        .map_err(|e| Failure::other(format!("{where_}.ethercat: {e}")))?;
    Ok(Box::new(b))
}

#[cfg(not(feature = "ethercat"))]
fn ethercat(
    _table: &toml::Table,
    _layout: &devices::Layout,
    where_: &str,
) -> Result<Box<dyn Backend>, Failure> {
    Err(Failure::input(format!(
        "{where_}: backend \"ethercat\" needs a build with the ethercat feature (cargo build --release --features ethercat)"
    )))
}

/// Starts the robot server of the config.
async fn server(loaded: &LoadedConfig) -> Result<Cell, Failure> {
    let s = &loaded.config.server;
    let listener = tokio::net::TcpListener::bind(s.listen)
        .await
        .map_err(|e| Failure::input(format!("server.listen {}: {e}", s.listen)))?;
    let eki = match s.eki_listen {
        Some(a) => Some(
            tokio::net::TcpListener::bind(a)
                .await
                .map_err(|e| Failure::input(format!("server.eki_listen {a}: {e}")))?,
        ),
        None => None,
    };
    Cell::start(listener, eki, loaded.server.clone()).map_err(Failure::other)
}

/// How long to wait for both robots.
fn connect_timeout(args: &RunArgs) -> Duration {
    Duration::from_secs_f64(args.connect_timeout.max(0.1))
}

/// Runs `tandem run`.
pub fn run(args: RunArgs) -> Result<(), Failure> {
    let loaded = CellConfig::load(&args.config).map_err(Failure::input)?;
    if loaded.config.tracker_guided {
        return Err(Failure::input(format!(
            "{}: [process] tracker_guided = true needs an interface to the cell's laser \
             trackers, which tandem run does not have yet (the twin's trackers serve \
             tandem demo and tandem bench accuracy)",
            loaded.config.path.display()
        )));
    }
    if args.check {
        return check(&loaded, &args);
    }
    let program_path = args
        .program
        .as_ref()
        .ok_or_else(|| Failure::input("--program is needed (or --check)"))?;
    let program = cell::program::read(program_path).map_err(Failure::input)?;
    cell::program::require_references(&program, 3).map_err(Failure::input)?;
    let layout = loaded.geometry.clone();
    let times = PlanOptions::default();
    let plan = plan(&program, &layout, &times).map_err(Failure::input)?;
    let db = &loaded.config.cell.journal;
    let operator = crate::operator::OperatorArgs {
        hmi: loaded.config.cell.hmi,
        hmi_hosts: loaded.config.cell.hmi_hosts.clone(),
        hmi_tls: loaded.config.cell.hmi_tls,
        opcua: loaded.config.cell.opcua,
        users: None,
        pki: Some(loaded.config.cell.pki.clone()),
        opcua_trust_clients: false,
        keep_serving: args.keep_serving,
    };
    // The operator interfaces' ports before the journal: a busy one writes
    // nothing.
    let reserved = operator.reserve(&db.display().to_string())?;
    let mut journal = Journal::open(db).map_err(Failure::input)?;
    let rows = runner::planned_rows(&plan, &program);
    journal
        .plan_holes(&rows)
        .map_err(|e| Failure::input(format!("{}: {e}", db.display())))?;
    let recovery = journal.recover().map_err(Failure::other)?;
    let holes = journal.holes().map_err(Failure::other)?;
    if let Some(line) = crate::demo::finished(db, &holes) {
        if args.json {
            outln!("{}", serde_json::json!({ "nothing_to_do": line }));
        } else {
            outln!("{line}");
        }
        return Ok(());
    }
    if !recovery.needs_inspection.is_empty() {
        eprintln!(
            "tandem: holes needing inspection from an earlier run: {}",
            recovery.needs_inspection.join(", ")
        );
    }
    let tol = loaded.config.tolerances;
    let slave_placement = loaded.config.slave_placement;
    let (image_layout, bus) = backend(&loaded)?;
    let devices = Devices::new(&image_layout, bus).map_err(Failure::other)?;
    let calibration = match loaded.calibration.pair.as_ref() {
        None => None,
        Some(p) => Some(
            serde_json::to_value(p)
                .map_err(|e| e.to_string())
                .and_then(crate::operator::calibration_view)
                .map_err(Failure::other)?,
        ),
    };
    let name = format!(
        "{} ({})",
        program_path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default(),
        loaded.config.cell.name
    );
    let hub = control::Hub::new(crate::operator::initial_snapshot(
        &program,
        &layout,
        &name,
        calibration,
    ));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let out_dir = db
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let outcome = rt.block_on(async {
        let cell = server(&loaded).await?;
        eprintln!("tandem: robot server on {}", cell.local_addr());
        let servers = crate::operator::start(
            &operator,
            reserved,
            &hub,
            &out_dir,
            Some(loaded.users.clone()),
        )
        .await?;
        crate::operator::watch_robots(&cell, &hub);
        cell.wait_for_robots(&[1, 2], connect_timeout(&args))
            .await
            .map_err(Failure::other)?;
        eprintln!("tandem: robots 1 and 2 connected");
        crate::operator::interrupt_aborts(&hub);
        if args.start {
            hub.command(control::Command::Start, &control::Identity::local())
                .map_err(Failure::other)?;
        } else {
            eprintln!("tandem: waiting for an operator's Start (HMI or OPC UA)");
        }
        let run = Runner::new(
            &cell,
            devices,
            RealCell,
            hub.clone(),
            layout,
            tol,
            times,
            Pace::Devices,
        )
        .with_slave_placement(slave_placement);
        let outcome = run
            .run_program(&mut journal, &plan, &program, |id, r| {
                if r.is_some() {
                    eprintln!("tandem: hole {id} done");
                } else {
                    eprintln!("tandem: hole {id} skipped");
                }
            })
            .await?;
        Ok::<_, Failure>((outcome, servers))
    })?;
    let (outcome, servers) = outcome;
    let records = journal.holes().map_err(Failure::other)?;
    let count = |s: journal::HoleState| records.iter().filter(|r| r.state == s).count();
    let resp = comm::stats::summarize(&outcome.response_ms);
    if let Some(h) = &outcome.held {
        let message = format!(
            "{h}; the cell is stopped with all outputs off; run again to continue from the journal {}",
            db.display()
        );
        if args.keep_serving {
            eprintln!("tandem: {message}");
        }
        servers.serve_on(&rt, args.keep_serving);
        return Err(Failure::other(message));
    }
    if args.json {
        let report = serde_json::json!({
            "program": program_path.display().to_string(),
            "cell": loaded.config.cell.name,
            "holes_total": records.len(),
            "holes_done": count(journal::HoleState::Done),
            "holes_needing_inspection": count(journal::HoleState::NeedsInspection),
            "holes_skipped": count(journal::HoleState::Skipped),
            "holes_scrapped": count(journal::HoleState::Scrapped),
            "response_ms": {"mean": resp.mean, "p50": resp.p50, "p99": resp.p99, "max": resp.max, "count": resp.count},
            "holds": outcome.holds,
            "journal": db.display().to_string(),
        });
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        servers.serve_on(&rt, args.keep_serving);
        return Ok(());
    }
    outln!(
        "Tandem run of {} on {}",
        program_path.display(),
        loaded.config.cell.name
    );
    outln!(
        "  holes: {} total, {} done, {} needing inspection, {} skipped",
        records.len(),
        count(journal::HoleState::Done),
        count(journal::HoleState::NeedsInspection),
        count(journal::HoleState::Skipped)
    );
    outln!(
        "  robot link response: mean {:.3} ms, p99 {:.3} ms ({} commands)",
        resp.mean,
        resp.p99,
        resp.count
    );
    outln!("  journal: {}", db.display());
    servers.serve_on(&rt, args.keep_serving);
    Ok(())
}

/// `tandem run --check`: what answers, nothing moved.
fn check(loaded: &LoadedConfig, args: &RunArgs) -> Result<(), Failure> {
    let mut failed = 0usize;
    let mut line = |ok: bool, what: &str, detail: String| {
        if !ok {
            failed += 1;
        }
        outln!(
            "  {:<4} {what:<22} {detail}",
            if ok { "ok" } else { "FAIL" }
        );
    };
    outln!("tandem run --check {}", loaded.config.path.display());
    line(
        true,
        "config",
        format!(
            "{} users, calibration {}",
            loaded.users.users().len(),
            loaded.config.cell.calibration.display()
        ),
    );
    // Read only: the check creates nothing (the first run makes the journal).
    let journal = &loaded.config.cell.journal;
    if journal.exists() {
        match Journal::open_for_reading(journal).and_then(|j| j.holes()) {
            Ok(h) => line(
                true,
                "journal",
                format!("{} ({} holes)", journal.display(), h.len()),
            ),
            Err(e) => line(false, "journal", e.to_string()),
        }
    } else {
        line(
            true,
            "journal",
            format!("{} (made by the first run)", journal.display()),
        );
    }
    match backend(loaded).and_then(|(layout, b)| {
        let mut d = Devices::new(&layout, b).map_err(Failure::other)?;
        d.cycle().map_err(Failure::other)?;
        Ok(d.backend_mut().name().to_string())
    }) {
        Ok(name) => line(true, "devices", format!("{name}: one bus cycle answered")),
        Err(f) => line(false, "devices", f.message),
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let robots = rt.block_on(async {
        match server(loaded).await {
            Ok(cell) => {
                // Whoever is missing is named below, robot by robot.
                let _ = cell.wait_for_robots(&[1, 2], connect_timeout(args)).await;
                Ok((cell.local_addr(), cell.robots()))
            }
            Err(f) => Err(f),
        }
    });
    match robots {
        Ok((addr, joined)) => {
            for a in [1u16, 2] {
                line(
                    joined.contains(&a),
                    &format!("robot {a}"),
                    if joined.contains(&a) {
                        format!("connected and authenticated on {addr}")
                    } else {
                        format!(
                            "did not connect to {addr} within {} s",
                            args.connect_timeout
                        )
                    },
                );
            }
        }
        Err(f) => line(false, "robot server", f.message),
    }
    for (what, addr) in [
        ("hmi", loaded.config.cell.hmi),
        ("opcua", loaded.config.cell.opcua),
    ] {
        if let Some(a) = addr {
            match std::net::TcpListener::bind(a) {
                Ok(_) => line(true, what, format!("{a} is free to listen on")),
                Err(e) => line(false, what, format!("{a}: {e}")),
            }
        }
    }
    if failed > 0 {
        return Err(Failure::other(format!("{failed} checks failed")));
    }
    outln!("  everything answered; nothing was moved");
    Ok(())
}
