//! The paper's coincidence test (Fig. 7) run on the twin as a cell would run
//! it: both robots driven to the same 30 points, a first positioning, the
//! trackers measure each robot's error, each robot is positioned a second
//! time corrected by its own measured error (closed loop), and the trackers
//! measure both again (`tandem experiment coincidence`).
//!
//! Everything the controller does here goes through its beliefs: robot 1 is
//! commanded to each point in BASE1 through its nominal model (or its
//! identified one, when the geometry carries it), robot 2 to the same point
//! mapped through the **calibrated** `base1_from_base2`, and each tracker's
//! measurement reaches the robot's base through the **estimated**
//! `tracker_from_base` of the calibration file. Only the scoring uses the
//! twin's truth: the distance between the two true flange points, and
//! the paper's "sum of three axes" `|dx| + |dy| + |dz|` (robot 1's true base
//! axes), beside what the trackers saw.
//!
//! This module owns the test's plan and its figures. It does not own the
//! calibration (the caller runs the twin's tracker session through
//! `calib::session` and builds the geometry from the calibration file), the
//! robots, the trackers or their errors (sibling modules).

use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Serialize;

use calib::calfile::{CalibrationFile, from_rows};
use cell::layout::CellGeometry;

use crate::robot::{HOME_DEG, SimError};
use crate::session::tracker_stations;
use crate::tracker::SimTracker;
use crate::twin::Twin;

/// The paper's coincidence figures after the second positioning (mm, sum of
/// three axes): the largest.
pub const PAPER_MAX_MM: f64 = 0.144;
/// The paper's mean (mm, sum of three axes), see [`PAPER_MAX_MM`].
pub const PAPER_MEAN_MM: f64 = 0.109;

/// Seed offset of the experiment's tracker noise (another stream than the
/// calibration session's, from the same stations).
const TRACKER_NOISE_SEED: u64 = 0xC01C_1DE5;

/// What to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoincidenceSpec {
    /// Cycles at the first and the last point (V01, V30), as the session's
    /// validation measures them; every other point once.
    pub end_cycles: usize,
    /// Whether the second positioning leaves for home first and approaches
    /// the corrected point as the first positioning approached the
    /// commanded one (each joint's lost motion then sits on the same flank
    /// as when the error was measured); otherwise the robot moves straight
    /// from the first position by the correction, a small move on which
    /// joints may change flank.
    pub reapproach: bool,
}

impl Default for CoincidenceSpec {
    fn default() -> Self {
        CoincidenceSpec {
            end_cycles: 5,
            reapproach: true,
        }
    }
}

/// The 30 points of the paper's Table 2 pattern in BASE1 at the calibration
/// station (mm): X = 1955, three columns 50 mm apart in Y, ten rows 50 mm
/// apart in Z, `V01` .. `V30`.
pub fn points_in_base1() -> Vec<(String, Point3)> {
    (0..30usize)
        .map(|k| {
            (
                format!("V{:02}", k + 1),
                Point3::new(
                    1955.0,
                    349.71 - 50.0 * (k / 10) as f64,
                    994.81 - 50.0 * (k % 10) as f64,
                ),
            )
        })
        .collect()
}

/// Each robot's base in its tracker's frame as the calibration file
/// estimated it (robot 1 first).
///
/// # Errors
/// [`SimError::InvalidSpec`] when a robot's record or its `tracker_from_base`
/// is missing or not a rigid transform.
pub fn estimated_tracker_from_base(
    calibration: &CalibrationFile,
) -> Result<[Isometry3<f64>; 2], SimError> {
    let get = |id: u32| -> Result<Isometry3<f64>, SimError> {
        let bad = |problem: String| SimError::InvalidSpec {
            field: format!("calibration robot {id} tracker_from_base"),
            problem,
        };
        let rows = calibration
            .robots
            .iter()
            .find(|r| r.id == id)
            .and_then(|r| r.tracker_from_base.as_ref())
            .ok_or_else(|| bad("missing: the base was not measured".into()))?;
        from_rows(rows).map_err(|e| bad(e.to_string()))
    };
    Ok([get(1)?, get(2)?])
}

/// One positioning of both robots at one point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Positioning {
    /// The true flange points' distance (mm).
    pub distance_mm: f64,
    /// The true `|dx| + |dy| + |dz|` in robot 1's true base axes (mm).
    pub sum_of_axes_mm: f64,
    /// What the trackers saw: both measured points in BASE1 (robot 2's
    /// through the calibrated `base1_from_base2`), `|dx| + |dy| + |dz|` (mm).
    pub measured_sum_of_axes_mm: f64,
    /// The same, as a distance (mm).
    pub measured_distance_mm: f64,
    /// Each robot's true flange point against its commanded point mapped to
    /// the world through its true base (mm): robot 1, robot 2.
    pub robot_error_mm: [f64; 2],
}

/// One cycle at one point: first and second positioning.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointResult {
    /// The point's name (`V01` .. `V30`).
    pub name: String,
    /// The commanded point in BASE1 (mm).
    pub in_base1: [f64; 3],
    /// The first positioning (open loop).
    pub first: Positioning,
    /// The second positioning (each robot corrected once by its measured
    /// error).
    pub second: Positioning,
}

/// A figure's mean and largest value (NaN for none), geom's.
pub use geom::summary::MeanMax;

/// The figures of one positioning over every cycle of every point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// True `|dx| + |dy| + |dz|` (mm): the paper's figure.
    pub sum_of_axes_mm: MeanMax,
    /// True distance (mm).
    pub distance_mm: MeanMax,
    /// As the trackers saw it, `|dx| + |dy| + |dz|` (mm).
    pub measured_sum_of_axes_mm: MeanMax,
    /// As the trackers saw it, distance (mm).
    pub measured_distance_mm: MeanMax,
    /// Robot 1's true error against its commanded point (mm).
    pub robot1_error_mm: MeanMax,
    /// Robot 2's true error against its commanded point (mm).
    pub robot2_error_mm: MeanMax,
}

impl Summary {
    fn of(results: &[PointResult], pick: fn(&PointResult) -> &Positioning) -> Summary {
        let f =
            |g: fn(&Positioning) -> f64| MeanMax::of_or_none(results.iter().map(|r| g(pick(r))));
        Summary {
            sum_of_axes_mm: f(|p| p.sum_of_axes_mm),
            distance_mm: f(|p| p.distance_mm),
            measured_sum_of_axes_mm: f(|p| p.measured_sum_of_axes_mm),
            measured_distance_mm: f(|p| p.measured_distance_mm),
            robot1_error_mm: f(|p| p.robot_error_mm[0]),
            robot2_error_mm: f(|p| p.robot_error_mm[1]),
        }
    }
}

/// The whole test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoincidenceReport {
    /// Every cycle of every point, in the order measured.
    pub results: Vec<PointResult>,
    /// The first positioning over all of them.
    pub first: Summary,
    /// The second positioning over all of them.
    pub second: Summary,
    /// The twin's modelled time the test took (s).
    pub duration_s: f64,
}

/// `|dx| + |dy| + |dz|`.
fn sum_of_axes(d: &Vector3) -> f64 {
    d.x.abs() + d.y.abs() + d.z.abs()
}

/// Runs the coincidence test on `twin`, whose robots the calibration in
/// `geometry` (`base1_from_base2`, the measured rails) and
/// `tracker_from_base` (from the same calibration file,
/// [`estimated_tracker_from_base`]) was made of: both robots at the
/// geometry's calibration station, their flanges commanded to each of
/// [`points_in_base1`] (robot 1's flange X along BASE1's +X, towards the
/// panel; robot 2's opposite), from home each cycle. The
/// twin's clock advances by the moves' modelled durations (the longer of
/// the two robots').
///
/// # Errors
/// [`SimError::InvalidSpec`] when the geometry has no calibration;
/// [`SimError::Unreachable`] (or another move error) when a point cannot be
/// reached.
pub fn run(
    twin: &mut Twin,
    geometry: &CellGeometry,
    tracker_from_base: &[Isometry3<f64>; 2],
    spec: &CoincidenceSpec,
) -> Result<CoincidenceReport, SimError> {
    let e1 = geometry.station_e1_mm;
    let base2_from_base1 =
        geometry
            .base2_from_base1(e1, e1)
            .map_err(|e| SimError::InvalidSpec {
                field: "geometry base1_from_base2".into(),
                problem: e.to_string(),
            })?;
    let base1_from_base2 = base2_from_base1.inverse();
    let start_s = twin.clock_s();
    let mut elapsed: f64 = 0.0;
    for k in 0..2 {
        elapsed = elapsed.max(twin.robots[k].move_e1(e1)?);
    }
    twin.advance_clock(elapsed);
    let mut trackers = tracker_stations(&twin.robots, e1, twin.seed() ^ TRACKER_NOISE_SEED);
    // Robot 1's flange facing +X of BASE1, robot 2's facing back (-X of
    // BASE1). The points are the flange's, as the session's validation
    // drives them: with the end effector's tool centre point at them, both
    // wrists would be too close to their bases to reach them with the tool
    // axis level.
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
    let mut results = Vec::new();
    let points = points_in_base1();
    let last = points.len().saturating_sub(1);
    for (i, (name, p1)) in points.iter().enumerate() {
        let cycles = if i == 0 || i == last {
            spec.end_cycles.max(1)
        } else {
            1
        };
        for _ in 0..cycles {
            // The flange pose each robot is commanded to, in its base.
            let flange_in_base = [
                Isometry3::from_parts(Translation3::from(p1.coords), UnitQuaternion::identity()),
                base2_from_base1 * Isometry3::from_parts(Translation3::from(p1.coords), turn),
            ];
            // Leave and come back, so that each cycle is a fresh approach.
            let mut elapsed: f64 = 0.0;
            for k in 0..2 {
                elapsed = elapsed.max(twin.robots[k].move_joints(HOME_DEG)?);
            }
            twin.advance_clock(elapsed);
            let first = position(twin, geometry, &flange_in_base, &mut trackers)?;
            // Closed loop: each robot's measured error against its commanded
            // point, in its own base through the estimated tracker frame.
            let corrected: [Isometry3<f64>; 2] = [0, 1].map(|k| {
                let seen = tracker_from_base[k].inverse_transform_point(&first.seen_in_tracker[k]);
                let error = seen.coords - flange_in_base[k].translation.vector;
                Isometry3::from_parts(
                    Translation3::from(flange_in_base[k].translation.vector - error),
                    flange_in_base[k].rotation,
                )
            });
            if spec.reapproach {
                let mut elapsed: f64 = 0.0;
                for k in 0..2 {
                    elapsed = elapsed.max(twin.robots[k].move_joints(HOME_DEG)?);
                }
                twin.advance_clock(elapsed);
            }
            let second = position(twin, geometry, &corrected, &mut trackers)?;
            let score = |r: &Reading| -> Positioning {
                let world_from_base1 = twin.robots[0].world_from_base();
                let d = world_from_base1
                    .rotation
                    .inverse_transform_vector(&(r.true_flange[0] - r.true_flange[1]));
                let m1 = tracker_from_base[0].inverse_transform_point(&r.seen_in_tracker[0]);
                let m2 = base1_from_base2
                    * tracker_from_base[1].inverse_transform_point(&r.seen_in_tracker[1]);
                let dm = m1 - m2;
                let commanded = |k: usize| -> Point3 {
                    let w = twin.robots[k].world_from_base() * flange_in_base[k];
                    Point3::from(w.translation.vector)
                };
                Positioning {
                    distance_mm: d.norm(),
                    sum_of_axes_mm: sum_of_axes(&d),
                    measured_sum_of_axes_mm: sum_of_axes(&dm),
                    measured_distance_mm: dm.norm(),
                    robot_error_mm: [
                        (r.true_flange[0] - commanded(0)).norm(),
                        (r.true_flange[1] - commanded(1)).norm(),
                    ],
                }
            };
            results.push(PointResult {
                name: name.clone(),
                in_base1: [p1.x, p1.y, p1.z],
                first: score(&first),
                second: score(&second),
            });
        }
    }
    Ok(CoincidenceReport {
        first: Summary::of(&results, |r| &r.first),
        second: Summary::of(&results, |r| &r.second),
        results,
        duration_s: twin.clock_s() - start_s,
    })
}

/// Both robots' flange points at one instant: the truth and what the
/// trackers saw.
struct Reading {
    /// The true flange points in the world (one draw of each robot's
    /// repeatability).
    true_flange: [Point3; 2],
    /// The same points measured, each in its own tracker's frame.
    seen_in_tracker: [Point3; 2],
}

/// Commands each robot's flange to `flange_in_base` (in its own base at
/// its rail position) as the cell would (the joints through the geometry's
/// model of the robot, the pose pre-compensated when it has an identified
/// model), then reads and measures both flange points (a target on each
/// flange's axis at the flange face).
fn position(
    twin: &mut Twin,
    geometry: &CellGeometry,
    flange_in_base: &[Isometry3<f64>; 2],
    trackers: &mut [SimTracker; 2],
) -> Result<Reading, SimError> {
    let mut elapsed: f64 = 0.0;
    for (k, flange_in_base) in flange_in_base.iter().enumerate() {
        let near = twin.robots[k].joints_deg();
        let e1 = twin.robots[k].e1_mm();
        let commanded = geometry
            .command_in_base(k, flange_in_base, Some(&near))
            .ok_or_else(|| SimError::Unreachable {
                reason: format!(
                    "robot {}: no joint solution within the limits for a coincidence point",
                    k + 1
                ),
            })?;
        let config = geometry.model.arm_config(&commanded.joints_deg);
        let world = twin.robots[k].nominal_world_from_base_at(e1) * commanded.flange_in_base;
        elapsed = elapsed.max(twin.move_robot(k, &world, e1, false, Some(config))?);
    }
    twin.advance_clock(elapsed);
    let true_flange =
        [0, 1].map(|k| Point3::from(twin.robots[k].flange_in_world().translation.vector));
    let [t1, t2] = trackers;
    let seen_in_tracker = [t1.measure(&true_flange[0]), t2.measure(&true_flange[1])];
    Ok(Reading {
        true_flange,
        seen_in_tracker,
    })
}
