//! One run of the controller on the twin, in process: the twin's tracker
//! session calibrated as a calibrator would, the program planned, the cell
//! server on a loopback port chosen by the system, two robot clients as tasks
//! (controllers standing in for KUKAs, answering over real sockets), the
//! simulated bus fed by the twin, and the runner drilling the program with
//! every hole scored against the truth. No binary is spawned: this is what
//! the runner's in-process tests and `tandem bench accuracy` run.
//!
//! The robot clients reach exactly what they are told in their own base
//! frames; the twin's errors are applied where the twin mirrors each move
//! ([`TwinWorld`]), so the figures are those of `tandem demo`.

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use cell::plan::{PlanOptions, plan};
use cellconfig::CellConfig;
use comm::client::{ClientConfig, Robot};
use comm::link::Encoding;
use comm::server::{Cell, ServerConfig};
use devices::{Devices, cell_layout};
use devices_sim::{SafetyPanel, SimBus, SimConfig};
use journal::Journal;
use proto::auth::Psk;
use proto::msg::{MotionType, MoveCommand, RobotState, Status};
use runner::{HoleResult, Pace, Runner, RunnerError, World};
use sim::robot::{ErrorModel, SimRobot};
use sim::twin::{Twin, TwinSpec};

use crate::{Injection, TwinWorld};

/// What went wrong in a trial, naming the stage.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// The twin could not be built or measured.
    #[error("the twin: {0}")]
    Twin(#[from] sim::robot::SimError),
    /// The twin's tracker session did not calibrate.
    #[error("the calibration: {0}")]
    Calibration(#[from] calib::CalibError),
    /// The cell description and the calibration do not make a geometry.
    #[error("the cell description: {0}")]
    Config(#[from] cellconfig::ConfigError),
    /// The program could not be planned.
    #[error("the plan: {0}")]
    Plan(#[from] cell::plan::PlanError),
    /// The journal.
    #[error("the journal: {0}")]
    Journal(#[from] journal::JournalError),
    /// The robot link.
    #[error("the robot link: {0}")]
    Link(#[from] comm::server::CommError),
    /// The devices.
    #[error("the devices: {0}")]
    Devices(#[from] devices::DeviceError),
    /// The process image's layout.
    #[error("the process image: {0}")]
    Layout(#[from] devices::LayoutError),
    /// The operator hub refused the Start.
    #[error("the operator hub: {0}")]
    Hub(String),
    /// The runner.
    #[error("the run: {0}")]
    Run(#[from] runner::RunnerError),
    /// A file of the trial's folder.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// What a trial drilled.
#[derive(Debug)]
pub struct TrialOutcome {
    /// Each drilled hole's result, in drilling order (its score against the
    /// truth among them).
    pub results: Vec<HoleResult>,
    /// The run's journal (in the trial's folder), as the run left it.
    pub journal: Journal,
    /// Each referencing's summary (robot, role, residuals).
    pub references: Vec<serde_json::Value>,
    /// Why the cell held, if it did.
    pub held: Option<String>,
    /// The phase the operator hub showed at the end of each move, in
    /// order, while the runner still showed it ("" when none): rail travel
    /// is shown until the move that travels ends.
    pub phases: Vec<String>,
}

/// The trial's world: the twin, and the hub's phase noted at each move's
/// end ([`TrialOutcome::phases`]).
struct Observed {
    twin: TwinWorld,
    hub: control::Hub,
    phases: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl World<SimBus> for Observed {
    fn moved(
        &mut self,
        m: &runner::Move,
        devices: &mut Devices<SimBus>,
    ) -> Result<f64, RunnerError> {
        let phase = self.hub.snapshot().phase.clone();
        self.phases
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(phase);
        self.twin.moved(m, devices)
    }

    fn elapsed(&mut self, modelled_s: f64) {
        self.twin.elapsed(modelled_s);
    }

    fn tracker(&mut self) -> Option<&mut dyn runner::Tracker> {
        self.twin.tracker()
    }

    fn before_hole(&mut self, n: usize, devices: &mut Devices<SimBus>) {
        self.twin.before_hole(n, devices);
    }

    fn score(
        &mut self,
        master: cell::hole::RobotId,
        hole: &cell::hole::Hole,
        devices: &mut Devices<SimBus>,
    ) -> Result<Option<runner::Score>, RunnerError> {
        self.twin.score(master, hole, devices)
    }
}

/// What a trial does besides drilling: the operator hub it runs under,
/// faults injected before chosen holes, the E-stops and guards of its bus,
/// the operating mode its robots report.
#[derive(Debug, Clone)]
pub struct TrialOptions {
    /// The hub the runner publishes to; the trial commands Start on it
    /// from the console once both robots have reported their mode (a
    /// refused Start is [`TrialError::Hub`]). A caller keeps a clone to
    /// watch the cell and command it.
    pub hub: control::Hub,
    /// Faults injected before the n-th hole of the run ([`TwinWorld`]).
    pub injections: Vec<(usize, Injection)>,
    /// The simulated bus's E-stops and guards (a clone stays with the
    /// caller).
    pub safety: SafetyPanel,
    /// The operating mode each robot reports (robot 1, robot 2).
    pub modes: [proto::msg::OperatingMode; 2],
}

impl Default for TrialOptions {
    /// A fresh hub, no injections, the circuit closed, both robots in EXT.
    fn default() -> Self {
        TrialOptions {
            hub: control::Hub::new(control::Snapshot::new()),
            injections: Vec::new(),
            safety: SafetyPanel::default(),
            modes: [proto::msg::OperatingMode::AutomaticExternal; 2],
        }
    }
}

/// A robot controller standing in for a KUKA: it reaches what it is told
/// in its own base (its errors are the twin's mirror's business).
struct InstantRobot(SimRobot, proto::msg::OperatingMode);

impl Robot for InstantRobot {
    fn start_move(&mut self, m: &MoveCommand) -> Result<Duration, (u16, String)> {
        let target = self.0.nominal_world_from_base_at(m.e1_mm) * m.target.to_isometry();
        let moved = match m.motion {
            MotionType::Ptp => self.0.move_ptp(&target, Some(m.e1_mm), m.config),
            MotionType::Lin => self.0.move_lin(&target, Some(m.e1_mm), m.config),
        };
        moved
            .map(|_| Duration::ZERO)
            .map_err(|e| (1, e.to_string()))
    }

    fn status(&mut self) -> Status {
        Status {
            joints_deg: self.0.joints_deg(),
            pose: Default::default(),
            e1_mm: self.0.e1_mm(),
            state: RobotState::Idle,
            error_code: 0,
            mode: Some(self.1),
        }
    }

    fn stop(&mut self) {}
}

/// Runs `config`'s cell on its twin under `spec`: the first `holes`
/// production holes of the twin's panel, with the config's tolerances and
/// slave placement, the journal and the calibration in `dir`. With
/// `identify_poses`, each robot is first identified on the twin
/// (`sim::robot_session::identify_cell`, that many tracker-measured poses)
/// and commanded through its identified model; the config's own identified
/// models are used otherwise.
///
/// # Errors
/// [`TrialError`] naming the stage that failed; a run that held is not an
/// error (see [`TrialOutcome::held`]).
pub async fn run_trial(
    config: &CellConfig,
    spec: &TwinSpec,
    holes: usize,
    identify_poses: Option<usize>,
    dir: &Path,
) -> Result<TrialOutcome, TrialError> {
    run_trial_with(
        config,
        spec,
        holes,
        identify_poses,
        dir,
        TrialOptions::default(),
    )
    .await
}

/// [`run_trial`] with [`TrialOptions`].
///
/// # Errors
/// As [`run_trial`].
pub async fn run_trial_with(
    config: &CellConfig,
    spec: &TwinSpec,
    holes: usize,
    identify_poses: Option<usize>,
    dir: &Path,
    options: TrialOptions,
) -> Result<TrialOutcome, TrialError> {
    let TrialOptions {
        hub,
        injections,
        safety,
        modes,
    } = options;
    let mut twin = Twin::new(&config.layout, spec)?;
    let (files, _) = twin.tracker_session()?;
    let session = dir.join("session");
    sim::session::write(&session, &files)?;
    let s = calib::session::calibrate_session(
        &session,
        &calib::pair::PairOptions::default(),
        "twin",
        "trial",
    )?;
    let mut geometry = config.geometry_from(&s.calibration, &dir.join("calibration.json"))?;
    if let Some(poses) = identify_poses {
        geometry.identified_models =
            sim::robot_session::identify_cell(&config.layout, spec.seed, poses)?.identified_models;
    }
    let program = twin.program(holes);
    let times = PlanOptions::default();
    let p = plan(&program, &geometry, &times)?;
    let journal_path = dir.join("journal.sqlite");
    for old in [journal_path.clone(), journal::seal_path(&journal_path)] {
        if old.exists() {
            std::fs::remove_file(&old).map_err(|source| TrialError::Io {
                path: old.display().to_string(),
                source,
            })?;
        }
    }
    let mut journal = Journal::open(&journal_path)?;
    journal.plan_holes(&runner::planned_rows(&p, &program))?;

    let keys: HashMap<u16, Psk> = [1u16, 2]
        .iter()
        .filter_map(|a| Some((*a, Psk::new(&[*a as u8 + 7; 32]).ok()?)))
        .collect();
    // The trial measures accuracy, not the link's watchdog (the comm and
    // run tests do): the robots run in this process on the same runtime as
    // the hole cycle's computations, so on a loaded machine a beat can be
    // late without anything being wrong. A robot is lost after 2 s of
    // silence here, not after the cell's default 300 ms.
    let server = ServerConfig {
        keys: keys.clone(),
        heartbeat: Duration::from_millis(100),
        lost_after_beats: 20,
        ..ServerConfig::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(|source| TrialError::Io {
            path: "127.0.0.1:0".into(),
            source,
        })?;
    let cell = Cell::start(listener, None, server)?;
    let watching = runner::watch_robots(&cell, &hub);
    let mut clients = Vec::new();
    for a in [1u16, 2] {
        let c = ClientConfig {
            server: cell.local_addr(),
            address: a,
            key: keys.get(&a).cloned(),
            encoding: Encoding::Binary,
            status_every: 5,
        };
        let mode = modes[usize::from(a - 1)];
        let mut robot = InstantRobot(
            SimRobot::new(
                config.layout.model.clone(),
                nalgebra::Isometry3::identity(),
                &ErrorModel::none(),
                u64::from(a),
            ),
            mode,
        );
        clients.push(tokio::spawn(async move {
            let _ = comm::client::run(&c, &mut robot).await;
        }));
    }
    cell.wait_for_robots(&[1, 2], Duration::from_secs(10))
        .await?;
    // Each robot's first status (with its mode) comes with its join.
    let mut rx = hub.subscribe();
    let reported = rx.wait_for(|s| s.robots.iter().all(|r| r.mode.is_some()));
    let _ = tokio::time::timeout(Duration::from_secs(10), reported).await;

    let layout = cell_layout()?;
    let bus = SimBus::new(&layout, SimConfig::instant(), spec.seed)?.with_safety_panel(safety);
    let devices = Devices::new(&layout, bus)?;
    let started = hub.command(control::Command::Start, &control::Identity::local());
    if let Err(e) = started {
        watching.abort();
        for c in clients {
            c.abort();
        }
        return Err(TrialError::Hub(e.to_string()));
    }
    let mut world = TwinWorld::new(twin, injections, Box::new(|| {}));
    if config.tracker_guided {
        world = world.with_trackers();
    }
    let phases = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let world = Observed {
        twin: world,
        hub: hub.clone(),
        phases: phases.clone(),
    };
    let mut run = Runner::new(
        &cell,
        devices,
        world,
        hub,
        geometry,
        config.tolerances,
        times,
        Pace::Devices,
    )
    .with_slave_placement(config.slave_placement)
    .with_tracker_guidance(config.tracker_guided);
    let outcome = run.run_program(&mut journal, &p, &program, |_, _| {}).await;
    watching.abort();
    for c in clients {
        c.abort();
    }
    let outcome = outcome?;
    Ok(TrialOutcome {
        results: outcome.results,
        journal,
        references: outcome.references,
        held: outcome.held,
        phases: std::mem::take(&mut *phases.lock().unwrap_or_else(|p| p.into_inner())),
    })
}
