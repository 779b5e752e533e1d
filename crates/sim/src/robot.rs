//! A simulated KUKA robot on its rail, and the simulator's error type.
//!
//! This module owns [`SimRobot`]: the `nominal` [`RobotModel`] the controller
//! believes, and a `truth` model that the simulated world obeys, made from the
//! nominal one by an [`ErrorModel`]:
//!
//! - the OPW lengths `a1`, `a2`, `c1`, `c2`, `c3`, `c4` (not the lateral
//!   offset `b`) and the zero offsets of A2..A6 are perturbed by seeded
//!   draws (each of standard deviation sigma; see [`ErrorModel`]). A1's zero and the base frame are **not** perturbed, so the
//!   paper's base-frame construction (base plane, circle of A1, mounting hole
//!   at A1 = 0) recovers the true base frame exactly;
//! - the rail is not straight: the true base at E1 sags vertically and waves
//!   laterally (smoothly, with amplitude `rail_straightness_mm`) and tilts with
//!   the rail's tangent; the controller believes a straight rail;
//! - every arrival at a new pose (a move that changes the joints or the rail
//!   position) lands off it by fresh repeatability noise, held while the
//!   robot stands: a robot at rest holds its pose, its scatter is between
//!   arrivals ([`SimRobot::flange_in_world`] reads it);
//! - the true joints are the commanded ones plus each gearbox's lost motion
//!   on the side the joint last approached from, a play operator ([`Backlash`]), and the
//!   joints' deflection under gravity and the clamp force ([`Compliance`],
//!   the clamp force set by [`SimRobot::set_tool_load`]);
//! - the true carriage position is the commanded E1 plus the rack and
//!   pinion's cyclic and scale errors ([`RailDrive`]) and the rail's thermal
//!   growth at the twin's clock ([`Thermal`], [`SimRobot::set_time_s`]).
//!
//! Moves return their duration in seconds (from [`kin::motion`]) divided by
//! [`SimRobot::speed_factor`]; the simulator never sleeps. Everything is
//! deterministic under the seed given to [`SimRobot::new`].
//!
//! Cartesian moves ([`SimRobot::move_ptp`], [`SimRobot::move_lin`]) use the
//! nominal model's inverse kinematics, as the controller does, and take an
//! optional arm configuration (KUKA Status and Turn, [`ArmConfig`]): with one,
//! the robot goes to exactly the solution of that configuration or refuses;
//! without one, a PTP takes the solution nearest the current joints and a
//! LIN keeps the current Status. A LIN is followed along the line in steps
//! of at most [`LIN_STEP_MM`] / [`LIN_STEP_DEG`]: it is refused when the
//! joints on the line would leave their limits or change the Status (pass a
//! shoulder, elbow or wrist singularity); its duration is
//! [`kin::motion::linear_duration`] under [`LinLimits`]. Joint speeds on the
//! line (which grow without bound near a singularity) are not checked.
//!
//! It also owns [`SimError`], the error type of the whole `sim` crate.
//!
//! It does not own the kinematics (in [`kin::opw`]), the choice of a rail
//! position for a target (in [`kin::rail`]), the physics and figures of the
//! non-kinematic error sources (in [`crate::errors`]), joint-space
//! interpolation, the links' own bending, the arm's thermal drift, dynamics
//! (path deviation while moving) or collisions.

use kin::RobotModel;
use kin::config::ArmConfig;
use kin::motion::{JointMove, MotionError, linear_duration, rail_duration};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::errors::{Backlash, Compliance, GRAVITY_M_S2, RailDrive, Thermal};

/// Why a simulated operation was refused. Shared by every module of the crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A commanded joint value is outside the robot's software limits.
    #[error("A{joint} = {value_deg} deg is outside its limits [{min_deg}, {max_deg}] deg")]
    JointOutOfLimits {
        /// The axis number, 1-based (1 = A1 ... 6 = A6).
        joint: usize,
        /// The commanded value (degrees).
        value_deg: f64,
        /// The lower software limit (degrees).
        min_deg: f64,
        /// The upper software limit (degrees).
        max_deg: f64,
    },
    /// A commanded rail position is outside the rail's travel.
    #[error("E1 = {value_mm} mm is outside the rail's travel [{min_mm}, {max_mm}] mm")]
    RailOutOfLimits {
        /// The commanded value (mm).
        value_mm: f64,
        /// The lower travel limit (mm).
        min_mm: f64,
        /// The upper travel limit (mm).
        max_mm: f64,
    },
    /// No inverse-kinematics solution within the joint limits reaches a pose
    /// (in the arm configuration asked for, if one was).
    #[error("pose unreachable: {reason}")]
    Unreachable {
        /// Why (for example "no solution within the joint limits at E1 = 1200 mm").
        reason: String,
    },
    /// A LIN move cannot go along its line in one arm configuration within
    /// the joint limits, or does not end in the configuration asked for.
    #[error("LIN move refused: {reason}")]
    LinPath {
        /// Why, with where on the line (for example "the Status changes from
        /// 2 to 6 at 41 % of the line: it passes a singularity").
        reason: String,
    },
    /// A sensor reading is outside the sensor's measuring range or field of view.
    #[error("{sensor}: {value_mm} mm is outside its range [{min_mm}, {max_mm}] mm")]
    SensorOutOfRange {
        /// The sensor (for example "laser 2" or "line scanner").
        sensor: String,
        /// The true value the sensor would have to read (mm).
        value_mm: f64,
        /// The lower end of the range (mm).
        min_mm: f64,
        /// The upper end of the range (mm).
        max_mm: f64,
    },
    /// A sensor's beam meets no surface of the panel section, or the feature
    /// it looks for faces away from it.
    #[error("{sensor}: {reason}")]
    NothingSeen {
        /// The sensor (for example "laser 2" or "line scanner").
        sensor: String,
        /// What it did not see.
        reason: String,
    },
    /// No hole of the panel has this id.
    #[error("no hole with id {id:?}")]
    UnknownHole {
        /// The id asked for.
        id: String,
    },
    /// An input is NaN or infinite.
    #[error("{what} is not a finite number")]
    NotFinite {
        /// The input.
        what: String,
    },
    /// A specification (panel, sensor layout, error model) is invalid.
    #[error("{field}: {problem}")]
    InvalidSpec {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// A calibration step of a generated session failed (its own
    /// measurements could not be calibrated).
    #[error("{what}: {problem}")]
    Calibration {
        /// The step (for example "robot 1 base frame").
        what: String,
        /// The calibration's error.
        problem: String,
    },
    /// A motion duration could not be computed.
    #[error("motion: {0}")]
    Motion(#[from] MotionError),
}

/// The rotation noise of a flange reading, per axis (rad), per mm of
/// position repeatability sigma: the orientation scatters as much as the
/// position would at a lever of 1 m.
pub const ORIENTATION_NOISE_RAD_PER_MM: f64 = 1.0e-3;

/// How far the true robot differs from its nominal model, and how well it repeats.
///
/// The defaults are tuned by the crate's tests (`tests/robot.rs`), not
/// guessed: with them the absolute position accuracy of the true robot
/// against the nominal model, with its deflection under gravity and its
/// backlash included, is 1-2 mm RMS over random in-limit joint
/// configurations (the paper's figure for the KR 500; median 1.51 mm, 37 of
/// 40 seeds within 1-2 mm), and the ISO 9283 repeatability
/// `RP = mean(l) + 3 S_l` over 30 cycles is about 0.1 mm (`RP ~ 3.62 sigma`
/// for an isotropic normal scatter of per-axis `sigma`). The deflection
/// under gravity and the backlash together are 1.4 mm RMS (the sag alone
/// 1.5-1.7 mm over the reach, downwards), so the kinematic part was tuned down to
/// `link_sigma_mm = 0.20` (0.58 before those sources were modelled) to keep
/// the whole in the paper's band.
///
/// Each group of perturbations (the six lengths; the five zero offsets) is
/// drawn as a vector of length `sigma * sqrt(n)` in a uniformly random
/// direction: every parameter has standard deviation `sigma`, but the total
/// size is the same for every seed, so the accuracy of the simulated robots
/// spreads far less than with independent draws.
///
/// `rail_straightness_mm` is an assumption (no published figure for the
/// cell's rails was found), not a tuned value. The other sources
/// ([`Compliance`], [`Backlash`], [`RailDrive`], [`Thermal`]) say where
/// their figures come from; each is off when `None`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorModel {
    /// Standard deviation of each perturbed OPW length `a1, a2, c1..c4` (mm).
    pub link_sigma_mm: f64,
    /// Standard deviation of each perturbed zero offset, A2..A6 (degrees).
    pub joint_zero_sigma_deg: f64,
    /// Per-axis standard deviation of the flange position from one reading to
    /// the next (mm); the orientation scatters by
    /// [`ORIENTATION_NOISE_RAD_PER_MM`] times this (rad, per axis).
    pub repeatability_sigma_mm: f64,
    /// Amplitude of the true rail's vertical sag and lateral waviness (mm).
    pub rail_straightness_mm: f64,
    /// The joints' deflection under gravity and the clamp force.
    pub compliance: Option<Compliance>,
    /// The gearboxes' lost motion.
    pub backlash: Option<Backlash>,
    /// The rack and pinion's position error along the rail.
    pub rail_drive: Option<RailDrive>,
    /// The rail's thermal growth over the shift.
    pub thermal: Option<Thermal>,
}

impl Default for ErrorModel {
    fn default() -> Self {
        ErrorModel {
            link_sigma_mm: 0.20,
            joint_zero_sigma_deg: 0.01,
            repeatability_sigma_mm: 0.028,
            rail_straightness_mm: 0.5,
            compliance: Some(Compliance::default()),
            backlash: Some(Backlash::default()),
            rail_drive: Some(RailDrive::default()),
            thermal: Some(Thermal::default()),
        }
    }
}

impl ErrorModel {
    /// No error at all: the truth is the nominal model and readings are exact.
    pub fn none() -> Self {
        ErrorModel {
            link_sigma_mm: 0.0,
            joint_zero_sigma_deg: 0.0,
            repeatability_sigma_mm: 0.0,
            rail_straightness_mm: 0.0,
            compliance: None,
            backlash: None,
            rail_drive: None,
            thermal: None,
        }
    }

    /// The default kinematic errors, repeatability and rail straightness
    /// only: the twin before compliance, backlash, the rail drive and
    /// thermal growth were modelled.
    pub fn kinematic_only() -> Self {
        ErrorModel {
            compliance: None,
            backlash: None,
            rail_drive: None,
            thermal: None,
            ..ErrorModel::default()
        }
    }
}

/// KUKA's home position (A1..A6, degrees), where a new [`SimRobot`] starts.
pub const HOME_DEG: [f64; 6] = [0.0, -90.0, 90.0, 0.0, 0.0, 0.0];

/// Largest step of the flange (and of the rail) between the points at which
/// a LIN move is checked (mm).
pub const LIN_STEP_MM: f64 = 5.0;

/// Largest turn of the flange between the points at which a LIN move is
/// checked (degrees).
pub const LIN_STEP_DEG: f64 = 1.0;

/// Most points at which one LIN move is checked (longer lines get coarser steps).
pub const LIN_MAX_STEPS: usize = 2000;

/// The Cartesian limits of a LIN move (the controller's `$VEL.CP`, `$ACC.CP`,
/// `$VEL.ORI1`, `$ACC.ORI1`), at 100 % override.
///
/// The defaults are assumptions, not KUKA data: 0.5 m/s is the KRL program's
/// `LIN_VEL` (`robot/kuka/tandem_cell.dat`); the orientation speed is the KR
/// 500's wrist axis speed (A5, 70.5 deg/s, rounded down); both accelerations
/// reach full speed in 0.5 s, as the model file assumes for the axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinLimits {
    /// Path speed (mm/s).
    pub speed_mm_s: f64,
    /// Path acceleration (mm/s^2).
    pub accel_mm_s2: f64,
    /// Orientation speed (deg/s).
    pub rot_speed_deg_s: f64,
    /// Orientation acceleration (deg/s^2).
    pub rot_accel_deg_s2: f64,
}

impl Default for LinLimits {
    fn default() -> Self {
        LinLimits {
            speed_mm_s: 500.0,
            accel_mm_s2: 1000.0,
            rot_speed_deg_s: 70.0,
            rot_accel_deg_s2: 140.0,
        }
    }
}

/// A simulated robot on its rail.
///
/// Frames: `world_from_rail` places the rail frame (the robot's base frame at
/// `E1 = 0` on a perfectly straight rail) in the world; the base at E1 is
/// `world_from_rail * rail_from_base(E1)`. The controller's belief is
/// [`SimRobot::nominal_world_from_base`] and the nominal model; the simulated
/// world is [`SimRobot::world_from_base`] and the truth model.
#[derive(Debug, Clone)]
pub struct SimRobot {
    /// The model the controller believes (and uses for inverse kinematics).
    pub nominal: RobotModel,
    /// The model the simulated world obeys: the nominal one perturbed.
    pub truth: RobotModel,
    /// The rail frame in the world (mm).
    pub world_from_rail: Isometry3<f64>,
    /// Simulated time runs this many times faster than real time: every move
    /// returns its real duration divided by this factor (1.0 = real time). It
    /// must be finite and positive, or moves return [`SimError::InvalidSpec`].
    pub speed_factor: f64,
    /// The Cartesian limits of LIN moves.
    pub lin: LinLimits,
    /// The error model the truth was made with.
    errors: ErrorModel,
    /// Phase of the rail's lateral waviness (rad), drawn from the seed.
    rail_phase: f64,
    /// Phase of the pinion's cyclic error (rad) and the sign of the rack's
    /// scale error, drawn from the seed.
    rack_phase: f64,
    rack_sign: f64,
    /// The truth with parts of the arm left off, whose flanges are the
    /// shoulder, the elbow and the wrist centre (for the load points).
    arm_points: Box<[RobotModel; 3]>,
    /// Where each joint sits in its lost-motion band (+1, -1 on the flanks
    /// after a move in + or -; 0 before it moved).
    approach: [f64; 6],
    /// The twin's clock (s into the run).
    time_s: f64,
    /// The pressure foot's clamp force (N) and the tool centre point it
    /// acts at, flange frame.
    clamp_force_n: f64,
    flange_from_tcp: Isometry3<f64>,
    joints_deg: [f64; 6],
    e1_mm: f64,
    /// The repeatability scatter of the last arrival: the flange's position
    /// offset (mm) and a small rotation (rad, flange axes).
    arrival: (Vector3<f64>, Vector3<f64>),
    rng: ChaCha8Rng,
}

/// Step of the numerical joint derivatives of the load points (degrees).
const LOAD_STEP_DEG: f64 = 1e-3;

/// Number of lateral waves of the true rail over its travel.
const RAIL_WAVES: f64 = 2.0;

impl SimRobot {
    /// A robot whose truth is `nominal` perturbed by `errors`, drawn from `seed`.
    ///
    /// It starts at [`HOME_DEG`] and at the rail position nearest 0 within
    /// the travel. Sigmas are used as given (a negative one acts like its
    /// magnitude; a NaN one makes the truth NaN, and moves then fail).
    pub fn new(
        nominal: RobotModel,
        world_from_rail: Isometry3<f64>,
        errors: &ErrorModel,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut truth = nominal.clone();
        let links = sphere_draw::<6>(&mut rng, errors.link_sigma_mm);
        let o = &mut truth.opw_mm;
        for (value, d) in [
            &mut o.a1, &mut o.a2, &mut o.c1, &mut o.c2, &mut o.c3, &mut o.c4,
        ]
        .into_iter()
        .zip(links)
        {
            *value += d;
        }
        let zeros = sphere_draw::<5>(&mut rng, errors.joint_zero_sigma_deg);
        for (offset, d) in truth.offsets_deg.iter_mut().skip(1).zip(zeros) {
            *offset += d;
        }
        let rail_phase = rng.random_range(0.0..std::f64::consts::TAU);
        let rack_phase = rng.random_range(0.0..std::f64::consts::TAU);
        let rack_sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let (lo, hi) = rail_travel(&nominal);
        truth.name = format!("{} (simulated truth, seed {seed})", nominal.name);
        let part = |f: fn(&mut kin::model::Opw)| {
            let mut m = truth.clone();
            f(&mut m.opw_mm);
            m
        };
        let arm_points = Box::new([
            part(|o| (o.a2, o.c2, o.c3, o.c4) = (0.0, 0.0, 0.0, 0.0)),
            part(|o| (o.a2, o.c3, o.c4) = (0.0, 0.0, 0.0)),
            part(|o| o.c4 = 0.0),
        ]);
        SimRobot {
            nominal,
            truth,
            world_from_rail,
            speed_factor: 1.0,
            lin: LinLimits::default(),
            errors: *errors,
            rail_phase,
            rack_phase,
            rack_sign,
            arm_points,
            approach: [0.0; 6],
            time_s: 0.0,
            clamp_force_n: 0.0,
            flange_from_tcp: Isometry3::identity(),
            joints_deg: HOME_DEG,
            e1_mm: nearest_zero(lo, hi),
            arrival: (Vector3::zeros(), Vector3::zeros()),
            rng,
        }
    }

    /// Stands the robot at `joints_deg` on the rail at `e1_mm`: when that is
    /// a new pose, it arrives with fresh repeatability scatter (per-axis
    /// sigma `repeatability_sigma_mm` on the position, a rotation of per-axis
    /// sigma [`ORIENTATION_NOISE_RAD_PER_MM`] times that); a move to where
    /// the robot already stands leaves it where it is.
    fn arrive(&mut self, joints_deg: [f64; 6], e1_mm: f64) {
        let moved = joints_deg
            .iter()
            .zip(&self.joints_deg)
            .any(|(a, b)| (a - b).abs() > 1e-9)
            || (e1_mm - self.e1_mm).abs() > 1e-9;
        self.joints_deg = joints_deg;
        self.e1_mm = e1_mm;
        if !moved {
            return;
        }
        let s = self.errors.repeatability_sigma_mm;
        let sr = s * ORIENTATION_NOISE_RAD_PER_MM;
        let mut draw = || -> f64 { self.rng.sample(StandardNormal) };
        let dp = Vector3::new(draw(), draw(), draw()) * s;
        let dr = Vector3::new(draw(), draw(), draw()) * sr;
        self.arrival = (dp, dr);
    }

    /// The error model the truth was made with.
    pub fn errors(&self) -> &ErrorModel {
        &self.errors
    }

    /// The current joints A1..A6 (degrees); always within the limits.
    pub fn joints_deg(&self) -> [f64; 6] {
        self.joints_deg
    }

    /// The current rail position (mm); always within the travel.
    pub fn e1_mm(&self) -> f64 {
        self.e1_mm
    }

    /// The rail's travel `(min, max)` in mm (`(0, 0)` without a rail).
    pub fn rail_travel_mm(&self) -> (f64, f64) {
        rail_travel(&self.nominal)
    }

    /// The true rail's deviation from straight at `e1_mm`, in the rail frame
    /// (mm): a vertical sag `-A sin(pi u)` and a lateral waviness
    /// `A sin(2 pi 2 u + phase)`, `u` the fraction of the travel, `A` the
    /// error model's `rail_straightness_mm`. Zero without a rail.
    pub fn rail_deviation_mm(&self, e1_mm: f64) -> Vector3<f64> {
        self.rail_deviation_and_slope(e1_mm).0
    }

    /// Deviation (mm) and its derivative along E1 (mm/mm), rail frame.
    fn rail_deviation_and_slope(&self, e1_mm: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (lo, hi) = rail_travel(&self.nominal);
        let span = hi - lo;
        let amp = self.errors.rail_straightness_mm;
        if span.is_nan() || span <= 0.0 || amp == 0.0 {
            return (Vector3::zeros(), Vector3::zeros());
        }
        let axis = self.nominal.rail_axis();
        // Vertical: the rail frame's Z, made perpendicular to the axis.
        let z = Vector3::z();
        let mut vertical = z - axis * z.dot(&axis);
        if vertical.norm() < 1e-9 {
            vertical = Vector3::x() - axis * axis.x;
        }
        let vertical = vertical.normalize();
        let lateral = axis.cross(&vertical);
        let u = (e1_mm - lo) / span;
        let pi = std::f64::consts::PI;
        let w = 2.0 * pi * RAIL_WAVES;
        let sag = -amp * (pi * u).sin();
        let sag_slope = -amp * pi * (pi * u).cos() / span;
        let wave = amp * (w * u + self.rail_phase).sin();
        let wave_slope = amp * w * (w * u + self.rail_phase).cos() / span;
        (
            vertical * sag + lateral * wave,
            vertical * sag_slope + lateral * wave_slope,
        )
    }

    /// The true `rail_from_base` at `e1_mm`: the nominal translation along the
    /// axis, plus the rail's deviation, turned with the rail's tangent.
    pub fn true_rail_from_base(&self, e1_mm: f64) -> Isometry3<f64> {
        let axis = self.truth.rail_axis();
        let (dev, slope) = self.rail_deviation_and_slope(e1_mm);
        let tangent = axis + slope;
        let tilt = UnitQuaternion::rotation_between(&axis, &tangent)
            .unwrap_or_else(UnitQuaternion::identity);
        Isometry3::from_parts(
            Translation3::from(axis * (e1_mm + self.carriage_error_mm(e1_mm)) + dev),
            tilt,
        )
    }

    /// How far the carriage truly is from the commanded `e1_mm` along the
    /// rail (mm): the rack and pinion's error plus the rail's thermal growth
    /// at the twin's clock. 0 with both off.
    pub fn carriage_error_mm(&self, e1_mm: f64) -> f64 {
        let drive = self
            .errors
            .rail_drive
            .map_or(0.0, |d| d.error_mm(e1_mm, self.rack_phase, self.rack_sign));
        let thermal = self
            .errors
            .thermal
            .map_or(0.0, |t| t.growth_mm(e1_mm, self.time_s));
        drive + thermal
    }

    /// Sets the twin's clock (s into the run): what the rail's thermal
    /// growth is evaluated at.
    pub fn set_time_s(&mut self, time_s: f64) {
        if time_s.is_finite() {
            self.time_s = time_s;
        }
    }

    /// The twin's clock as this robot last heard it (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The pressure foot pushes back along the tool's X with `force_n`
    /// (N; 0 when unclamped) at the tool centre point `flange_from_tcp`.
    /// A non-finite or negative force counts as 0.
    pub fn set_tool_load(&mut self, force_n: f64, flange_from_tcp: Isometry3<f64>) {
        self.clamp_force_n = if force_n.is_finite() && force_n > 0.0 {
            force_n
        } else {
            0.0
        };
        self.flange_from_tcp = flange_from_tcp;
    }

    /// The clamp force the robot carries now (N).
    pub fn tool_load_n(&self) -> f64 {
        self.clamp_force_n
    }

    /// Where each joint sits in its lost-motion band: +1 after a move in +
    /// longer than the band, -1 after one in -, in between after a shorter
    /// reversal (0 before it moved; see the play operator of the moves).
    pub fn approach_directions(&self) -> [f64; 6] {
        self.approach
    }

    /// The true joints (link side, degrees) for commanded `joints_deg`: plus
    /// the lost motion on the side each joint last approached from, plus the
    /// joints' deflection under gravity and the current clamp force.
    pub fn true_joints_deg(&self, joints_deg: &[f64; 6]) -> [f64; 6] {
        let g = self
            .world_from_base()
            .rotation
            .inverse_transform_vector(&Vector3::new(0.0, 0.0, -GRAVITY_M_S2));
        self.true_joints_with(joints_deg, &self.approach, &g, self.clamp_force_n)
    }

    /// [`SimRobot::true_joints_deg`] for given approach directions, gravity
    /// (m/s^2, base frame) and clamp force (N).
    fn true_joints_with(
        &self,
        joints_deg: &[f64; 6],
        approach: &[f64; 6],
        gravity_in_base: &Vector3<f64>,
        clamp_n: f64,
    ) -> [f64; 6] {
        let mut q = *joints_deg;
        let torques = self
            .errors
            .compliance
            .map(|c| self.load_torques_nm(&c, &q, gravity_in_base, clamp_n));
        if let Some(b) = &self.errors.backlash {
            let zero = [0.0; 6];
            for (qi, o) in q
                .iter_mut()
                .zip(b.offsets_deg(approach, torques.as_ref().unwrap_or(&zero)))
            {
                *qi += o;
            }
        }
        if let (Some(c), Some(tau)) = (&self.errors.compliance, torques) {
            for ((qi, t), k) in q.iter_mut().zip(tau).zip(c.stiffness_nm_per_rad) {
                if k.is_finite() && k > 0.0 && t.is_finite() {
                    *qi += (t / k).to_degrees();
                }
            }
        }
        q
    }

    /// The load points in the base frame (mm): upper arm, forearm, wrist
    /// and end-effector centres of mass, and the tool centre point.
    fn load_points(&self, c: &Compliance, q: &[f64; 6]) -> [Vector3<f64>; 5] {
        let [shoulder, elbow, wrist] = &*self.arm_points;
        let at = |m: &RobotModel| m.forward(q).translation.vector;
        let (s, e, w) = (at(shoulder), at(elbow), at(wrist));
        let flange = self.truth.forward(q);
        let com = flange * nalgebra::Point3::new(c.end_effector_com_mm, 0.0, 0.0);
        let tcp = flange * nalgebra::Point3::from(self.flange_from_tcp.translation.vector);
        [
            (s + e) / 2.0,
            e + (w - e) * c.forearm_com_fraction,
            w,
            com.coords,
            tcp.coords,
        ]
    }

    /// Each joint's static load torque (Nm) at joints `q`, by virtual work
    /// (`tau_j = sum F . dp/dq_j` over the masses' weights and the clamp
    /// force at the tool centre point, A2's gravity part less the
    /// counterbalance), as far as the compliance's switches apply them.
    fn load_torques_nm(
        &self,
        c: &Compliance,
        q: &[f64; 6],
        gravity_in_base: &Vector3<f64>,
        clamp_n: f64,
    ) -> [f64; 6] {
        let mut out = [0.0; 6];
        if !(c.gravity || (c.clamp_force && clamp_n > 0.0)) {
            return out;
        }
        let masses = [c.upper_arm_kg, c.forearm_kg, c.wrist_kg, c.end_effector_kg];
        let tool_x = (self.truth.forward(q) * self.flange_from_tcp).rotation * Vector3::x();
        let p0 = self.load_points(c, q);
        // mm per degree to m per rad.
        let scale = 1e-3 / LOAD_STEP_DEG.to_radians();
        let mut gravity = [0.0; 6];
        let mut tcp_per_rad = [Vector3::zeros(); 6];
        for j in 0..6 {
            let mut qh = *q;
            qh[j] += LOAD_STEP_DEG;
            let ph = self.load_points(c, &qh);
            gravity[j] = masses
                .iter()
                .zip(ph.iter().zip(&p0))
                .map(|(m, (a, b))| m * gravity_in_base.dot(&(a - b)) * scale)
                .sum();
            if j == 1 {
                gravity[j] *= 1.0 - c.counterbalance;
            }
            tcp_per_rad[j] = (ph[4] - p0[4]) * scale;
        }
        let contact = if c.clamp_force && clamp_n > 0.0 {
            foot_contact_force(c, &tcp_per_rad, &tool_x, clamp_n)
        } else {
            Vector3::zeros()
        };
        for (j, o) in out.iter_mut().enumerate() {
            let g = if c.gravity { gravity[j] } else { 0.0 };
            *o = g + contact.dot(&tcp_per_rad[j]);
        }
        out
    }

    /// Where each joint sits in its lost-motion band after the joints went
    /// from `from` to `to`: a play (hysteresis) operator. The output stays
    /// put while the input crosses the band, so a reversal smaller than the
    /// band moves the joint's place in it and not the link; a longer move
    /// ends on the far flank (+1 after a move in +, -1 after one in -). A
    /// joint that did not move keeps its place. Without backlash, the side
    /// last moved towards.
    fn approach_after(&self, approach: &[f64; 6], from: &[f64; 6], to: &[f64; 6]) -> [f64; 6] {
        let mut out = *approach;
        for (i, ((o, a), b)) in out.iter_mut().zip(from).zip(to).enumerate() {
            let d = b - a;
            if d.abs() <= 1e-12 {
                continue;
            }
            let half_deg = self
                .errors
                .backlash
                .map_or(0.0, |bl| bl.lost_motion_arcmin[i] / 60.0 / 2.0);
            *o = if half_deg > 0.0 {
                (*o + d / half_deg).clamp(-1.0, 1.0)
            } else {
                d.signum()
            };
        }
        out
    }

    /// The true base frame in the world at the current E1.
    pub fn world_from_base(&self) -> Isometry3<f64> {
        self.world_from_rail * self.true_rail_from_base(self.e1_mm)
    }

    /// The base frame the controller believes at the current E1 (straight rail).
    pub fn nominal_world_from_base(&self) -> Isometry3<f64> {
        self.nominal_world_from_base_at(self.e1_mm)
    }

    /// The base frame the controller believes at `e1_mm` (straight rail).
    pub fn nominal_world_from_base_at(&self, e1_mm: f64) -> Isometry3<f64> {
        self.world_from_rail * self.nominal.rail_from_base(e1_mm)
    }

    /// The true flange pose in the world, without noise.
    pub fn flange_in_world_exact(&self) -> Isometry3<f64> {
        self.world_from_base() * self.truth.forward(&self.true_joints_deg(&self.joints_deg))
    }

    /// The true flange pose in the world where the robot stands: the exact
    /// pose plus the last arrival's repeatability scatter (the same for every
    /// reading until the robot moves again).
    pub fn flange_in_world(&self) -> Isometry3<f64> {
        self.scattered(self.flange_in_world_exact())
    }

    /// The true flange pose in the world were the joints at `joints_deg`
    /// now (the same play, load and arrival scatter as where the robot
    /// stands): for comparing a pose the robot passes with where it is.
    pub fn flange_in_world_at(&self, joints_deg: &[f64; 6]) -> Isometry3<f64> {
        self.scattered(
            self.world_from_base() * self.truth.forward(&self.true_joints_deg(joints_deg)),
        )
    }

    /// `exact` with the last arrival's scatter.
    fn scattered(&self, exact: Isometry3<f64>) -> Isometry3<f64> {
        let (dp, dr) = self.arrival;
        let rotation = exact.rotation * UnitQuaternion::from_scaled_axis(dr);
        Isometry3::from_parts(Translation3::from(exact.translation.vector + dp), rotation)
    }

    /// The flange pose the controller believes (nominal model, straight rail).
    pub fn nominal_flange_in_world(&self) -> Isometry3<f64> {
        self.nominal_world_from_base() * self.nominal.forward(&self.joints_deg)
    }

    /// Checks joints against the software limits: the first bad one is named.
    pub fn check_joints(&self, joints_deg: &[f64; 6]) -> Result<(), SimError> {
        for (i, (q, [lo, hi])) in joints_deg.iter().zip(&self.nominal.limits_deg).enumerate() {
            if !(*q >= *lo - 1e-9 && *q <= *hi + 1e-9) {
                return Err(SimError::JointOutOfLimits {
                    joint: i + 1,
                    value_deg: *q,
                    min_deg: *lo,
                    max_deg: *hi,
                });
            }
        }
        Ok(())
    }

    /// Checks a rail position against the travel.
    pub fn check_e1(&self, e1_mm: f64) -> Result<(), SimError> {
        let (lo, hi) = rail_travel(&self.nominal);
        if e1_mm >= lo - 1e-9 && e1_mm <= hi + 1e-9 {
            Ok(())
        } else {
            Err(SimError::RailOutOfLimits {
                value_mm: e1_mm,
                min_mm: lo,
                max_mm: hi,
            })
        }
    }

    fn check_speed_factor(&self) -> Result<f64, SimError> {
        let f = self.speed_factor;
        if f.is_finite() && f > 0.0 {
            Ok(f)
        } else {
            Err(SimError::InvalidSpec {
                field: "speed_factor".into(),
                problem: format!("{f} must be finite and greater than zero"),
            })
        }
    }

    /// Real duration (s) of a synchronised PTP move from the current joints.
    fn joint_time(&self, joints_deg: &[f64; 6]) -> Result<f64, SimError> {
        let m = JointMove::new(
            &self.joints_deg,
            joints_deg,
            &self.nominal.speed_deg_s,
            &self.nominal.accel_deg_s2,
            1.0,
        )?;
        Ok(m.duration())
    }

    /// Real duration (s) of a rail move from the current E1.
    fn rail_time(&self, e1_mm: f64) -> Result<f64, SimError> {
        let d = e1_mm - self.e1_mm;
        if d == 0.0 {
            return Ok(0.0);
        }
        match self.nominal.rail {
            Some(r) => Ok(rail_duration(d, r.speed_mm_s, r.accel_mm_s2)?),
            None => Ok(0.0),
        }
    }

    /// Moves the joints (PTP) to `joints_deg`; returns the duration (s).
    ///
    /// # Errors
    /// [`SimError::JointOutOfLimits`] naming the first joint outside its
    /// limits (NaN counts as outside); [`SimError::InvalidSpec`] for a bad
    /// `speed_factor`; [`SimError::Motion`] if the model's limits are bad. The
    /// robot does not move on an error.
    pub fn move_joints(&mut self, joints_deg: [f64; 6]) -> Result<f64, SimError> {
        self.check_joints(&joints_deg)?;
        let f = self.check_speed_factor()?;
        let t = self.joint_time(&joints_deg)? / f;
        self.approach = self.approach_after(&self.approach, &self.joints_deg, &joints_deg);
        self.arrive(joints_deg, self.e1_mm);
        Ok(t)
    }

    /// Sets the joints to `joints_deg` as the servo moves them within a
    /// motion (one interpolation step of a path, not an arrival): the
    /// gearboxes' play follows the direction of motion, and no fresh
    /// repeatability scatter is drawn (the last arrival's stays), so a path
    /// followed in small steps is as smooth as the joints are. The caller
    /// models the servo; the twin's coordinated-motion experiment
    /// ([`crate::follow`]) does.
    ///
    /// # Errors
    /// [`SimError::JointOutOfLimits`] naming the first joint outside its
    /// limits; the robot does not move.
    pub fn servo_to(&mut self, joints_deg: [f64; 6]) -> Result<(), SimError> {
        self.check_joints(&joints_deg)?;
        self.approach = self.approach_after(&self.approach, &self.joints_deg, &joints_deg);
        self.joints_deg = joints_deg;
        Ok(())
    }

    /// Moves the rail to `e1_mm`; returns the duration (s).
    ///
    /// # Errors
    /// [`SimError::RailOutOfLimits`] outside the travel (NaN counts as
    /// outside); [`SimError::InvalidSpec`] for a bad `speed_factor`. The robot
    /// does not move on an error.
    pub fn move_e1(&mut self, e1_mm: f64) -> Result<f64, SimError> {
        self.check_e1(e1_mm)?;
        let f = self.check_speed_factor()?;
        let t = self.rail_time(e1_mm)? / f;
        self.arrive(self.joints_deg, e1_mm);
        Ok(t)
    }

    /// Moves the flange to `flange_in_world` as a real controller would: with
    /// the NOMINAL model's inverse kinematics and the straight rail it
    /// believes in, at rail position `e1_mm` (or the current one), choosing
    /// the in-limit solution closest to the current joints (Euclidean in
    /// degrees). Returns the duration (s): the longer of the joint and the
    /// rail move, which run together. The same as [`SimRobot::move_ptp`]
    /// without a configuration.
    ///
    /// # Errors
    /// [`SimError::NotFinite`] for a non-finite pose; [`SimError::RailOutOfLimits`];
    /// [`SimError::Unreachable`] when no in-limit solution reaches the pose;
    /// [`SimError::InvalidSpec`] for a bad `speed_factor`. The robot does not
    /// move on an error.
    pub fn move_to(
        &mut self,
        flange_in_world: &Isometry3<f64>,
        e1_mm: Option<f64>,
    ) -> Result<f64, SimError> {
        self.move_ptp(flange_in_world, e1_mm, None)
    }

    /// A PTP move of the flange to `flange_in_world` at rail position `e1_mm`
    /// (or the current one), through the nominal model and the straight rail:
    /// with `config`, to the in-limit solution of that arm configuration
    /// ([`RobotModel::select_in_config`]; at a singularity, where several
    /// match, the one nearest the current joints); without, to the in-limit
    /// solution nearest the current joints. Returns the duration (s): the
    /// longer of the synchronised joint move and the rail move.
    ///
    /// # Errors
    /// As [`SimRobot::move_to`]; [`SimError::Unreachable`] also when no
    /// in-limit solution has the configuration asked for (the robot does not
    /// take another one). The robot does not move on an error.
    pub fn move_ptp(
        &mut self,
        flange_in_world: &Isometry3<f64>,
        e1_mm: Option<f64>,
        config: Option<ArmConfig>,
    ) -> Result<f64, SimError> {
        let (e1, f, flange_in_base) = self.cartesian_target(flange_in_world, e1_mm)?;
        let solutions = self.nominal.inverse(&flange_in_base);
        let within = solutions.iter().filter(|s| s.within_limits).count();
        let best = match config {
            Some(c) => self
                .nominal
                .select_in_config(&solutions, c, &self.joints_deg),
            None => solutions
                .iter()
                .filter(|s| s.within_limits)
                .min_by(|a, b| {
                    self.distance_deg(&a.joints_deg)
                        .total_cmp(&self.distance_deg(&b.joints_deg))
                })
                .copied(),
        };
        let Some(best) = best else {
            let reason = match config {
                _ if solutions.is_empty() => format!("out of reach at E1 = {e1} mm"),
                Some(c) => format!(
                    "no solution in configuration {c} within the joint limits at E1 = {e1} mm \
                     ({within} in other configurations)"
                ),
                None => format!(
                    "{} solution(s) at E1 = {e1} mm, none within the joint limits",
                    solutions.len()
                ),
            };
            return Err(SimError::Unreachable { reason });
        };
        let joints = best.joints_deg;
        let t = self.joint_time(&joints)?.max(self.rail_time(e1)?) / f;
        self.approach = self.approach_after(&self.approach, &self.joints_deg, &joints);
        self.arrive(joints, e1);
        Ok(t)
    }

    /// A LIN move of the flange to `flange_in_world` at rail position `e1_mm`
    /// (or the current one): the flange on the straight line in the world
    /// from where the controller believes it is, its orientation turning
    /// about one axis, the rail moving in proportion. The arm keeps its
    /// Status on the line (`config`'s, which must be the current one, or the
    /// current one); Turn bits follow the axes, and with `config` the line
    /// must end in exactly that configuration. Returns the duration (s): the
    /// longer of [`kin::motion::linear_duration`] under [`SimRobot::lin`] and
    /// the rail move.
    ///
    /// # Errors
    /// As [`SimRobot::move_to`]; [`SimError::LinPath`] when `config`'s Status
    /// is not the current one, when a point of the line is out of reach, when
    /// the joints following the line leave their limits or change the Status,
    /// or when the line ends in another configuration than `config`;
    /// [`SimError::Motion`] for bad [`LinLimits`]. The robot does not move on
    /// an error.
    pub fn move_lin(
        &mut self,
        flange_in_world: &Isometry3<f64>,
        e1_mm: Option<f64>,
        config: Option<ArmConfig>,
    ) -> Result<f64, SimError> {
        let (e1, f, _) = self.cartesian_target(flange_in_world, e1_mm)?;
        let refuse = |reason: String| SimError::LinPath { reason };
        let start_config = self.nominal.arm_config(&self.joints_deg);
        // The Status to keep: the one asked for, if it is the current one.
        let status = config.map_or(start_config.status(), |c| c.status());
        if !self.has_status(&self.joints_deg, status) {
            return Err(refuse(format!(
                "the robot is in {start_config}; a LIN cannot change the Status to {status}"
            )));
        }
        let start = self.nominal_flange_in_world();
        let (p0, p1) = (start.translation.vector, flange_in_world.translation.vector);
        let turn = start.rotation.rotation_to(&flange_in_world.rotation);
        let distance = (p1 - p0).norm();
        let angle = turn.angle().to_degrees();
        let e0 = self.e1_mm;
        let steps = (distance / LIN_STEP_MM)
            .max(angle / LIN_STEP_DEG)
            .max((e1 - e0).abs() / LIN_STEP_MM)
            .ceil()
            .clamp(1.0, LIN_MAX_STEPS as f64) as usize;
        let mut q = self.joints_deg;
        let mut approach = self.approach;
        for k in 1..=steps {
            let s = k as f64 / steps as f64;
            let at = || format!("{:.0} % of the line", s * 100.0);
            let pose = Isometry3::from_parts(
                Translation3::from(p0.lerp(&p1, s)),
                turn.powf(s) * start.rotation,
            );
            let base = self.nominal_world_from_base_at(e0 + (e1 - e0) * s);
            let solutions = self.nominal.inverse(&(base.inverse() * pose));
            // The joints follow the line continuously: the solution nearest
            // the previous point's.
            let distance =
                |j: &[f64; 6]| -> f64 { j.iter().zip(&q).map(|(a, b)| (a - b) * (a - b)).sum() };
            let Some(next) = solutions
                .iter()
                .min_by(|a, b| distance(&a.joints_deg).total_cmp(&distance(&b.joints_deg)))
            else {
                return Err(refuse(format!("out of reach at {}", at())));
            };
            if let Err(e) = self.check_joints(&next.joints_deg) {
                return Err(refuse(format!("at {} {e}", at())));
            }
            if !self.has_status(&next.joints_deg, status) {
                return Err(refuse(format!(
                    "the Status changes from {status} to {} at {}: the line passes a singularity",
                    self.nominal.arm_config(&next.joints_deg).status(),
                    at()
                )));
            }
            approach = self.approach_after(&approach, &q, &next.joints_deg);
            q = next.joints_deg;
        }
        if let Some(c) = config
            && !self.nominal.matches_config(&q, c)
        {
            return Err(refuse(format!(
                "the line ends in {}, not in {c}",
                self.nominal.arm_config(&q)
            )));
        }
        let l = self.lin;
        let t = linear_duration(
            distance,
            angle,
            l.speed_mm_s,
            l.accel_mm_s2,
            l.rot_speed_deg_s,
            l.rot_accel_deg_s2,
        )?
        .max(self.rail_time(e1)?)
            / f;
        self.approach = approach;
        self.arrive(q, e1);
        Ok(t)
    }

    /// Checks a Cartesian target: finite pose, rail position (the current one
    /// when `None`) within the travel, a good speed factor. Returns the rail
    /// position, the speed factor and the target in the nominal base there.
    fn cartesian_target(
        &self,
        flange_in_world: &Isometry3<f64>,
        e1_mm: Option<f64>,
    ) -> Result<(f64, f64, Isometry3<f64>), SimError> {
        let finite = flange_in_world
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite())
            && flange_in_world
                .rotation
                .coords
                .iter()
                .all(|v| v.is_finite());
        if !finite {
            return Err(SimError::NotFinite {
                what: "target flange pose".into(),
            });
        }
        let e1 = e1_mm.unwrap_or(self.e1_mm);
        self.check_e1(e1)?;
        let f = self.check_speed_factor()?;
        let flange_in_base = self.nominal_world_from_base_at(e1).inverse() * flange_in_world;
        Ok((e1, f, flange_in_base))
    }

    /// Squared Euclidean distance (deg^2) of joints from the current ones.
    fn distance_deg(&self, joints_deg: &[f64; 6]) -> f64 {
        joints_deg
            .iter()
            .zip(&self.joints_deg)
            .map(|(a, b)| (a - b) * (a - b))
            .sum()
    }

    /// Whether joints have the Status `status` (within the configuration's
    /// boundary band, [`RobotModel::matches_config`]).
    fn has_status(&self, joints_deg: &[f64; 6], status: u8) -> bool {
        let turn = self.nominal.arm_config(joints_deg).turn();
        ArmConfig::new(status, turn).is_ok_and(|c| self.nominal.matches_config(joints_deg, c))
    }

    /// Absolute position accuracy of the robot arm (mm RMS): the RMS of
    /// `|truth.forward(q') - nominal.forward(q)|` (flange positions in the
    /// base frame) over `samples` joint configurations `q` drawn uniformly
    /// within the limits from `seed`, `q'` the true joints: with the
    /// backlash of a random approach direction per joint and the deflection
    /// under gravity (base Z up), without a clamp force. The rail's errors
    /// are not included. 0 for no samples.
    pub fn absolute_accuracy_mm(&self, samples: usize, seed: u64) -> f64 {
        if samples == 0 {
            return 0.0;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gravity = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
        let mut sum = 0.0;
        for _ in 0..samples {
            let q = random_joints(&self.nominal, &mut rng);
            let approach: [f64; 6] =
                std::array::from_fn(|_| if rng.random::<bool>() { 1.0 } else { -1.0 });
            let q_true = self.true_joints_with(&q, &approach, &gravity, 0.0);
            let d = self.truth.forward(&q_true).translation.vector
                - self.nominal.forward(&q).translation.vector;
            sum += d.norm_squared();
        }
        (sum / samples as f64).sqrt()
    }
}

/// The force the skin pushes the tool centre point with while the foot
/// clamps with `clamp_n` (N, base frame): `clamp_n` back along the tool
/// axis, and the friction across it that keeps the foot from sliding
/// sideways as the robot gives under that push, up to the friction limit
/// ([`Compliance::foot_friction`] times `clamp_n`; beyond it the foot slides
/// and the friction stays at the limit, in the direction that would have
/// held it). `tcp_per_rad` is the tool centre point's motion per radian of
/// each joint (m), the robot's translational compliance there
/// `sum_j dp_j dp_j^T / k_j`.
fn foot_contact_force(
    c: &Compliance,
    tcp_per_rad: &[Vector3<f64>; 6],
    tool_x: &Vector3<f64>,
    clamp_n: f64,
) -> Vector3<f64> {
    let axial = -tool_x * clamp_n;
    let mut compliance = nalgebra::Matrix3::zeros();
    for (d, k) in tcp_per_rad.iter().zip(c.stiffness_nm_per_rad) {
        if k.is_finite() && k > 0.0 {
            compliance += d * d.transpose() / k;
        }
    }
    // Two directions across the tool axis.
    let helper = if tool_x.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = tool_x.cross(&helper).normalize();
    let v = tool_x.cross(&u);
    let across = nalgebra::Matrix3x2::from_columns(&[u, v]);
    // Friction f = across * a with across^T C (axial + across a) = 0.
    let a_matrix = across.transpose() * compliance * across;
    let b = -(across.transpose() * compliance * axial);
    let Some(a) = a_matrix.lu().solve(&b) else {
        return axial;
    };
    let limit = c.foot_friction.max(0.0) * clamp_n;
    let a = if a.norm() > limit && a.norm() > 0.0 {
        a * (limit / a.norm())
    } else {
        a
    };
    axial + across * a
}

/// `N` perturbations, each of standard deviation `sigma`, with the vector's
/// length fixed at `sigma * sqrt(N)` and its direction uniform: normal draws
/// normalised. Every robot made with an error model then has the same total
/// error size and a random direction of it, so the accuracy varies far less
/// from seed to seed than with independent draws, while each parameter
/// still has standard deviation `sigma`.
fn sphere_draw<const N: usize>(rng: &mut ChaCha8Rng, sigma: f64) -> [f64; N] {
    let mut v = [0.0; N];
    for x in v.iter_mut() {
        *x = rng.sample(StandardNormal);
    }
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm > 0.0 && norm.is_finite() {
        let scale = sigma * (N as f64).sqrt() / norm;
        for x in v.iter_mut() {
            *x *= scale;
        }
    }
    v
}

/// Joints drawn uniformly within `model`'s software limits.
pub fn random_joints(model: &RobotModel, rng: &mut ChaCha8Rng) -> [f64; 6] {
    let mut q = [0.0; 6];
    for (qi, [lo, hi]) in q.iter_mut().zip(&model.limits_deg) {
        let u: f64 = rng.random();
        *qi = lo + (hi - lo) * u;
    }
    q
}

/// The point of `[lo, hi]` nearest 0 (0 for a NaN or empty interval; never panics).
fn nearest_zero(lo: f64, hi: f64) -> f64 {
    if lo > 0.0 && lo <= hi {
        lo
    } else if hi < 0.0 && lo <= hi {
        hi
    } else {
        0.0
    }
}

/// `(min, max)` rail travel (mm); `(0, 0)` without a rail.
fn rail_travel(model: &RobotModel) -> (f64, f64) {
    model
        .rail
        .map(|r| (r.min_mm, r.max_mm))
        .unwrap_or((0.0, 0.0))
}
