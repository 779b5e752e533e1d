//! The runner: the program's batches and holes, one function per step
//! around one journaled-step helper, the safe state, and publishing to the
//! operator hub.

use std::time::{Duration, Instant};

use cell::hole::{Hole, Program};
use cell::layout::CellGeometry;
use cell::plan::{Plan, PlanOptions, PlannedHole, backed_off, flange_targets};
use cell::process::{
    Referencing, ReferencingLimits, correct_normal, normal_from_distances, reference, slave_pose,
    surface_point,
};
use cell::tolerances::Tolerances;
use comm::server::{Cell, CellEvent};
use control::{CellState, Checkpoint, HoleStatus, Hub};
use devices::{Backend, Devices, DrillParams, Fastener};
use geom::Vector3;
use geom::frame::Kuka;
use journal::{HoleState, Journal, Measurements, PlannedRow, Step};
use nalgebra::{Isometry3, Translation3, Unit};
use proto::msg::{ArmConfig, Command, MotionType, MoveCommand, Section};
use serde_json::{Value, json};

use crate::world::Score;
use crate::{Pace, RunnerError, World};

/// How often the audit trail is journaled while the cell waits for an operator.
const AUDIT_EVERY: Duration = Duration::from_millis(250);

/// How long robots have to acknowledge a command.
const ACK_TIMEOUT: Duration = Duration::from_secs(5);

/// How long a move may take before the cell gives up on it (s).
const MOVE_TIMEOUT_S: u64 = 600;

/// Bus cycles a device operation may take before it counts as failed.
const DEVICE_CYCLES: u64 = 100_000;

/// The result of one finished hole.
#[derive(Debug, Clone, Copy)]
pub struct HoleResult {
    /// The master's tool against the truth at drilling (twin only).
    pub score: Option<Score>,
    /// Modelled cycle time of the hole (s): its moves and process steps.
    pub modelled_s: f64,
    /// Cycle time from the journal's timestamps of the hole's first and
    /// last step, scaled back by the pace to modelled time (s).
    pub journal_s: Option<f64>,
}

/// What a run of the program ended with.
#[derive(Debug)]
pub struct Outcome {
    /// Finished holes.
    pub results: Vec<HoleResult>,
    /// Per referencing: master, largest rigid residual, RMS after the model,
    /// datum holes left out.
    pub references: Vec<Value>,
    /// Why the run stopped before the end, when it did.
    pub held: Option<String>,
    /// Wall time of the hole loop (s).
    pub loop_s: f64,
    /// Robot link response times (ms), one per acknowledged command.
    pub response_ms: Vec<f64>,
}

/// One robot's part of a move, as commanded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Robot index (0 or 1).
    pub k: usize,
    /// Target flange pose in the world.
    pub flange_in_world: Isometry3<f64>,
    /// Rail position (mm).
    pub e1_mm: f64,
    /// PTP or LIN.
    pub motion: MotionType,
    /// The joints chosen for the target (degrees): the arm configuration.
    pub joints_deg: [f64; 6],
    /// Their KUKA Status and Turn, sent with the move so that the robot
    /// takes exactly this configuration.
    pub config: ArmConfig,
}

/// The master's rail position for the batch of step `i`: the median of the
/// planned positions, so that datum holes and holes are reached from one place.
pub fn batch_rail_position(plan: &Plan, i: usize) -> f64 {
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

/// The journal's planned rows for a plan of `program`: on a resume planning
/// them again is a no-op when the plan is already there.
pub fn planned_rows(plan: &Plan, program: &Program) -> Vec<PlannedRow> {
    plan.steps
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
        .collect()
}

/// Seconds between two of the journal's timestamps.
fn seconds_between(from: &str, to: &str) -> Option<f64> {
    let a = humantime::parse_rfc3339(from).ok()?;
    let b = humantime::parse_rfc3339(to).ok()?;
    Some(b.duration_since(a).ok()?.as_secs_f64())
}

/// The hole cycle on a connected cell.
pub struct Runner<'a, B: Backend, W: World<B>> {
    cell: &'a Cell,
    devices: Devices<B>,
    world: W,
    hub: Hub,
    geometry: CellGeometry,
    tol: Tolerances,
    times: PlanOptions,
    pace: Pace,
    events: tokio::sync::broadcast::Receiver<CellEvent>,
    next_move: u32,
    response_ms: Vec<f64>,
    modelled_s: f64,
    /// The journal step begun and not yet finished: hole and step.
    open: Option<(String, Step)>,
    /// What each robot was last commanded to.
    commanded: [Option<Move>; 2],
}

impl<'a, B: Backend, W: World<B>> Runner<'a, B, W> {
    /// A runner on a connected cell. `geometry` must carry the calibration;
    /// `times` are the modelled process times (the planner's), `pace` how
    /// long the process steps take in wall time.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cell: &'a Cell,
        devices: Devices<B>,
        world: W,
        hub: Hub,
        geometry: CellGeometry,
        tol: Tolerances,
        times: PlanOptions,
        pace: Pace,
    ) -> Self {
        Runner {
            events: cell.events(),
            cell,
            devices,
            world,
            hub,
            geometry,
            tol,
            times,
            pace,
            next_move: 0,
            response_ms: Vec::new(),
            modelled_s: 0.0,
            open: None,
            commanded: [None, None],
        }
    }

    /// A within-limits arm configuration for robot `k` at `flange_in_world`
    /// from `e1`: the one nearest `near` (the planner's, or the last one).
    fn solve(
        &self,
        k: usize,
        flange_in_world: &Isometry3<f64>,
        e1: f64,
        near: Option<&[f64; 6]>,
    ) -> Option<[f64; 6]> {
        let in_base = self.geometry.world_from_base(k, e1).inverse() * flange_in_world;
        let distance = |q: &[f64; 6]| -> f64 {
            near.map_or(0.0, |n| {
                q.iter().zip(n).map(|(a, b)| (a - b) * (a - b)).sum::<f64>()
            })
        };
        self.geometry
            .model
            .inverse(&in_base)
            .into_iter()
            .filter(|s| s.within_limits)
            .map(|s| s.joints_deg)
            .min_by(|a, b| distance(a).total_cmp(&distance(b)))
    }

    /// A move of robot `k` to `flange_in_world` at `e1`, in the arm
    /// configuration nearest `near`.
    fn plan_move(
        &self,
        k: usize,
        flange_in_world: Isometry3<f64>,
        e1_mm: f64,
        motion: MotionType,
        near: Option<&[f64; 6]>,
        what: &str,
    ) -> Result<Move, RunnerError> {
        let near = near.or(self.commanded[k].as_ref().map(|c| &c.joints_deg));
        let joints_deg = self
            .solve(k, &flange_in_world, e1_mm, near)
            .ok_or_else(|| RunnerError::Unreachable {
                robot: k as u8 + 1,
                what: what.to_string(),
                e1_mm,
            })?;
        Ok(Move {
            k,
            flange_in_world,
            e1_mm,
            motion,
            joints_deg,
            config: self.geometry.model.arm_config(&joints_deg),
        })
    }

    /// Begins a journal step, remembers it as the open one and shows it.
    fn begin(
        &mut self,
        journal: &mut Journal,
        id: &str,
        step: Step,
        detail: &Value,
    ) -> Result<(), RunnerError> {
        journal.begin_step(id, step, detail)?;
        self.open = Some((id.to_string(), step));
        self.hub.publish(|s| {
            s.current_hole = Some(id.to_string());
            s.current_step = Some(step.as_str().to_string());
        });
        Ok(())
    }

    /// Finishes the open journal step.
    fn finish(
        &mut self,
        journal: &mut Journal,
        id: &str,
        step: Step,
        m: &Measurements,
    ) -> Result<(), RunnerError> {
        journal.finish_step(id, step, m)?;
        self.open = None;
        Ok(())
    }

    /// The believed tool frame of robot `k` in the world: where it was
    /// commanded, through the nominal model.
    fn tool(&self, k: usize) -> Result<Isometry3<f64>, RunnerError> {
        let c = self.commanded[k]
            .ok_or_else(|| RunnerError::World(format!("robot {} has not been moved yet", k + 1)))?;
        Ok(c.flange_in_world * self.geometry.end_effector.flange_from_tool())
    }

    /// Moves robots together; returns the modelled duration.
    async fn move_robots(&mut self, moves: &[Move]) -> Result<f64, RunnerError> {
        let start = comm::clock::now_us() + 2_000;
        let mut sections = Vec::new();
        let mut ids = Vec::new();
        let mut exact = Vec::new();
        for m in moves {
            let base = self.geometry.world_from_base(m.k, m.e1_mm);
            let k = Kuka::from_isometry(&(base.inverse() * m.flange_in_world));
            self.next_move += 1;
            let id = self.next_move;
            let address = m.k as u16 + 1;
            ids.push((address, id));
            sections.push(Section {
                address,
                command: Command::Move(MoveCommand {
                    move_id: id,
                    target: k,
                    config: Some(m.config),
                    e1_mm: m.e1_mm,
                    motion: m.motion,
                    speed: 1.0,
                    start_at_us: start,
                }),
            });
            // What the robot will reach: the pose as the link carries it.
            exact.push(Move {
                flange_in_world: base * k.to_isometry(),
                ..*m
            });
        }
        self.hub.publish(|s| {
            for m in moves {
                if let Some(r) = s.robots.get_mut(m.k) {
                    r.moving = true;
                }
            }
        });
        let r = self
            .cell
            .broadcast(sections, ACK_TIMEOUT)
            .await
            .map_err(|e| RunnerError::Link(e.to_string()))?;
        if !r.missing.is_empty() {
            return Err(RunnerError::NoAck { missing: r.missing });
        }
        let acks: Vec<(u16, f64)> = r
            .acks
            .iter()
            .map(|(a, d)| (*a, d.as_secs_f64() * 1000.0))
            .collect();
        self.response_ms.extend(acks.iter().map(|(_, ms)| ms));
        let deadline = tokio::time::Instant::now() + Duration::from_secs(MOVE_TIMEOUT_S);
        let mut waiting = ids;
        while !waiting.is_empty() {
            match tokio::time::timeout_at(deadline, self.events.recv()).await {
                Ok(Ok(CellEvent::Done {
                    address, move_id, ..
                })) => waiting.retain(|w| *w != (address, move_id)),
                Ok(Ok(CellEvent::RobotError { address, text, .. })) => {
                    return Err(RunnerError::Robot { address, text });
                }
                Ok(Ok(CellEvent::Lost { address, reason })) => {
                    return Err(RunnerError::RobotLost { address, reason });
                }
                Ok(Ok(_)) | Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
                Ok(Err(tokio::sync::broadcast::error::RecvError::Closed)) => {
                    return Err(RunnerError::Link("the cell server stopped".into()));
                }
                Err(_) => {
                    return Err(RunnerError::MoveTimeout {
                        timeout_s: MOVE_TIMEOUT_S,
                    });
                }
            }
        }
        let mut modelled = 0.0f64;
        for m in &exact {
            modelled = modelled.max(self.world.moved(m, &mut self.devices)?);
            self.commanded[m.k] = Some(*m);
        }
        self.hub.publish(|s| {
            for m in &exact {
                if let Some(r) = s.robots.get_mut(m.k) {
                    r.moving = false;
                    r.e1_mm = m.e1_mm;
                    r.joints_deg = m.joints_deg;
                }
            }
            s.push_responses(acks);
        });
        self.modelled_s += modelled;
        self.world.elapsed(modelled);
        Ok(modelled)
    }

    /// A process step's modelled time: waited out at the pace, counted.
    async fn process_time(&mut self, modelled_s: f64) {
        self.modelled_s += modelled_s;
        self.world.elapsed(modelled_s);
        self.pace.step(modelled_s).await;
    }

    /// Robot `k`'s four laser distances through the bus (mm).
    fn read_lasers(&mut self, k: usize) -> Result<Vec<f64>, RunnerError> {
        let what = || format!("robot {} lasers", k + 1);
        let d = &mut self.devices;
        d.cycle().map_err(RunnerError::device(what()))?;
        let v = d.lasers[k]
            .read(&d.image)
            .map_err(RunnerError::device(what()))?;
        Ok(v.iter().map(|x| f64::from(*x)).collect())
    }

    /// Robot `k`'s line scanner: trigger, wait for the reading, release.
    /// The hole centre in the scanner's image (mm).
    fn read_scanner(&mut self, k: usize, id: &str) -> Result<(f64, f64), RunnerError> {
        let what = format!("datum hole {id}: robot {} line scanner", k + 1);
        let d = &mut self.devices;
        d.scanner[k]
            .trigger(&mut d.image)
            .map_err(RunnerError::device(what.clone()))?;
        d.cycle_until(DEVICE_CYCLES, "line scanner", |d| {
            Ok(d.scanner[k].readout(&d.image)?.is_some())
        })
        .map_err(RunnerError::device(what.clone()))?;
        let c = d.scanner[k]
            .readout(&d.image)
            .map_err(RunnerError::device(what.clone()))?;
        d.scanner[k]
            .release(&mut d.image)
            .map_err(RunnerError::device(what.clone()))?;
        d.cycle().map_err(RunnerError::device(what.clone()))?;
        let c = c.ok_or_else(|| RunnerError::World(format!("{what}: no reading")))?;
        Ok((f64::from(c.x_mm), f64::from(c.y_mm)))
    }

    /// Referencing for master `k` from rail position `batch_e1`: each datum
    /// hole approached at the standoff, the skin's distance from the laser
    /// sensors and the hole's centre from the line scanner; a robust best
    /// fit of the nominal pattern (journaled as a `reference` step on the
    /// batch's first hole). The datum holes are measured in the arm
    /// configuration the batch drills in (`near`, the planner's joints of its
    /// first hole): the robot's error depends on its configuration, and the
    /// referencing takes out only the error of the one it measured in.
    async fn reference(
        &mut self,
        journal: &mut Journal,
        first_hole: &str,
        k: usize,
        program: &Program,
        batch_e1: f64,
        near: &[f64; 6],
    ) -> Result<Referencing, RunnerError> {
        self.begin(
            journal,
            first_hole,
            Step::Reference,
            &json!({"master": k + 1, "e1_mm": batch_e1}),
        )?;
        let standoff = self.geometry.end_effector.approach_standoff_mm;
        let lasers = self.geometry.end_effector.lasers_in_tool;
        let mut nominal = Vec::new();
        let mut measured = Vec::new();
        for h in program.reference_holes() {
            let mut seen_from = h.clone();
            if k == 1 {
                seen_from.position = h.position - h.normal.into_inner() * h.stack_mm;
                seen_from.normal = -h.normal;
                seen_from.side = 2;
            }
            let t = flange_targets(&seen_from, &self.geometry)
                .map_err(|e| RunnerError::World(e.to_string()))?;
            let at = backed_off(&t.master_in_world, standoff);
            // From the batch's rail position when it reaches, so that the
            // rail's own straightness error is the same as at the holes;
            // from the best rail position for the hole when it does not.
            let e1 = if self.solve(k, &at, batch_e1, Some(near)).is_some() {
                batch_e1
            } else {
                let seed = self.commanded[k].map(|c| (c.e1_mm, c.joints_deg));
                self.geometry
                    .model
                    .choose_e1(
                        &(self.geometry.world_from_rail[k].inverse() * at),
                        seed,
                        &kin::rail::E1Options::default(),
                    )
                    .ok_or_else(|| RunnerError::Unreachable {
                        robot: k as u8 + 1,
                        what: format!("datum hole {}", h.id),
                        e1_mm: batch_e1,
                    })?
                    .e1_mm
            };
            let m = self.plan_move(
                k,
                at,
                e1,
                MotionType::Ptp,
                Some(near),
                &format!("datum hole {}", h.id),
            )?;
            self.move_robots(&[m]).await?;
            let believed = self.tool(k)?;
            let d = self.read_lasers(k)?;
            let (x, y) = self.read_scanner(k, &h.id)?;
            let across = self.geometry.end_effector.scanner_point(x, y);
            let plane = surface_point(&lasers, &d, &across)?;
            let on_skin = plane - Vector3::x() * self.sagitta(k, &believed);
            nominal.push((h.id.clone(), t.point_in_world));
            measured.push((h.id.clone(), believed * on_skin));
        }
        let limits = ReferencingLimits {
            rigid_max_mm: self.tol.best_fit_limit_mm,
            after_model_max_mm: self.tol.after_model_limit_mm,
            ..ReferencingLimits::default()
        };
        let r = reference(&nominal, &measured, &limits)?;
        self.finish(
            journal,
            first_hole,
            Step::Reference,
            &Measurements::default(),
        )?;
        Ok(r)
    }

    /// How much further along the tool axis the laser plane lies than the
    /// skin at the axis (mm), on the panel's nominal curvature: the lasers'
    /// feet across the fuselage axis sit on the curve, so a plane through
    /// them misses the skin at the axis by their mean sagitta (about 0.2 mm
    /// for feet 40 mm out on a 2 m radius). Positive on the outer skin
    /// (convex towards robot 1), negative on the inner one (robot 2).
    fn sagitta(&self, k: usize, tool_in_world: &Isometry3<f64>) -> f64 {
        let shape = &self.geometry.panel;
        let axis_world = self.geometry.world_from_panel.rotation * Vector3::y();
        let a = tool_in_world.rotation.inverse() * axis_world;
        let a = Vector3::new(0.0, a.y, a.z);
        let Some(a) = a.try_normalize(1e-9) else {
            return 0.0;
        };
        let lasers = &self.geometry.end_effector.lasers_in_tool;
        let mean_sq = lasers
            .iter()
            .map(|o| {
                let p = Vector3::new(0.0, o.y, o.z);
                (p - a * p.dot(&a)).norm_squared()
            })
            .sum::<f64>()
            / lasers.len() as f64;
        if k == 0 {
            mean_sq / (2.0 * shape.radius_mm)
        } else {
            -mean_sq / (2.0 * (shape.radius_mm - shape.thickness_mm))
        }
    }

    /// Starts an operation on robot `m`'s spindle, cycles the bus until it is
    /// done, reads its final status and drops the command.
    fn spindle_op(
        &mut self,
        m: usize,
        what: &'static str,
        start: impl FnOnce(
            &devices::Spindle,
            &mut devices::ProcessImage,
        ) -> Result<(), devices::DeviceError>,
    ) -> Result<devices::SpindleStatus, RunnerError> {
        let op = || format!("robot {} {what}", m + 1);
        let d = &mut self.devices;
        start(&d.spindle[m], &mut d.image).map_err(RunnerError::device(op()))?;
        d.cycle_until(DEVICE_CYCLES, what, |d| d.spindle[m].is_done(&d.image))
            .map_err(RunnerError::device(op()))?;
        let status = d.spindle[m]
            .status(&d.image)
            .map_err(RunnerError::device(op()))?;
        d.spindle[m]
            .finish(&mut d.image)
            .map_err(RunnerError::device(op()))?;
        d.cycle().map_err(RunnerError::device(op()))?;
        Ok(status)
    }

    /// The master's clamp pose for a hole, corrected by the referencing: the
    /// rigid part moves the panel, the residual model shifts the hole by what
    /// the rigid fit left at the datum holes around it.
    fn corrected_clamp_pose(
        &self,
        hole: &Hole,
        correction: &Referencing,
    ) -> Result<Isometry3<f64>, RunnerError> {
        let nominal_point = self.geometry.world_from_panel * hole.position;
        let shift = correction
            .residual_model
            .map(|r| r.at(&nominal_point))
            .unwrap_or_else(Vector3::zeros);
        let mut g = self.geometry.clone();
        g.world_from_panel = correction.measured_from_nominal * g.world_from_panel;
        let t = flange_targets(hole, &g).map_err(|e| RunnerError::World(e.to_string()))?;
        Ok(Translation3::from(shift) * t.master_in_world)
    }

    /// Approach: the master at the standoff before the hole.
    async fn approach(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        step: &PlannedHole,
        m: usize,
        clamp_pose: &Isometry3<f64>,
        batch_e1: f64,
    ) -> Result<f64, RunnerError> {
        self.begin(
            journal,
            &hole.id,
            Step::Approach,
            &json!({"e1_mm": step.e1_mm}),
        )?;
        let standoff = self.geometry.end_effector.approach_standoff_mm;
        let at = backed_off(clamp_pose, standoff);
        let planned = step.joints_deg[m];
        // The batch's rail position when the hole is in reach from there
        // (as the datum holes were measured), else the planner's.
        let e1m = if self.solve(m, &at, batch_e1, Some(&planned)).is_some() {
            batch_e1
        } else {
            step.e1_mm[m]
        };
        let mv = self.plan_move(
            m,
            at,
            e1m,
            MotionType::Ptp,
            Some(&planned),
            &format!("hole {}", hole.id),
        )?;
        self.move_robots(&[mv]).await?;
        self.finish(journal, &hole.id, Step::Approach, &Measurements::default())?;
        Ok(e1m)
    }

    /// Normal: measure with the lasers at the standoff, turn the tool about
    /// the hole point on the skin, measure again (at most three times).
    /// `None` when the deviation stays above the limit (the hole is skipped).
    async fn normal(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        m: usize,
        e1m: f64,
    ) -> Result<Option<Vector3>, RunnerError> {
        self.begin(journal, &hole.id, Step::Normal, &json!({}))?;
        let ee = self.geometry.end_effector;
        let lasers = ee.lasers_in_tool;
        let pivot = ee.tool_length_mm + ee.approach_standoff_mm;
        let mut deviation = 0.0;
        let mut normal_in_tool = Unit::new_normalize(-Vector3::x());
        for attempt in 0..3 {
            let d = self.read_lasers(m)?;
            let n = normal_from_distances(&lasers, &d)?;
            normal_in_tool = n;
            deviation = n.angle(&Unit::new_normalize(-Vector3::x())).to_degrees();
            if deviation < 0.05 || attempt == 2 {
                break;
            }
            let Move {
                flange_in_world: believed,
                joints_deg: q,
                ..
            } = self.commanded[m]
                .ok_or_else(|| RunnerError::World("the master has not been moved".into()))?;
            let (corrected, _) = correct_normal(&believed, &n, pivot);
            let mv = self.plan_move(
                m,
                corrected,
                e1m,
                MotionType::Lin,
                Some(&q),
                "the corrected normal",
            )?;
            self.move_robots(&[mv]).await?;
        }
        self.process_time(self.times.normal_measure_s).await;
        if deviation > self.tol.normal_limit_deg {
            journal.fail_step(
                &hole.id,
                Step::Normal,
                &format!("normal deviation {deviation:.3} deg"),
            )?;
            self.open = None;
            return Ok(None);
        }
        let normal_world = self.tool(m)?.rotation * normal_in_tool.into_inner();
        self.finish(
            journal,
            &hole.id,
            Step::Normal,
            &Measurements {
                normal: Some([normal_world.x, normal_world.y, normal_world.z]),
                normal_deviation_deg: Some(deviation),
                ..Measurements::default()
            },
        )?;
        Ok(Some(normal_world))
    }

    /// Clamp: the master advances to the skin along its corrected axis; the
    /// slave is placed from the master's corrected clamp pose through the
    /// calibration, approaches at the standoff and advances; both feet clamp
    /// within the force band.
    async fn clamp(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        step: &PlannedHole,
        m: usize,
        e1m: f64,
    ) -> Result<(), RunnerError> {
        let s = 1 - m;
        let force = self.tol.clamp_force_n;
        let (lo, hi) = self.tol.clamp_band_n;
        self.begin(journal, &hole.id, Step::Clamp, &json!({"force_n": force}))?;
        let ee = self.geometry.end_effector;
        let Move {
            flange_in_world: approach,
            joints_deg: q,
            ..
        } = self.commanded[m]
            .ok_or_else(|| RunnerError::World("the master has not been moved".into()))?;
        let contact = backed_off(&approach, -ee.approach_standoff_mm);
        let mv = self.plan_move(
            m,
            contact,
            e1m,
            MotionType::Lin,
            Some(&q),
            &format!("hole {} at the skin", hole.id),
        )?;
        self.move_robots(&[mv]).await?;

        let master_in_base = self.geometry.world_from_base(m, e1m).inverse() * contact;
        let e1s = step.e1_mm[s];
        let slave_from_master = self.geometry.base_from_base(s, e1s, m, e1m)?;
        let slave_in_base = slave_pose(
            &master_in_base,
            &slave_from_master,
            ee.tool_length_mm,
            hole.stack_mm,
        );
        let slave_contact = self.geometry.world_from_base(s, e1s) * slave_in_base;
        let planned = step.joints_deg[s];
        let slave_at = backed_off(&slave_contact, ee.approach_standoff_mm);
        let what = format!("the far side of hole {}", hole.id);
        let mv = self.plan_move(s, slave_at, e1s, MotionType::Ptp, Some(&planned), &what)?;
        self.move_robots(&[mv]).await?;
        let mv = self.plan_move(
            s,
            slave_contact,
            e1s,
            MotionType::Lin,
            Some(&mv.joints_deg),
            &what,
        )?;
        self.move_robots(&[mv]).await?;

        let d = &mut self.devices;
        for k in 0..2 {
            d.foot[k]
                .clamp(&mut d.image, force as f32)
                .map_err(RunnerError::device("clamp"))?;
        }
        d.cycle_until(1000, "clamp", |d| {
            Ok(d.foot[0].clamped_within(&d.image, lo as f32, hi as f32)?
                && d.foot[1].clamped_within(&d.image, lo as f32, hi as f32)?)
        })
        .map_err(RunnerError::device("clamp"))?;
        let forces: Vec<f64> = (0..2)
            .map(|k| {
                d.foot[k]
                    .status(&d.image)
                    .map(|s| f64::from(s.force_n))
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let stack = d.foot[m].stack_mm(&d.image).ok().flatten().map(f64::from);
        self.process_time(self.times.clamp_unclamp_s / 2.0).await;
        let (e_r1, e_r2) = if m == 0 { (e1m, e1s) } else { (e1s, e1m) };
        self.finish(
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
    }

    /// Drill (the irreversible step) and countersink.
    async fn drill(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        m: usize,
    ) -> Result<(), RunnerError> {
        self.begin(
            journal,
            &hole.id,
            Step::Drill,
            &json!({"diameter_mm": hole.diameter_mm}),
        )?;
        let params = DrillParams {
            diameter_mm: hole.diameter_mm as f32,
            depth_mm: hole.stack_mm as f32 + 1.0,
            feed_mm_min: 200.0,
        };
        let drilled = self.spindle_op(m, "drill", |s, img| s.start_drill(img, params))?;
        let corrected = self.tool(m)?.translation.vector;
        self.process_time(self.times.drill_countersink_s * 2.0 / 3.0)
            .await;
        self.finish(
            journal,
            &hole.id,
            Step::Drill,
            &Measurements {
                drill_depth_mm: Some(f64::from(drilled.depth_mm)),
                corrected: Some([corrected.x, corrected.y, corrected.z]),
                ..Measurements::default()
            },
        )?;
        self.begin(
            journal,
            &hole.id,
            Step::Countersink,
            &json!({"depth_mm": 0.8}),
        )?;
        let sunk = self.spindle_op(m, "countersink", |s, img| s.start_countersink(img, 0.8))?;
        self.process_time(self.times.drill_countersink_s / 3.0)
            .await;
        self.finish(
            journal,
            &hole.id,
            Step::Countersink,
            &Measurements {
                countersink_depth_mm: Some(f64::from(sunk.csk_mm)),
                ..Measurements::default()
            },
        )
    }

    /// Fastener feed and insertion.
    async fn insert(&mut self, journal: &mut Journal, hole: &Hole) -> Result<(), RunnerError> {
        self.begin(
            journal,
            &hole.id,
            Step::Insert,
            &json!({"fastener": hole.fastener}),
        )?;
        let d = &mut self.devices;
        d.feeder
            .request(
                &mut d.image,
                Fastener {
                    type_code: 1,
                    length_mm: 9.5,
                },
            )
            .map_err(RunnerError::device("fastener feed"))?;
        d.cycle_until(DEVICE_CYCLES, "fastener", |d| d.feeder.is_fed(&d.image))
            .map_err(RunnerError::device("fastener feed"))?;
        d.feeder
            .finish(&mut d.image)
            .map_err(RunnerError::device("fastener feed"))?;
        self.process_time(self.times.insert_s).await;
        self.finish(
            journal,
            &hole.id,
            Step::Insert,
            &Measurements {
                fastener: Some(hole.fastener.clone()),
                ..Measurements::default()
            },
        )
    }

    /// Both EMR guns fired in one bus cycle.
    async fn rivet(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        m: usize,
    ) -> Result<(), RunnerError> {
        self.begin(journal, &hole.id, Step::Rivet, &json!({"energy_j": 2000.0}))?;
        let d = &mut self.devices;
        let op = RunnerError::device;
        d.cycle_until(DEVICE_CYCLES, "EMR ready", |d| {
            Ok(d.emr[0].status(&d.image)?.ready && d.emr[1].status(&d.image)?.ready)
        })
        .map_err(op("EMR guns ready"))?;
        d.fire_both([2000.0, 2000.0]).map_err(op("EMR fire"))?;
        d.cycle_until(DEVICE_CYCLES, "EMR fired", |d| {
            Ok(d.emr[0].delivered_j(&d.image)?.is_some()
                && d.emr[1].delivered_j(&d.image)?.is_some())
        })
        .map_err(op("EMR fire"))?;
        let energy = d.emr[m].delivered_j(&d.image).ok().flatten().map(f64::from);
        for k in 0..2 {
            d.emr[k].finish(&mut d.image).map_err(op("EMR fire"))?;
        }
        self.process_time(self.times.rivet_s).await;
        self.finish(
            journal,
            &hole.id,
            Step::Rivet,
            &Measurements {
                rivet_energy_j: energy,
                ..Measurements::default()
            },
        )
    }

    /// Both feet released, both tools retracted to the standoff along their
    /// axes.
    async fn unclamp(&mut self, journal: &mut Journal, hole: &Hole) -> Result<(), RunnerError> {
        self.begin(journal, &hole.id, Step::Unclamp, &json!({}))?;
        let d = &mut self.devices;
        for k in 0..2 {
            d.foot[k]
                .release(&mut d.image)
                .map_err(RunnerError::device("unclamp"))?;
        }
        d.cycle().map_err(RunnerError::device("unclamp"))?;
        let standoff = self.geometry.end_effector.approach_standoff_mm;
        let mut retract = Vec::new();
        for k in 0..2 {
            if let Some(c) = self.commanded[k] {
                let back = backed_off(&c.flange_in_world, standoff);
                retract.push(self.plan_move(
                    k,
                    back,
                    c.e1_mm,
                    MotionType::Lin,
                    Some(&c.joints_deg),
                    "the retract",
                )?);
            }
        }
        self.move_robots(&retract).await?;
        self.process_time(self.times.clamp_unclamp_s / 2.0).await;
        self.finish(journal, &hole.id, Step::Unclamp, &Measurements::default())
    }

    /// One hole, every step journaled before it is commanded. `None` when the
    /// hole was skipped (normal out of tolerance).
    async fn run_hole(
        &mut self,
        journal: &mut Journal,
        plan: &Plan,
        index: usize,
        program: &Program,
        correction: &Referencing,
        batch_e1: f64,
    ) -> Result<Option<HoleResult>, RunnerError> {
        let step = &plan.steps[index];
        let hole = program
            .holes
            .iter()
            .find(|h| h.id == step.id)
            .ok_or_else(|| RunnerError::NotInProgram {
                id: step.id.clone(),
            })?;
        let m = usize::from(step.master) - 1;
        let modelled_before = self.modelled_s;
        self.hub
            .publish(|snap| snap.set_hole(&hole.id, HoleStatus::Active));
        let clamp_pose = self.corrected_clamp_pose(hole, correction)?;
        let e1m = self
            .approach(journal, hole, step, m, &clamp_pose, batch_e1)
            .await?;
        if self.normal(journal, hole, m, e1m).await?.is_none() {
            return Ok(None);
        }
        self.clamp(journal, hole, step, m, e1m).await?;
        self.drill(journal, hole, m).await?;
        let score = self.world.score(m, hole, &mut self.devices)?;
        self.insert(journal, hole).await?;
        self.rivet(journal, hole, m).await?;
        self.unclamp(journal, hole).await?;
        journal.complete_hole(&hole.id, "ok")?;
        let steps = journal.steps(&hole.id)?;
        // From the approach: a batch's referencing is journaled on its first hole.
        let first = steps.iter().find(|r| r.step == Step::Approach);
        let journal_s = match (first, steps.last()) {
            (Some(a), Some(b)) => seconds_between(&a.at, &b.at).map(|s| s * self.pace.factor()),
            _ => None,
        };
        Ok(Some(HoleResult {
            score,
            modelled_s: self.modelled_s - modelled_before,
            journal_s,
        }))
    }

    /// The defined safe state: robots stopped, every device output off, the
    /// step that was running marked failed in the journal (a hole whose
    /// drilling had begun becomes needs_inspection). Returns the step, and
    /// what could not be done on the way (reported, never discarded).
    async fn safe_state(
        &mut self,
        journal: &mut Journal,
        why: &str,
    ) -> (Option<Step>, Vec<String>) {
        let mut trouble = Vec::new();
        let stop: Vec<Section> = self
            .cell
            .robots()
            .into_iter()
            .map(|a| Section {
                address: a,
                command: Command::Stop,
            })
            .collect();
        if !stop.is_empty() {
            match self.cell.broadcast(stop, Duration::from_secs(1)).await {
                Ok(r) if !r.missing.is_empty() => {
                    trouble.push(format!("robots {:?} did not acknowledge Stop", r.missing));
                }
                Ok(_) => {}
                Err(e) => trouble.push(format!("Stop not sent: {e}")),
            }
        }
        self.devices.stop_all();
        if let Err(e) = self.devices.cycle() {
            trouble.push(format!("outputs off not confirmed by the bus: {e}"));
        }
        let open = self.open.take();
        if let Some((id, step)) = &open
            && let Err(e) = journal.fail_step(id, *step, why)
        {
            trouble.push(format!(
                "journal: step {} of hole {id} not marked failed: {e}",
                step.as_str()
            ));
        }
        (open.map(|(_, s)| s), trouble)
    }

    /// Writes the operator commands of the audit trail to the journal.
    fn journal_audit(&self, journal: &mut Journal) -> Result<(), RunnerError> {
        for e in self.hub.take_unjournaled() {
            let detail = serde_json::to_string(&e).unwrap_or_else(|_| "{}".into());
            journal.log_event("command", &detail)?;
        }
        Ok(())
    }

    /// Publishes the counters and hole states from the journal.
    fn publish_journal(&self, journal: &Journal) -> Result<(), RunnerError> {
        let records = journal.holes()?;
        self.hub.publish(|s| {
            let mut counts = control::Counts::default();
            for r in &records {
                let status = match r.state {
                    HoleState::Done => HoleStatus::Done,
                    HoleState::NeedsInspection => HoleStatus::NeedsInspection,
                    HoleState::Skipped => HoleStatus::Skipped,
                    _ => HoleStatus::Planned,
                };
                counts.total += 1;
                match status {
                    HoleStatus::Done => counts.done += 1,
                    HoleStatus::NeedsInspection => counts.needs_inspection += 1,
                    HoleStatus::Skipped => counts.skipped += 1,
                    _ => {}
                }
                s.set_hole(&r.id, status);
            }
            s.counts = counts;
        });
        Ok(())
    }

    /// Waits at a checkpoint, journaling the audit trail as it grows.
    async fn wait(
        &mut self,
        journal: &mut Journal,
        start: bool,
    ) -> Result<Checkpoint, RunnerError> {
        loop {
            let c = if start {
                tokio::select! {
                    c = self.hub.wait_for_start() => Some(c),
                    _ = tokio::time::sleep(AUDIT_EVERY) => None,
                }
            } else {
                tokio::select! {
                    c = self.hub.checkpoint() => Some(c),
                    _ = tokio::time::sleep(AUDIT_EVERY) => None,
                }
            };
            self.journal_audit(journal)?;
            if let Some(c) = c {
                return Ok(c);
            }
        }
    }

    /// Stops in the safe state after `error`: the message for the operator.
    async fn hold(&mut self, journal: &mut Journal, context: &str, error: &RunnerError) -> String {
        let (step, trouble) = self.safe_state(journal, &error.to_string()).await;
        let mut msg = match step {
            Some(s) => format!("{context} during {}: {error}", s.as_str()),
            None => format!("{context}: {error}"),
        };
        if !trouble.is_empty() {
            msg.push_str(&format!(" (and in the safe state: {})", trouble.join("; ")));
        }
        msg
    }

    /// Runs the planned, not yet worked holes of the program. Waits for Start
    /// when the hub is Idle; stops at an Abort or a fault in the safe state.
    ///
    /// # Errors
    /// [`RunnerError::Journal`] when the journal cannot be read or written
    /// between holes (the cell is then in its safe state too).
    pub async fn run_program(
        mut self,
        journal: &mut Journal,
        plan: &Plan,
        program: &Program,
        mut progress: impl FnMut(&str, Option<&HoleResult>),
    ) -> Result<Outcome, RunnerError> {
        let mut results = Vec::new();
        let mut references = Vec::new();
        let mut current_master = None;
        let mut correction: Option<Referencing> = None;
        let mut run_index = 0usize;
        let mut held: Option<String> = None;
        self.publish_journal(journal)?;
        self.devices
            .cycle()
            .map_err(RunnerError::device("the first bus cycle"))?;
        let loop_started = Instant::now();
        if self.wait(journal, true).await? == Checkpoint::Abort {
            held = Some(format!(
                "held by the operator: {}",
                self.hub.snapshot().message
            ));
        }
        for (i, st) in plan.steps.iter().enumerate() {
            if held.is_some() {
                break;
            }
            if journal.hole(&st.id)?.state != HoleState::Planned {
                continue;
            }
            if self.wait(journal, false).await? == Checkpoint::Abort {
                held = Some(format!(
                    "held by the operator: {}",
                    self.hub.snapshot().message
                ));
                break;
            }
            let batch_e1 = batch_rail_position(plan, i);
            if current_master != Some(st.master) {
                let master = st.master;
                self.hub.publish(|s| {
                    for r in s.robots.iter_mut() {
                        r.role = Some(if r.address == u16::from(master) {
                            control::RobotRole::Master
                        } else {
                            control::RobotRole::Slave
                        });
                    }
                });
                if current_master.is_some()
                    && let Err(e) = self.change_feet(journal, st.master).await
                {
                    held = Some(
                        self.hold(journal, &format!("held before hole {}", st.id), &e)
                            .await,
                    );
                    break;
                }
                let k = usize::from(st.master) - 1;
                let near = st.joints_deg[k];
                match self
                    .reference(journal, &st.id, k, program, batch_e1, &near)
                    .await
                {
                    Ok(r) => {
                        references.push(json!({
                            "master": st.master,
                            "rigid_max_mm": r.max_mm,
                            "rms_after_model_mm": r.rms_after_model_mm,
                            "max_after_model_mm": r.max_after_model_mm,
                            "excluded": r.excluded,
                        }));
                        correction = Some(r);
                        current_master = Some(st.master);
                    }
                    Err(e) => {
                        let context = format!("held before hole {}", st.id);
                        held = Some(self.hold(journal, &context, &e).await);
                        break;
                    }
                }
            }
            let Some(c) = correction.clone() else {
                break;
            };
            self.world.before_hole(run_index, &mut self.devices);
            run_index += 1;
            match self.run_hole(journal, plan, i, program, &c, batch_e1).await {
                Ok(Some(r)) => {
                    progress(&st.id, Some(&r));
                    results.push(r);
                }
                Ok(None) => {
                    journal.skip_hole(&st.id, "normal out of tolerance")?;
                    progress(&st.id, None);
                }
                Err(e) => {
                    held = Some(
                        self.hold(journal, &format!("held at hole {}", st.id), &e)
                            .await,
                    );
                }
            }
            self.publish_journal(journal)?;
        }
        self.journal_audit(journal)?;
        self.publish_journal(journal)?;
        let final_state = match &held {
            None => CellState::Finished,
            Some(_) if self.hub.snapshot().state == CellState::Aborting => CellState::Aborted,
            Some(_) => CellState::Faulted,
        };
        self.hub.finish(final_state, held.as_deref().unwrap_or(""));
        self.hub.publish(|s| {
            s.current_hole = None;
            s.current_step = None;
            for r in s.robots.iter_mut() {
                r.moving = false;
            }
        });
        Ok(Outcome {
            results,
            references,
            held,
            loop_s: loop_started.elapsed().as_secs_f64(),
            response_ms: std::mem::take(&mut self.response_ms),
        })
    }

    /// A master/slave switch changes the pressure feet at the tool magazine:
    /// tool 1 is the drilling foot, tool 2 the clamping one. Journaled as an
    /// event (the change belongs to no hole).
    async fn change_feet(&mut self, journal: &mut Journal, master: u8) -> Result<(), RunnerError> {
        let tool = if master == 1 { 1 } else { 2 };
        journal.log_event(
            "foot_change",
            &json!({"phase": "begun", "master": master, "tool": tool}).to_string(),
        )?;
        self.hub.publish(|s| {
            s.current_step = Some("pressure-foot change".into());
        });
        let op = || RunnerError::device("pressure-foot change");
        let d = &mut self.devices;
        let done = (|| {
            d.magazine.request(&mut d.image, tool)?;
            d.cycle_until(DEVICE_CYCLES, "pressure-foot change", |d| {
                d.magazine.is_done(&d.image)
            })?;
            d.magazine.finish(&mut d.image)?;
            d.cycle()
        })();
        match done {
            Ok(()) => {
                self.process_time(self.times.role_switch_s).await;
                journal.log_event(
                    "foot_change",
                    &json!({"phase": "done", "master": master, "tool": tool}).to_string(),
                )?;
                Ok(())
            }
            Err(e) => {
                journal.log_event(
                    "foot_change",
                    &json!({"phase": "failed", "master": master, "reason": e.to_string()})
                        .to_string(),
                )?;
                Err(op()(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Point3;

    #[test]
    fn journal_timestamps_give_seconds() {
        let s = seconds_between("2026-12-17T10:00:00.250Z", "2026-12-17T10:00:02.000Z");
        assert_eq!(s, Some(1.75));
        assert_eq!(
            seconds_between("yesterday", "2026-12-17T10:00:02.000Z"),
            None
        );
    }

    #[test]
    fn a_point_measured_on_the_skin_is_where_the_scanner_says() {
        // The scanner's in-plane reading lands on the laser plane.
        let lasers = [
            Point3::new(-30.0, 40.0, 0.0),
            Point3::new(-30.0, 0.0, 40.0),
            Point3::new(-30.0, -40.0, 0.0),
            Point3::new(-30.0, 0.0, -40.0),
        ];
        let p = surface_point(&lasers, &[40.0; 4], &Point3::new(0.0, 1.5, -0.5))
            .unwrap_or(Point3::origin());
        assert!((p - Point3::new(10.0, 1.5, -0.5)).norm() < 1e-9);
    }
}
