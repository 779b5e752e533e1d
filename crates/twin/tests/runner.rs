//! The runner in process against the twin: the cell server on port 0, two
//! robot clients as tasks (simulated robots answering over real loopback
//! sockets), the simulated bus fed by the twin; no binary spawned. On the
//! shipped twin cell and on a moved one (the panel 2 m further along the
//! rails, the rails 0.3 m further apart, robot 2's rail yawed 0.3 deg).
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use cell::plan::{PlanOptions, plan};
use cellconfig::CellConfig;
use comm::client::{ClientConfig, Robot};
use comm::link::Encoding;
use comm::server::{Cell, ServerConfig};
use devices::{Devices, cell_layout};
use devices_sim::{SimBus, SimConfig};
use journal::{HoleState, Journal, Step};
use kin::RobotModel;
use proto::auth::Psk;
use proto::msg::{MotionType, MoveCommand, RobotState, Status};
use runner::{Pace, Runner};
use sim::robot::{ErrorModel, SimRobot};
use sim::twin::{TWIN_CELL_TOML, Twin, TwinSpec};
use twin::TwinWorld;

/// A robot controller standing in for a KUKA: it reaches what it is told
/// in its own base (its errors are the twin's mirror's business).
struct InstantRobot(SimRobot);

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
        }
    }

    fn stop(&mut self) {}
}

/// The moved cell: the twin's text with the panel 2 m further along the
/// rails, robot 2's rail 0.3 m further away and yawed 0.3 deg.
pub fn moved_twin_text() -> String {
    let t = TWIN_CELL_TOML;
    let edits = [
        (
            "world_from_panel = { x = 1990.0, y = 15000.0,",
            "world_from_panel = { x = 1990.0, y = 17000.0,",
        ),
        (
            "{ x = 3983.59, y = 29988.76, z = 4.29, a = 179.77654645989898,",
            "{ x = 4283.59, y = 29988.76, z = 4.29, a = 180.07654645989898,",
        ),
    ];
    let mut out = t.to_string();
    for (from, to) in edits {
        assert!(out.contains(from), "the twin cell has no {from:?}");
        out = out.replacen(from, to, 1);
    }
    out
}

async fn run_cell(text: &str, holes: usize, seed: u64) -> (Vec<runner::HoleResult>, Journal) {
    let dir = tempfile::tempdir().unwrap();
    let config = CellConfig::parse(text, Path::new("cell.toml")).unwrap();
    let mut twin = Twin::new(&config.layout, &TwinSpec::new(seed)).unwrap();
    let (files, _) = twin.tracker_session().unwrap();
    let session = dir.path().join("session");
    sim::session::write(&session, &files).unwrap();
    let s = calib::session::calibrate_session(
        &session,
        &calib::pair::PairOptions::default(),
        "twin",
        "test",
    )
    .unwrap();
    let geometry = config
        .geometry_from(&s.calibration, &dir.path().join("calibration.json"))
        .unwrap();
    let program = twin.program(holes);
    let times = PlanOptions::default();
    let p = plan(&program, &geometry, &times).unwrap();
    let mut journal = Journal::open(&dir.path().join("journal.sqlite")).unwrap();
    journal
        .plan_holes(&runner::planned_rows(&p, &program))
        .unwrap();

    let keys: HashMap<u16, Psk> = [1u16, 2]
        .iter()
        .map(|a| (*a, Psk::new(&[*a as u8 + 7; 32]).unwrap()))
        .collect();
    let server = ServerConfig {
        keys: keys.clone(),
        heartbeat: Duration::from_millis(50),
        ..ServerConfig::default()
    };
    let cell = Cell::start(
        tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap(),
        None,
        server,
    )
    .unwrap();
    for a in [1u16, 2] {
        let c = ClientConfig {
            server: cell.local_addr(),
            address: a,
            key: keys.get(&a).cloned(),
            encoding: Encoding::Binary,
            status_every: 5,
        };
        let model = RobotModel::kr500_r2830().unwrap();
        let mut robot = InstantRobot(SimRobot::new(
            model,
            nalgebra::Isometry3::identity(),
            &ErrorModel::none(),
            u64::from(a),
        ));
        tokio::spawn(async move {
            let _ = comm::client::run(&c, &mut robot).await;
        });
    }
    cell.wait_for_robots(&[1, 2], Duration::from_secs(10))
        .await
        .unwrap();

    let layout = cell_layout().unwrap();
    let bus = SimBus::new(&layout, SimConfig::instant(), seed).unwrap();
    let devices = Devices::new(&layout, bus).unwrap();
    let hub = control::Hub::new(control::Snapshot::new());
    hub.command(control::Command::Start, &control::Identity::local())
        .unwrap();
    let world = TwinWorld::new(twin, Vec::new(), Box::new(|| {}));
    let run = Runner::new(
        &cell,
        devices,
        world,
        hub,
        geometry,
        config.tolerances,
        times,
        Pace::Devices,
    );
    let outcome = run
        .run_program(&mut journal, &p, &program, |_, _| {})
        .await
        .unwrap();
    assert_eq!(outcome.held, None);
    assert_eq!(outcome.references.len(), 2, "one referencing per master");
    (outcome.results, journal)
}

fn check(results: &[runner::HoleResult], journal: &Journal, holes: usize) {
    let records = journal.holes().unwrap();
    assert_eq!(records.len(), holes);
    assert!(records.iter().all(|r| r.state == HoleState::Done));
    assert!(records.iter().all(|r| r.drill_count == 1));
    assert_eq!(results.len(), holes);
    for r in results {
        let s = r.score.unwrap();
        // The full twin misses the 0.25 mm budget, mostly through the
        // gearboxes' lost motion on A1, A4 and A6 (about 0.35 mm mean, up to
        // 0.65 mm over 40 holes; 0.05-0.11 mm mean without it; README).
        assert!(s.position_mm < 0.8, "position error {} mm", s.position_mm);
        assert!(s.normal_deg < 0.1, "normal error {} deg", s.normal_deg);
        assert!(r.modelled_s > 10.0, "modelled cycle {} s", r.modelled_s);
    }
    // Referencing is journaled on each batch's first hole, before its approach.
    let first = &records[0].id;
    let steps = journal.steps(first).unwrap();
    assert_eq!(steps[0].step, Step::Reference);
    assert!(steps.iter().any(|s| s.step == Step::Approach));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runner_drills_the_twin_cell_in_process() {
    let (results, journal) = run_cell(TWIN_CELL_TOML, 4, 2016).await;
    check(&results, &journal, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runner_drills_a_moved_cell_in_process() {
    let (results, journal) = run_cell(&moved_twin_text(), 4, 7).await;
    check(&results, &journal, 4);
}
