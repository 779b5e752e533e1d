//! The runner: the program's batches and holes, one function per step
//! around one journaled-step helper, the safe state, and publishing to the
//! operator hub.

use std::time::{Duration, Instant};

use cell::hole::{Hole, Program, RobotId};
use cell::layout::CellGeometry;
use cell::plan::{Plan, PlanOptions, PlannedHole, backed_off, flange_targets};
use cell::process::{
    Referencing, ReferencingLimits, SlavePlacement, correct_normal, normal_from_distances,
    reference, slave_pose, surface_point,
};
use cell::tolerances::Tolerances;
use comm::server::{Cell, CellEvent};
use control::{CellState, Checkpoint, HoleStatus, Hub};
use devices::{Backend, Devices, DrillParams, Fastener, SafetyStatus};
use geom::Vector3;
use geom::frame::Kuka;
use journal::{HoleState, Journal, Measurements, PlannedRow, Step};
use nalgebra::{Isometry3, Translation3, Unit};
use proto::msg::{ArmConfig, Command, MotionType, MoveCommand, Section};
use serde_json::{Value, json};

use crate::tracker::Tracker;
use crate::world::Score;
use crate::{Pace, RunnerError, World};

mod fine;

pub use fine::{FineCounts, FineReport, GIVE_UP_AFTER};

/// How often the audit trail is journaled while the cell waits for an operator.
const AUDIT_EVERY: Duration = Duration::from_millis(250);

/// How long robots have to acknowledge a command.
const ACK_TIMEOUT: Duration = Duration::from_secs(5);

/// How long a move may take before the cell gives up on it (s).
const MOVE_TIMEOUT_S: u64 = 600;

/// How often the safety inputs are read while robots move.
const SAFETY_POLL: Duration = Duration::from_millis(100);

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
    /// Each operator Hold the run was resumed from: the hole it held before
    /// and the hold's message.
    pub holds: Vec<Value>,
    /// Wall time of the hole loop (s).
    pub loop_s: f64,
    /// Robot link response times (ms), one per acknowledged command.
    pub response_ms: Vec<f64>,
    /// How the fine corrections were made (over RSI or as EKI moves).
    pub fine: FineReport,
}

/// One robot's part of a move, as commanded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// The robot.
    pub robot: RobotId,
    /// The flange pose commanded, in the world: pre-compensated for the
    /// nominal model when the robot has an identified model
    /// (`CellGeometry::command_in_base`).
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

/// Robot `k`'s rail position for the batch of step `i`: the median
/// of its planned positions, so that datum holes and holes are reached from
/// one place.
pub fn batch_rail_position(plan: &Plan, i: usize, k: RobotId) -> f64 {
    let batch = plan.batches.iter().find(|b| b.holes.contains(&i));
    let mut e: Vec<f64> = match batch {
        Some(b) => b
            .holes
            .iter()
            .map(|&j| plan.steps[j].e1_mm[k.index()])
            .collect(),
        None => vec![plan.steps[i].e1_mm[k.index()]],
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

/// Rail travel shorter than this is not shown as a phase (mm).
const RAIL_TRAVEL_SHOWN_MM: f64 = 1.0;

/// The phase text of `moves` when they take a robot along its rail from
/// where it was last `commanded` (or from an unknown position): "rail
/// travel: robot 1 to E1 = 1234 mm", each robot that travels named; `None`
/// when none does.
fn rail_travel(moves: &[Move], commanded: &[Option<Move>; 2]) -> Option<String> {
    let travels: Vec<String> = moves
        .iter()
        .filter(|m| {
            commanded[m.robot.index()]
                .is_none_or(|c| (c.e1_mm - m.e1_mm).abs() >= RAIL_TRAVEL_SHOWN_MM)
        })
        .map(|m| format!("robot {} to E1 = {:.0} mm", m.robot.number(), m.e1_mm))
        .collect();
    (!travels.is_empty()).then(|| format!("rail travel: {}", travels.join(", ")))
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
    /// How the slave is placed at a hole.
    slave_placement: SlavePlacement,
    /// Whether both tools are brought onto the hole by the trackers before
    /// clamping ([`crate::tracker`]).
    tracker_guided: bool,
    /// Each tracker's registration of the panel (robot 1's side first), once
    /// per run, when tracker-guided.
    registered: Option<[Referencing; 2]>,
    /// Each robot's RSI port for fine corrections, when it has one.
    rsi: [Option<coord::RsiPort>; 2],
    /// How this run's fine corrections were made.
    fine: FineReport,
}

/// The referencing of a batch: the master's, and the slave's when it
/// references itself ([`SlavePlacement::Referenced`]).
#[derive(Debug, Clone)]
struct Batch {
    master: Referencing,
    slave: Option<Referencing>,
    /// The slave's rail position for the batch.
    slave_e1_mm: f64,
    /// The arm configuration each robot (by index) measured its datum holes
    /// in; `None` for a slave that did not reference itself.
    configs: [Option<ArmConfig>; 2],
}

/// A referencing's summary for the report: the robot, its role, the hole it
/// was journaled on, and the fit's residuals.
fn summary(r: &Referencing, k: RobotId, role: &str, hole: &str) -> Value {
    json!({
        "robot": k,
        "role": role,
        "before_hole": hole,
        "rigid_max_mm": r.max_mm,
        "rms_after_model_mm": r.rms_after_model_mm,
        "max_after_model_mm": r.max_after_model_mm,
        "excluded": r.excluded,
    })
}

/// `hole` as robot `k` sees it: on its side of the skin, its normal
/// pointing at that robot.
fn seen_from(hole: &Hole, k: RobotId) -> Hole {
    let side = k;
    if hole.side == side {
        return hole.clone();
    }
    Hole {
        position: hole.position - hole.normal.into_inner() * hole.stack_mm,
        normal: -hole.normal,
        side,
        ..hole.clone()
    }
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
            slave_placement: SlavePlacement::default(),
            tracker_guided: false,
            registered: None,
            rsi: [None, None],
            fine: FineReport::default(),
        }
    }

    /// The runner placing the slave by `placement` (default
    /// [`SlavePlacement::Referenced`]).
    pub fn with_slave_placement(mut self, placement: SlavePlacement) -> Self {
        self.slave_placement = placement;
        self
    }

    /// The runner bringing both tools onto each hole with the world's
    /// trackers before clamping ([`crate::tracker`]); the run refuses to
    /// start when the world has none.
    pub fn with_tracker_guidance(mut self, guided: bool) -> Self {
        self.tracker_guided = guided;
        self
    }

    /// The referencing fit's limits, from the cell's tolerances (the
    /// scanner's referencing and the trackers' registration alike).
    fn referencing_limits(&self) -> ReferencingLimits {
        ReferencingLimits {
            rigid_max_mm: self.tol.best_fit_limit_mm,
            after_model_max_mm: self.tol.after_model_limit_mm,
            ..ReferencingLimits::default()
        }
    }

    /// The world's trackers, or an error saying that tracker guidance needs
    /// them.
    fn trackers(&mut self) -> Result<&mut dyn Tracker, RunnerError> {
        self.world.tracker().ok_or_else(|| {
            RunnerError::World(
                "tracker guidance is configured ([process] tracker_guided) but this cell has \
                 no tracker interface"
                    .into(),
            )
        })
    }

    /// Each tracker registers the panel from its robot's side: the datum
    /// holes measured with a target in a hole adapter, fitted to their
    /// nominal positions as the scanner's referencing is (the fit maps the
    /// world's nominal points into the tracker's frame). Once per run;
    /// returns each fit's summary.
    async fn register_panel(&mut self, program: &Program) -> Result<Vec<Value>, RunnerError> {
        if !self.tracker_guided || self.registered.is_some() {
            return Ok(Vec::new());
        }
        self.set_phase("registering the panel with the trackers");
        let holes: Vec<Hole> = program.reference_holes().cloned().collect();
        let ids: Vec<String> = holes.iter().map(|h| h.id.clone()).collect();
        let limits = self.referencing_limits();
        let mut fits = Vec::new();
        let mut found = Vec::new();
        for k in RobotId::ALL {
            let nominal: Vec<(String, geom::Point3)> = holes
                .iter()
                .map(|h| {
                    (
                        h.id.clone(),
                        self.geometry.world_from_panel * seen_from(h, k).position,
                    )
                })
                .collect();
            let measured = self.trackers()?.datum_holes(k, &ids)?;
            let r = reference(&nominal, &measured, &limits).map_err(|e| {
                RunnerError::World(format!("tracker {} registering the panel: {e}", k.number()))
            })?;
            found.push(summary(&r, k, "tracker", "-"));
            fits.push(r);
        }
        self.process_time(crate::tracker::DATUM_READING_S * ids.len() as f64)
            .await;
        let [a, b]: [Referencing; 2] = fits
            .try_into()
            .map_err(|_| RunnerError::World("two tracker registrations".into()))?;
        self.registered = Some([a, b]);
        self.set_phase("");
        Ok(found)
    }

    /// Robot `k`, at the skin with its foot clear, is brought onto `hole`
    /// by its tracker: moved across its tool axis by what its tracker sees
    /// between the tool point and the hole (as it registered the panel)
    /// until within [`crate::tracker::LATERAL_TOLERANCE_MM`], at most
    /// [`crate::tracker::MAX_CORRECTIONS`] times. Returns the moves made.
    async fn track_onto(&mut self, hole: &Hole, k: RobotId) -> Result<usize, RunnerError> {
        use crate::tracker::{
            LATERAL_TOLERANCE_MM, MAX_CORRECTIONS, TOOL_READING_S, lateral_error,
        };
        let registered = self.registered.as_ref().ok_or_else(|| {
            RunnerError::World("the trackers have not registered the panel".into())
        })?;
        let r = &registered[k.index()];
        let target = r.correct(&(self.geometry.world_from_panel * seen_from(hole, k).position));
        let flange_from_tool = self.geometry.end_effector.flange_from_tool();
        let what = format!("hole {}, tracker-corrected", hole.id);
        let mut moves = 0;
        loop {
            let seen = self.trackers()?.tool(k)?;
            self.process_time(TOOL_READING_S).await;
            let e = lateral_error(&seen, &target);
            if e.norm() <= LATERAL_TOLERANCE_MM || moves == MAX_CORRECTIONS {
                return Ok(moves);
            }
            let c = self.commanded[k.index()]
                .ok_or_else(|| RunnerError::World(format!("{k} has not been moved")))?;
            let tool = self.believed(&c) * flange_from_tool;
            let flange = tool * Translation3::from(e) * flange_from_tool.inverse();
            // Back to the standoff, moved across, and the advance again: the
            // last motion is the advance along the tool axis the tool was
            // measured after, so each joint's gearbox lost motion stays on the
            // flank it was on (a direct sideways move of a tenth of a
            // millimetre would turn some joints back through theirs).
            let standoff = self.geometry.end_effector.approach_standoff_mm;
            let back = backed_off(&flange, standoff);
            let mv = self.plan_move(
                k,
                back,
                c.e1_mm,
                MotionType::Lin,
                Some(&c.joints_deg),
                &what,
            )?;
            self.move_robots(&[mv]).await?;
            let mv = self.plan_move(
                k,
                flange,
                c.e1_mm,
                MotionType::Lin,
                Some(&mv.joints_deg),
                &what,
            )?;
            self.move_robots(&[mv]).await?;
            moves += 1;
        }
    }

    /// A within-limits arm configuration for robot `k` at `flange_in_world`
    /// from `e1`: the one nearest `near` (the planner's, or the last one),
    /// in `near`'s own arm configuration (KUKA Status and Turn) when the
    /// pose can be reached in it (a robot's absolute error differs from one
    /// configuration to another, and the referencing corrects only the one
    /// it measured in); solved with the robot's identified model when it has
    /// one, with the flange pose to command for it
    /// (`CellGeometry::command_in_base`).
    fn solve(
        &self,
        k: RobotId,
        flange_in_world: &Isometry3<f64>,
        e1: f64,
        near: Option<&[f64; 6]>,
    ) -> Option<([f64; 6], Isometry3<f64>)> {
        let base = self.geometry.world_from_base(k.index(), e1);
        let c =
            self.geometry
                .command_in_base(k.index(), &(base.inverse() * flange_in_world), near)?;
        // Pre-compensated for the nominal model when the robot has an
        // identified one; the pose itself otherwise.
        let commanded = if self.geometry.identified_models[k.index()].is_some() {
            base * c.flange_in_base
        } else {
            *flange_in_world
        };
        Some((c.joints_deg, commanded))
    }

    /// Where the cell believes robot `m.robot`'s flange is after move `m`: the
    /// commanded pose, or, with an identified model, that model at the
    /// move's joints (the commanded pose is then pre-compensated).
    fn believed(&self, m: &Move) -> Isometry3<f64> {
        if self.geometry.identified_models[m.robot.index()].is_some() {
            self.geometry
                .believed_flange_in_world(m.robot.index(), &m.joints_deg, m.e1_mm)
        } else {
            m.flange_in_world
        }
    }

    /// Every within-limits joint solution of robot `k` at `flange_in_world`
    /// from `e1` (through its identified model when it has one).
    fn solutions(&self, k: RobotId, flange_in_world: &Isometry3<f64>, e1: f64) -> Vec<[f64; 6]> {
        let in_base = self.geometry.world_from_base(k.index(), e1).inverse() * flange_in_world;
        self.geometry.joint_solutions(k.index(), &in_base)
    }

    /// The rail position nearest the batch's `batch_e1` (itself, or up to
    /// 2 m from it in 100 mm steps, within the travel) from which robot `k`
    /// reaches `flange_in_world` in the arm configuration of `near`: datum
    /// holes and holes are then reached from (nearly) one place in one
    /// configuration, so that the rail's straightness and the arm's error
    /// are the same at both. `None` when there is none.
    fn rail_position_near(
        &self,
        k: RobotId,
        flange_in_world: &Isometry3<f64>,
        batch_e1: f64,
        near: &[f64; 6],
    ) -> Option<f64> {
        std::iter::once(0.0)
            .chain((1..=20).flat_map(|i| [f64::from(i) * 100.0, -f64::from(i) * 100.0]))
            .map(|d| batch_e1 + d)
            .filter(|e| {
                self.geometry
                    .model
                    .rail
                    .is_none_or(|r| (r.min_mm..=r.max_mm).contains(e))
            })
            .find(|e| self.reaches_in_config(k, flange_in_world, *e, near))
    }

    /// Whether robot `k` reaches `flange_in_world` from `e1` in the arm
    /// configuration of `near`.
    fn reaches_in_config(
        &self,
        k: RobotId,
        flange_in_world: &Isometry3<f64>,
        e1: f64,
        near: &[f64; 6],
    ) -> bool {
        let want = self.geometry.model.arm_config(near);
        self.solutions(k, flange_in_world, e1)
            .iter()
            .any(|q| self.geometry.model.arm_config(q) == want)
    }

    /// A move of robot `k` to `flange_in_world` at `e1`, in the arm
    /// configuration nearest `near`. Its `flange_in_world` is what is
    /// commanded (see [`Runner::solve`]).
    fn plan_move(
        &self,
        k: RobotId,
        flange_in_world: Isometry3<f64>,
        e1_mm: f64,
        motion: MotionType,
        near: Option<&[f64; 6]>,
        what: &str,
    ) -> Result<Move, RunnerError> {
        let near = near.or(self.commanded[k.index()].as_ref().map(|c| &c.joints_deg));
        let (joints_deg, commanded) =
            self.solve(k, &flange_in_world, e1_mm, near)
                .ok_or_else(|| RunnerError::Unreachable {
                    robot: k,
                    what: what.to_string(),
                    e1_mm,
                })?;
        Ok(Move {
            robot: k,
            flange_in_world: commanded,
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
            s.current_step = Some(step);
            s.phase.clear();
        });
        Ok(())
    }

    /// Shows what the cell does outside a journal step (`""` clears it).
    fn set_phase(&self, text: &str) {
        self.hub.publish(|s| {
            s.phase.clear();
            s.phase.push_str(text);
        });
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
    fn tool(&self, k: RobotId) -> Result<Isometry3<f64>, RunnerError> {
        let c = self.commanded[k.index()].ok_or_else(|| {
            RunnerError::World(format!("robot {} has not been moved yet", k.number()))
        })?;
        Ok(self.believed(&c) * self.geometry.end_effector.flange_from_tool())
    }

    /// Moves robots together; returns the modelled duration.
    async fn move_robots(&mut self, moves: &[Move]) -> Result<f64, RunnerError> {
        let start = comm::clock::now_us() + 2_000;
        let mut sections = Vec::new();
        let mut ids = Vec::new();
        let mut exact = Vec::new();
        for m in moves {
            let base = self.geometry.world_from_base(m.robot.index(), m.e1_mm);
            let k = Kuka::from_isometry(&(base.inverse() * m.flange_in_world));
            self.next_move += 1;
            let id = self.next_move;
            let address = m.robot.address();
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
        let travel = rail_travel(moves, &self.commanded);
        self.hub.publish(|s| {
            for m in moves {
                if let Some(r) = s.robots.get_mut(m.robot.index()) {
                    r.moving = true;
                }
            }
            if let Some(text) = &travel {
                s.phase.clone_from(text);
            }
        });
        let acks = self.send(sections).await?;
        self.wait_done(ids, Duration::from_secs(MOVE_TIMEOUT_S), |_| false)
            .await?;
        let mut modelled = 0.0f64;
        for m in &exact {
            modelled = modelled.max(self.world.moved(m, &mut self.devices)?);
            self.commanded[m.robot.index()] = Some(*m);
        }
        self.hub.publish(|s| {
            for m in &exact {
                if let Some(r) = s.robots.get_mut(m.robot.index()) {
                    r.moving = false;
                    r.e1_mm = m.e1_mm;
                    r.joints_deg = m.joints_deg;
                }
            }
            s.push_responses(acks);
            if travel.is_some() {
                s.phase.clear();
            }
        });
        self.modelled_s += modelled;
        self.world.elapsed(modelled);
        Ok(modelled)
    }

    /// Broadcasts `sections` and waits for every addressed robot's
    /// acknowledgement; returns each robot's response time (ms), counted
    /// for the run.
    async fn send(&mut self, sections: Vec<Section>) -> Result<Vec<(u16, f64)>, RunnerError> {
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
        Ok(acks)
    }

    /// Waits for the Done of every `(address, move_id)` of `waiting`, the
    /// safety inputs read every [`SAFETY_POLL`] (a move that takes a while
    /// is watched too: the hardwired circuit stops the robot, the cell
    /// holds), for at most `timeout`. A robot's error for one of them whose
    /// code `expected` accepts ends the wait with that code and text; any
    /// other error, a lost robot or the timeout is the error.
    async fn wait_done(
        &mut self,
        mut waiting: Vec<(u16, u32)>,
        timeout: Duration,
        expected: fn(u16) -> bool,
    ) -> Result<Option<(u16, String)>, RunnerError> {
        use tokio::sync::broadcast::error::RecvError;
        let deadline = tokio::time::Instant::now() + timeout;
        let mut poll =
            tokio::time::interval_at(tokio::time::Instant::now() + SAFETY_POLL, SAFETY_POLL);
        while !waiting.is_empty() {
            let event = tokio::select! {
                e = tokio::time::timeout_at(deadline, self.events.recv()) => Some(e),
                _ = poll.tick() => None,
            };
            let Some(event) = event else {
                self.check_safety()?;
                continue;
            };
            match event {
                Ok(Ok(CellEvent::Done {
                    address, move_id, ..
                })) => waiting.retain(|w| *w != (address, move_id)),
                Ok(Ok(CellEvent::RobotError {
                    address,
                    move_id,
                    code,
                    text,
                })) => {
                    if waiting.contains(&(address, move_id)) && expected(code) {
                        return Ok(Some((code, text)));
                    }
                    return Err(RunnerError::Robot { address, text });
                }
                Ok(Ok(CellEvent::Lost { address, reason })) => {
                    return Err(RunnerError::RobotLost { address, reason });
                }
                Ok(Ok(_)) | Ok(Err(RecvError::Lagged(_))) => {}
                Ok(Err(RecvError::Closed)) => {
                    return Err(RunnerError::Link("the cell server stopped".into()));
                }
                Err(_) => {
                    return Err(RunnerError::MoveTimeout {
                        timeout_s: timeout.as_secs(),
                    });
                }
            }
        }
        Ok(None)
    }

    /// A process step's modelled time: waited out at the pace, counted.
    async fn process_time(&mut self, modelled_s: f64) {
        self.modelled_s += modelled_s;
        self.world.elapsed(modelled_s);
        self.pace.step(modelled_s).await;
    }

    /// Robot `k`'s four laser distances through the bus (mm).
    fn read_lasers(&mut self, k: RobotId) -> Result<Vec<f64>, RunnerError> {
        let what = || format!("robot {} lasers", k.number());
        let d = &mut self.devices;
        d.cycle().map_err(RunnerError::device(what()))?;
        d.safety
            .check(&d.image)
            .map_err(RunnerError::device(what()))?;
        let v = d.lasers[k.index()]
            .read(&d.image)
            .map_err(RunnerError::device(what()))?;
        Ok(v.iter().map(|x| f64::from(*x)).collect())
    }

    /// Robot `k`'s line scanner: trigger, wait for the reading, release.
    /// The hole centre in the scanner's image (mm).
    fn read_scanner(&mut self, k: RobotId, id: &str) -> Result<(f64, f64), RunnerError> {
        let what = format!("datum hole {id}: robot {} line scanner", k.number());
        let d = &mut self.devices;
        d.scanner[k.index()]
            .trigger(&mut d.image)
            .map_err(RunnerError::device(what.clone()))?;
        d.cycle_while_safe(DEVICE_CYCLES, "line scanner", |d| {
            Ok(d.scanner[k.index()].readout(&d.image)?.is_some())
        })
        .map_err(RunnerError::device(what.clone()))?;
        let c = d.scanner[k.index()]
            .readout(&d.image)
            .map_err(RunnerError::device(what.clone()))?;
        d.scanner[k.index()]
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
        k: RobotId,
        program: &Program,
        batch_e1: f64,
        near: &[f64; 6],
    ) -> Result<Referencing, RunnerError> {
        self.begin(
            journal,
            first_hole,
            Step::Reference,
            &json!({"robot": k, "e1_mm": batch_e1}),
        )?;
        let standoff = self.geometry.end_effector.approach_standoff_mm;
        let lasers = self.geometry.end_effector.lasers_in_tool;
        let mut nominal = Vec::new();
        let mut measured = Vec::new();
        for h in program.reference_holes() {
            let t = flange_targets(&seen_from(h, k), &self.geometry)
                .map_err(|e| RunnerError::World(e.to_string()))?;
            let at = backed_off(&t.master_in_world, standoff);
            // From the batch's rail position when it reaches in the batch's
            // arm configuration, so that the rail's own straightness error
            // and the arm's error are those of the holes; else from the
            // nearest rail position that does (within 2 m), else from the
            // best rail position for the hole.
            let e1 = if let Some(e1) = self.rail_position_near(k, &at, batch_e1, near) {
                e1
            } else {
                let seed = self.commanded[k.index()].map(|c| (c.e1_mm, c.joints_deg));
                self.geometry
                    .model
                    .choose_e1(
                        &(self.geometry.world_from_rail[k.index()].inverse() * at),
                        seed,
                        &kin::rail::E1Options::default(),
                    )
                    .ok_or_else(|| RunnerError::Unreachable {
                        robot: k,
                        what: format!("datum hole {}", h.id),
                        e1_mm: batch_e1,
                    })?
                    .e1_mm
            };
            // The last motion before measuring is the holes' last motion
            // before drilling: a linear advance along the tool axis, so each
            // joint ends moving the same way and its gearbox's lost motion
            // sits on the same flank at the datum hole as at the holes.
            let what = format!("datum hole {}", h.id);
            // As far back as the holes' own advance (the standoff).
            let back = backed_off(&at, standoff);
            let m = self.plan_move(k, back, e1, MotionType::Ptp, Some(near), &what)?;
            self.move_robots(&[m]).await?;
            let m = self.plan_move(k, at, e1, MotionType::Lin, Some(&m.joints_deg), &what)?;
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
        let limits = self.referencing_limits();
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
    fn sagitta(&self, k: RobotId, tool_in_world: &Isometry3<f64>) -> f64 {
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
        if k == RobotId::One {
            mean_sq / (2.0 * shape.radius_mm)
        } else {
            -mean_sq / (2.0 * (shape.radius_mm - shape.thickness_mm))
        }
    }

    /// Starts an operation on robot `m`'s spindle, cycles the bus until it is
    /// done, reads its final status and drops the command.
    fn spindle_op(
        &mut self,
        m: RobotId,
        what: &'static str,
        start: impl FnOnce(
            &devices::Spindle,
            &mut devices::ProcessImage,
        ) -> Result<(), devices::DeviceError>,
    ) -> Result<devices::SpindleStatus, RunnerError> {
        let op = || format!("robot {} {what}", m.number());
        let d = &mut self.devices;
        start(&d.spindle[m.index()], &mut d.image).map_err(RunnerError::device(op()))?;
        d.cycle_while_safe(DEVICE_CYCLES, what, |d| {
            d.spindle[m.index()].is_done(&d.image)
        })
        .map_err(RunnerError::device(op()))?;
        let status = d.spindle[m.index()]
            .status(&d.image)
            .map_err(RunnerError::device(op()))?;
        d.spindle[m.index()]
            .finish(&mut d.image)
            .map_err(RunnerError::device(op()))?;
        d.cycle().map_err(RunnerError::device(op()))?;
        Ok(status)
    }

    /// The master's clamp pose for a hole, corrected by the referencing: the
    /// rigid part moves the panel, the residual model shifts the hole by what
    /// the rigid fit left at the datum holes around it.
    ///
    /// `k` is the robot and `correction` its own referencing: the
    /// master's clamp pose on the drilling side, or the slave's on the far
    /// side (its datum holes were measured from there).
    fn corrected_clamp_pose(
        &self,
        hole: &Hole,
        k: RobotId,
        correction: &Referencing,
    ) -> Result<Isometry3<f64>, RunnerError> {
        let seen = seen_from(hole, k);
        let nominal_point = self.geometry.world_from_panel * seen.position;
        let shift = correction
            .residual_model
            .map(|r| r.at(&nominal_point))
            .unwrap_or_else(Vector3::zeros);
        let mut g = self.geometry.clone();
        g.world_from_panel = correction.measured_from_nominal * g.world_from_panel;
        let t = flange_targets(&seen, &g).map_err(|e| RunnerError::World(e.to_string()))?;
        Ok(Translation3::from(shift) * t.master_in_world)
    }

    /// Approach: the master at the standoff before the hole.
    async fn approach(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        step: &PlannedHole,
        m: RobotId,
        clamp_pose: &Isometry3<f64>,
        batch_e1: f64,
    ) -> Result<f64, RunnerError> {
        self.begin(
            journal,
            &hole.id,
            Step::Approach,
            &json!({"e1_mm": step.e1_mm}),
        )?;
        let e1m = self
            .approach_standoff(m, clamp_pose, batch_e1, step, &format!("hole {}", hole.id))
            .await?;
        self.finish(journal, &hole.id, Step::Approach, &Measurements::default())?;
        Ok(e1m)
    }

    /// Robot `k` to the standoff before `clamp_pose` (PTP, in the planner's
    /// arm configuration for `step`), from the rail position nearest the
    /// batch's `batch_e1` that reaches it so, else the planner's. Returns the
    /// rail position.
    async fn approach_standoff(
        &mut self,
        k: RobotId,
        clamp_pose: &Isometry3<f64>,
        batch_e1: f64,
        step: &PlannedHole,
        what: &str,
    ) -> Result<f64, RunnerError> {
        let at = backed_off(clamp_pose, self.geometry.end_effector.approach_standoff_mm);
        let planned = step.joints_deg[k.index()];
        let e1 = self
            .rail_position_near(k, &at, batch_e1, &planned)
            .unwrap_or(step.e1_mm[k.index()]);
        let mv = self.plan_move(k, at, e1, MotionType::Ptp, Some(&planned), what)?;
        self.move_robots(&[mv]).await?;
        Ok(e1)
    }

    /// Robot `k` advances from where it was last commanded to the skin: a
    /// linear move of the standoff along its tool axis. Returns the contact
    /// pose (flange, world).
    async fn advance_to_skin(
        &mut self,
        k: RobotId,
        what: &str,
    ) -> Result<Isometry3<f64>, RunnerError> {
        let c = self.commanded[k.index()]
            .ok_or_else(|| RunnerError::World(format!("{k} has not been moved")))?;
        let contact = backed_off(
            &self.believed(&c),
            -self.geometry.end_effector.approach_standoff_mm,
        );
        let mv = self.plan_move(
            k,
            contact,
            c.e1_mm,
            MotionType::Lin,
            Some(&c.joints_deg),
            what,
        )?;
        self.move_robots(&[mv]).await?;
        Ok(contact)
    }

    /// Normal: measure with the lasers at the standoff, turn the tool about
    /// the hole point on the skin, measure again (at most three times).
    /// `None` when the deviation stays above the limit (the hole is skipped).
    async fn normal(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        m: RobotId,
        e1m: f64,
    ) -> Result<Option<Vector3>, RunnerError> {
        self.begin(journal, &hole.id, Step::Normal, &json!({}))?;
        let (normal_in_tool, deviation) = self.align_normal(m, e1m).await?;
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

    /// Robot `k`, at the standoff, measures the skin's normal with its laser
    /// sensors and turns its tool about the hole point on the skin until the
    /// axis is normal (at most three measurements). Returns the last
    /// measured normal in the tool frame and its deviation from the tool
    /// axis (degrees).
    async fn align_normal(
        &mut self,
        k: RobotId,
        e1: f64,
    ) -> Result<(Unit<Vector3>, f64), RunnerError> {
        let ee = self.geometry.end_effector;
        let lasers = ee.lasers_in_tool;
        let pivot = ee.tool_length_mm + ee.approach_standoff_mm;
        let mut deviation = 0.0;
        let mut normal_in_tool = Unit::new_normalize(-Vector3::x());
        for attempt in 0..3 {
            let d = self.read_lasers(k)?;
            let n = normal_from_distances(&lasers, &d)?;
            normal_in_tool = n;
            deviation = n.angle(&Unit::new_normalize(-Vector3::x())).to_degrees();
            if deviation < 0.05 || attempt == 2 {
                break;
            }
            let c = self.commanded[k.index()].ok_or_else(|| {
                RunnerError::World(format!("robot {} has not been moved", k.number()))
            })?;
            let (believed, q) = (self.believed(&c), c.joints_deg);
            let (corrected, _) = correct_normal(&believed, &n, pivot);
            let mv = self.plan_move(
                k,
                corrected,
                e1,
                MotionType::Lin,
                Some(&q),
                "the corrected normal",
            )?;
            self.fine_move(mv).await?;
        }
        Ok((normal_in_tool, deviation))
    }

    /// Clamp: the master advances to the skin along its corrected axis; the
    /// slave is placed ([`SlavePlacement`]) either from the master's
    /// corrected clamp pose through the calibration, or from its own
    /// referencing and laser normal; it approaches at the standoff and
    /// advances; both feet clamp within the force band.
    async fn clamp(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        step: &PlannedHole,
        m: RobotId,
        e1m: f64,
        batch: &Batch,
    ) -> Result<(), RunnerError> {
        let s = m.other();
        let force = self.tol.clamp_force_n;
        let (lo, hi) = self.tol.clamp_band_n;
        self.begin(journal, &hole.id, Step::Clamp, &json!({"force_n": force}))?;
        let ee = self.geometry.end_effector;
        let contact = self
            .advance_to_skin(m, &format!("hole {} at the skin", hole.id))
            .await?;

        let planned = step.joints_deg[s.index()];
        let what = format!("the far side of hole {}", hole.id);
        let slave_normal_deg = match &batch.slave {
            None => {
                let master_in_base =
                    self.geometry.world_from_base(m.index(), e1m).inverse() * contact;
                let e1s = step.e1_mm[s.index()];
                let slave_from_master =
                    self.geometry
                        .base_from_base(s.index(), e1s, m.index(), e1m)?;
                let slave_in_base = slave_pose(
                    &master_in_base,
                    &slave_from_master,
                    ee.tool_length_mm,
                    hole.stack_mm,
                );
                let slave_contact = self.geometry.world_from_base(s.index(), e1s) * slave_in_base;
                let slave_at = backed_off(&slave_contact, ee.approach_standoff_mm);
                let mv =
                    self.plan_move(s, slave_at, e1s, MotionType::Ptp, Some(&planned), &what)?;
                self.move_robots(&[mv]).await?;
                None
            }
            Some(own) => {
                let slave_contact = self.corrected_clamp_pose(hole, s, own)?;
                let e1s = self
                    .approach_standoff(s, &slave_contact, batch.slave_e1_mm, step, &what)
                    .await?;
                let (_, deviation) = self.align_normal(s, e1s).await?;
                if deviation > self.tol.normal_limit_deg {
                    return Err(RunnerError::World(format!(
                        "the far side of hole {}: robot {}'s normal stays {deviation:.3} deg off \
                         (limit {} deg)",
                        hole.id,
                        s.number(),
                        self.tol.normal_limit_deg
                    )));
                }
                Some(deviation)
            }
        };
        self.advance_to_skin(s, &what).await?;
        if self.tracker_guided {
            for k in [m, s] {
                self.track_onto(hole, k).await?;
            }
        }
        let e1s = self.commanded[s.index()].map_or(step.e1_mm[s.index()], |c| c.e1_mm);

        let d = &mut self.devices;
        for k in RobotId::ALL {
            d.foot[k.index()]
                .clamp(&mut d.image, force as f32)
                .map_err(RunnerError::device("clamp"))?;
        }
        d.cycle_while_safe(1000, "clamp", |d| {
            Ok(d.foot[0].clamped_within(&d.image, lo as f32, hi as f32)?
                && d.foot[1].clamped_within(&d.image, lo as f32, hi as f32)?)
        })
        .map_err(RunnerError::device("clamp"))?;
        let forces: Vec<f64> = RobotId::ALL
            .into_iter()
            .map(|k| {
                d.foot[k.index()]
                    .status(&d.image)
                    .map(|s| f64::from(s.force_n))
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let stack = d.foot[m.index()]
            .stack_mm(&d.image)
            .ok()
            .flatten()
            .map(f64::from);
        self.process_time(self.times.clamp_unclamp_s / 2.0).await;
        let (e_r1, e_r2) = if m == RobotId::One {
            (e1m, e1s)
        } else {
            (e1s, e1m)
        };
        self.finish(
            journal,
            &hole.id,
            Step::Clamp,
            &Measurements {
                clamp_force_robot1_n: Some(forces[0]),
                clamp_force_robot2_n: Some(forces[1]),
                slave_normal_deviation_deg: slave_normal_deg,
                stack_mm: stack,
                e1_robot1_mm: Some(e_r1),
                e1_robot2_mm: Some(e_r2),
                ..Measurements::default()
            },
        )
    }

    /// Drill (the irreversible step) and countersink. While the master
    /// drills, both tools clamped, the world scores them against its truth
    /// (the twin only); the scores are journaled with the drill step.
    async fn drill(
        &mut self,
        journal: &mut Journal,
        hole: &Hole,
        m: RobotId,
    ) -> Result<Option<Score>, RunnerError> {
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
        let score = self.world.score(m, hole, &mut self.devices)?;
        self.process_time(self.times.drill_countersink_s * 2.0 / 3.0)
            .await;
        self.finish(
            journal,
            &hole.id,
            Step::Drill,
            &Measurements {
                drill_depth_mm: Some(f64::from(drilled.depth_mm)),
                corrected: Some([corrected.x, corrected.y, corrected.z]),
                truth_position_mm: score.map(|s| s.master.position_mm),
                truth_normal_deg: score.map(|s| s.master.normal_deg),
                truth_slave_position_mm: score.map(|s| s.slave.position_mm),
                truth_slave_normal_deg: score.map(|s| s.slave.normal_deg),
                truth_coaxiality_mm: score.map(|s| s.coaxiality_mm),
                truth_coaxiality_deg: score.map(|s| s.coaxiality_deg),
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
        )?;
        Ok(score)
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
        d.cycle_while_safe(DEVICE_CYCLES, "fastener", |d| d.feeder.is_fed(&d.image))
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
        m: RobotId,
    ) -> Result<(), RunnerError> {
        self.begin(journal, &hole.id, Step::Rivet, &json!({"energy_j": 2000.0}))?;
        let d = &mut self.devices;
        let op = RunnerError::device;
        d.cycle_while_safe(DEVICE_CYCLES, "EMR ready", |d| {
            Ok(d.emr[0].status(&d.image)?.ready && d.emr[1].status(&d.image)?.ready)
        })
        .map_err(op("EMR guns ready"))?;
        d.fire_both([2000.0, 2000.0]).map_err(op("EMR fire"))?;
        d.cycle_while_safe(DEVICE_CYCLES, "EMR fired", |d| {
            Ok(d.emr[0].delivered_j(&d.image)?.is_some()
                && d.emr[1].delivered_j(&d.image)?.is_some())
        })
        .map_err(op("EMR fire"))?;
        let energy = d.emr[m.index()]
            .delivered_j(&d.image)
            .ok()
            .flatten()
            .map(f64::from);
        for k in RobotId::ALL {
            d.emr[k.index()]
                .finish(&mut d.image)
                .map_err(op("EMR fire"))?;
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
        for k in RobotId::ALL {
            d.foot[k.index()]
                .release(&mut d.image)
                .map_err(RunnerError::device("unclamp"))?;
        }
        d.cycle().map_err(RunnerError::device("unclamp"))?;
        let standoff = self.geometry.end_effector.approach_standoff_mm;
        let mut retract = Vec::new();
        for k in RobotId::ALL {
            if let Some(c) = self.commanded[k.index()] {
                let back = backed_off(&self.believed(&c), standoff);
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
        batch: &Batch,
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
        let m = step.master;
        let modelled_before = self.modelled_s;
        self.hub
            .publish(|snap| snap.set_hole(&hole.id, HoleStatus::Active));
        let clamp_pose = self.corrected_clamp_pose(hole, m, &batch.master)?;
        let e1m = self
            .approach(journal, hole, step, m, &clamp_pose, batch_e1)
            .await?;
        if self.normal(journal, hole, m, e1m).await?.is_none() {
            return Ok(None);
        }
        self.clamp(journal, hole, step, m, e1m, batch).await?;
        let score = self.drill(journal, hole, m).await?;
        self.insert(journal, hole).await?;
        self.rivet(journal, hole, m).await?;
        self.unclamp(journal, hole).await?;
        journal.complete_hole(&hole.id, "ok")?;
        let steps = journal.steps(&hole.id)?;
        // From the approach: a batch's referencing is journaled on its first
        // hole; a redone hole's last attempt is the one that finished.
        let first = steps.iter().rfind(|r| r.step == Step::Approach);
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

    /// One bus cycle to read the safety PLC's inputs, published to the hub
    /// (the HMI's and OPC UA's E-stop and guard states, their alarms).
    /// `None` when the bus or the image failed (the next device operation
    /// reports it).
    fn poll_safety(&mut self) -> Option<SafetyStatus> {
        self.devices.cycle().ok()?;
        self.publish_safety()
    }

    /// Publishes the safety inputs of the last bus cycle to the hub.
    fn publish_safety(&self) -> Option<SafetyStatus> {
        let st = self.devices.safety.status(&self.devices.image).ok()?;
        self.hub.set_safety(st.emergency_stop, st.guard_open);
        Some(st)
    }

    /// The safety check before a hole: a bus cycle, the safety inputs
    /// published; [`devices::DeviceError::SafetyStop`] while the circuit is open.
    fn check_safety(&mut self) -> Result<(), RunnerError> {
        let what = || "the safety circuit".to_string();
        self.devices.cycle().map_err(RunnerError::device(what()))?;
        self.publish_safety();
        self.devices
            .safety
            .check(&self.devices.image)
            .map_err(RunnerError::device(what()))
    }

    /// The safety circuit opened during the job (`error`, a
    /// [`devices::DeviceError::SafetyStop`]): the cell goes to its safe state and is
    /// Held, not Faulted, with a message saying what happened and how to
    /// resume. After Resume the hole is worked again from its approach,
    /// unless its drilling had begun (it then needs inspection). Returns the
    /// message.
    async fn safety_hold(
        &mut self,
        journal: &mut Journal,
        context: &str,
        hole: &str,
        error: &RunnerError,
        st: SafetyStatus,
    ) -> String {
        let stopped = self.hold(journal, context, error).await;
        let mut todo = Vec::new();
        if st.emergency_stop {
            todo.push("release the emergency stop");
        }
        if st.guard_open {
            todo.push("close the guard (safety door, light curtain)");
        }
        let inspect = match journal.hole(hole).map(|r| r.state) {
            Ok(HoleState::NeedsInspection) => {
                format!(
                    "; hole {hole} had begun drilling: it needs inspection and is not drilled again"
                )
            }
            _ => format!("; hole {hole} is worked again from its approach"),
        };
        let msg = format!(
            "{stopped}. The safety circuit stopped the robots and the cell is in its safe \
             state. To resume: {}, reset the safety circuit, move the robots clear if needed, \
             then Resume{inspect}",
            todo.join(" and ")
        );
        self.publish_safety();
        self.hub.hold_in_safe_state(&msg);
        msg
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
        self.set_phase("going to the safe state: robots stopping, outputs off");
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
                let status = HoleStatus::from(r.state);
                counts.total += 1;
                match status {
                    HoleStatus::Done => counts.done += 1,
                    HoleStatus::NeedsInspection => counts.needs_inspection += 1,
                    HoleStatus::Skipped => counts.skipped += 1,
                    HoleStatus::Scrapped => counts.scrapped += 1,
                    _ => {}
                }
                s.set_hole(&r.id, status);
            }
            s.counts = counts;
        });
        Ok(())
    }

    /// Publishes the remaining time and ETA: the production holes not yet
    /// worked (from the counts [`Runner::publish_journal`] published), at
    /// the mean of `cycles` (wall time per hole worked in this run), else at
    /// the plan's estimate.
    fn publish_progress(&self, cycles: &[f64], planned_s_per_hole: f64) {
        self.hub.publish(|s| {
            let c = s.counts;
            let remaining = c
                .total
                .saturating_sub(c.done + c.needs_inspection + c.skipped + c.scrapped);
            s.progress = Some(control::Progress::estimate(
                remaining,
                cycles.len() as u32,
                cycles.iter().sum(),
                planned_s_per_hole,
                control::hub::now_us(),
            ));
        });
    }

    /// The run's summary: how it ended, the cycle times of the holes worked,
    /// the link's response times, and the tools against the truth where the
    /// world knows it, with the hole `counts` at the end.
    fn summary(
        &self,
        state: CellState,
        held: &Option<String>,
        cycles: &[f64],
        results: &[HoleResult],
        wall_s: f64,
        counts: control::Counts,
    ) -> control::RunSummary {
        use control::MeanMax;
        let scores: Vec<_> = results.iter().filter_map(|r| r.score).collect();
        let outcome = match held {
            None => state.as_str().to_string(),
            Some(why) => format!("{}: {why}", state.as_str()),
        };
        control::RunSummary {
            outcome,
            counts,
            holes_worked: cycles.len() as u32,
            wall_s,
            cycle_s: MeanMax::of(cycles.iter().copied()),
            response_ms: MeanMax::of(self.response_ms.iter().copied()),
            master_position_mm: MeanMax::of(scores.iter().map(|s| s.master.position_mm)),
            slave_position_mm: MeanMax::of(scores.iter().map(|s| s.slave.position_mm)),
            coaxiality_mm: MeanMax::of(scores.iter().map(|s| s.coaxiality_mm)),
            accuracy_source: if scores.is_empty() {
                "not known to the cell: measured at inspection".to_string()
            } else {
                format!(
                    "the twin's ground truth ({} holes scored); the twin leaves out the links' \
                     bending, dynamics, the arm's thermal drift, drilling forces, burrs and the \
                     fixture's compliance (README, tandem demo)",
                    scores.len()
                )
            },
        }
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
            // While the cell waits, its safety states stay live.
            self.poll_safety();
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

    /// Stops the cell in its safe state after `error` at `hole`: a safety
    /// stop holds it ([`Runner::safety_hold`]; the caller tries the hole
    /// again once resumed), anything else ends the run (`held` set; a
    /// device's fault raises an alarm from the device operation).
    async fn stop_for(
        &mut self,
        journal: &mut Journal,
        context: &str,
        hole: &str,
        error: &RunnerError,
        held: &mut Option<String>,
    ) {
        match error.safety_stop() {
            Some(st) => {
                self.safety_hold(journal, context, hole, error, st).await;
            }
            None => {
                // A device's own fault is an alarm of that device's, beside
                // the cell's when the run ends Faulted.
                if let RunnerError::Device { operation, source } = error {
                    self.hub.raise_alarm(operation, &source.to_string());
                }
                *held = Some(self.hold(journal, context, error).await);
            }
        }
    }

    /// Runs the planned, not yet worked holes of the program. Waits for Start
    /// when the hub is Idle; stops at an Abort or a fault in the safe state.
    ///
    /// # Errors
    /// [`RunnerError::Journal`] when the journal cannot be read or written
    /// between holes (the cell is then in its safe state too).
    pub async fn run_program(
        &mut self,
        journal: &mut Journal,
        plan: &Plan,
        program: &Program,
        mut progress: impl FnMut(&str, Option<&HoleResult>),
    ) -> Result<Outcome, RunnerError> {
        let mut results = Vec::new();
        let mut references = Vec::new();
        let mut current_master = None;
        let mut batch: Option<Batch> = None;
        let mut run_index = 0usize;
        let mut held: Option<String> = None;
        let mut holds = Vec::new();
        // A run is one panel: the trackers register it again.
        self.registered = None;
        self.fine = FineReport::default();
        self.publish_journal(journal)?;
        self.devices
            .cycle()
            .map_err(RunnerError::device("the first bus cycle"))?;
        self.publish_safety();
        let loop_started = Instant::now();
        // Wall time per hole worked in this run (s), holds excluded: the
        // remaining time and the summary's cycle time.
        let mut cycles: Vec<f64> = Vec::new();
        let planned_s_per_hole =
            plan.estimated_cycle_s / plan.steps.len().max(1) as f64 / self.pace.factor();
        if self.wait(journal, true).await? == Checkpoint::Abort {
            held = Some(format!(
                "held by the operator: {}",
                self.hub.snapshot().message
            ));
        }
        self.publish_progress(&cycles, planned_s_per_hole);
        for (i, st) in plan.steps.iter().enumerate() {
            // A hole is tried again after a hold the safety circuit caused.
            while held.is_none() {
                if journal.hole(&st.id)?.state != HoleState::Planned {
                    break;
                }
                let before = self.hub.snapshot();
                let holding = matches!(before.state, CellState::Holding | CellState::Held);
                if self.wait(journal, false).await? == Checkpoint::Abort {
                    held = Some(format!(
                        "held by the operator: {}",
                        self.hub.snapshot().message
                    ));
                    break;
                }
                if holding {
                    holds.push(json!({"before_hole": st.id, "hold": before.message}));
                }
                let hole_started = Instant::now();
                let before_hole = format!("held before hole {}", st.id);
                if let Err(e) = self.check_safety() {
                    self.stop_for(journal, &before_hole, &st.id, &e, &mut held)
                        .await;
                    continue;
                }
                let k = st.master;
                let batch_e1 = batch_rail_position(plan, i, k);
                if current_master != Some(st.master) {
                    let master = st.master;
                    self.hub.publish(|s| {
                        for r in s.robots.iter_mut() {
                            r.role = Some(if r.address == master.address() {
                                control::RobotRole::Master
                            } else {
                                control::RobotRole::Slave
                            });
                        }
                    });
                    if current_master.is_some()
                        && let Err(e) = self.change_feet(journal, &st.id, st.master).await
                    {
                        self.stop_for(journal, &before_hole, &st.id, &e, &mut held)
                            .await;
                        continue;
                    }
                    match self.reference_batch(journal, plan, i, program).await {
                        Ok((b, found)) => {
                            references.extend(found);
                            batch = Some(b);
                            current_master = Some(st.master);
                        }
                        Err(e) => {
                            self.stop_for(journal, &before_hole, &st.id, &e, &mut held)
                                .await;
                            continue;
                        }
                    }
                }
                let Some(mut c) = batch.clone() else {
                    break;
                };
                match self
                    .rereference_if_needed(journal, plan, i, program, &mut c)
                    .await
                {
                    Ok(found) => {
                        references.extend(found);
                        batch = Some(c.clone());
                    }
                    Err(e) => {
                        self.stop_for(journal, &before_hole, &st.id, &e, &mut held)
                            .await;
                        continue;
                    }
                }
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
                        let at = format!("held at hole {}", st.id);
                        self.stop_for(journal, &at, &st.id, &e, &mut held).await;
                        self.publish_journal(journal)?;
                        continue;
                    }
                }
                cycles.push(hole_started.elapsed().as_secs_f64());
                self.publish_journal(journal)?;
                self.publish_progress(&cycles, planned_s_per_hole);
                break;
            }
            if held.is_some() {
                break;
            }
        }
        self.journal_audit(journal)?;
        self.publish_journal(journal)?;
        let final_state = match &held {
            None => CellState::Finished,
            Some(_) if self.hub.snapshot().state == CellState::Aborting => CellState::Aborted,
            Some(_) => CellState::Faulted,
        };
        self.hub.finish(final_state, held.as_deref().unwrap_or(""));
        let wall_s = loop_started.elapsed().as_secs_f64();
        self.hub.publish(|s| {
            s.summary = Some(self.summary(final_state, &held, &cycles, &results, wall_s, s.counts));
            s.progress = None;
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
            holds,
            loop_s: wall_s,
            response_ms: std::mem::take(&mut self.response_ms),
            fine: std::mem::take(&mut self.fine),
        })
    }

    /// The referencing of the batch of step `i`, journaled on its hole: the
    /// master measures the datum holes from its side; with
    /// [`SlavePlacement::Referenced`] the slave does too, from the far side.
    /// Returns the batch and each fit's summary for the report.
    async fn reference_batch(
        &mut self,
        journal: &mut Journal,
        plan: &Plan,
        i: usize,
        program: &Program,
    ) -> Result<(Batch, Vec<Value>), RunnerError> {
        let st = &plan.steps[i];
        let m = st.master;
        let s = m.other();
        let master_e1 = batch_rail_position(plan, i, m);
        let master = self
            .reference(
                journal,
                &st.id,
                m,
                program,
                master_e1,
                &st.joints_deg[m.index()],
            )
            .await?;
        let mut found = self.register_panel(program).await?;
        found.push(summary(&master, m, "master", &st.id));
        let slave_e1_mm = batch_rail_position(plan, i, s);
        let slave = match self.slave_placement {
            SlavePlacement::Calibration => None,
            SlavePlacement::Referenced => {
                let r = self
                    .reference(
                        journal,
                        &st.id,
                        s,
                        program,
                        slave_e1_mm,
                        &st.joints_deg[s.index()],
                    )
                    .await?;
                found.push(summary(&r, s, "slave", &st.id));
                Some(r)
            }
        };
        let mut configs = [None, None];
        configs[m.index()] = Some(self.geometry.model.arm_config(&st.joints_deg[m.index()]));
        if slave.is_some() {
            configs[s.index()] = Some(self.geometry.model.arm_config(&st.joints_deg[s.index()]));
        }
        Ok((
            Batch {
                master,
                slave,
                slave_e1_mm,
                configs,
            },
            found,
        ))
    }

    /// A hole the planner reaches in another arm configuration than the one
    /// its robot measured the datum holes in is referenced again, in the
    /// planner's configuration, before it (journaled on the hole): a robot's
    /// absolute error differs from one configuration to the next, and the
    /// commanded configuration stays the planner's. Returns each new fit's
    /// summary.
    async fn rereference_if_needed(
        &mut self,
        journal: &mut Journal,
        plan: &Plan,
        i: usize,
        program: &Program,
        batch: &mut Batch,
    ) -> Result<Vec<Value>, RunnerError> {
        let st = &plan.steps[i];
        let m = st.master;
        let mut found = Vec::new();
        for k in [m, m.other()] {
            let Some(referenced) = batch.configs[k.index()] else {
                continue;
            };
            let planned = self.geometry.model.arm_config(&st.joints_deg[k.index()]);
            if planned == referenced {
                continue;
            }
            let e1 = if k == m {
                batch_rail_position(plan, i, m)
            } else {
                batch.slave_e1_mm
            };
            let r = self
                .reference(journal, &st.id, k, program, e1, &st.joints_deg[k.index()])
                .await?;
            let role = if k == m { "master" } else { "slave" };
            found.push(summary(&r, k, role, &st.id));
            if k == m {
                batch.master = r;
            } else {
                batch.slave = Some(r);
            }
            batch.configs[k.index()] = Some(planned);
        }
        Ok(found)
    }

    /// A master/slave switch changes the pressure feet at the tool magazine:
    /// tool 1 is the drilling foot, tool 2 the clamping one. Journaled as a
    /// `foot_change` step on `next_hole`, the hole it comes before (as a
    /// batch's referencing is); a failure leaves the step open for the safe
    /// state to mark failed.
    async fn change_feet(
        &mut self,
        journal: &mut Journal,
        next_hole: &str,
        master: RobotId,
    ) -> Result<(), RunnerError> {
        let tool = u16::from(master.number());
        self.begin(
            journal,
            next_hole,
            Step::FootChange,
            &json!({"master": master, "tool": tool}),
        )?;
        let d = &mut self.devices;
        (|| {
            d.magazine.request(&mut d.image, tool)?;
            d.cycle_while_safe(DEVICE_CYCLES, "pressure-foot change", |d| {
                d.magazine.is_done(&d.image)
            })?;
            d.magazine.finish(&mut d.image)?;
            d.cycle()
        })()
        .map_err(RunnerError::device("pressure-foot change"))?;
        self.process_time(self.times.role_switch_s).await;
        self.finish(
            journal,
            next_hole,
            Step::FootChange,
            &Measurements::default(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Point3;

    fn at_e1(robot: RobotId, e1_mm: f64) -> Move {
        Move {
            robot,
            flange_in_world: Isometry3::identity(),
            e1_mm,
            motion: MotionType::Ptp,
            joints_deg: [0.0; 6],
            config: ArmConfig::new(2, 0).unwrap_or_else(|e| panic!("{e}")),
        }
    }

    #[test]
    fn rail_travel_is_a_phase_and_a_move_on_the_spot_is_not() {
        let r1 = RobotId::ALL[0];
        let r2 = RobotId::ALL[1];
        let unknown = [None, None];
        assert_eq!(
            rail_travel(&[at_e1(r1, 1234.4)], &unknown).as_deref(),
            Some("rail travel: robot 1 to E1 = 1234 mm"),
            "from an unknown position"
        );
        let there = [Some(at_e1(r1, 1234.4)), Some(at_e1(r2, 500.0))];
        assert_eq!(rail_travel(&[at_e1(r1, 1234.9)], &there), None);
        assert_eq!(
            rail_travel(&[at_e1(r1, 1234.4), at_e1(r2, 3500.0)], &there).as_deref(),
            Some("rail travel: robot 2 to E1 = 3500 mm")
        );
        assert_eq!(
            rail_travel(&[at_e1(r1, 0.0), at_e1(r2, 3500.0)], &there).as_deref(),
            Some("rail travel: robot 1 to E1 = 0 mm, robot 2 to E1 = 3500 mm")
        );
    }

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
