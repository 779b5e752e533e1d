//! `tandem demo`: the cell's main job on the digital twin, end to end.
//!
//! It builds the twin (two KR 500 on 30 m rails, a fuselage panel with a
//! fixture error), calibrates the base frames from a simulated tracker
//! session, starts the cell server and two `tandem robot-sim` processes on
//! loopback, plans a hole program, and runs it: referencing from the datum
//! holes with the master's line scanner, then per hole approach, normal
//! measurement and correction about the tool point, the slave placed from the
//! master through the calibration, clamping, drilling and countersinking,
//! fastener feed, electromagnetic riveting on both sides, unclamping. Every
//! step is journaled before it is commanded. The hole position and normal
//! reached are scored against the twin's truth.
//!
//! The workflow lives here, in the binary, until the real-cell runner needs
//! it in a library. Interlocks: the clamp force band and the 0.5 deg normal
//! limit before drilling. Fault reactions: a lost robot, a device fault or an
//! operator interrupt hold the cell in a safe state (robots stopped, device
//! outputs off, the running step failed in the journal); `--resume` continues.
//! There is no operator console yet (the HMI brings it).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use cell::hole::{Hole, Program};
use cell::journal::{Journal, Measurements, PlannedRow, Step};
use cell::plan::{CellLayout, Plan, PlanOptions, flange_targets, plan};
use cell::process::{correct_normal, normal_from_distances, reference, slave_pose};
use clap::Args;
use comm::server::{Cell, CellEvent};
use devices::{Devices, DrillParams, Fastener, SimBus, SimConfig, cell_layout};
use geom::Point3;
use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, Unit, Vector3};
use proto::msg::{Command, MotionType, MoveCommand, Pose, Section};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use sim::panel::{PanelSpec, SimPanel};
use sim::robot::{ErrorModel, SimRobot};
use sim::sensors::{LaserSensors, LineScanner};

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
    /// Continue an interrupted demo from the journal in this folder.
    #[arg(long, conflicts_with = "holes")]
    resume: Option<PathBuf>,
    /// Fault injection for tests: KIND@N with KIND spindle-jam, feeder-empty,
    /// clamp-lost or robot-lost, before the N-th hole (0-based) of this run.
    #[arg(long, hide = true)]
    inject: Vec<String>,
}

/// A fault to inject before a hole (tests of the fault reactions).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Injection {
    Device(devices::Fault),
    RobotLost,
}

fn parse_injection(s: &str) -> Result<(usize, Injection), Failure> {
    let (kind, at) = s
        .split_once('@')
        .ok_or_else(|| Failure::input(format!("--inject {s}: expected KIND@N")))?;
    let at: usize = at
        .parse()
        .map_err(|_| Failure::input(format!("--inject {s}: \"{at}\" is not a hole number")))?;
    let what = match kind {
        "spindle-jam" => Injection::Device(devices::Fault::SpindleJam(devices::Robot::One)),
        "feeder-empty" => Injection::Device(devices::Fault::FeederEmpty),
        "clamp-lost" => Injection::Device(devices::Fault::ClampLost(devices::Robot::Two)),
        "robot-lost" => Injection::RobotLost,
        other => {
            return Err(Failure::input(format!(
                "--inject {s}: unknown fault \"{other}\""
            )));
        }
    };
    Ok((at, what))
}

const TOOL_MM: f64 = 600.0;
const STATION_E1: f64 = 15000.0;
const CLAMP_N: f32 = 1000.0;
const CLAMP_BAND: (f32, f32) = (900.0, 1100.0);
const NORMAL_LIMIT_DEG: f64 = 0.5;

struct Twin {
    layout: CellLayout,
    panel: SimPanel,
    mirrors: [SimRobot; 2],
    lasers: LaserSensors,
    scanner: LineScanner,
    rng: ChaCha8Rng,
    /// base1_from_base2 with both bases at the calibration station.
    base1_from_base2: Isometry3<f64>,
}

/// The program the demo drills: the panel's datum holes and its first
/// `n` production holes, alternating the drilling side by column.
fn program_from_panel(panel: &SimPanel, n: usize) -> Program {
    let mut holes = Vec::new();
    for h in panel.reference_holes() {
        holes.push(Hole {
            id: h.id.clone(),
            position: h.position,
            normal: h.normal,
            diameter_mm: 4.9,
            fastener: "NAS1097AD6".into(),
            stack_mm: panel.spec.thickness_mm,
            side: 1,
            reference: true,
        });
    }
    for (k, h) in panel.production_holes().take(n).enumerate() {
        let side = if k % 2 == 0 { 1 } else { 2 };
        let (position, normal) = if side == 1 {
            (h.position, h.normal)
        } else {
            (
                h.position - h.normal.into_inner() * panel.spec.thickness_mm,
                -h.normal,
            )
        };
        holes.push(Hole {
            id: h.id.clone(),
            position,
            normal,
            diameter_mm: 4.9,
            fastener: "NAS1097AD6".into(),
            stack_mm: panel.spec.thickness_mm,
            side,
            reference: false,
        });
    }
    Program {
        source: "twin panel".into(),
        holes,
    }
}

/// The pose as the protocol carries it, and the transform the robot will
/// rebuild from it (so the mirror sees exactly what the robot does).
fn pose_of(iso: &Isometry3<f64>) -> (Pose, Isometry3<f64>) {
    let k = Kuka::from_isometry(iso);
    (crate::comm_cmd::pose_from_kuka(&k), k.to_isometry())
}

struct Runner<'a> {
    cell: &'a Cell,
    twin: Twin,
    devices: Devices<SimBus>,
    events: tokio::sync::broadcast::Receiver<CellEvent>,
    next_move: u32,
    response_ms: Vec<f64>,
    modelled_s: f64,
    /// The journal step begun and not yet finished.
    open: Option<Step>,
}

/// Begins a journal step and remembers it as the open one.
fn begin(
    open: &mut Option<Step>,
    journal: &mut Journal,
    id: &str,
    step: Step,
    detail: &serde_json::Value,
) -> Result<(), cell::journal::JournalError> {
    journal.begin_step(id, step, detail)?;
    *open = Some(step);
    Ok(())
}

/// Finishes the open journal step.
fn finish(
    open: &mut Option<Step>,
    journal: &mut Journal,
    id: &str,
    step: Step,
    m: &Measurements,
) -> Result<(), cell::journal::JournalError> {
    journal.finish_step(id, step, m)?;
    *open = None;
    Ok(())
}

impl Runner<'_> {
    /// Moves robots (index 0/1) to flange poses in their bases at rail positions,
    /// together; mirrors the moves on the twin; returns the modelled duration.
    async fn move_robots(
        &mut self,
        moves: &[(usize, Isometry3<f64>, f64)],
    ) -> Result<f64, Failure> {
        let start = comm::clock::now_us() + 2_000;
        let mut sections = Vec::new();
        let mut ids = Vec::new();
        let mut modelled = 0.0f64;
        for (k, flange_in_base, e1) in moves {
            let (pose, exact) = pose_of(flange_in_base);
            self.next_move += 1;
            let id = self.next_move;
            ids.push((*k as u16 + 1, id));
            sections.push(Section {
                address: *k as u16 + 1,
                command: Command::Move(MoveCommand {
                    move_id: id,
                    target: pose,
                    e1_mm: *e1,
                    motion: MotionType::Ptp,
                    speed: 1.0,
                    start_at_us: start,
                }),
            });
            let m = &mut self.twin.mirrors[*k];
            let world = m.nominal_world_from_base_at(*e1) * exact;
            let t = m
                .move_to(&world, Some(*e1))
                .map_err(|e| Failure::other(format!("robot {}: {e}", k + 1)))?;
            modelled = modelled.max(t);
        }
        let r = self
            .cell
            .broadcast(sections, Duration::from_secs(5))
            .await
            .map_err(Failure::other)?;
        if !r.missing.is_empty() {
            return Err(Failure::other(format!(
                "robots {:?} did not acknowledge",
                r.missing
            )));
        }
        self.response_ms
            .extend(r.acks.iter().map(|(_, d)| d.as_secs_f64() * 1000.0));
        let deadline = tokio::time::Instant::now() + Duration::from_secs(600);
        let mut waiting = ids;
        while !waiting.is_empty() {
            match tokio::time::timeout_at(deadline, self.events.recv()).await {
                Ok(Ok(CellEvent::Done {
                    address, move_id, ..
                })) => waiting.retain(|w| *w != (address, move_id)),
                Ok(Ok(CellEvent::RobotError { address, text, .. })) => {
                    return Err(Failure::other(format!("robot {address}: {text}")));
                }
                Ok(Ok(CellEvent::Lost { address, reason })) => {
                    return Err(Failure::other(format!("robot {address} lost: {reason}")));
                }
                Ok(Ok(_)) | Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
                _ => return Err(Failure::other("robots did not finish their moves")),
            }
        }
        self.modelled_s += modelled;
        Ok(modelled)
    }

    /// The believed and true tool (TCP) frames of robot `k`, world. The true
    /// one carries the robot's repeatability noise, drawn afresh each time.
    fn tool(&mut self, k: usize) -> (Isometry3<f64>, Isometry3<f64>) {
        let tcp = Translation3::new(TOOL_MM, 0.0, 0.0);
        let m = &mut self.twin.mirrors[k];
        (m.nominal_flange_in_world() * tcp, m.flange_in_world() * tcp)
    }

    /// Referencing for master `k`: measure the datum holes with its line
    /// scanner; the correction of the nominal panel placement.
    async fn reference(
        &mut self,
        k: usize,
        program: &Program,
        batch_e1: f64,
    ) -> Result<cell::process::Referencing, Failure> {
        let mut nominal = Vec::new();
        let mut measured = Vec::new();
        for h in program.reference_holes() {
            let mut seen_from = h.clone();
            if k == 1 {
                seen_from.position = h.position - h.normal.into_inner() * h.stack_mm;
                seen_from.normal = -h.normal;
                seen_from.side = 2;
            }
            let t = flange_targets(&seen_from, &self.twin.layout).map_err(Failure::other)?;
            let world_from_rail = self.twin.layout.world_from_rail[k];
            let m = &self.twin.mirrors[k];
            // Measure from the batch's rail position when it reaches, so that
            // the rail's own straightness error is the same as at the holes;
            // search the rail only when it does not.
            let e1 = if reaches(&self.twin, k, &t.master_in_world, batch_e1) {
                batch_e1
            } else {
                self.twin
                    .layout
                    .model
                    .choose_e1(
                        &(world_from_rail.inverse() * t.master_in_world),
                        Some((m.e1_mm(), m.joints_deg())),
                        &kin::rail::E1Options::default(),
                    )
                    .ok_or_else(|| {
                        Failure::other(format!(
                            "datum hole {} is out of reach of robot {}",
                            h.id,
                            k + 1
                        ))
                    })?
                    .e1_mm
            };
            let in_base = m.nominal_world_from_base_at(e1).inverse() * t.master_in_world;
            self.move_robots(&[(k, in_base, e1)]).await?;
            let (believed, truth) = self.tool(k);
            let reading = self
                .twin
                .scanner
                .find_hole(&mut self.twin.rng, &truth, &self.twin.panel, &h.id)
                .map_err(Failure::other)?;
            nominal.push((h.id.clone(), t.point_in_world));
            measured.push((h.id.clone(), believed * reading));
        }
        reference(&nominal, &measured, 2.0).map_err(Failure::input)
    }
}

/// Whether robot `k` reaches `flange_in_world` within its limits with its rail at `e1`.
fn reaches(twin: &Twin, k: usize, flange_in_world: &Isometry3<f64>, e1: f64) -> bool {
    let m = &twin.mirrors[k];
    let in_base = m.nominal_world_from_base_at(e1).inverse() * flange_in_world;
    twin.layout
        .model
        .inverse(&in_base)
        .iter()
        .any(|s| s.within_limits)
}

/// The master's rail position for the batch of step `i`: the median of the
/// planned positions, so that datum holes and holes are reached from one place.
fn batch_rail_position(plan: &Plan, i: usize) -> f64 {
    let master = plan.steps[i].master;
    let k = usize::from(master) - 1;
    let batch = plan.batches.iter().find(|b| b.holes.contains(&i));
    let mut e: Vec<f64> = match batch {
        Some(b) => b.holes.iter().map(|&j| plan.steps[j].e1_mm[k]).collect(),
        None => vec![plan.steps[i].e1_mm[k]],
    };
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

/// `base2_from_base1` for the bases at rail positions `e1` (robot 1) and `e2` (robot 2).
fn base2_from_base1(twin: &Twin, e1: f64, e2: f64) -> Isometry3<f64> {
    let axis = twin.layout.model.rail_axis();
    let t1 = Isometry3::from_parts(
        Translation3::from(axis * (e1 - STATION_E1)),
        nalgebra::UnitQuaternion::identity(),
    );
    let t2 = Isometry3::from_parts(
        Translation3::from(axis * (e2 - STATION_E1)),
        nalgebra::UnitQuaternion::identity(),
    );
    (t1.inverse() * twin.base1_from_base2 * t2).inverse()
}

fn build_twin(seed: u64, out: &Path) -> Result<Twin, Failure> {
    // Calibrate the base frames from a simulated tracker session.
    let (files, _truth) = sim::session::generate(&sim::session::SessionSpec {
        seed,
        ..sim::session::SessionSpec::default()
    })
    .map_err(Failure::other)?;
    let session_dir = out.join("tracker-session");
    sim::session::write(&session_dir, &files)?;
    let s = calib::session::calibrate_session(
        &session_dir,
        &calib::pair::PairOptions::default(),
        "twin tracker (AT500 model)",
        &humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
    )?;
    s.calibration.write(&out.join("calibration.json"))?;
    let layout = CellLayout::twin().map_err(Failure::other)?;
    // Eight datum holes around the pattern (the most the panel model places).
    let spec = PanelSpec {
        reference_holes: 8,
        ..PanelSpec::default()
    };
    let panel =
        SimPanel::new(spec, layout.world_from_panel, 1.0, 0.05, seed).map_err(Failure::other)?;
    let mirrors = [0usize, 1].map(|k| {
        SimRobot::new(
            layout.model.clone(),
            layout.world_from_rail[k],
            &ErrorModel::default(),
            k as u64 + 1,
        )
    });
    Ok(Twin {
        layout,
        panel,
        mirrors,
        lasers: LaserSensors::default(),
        scanner: LineScanner::default(),
        rng: ChaCha8Rng::seed_from_u64(seed ^ 0xDE40),
        base1_from_base2: s.pair.base1_from_base2,
    })
}

struct HoleResult {
    position_error_mm: f64,
    normal_error_deg: f64,
    modelled_s: f64,
}

/// One hole, every step journaled before it is commanded.
async fn run_hole(
    run: &mut Runner<'_>,
    journal: &mut Journal,
    plan: &Plan,
    index: usize,
    program: &Program,
    correction: &cell::process::Referencing,
    batch_e1: f64,
) -> Result<Option<HoleResult>, Failure> {
    let step = &plan.steps[index];
    let hole = program
        .holes
        .iter()
        .find(|h| h.id == step.id)
        .ok_or_else(|| Failure::other(format!("hole {} is not in the program", step.id)))?;
    let jerr = |e: cell::journal::JournalError| Failure::other(e);
    let m = usize::from(step.master) - 1;
    let s = 1 - m;
    let modelled_before = run.modelled_s;
    // The rigid part of the referencing moves the panel; the residual model
    // shifts each hole by what the rigid fit left at the datum holes around it.
    let nominal_point = run.twin.layout.world_from_panel * hole.position;
    let shift = correction
        .residual_model
        .map(|r| r.at(&nominal_point))
        .unwrap_or_else(Vector3::zeros);
    let mut layout = run.twin.layout.clone();
    layout.world_from_panel = correction.measured_from_nominal * layout.world_from_panel;
    let mut t = flange_targets(hole, &layout).map_err(Failure::other)?;
    t.master_in_world = Translation3::from(shift) * t.master_in_world;

    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Approach,
        &json!({"e1_mm": step.e1_mm}),
    )
    .map_err(jerr)?;
    let e1m = if reaches(&run.twin, m, &t.master_in_world, batch_e1) {
        batch_e1
    } else {
        step.e1_mm[m]
    };
    let master_base = run.twin.mirrors[m].nominal_world_from_base_at(e1m);
    run.move_robots(&[(m, master_base.inverse() * t.master_in_world, e1m)])
        .await?;
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Approach,
        &Measurements::default(),
    )
    .map_err(jerr)?;

    // Normal: measure, correct about the tool point, measure again.
    begin(&mut run.open, journal, &hole.id, Step::Normal, &json!({})).map_err(jerr)?;
    let mut deviation = 0.0;
    for attempt in 0..3 {
        let (_, truth) = run.tool(m);
        let d = run
            .twin
            .lasers
            .measure(&mut run.twin.rng, &truth, &run.twin.panel)
            .map_err(Failure::other)?;
        // The controller's own normal from the four readings (the twin only
        // produces the readings).
        let n = normal_from_distances(&run.twin.lasers.offsets_mm, &d).map_err(Failure::other)?;
        deviation = n.angle(&Unit::new_normalize(-Vector3::x())).to_degrees();
        if deviation < 0.05 || attempt == 2 {
            break;
        }
        let believed = run.twin.mirrors[m].nominal_flange_in_world();
        let (corrected, _) = correct_normal(&believed, &n, TOOL_MM);
        run.move_robots(&[(m, master_base.inverse() * corrected, e1m)])
            .await?;
    }
    if deviation > NORMAL_LIMIT_DEG {
        journal
            .fail_step(
                &hole.id,
                Step::Normal,
                &format!("normal deviation {deviation:.3} deg"),
            )
            .map_err(jerr)?;
        return Ok(None);
    }
    let (_, true_tool) = run.tool(m);
    let normal_world = Vector3::new(
        t.normal_in_world.x,
        t.normal_in_world.y,
        t.normal_in_world.z,
    );
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Normal,
        &Measurements {
            normal: Some([normal_world.x, normal_world.y, normal_world.z]),
            normal_deviation_deg: Some(deviation),
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;

    // The slave from the master's corrected pose, through the calibration.
    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Clamp,
        &json!({"force_n": CLAMP_N}),
    )
    .map_err(jerr)?;
    let master_in_base = master_base.inverse() * run.twin.mirrors[m].nominal_flange_in_world();
    let e1s = step.e1_mm[s];
    let (e_r1, e_r2) = if m == 0 { (e1m, e1s) } else { (e1s, e1m) };
    let b2_from_b1 = base2_from_base1(&run.twin, e_r1, e_r2);
    let slave_in_base = if m == 0 {
        slave_pose(&master_in_base, &b2_from_b1, TOOL_MM, hole.stack_mm)
    } else {
        slave_pose(
            &master_in_base,
            &b2_from_b1.inverse(),
            TOOL_MM,
            hole.stack_mm,
        )
    };
    run.move_robots(&[(s, slave_in_base, e1s)]).await?;
    for k in 0..2 {
        run.devices.foot[k]
            .clamp(&mut run.devices.image, CLAMP_N)
            .map_err(Failure::other)?;
    }
    run.devices
        .cycle_until(1000, "clamp", |d| {
            Ok(
                d.foot[0].clamped_within(&d.image, CLAMP_BAND.0, CLAMP_BAND.1)?
                    && d.foot[1].clamped_within(&d.image, CLAMP_BAND.0, CLAMP_BAND.1)?,
            )
        })
        .map_err(Failure::other)?;
    let forces: Vec<f64> = (0..2)
        .map(|k| {
            run.devices.foot[k]
                .status(&run.devices.image)
                .map(|s| f64::from(s.force_n))
                .unwrap_or(f64::NAN)
        })
        .collect();
    let stack = run.devices.foot[m]
        .stack_mm(&run.devices.image)
        .ok()
        .flatten()
        .map(f64::from);
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Clamp,
        &Measurements {
            clamp_force_robot1_n: Some(forces[0]),
            clamp_force_robot2_n: Some(forces[1]),
            stack_mm: stack,
            e1_robot1_mm: Some(e_r1),
            e1_robot2_mm: Some(e_r2),
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;

    // Drill (the irreversible step), countersink, insert, rivet, unclamp.
    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Drill,
        &json!({"diameter_mm": hole.diameter_mm}),
    )
    .map_err(jerr)?;
    let params = DrillParams {
        diameter_mm: hole.diameter_mm as f32,
        depth_mm: hole.stack_mm as f32 + 1.0,
        feed_mm_min: 200.0,
    };
    let drilled = spindle_op(&mut run.devices, m, "drill", |s, img| {
        s.start_drill(img, params)
    })?;
    let depth = Some(f64::from(drilled.depth_mm));
    let corrected = true_tool.translation.vector;
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Drill,
        &Measurements {
            drill_depth_mm: depth,
            corrected: Some([corrected.x, corrected.y, corrected.z]),
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;
    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Countersink,
        &json!({"depth_mm": 0.8}),
    )
    .map_err(jerr)?;
    let sunk = spindle_op(&mut run.devices, m, "countersink", |s, img| {
        s.start_countersink(img, 0.8)
    })?;
    let csk = Some(f64::from(sunk.csk_mm));
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Countersink,
        &Measurements {
            countersink_depth_mm: csk,
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;
    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Insert,
        &json!({"fastener": hole.fastener}),
    )
    .map_err(jerr)?;
    run.devices
        .feeder
        .request(
            &mut run.devices.image,
            Fastener {
                type_code: 1,
                length_mm: 9.5,
            },
        )
        .map_err(Failure::other)?;
    run.devices
        .cycle_until(100_000, "fastener", |d| d.feeder.is_fed(&d.image))
        .map_err(Failure::other)?;
    run.devices
        .feeder
        .finish(&mut run.devices.image)
        .map_err(Failure::other)?;
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Insert,
        &Measurements {
            fastener: Some(hole.fastener.clone()),
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;
    begin(
        &mut run.open,
        journal,
        &hole.id,
        Step::Rivet,
        &json!({"energy_j": 2000.0}),
    )
    .map_err(jerr)?;
    run.devices
        .cycle_until(100_000, "EMR ready", |d| {
            Ok(d.emr[0].status(&d.image)?.ready && d.emr[1].status(&d.image)?.ready)
        })
        .map_err(Failure::other)?;
    run.devices
        .fire_both([2000.0, 2000.0])
        .map_err(Failure::other)?;
    run.devices
        .cycle_until(100_000, "EMR fired", |d| {
            Ok(d.emr[0].delivered_j(&d.image)?.is_some()
                && d.emr[1].delivered_j(&d.image)?.is_some())
        })
        .map_err(Failure::other)?;
    let energy = run.devices.emr[m]
        .delivered_j(&run.devices.image)
        .ok()
        .flatten()
        .map(f64::from);
    for k in 0..2 {
        run.devices.emr[k]
            .finish(&mut run.devices.image)
            .map_err(Failure::other)?;
    }
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Rivet,
        &Measurements {
            rivet_energy_j: energy,
            ..Measurements::default()
        },
    )
    .map_err(jerr)?;
    begin(&mut run.open, journal, &hole.id, Step::Unclamp, &json!({})).map_err(jerr)?;
    for k in 0..2 {
        run.devices.foot[k]
            .release(&mut run.devices.image)
            .map_err(Failure::other)?;
    }
    run.devices.cycle().map_err(Failure::other)?;
    finish(
        &mut run.open,
        journal,
        &hole.id,
        Step::Unclamp,
        &Measurements::default(),
    )
    .map_err(jerr)?;
    journal.complete_hole(&hole.id, "ok").map_err(jerr)?;

    // Score against the truth: where the master's tool point really was, and its axis.
    let (true_point, true_normal) = {
        let (p, n) = run
            .twin
            .panel
            .hole_true_in_world(&hole.id)
            .map_err(Failure::other)?;
        if hole.side == 1 {
            (p, n.into_inner())
        } else {
            (p - n.into_inner() * hole.stack_mm, -n.into_inner())
        }
    };
    let tcp = Point3::from(true_tool.translation.vector);
    let axis = true_tool.rotation * Vector3::x();
    Ok(Some(HoleResult {
        position_error_mm: (tcp - true_point).norm(),
        normal_error_deg: axis.angle(&-true_normal).to_degrees(),
        modelled_s: run.modelled_s - modelled_before + process_s(&PlanOptions::default()),
    }))
}

/// Starts an operation on robot `m`'s spindle, cycles the bus until it is
/// done, reads its final status and drops the command.
fn spindle_op(
    devices: &mut Devices<SimBus>,
    m: usize,
    what: &'static str,
    start: impl FnOnce(
        &devices::Spindle,
        &mut devices::ProcessImage,
    ) -> Result<(), devices::DeviceError>,
) -> Result<devices::SpindleStatus, Failure> {
    start(&devices.spindle[m], &mut devices.image).map_err(Failure::other)?;
    devices
        .cycle_until(100_000, what, |d| d.spindle[m].is_done(&d.image))
        .map_err(Failure::other)?;
    let status = devices.spindle[m]
        .status(&devices.image)
        .map_err(Failure::other)?;
    devices.spindle[m]
        .finish(&mut devices.image)
        .map_err(Failure::other)?;
    devices.cycle().map_err(Failure::other)?;
    Ok(status)
}

/// The modelled process time of one hole (s), from the planner's figures.
fn process_s(o: &PlanOptions) -> f64 {
    o.normal_measure_s + o.clamp_unclamp_s + o.drill_countersink_s + o.insert_s + o.rivet_s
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
    std::fs::create_dir_all(&out).map_err(|e| Failure::other(format!("{}: {e}", out.display())))?;
    let db = out.join("journal.sqlite");
    let resuming = args.resume.is_some();
    if resuming && !db.is_file() {
        return Err(Failure::input(format!(
            "{}: no journal to resume",
            db.display()
        )));
    }
    if !resuming && db.exists() {
        return Err(Failure::input(format!(
            "{} already holds a journal: resume it with --resume {}, or choose another --out",
            out.display(),
            out.display()
        )));
    }
    if !resuming {
        // The demo's settings go into a new journal under a temporary name,
        // which is renamed into place only once they are durable: a journal
        // at `db` always knows how to resume, however early a run was killed.
        let fresh = out.join("journal.sqlite.new");
        for f in ["", "-wal", "-shm"] {
            let _ = std::fs::remove_file(out.join(format!("journal.sqlite.new{f}")));
        }
        {
            let mut j = Journal::open(&fresh).map_err(Failure::input)?;
            let settings = json!({"seed": args.seed, "holes": args.holes}).to_string();
            j.set_meta("demo", &settings).map_err(Failure::other)?;
        }
        for f in ["-wal", "-shm"] {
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
    let speed = match args.speed.as_str() {
        "max" => "instant".to_string(),
        s => match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => s.to_string(),
            _ => {
                return Err(Failure::input(format!(
                    "--speed: \"{s}\" is neither a positive number nor \"max\""
                )));
            }
        },
    };
    let injections: Vec<(usize, Injection)> = args
        .inject
        .iter()
        .map(|s| parse_injection(s))
        .collect::<Result<_, _>>()?;
    let wall = Instant::now();
    let twin = build_twin(seed, &out)?;
    let program = program_from_panel(&twin.panel, holes);
    cell::program::require_references(&program, 3).map_err(Failure::input)?;
    calib::calfile::write_atomic(
        &out.join("program.csv"),
        cell::program::to_csv(&program).as_bytes(),
    )?;
    let plan = plan(&program, &twin.layout, &PlanOptions::default()).map_err(Failure::input)?;
    // Plan the holes into the journal: on a resume this is a no-op when the
    // plan is already there (and completes it when a run died before).
    let rows: Vec<PlannedRow> = plan
        .steps
        .iter()
        .enumerate()
        .map(|(i, st)| {
            let hole = program.holes.iter().find(|h| h.id == st.id);
            PlannedRow {
                id: st.id.clone(),
                seq: i as i64,
                master: st.master,
                e1_mm: st.e1_mm,
                fastener: hole.map(|h| h.fastener.clone()).unwrap_or_default(),
                stack_mm: hole.map(|h| h.stack_mm).unwrap_or(f64::NAN),
            }
        })
        .collect();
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
    let bus = SimBus::new(&layout, SimConfig::instant(), seed).map_err(Failure::other)?;
    let devices = Devices::new(&layout, bus).map_err(Failure::other)?;
    let summary = rt.block_on(async {
        let (cell, children, _dir) = crate::comm_cmd::sim_cell(
            2,
            comm::link::Encoding::Binary,
            &["--speed", &speed],
            &[],
            Duration::from_millis(100),
        )
        .await?;
        let events = cell.events();
        let mut run = Runner {
            open: None,
            cell: &cell,
            twin,
            devices,
            events,
            next_move: 0,
            response_ms: Vec::new(),
            modelled_s: 0.0,
        };
        run.devices.cycle().map_err(Failure::other)?;
        let bar = indicatif::ProgressBar::new(plan.steps.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} holes {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let mut results = Vec::new();
        let mut references = Vec::new();
        let loop_started = Instant::now();
        let mut current_master = None;
        let mut correction: Option<cell::process::Referencing> = None;
        let mut children = children;
        let mut run_index = 0usize;
        let mut held: Option<String> = None;
        // The operator's Hold: an interrupt (Ctrl-C) stops the cell after the
        // hole in progress, in the safe state, ready for --resume.
        let operator_hold = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        {
            let flag = operator_hold.clone();
            tokio::spawn(async move {
                if tokio::signal::ctrl_c().await.is_ok() {
                    flag.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            });
        }
        for (i, st) in plan.steps.iter().enumerate() {
            let state = journal.hole(&st.id).map_err(Failure::other)?.state;
            if state != cell::journal::HoleState::Planned {
                bar.inc(1);
                continue;
            }
            let batch_e1 = batch_rail_position(&plan, i);
            if operator_hold.load(std::sync::atomic::Ordering::Relaxed) {
                held = Some("held by the operator (interrupt)".to_string());
                break;
            }
            if current_master != Some(st.master) {
                // A master/slave switch changes the pressure feet at the tool
                // magazine: tool 1 is the drilling foot, tool 2 the clamping one.
                if current_master.is_some() {
                    let tool = if st.master == 1 { 1 } else { 2 };
                    run.devices
                        .magazine
                        .request(&mut run.devices.image, tool)
                        .map_err(Failure::other)?;
                    run.devices
                        .cycle_until(100_000, "pressure-foot change", |d| {
                            d.magazine.is_done(&d.image)
                        })
                        .map_err(Failure::other)?;
                    run.devices
                        .magazine
                        .finish(&mut run.devices.image)
                        .map_err(Failure::other)?;
                    run.devices.cycle().map_err(Failure::other)?;
                }
                let r = run
                    .reference(usize::from(st.master) - 1, &program, batch_e1)
                    .await?;
                references.push(json!({
                    "master": st.master,
                    "rigid_max_mm": r.max_mm,
                    "rms_after_model_mm": r.rms_after_model_mm,
                }));
                correction = Some(r);
                current_master = Some(st.master);
            }
            let Some(correction) = correction.as_ref() else {
                return Err(Failure::other("no referencing before the first hole"));
            };
            for (_, what) in injections.iter().filter(|(at, _)| *at == run_index) {
                match what {
                    Injection::Device(f) => run.devices.backend_mut().inject(*f),
                    Injection::RobotLost => {
                        // The robot-sim process dies (as a controller crash would).
                        if let Some(c) = children.get_mut(1) {
                            let _ = c.start_kill();
                        }
                    }
                }
            }
            run_index += 1;
            let outcome = run_hole(
                &mut run,
                &mut journal,
                &plan,
                i,
                &program,
                correction,
                batch_e1,
            )
            .await;
            let outcome = match outcome {
                Ok(o) => o,
                Err(f) => {
                    // The defined safe state: robots stopped, every device output
                    // off, the step that was running marked failed in the journal
                    // (a hole whose drilling had begun becomes needs_inspection).
                    let stop: Vec<Section> = run
                        .cell
                        .robots()
                        .into_iter()
                        .map(|a| Section {
                            address: a,
                            command: Command::Stop,
                        })
                        .collect();
                    if !stop.is_empty() {
                        let _ = run.cell.broadcast(stop, Duration::from_secs(1)).await;
                    }
                    run.devices.stop_all();
                    let _ = run.devices.cycle();
                    let step = run.open.take();
                    if let Some(step) = step {
                        let _ = journal.fail_step(&st.id, step, &f.message);
                    }
                    held = Some(format!(
                        "held at hole {} during {}: {}",
                        st.id,
                        step.map(|s| s.as_str()).unwrap_or("approach"),
                        f.message
                    ));
                    break;
                }
            };
            match outcome {
                Some(r) => {
                    bar.set_message(format!("{} at {:.3} mm", st.id, r.position_error_mm));
                    results.push(r);
                }
                None => {
                    journal.skip_hole(&st.id, "normal out of tolerance").ok();
                }
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        let loop_s = loop_started.elapsed().as_secs_f64();
        drop(children);
        Ok::<_, Failure>((results, references, run.response_ms, loop_s, held))
    })?;
    let (results, references, response_ms, loop_s, held) = summary;
    let overhead_ms = if results.is_empty() {
        0.0
    } else {
        loop_s * 1000.0 / results.len() as f64
    };
    let records = journal.holes().map_err(Failure::other)?;
    let count = |s: cell::journal::HoleState| records.iter().filter(|r| r.state == s).count();
    let pos: Vec<f64> = results.iter().map(|r| r.position_error_mm).collect();
    let nrm: Vec<f64> = results.iter().map(|r| r.normal_error_deg).collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let cycle: Vec<f64> = results.iter().map(|r| r.modelled_s).collect();
    let resp = comm::stats::summarize(&response_ms);
    let report = json!({
        "holes_total": records.len(),
        "holes_done": count(cell::journal::HoleState::Done),
        "holes_needing_inspection": count(cell::journal::HoleState::NeedsInspection),
        "holes_skipped": count(cell::journal::HoleState::Skipped),
        "position_error_mm": {"mean": mean(&pos), "max": max(&pos)},
        "normal_error_deg": {"mean": mean(&nrm), "max": max(&nrm)},
        "cycle_s_mean": mean(&cycle),
        "role_switches": plan.role_switches,
        "referencing": references,
        "response_ms": {"mean": resp.mean, "p50": resp.p50, "p99": resp.p99, "max": resp.max, "count": resp.count},
        "calibration": twin_calibration(&out)?,
        "resumed": recovery.as_ref().map(|r| json!({"needs_inspection": r.needs_inspection, "replanned": r.replanned})),
        "seed": seed,
        "wall_s": wall.elapsed().as_secs_f64(),
        "controller_ms_per_hole": overhead_ms,
        "held": held,
    });
    calib::calfile::write_atomic(
        &out.join("report.json"),
        (serde_json::to_string_pretty(&report).unwrap_or_default() + "\n").as_bytes(),
    )?;
    if !pos.is_empty() {
        let pts: Vec<(f64, f64)> = pos
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 + 1.0, *v))
            .collect();
        let limit = [plot::Limit {
            label: "0.25 mm budget",
            value: 0.25,
        }];
        plot::line_chart(
            &out.join("position_error.png"),
            "Hole position error against the twin's truth",
            "hole (drilling order)",
            "error (mm)",
            &[plot::LineSeries {
                label: "position error",
                points: &pts,
            }],
            &limit,
        )
        .map_err(|e| Failure::other(format!("plot: {e}")))?;
    }
    if let Some(h) = &held {
        return Err(Failure::other(format!(
            "{h}; the cell is stopped with all outputs off; resume with `tandem demo --resume {}`",
            out.display()
        )));
    }
    outln!(
        "Tandem demo on the digital twin (seed {seed}), results in {}",
        out.display()
    );
    outln!(
        "  holes: {} total, {} done, {} needing inspection, {} skipped",
        records.len(),
        count(cell::journal::HoleState::Done),
        count(cell::journal::HoleState::NeedsInspection),
        count(cell::journal::HoleState::Skipped)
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
        "  modelled cycle per hole: {:.1} s; master/slave switches: {}",
        mean(&cycle),
        plan.role_switches
    );
    outln!(
        "  robot link response: mean {:.3} ms, p99 {:.3} ms ({} commands)",
        resp.mean,
        resp.p99,
        resp.count
    );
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
        wall.elapsed().as_secs_f64(),
        overhead_ms,
        if speed == "instant" {
            "instant"
        } else {
            "in scaled real time"
        }
    );
    Ok(())
}

fn twin_calibration(out: &Path) -> Result<serde_json::Value, Failure> {
    let cal = calib::calfile::CalibrationFile::read(&out.join("calibration.json"))?;
    Ok(serde_json::to_value(cal.pair).unwrap_or_default())
}
