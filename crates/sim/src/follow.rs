//! The paper's cooperative-motion test on the twin: both robots move
//! together 1 m along the panel, the slave holding its tool coaxial to the
//! master's, and the follow error is scored against the twin's truth.
//!
//! Behind `tandem experiment follow` and `tandem bench follow`. The cell's
//! side is the real one: both controllers speak RSI through the `rsi` codec
//! (every document encoded and decoded), and the slave is driven by
//! [`coord::Follow`], the corrector a cell PC runs. What stands in for the
//! hardware is simulated cycle by cycle on one clock, deterministic under
//! the seed, not in real time (the real-time side is `tandem bench rsi`):
//!
//! - **controllers**: each ticks every RSI cycle on its own quartz clock (a
//!   random phase, a drift of `clock_ppm`), sends its document and takes
//!   the answers that arrive within the cycle ([`rsi::RsiRobotSim`]: a
//!   correction takes effect `delay_cycles` later, the late limit stops
//!   corrected motion). The master interpolates its programmed LIN (the
//!   profile of [`kin::motion::Profile`] with its acceleration ramped over
//!   `jerk_time_s`, a jerk-limited profile), the slave stands at its
//!   programmed pose plus the `#ABSOLUTE` correction. Each set-point goes
//!   through the nominal model's inverse kinematics, as on the controller;
//! - **fine interpolation and servo**: between two set-points the joints'
//!   command moves linearly over the next cycle, and each joint follows it
//!   as a critically damped second-order loop whose lag behind a ramp is
//!   `servo_lag_ms`;
//! - **the structure**: the tool point sways behind the flange's
//!   acceleration as a damped oscillator (`sway_hz`, `sway_damping`), which
//!   neither controller sees (their `RIst` is the motor side);
//! - **the network**: each datagram takes `one_way_ms` plus an exponential
//!   jitter of mean `jitter_ms`, and the PC `pc_ms` to answer;
//! - **the truth**: the twin's robots ([`crate::robot::SimRobot`], every
//!   error source of the twin: kinematics, rail, compliance, backlash, the
//!   arrival's repeatability) at the servo's joints, plus the sway, with
//!   the twin's true tool.
//!
//! The **follow error** is how far the slave's true tool point moves from
//! where it stood relative to the master's true tool frame at rest before
//! the move (the paper does not define its figure further; this is the
//! change of the two tools' relation during the move, what coordinated
//! motion must hold). The absolute coaxiality of the two tool axes during
//! the move is reported beside it (static errors of both robots and of the
//! calibration included; the hole cycle corrects those at each hole with
//! its sensors).
//!
//! The figures of the servo, the sway, the clocks and the network are
//! assumptions, stated with [`FollowSpec::default`]; KUKA publishes none of
//! them. Datagrams can be lost (`loss`, none by default). Left out: the
//! controller's own path deviation beyond the servo lag (its dynamic
//! model), vibration in other modes than one per robot, and the skin
//! between the tools (they do not touch it while moving).

use cell::hole::{Program, RobotId};
use cell::layout::CellGeometry;
use cell::plan::{PlanOptions, backed_off, plan};
use coord::{Follow, FollowConfig, FollowStats};
use geom::frame::Kuka;
use kin::RobotModel;
use kin::motion::Profile;
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Exp1;
use rsi::{Answer, Correction, Cycle, Label, Mode, RobotDoc, RsiRobotSim, SimConfig};
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::coincidence::MeanMax;
use crate::robot::SimError;
use crate::twin::{Twin, coaxiality};

/// The paper's largest follow error in its cooperative-motion test (mm).
pub const PAPER_MAX_MM: f64 = 8.25;

/// How the slave is moved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FollowMode {
    /// Driven every RSI cycle from the master's actual pose ([`coord::Follow`]).
    Rsi,
    /// Its own LIN, the master's mapped through the calibration, started
    /// when its command arrives (the paper's way): each robot's start is
    /// its command's latency (1 ms plus an exponential of mean 1 ms, the
    /// cell link's measured figures) plus the wait for its next cycle.
    OpenLoop,
}

/// The experiment's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowSpec {
    /// How the slave is moved.
    pub mode: FollowMode,
    /// Both controllers' RSI cycle.
    pub cycle: Cycle,
    /// The move's length along the panel (world Y, the rails' direction) (mm).
    pub length_mm: f64,
    /// Path speed (mm/s).
    pub speed_mm_s: f64,
    /// Path acceleration (mm/s^2).
    pub accel_mm_s2: f64,
    /// Time over which the acceleration ramps up and down (s).
    pub jerk_time_s: f64,
    /// Each tool's stand-off from the skin while moving (mm).
    pub standoff_mm: f64,
    /// Least one-way network delay (ms).
    pub one_way_ms: f64,
    /// Mean of the exponential jitter added to every datagram (ms).
    pub jitter_ms: f64,
    /// The chance that a datagram is lost, each way (0 to 1).
    pub loss: f64,
    /// The PC's time to answer a document (ms).
    pub pc_ms: f64,
    /// Cycles from an answer to its correction's effect.
    pub delay_cycles: usize,
    /// Each robot's servo lag behind a ramp (ms), robot 1 then 2.
    pub servo_lag_ms: [f64; 2],
    /// The error of the slave's lag as the cell identified it (ms).
    pub lag_identification_error_ms: f64,
    /// Each robot's first structural mode (Hz).
    pub sway_hz: [f64; 2],
    /// Its damping ratio.
    pub sway_damping: f64,
    /// Each controller's clock rate error (ppm).
    pub clock_ppm: [f64; 2],
    /// The seed of the clocks' phases and the jitter.
    pub seed: u64,
}

impl Default for FollowSpec {
    /// The paper's test as Tandem runs it, with these assumptions (no KUKA
    /// figures are published for any of them):
    /// - 100 mm/s and 1000 mm/s^2 (the twin's LIN acceleration), the
    ///   acceleration ramped over 50 ms; 20 mm stand-off;
    /// - the network 0.1 ms one way, no added jitter, nothing lost, the PC
    ///   0.06 ms (the median `tandem bench rsi` measured);
    /// - a correction takes effect 2 cycles on (`rsi::SimConfig`'s);
    /// - servo lags 5 and 6 ms (two robots never match), the slave's
    ///   identified within 0.3 ms;
    /// - first structural modes 8.0 and 7.2 Hz, damping ratio 0.05 (large
    ///   serial robots with a heavy end effector have their first mode at
    ///   5-15 Hz and little damping; the 10 % spread stands for two arm
    ///   poses and loads);
    /// - quartz clocks +20 and -20 ppm.
    fn default() -> Self {
        FollowSpec {
            mode: FollowMode::Rsi,
            cycle: Cycle::Ms4,
            length_mm: 1000.0,
            speed_mm_s: 100.0,
            accel_mm_s2: 1000.0,
            jerk_time_s: 0.05,
            standoff_mm: 20.0,
            one_way_ms: 0.1,
            jitter_ms: 0.0,
            loss: 0.0,
            pc_ms: 0.06,
            delay_cycles: 2,
            servo_lag_ms: [5.0, 6.0],
            lag_identification_error_ms: 0.3,
            sway_hz: [8.0, 7.2],
            sway_damping: 0.05,
            clock_ppm: [20.0, -20.0],
            seed: 2016,
        }
    }
}

/// What the experiment measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FollowReport {
    /// How the slave was moved.
    pub mode: FollowMode,
    /// The RSI cycle (ms).
    pub cycle_ms: u64,
    /// The move's length (mm) and speed (mm/s).
    pub length_mm: f64,
    /// The path speed (mm/s).
    pub speed_mm_s: f64,
    /// The added jitter's mean (ms).
    pub jitter_ms: f64,
    /// The chance of a datagram lost.
    pub loss: f64,
    /// The hole the move passes (mm from it along the panel).
    pub hole: String,
    /// The follow error: the slave's true tool point from where it stood
    /// relative to the master's true tool frame at rest (mm).
    pub follow_error_mm: MeanMax,
    /// The same for the tool axis's direction (degrees).
    pub follow_error_deg: MeanMax,
    /// The part of the follow error the motion adds (mm): the slave's true
    /// tool point from where it would be, standing, at the pose the
    /// corrector wants for the master's actual joints (delays, jitter,
    /// servo lag, sway).
    pub dynamic_error_mm: MeanMax,
    /// When the largest dynamic error was, from the master's start (s).
    pub dynamic_worst_s: f64,
    /// The part the robots' kinematic errors along the path add (mm): the
    /// standing relation there against the one at rest, the same for any
    /// way of coordinating them.
    pub static_error_mm: MeanMax,
    /// Whether the robots' identified models were used.
    pub identified: bool,
    /// The absolute coaxiality during the move: the slave's true axis from
    /// the master's true tool point (mm).
    pub coaxiality_mm: MeanMax,
    /// The coaxiality at rest before the move (mm).
    pub rest_coaxiality_mm: f64,
    /// Scored samples (every 2 ms from the master's start to 0.3 s after
    /// its end).
    pub samples: usize,
    /// The master's programmed move (s).
    pub move_s: f64,
    /// Late answers each controller counted, robot 1 then 2.
    pub late: [u64; 2],
    /// The corrector's counts (RSI mode).
    #[serde(skip)]
    pub follow: Option<FollowStats>,
    /// Why corrected motion stopped early, if it did.
    pub stopped: Option<String>,
}

/// How far before the start both robots come from (mm), in steps.
const PRELOAD_MM: f64 = 20.0;
const PRELOAD_STEPS: u32 = 20;
/// Scoring interval (s).
const SAMPLE_S: f64 = 0.002;
/// Physics step (s).
const STEP_S: f64 = 0.000_25;
/// RSI runs this long before the master starts (s): the clocks are mapped.
const LEAD_IN_S: f64 = 0.2;
/// Scored after the master's end (s).
const SETTLE_S: f64 = 0.3;

/// One joint set of a robot's servo: position and velocity, and the fine
/// interpolator's two set-points.
#[derive(Debug, Clone)]
struct Servo {
    q: [f64; 6],
    qd: [f64; 6],
    from: [f64; 6],
    to: [f64; 6],
    since_s: f64,
    cycle_s: f64,
    omega: f64,
}

impl Servo {
    fn new(q: [f64; 6], lag_s: f64, cycle_s: f64) -> Servo {
        Servo {
            q,
            qd: [0.0; 6],
            from: q,
            to: q,
            since_s: 0.0,
            cycle_s,
            // A critically damped loop lags a ramp by 2 / omega.
            omega: 2.0 / lag_s.max(1e-4),
        }
    }

    /// A new set-point at `t`: the command moves to it over one cycle.
    fn set_point(&mut self, t: f64, q: [f64; 6]) {
        let now = self.command(t);
        self.from = now;
        self.to = q;
        self.since_s = t;
    }

    fn command(&self, t: f64) -> [f64; 6] {
        let s = ((t - self.since_s) / self.cycle_s).clamp(0.0, 1.0);
        let mut c = self.from;
        for (ci, ti) in c.iter_mut().zip(self.to) {
            *ci += (ti - *ci) * s;
        }
        c
    }

    fn step(&mut self, t: f64, dt: f64) {
        let c = self.command(t);
        let w = self.omega;
        for ((q, qd), c) in self.q.iter_mut().zip(self.qd.iter_mut()).zip(c) {
            let acc = w * w * (c - *q) - 2.0 * w * *qd;
            *qd += acc * dt;
            *q += *qd * dt;
        }
    }
}

/// The tool point's sway behind the flange's acceleration (mm, world).
#[derive(Debug, Clone)]
struct Sway {
    x: Vector3<f64>,
    v: Vector3<f64>,
    omega: f64,
    zeta: f64,
    last: [Vector3<f64>; 2],
    steps: u32,
}

impl Sway {
    fn new(hz: f64, zeta: f64, p: Vector3<f64>) -> Sway {
        Sway {
            x: Vector3::zeros(),
            v: Vector3::zeros(),
            omega: std::f64::consts::TAU * hz,
            zeta,
            last: [p, p],
            steps: 0,
        }
    }

    fn step(&mut self, p: Vector3<f64>, dt: f64) {
        let accel = if self.steps >= 2 {
            (p - self.last[1] * 2.0 + self.last[0]) / (dt * dt)
        } else {
            Vector3::zeros()
        };
        self.steps = self.steps.saturating_add(1);
        self.last = [self.last[1], p];
        let w = self.omega;
        let a = -accel - self.x * (w * w) - self.v * (2.0 * self.zeta * w);
        self.v += a * dt;
        self.x += self.v * dt;
    }
}

/// One controller in the experiment.
struct Controller {
    rsi: RsiRobotSim,
    servo: Servo,
    sway: Sway,
    model: RobotModel,
    /// The last joint set-point (the IK's continuity).
    set_point: [f64; 6],
    phase_s: f64,
    rate: f64,
    ticks: u64,
}

impl Controller {
    fn tick_time(&self, k: u64) -> f64 {
        self.phase_s + k as f64 * self.rsi.config().cycle.duration().as_secs_f64() * self.rate
    }

    /// What the encoders read `ahead_s` after the servo's last step (the
    /// physics runs on a fixed grid; a tick falls between two steps).
    fn measured(&self, ahead_s: f64) -> (Kuka, [f64; 6]) {
        let mut q = self.servo.q;
        for (qi, v) in q.iter_mut().zip(self.servo.qd) {
            *qi += v * ahead_s;
        }
        (Kuka::from_isometry(&self.model.forward(&q)), q)
    }

    /// The joints for a flange pose in the base: the nominal model's
    /// solution nearest the last set-point.
    fn joints_for(&self, flange_in_base: &Isometry3<f64>) -> Result<[f64; 6], SimError> {
        let last = self.set_point;
        self.model
            .inverse(flange_in_base)
            .into_iter()
            .filter(|s| s.within_limits)
            .map(|s| s.joints_deg)
            .min_by(|a, b| distance2(a, &last).total_cmp(&distance2(b, &last)))
            .ok_or_else(|| SimError::Unreachable {
                reason: format!(
                    "a set-point of the follow move at {:?} mm",
                    flange_in_base.translation.vector.as_slice()
                ),
            })
    }
}

fn distance2(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// What happens next on the shared clock.
#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Event {
    /// Controller `k` ticks for the `n`-th time.
    Tick(usize, u64),
    /// A document from controller `k` reaches the PC.
    ToPc(usize, Vec<u8>),
    /// An answer reaches controller `k`.
    ToRobot(usize, Vec<u8>),
}

fn ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// The master's path: from `start` along `direction`, jerk-limited.
struct Path {
    start: Isometry3<f64>,
    direction: Vector3<f64>,
    profile: Profile,
    jerk_time_s: f64,
}

impl Path {
    /// The flange in the base `t` seconds after the start: the trapezoid's
    /// position averaged over the last `jerk_time_s` (its acceleration
    /// then ramps linearly), Simpson's rule on 8 intervals (exact here to
    /// far below a micrometre).
    fn at(&self, t: f64) -> Isometry3<f64> {
        let tj = self.jerk_time_s;
        let s = if tj > 0.0 {
            let n = 8;
            let h = tj / n as f64;
            let mut sum = 0.0;
            for i in 0..=n {
                let w = if i == 0 || i == n {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                sum += w * self.profile.at(t - tj + i as f64 * h).0;
            }
            sum * h / 3.0 / tj
        } else {
            self.profile.at(t).0
        };
        Isometry3::from_parts(
            Translation3::from(self.start.translation.vector + self.direction * s),
            self.start.rotation,
        )
    }

    fn duration(&self) -> f64 {
        self.profile.duration() + self.jerk_time_s
    }
}

fn bad(field: &str, problem: impl Into<String>) -> SimError {
    SimError::InvalidSpec {
        field: field.into(),
        problem: problem.into(),
    }
}

/// The test's move in the twin's cell ([`follow_move`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FollowMove {
    /// The hole it passes (its id).
    pub hole: String,
    /// Both robots' rail positions (mm), robot 1's first.
    pub e1_mm: [f64; 2],
    /// Both robots' joints at the hole as planned (deg): the arm
    /// configurations to keep.
    pub joints_deg: [[f64; 6]; 2],
    /// The master's flange in its base at the move's start.
    pub start: Isometry3<f64>,
    /// The move's direction in the master's base (a unit vector, the
    /// world's Y: along the panel).
    pub direction: Vector3<f64>,
    /// The slave's base from the master's at the rail positions.
    pub base2_from_base1: Isometry3<f64>,
    /// The tools' length (mm).
    pub tool_length_mm: f64,
    /// The slave's tool point beyond the master's (mm): the hole's stack and
    /// both stand-offs.
    pub gap_mm: f64,
}

/// The test's move in `geometry` (which must hold the calibration the cell
/// made): both robots at the production hole of robot 1's side nearest the
/// panel's middle (planned as for drilling, backed off by the stand-off),
/// the master's start half the length back along the panel.
///
/// # Errors
/// [`SimError::InvalidSpec`] for unusable settings or a geometry without a
/// calibration.
pub fn follow_move(
    twin: &Twin,
    geometry: &CellGeometry,
    spec: &FollowSpec,
) -> Result<FollowMove, SimError> {
    check(spec)?;
    let program = twin.program(usize::MAX);
    let production: Vec<_> = program
        .holes
        .iter()
        .filter(|h| !h.reference && h.side == RobotId::One)
        .collect();
    let n = production.len().max(1) as f64;
    let centre = production
        .iter()
        .fold(Vector3::zeros(), |acc, h| acc + h.position.coords)
        / n;
    let hole = production
        .iter()
        .min_by(|a, b| {
            (a.position.coords - centre)
                .norm()
                .total_cmp(&(b.position.coords - centre).norm())
        })
        .ok_or_else(|| bad("panel", "no production hole on robot 1's side"))?;
    let one = Program {
        source: "follow test".into(),
        holes: vec![(*hole).clone()],
    };
    let planned = plan(&one, geometry, &PlanOptions::default())
        .map_err(|e| bad("follow hole", e.to_string()))?;
    let step = planned
        .steps
        .first()
        .ok_or_else(|| bad("follow hole", "the plan is empty"))?;
    let e1 = step.e1_mm;
    let base2_from_base1 = geometry
        .base2_from_base1(e1[0], e1[1])
        .map_err(|e| bad("geometry base1_from_base2", e.to_string()))?;
    let world_from_base1 = geometry.world_from_base(0, e1[0]);
    let direction = world_from_base1
        .rotation
        .inverse_transform_vector(&Vector3::y());
    let at_hole = backed_off(&step.master_flange_in_base, spec.standoff_mm);
    let start = Isometry3::from_parts(
        Translation3::from(at_hole.translation.vector - direction * (spec.length_mm / 2.0)),
        at_hole.rotation,
    );
    Ok(FollowMove {
        hole: hole.id.clone(),
        e1_mm: e1,
        joints_deg: step.joints_deg,
        start,
        direction,
        base2_from_base1,
        tool_length_mm: geometry.end_effector.tool_length_mm,
        gap_mm: hole.stack_mm + 2.0 * spec.standoff_mm,
    })
}

/// Runs the test on `twin` in `geometry` (which must hold the calibration
/// the cell made): both robots to the start of [`follow_move`], then the
/// move.
///
/// # Errors
/// [`SimError::InvalidSpec`] for unusable settings or a geometry without a
/// calibration; [`SimError::Unreachable`] when the move leaves a robot's reach.
pub fn run(
    twin: &mut Twin,
    geometry: &CellGeometry,
    spec: &FollowSpec,
) -> Result<FollowReport, SimError> {
    let FollowMove {
        hole,
        e1_mm: e1,
        joints_deg,
        start,
        direction,
        base2_from_base1,
        tool_length_mm,
        gap_mm,
    } = follow_move(twin, geometry, spec)?;
    let profile = Profile::new(spec.length_mm, spec.speed_mm_s, spec.accel_mm_s2)
        .map_err(|e| bad("follow move", e.to_string()))?;
    let path = Path {
        start,
        direction,
        profile,
        jerk_time_s: spec.jerk_time_s,
    };
    let mut follow_config =
        FollowConfig::new(base2_from_base1, tool_length_mm, gap_mm, Some(start));
    let cycle_s = spec.cycle.duration().as_secs_f64();
    follow_config.slave_cycle = spec.cycle;
    follow_config.slave_delay_cycles = spec.delay_cycles as u32;
    follow_config.slave_lead_s =
        cycle_s + (spec.servo_lag_ms[1] + spec.lag_identification_error_ms) / 1000.0;
    follow_config.one_way_s = spec.one_way_ms / 1000.0;
    follow_config.clock_window = (1.0 / cycle_s).round() as u32;
    let identified = geometry.identified_models.iter().all(Option::is_some);
    if identified {
        follow_config.identified = Some(geometry.clone());
    }
    let follow = Follow::new(follow_config).map_err(|e| bad("follow", e.to_string()))?;

    // Both robots to their start, standing: the master at the path's start,
    // the slave where the corrector puts it for the master standing there.
    let nominal_ik = |model: &RobotModel, pose: &Isometry3<f64>, near: &[f64; 6]| {
        model
            .inverse(pose)
            .into_iter()
            .filter(|s| s.within_limits)
            .map(|s| s.joints_deg)
            .min_by(|a, b| distance2(a, near).total_cmp(&distance2(b, near)))
    };
    let unreachable = |what: &str| SimError::Unreachable {
        reason: format!("{what} of the follow move"),
    };
    let model = twin.robots[0].nominal.clone();
    let q_master =
        nominal_ik(&model, &start, &joints_deg[0]).ok_or_else(|| unreachable("robot 1's start"))?;
    let slave_for = |follow: &Follow, q_master: &[f64; 6], near: &[f64; 6]| {
        let doc = RobotDoc {
            r_ist: Some(Kuka::from_isometry(&model.forward(q_master))),
            ai_pos: Some(*q_master),
            ..RobotDoc::default()
        };
        let master = follow.master_flange(&doc)?;
        follow.slave_command(&follow.slave_target_in_slave_base(&master), Some(near))
    };
    let slave_start = slave_for(&follow, &q_master, &joints_deg[1])
        .ok_or_else(|| unreachable("robot 2's start"))?;
    let mut follow = {
        let mut c = follow.config().clone();
        c.slave_origin_in_slave_base = Some(slave_start);
        Follow::new(c).map_err(|e| bad("follow", e.to_string()))?
    };
    let pre = Isometry3::from_parts(
        Translation3::from(start.translation.vector - direction * PRELOAD_MM),
        start.rotation,
    );
    let q_pre_master =
        nominal_ik(&model, &pre, &q_master).ok_or_else(|| unreachable("robot 1's approach"))?;
    let q_pre_slave = slave_for(&follow, &q_pre_master, &joints_deg[1])
        .and_then(|p| nominal_ik(&twin.robots[1].nominal, &p, &joints_deg[1]))
        .ok_or_else(|| unreachable("robot 2's approach"))?;
    let pre_starts = [q_pre_master, q_pre_slave];
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0xF0_11_0E);
    let starts = [start, slave_start];
    let mut controllers = Vec::new();
    for k in 0..2 {
        let model = twin.robots[k].nominal.clone();
        let q = nominal_ik(&model, &starts[k], &joints_deg[k]).ok_or_else(|| {
            unreachable(if k == 0 {
                "robot 1's start"
            } else {
                "robot 2's start"
            })
        })?;
        // Arrive from a little before the start along the path, as a cell
        // does before a coordinated move: every gearbox then bears on the
        // flank the move drives it on.
        twin.robots[k].move_e1(e1[k])?;
        twin.robots[k].move_joints(pre_starts[k])?;
        for i in 1..=PRELOAD_STEPS {
            let s = f64::from(i) / f64::from(PRELOAD_STEPS);
            let mut qi = pre_starts[k];
            for (x, (a, b)) in qi.iter_mut().zip(pre_starts[k].iter().zip(&q)) {
                *x = a + (b - a) * s;
            }
            twin.robots[k].servo_to(qi)?;
        }
        let mode = if k == 1 && spec.mode == FollowMode::Rsi {
            Mode::Absolute
        } else {
            Mode::Relative
        };
        let rsi = RsiRobotSim::new(SimConfig {
            cycle: spec.cycle,
            delay_cycles: spec.delay_cycles,
            mode,
            start_pose: Kuka::from_isometry(&starts[k]),
            start_axes: q,
            first_ipoc: rng.random_range(1_000..1_000_000_000u64) / 4 * 4,
            ..SimConfig::default()
        })
        .map_err(|e| bad("RSI", e.to_string()))?;
        let p = (twin.robots[k].world_from_base() * model.forward(&q))
            .translation
            .vector;
        controllers.push(Controller {
            rsi,
            servo: Servo::new(q, spec.servo_lag_ms[k] / 1000.0, cycle_s),
            sway: Sway::new(spec.sway_hz[k], spec.sway_damping, p),
            model,
            set_point: q,
            phase_s: rng.random_range(0.0..cycle_s),
            rate: 1.0 + spec.clock_ppm[k] * 1e-6,
            ticks: 0,
        });
    }
    let true_tools = |twin: &Twin, sways: [Vector3<f64>; 2]| -> [Isometry3<f64>; 2] {
        [0, 1].map(|k| {
            let f = twin.robots[k].flange_in_world();
            let swayed = Isometry3::from_parts(
                Translation3::from(f.translation.vector + sways[k]),
                f.rotation,
            );
            swayed * twin.flange_from_true_tool()
        })
    };
    let rest = true_tools(twin, [Vector3::zeros(); 2]);
    let rest_relation = rest[0].inverse() * rest[1];
    let rest_coaxiality_mm = coaxiality(&rest[0], &rest[1]).0;

    // When each robot's motion starts (master's clock for the master).
    let master_start_s = LEAD_IN_S;
    let open_loop_start = |rng: &mut ChaCha8Rng, c: &Controller| -> f64 {
        let latency = 0.001 + 0.001 * rng.sample::<f64, _>(Exp1);
        let arrive = master_start_s + latency;
        // The first tick after the command arrives.
        let k = ((arrive - c.phase_s) / (cycle_s * c.rate)).ceil().max(0.0);
        c.tick_time(k as u64)
    };
    let starts_s = match spec.mode {
        FollowMode::Rsi => [
            controllers[0].tick_time(
                ((master_start_s - controllers[0].phase_s) / cycle_s)
                    .ceil()
                    .max(0.0) as u64,
            ),
            f64::INFINITY,
        ],
        FollowMode::OpenLoop => [
            open_loop_start(&mut rng, &controllers[0]),
            open_loop_start(&mut rng, &controllers[1]),
        ],
    };
    let end_s = starts_s[0] + path.duration() + SETTLE_S;

    let mut queue: BinaryHeap<Reverse<(u64, u64, Event)>> = BinaryHeap::new();
    let mut seq = 0u64;
    let mut push = |queue: &mut BinaryHeap<_>, t: f64, e: Event| {
        seq += 1;
        queue.push(Reverse((ns(t), seq, e)));
    };
    for (k, c) in controllers.iter().enumerate() {
        push(&mut queue, c.tick_time(0), Event::Tick(k, 0));
    }
    let jitter = |rng: &mut ChaCha8Rng| -> f64 {
        if spec.jitter_ms > 0.0 {
            spec.jitter_ms / 1000.0 * rng.sample::<f64, _>(Exp1)
        } else {
            0.0
        }
    };
    let lost = |rng: &mut ChaCha8Rng| spec.loss > 0.0 && rng.random::<f64>() < spec.loss;
    let one_way_s = spec.one_way_ms / 1000.0;
    let pc_s = spec.pc_ms / 1000.0;
    let mut buf = vec![0u8; 4096];
    let mut doc = RobotDoc::default();
    let mut answer = Answer {
        sen_type: Label::new("Tandem").unwrap_or_default(),
        ..Answer::default()
    };
    let mut physics_s = 0.0f64;
    let mut next_sample_s = starts_s[0];
    let mut errors_mm = Vec::new();
    let mut errors_deg = Vec::new();
    let mut dynamic_mm = Vec::new();
    let mut sample_s = Vec::new();
    let mut static_mm = Vec::new();
    let slave_model = twin.robots[1].nominal.clone();
    let mut coax = Vec::new();
    let mut stopped = None;
    while let Some(Reverse((t_ns, _, event))) = queue.pop() {
        let t = t_ns as f64 / 1e9;
        if t > end_s {
            break;
        }
        // The physics up to the event, scoring on the way.
        while physics_s + STEP_S <= t {
            physics_s += STEP_S;
            for c in controllers.iter_mut() {
                c.servo.step(physics_s, STEP_S);
            }
            for (k, c) in controllers.iter_mut().enumerate() {
                let p = (twin.robots[k].world_from_base() * c.model.forward(&c.servo.q))
                    .translation
                    .vector;
                c.sway.step(p, STEP_S);
            }
            if physics_s >= next_sample_s {
                next_sample_s += SAMPLE_S;
                for (k, c) in controllers.iter().enumerate() {
                    twin.robots[k].servo_to(c.servo.q)?;
                }
                let tools = true_tools(twin, [controllers[0].sway.x, controllers[1].sway.x]);
                let relation = tools[0].inverse() * tools[1];
                // Where the slave's tool would be were it, standing, where
                // the corrector wants it for the master's actual joints.
                let q_master = controllers[0].servo.q;
                let ideal = slave_for(&follow, &q_master, &controllers[1].set_point)
                    .and_then(|pose| nominal_ik(&slave_model, &pose, &controllers[1].set_point))
                    .ok_or_else(|| unreachable("robot 2's ideal pose"))?;
                let tool = twin.flange_from_true_tool();
                let still = (twin.robots[0].flange_in_world_at(&q_master) * tool).inverse()
                    * (twin.robots[1].flange_in_world_at(&ideal) * tool);
                let off = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
                    (a.translation.vector - b.translation.vector).norm()
                };
                errors_mm.push(off(&relation, &rest_relation));
                dynamic_mm.push(off(&relation, &still));
                sample_s.push(physics_s - starts_s[0]);
                static_mm.push(off(&still, &rest_relation));
                let axis = |r: &Isometry3<f64>| r.rotation * Vector3::x();
                errors_deg.push(axis(&relation).angle(&axis(&rest_relation)).to_degrees());
                coax.push(coaxiality(&tools[0], &tools[1]).0);
            }
        }
        match event {
            Event::Tick(k, n) => {
                if n > 0
                    && let Err(stop) = controllers[k].rsi.end_cycle()
                {
                    stopped = Some(format!(
                        "robot {} at {:.2} s into the move: {stop}",
                        k + 1,
                        t - starts_s[0]
                    ));
                    break;
                }
                if k == 0 || spec.mode == FollowMode::OpenLoop {
                    let since = t - starts_s[k];
                    let master_pose = path.at(since);
                    let pose = if k == 0 {
                        master_pose
                    } else {
                        // The master's path mapped as the corrector maps
                        // a pose, pre-compensated with identified models.
                        let q = nominal_ik(&model, &master_pose, &controllers[0].set_point)
                            .ok_or_else(|| unreachable("robot 1's path"))?;
                        slave_for(&follow, &q, &controllers[1].set_point)
                            .ok_or_else(|| unreachable("robot 2's path"))?
                    };
                    controllers[k]
                        .rsi
                        .set_programmed(Kuka::from_isometry(&pose));
                }
                let c = &mut controllers[k];
                c.rsi.set_measured(Some(c.measured(t - physics_s)));
                let len = c
                    .rsi
                    .next_document(&mut buf)
                    .map_err(|e| bad("RSI document", e.to_string()))?;
                let set_point = c.rsi.pose().to_isometry();
                let q = c.joints_for(&set_point)?;
                c.set_point = q;
                c.servo.set_point(t, q);
                c.ticks = n + 1;
                let bytes = buf[..len].to_vec();
                let next = c.tick_time(n + 1);
                push(&mut queue, next, Event::Tick(k, n + 1));
                if !lost(&mut rng) {
                    let arrive = t + one_way_s + jitter(&mut rng);
                    push(&mut queue, arrive, Event::ToPc(k, bytes));
                }
            }
            Event::ToPc(k, bytes) => {
                doc.decode(&bytes)
                    .map_err(|e| bad("RSI document", e.to_string()))?;
                let mut correction = Correction::default();
                if k == 0 {
                    follow.master_document(t, &doc);
                } else if spec.mode == FollowMode::Rsi {
                    follow.slave_correction(t, &doc, &mut correction);
                }
                answer.ipoc = doc.ipoc;
                answer.rkorr = Some(correction.rkorr);
                let len = answer
                    .encode(&mut buf)
                    .map_err(|e| bad("RSI answer", e.to_string()))?;
                if !lost(&mut rng) {
                    let arrive = t + pc_s + one_way_s + jitter(&mut rng);
                    push(&mut queue, arrive, Event::ToRobot(k, buf[..len].to_vec()));
                }
            }
            Event::ToRobot(k, bytes) => {
                let _ = controllers[k].rsi.receive(&bytes);
            }
        }
    }
    Ok(FollowReport {
        mode: spec.mode,
        cycle_ms: spec.cycle.ms(),
        length_mm: spec.length_mm,
        speed_mm_s: spec.speed_mm_s,
        jitter_ms: spec.jitter_ms,
        loss: spec.loss,
        hole,
        follow_error_mm: MeanMax::of_or_none(errors_mm.iter().copied()),
        follow_error_deg: MeanMax::of_or_none(errors_deg.iter().copied()),
        dynamic_error_mm: MeanMax::of_or_none(dynamic_mm.iter().copied()),
        dynamic_worst_s: dynamic_mm
            .iter()
            .zip(&sample_s)
            .max_by(|a, b| a.0.total_cmp(b.0))
            .map_or(f64::NAN, |(_, t)| *t),
        static_error_mm: MeanMax::of_or_none(static_mm.iter().copied()),
        identified,
        coaxiality_mm: MeanMax::of_or_none(coax.iter().copied()),
        rest_coaxiality_mm,
        samples: errors_mm.len(),
        move_s: path.duration(),
        late: [
            controllers[0].rsi.stats().late,
            controllers[1].rsi.stats().late,
        ],
        follow: (spec.mode == FollowMode::Rsi).then(|| follow.stats()),
        stopped,
    })
}

/// The first unusable setting.
fn check(spec: &FollowSpec) -> Result<(), SimError> {
    let positive = [
        ("length_mm", spec.length_mm),
        ("speed_mm_s", spec.speed_mm_s),
        ("accel_mm_s2", spec.accel_mm_s2),
        ("servo_lag_ms robot 1", spec.servo_lag_ms[0]),
        ("servo_lag_ms robot 2", spec.servo_lag_ms[1]),
        ("sway_hz robot 1", spec.sway_hz[0]),
        ("sway_hz robot 2", spec.sway_hz[1]),
    ];
    for (name, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(bad(name, format!("{v} is not a positive number")));
        }
    }
    let not_negative = [
        ("jerk_time_s", spec.jerk_time_s),
        ("standoff_mm", spec.standoff_mm),
        ("one_way_ms", spec.one_way_ms),
        ("jitter_ms", spec.jitter_ms),
        ("pc_ms", spec.pc_ms),
        ("sway_damping", spec.sway_damping),
    ];
    for (name, v) in not_negative {
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad(name, format!("{v} is not a number >= 0")));
        }
    }
    for (name, v) in [
        (
            "lag_identification_error_ms",
            spec.lag_identification_error_ms,
        ),
        ("clock_ppm robot 1", spec.clock_ppm[0]),
        ("clock_ppm robot 2", spec.clock_ppm[1]),
    ] {
        if !v.is_finite() || v.abs() > 1000.0 {
            return Err(bad(name, format!("{v} is not a number within +-1000")));
        }
    }
    if spec.length_mm > 3000.0 {
        return Err(bad("length_mm", "at most 3000 mm (the arm's reach)"));
    }
    if !(1..=rsi::robot_sim::MAX_DELAY_CYCLES).contains(&spec.delay_cycles) {
        return Err(bad(
            "delay_cycles",
            format!(
                "{} is not within 1..={}",
                spec.delay_cycles,
                rsi::robot_sim::MAX_DELAY_CYCLES
            ),
        ));
    }
    Ok(())
}
