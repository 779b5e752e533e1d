//! The planner: for every production hole of a [`Program`], which robot drills
//! (the master, the hole's `side`) and which clamps (the slave), both robots'
//! rail positions and joints, a reach and robot-robot clearance check, the
//! batches by drilling side, the hole sequence, and the cycle time.
//!
//! This module owns the plan. It does not own the kinematics
//! ([`kin::opw`], [`kin::rail`]), motion durations ([`kin::motion`]) or
//! capsule distances ([`kin::collision`]); it does not correct holes by
//! referencing (the plan is on the nominal panel placement), does not check the
//! arms against the panel (only robot against robot), and does not plan the
//! path between holes (only its duration).
//!
//! # Frames
//!
//! - World: X across the cell from robot 1 towards robot 2, Y along the
//!   rails, Z up. `world_from_rail[r]` places robot `r + 1`'s rail frame (its
//!   base frame at `E1 = 0`).
//! - Panel: as [`crate::hole`] gives hole coordinates; X is the outward normal
//!   of the outer skin at the panel origin. In the shipped twin cell
//!   (`data/cell/twin.toml`) the outer skin faces robot 1: panel X points to world -X, panel Y to world -Y (so
//!   panel Y still runs along the rails), panel Z up (a half turn about world
//!   Z). Side-1 holes' normals point at robot 1, side-2 holes' at robot 2.
//!
//! # Tool poses
//!
//! For a hole at `p` with outward normal `n` (world), stack `s` and tool length
//! `L`, the clamp poses (tool points on the skin) are:
//!
//! - the master's flange at `p + n L` with its X axis along `-n`
//!   (KUKA's flange X points out of the flange, so the end effector extends
//!   along it to the skin);
//! - the slave's flange at `p - n (s + L)` with its X axis along `+n`,
//!   its end effector reaching the other skin;
//! - each approach pose is its clamp pose moved back along the tool axis by
//!   the end effector's approach standoff ([`backed_off`]);
//! - the roll about the tool axis puts the flange Z axis as close to world Z
//!   (up) as possible, which keeps the wrist's cabling and the pressure foot's
//!   sensors in the same place for every hole and both robots; for a tool axis
//!   within 0.06 deg of vertical, flange Z goes as close to world X instead.
//!
//! # Sequence
//!
//! Holes are grouped in batches by drilling side (one per side, or one per
//! side and rail zone with [`PlanOptions::zone_length_mm`]), because every
//! change of master costs a pressure-foot change ([`PlanOptions::role_switch_s`]).
//! Within a batch the hole order is an open path found by [`sequence`]:
//! greedy edge matching, then 2-opt and Or-opt with neighbour lists and
//! don't-look bits, then a complete 2-opt scan, repeated until nothing
//! improves. The travel metric of the sequence is the straight-line distance
//! between the holes' points in the world (mm): both robots move about as far
//! as the hole does, and a rail or arm move's time grows with it. The reported
//! travel time is the real one: each robot's synchronised PTP move of its six
//! joints and its rail ([`kin::motion::JointMove`] with the rail as a seventh
//! axis), the slower of the two robots per move.
//!
//! Rail positions are chosen in sequence order by [`kin::RobotModel::choose_e1`]
//! from where the robot is, so a robot stays on its rail station while its
//! holes are comfortably in reach.

use std::fmt::Write as _;

use geom::{Point3, Vector3};

use kin::collision::{Capsule, CollisionError, min_distance};
use kin::model::ModelError;
use kin::motion::{JointMove, MotionError};
use kin::rail::{E1Options, RailChoice};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde_json::{Value, json};

use crate::hole::{Hole, Program, RobotId};
use crate::layout::{CellGeometry, GeometryError};

/// Gains below this (mm) do not count as an improvement of a sequence.
pub const IMPROVEMENT_EPS_MM: f64 = 1e-6;

/// Process times per hole and the planner's settings.
///
/// The default process times add up to 15 s per hole (4 holes a minute
/// before travel): the cycle of the field facts (normal detection, clamp, drill and countersink, insert, rivet, unclamp)
/// for a robot pair, which is slower than the 12 to 16 rivets a minute of
/// Electroimpact's E4320 and E6000 machines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Measuring the surface normal and correcting the orientation (s); default 1.5.
    pub normal_measure_s: f64,
    /// Approach, clamp (with stack measurement), unclamp and retract (s); default 3.0.
    pub clamp_unclamp_s: f64,
    /// Drilling and countersinking (s); default 6.0.
    pub drill_countersink_s: f64,
    /// Feeding and inserting the fastener, with the length check (s); default 2.0.
    pub insert_s: f64,
    /// Riveting (both sides, EMR) (s); default 2.5.
    pub rivet_s: f64,
    /// One change of master and slave: both pressure feet changed (s); default 90.
    pub role_switch_s: f64,
    /// Speed override of the moves between holes, in `(0, 1]`; default 1.
    pub speed_override: f64,
    /// The side drilled first; `None` picks the order with the shorter travel
    /// (robot 1 first on a tie).
    pub first_master: Option<RobotId>,
    /// `None`: one batch per drilling side. `Some(z)`: the rail is cut into
    /// zones `z` mm long (along world Y, from the lowest hole) and each zone
    /// gets one batch per side, zones in ascending Y, each zone starting with
    /// the side that drilled last (A B, B A, A B, ...) so that only every other
    /// zone boundary switches roles. For a long panel it trades role switches
    /// for rail travel.
    pub zone_length_mm: Option<f64>,
    /// Neighbour-list length of the sequence's local search; default 10.
    pub neighbours: usize,
    /// How rail positions and joint solutions are chosen.
    pub e1: E1Options,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            normal_measure_s: 1.5,
            clamp_unclamp_s: 3.0,
            drill_countersink_s: 6.0,
            insert_s: 2.0,
            rivet_s: 2.5,
            role_switch_s: 90.0,
            speed_override: 1.0,
            first_master: None,
            zone_length_mm: None,
            neighbours: 10,
            e1: E1Options::default(),
        }
    }
}

impl PlanOptions {
    /// The process time of one hole (s): the sum of the per-hole times.
    pub fn process_per_hole_s(&self) -> f64 {
        self.normal_measure_s
            + self.clamp_unclamp_s
            + self.drill_countersink_s
            + self.insert_s
            + self.rivet_s
    }

    fn validate(&self) -> Result<(), PlanError> {
        let bad = |field: &str, problem: String| PlanError::InvalidOptions {
            field: field.into(),
            problem,
        };
        for (field, v) in [
            ("normal_measure_s", self.normal_measure_s),
            ("clamp_unclamp_s", self.clamp_unclamp_s),
            ("drill_countersink_s", self.drill_countersink_s),
            ("insert_s", self.insert_s),
            ("rivet_s", self.rivet_s),
            ("role_switch_s", self.role_switch_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v} must be finite and not negative")));
            }
        }
        if !(self.speed_override > 0.0 && self.speed_override <= 1.0) {
            return Err(bad(
                "speed_override",
                format!("{} must be in (0, 1]", self.speed_override),
            ));
        }
        if let Some(z) = self.zone_length_mm
            && !(z.is_finite() && z > 0.0)
        {
            return Err(bad(
                "zone_length_mm",
                format!("{z} must be finite and positive"),
            ));
        }
        let e = &self.e1;
        for (field, v) in [
            ("e1.limit_margin_deg", e.limit_margin_deg),
            ("e1.wrist_margin_deg", e.wrist_margin_deg),
            ("e1.elbow_margin_deg", e.elbow_margin_deg),
            ("e1.shoulder_margin_mm", e.shoulder_margin_mm),
            ("e1.travel_per_m", e.travel_per_m),
            ("e1.joint_travel_per_100deg", e.joint_travel_per_100deg),
            ("e1.offset_per_m", e.offset_per_m),
        ] {
            if !v.is_finite() {
                return Err(bad(field, format!("{v} must be finite")));
            }
        }
        if !(e.step_mm.is_finite() && e.step_mm > 0.0) {
            return Err(bad(
                "e1.step_mm",
                format!("{} must be finite and positive", e.step_mm),
            ));
        }
        Ok(())
    }
}

/// Why a program could not be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// Holes that a robot cannot reach from any rail position within its
    /// joint limits (either the master's or the slave's pose), in program order.
    #[error("{} hole(s) out of reach: {}", .ids.len(), id_list(.ids))]
    Unreachable {
        /// The holes' ids.
        ids: Vec<String>,
    },
    /// Holes where the two robots come closer than the layout's minimum
    /// clearance (tool against tool excluded), in sequence order.
    #[error("{} hole(s) with the robots closer than the minimum clearance: {}", .ids.len(), id_list(.ids))]
    Collision {
        /// The holes' ids.
        ids: Vec<String>,
    },
    /// A hole with a bad number.
    #[error("hole {id}: {problem}")]
    InvalidHole {
        /// The hole's id.
        id: String,
        /// What is wrong.
        problem: String,
    },
    /// A cell geometry with a bad number.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// An option with a bad value.
    #[error("plan option {field}: {problem}")]
    InvalidOptions {
        /// The option.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The robot model did not load.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A move's duration could not be computed.
    #[error("move to hole {id}: {source}")]
    Motion {
        /// The hole moved to.
        id: String,
        /// Why.
        source: MotionError,
    },
    /// The robots' capsules could not be built.
    #[error("hole {id}: robot body: {source}")]
    Body {
        /// The hole.
        id: String,
        /// Why.
        source: CollisionError,
    },
}

fn id_list(ids: &[String]) -> String {
    const SHOWN: usize = 12;
    let mut s = ids
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if ids.len() > SHOWN {
        let _ = write!(s, " and {} more", ids.len() - SHOWN);
    }
    s
}

/// One planned hole.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedHole {
    /// The hole's id.
    pub id: String,
    /// The drilling robot (the hole's side); the other robot clamps.
    pub master: RobotId,
    /// Rail positions (mm), robot 1 then robot 2.
    pub e1_mm: [f64; 2],
    /// Joints A1..A6 (degrees), robot 1 then robot 2.
    pub joints_deg: [[f64; 6]; 2],
    /// The master's flange in its base frame at its E1 (what it is commanded).
    pub master_flange_in_base: Isometry3<f64>,
    /// The slave's flange in its base frame at its E1.
    pub slave_flange_in_base: Isometry3<f64>,
    /// The smallest surface distance between the two robots' capsules (mm),
    /// tool against tool excluded.
    pub min_distance_mm: f64,
    /// Duration of the move from the previous hole (s): the slower robot's
    /// synchronised joints-and-rail move; 0 for the first hole.
    pub travel_s: f64,
}

/// Consecutive holes with the same master.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The drilling robot.
    pub master: RobotId,
    /// Indices into [`Plan::steps`], in order.
    pub holes: Vec<usize>,
}

/// A planned program.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The production holes in drilling order.
    pub steps: Vec<PlannedHole>,
    /// The batches, in order; together they cover `steps` in order.
    pub batches: Vec<Batch>,
    /// Changes of master between consecutive batches.
    pub role_switches: usize,
    /// Sum of the moves between holes (s).
    pub travel_s: f64,
    /// Sum of the per-hole process times (s).
    pub process_s: f64,
    /// `travel_s + process_s + role_switches * role_switch_s` (s).
    pub estimated_cycle_s: f64,
    /// Length of the hole sequence, straight lines between the holes' world
    /// points, batch changes included (mm).
    pub tour_length_mm: f64,
    /// The same for nearest-neighbour sequences of the same batches, each from
    /// its first hole in program order (mm).
    pub nn_tour_length_mm: f64,
    /// A lower bound of any sequence of the same batches: the sum of each
    /// batch's minimum spanning tree (mm).
    pub lower_bound_mm: f64,
}

/// The two flange targets of a hole, in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlangeTargets {
    /// The hole's point in the world.
    pub point_in_world: Point3,
    /// The hole's outward normal (drilling side) in the world.
    pub normal_in_world: Vector3,
    /// The master's (drilling robot's) flange.
    pub master_in_world: Isometry3<f64>,
    /// The slave's (clamping robot's) flange.
    pub slave_in_world: Isometry3<f64>,
}

fn isometry_finite(iso: &Isometry3<f64>) -> bool {
    iso.translation.vector.iter().all(|v| v.is_finite())
        && iso.rotation.coords.iter().all(|v| v.is_finite())
}

/// The flange rotation with X along `x_axis` and Z as close to world Z as
/// possible (world X for a vertical axis): the tool frame the cell uses for
/// every hole.
pub fn flange_rotation(x_axis: &Vector3) -> Option<UnitQuaternion<f64>> {
    let x = x_axis.try_normalize(1e-12)?;
    let mut z = Vector3::z() - x * x.z;
    if z.norm() < 1e-3 {
        z = Vector3::x() - x * x.x;
    }
    let z = z.try_normalize(1e-12)?;
    let y = z.cross(&x);
    let m = Matrix3::from_columns(&[x, y, z]);
    Some(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}

fn check_hole(hole: &Hole) -> Result<(), PlanError> {
    let bad = |problem: &str| PlanError::InvalidHole {
        id: hole.id.clone(),
        problem: problem.into(),
    };
    if !hole.position.coords.iter().all(|v| v.is_finite()) {
        return Err(bad("position is not finite"));
    }
    let n = hole.normal.into_inner();
    if !(n.iter().all(|v| v.is_finite()) && n.norm() > 1e-9) {
        return Err(bad("normal is not a finite non-zero vector"));
    }
    if !(hole.stack_mm.is_finite() && hole.stack_mm >= 0.0) {
        return Err(bad("stack thickness must be finite and not negative"));
    }
    Ok(())
}

/// `flange` moved back `standoff_mm` along its tool axis (flange -X): the
/// approach pose of a clamp pose.
pub fn backed_off(flange: &Isometry3<f64>, standoff_mm: f64) -> Isometry3<f64> {
    flange * Translation3::new(-standoff_mm, 0.0, 0.0)
}

/// The master's and the slave's clamp flange poses for `hole` (see the module
/// documentation for the conventions).
///
/// # Errors
/// [`PlanError::InvalidHole`] for a hole with a bad number or side.
pub fn flange_targets(hole: &Hole, layout: &CellGeometry) -> Result<FlangeTargets, PlanError> {
    check_hole(hole)?;
    let p = layout.world_from_panel * hole.position;
    let n = (layout.world_from_panel.rotation * hole.normal.into_inner()).normalize();
    let bad = || PlanError::InvalidHole {
        id: hole.id.clone(),
        problem: "its tool frame is not defined".into(),
    };
    let reach = layout.end_effector.tool_length_mm;
    let master_rot = flange_rotation(&-n).ok_or_else(bad)?;
    let slave_rot = flange_rotation(&n).ok_or_else(bad)?;
    let master = Isometry3::from_parts(Translation3::from((p + n * reach).coords), master_rot);
    let slave = Isometry3::from_parts(
        Translation3::from((p - n * (hole.stack_mm + reach)).coords),
        slave_rot,
    );
    if !(isometry_finite(&master) && isometry_finite(&slave)) {
        return Err(bad());
    }
    Ok(FlangeTargets {
        point_in_world: p,
        normal_in_world: n,
        master_in_world: master,
        slave_in_world: slave,
    })
}

/// Plans `program`'s production holes (reference holes are not drilled and
/// not planned) in `layout` with `options`.
///
/// An empty program (or one with only reference holes) gives an empty plan.
///
/// # Errors
/// [`PlanError::InvalidHole`], [`PlanError::Geometry`] and
/// [`PlanError::InvalidOptions`] for bad numbers; [`PlanError::Unreachable`]
/// naming every hole one of the robots cannot reach; [`PlanError::Collision`]
/// naming every hole where the robots come closer than
/// [`CellGeometry::min_clearance_mm`]; [`PlanError::Motion`] and
/// [`PlanError::Body`] when a move or the robots' bodies cannot be computed.
pub fn plan(
    program: &Program,
    layout: &CellGeometry,
    options: &PlanOptions,
) -> Result<Plan, PlanError> {
    options.validate()?;
    layout.validate()?;
    let holes: Vec<&Hole> = program.production_holes().collect();
    let targets = holes
        .iter()
        .map(|h| flange_targets(h, layout))
        .collect::<Result<Vec<_>, _>>()?;

    // Batches and the sequence (pure geometry).
    let seq = batches_and_sequence(&holes, &targets, options);

    // Rail positions and joints, each robot in sequence order from where it is.
    let chain = |robot: usize| -> Vec<Option<RailChoice>> {
        let rail_from_world = layout.world_from_rail[robot].inverse();
        let mut current: Option<(f64, [f64; 6])> = None;
        seq.order
            .iter()
            .map(|&h| {
                let drills = holes[h].side.index() == robot;
                let t = &targets[h];
                let target = if drills {
                    t.master_in_world
                } else {
                    t.slave_in_world
                };
                let choice =
                    layout
                        .model
                        .choose_e1(&(rail_from_world * target), current, &options.e1);
                if let Some(c) = choice {
                    current = Some((c.e1_mm, c.joints_deg));
                }
                choice
            })
            .collect()
    };
    let (c1, c2) = std::thread::scope(|s| {
        let h2 = s.spawn(|| chain(1));
        let c1 = chain(0);
        let c2 = h2.join().unwrap_or_else(|_| chain(1));
        (c1, c2)
    });

    let mut unreachable: Vec<usize> = seq
        .order
        .iter()
        .zip(c1.iter().zip(&c2))
        .filter(|(_, (a, b))| a.is_none() || b.is_none())
        .map(|(&h, _)| h)
        .collect();
    if !unreachable.is_empty() {
        unreachable.sort_unstable();
        return Err(PlanError::Unreachable {
            ids: unreachable
                .into_iter()
                .map(|h| holes[h].id.clone())
                .collect(),
        });
    }

    let model = &layout.model;
    let (rail_speed, rail_accel) = model
        .rail
        .map(|r| (r.speed_mm_s, r.accel_mm_s2))
        .unwrap_or((1.0, 1.0));
    let mut speed = [rail_speed; 7];
    let mut accel = [rail_accel; 7];
    speed[..6].copy_from_slice(&model.speed_deg_s);
    accel[..6].copy_from_slice(&model.accel_deg_s2);

    let mut steps: Vec<PlannedHole> = Vec::with_capacity(seq.order.len());
    let mut collisions = Vec::new();
    let mut travel_s = 0.0;
    for (k, &h) in seq.order.iter().enumerate() {
        let hole = holes[h];
        let (Some(a), Some(b)) = (c1[k], c2[k]) else {
            continue; // all reachable: checked above
        };
        let choice = [a, b];
        let master = hole.side;
        let mi = master.index();
        let si = 1 - mi;
        // Bodies in the world; the last capsule is the tool.
        let body = |r: usize| -> Result<Vec<Capsule>, PlanError> {
            let world_from_base = layout.world_from_base(r, choice[r].e1_mm);
            model
                .capsules(
                    &choice[r].joints_deg,
                    &world_from_base,
                    Some(layout.end_effector.capsule()),
                )
                .map_err(|source| PlanError::Body {
                    id: hole.id.clone(),
                    source,
                })
        };
        let (b1, b2) = (body(0)?, body(1)?);
        let (arm1, tool1) = b1.split_at(b1.len().saturating_sub(1));
        let arm2 = &b2[..b2.len().saturating_sub(1)];
        // Arm 1 against all of robot 2, tool 1 against arm 2: the two tools
        // meet at the panel by design.
        let d = [min_distance(arm1, &b2), min_distance(tool1, arm2)]
            .into_iter()
            .flatten()
            .map(|(d, _, _)| d)
            .fold(f64::INFINITY, |acc, d| {
                if d.is_nan() || acc.is_nan() {
                    f64::NAN
                } else {
                    acc.min(d)
                }
            });
        if d.is_nan() || d < layout.min_clearance_mm {
            collisions.push(hole.id.clone());
        }
        let step_travel = match steps.last() {
            None => 0.0,
            Some(prev) => {
                let mut t: f64 = 0.0;
                for (r, c) in choice.iter().enumerate() {
                    let mut from = [prev.e1_mm[r]; 7];
                    from[..6].copy_from_slice(&prev.joints_deg[r]);
                    let mut to = [c.e1_mm; 7];
                    to[..6].copy_from_slice(&c.joints_deg);
                    let m = JointMove::<7>::new(&from, &to, &speed, &accel, options.speed_override)
                        .map_err(|source| PlanError::Motion {
                            id: hole.id.clone(),
                            source,
                        })?;
                    t = t.max(m.duration());
                }
                t
            }
        };
        travel_s += step_travel;
        steps.push(PlannedHole {
            id: hole.id.clone(),
            master,
            e1_mm: [a.e1_mm, b.e1_mm],
            joints_deg: [a.joints_deg, b.joints_deg],
            master_flange_in_base: model.forward(&choice[mi].joints_deg),
            slave_flange_in_base: model.forward(&choice[si].joints_deg),
            min_distance_mm: d,
            travel_s: step_travel,
        });
    }
    if !collisions.is_empty() {
        return Err(PlanError::Collision { ids: collisions });
    }

    let mut batches = Vec::with_capacity(seq.batches.len());
    let mut next = 0;
    for (master, len) in &seq.batches {
        batches.push(Batch {
            master: *master,
            holes: (next..next + len).collect(),
        });
        next += len;
    }
    let role_switches = batches
        .windows(2)
        .filter(|w| w[0].master != w[1].master)
        .count();
    let process_s = options.process_per_hole_s() * steps.len() as f64;
    Ok(Plan {
        steps,
        batches,
        role_switches,
        travel_s,
        process_s,
        estimated_cycle_s: travel_s + process_s + role_switches as f64 * options.role_switch_s,
        tour_length_mm: seq.length_mm,
        nn_tour_length_mm: seq.nn_length_mm,
        lower_bound_mm: seq.lower_bound_mm,
    })
}

/// The batches' order and the whole hole order.
struct BatchedSequence {
    /// Indices into the production holes, in drilling order.
    order: Vec<usize>,
    /// (master, number of holes) per batch, in order.
    batches: Vec<(RobotId, usize)>,
    length_mm: f64,
    nn_length_mm: f64,
    lower_bound_mm: f64,
}

/// Groups into batches, sequences each, and orders and orients the batches.
fn batches_and_sequence(
    holes: &[&Hole],
    targets: &[FlangeTargets],
    options: &PlanOptions,
) -> BatchedSequence {
    let points: Vec<Point3> = targets.iter().map(|t| t.point_in_world).collect();
    // Zones along world Y from the lowest hole, numbered densely (only the
    // occupied ones count).
    let y0 = points.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let raw: Vec<u64> = points
        .iter()
        .map(|p| match options.zone_length_mm {
            None => 0,
            Some(z) => {
                let k = ((p.y - y0) / z).floor();
                if k.is_finite() && k > 0.0 {
                    k.min(1e15) as u64
                } else {
                    0
                }
            }
        })
        .collect();
    let mut occupied = raw.clone();
    occupied.sort_unstable();
    occupied.dedup();
    let zones: Vec<usize> = raw
        .iter()
        .map(|z| occupied.binary_search(z).unwrap_or(0))
        .collect();
    let n_zones = occupied.len();
    // (zone, side) -> members in program order.
    let mut groups: Vec<[Vec<usize>; 2]> = vec![[Vec::new(), Vec::new()]; n_zones];
    for (h, hole) in holes.iter().enumerate() {
        groups[zones[h]][hole.side.index()].push(h);
    }
    // Sequence every non-empty group once.
    struct Group {
        master: RobotId,
        members: Vec<usize>,
        seq: Sequence,
    }
    let mut sequenced: Vec<[Option<Group>; 2]> = Vec::with_capacity(n_zones);
    for g in groups {
        let [a, b] = g;
        let mk = |members: Vec<usize>, master: RobotId| -> Option<Group> {
            if members.is_empty() {
                return None;
            }
            let pts: Vec<Point3> = members.iter().map(|&h| points[h]).collect();
            let seq = sequence(&pts, options.neighbours);
            Some(Group {
                master,
                members,
                seq,
            })
        };
        sequenced.push([mk(a, RobotId::One), mk(b, RobotId::Two)]);
    }
    // Candidate batch orders: serpentine from each first side.
    let firsts: Vec<RobotId> = match options.first_master {
        Some(m) => vec![m],
        None => RobotId::ALL.to_vec(),
    };
    let mut best: Option<(f64, Vec<&Group>, Vec<bool>)> = None;
    for first in firsts {
        let mut list: Vec<&Group> = Vec::new();
        let mut side = first;
        for z in &sequenced {
            // Each zone starts with the side that drilled last.
            for s in [side, side.other()] {
                if let Some(g) = &z[s.index()] {
                    list.push(g);
                    side = s;
                }
            }
        }
        let paths: Vec<Vec<Point3>> = list
            .iter()
            .map(|g| g.seq.order.iter().map(|&i| points[g.members[i]]).collect())
            .collect();
        let (cost, flips) = orient(&paths);
        if best
            .as_ref()
            .is_none_or(|(c, _, _)| cost < *c - IMPROVEMENT_EPS_MM)
        {
            best = Some((cost, list, flips));
        }
    }
    let Some((transitions, list, flips)) = best else {
        return BatchedSequence {
            order: Vec::new(),
            batches: Vec::new(),
            length_mm: 0.0,
            nn_length_mm: 0.0,
            lower_bound_mm: 0.0,
        };
    };
    let assemble = |nn: bool, flips: &[bool]| -> Vec<usize> {
        let mut order = Vec::with_capacity(holes.len());
        for (g, &flip) in list.iter().zip(flips) {
            let o = if nn { &g.seq.nn_order } else { &g.seq.order };
            let mut ids: Vec<usize> = o.iter().map(|&i| g.members[i]).collect();
            if flip {
                ids.reverse();
            }
            order.extend(ids);
        }
        order
    };
    let mut order = assemble(false, &flips);
    let mut length_mm = list.iter().map(|g| g.seq.length_mm).sum::<f64>() + transitions;
    let nn_paths: Vec<Vec<Point3>> = list
        .iter()
        .map(|g| {
            g.seq
                .nn_order
                .iter()
                .map(|&i| points[g.members[i]])
                .collect()
        })
        .collect();
    let (nn_transitions, nn_flips) = orient(&nn_paths);
    let nn_length_mm = list.iter().map(|g| g.seq.nn_length_mm).sum::<f64>() + nn_transitions;
    if length_mm > nn_length_mm {
        // Batch changes made it longer than nearest neighbour: use that.
        order = assemble(true, &nn_flips);
        length_mm = nn_length_mm;
    }
    BatchedSequence {
        order,
        batches: list.iter().map(|g| (g.master, g.members.len())).collect(),
        length_mm,
        nn_length_mm,
        lower_bound_mm: list.iter().map(|g| g.seq.lower_bound_mm).sum(),
    }
}

/// The orientation of each path (reversed or not) that minimises the sum of
/// the jumps between consecutive paths: `(that sum, reversed flags)`.
fn orient(paths: &[Vec<Point3>]) -> (f64, Vec<bool>) {
    if paths.is_empty() {
        return (0.0, Vec::new());
    }
    let ends = |p: &Vec<Point3>, flip: bool| -> (Point3, Point3) {
        let (a, b) = (p.first().copied(), p.last().copied());
        let (a, b) = (
            a.unwrap_or_else(Point3::origin),
            b.unwrap_or_else(Point3::origin),
        );
        if flip { (b, a) } else { (a, b) }
    };
    // cost[o], back[k][o]: best sum with path k in orientation o.
    let mut cost = [0.0f64; 2];
    let mut back: Vec<[bool; 2]> = vec![[false; 2]];
    for k in 1..paths.len() {
        let mut next = [f64::INFINITY; 2];
        let mut from = [false; 2];
        for (o, slot) in next.iter_mut().enumerate() {
            let start = ends(&paths[k], o == 1).0;
            for (prev, &c) in cost.iter().enumerate() {
                let end = ends(&paths[k - 1], prev == 1).1;
                let total = c + (start - end).norm();
                if total < *slot {
                    *slot = total;
                    from[o] = prev == 1;
                }
            }
        }
        cost = next;
        back.push(from);
    }
    let mut o = cost[1] < cost[0];
    let total = if o { cost[1] } else { cost[0] };
    let mut flips = vec![false; paths.len()];
    for k in (0..paths.len()).rev() {
        flips[k] = o;
        o = back[k][usize::from(o)];
    }
    (total, flips)
}

// ---------------------------------------------------------------------------
// The sequence: an open-path travelling-salesman heuristic.

/// A hole sequence over a set of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// The visiting order (indices into the points): an open path.
    pub order: Vec<usize>,
    /// Its length (mm).
    pub length_mm: f64,
    /// The nearest-neighbour path from point 0, for comparison.
    pub nn_order: Vec<usize>,
    /// Its length (mm).
    pub nn_length_mm: f64,
    /// The minimum spanning tree's length: no open path is shorter (mm).
    pub lower_bound_mm: f64,
}

/// The length of the open path `order` through `points` (mm); indices out of
/// range are skipped.
pub fn path_length(points: &[Point3], order: &[usize]) -> f64 {
    order
        .windows(2)
        .filter_map(|w| Some((points.get(w[0])? - points.get(w[1])?).norm()))
        .sum()
}

/// The nearest-neighbour path from `start` (point 0 when out of range): each
/// step goes to the closest point not yet visited (the lowest index on a tie).
pub fn nearest_neighbour_path(points: &[Point3], start: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let start = if start < n { start } else { 0 };
    let mut remaining: Vec<usize> = (0..n).filter(|&i| i != start).collect();
    let mut order = Vec::with_capacity(n);
    order.push(start);
    let mut cur = start;
    while !remaining.is_empty() {
        let mut best = 0;
        let mut best_d = f64::INFINITY;
        for (k, &j) in remaining.iter().enumerate() {
            let d = (points[cur] - points[j]).norm_squared();
            if d < best_d || (d == best_d && j < remaining[best]) {
                best_d = d;
                best = k;
            }
        }
        cur = remaining.swap_remove(best);
        order.push(cur);
    }
    order
}

/// The length of the minimum spanning tree of `points` (Prim, O(n²)) (mm).
pub fn minimum_spanning_tree_length(points: &[Point3]) -> f64 {
    let n = points.len();
    if n < 2 {
        return 0.0;
    }
    let mut in_tree = vec![false; n];
    let mut dist = vec![f64::INFINITY; n];
    dist[0] = 0.0;
    let mut total = 0.0;
    let mut cur = 0;
    for _ in 0..n {
        in_tree[cur] = true;
        total += dist[cur];
        let mut next = None;
        let mut best = f64::INFINITY;
        for j in 0..n {
            if in_tree[j] {
                continue;
            }
            let d = (points[cur] - points[j]).norm();
            if d < dist[j] {
                dist[j] = d;
            }
            if dist[j] < best || next.is_none() {
                best = dist[j];
                next = Some(j);
            }
        }
        match next {
            Some(j) => cur = j,
            None => break,
        }
    }
    total
}

/// Sequences `points` as an open path: greedy edge matching over the
/// `neighbours` nearest neighbours of each point, the fragments joined end to
/// nearest end; then 2-opt and Or-opt (segments of 1 to 3 points, either way
/// round) over the neighbour lists with don't-look bits, then a complete 2-opt
/// scan, until neither improves by more than [`IMPROVEMENT_EPS_MM`]. The
/// result has no improving 2-opt move (path ends included) and is never longer
/// than the nearest-neighbour path from point 0 (the search restarts from that
/// path in the rare case it would be).
pub fn sequence(points: &[Point3], neighbours: usize) -> Sequence {
    let n = points.len();
    let nn_order = nearest_neighbour_path(points, 0);
    let nn_length_mm = path_length(points, &nn_order);
    let lower_bound_mm = minimum_spanning_tree_length(points);
    let order = if n <= 3 {
        small_path(points)
    } else {
        let knn = neighbour_lists(points, neighbours.clamp(1, n - 1));
        let start = greedy_path(points, &knn);
        let mut order = improve(points, &knn, start);
        if path_length(points, &order) > nn_length_mm {
            order = improve(points, &knn, nn_order.clone());
        }
        order
    };
    let length_mm = path_length(points, &order);
    Sequence {
        order,
        length_mm,
        nn_order,
        nn_length_mm,
        lower_bound_mm,
    }
}

/// The best open path through at most 3 points.
fn small_path(points: &[Point3]) -> Vec<usize> {
    match points.len() {
        0 => Vec::new(),
        1 => vec![0],
        2 => vec![0, 1],
        _ => {
            let cands = [vec![0, 1, 2], vec![1, 0, 2], vec![0, 2, 1]];
            let mut best = 0;
            for k in 1..3 {
                if path_length(points, &cands[k])
                    < path_length(points, &cands[best]) - IMPROVEMENT_EPS_MM
                {
                    best = k;
                }
            }
            cands[best].clone()
        }
    }
}

/// The `k` nearest other points of every point, nearest first (ties by
/// index): a sweep over the points sorted by x.
fn neighbour_lists(points: &[Point3], k: usize) -> Vec<Vec<usize>> {
    let n = points.len();
    let mut by_x: Vec<usize> = (0..n).collect();
    by_x.sort_by(|&a, &b| points[a].x.total_cmp(&points[b].x).then(a.cmp(&b)));
    let mut lists = vec![Vec::new(); n];
    if k == 0 {
        return lists;
    }
    let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
    for (r, &i) in by_x.iter().enumerate() {
        best.clear();
        let p = points[i];
        let (mut lo, mut hi) = (r, r + 1);
        let consider = |j: usize, best: &mut Vec<(f64, usize)>| {
            let d = (p - points[j]).norm_squared();
            let key = (d, j);
            if best.len() == k {
                let w = best[k - 1];
                if !(d < w.0 || (d == w.0 && j < w.1)) {
                    return;
                }
            }
            let at = best.partition_point(|&(bd, bj)| bd < key.0 || (bd == key.0 && bj < key.1));
            best.insert(at, key);
            best.truncate(k);
        };
        loop {
            let worst = if best.len() == k {
                best[k - 1].0
            } else {
                f64::INFINITY
            };
            let mut any = false;
            if lo > 0 {
                let dx = p.x - points[by_x[lo - 1]].x;
                if dx * dx <= worst {
                    consider(by_x[lo - 1], &mut best);
                    lo -= 1;
                    any = true;
                } else {
                    lo = 0;
                }
            }
            let worst = if best.len() == k {
                best[k - 1].0
            } else {
                f64::INFINITY
            };
            if hi < n {
                let dx = points[by_x[hi]].x - p.x;
                if dx * dx <= worst {
                    consider(by_x[hi], &mut best);
                    hi += 1;
                    any = true;
                } else {
                    hi = n;
                }
            }
            if !any {
                break;
            }
        }
        lists[i] = best.iter().map(|&(_, j)| j).collect();
    }
    lists
}

/// Greedy edge matching over the neighbour lists, then the fragments joined
/// from the first one's tail to the nearest free end, fragment by fragment.
fn greedy_path(points: &[Point3], knn: &[Vec<usize>]) -> Vec<usize> {
    let n = points.len();
    let mut edges: Vec<(f64, usize, usize)> = Vec::with_capacity(n * 4);
    for (i, list) in knn.iter().enumerate() {
        for &j in list {
            let (a, b) = if i < j { (i, j) } else { (j, i) };
            edges.push(((points[a] - points[b]).norm(), a, b));
        }
    }
    edges.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    edges.dedup_by(|x, y| x.1 == y.1 && x.2 == y.2);
    const NONE: usize = usize::MAX;
    let mut adj = vec![[NONE; 2]; n];
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let degree = |a: &[usize; 2]| a.iter().filter(|&&v| v != NONE).count();
    for &(_, a, b) in &edges {
        if degree(&adj[a]) < 2 && degree(&adj[b]) < 2 {
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent[ra] = rb;
                let sa = usize::from(adj[a][0] != NONE);
                adj[a][sa] = b;
                let sb = usize::from(adj[b][0] != NONE);
                adj[b][sb] = a;
            }
        }
    }
    // Walk the fragments from their ends.
    let mut visited = vec![false; n];
    let mut fragments: Vec<Vec<usize>> = Vec::new();
    for v in 0..n {
        if visited[v] || degree(&adj[v]) == 2 {
            continue;
        }
        let mut frag = vec![v];
        visited[v] = true;
        let mut prev = NONE;
        let mut cur = v;
        loop {
            let next = adj[cur]
                .iter()
                .copied()
                .find(|&x| x != NONE && x != prev && !visited[x]);
            match next {
                Some(x) => {
                    visited[x] = true;
                    frag.push(x);
                    prev = cur;
                    cur = x;
                }
                None => break,
            }
        }
        fragments.push(frag);
    }
    // Anything left (cannot happen: union-find forbids cycles) as singletons.
    for (v, seen) in visited.iter().enumerate() {
        if !seen {
            fragments.push(vec![v]);
        }
    }
    let mut path = fragments.swap_remove(0);
    while !fragments.is_empty() {
        let tail = path.last().map_or(Point3::origin(), |&t| points[t]);
        let mut best = (f64::INFINITY, 0, false);
        for (k, f) in fragments.iter().enumerate() {
            let (first, last) = (f[0], f[f.len() - 1]);
            let d0 = (tail - points[first]).norm_squared();
            let d1 = (tail - points[last]).norm_squared();
            if d0 < best.0 {
                best = (d0, k, false);
            }
            if d1 < best.0 {
                best = (d1, k, true);
            }
        }
        let mut f = fragments.swap_remove(best.1);
        if best.2 {
            f.reverse();
        }
        path.extend(f);
    }
    path
}

/// A cyclic tour of the `n` points and one dummy node `n`, at distance 0 from
/// every point: the open path is the cycle cut at the dummy.
struct Tour<'a> {
    points: &'a [Point3],
    n: usize,
    t: Vec<usize>,
    pos: Vec<usize>,
}

impl<'a> Tour<'a> {
    fn new(points: &'a [Point3], path: &[usize]) -> Tour<'a> {
        let n = points.len();
        let mut t: Vec<usize> = path.to_vec();
        t.push(n);
        let mut pos = vec![0; n + 1];
        for (i, &v) in t.iter().enumerate() {
            pos[v] = i;
        }
        Tour { points, n, t, pos }
    }

    fn m(&self) -> usize {
        self.n + 1
    }

    fn d(&self, a: usize, b: usize) -> f64 {
        if a == self.n || b == self.n {
            0.0
        } else {
            (self.points[a] - self.points[b]).norm()
        }
    }

    fn succ(&self, a: usize) -> usize {
        self.t[(self.pos[a] + 1) % self.m()]
    }

    fn pred(&self, a: usize) -> usize {
        self.t[(self.pos[a] + self.m() - 1) % self.m()]
    }

    /// The open path: the cycle from after the dummy.
    fn path(&self) -> Vec<usize> {
        let m = self.m();
        let start = self.pos[self.n] + 1;
        (0..self.n).map(|k| self.t[(start + k) % m]).collect()
    }

    /// Reverses the cyclic segment from position `i` forward to `j`, or its
    /// complement when that is shorter (the same cycle).
    fn reverse(&mut self, i: usize, j: usize) {
        let m = self.m();
        let len = (j + m - i) % m + 1;
        let (mut i, mut j, len) = if 2 * len > m {
            ((j + 1) % m, (i + m - 1) % m, m - len)
        } else {
            (i, j, len)
        };
        for _ in 0..len / 2 {
            self.t.swap(i, j);
            self.pos[self.t[i]] = i;
            self.pos[self.t[j]] = j;
            i = (i + 1) % m;
            j = (j + m - 1) % m;
        }
    }

    /// Moves the `list.len()` nodes at positions `i..` to between `u` and its
    /// successor, in `list`'s order.
    fn move_segment(&mut self, i: usize, u: usize, list: &[usize]) {
        let m = self.m();
        let k = list.len();
        let l1 = (self.pos[u] + m - (i + k) % m) % m + 1;
        let l2 = m - k - l1;
        if l1 <= l2 {
            for s in 0..l1 {
                let (dst, src) = ((i + s) % m, (i + k + s) % m);
                self.t[dst] = self.t[src];
                self.pos[self.t[dst]] = dst;
            }
            for (s, &v) in list.iter().enumerate() {
                let at = (i + l1 + s) % m;
                self.t[at] = v;
                self.pos[v] = at;
            }
        } else {
            for s in 0..l2 {
                let src = (i + m - 1 - s) % m;
                let dst = (src + k) % m;
                self.t[dst] = self.t[src];
                self.pos[self.t[dst]] = dst;
            }
            for (s, &v) in list.iter().enumerate() {
                let at = (i + m - l2 + s) % m;
                self.t[at] = v;
                self.pos[v] = at;
            }
        }
    }

    /// An improving 2-opt move with one new edge from `a` to a neighbour;
    /// applied, returning the nodes whose edges changed.
    fn two_opt(&mut self, a: usize, nl: &[Vec<usize>]) -> Option<[usize; 4]> {
        for forward in [true, false] {
            let b = if forward { self.succ(a) } else { self.pred(a) };
            let dab = self.d(a, b);
            for &c in &nl[a] {
                let g1 = dab - self.d(a, c);
                if g1 <= IMPROVEMENT_EPS_MM {
                    break;
                }
                let dd = if forward { self.succ(c) } else { self.pred(c) };
                if c == b || dd == a {
                    continue;
                }
                let gain = g1 + self.d(c, dd) - self.d(b, dd);
                if gain > IMPROVEMENT_EPS_MM {
                    if forward {
                        self.reverse(self.pos[b], self.pos[c]);
                    } else {
                        self.reverse(self.pos[a], self.pos[dd]);
                    }
                    return Some([a, b, c, dd]);
                }
            }
        }
        None
    }

    /// An improving Or-opt move of a segment of 1 to 3 nodes starting or
    /// ending at `a`, next to a neighbour of one of its ends; applied.
    fn or_opt(&mut self, a: usize, nl: &[Vec<usize>]) -> Option<[usize; 6]> {
        let m = self.m();
        let kmax = 3.min(m.saturating_sub(3));
        for k in 1..=kmax {
            for ends_at_a in [false, true] {
                if k == 1 && ends_at_a {
                    continue;
                }
                let i = if ends_at_a {
                    (self.pos[a] + m - (k - 1)) % m
                } else {
                    self.pos[a]
                };
                let seg: Vec<usize> = (0..k).map(|s| self.t[(i + s) % m]).collect();
                if seg.contains(&self.n) {
                    continue;
                }
                let (s, e) = (seg[0], seg[k - 1]);
                let (p, nx) = (self.pred(s), self.succ(e));
                let remove = self.d(p, s) + self.d(e, nx) - self.d(p, nx);
                if remove <= IMPROVEMENT_EPS_MM {
                    continue;
                }
                let in_seg = |x: usize, pos: &[usize]| (pos[x] + m - i) % m < k;
                let owners = [s, e];
                for &owner in &owners[..k.min(2)] {
                    for &c in &nl[owner] {
                        if self.d(owner, c) >= remove {
                            break;
                        }
                        if in_seg(c, &self.pos) {
                            continue;
                        }
                        for (u, v) in [(c, self.succ(c)), (self.pred(c), c)] {
                            if in_seg(u, &self.pos) || in_seg(v, &self.pos) {
                                continue;
                            }
                            let duv = self.d(u, v);
                            for reversed in [false, true] {
                                let (x1, x2) = if reversed { (e, s) } else { (s, e) };
                                let add = self.d(u, x1) + self.d(x2, v) - duv;
                                if remove - add > IMPROVEMENT_EPS_MM {
                                    let mut list = seg.clone();
                                    if reversed {
                                        list.reverse();
                                    }
                                    self.move_segment(i, u, &list);
                                    return Some([p, nx, u, v, s, e]);
                                }
                            }
                        }
                    }
                }
            }
        }
        None
    }

    /// 2-opt and Or-opt over the neighbour lists with don't-look bits, until
    /// no node finds an improving move.
    fn local_search(&mut self, nl: &[Vec<usize>]) {
        let mut queue: std::collections::VecDeque<usize> =
            self.t.iter().copied().filter(|&v| v != self.n).collect();
        let mut queued = vec![true; self.m()];
        queued[self.n] = false;
        while let Some(a) = queue.pop_front() {
            queued[a] = false;
            let touched: Option<Vec<usize>> = self
                .two_opt(a, nl)
                .map(|t| t.to_vec())
                .or_else(|| self.or_opt(a, nl).map(|t| t.to_vec()));
            if let Some(touched) = touched {
                for v in touched.into_iter().chain(std::iter::once(a)) {
                    if v != self.n && !queued[v] {
                        queued[v] = true;
                        queue.push_back(v);
                    }
                }
            }
        }
    }

    /// One complete scan over all pairs of edges, applying every improving
    /// 2-opt move met; whether any was.
    fn full_two_opt(&mut self) -> bool {
        let m = self.m();
        let mut improved = false;
        let mut edge: Vec<f64> = (0..m)
            .map(|i| self.d(self.t[i], self.t[(i + 1) % m]))
            .collect();
        for i in 0..m.saturating_sub(2) {
            for j in i + 2..m {
                if i == 0 && j == m - 1 {
                    continue;
                }
                let (a, c) = (self.t[i], self.t[j]);
                let budget = edge[i] + edge[j] - IMPROVEMENT_EPS_MM;
                if budget <= 0.0 {
                    continue;
                }
                let dac = if a == self.n || c == self.n {
                    0.0
                } else {
                    let d2 = (self.points[a] - self.points[c]).norm_squared();
                    if d2 >= budget * budget {
                        continue;
                    }
                    d2.sqrt()
                };
                let (b, dd) = (self.t[i + 1], self.t[(j + 1) % m]);
                if budget - dac - self.d(b, dd) > 0.0 {
                    self.reverse(i + 1, j);
                    improved = true;
                    edge = (0..m)
                        .map(|x| self.d(self.t[x], self.t[(x + 1) % m]))
                        .collect();
                }
            }
        }
        improved
    }
}

/// Local search from `start` until neither the neighbour-list moves nor a
/// complete 2-opt scan improve.
fn improve(points: &[Point3], knn: &[Vec<usize>], start: Vec<usize>) -> Vec<usize> {
    let n = points.len();
    // Every point's list starts with the dummy (distance 0): moves that make
    // a point a path end.
    let mut nl: Vec<Vec<usize>> = knn
        .iter()
        .map(|l| std::iter::once(n).chain(l.iter().copied()).collect())
        .collect();
    nl.push(Vec::new());
    let mut tour = Tour::new(points, &start);
    loop {
        tour.local_search(&nl);
        if !tour.full_two_opt() {
            break;
        }
    }
    tour.path()
}

// ---------------------------------------------------------------------------
// Reports.

/// The plan as JSON:
///
/// - `holes`: `[{id, master, e1_mm: [robot 1, robot 2], order, joints_deg:
///   [[A1..A6] robot 1, [A1..A6] robot 2], min_distance_mm, travel_s}]` in
///   drilling order, `order` the 0-based index in it;
/// - `batches`: `[{master, holes: [order, ...]}]`;
/// - `role_switches`, `travel_s`, `process_s`, `estimated_cycle_s`,
///   `tour_length_mm`, `nn_tour_length_mm`, `lower_bound_mm` as in [`Plan`].
///
/// Non-finite numbers (none in a plan [`plan`] returns) become `null`.
pub fn plan_json(plan: &Plan) -> Value {
    let holes: Vec<Value> = plan
        .steps
        .iter()
        .enumerate()
        .map(|(k, s)| {
            json!({
                "id": s.id,
                "master": s.master,
                "e1_mm": s.e1_mm,
                "order": k,
                "joints_deg": s.joints_deg,
                "min_distance_mm": s.min_distance_mm,
                "travel_s": s.travel_s,
            })
        })
        .collect();
    let batches: Vec<Value> = plan
        .batches
        .iter()
        .map(|b| json!({ "master": b.master, "holes": b.holes }))
        .collect();
    json!({
        "holes": holes,
        "batches": batches,
        "role_switches": plan.role_switches,
        "travel_s": plan.travel_s,
        "process_s": plan.process_s,
        "estimated_cycle_s": plan.estimated_cycle_s,
        "tour_length_mm": plan.tour_length_mm,
        "nn_tour_length_mm": plan.nn_tour_length_mm,
        "lower_bound_mm": plan.lower_bound_mm,
    })
}

/// The plan as text for an operator: the summary, the batches, and one line
/// per hole.
pub fn plan_text(plan: &Plan) -> String {
    let mut s = String::new();
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
    let _ = writeln!(
        s,
        "plan: {} holes in {} batches, {} role switch(es)",
        plan.steps.len(),
        plan.batches.len(),
        plan.role_switches
    );
    let _ = writeln!(
        s,
        "cycle: {:.1} s estimated = {:.1} s travel + {:.1} s process + {:.1} s role switches",
        plan.estimated_cycle_s,
        plan.travel_s,
        plan.process_s,
        plan.estimated_cycle_s - plan.travel_s - plan.process_s
    );
    let _ = writeln!(
        s,
        "sequence: {:.0} mm (nearest neighbour {:.0} mm, x{:.3}; lower bound {:.0} mm, x{:.3})",
        plan.tour_length_mm,
        plan.nn_tour_length_mm,
        ratio(plan.tour_length_mm, plan.nn_tour_length_mm),
        plan.lower_bound_mm,
        ratio(plan.tour_length_mm, plan.lower_bound_mm),
    );
    for (k, b) in plan.batches.iter().enumerate() {
        let _ = writeln!(
            s,
            "batch {}: robot {} drills, {} holes",
            k + 1,
            b.master,
            b.holes.len()
        );
    }
    let _ = writeln!(
        s,
        "{:>6}  {:<16} {:>6} {:>10} {:>10} {:>8} {:>10}",
        "order", "id", "master", "E1 r1 mm", "E1 r2 mm", "move s", "clear mm"
    );
    for (k, h) in plan.steps.iter().enumerate() {
        let _ = writeln!(
            s,
            "{:>6}  {:<16} {:>6} {:>10.1} {:>10.1} {:>8.2} {:>10.1}",
            k, h.id, h.master, h.e1_mm[0], h.e1_mm[1], h.travel_s, h.min_distance_mm
        );
    }
    s
}
