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
//! - every reading of the flange pose ([`SimRobot::flange_in_world`]) adds
//!   fresh repeatability noise.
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
//! position for a target (in [`kin::rail`]), joint-space interpolation, gravity
//! deflection, backlash, thermal drift or collisions.

use kin::RobotModel;
use kin::config::ArmConfig;
use kin::motion::{JointMove, MotionError, linear_duration, rail_duration};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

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
/// against the nominal model is 1-2 mm RMS over random in-limit joint
/// configurations (the paper's figure for the KR 500), and the ISO 9283
/// repeatability `RP = mean(l) + 3 S_l` over 30 cycles is about 0.1 mm
/// (`RP ~ 3.62 sigma` for an isotropic normal scatter of per-axis `sigma`).
///
/// Each group of perturbations (the six lengths; the five zero offsets) is
/// drawn as a vector of length `sigma * sqrt(n)` in a uniformly random
/// direction: every parameter has standard deviation `sigma`, but the total
/// size is the same for every seed, so the accuracy of the simulated robots
/// spreads far less than with independent draws (median 1.47 mm, 94 % of
/// seeds within 1-2 mm, against about 65 % with independent normal draws of
/// the same sigmas).
///
/// `rail_straightness_mm` is an assumption (no published figure for the
/// cell's rails was found), not a tuned value.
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
}

impl Default for ErrorModel {
    fn default() -> Self {
        ErrorModel {
            link_sigma_mm: 0.58,
            joint_zero_sigma_deg: 0.01,
            repeatability_sigma_mm: 0.028,
            rail_straightness_mm: 0.5,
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
    joints_deg: [f64; 6],
    e1_mm: f64,
    rng: ChaCha8Rng,
}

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
        let (lo, hi) = rail_travel(&nominal);
        truth.name = format!("{} (simulated truth, seed {seed})", nominal.name);
        SimRobot {
            nominal,
            truth,
            world_from_rail,
            speed_factor: 1.0,
            lin: LinLimits::default(),
            errors: *errors,
            rail_phase,
            joints_deg: HOME_DEG,
            e1_mm: nearest_zero(lo, hi),
            rng,
        }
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
        Isometry3::from_parts(Translation3::from(axis * e1_mm + dev), tilt)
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
        self.world_from_base() * self.truth.forward(&self.joints_deg)
    }

    /// The true flange pose in the world as one reading finds it: the exact
    /// pose plus fresh repeatability noise (per-axis sigma
    /// `repeatability_sigma_mm` on the position; a small rotation of per-axis
    /// sigma [`ORIENTATION_NOISE_RAD_PER_MM`] times that, about the flange's
    /// axes).
    pub fn flange_in_world(&mut self) -> Isometry3<f64> {
        let exact = self.flange_in_world_exact();
        let s = self.errors.repeatability_sigma_mm;
        let sr = s * ORIENTATION_NOISE_RAD_PER_MM;
        let mut draw = || -> f64 { self.rng.sample(StandardNormal) };
        let dp = Vector3::new(draw(), draw(), draw()) * s;
        let dr = Vector3::new(draw(), draw(), draw()) * sr;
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
        self.joints_deg = joints_deg;
        Ok(t)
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
        self.e1_mm = e1_mm;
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
        self.joints_deg = joints;
        self.e1_mm = e1;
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
        self.joints_deg = q;
        self.e1_mm = e1;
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
    /// `|truth.forward(q) - nominal.forward(q)|` (flange positions in the
    /// base frame) over `samples` joint configurations drawn uniformly within
    /// the limits from `seed`. The rail's straightness is not included. 0 for
    /// no samples.
    pub fn absolute_accuracy_mm(&self, samples: usize, seed: u64) -> f64 {
        if samples == 0 {
            return 0.0;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sum = 0.0;
        for _ in 0..samples {
            let q = random_joints(&self.nominal, &mut rng);
            let d = self.truth.forward(&q).translation.vector
                - self.nominal.forward(&q).translation.vector;
            sum += d.norm_squared();
        }
        (sum / samples as f64).sqrt()
    }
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
