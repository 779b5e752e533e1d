//! Fixtures shared by the HMI's integration tests: users, a cell snapshot
//! with a panel, rails, robots and a calibration report, a real hole
//! journal, a server on a loopback port, and a test runner that drills the
//! panel one hole per step the test allows and obeys Hold, Resume and Abort
//! through the hub's checkpoints.

#![allow(dead_code)]

pub mod browser;

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, LazyLock};
use std::time::Duration;

use control::{
    CellState, Checkpoint, HoleGeometry, HoleStatus, Hub, RailView, Role, Snapshot, Users,
};
use journal::{Journal, Measurements, PlannedRow, Step};
use serde_json::json;
use tokio::sync::Semaphore;

/// The operator's login.
pub const OPERATOR: (&str, &str) = ("ana", "correct horse battery");
/// The viewer's login.
pub const VIEWER: (&str, &str) = ("vic", "staple paperclip");

/// Every test is bounded by this.
pub const TEST_LIMIT: Duration = Duration::from_secs(120);

/// Runs `f`, failing the test when it takes longer than [`TEST_LIMIT`].
pub async fn bounded<T>(f: impl Future<Output = T>) -> T {
    match tokio::time::timeout(TEST_LIMIT, f).await {
        Ok(v) => v,
        Err(_) => panic!("the test did not finish within {TEST_LIMIT:?}"),
    }
}

/// The users (hashed once per test binary: Argon2 is slow on purpose).
pub static USERS: LazyLock<Arc<Users>> = LazyLock::new(|| {
    let mut u = Users::default();
    u.set(OPERATOR.0, Role::Operator, OPERATOR.1).unwrap();
    u.set(VIEWER.0, Role::Viewer, VIEWER.1).unwrap();
    Arc::new(u)
});

/// Columns and rows of the test panel's production holes.
pub const COLUMNS: usize = 8;
/// Rows of production holes.
pub const ROWS: usize = 3;
/// Production holes plus the two datum holes.
pub const HOLES: usize = COLUMNS * ROWS + 2;

fn hole_id(i: usize) -> String {
    format!("H{:02}", i + 1)
}

/// The panel: two datum holes, then a grid of production holes (panel
/// frame, mm).
pub fn geometry() -> Vec<HoleGeometry> {
    let mut holes = vec![
        HoleGeometry {
            id: "D1".into(),
            position_mm: [-90.0, -20.0, 0.0],
            side: 1,
            reference: true,
        },
        HoleGeometry {
            id: "D2".into(),
            position_mm: [(COLUMNS as f64) * 150.0 - 60.0, 470.0, 0.0],
            side: 1,
            reference: true,
        },
    ];
    for r in 0..ROWS {
        for c in 0..COLUMNS {
            holes.push(HoleGeometry {
                id: hole_id(r * COLUMNS + c),
                position_mm: [c as f64 * 150.0, r as f64 * 150.0 + 75.0, 0.0],
                side: if c % 2 == 0 { 1 } else { 2 },
                reference: false,
            });
        }
    }
    holes
}

/// A calibration report with the keys of `calib pair --json`.
pub fn calibration() -> serde_json::Value {
    let points = [
        ("P1", 0.021),
        ("P2", 0.034),
        ("P3", 0.018),
        ("P4", 0.047),
        ("P5", 0.029),
        ("P6", 0.012),
        ("P7", 0.039),
        ("P8", 0.025),
    ];
    let rms = (points.iter().map(|p| p.1 * p.1).sum::<f64>() / points.len() as f64).sqrt();
    json!({
        "base1_from_base2": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 3000.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        "residuals": points.iter().map(|(name, e)| json!({
            "name": name, "error_mm": e, "dx_mm": e * 0.6, "dy_mm": -e * 0.5, "dz_mm": e * 0.62,
            "outlier": false,
        })).collect::<Vec<_>>(),
        "rms_mm": rms,
        "max_mm": 0.047,
        "predicted_error_mm": {"centroid": 0.011, "workspace_worst": 0.042, "workspace_worst_corner": [4000.0, 1500.0, 0.0]},
        "point_sigma_mm": {"used": 0.02, "instrument": 0.015, "from_residuals": 0.021},
        "warnings": [],
        "outliers": [],
    })
}

/// An idle cell with the panel loaded.
pub fn snapshot() -> Snapshot {
    let mut s = Snapshot::new();
    s.load_holes(geometry());
    assert_eq!(s.counts.total as usize, COLUMNS * ROWS);
    s.program = "test-panel".into();
    s.program_loaded = true;
    s.rails = vec![
        RailView {
            origin_mm: [-600.0, -900.0],
            direction: [1.0, 0.0],
            length_mm: 2400.0,
        },
        RailView {
            origin_mm: [-600.0, 1500.0],
            direction: [1.0, 0.0],
            length_mm: 2400.0,
        },
    ];
    s.panel_origin_mm = [0.0, 0.0];
    for r in &mut s.robots {
        r.connected = true;
        r.status = "ready".into();
        r.e1_mm = 600.0;
    }
    s.calibration = Some(serde_json::from_value(calibration()).unwrap());
    s
}

/// The plan rows of the panel's production holes.
pub fn plan() -> Vec<PlannedRow> {
    geometry()
        .iter()
        .filter(|h| !h.reference)
        .enumerate()
        .map(|(i, h)| PlannedRow {
            id: h.id.clone(),
            seq: i as i64 + 1,
            master: journal::RobotId::from_number(h.side).expect("side 1 or 2"),
            e1_mm: [h.position_mm[0] + 600.0, h.position_mm[0] + 600.0],
            fastener: "HL10-6".into(),
            stack_mm: 6.35,
        })
        .collect()
}

/// Records a whole hole in the journal, every step, with measurements.
pub fn journal_hole_done(j: &mut Journal, id: &str, n: usize) {
    let x = n as f64;
    for step in [Step::Approach, Step::Reference, Step::Normal, Step::Clamp] {
        j.begin_step(id, step, &json!({})).unwrap();
        let m = match step {
            Step::Normal => Measurements {
                normal: Some([0.0, 0.0, 1.0]),
                normal_deviation_deg: Some(0.1 + 0.01 * x),
                ..Measurements::default()
            },
            Step::Clamp => Measurements {
                clamp_force_robot1_n: Some(800.0 + x),
                clamp_force_robot2_n: Some(805.0 + x),
                stack_mm: Some(6.30 + 0.001 * x),
                ..Measurements::default()
            },
            _ => Measurements::default(),
        };
        j.finish_step(id, step, &m).unwrap();
    }
    for (step, m) in [
        (
            Step::Drill,
            // The twin scores both tools against its truth while the
            // master drills: the drill step carries the scores.
            Measurements {
                drill_depth_mm: Some(6.9),
                tool_serial: Some("T-0042".into()),
                truth_position_mm: Some(0.11 + 0.001 * x),
                truth_normal_deg: Some(0.021),
                truth_slave_position_mm: Some(0.135),
                truth_slave_normal_deg: Some(0.032),
                truth_coaxiality_mm: Some(0.047),
                truth_coaxiality_deg: Some(0.026),
                ..Measurements::default()
            },
        ),
        (
            Step::Countersink,
            Measurements {
                countersink_depth_mm: Some(1.2),
                ..Measurements::default()
            },
        ),
        (
            Step::Insert,
            Measurements {
                fastener: Some("HL10-6".into()),
                ..Measurements::default()
            },
        ),
        (
            Step::Rivet,
            Measurements {
                rivet_energy_j: Some(42.0 + 0.1 * x),
                ..Measurements::default()
            },
        ),
        (Step::Unclamp, Measurements::default()),
    ] {
        j.begin_step(id, step, &json!({})).unwrap();
        j.finish_step(id, step, &m).unwrap();
    }
    j.complete_hole(id, "ok").unwrap();
}

/// Records a hole whose drilling began and failed: it needs inspection.
pub fn journal_hole_failed(j: &mut Journal, id: &str) {
    j.begin_step(id, Step::Drill, &json!({})).unwrap();
    j.fail_step(id, Step::Drill, "spindle torque limit")
        .unwrap();
}

/// A journal with the panel planned, two holes done, one needing
/// inspection and one skipped (a name with a comma and a quote, for CSV).
pub fn sample_journal(dir: &Path) -> PathBuf {
    let path = dir.join("journal.sqlite");
    let mut j = Journal::open(&path).unwrap();
    j.plan_holes(&plan()).unwrap();
    journal_hole_done(&mut j, "H01", 0);
    journal_hole_done(&mut j, "H02", 1);
    journal_hole_failed(&mut j, "H03");
    j.skip_hole("H04", "normal out of tolerance, \"1.3 deg\"")
        .unwrap();
    path
}

/// Serves the HMI on a loopback port with the default limits; returns its
/// address.
pub async fn serve(hub: &Hub, journal: Option<PathBuf>) -> SocketAddr {
    serve_limited(hub, journal, hmi::ConnectionLimits::default()).await
}

/// Serves the HMI on a loopback port within `limits`; returns its address.
pub async fn serve_limited(
    hub: &Hub,
    journal: Option<PathBuf>,
    limits: hmi::ConnectionLimits,
) -> SocketAddr {
    serve_with(hub, journal, limits, None).await
}

/// Serves the HMI on a loopback port within `limits`, over TLS when `tls`
/// is given; returns its address.
pub async fn serve_with(
    hub: &Hub,
    journal: Option<PathBuf>,
    limits: hmi::ConnectionLimits,
    tls: Option<Arc<rustls::ServerConfig>>,
) -> SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    hub.set_journal(journal);
    let config = hmi::HmiConfig {
        hub: hub.clone(),
        users: USERS.clone(),
        hosts: vec!["cell.example".into()],
        limits,
        tls,
    };
    tokio::spawn(hmi::serve(listener, config));
    addr
}

/// A test runner: drills the panel's production holes in order. Each
/// hole is published active, then waits for one permit of `steps` (the
/// test decides when it finishes), then is published done (or, by the
/// script below, skipped or needing inspection) and written to the
/// journal. Between holes it stops at the hub's checkpoint, so a Hold
/// becomes Held there and waits for Resume or Abort.
pub fn spawn_runner(
    hub: Hub,
    journal: Option<PathBuf>,
    steps: Arc<Semaphore>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut j = journal.map(|p| {
            let mut j = Journal::open(&p).unwrap();
            j.plan_holes(&plan()).unwrap();
            j
        });
        if hub.wait_for_start().await == Checkpoint::Abort {
            hub.finish(CellState::Aborted, "aborted before the start");
            return;
        }
        let holes = geometry();
        let production: Vec<(usize, HoleGeometry)> = holes
            .iter()
            .cloned()
            .enumerate()
            .filter(|(_, h)| !h.reference)
            .collect();
        for (n, (i, h)) in production.iter().enumerate() {
            if hub.checkpoint().await == Checkpoint::Abort {
                hub.finish(CellState::Aborted, "aborted by the operator");
                return;
            }
            let master = if h.side == 1 { 0 } else { 1 };
            hub.publish(|s| {
                s.current_hole = Some(h.id.clone());
                s.current_step = Some(journal::Step::Drill);
                s.hole_status[*i] = HoleStatus::Active;
                for (k, r) in s.robots.iter_mut().enumerate() {
                    r.role = Some(if k == master {
                        control::RobotRole::Master
                    } else {
                        control::RobotRole::Slave
                    });
                    r.e1_mm = h.position_mm[0] + 600.0;
                    r.moving = true;
                    r.status = format!("at {}", h.id);
                    r.joints_deg = [
                        10.0 + n as f64,
                        -35.0,
                        95.0,
                        0.5 * n as f64,
                        40.0,
                        -12.0 + k as f64,
                    ];
                }
            });
            let Ok(permit) = steps.acquire().await else {
                return;
            };
            permit.forget();
            let outcome = match n {
                5 => HoleStatus::Skipped,
                9 => HoleStatus::NeedsInspection,
                _ => HoleStatus::Done,
            };
            if let Some(j) = j.as_mut() {
                match outcome {
                    HoleStatus::Skipped => j.skip_hole(&h.id, "normal out of tolerance").unwrap(),
                    HoleStatus::NeedsInspection => journal_hole_failed(j, &h.id),
                    _ => journal_hole_done(j, &h.id, n),
                }
            }
            hub.publish(|s| {
                s.hole_status[*i] = outcome;
                s.current_step = Some(journal::Step::Unclamp);
                match outcome {
                    HoleStatus::Skipped => s.counts.skipped += 1,
                    HoleStatus::NeedsInspection => s.counts.needs_inspection += 1,
                    _ => s.counts.done += 1,
                }
                for r in &mut s.robots {
                    r.moving = false;
                }
                let wobble = |k: usize| ((n * 7 + k * 3) % 11) as f64 * 0.35;
                s.push_responses(
                    (0..4).flat_map(|k| [(1, 3.6 + wobble(k)), (2, 3.9 + wobble(k + 5))]),
                );
            });
        }
        hub.finish(CellState::Finished, "every hole worked");
    })
}
