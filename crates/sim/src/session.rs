//! The tracker session generator: the files a calibrator would measure on the
//! twin, and the ground truth beside them (`tandem sim tracker-session`).
//!
//! The cell (world frame: X across the panel from robot 1 to robot 2, Y along
//! the rails, Z up): robot 1's rail along +Y from the origin; robot 2's rail on
//! the other side, about 4 m away, turned 180 deg, so that at mid-rail the two
//! robots face each other as in the source paper (base1_from_base2 about a
//! 180 deg turn about Z, 3984 mm along X). Both are at E1 = 15 m for the
//! session. Each side has its own tracker station (the panel is between them).
//!
//! Files (names as `calib::session` reads them; points in mm):
//! - `robotN_plane.csv`: points on robot N's base mounting plate (tracker N's frame);
//! - `robotN_circle.csv`: a flange target while only A1 turns over 120 deg;
//! - `robotN_xpoint.csv`: the flange mounting hole with A1 = A4 = A6 = 0 (Y = 0),
//!   4 shots, every axis approaching from either side in turn;
//! - `robotN_rail.csv`: a carriage target at E1 = 0 .. 30 m (tracker N's frame);
//! - `common1.csv`, `common2.csv`: 12 common nests spread over 4 x 3 x 1.8 m
//!   around the panel, measured from both stations, each in its own tracker's
//!   frame (the calibrator maps them through the base frames it estimates,
//!   so the base frames' error reaches the pair, as on a real cell);
//! - `validate1.csv`, `validate2.csv`: both robots driven to 30 common
//!   points (the paper's Table 2 pattern) with one closed-loop correction from
//!   the tracker, V01 and V30 in 5 cycles each, each in its tracker's frame;
//! - `truth.json`: `base1_from_base2`, `tracker_from_base1`, `tracker_from_base2`
//!   (4x4 row-major, each tracker's own frame), `rail1_direction_in_base1`,
//!   `rail2_direction_in_base2`, the world frames, and the robots' accuracy.
//!
//! The robots' truth models carry their kinematic errors (1-2 mm absolute
//! accuracy) and repeatability noise; the trackers carry the AT500's MPE noise.
//! This module owns the measuring plan; the parts are in the sibling modules.

use std::fmt::Write as _;
use std::path::Path;

use calib::calfile::rows;
use calib::instrument::TrackerModel;
use cell::layout::CellGeometry;
use geom::{Point3, Vector3};
use kin::RobotModel;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde_json::json;

use crate::robot::{ErrorModel, SimError, SimRobot};
use crate::tracker::SimTracker;

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSpec {
    /// Seed of everything random.
    pub seed: u64,
    /// Rail position of both robots during the session (mm).
    pub station_e1_mm: f64,
    /// Each robot's rail frame in the world (the cell's nominal layout; the
    /// twin's robots add their errors to it).
    pub world_from_rail: [Isometry3<f64>; 2],
    /// A1 sweep of the circle measurement (degrees).
    pub circle_arc_deg: f64,
    /// Points on the A1 circle.
    pub circle_points: usize,
    /// Robot errors.
    pub errors: ErrorModel,
}

impl SessionSpec {
    /// The session of a cell with this geometry: its rails and calibration
    /// station, the twin's default robot errors, a 120 deg A1 circle of 13
    /// points.
    pub fn for_cell(geometry: &CellGeometry, seed: u64) -> SessionSpec {
        SessionSpec {
            seed,
            station_e1_mm: geometry.station_e1_mm,
            world_from_rail: geometry.world_from_rail,
            circle_arc_deg: 120.0,
            circle_points: 13,
            errors: ErrorModel::default(),
        }
    }

    /// The twin's two robots of this session: the cell's rails with the
    /// robots' errors drawn from the seed.
    pub fn robots(&self, model: &RobotModel) -> [SimRobot; 2] {
        let [w1, w2] = self.world_from_rail;
        [
            SimRobot::new(model.clone(), w1, &self.errors, self.seed ^ 0x1111),
            SimRobot::new(model.clone(), w2, &self.errors, self.seed ^ 0x2222),
        ]
    }
}

/// The ground truth of a generated session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionTruth {
    /// Maps BASE2 coordinates to BASE1 (bases at the session's E1).
    pub base1_from_base2: Isometry3<f64>,
    /// Robot 1's base in tracker 1's frame.
    pub tracker_from_base1: Isometry3<f64>,
    /// Robot 2's base in tracker 2's frame.
    pub tracker_from_base2: Isometry3<f64>,
    /// Absolute accuracy of each simulated robot (mm RMS).
    pub accuracy_mm: [f64; 2],
}

/// Tracker station 1 in robot 1's nominal base frame at the calibration
/// station: 3.2 m behind the rail, 2.5 m back along it, 1.45 m up, turned
/// 0.52 rad about Z. Station 2 likewise from robot 2's base. Each side has
/// its own station (the panel is between them); they move with the cell.
pub(crate) fn tracker_stations(
    robots: &[SimRobot; 2],
    station_e1_mm: f64,
    seed: u64,
) -> [SimTracker; 2] {
    let offsets = [
        ((-3200.0, -2500.0, 1450.0), 0.52),
        ((-3116.4, -2611.2, 1375.7), 0.535),
    ];
    let mut k = 0u64;
    [0usize, 1].map(|r| {
        let ((x, y, z), yaw) = offsets[r];
        let base = robots[r].nominal_world_from_base_at(station_e1_mm);
        // Levelled: the station's Z is the world's, whatever the base's tilt.
        let origin = base * Point3::new(x, y, z);
        let heading = (base.rotation * Vector3::x())
            .y
            .atan2((base.rotation * Vector3::x()).x);
        k += 1;
        SimTracker::new(
            Isometry3::from_parts(
                Translation3::from(origin.coords),
                UnitQuaternion::from_euler_angles(0.0, 0.0, heading + yaw),
            ),
            TrackerModel::at500(),
            seed ^ (0x3333 * k),
        )
    })
}

fn csv(header: &str, points: &[(String, Point3)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "// {header}");
    let _ = writeln!(s, "name,x,y,z");
    for (n, p) in points {
        let _ = writeln!(s, "{n},{:.4},{:.4},{:.4}", p.x, p.y, p.z);
    }
    s
}

/// The twelve common nests (BASE1 coordinates at the session's station):
/// the well-spread set of the calibration benchmark, 4 x 3 x 1.8 m.
pub fn common_points_in_base1() -> Vec<Point3> {
    calib::montecarlo::spread_points()
}

/// Generates a session into memory: file name and text, plus the truth.
pub fn generate(spec: &SessionSpec) -> Result<(Vec<(String, String)>, SessionTruth), SimError> {
    let model = RobotModel::kr500_r2830().map_err(|e| SimError::InvalidSpec {
        field: "robot model".into(),
        problem: e.to_string(),
    })?;
    let mut robots = spec.robots(&model);
    generate_with(spec, &mut robots)
}

/// Generates a session measured on the given robots (the twin's own, so that
/// the calibration is of the robots that then drill).
pub fn generate_with(
    spec: &SessionSpec,
    robots: &mut [SimRobot; 2],
) -> Result<(Vec<(String, String)>, SessionTruth), SimError> {
    for r in robots.iter_mut() {
        r.move_e1(spec.station_e1_mm)?;
    }
    let [mut t1, mut t2] = tracker_stations(robots, spec.station_e1_mm, spec.seed);
    let [r1, r2] = robots;
    r1.speed_factor = 1.0;
    r2.speed_factor = 1.0;
    let mut files: Vec<(String, String)> = Vec::new();

    // Rails first (each robot travels its whole rail), then the bases at the station.
    for (n, robot, tracker) in [(1, &mut *r1, &mut t1), (2, &mut *r2, &mut t2)] {
        let mut pts = Vec::new();
        let (lo, hi) = robot.rail_travel_mm();
        for k in 0..=12 {
            let e1 = lo + (hi - lo) * k as f64 / 12.0;
            robot.move_e1(e1)?;
            let target = robot.world_from_base() * Point3::new(0.0, 0.0, 1200.0);
            pts.push((
                format!("Rail{n}::E1_{:05}", e1.round() as i64),
                tracker.measure(&target),
            ));
        }
        files.push((
            format!("robot{n}_rail.csv"),
            csv(
                &format!("robot {n} carriage target over the rail, tracker station {n}"),
                &pts,
            ),
        ));
        robot.move_e1(spec.station_e1_mm)?;
    }

    for (n, robot, tracker) in [(1, &mut *r1, &mut t1), (2, &mut *r2, &mut t2)] {
        let world_from_base = robot.world_from_base();
        // Base plate: 12 points on rings of 650 and 900 mm.
        let plane: Vec<(String, Point3)> = (0..12)
            .map(|i| {
                let a = (i as f64 * 30.0 + 7.0).to_radians();
                let r = if i % 2 == 0 { 650.0 } else { 900.0 };
                let p = world_from_base * Point3::new(r * a.cos(), r * a.sin(), 0.0);
                (
                    format!("Robot{n}::Plane::P{:02}", i + 1),
                    tracker.measure(&p),
                )
            })
            .collect();
        files.push((
            format!("robot{n}_plane.csv"),
            csv(
                &format!("robot {n} base mounting plane, tracker station {n}"),
                &plane,
            ),
        ));
        // A1 circle: arm out, wrist down; a target 150 mm off the flange centre.
        let arm = [0.0, -60.0, 75.0, 0.0, 60.0, 0.0];
        let target_in_flange = Point3::new(0.0, 150.0, 0.0);
        let mut circle = Vec::new();
        for k in 0..spec.circle_points.max(3) {
            let a1 = -spec.circle_arc_deg / 2.0
                + spec.circle_arc_deg * k as f64 / (spec.circle_points.max(3) - 1) as f64;
            robot.move_joints([a1, arm[1], arm[2], arm[3], arm[4], arm[5]])?;
            let p = robot.flange_in_world() * target_in_flange;
            circle.push((format!("Robot{n}::A1::C{:02}", k + 1), tracker.measure(&p)));
        }
        files.push((
            format!("robot{n}_circle.csv"),
            csv(
                &format!("robot {n} flange target, A1 turned alone"),
                &circle,
            ),
        ));
        // Mounting hole on the flange's Z axis, with A1 = A4 = A6 = 0: Y = 0.
        // Four shots, each axis approaching from above and from below in
        // turn (2 deg past the pose first), so that the gearboxes' lost
        // motion, whose side depends on the approach, averages out of the
        // mean point instead of turning the base's X axis.
        let pose = [0.0, -70.0, 80.0, 0.0, 45.0, 0.0];
        let hole_in_flange = Point3::new(0.0, 0.0, 125.0);
        let mut x: Vec<(String, Point3)> = Vec::new();
        for shot in 0..4 {
            let past = if shot % 2 == 0 { 2.0 } else { -2.0 };
            robot.move_joints(pose.map(|q| q + past))?;
            robot.move_joints(pose)?;
            let p = robot.flange_in_world() * hole_in_flange;
            x.push((format!("Robot{n}::Flange::L1"), tracker.measure(&p)));
        }
        files.push((
            format!("robot{n}_xpoint.csv"),
            csv(&format!("robot {n} flange mounting hole at A1 = 0"), &x),
        ));
    }

    let world_from_base1 = r1.world_from_base();
    let world_from_base2 = r2.world_from_base();
    let tracker_from_base1 = t1.world_from_tracker.inverse() * world_from_base1;
    let tracker_from_base2 = t2.world_from_tracker.inverse() * world_from_base2;
    let base1_from_base2 = world_from_base1.inverse() * world_from_base2;

    // Common nests, each measured from both stations.
    let (mut b1, mut b2) = (Vec::new(), Vec::new());
    for (k, p1) in common_points_in_base1().iter().enumerate() {
        let w = world_from_base1 * p1;
        let name = format!("Cell::Common::N{:02}", k + 1);
        b1.push((name.clone(), t1.measure(&w)));
        b2.push((name, t2.measure(&w)));
    }
    files.push((
        "common1.csv".into(),
        csv("common points, tracker station 1's frame", &b1),
    ));
    files.push((
        "common2.csv".into(),
        csv("common points, tracker station 2's frame", &b2),
    ));

    // Coincidence test: the paper's Table 2 pattern in BASE1, flange facing the
    // panel (robot 1 along +X of BASE1, robot 2 along -X of BASE1). Each robot
    // is positioned, measured, and corrected once by the measured error.
    let (mut v1, mut v2) = (Vec::new(), Vec::new());
    let face1 = UnitQuaternion::identity();
    let face2 = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
    for k in 0..30usize {
        let commanded = Point3::new(
            1955.0,
            349.71 - 50.0 * (k / 10) as f64,
            994.81 - 50.0 * (k % 10) as f64,
        );
        let cycles = if k == 0 || k == 29 { 5 } else { 1 };
        for _ in 0..cycles {
            for (robot, tracker, face, list) in [
                (&mut *r1, &mut t1, face1, &mut v1),
                (&mut *r2, &mut t2, face2, &mut v2),
            ] {
                let target = Isometry3::from_parts(
                    Translation3::from((world_from_base1 * commanded).coords),
                    world_from_base1.rotation * face,
                );
                // Leave and come back, so each cycle is a fresh approach.
                robot.move_joints(crate::robot::HOME_DEG)?;
                robot.move_to(&target, None)?;
                let seen = tracker.measure(&robot.flange_in_world().translation.vector.into());
                let error = t_world(tracker, &seen) - target.translation.vector;
                let corrected = Isometry3::from_parts(
                    Translation3::from(target.translation.vector - error),
                    target.rotation,
                );
                robot.move_to(&corrected, None)?;
                let p = robot.flange_in_world().translation.vector;
                list.push((format!("V{:02}", k + 1), tracker.measure(&p.into())));
            }
        }
    }
    files.push((
        "validate1.csv".into(),
        csv("robot 1 attained points, tracker station 1's frame", &v1),
    ));
    files.push((
        "validate2.csv".into(),
        csv("robot 2 attained points, tracker station 2's frame", &v2),
    ));

    let accuracy_mm = [
        r1.absolute_accuracy_mm(500, spec.seed),
        r2.absolute_accuracy_mm(500, spec.seed),
    ];
    // The rail's straight axis seen from the base at the station (the base
    // follows the rail's local tangent, so it is not exactly the model's axis).
    let rail_dir = |r: &SimRobot| {
        let d = r.world_from_base().rotation.inverse()
            * (r.world_from_rail.rotation * r.nominal.rail_axis());
        [d.x, d.y, d.z]
    };
    let truth = json!({
        "note": format!("ground truth of a tandem twin tracker session (seed {}); 4x4 row-major, mm", spec.seed),
        "base1_from_base2": rows(&base1_from_base2),
        "tracker_from_base1": rows(&tracker_from_base1),
        "tracker_from_base2": rows(&tracker_from_base2),
        "rail1_direction_in_base1": rail_dir(r1),
        "rail2_direction_in_base2": rail_dir(r2),
        "world_from_base1": rows(&world_from_base1),
        "world_from_base2": rows(&world_from_base2),
        "world_from_tracker1": rows(&t1.world_from_tracker),
        "world_from_tracker2": rows(&t2.world_from_tracker),
        "station_e1_mm": spec.station_e1_mm,
        "robot_accuracy_mm": accuracy_mm,
    });
    files.push((
        "truth.json".into(),
        serde_json::to_string_pretty(&truth).unwrap_or_default() + "\n",
    ));
    Ok((
        files,
        SessionTruth {
            base1_from_base2,
            tracker_from_base1,
            tracker_from_base2,
            accuracy_mm,
        },
    ))
}

fn t_world(tracker: &SimTracker, seen_in_tracker: &Point3) -> Vector3 {
    (tracker.world_from_tracker * seen_in_tracker).coords
}

/// Writes a generated session into `dir` (created if needed). Each file goes
/// through a temporary name and a rename.
pub fn write(dir: &Path, files: &[(String, String)]) -> Result<(), calib::CalibError> {
    std::fs::create_dir_all(dir).map_err(|source| calib::CalibError::Write {
        file: dir.display().to_string(),
        source,
    })?;
    for (name, text) in files {
        calib::calfile::write_atomic(&dir.join(name), text.as_bytes())?;
    }
    Ok(())
}
