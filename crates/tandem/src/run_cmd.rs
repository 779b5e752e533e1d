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
//! With `--programs DIR` the operator chooses each job at Idle: a program
//! of the folder and the panel's serial, whose journal is the panel's own.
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
    /// The hole program (CSV, CATIA Fastening text or JSON), on the
    /// config's journal.
    #[arg(long, required_unless_present_any = ["check", "programs"])]
    program: Option<PathBuf>,
    /// A folder of hole programs instead: an operator chooses the program
    /// and types the panel's serial at Idle (HMI), each panel gets its own
    /// journal (`<serial>.sqlite` in `--journals`, continued when the same
    /// panel is chosen again), and the cell serves job after job until
    /// interrupted (so `--start` and `--keep-serving` do not apply).
    #[arg(long, conflicts_with_all = ["program", "start", "keep_serving"])]
    programs: Option<PathBuf>,
    /// With `--programs`: the folder of the panels' journals (default: the
    /// folder of the config's `[cell] journal`).
    #[arg(long, requires = "programs")]
    journals: Option<PathBuf>,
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
            let config =
                crate::device_sim_cmd::on_flat_skin(config, &loaded.config.layout.end_effector);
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

/// A job ready to run: its program read and planned, its journal open with
/// the plan recorded.
struct Job {
    program_path: PathBuf,
    program: cell::hole::Program,
    plan: cell::plan::Plan,
    journal: Journal,
    db: PathBuf,
    serial: Option<control::PanelSerial>,
}

/// What the job loader refuses a job for: the operator's fault (a program
/// that does not plan, a panel's journal of another program, every hole
/// done) or the cell's.
enum LoadRefusal {
    /// Every hole of the job is finished: the line says so.
    NothingToDo(String),
    /// Anything else.
    Failed(Failure),
}

impl From<Failure> for LoadRefusal {
    fn from(f: Failure) -> Self {
        LoadRefusal::Failed(f)
    }
}

/// The journal meta keys naming a panel's job.
const META_PROGRAM: &str = "job.program";
const META_SERIAL: &str = "job.panel_serial";

/// Reads and plans `program_path` on the cell, and opens the journal `db`
/// with the plan in it (refused when it holds another plan, or another
/// program for the same panel). Nothing is written before the program
/// plans.
fn load_job(
    loaded: &LoadedConfig,
    program_path: &Path,
    db: &Path,
    serial: Option<control::PanelSerial>,
) -> Result<Job, LoadRefusal> {
    let program = cell::program::read(program_path).map_err(Failure::input)?;
    cell::program::require_references(&program, 3).map_err(Failure::input)?;
    let plan = plan(&program, &loaded.geometry, &PlanOptions::default()).map_err(Failure::input)?;
    let program_name = file_name(program_path);
    if let Some(serial) = &serial
        && db.exists()
    {
        // A panel's journal names the program it was planned from: say so
        // before comparing plans.
        let existing = Journal::open_for_reading(db).map_err(Failure::input)?;
        if let Some(before) = existing.get_meta(META_PROGRAM).map_err(Failure::other)?
            && before != program_name
        {
            return Err(Failure::input(format!(
                "panel {serial}: its journal {} was planned from program {before}, not {program_name}",
                db.display()
            ))
            .into());
        }
    }
    let mut journal = Journal::open(db).map_err(Failure::input)?;
    let rows = runner::planned_rows(&plan, &program);
    journal
        .plan_holes(&rows)
        .map_err(|e| Failure::input(format!("{}: {e}", db.display())))?;
    if let Some(serial) = &serial {
        for (k, v) in [
            (META_PROGRAM, program_name.as_str()),
            (META_SERIAL, serial.as_str()),
        ] {
            journal
                .set_meta(k, v)
                .map_err(|e| Failure::other(format!("{}: {e}", db.display())))?;
        }
    }
    let recovery = journal.recover().map_err(Failure::other)?;
    let holes = journal.holes().map_err(Failure::other)?;
    if let Some(line) = crate::demo::finished(db, &holes) {
        return Err(LoadRefusal::NothingToDo(line));
    }
    if !recovery.needs_inspection.is_empty() {
        eprintln!(
            "tandem: holes needing inspection from an earlier run: {}",
            recovery.needs_inspection.join(", ")
        );
    }
    Ok(Job {
        program_path: program_path.to_path_buf(),
        program,
        plan,
        journal,
        db: db.to_path_buf(),
        serial,
    })
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// The programs in `dir` the operator may choose from: regular files with
/// a program's extension (`.csv`, `.txt`, `.json`), by name.
fn programs_in(dir: &Path) -> Result<Vec<String>, Failure> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| Failure::input(format!("--programs {}: {e}", dir.display())))?;
    let mut names = Vec::new();
    for entry in entries {
        let entry =
            entry.map_err(|e| Failure::input(format!("--programs {}: {e}", dir.display())))?;
        let path = entry.path();
        let program = matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("csv" | "txt" | "json")
        );
        if program && path.is_file() {
            names.push(file_name(&path));
        }
    }
    names.sort();
    Ok(names)
}

/// The job's name on the operator interfaces: the program file, the panel
/// and the cell.
fn job_name(job: &Job, cell: &str) -> String {
    match &job.serial {
        Some(s) => format!("{} on panel {s} ({cell})", file_name(&job.program_path)),
        None => format!("{} ({cell})", file_name(&job.program_path)),
    }
}

/// A run's report, the JSON form of its summary.
fn job_report(loaded: &LoadedConfig, job: &Job, outcome: &runner::Outcome) -> serde_json::Value {
    let records = job.journal.holes().unwrap_or_default();
    let count = |s: journal::HoleState| records.iter().filter(|r| r.state == s).count();
    let resp = comm::stats::summarize(&outcome.response_ms);
    serde_json::json!({
        "program": job.program_path.display().to_string(),
        "panel_serial": job.serial.as_ref().map(|s| s.to_string()),
        "cell": loaded.config.cell.name,
        "holes_total": records.len(),
        "holes_done": count(journal::HoleState::Done),
        "holes_needing_inspection": count(journal::HoleState::NeedsInspection),
        "holes_skipped": count(journal::HoleState::Skipped),
        "holes_scrapped": count(journal::HoleState::Scrapped),
        "response_ms": {"mean": resp.mean, "p50": resp.p50, "p99": resp.p99, "max": resp.max, "count": resp.count},
        "fine_corrections": crate::fine_rsi::report_json(&outcome.fine),
        "holds": outcome.holds,
        "held": outcome.held,
        "journal": job.db.display().to_string(),
    })
}

/// The text form of [`job_report`].
fn print_report(report: &serde_json::Value) {
    let n = |k: &str| report[k].as_u64().unwrap_or(0);
    let f = |k: &str| report["response_ms"][k].as_f64().unwrap_or(f64::NAN);
    let panel = report["panel_serial"]
        .as_str()
        .map(|s| format!(" for panel {s}"))
        .unwrap_or_default();
    outln!(
        "Tandem run of {}{panel} on {}",
        report["program"].as_str().unwrap_or(""),
        report["cell"].as_str().unwrap_or("")
    );
    if let Some(h) = report["held"].as_str() {
        outln!("  ended early: {h}");
    }
    outln!(
        "  holes: {} total, {} done, {} needing inspection, {} skipped, {} scrapped",
        n("holes_total"),
        n("holes_done"),
        n("holes_needing_inspection"),
        n("holes_skipped"),
        n("holes_scrapped")
    );
    outln!(
        "  robot link response: mean {:.3} ms, p99 {:.3} ms ({} commands)",
        f("mean"),
        f("p99"),
        report["response_ms"]["count"].as_u64().unwrap_or(0)
    );
    for line in crate::fine_rsi::report_lines_json(&report["fine_corrections"]) {
        outln!("  {line}");
    }
    outln!("  journal: {}", report["journal"].as_str().unwrap_or(""));
}

/// Where the jobs come from.
enum Jobs {
    /// The one program of `--program`, on the config's journal, loaded.
    One(Box<Job>),
    /// The programs in a folder, chosen by an operator at Idle with the
    /// panel's serial; each panel's journal in `journals`.
    Offered {
        programs: PathBuf,
        journals: PathBuf,
    },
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
    let db = loaded.config.cell.journal.clone();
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
    let out_dir = db
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    // The operator interfaces' ports before the journal: a busy one writes
    // nothing.
    let reserved = operator.reserve(&db.display().to_string())?;
    let jobs = match (&args.program, &args.programs) {
        (Some(program_path), _) => match load_job(&loaded, program_path, &db, None) {
            Ok(job) => Jobs::One(Box::new(job)),
            Err(LoadRefusal::NothingToDo(line)) => {
                if args.json {
                    outln!("{}", serde_json::json!({ "nothing_to_do": line }));
                } else {
                    outln!("{line}");
                }
                return Ok(());
            }
            Err(LoadRefusal::Failed(f)) => return Err(f),
        },
        (None, Some(programs)) => {
            if operator.hmi.is_none() && operator.opcua.is_none() {
                return Err(Failure::input(format!(
                    "--programs needs an operator interface to choose the job from: set [cell] hmi in {}",
                    loaded.config.path.display()
                )));
            }
            programs_in(programs)?;
            let journals = args.journals.clone().unwrap_or_else(|| out_dir.clone());
            if journals.exists() && !journals.is_dir() {
                return Err(Failure::input(format!(
                    "--journals {}: not a folder",
                    journals.display()
                )));
            }
            Jobs::Offered {
                programs: programs.clone(),
                journals,
            }
        }
        (None, None) => {
            return Err(Failure::input(
                "--program or --programs is needed (or --check)",
            ));
        }
    };
    let layout = loaded.geometry.clone();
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
    let cell_name = loaded.config.cell.name.clone();
    let hub = match &jobs {
        Jobs::One(job) => {
            let hub = control::Hub::new(crate::operator::initial_snapshot(
                &job.program,
                &layout,
                &job_name(job, &cell_name),
                calibration.clone(),
            ));
            hub.set_journal(Some(job.db.clone()));
            hub
        }
        Jobs::Offered { .. } => {
            control::Hub::new(crate::operator::cell_snapshot(&layout, calibration.clone()))
        }
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let result = rt.block_on(async {
        let cell = server(&loaded).await?;
        eprintln!("tandem: robot server on {}", cell.local_addr());
        // Each robot's RSI port for fine corrections, where the config has
        // one: bound before the robots are told anything.
        let ports = crate::fine_rsi::bind(&loaded.config)?;
        for (i, p) in ports.iter().enumerate() {
            if let Some(p) = p {
                eprintln!(
                    "tandem: robot {}'s RSI documents to {} ({} ms)",
                    i + 1,
                    p.local_addr().map_err(Failure::other)?,
                    p.cycle().ms()
                );
            }
        }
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
        let mut run = Runner::new(
            &cell,
            devices,
            RealCell,
            hub.clone(),
            layout.clone(),
            tol,
            PlanOptions::default(),
            Pace::Devices,
        )
        .with_slave_placement(slave_placement)
        .with_rsi(ports);
        let progress = |id: &str, r: Option<&runner::HoleResult>| {
            if r.is_some() {
                eprintln!("tandem: hole {id} done");
            } else {
                eprintln!("tandem: hole {id} skipped");
            }
        };
        match jobs {
            Jobs::One(mut job) => {
                crate::operator::interrupt_aborts(&hub);
                if args.start {
                    hub.command(control::Command::Start, &control::Identity::local())
                        .map_err(Failure::other)?;
                } else {
                    eprintln!("tandem: waiting for an operator's Start (HMI or OPC UA)");
                }
                let outcome = run
                    .run_program(&mut job.journal, &job.plan, &job.program, progress)
                    .await?;
                let report = job_report(&loaded, &job, &outcome);
                Ok::<_, Failure>((vec![report], servers))
            }
            Jobs::Offered { programs, journals } => {
                let reports = serve_jobs(
                    &loaded,
                    &hub,
                    &mut run,
                    &programs,
                    &journals,
                    &cell_name,
                    &layout,
                    calibration,
                    progress,
                )
                .await?;
                Ok((reports, servers))
            }
        }
    });
    let (reports, servers) = result?;
    if args.programs.is_some() {
        // Job after job, until interrupted: every job's report.
        if args.json {
            let all = serde_json::json!({ "jobs": reports });
            outln!("{}", serde_json::to_string_pretty(&all).unwrap_or_default());
        } else {
            outln!("Tandem run on {}: {} jobs", cell_name, reports.len());
            for r in &reports {
                print_report(r);
            }
        }
        return Ok(());
    }
    let report = reports.into_iter().next().unwrap_or_default();
    if let Some(h) = report["held"].as_str() {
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
        outln!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print_report(&report);
    }
    servers.serve_on(&rt, args.keep_serving);
    Ok(())
}

/// The cell with jobs on offer: the programs in `programs` offered on the
/// hub, each operator's choice loaded (the panel's journal
/// `<serial>.sqlite` in `journals`, made or continued) and answered, run
/// when Started, its summary left on the hub until the next choice; until
/// interrupted (an interrupt aborts the job running, then ends). Returns
/// each job's report.
#[allow(clippy::too_many_arguments)]
async fn serve_jobs<B: devices::Backend>(
    loaded: &LoadedConfig,
    hub: &control::Hub,
    run: &mut Runner<'_, B, RealCell>,
    programs: &Path,
    journals: &Path,
    cell_name: &str,
    layout: &cell::layout::CellGeometry,
    calibration: Option<control::CalibrationView>,
    mut progress: impl FnMut(&str, Option<&runner::HoleResult>),
) -> Result<Vec<serde_json::Value>, Failure> {
    let mut requests = hub.offer_jobs(programs_in(programs)?);
    let (stop_tx, mut stop) = tokio::sync::watch::channel(false);
    {
        let hub = hub.clone();
        tokio::spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let Ok(mut interrupts) = signal(SignalKind::interrupt()) else {
                return;
            };
            while interrupts.recv().await.is_some() {
                let _ = hub.command(control::Command::Abort, &control::Identity::local());
                let _ = stop_tx.send(true);
            }
        });
    }
    eprintln!(
        "tandem: waiting for an operator to choose a program from {} and a panel serial (HMI)",
        programs.display()
    );
    let mut reports = Vec::new();
    loop {
        let ticket = tokio::select! {
            t = requests.recv() => t,
            _ = stop.wait_for(|s| *s) => None,
        };
        let Some(ticket) = ticket else {
            break;
        };
        let serial = ticket.request.panel_serial.clone();
        let program_path = programs.join(&ticket.request.program);
        let db = journals.join(serial.journal_file_name());
        let made = std::fs::create_dir_all(journals)
            .map_err(|e| Failure::input(format!("--journals {}: {e}", journals.display())));
        // Reading and planning a large program takes a while: off the
        // runtime's worker, which the operator interfaces share.
        let loaded_job = match made {
            Ok(()) => tokio::task::block_in_place(|| {
                load_job(loaded, &program_path, &db, Some(serial.clone()))
            }),
            Err(f) => Err(LoadRefusal::Failed(f)),
        };
        let mut job = match loaded_job {
            Ok(job) => job,
            Err(LoadRefusal::NothingToDo(line)) => {
                let _ = ticket.reply.send(Err(format!("panel {serial}: {line}")));
                continue;
            }
            Err(LoadRefusal::Failed(f)) => {
                let _ = ticket.reply.send(Err(f.message));
                continue;
            }
        };
        let name = job_name(&job, cell_name);
        let mut snapshot =
            crate::operator::initial_snapshot(&job.program, layout, &name, calibration.clone());
        snapshot.panel_serial = Some(serial.to_string());
        hub.set_journal(Some(job.db.clone()));
        hub.load_job(&snapshot);
        let line = format!("loaded {name}, journal {}", job.db.display());
        eprintln!("tandem: {line}; waiting for an operator's Start");
        let _ = ticket.reply.send(Ok(line));
        let outcome = run
            .run_program(&mut job.journal, &job.plan, &job.program, &mut progress)
            .await?;
        let report = job_report(loaded, &job, &outcome);
        eprintln!(
            "tandem: job {name} ended ({}): {} done of {}",
            hub.snapshot().state.as_str(),
            report["holes_done"],
            report["holes_total"]
        );
        reports.push(report);
        if *stop.borrow() {
            break;
        }
        // Programs added to the folder meanwhile are offered too.
        if let Ok(names) = programs_in(programs) {
            hub.set_programs_offered(names);
        }
    }
    Ok(reports)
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
