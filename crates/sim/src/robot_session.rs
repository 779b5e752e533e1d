//! The robot session generator: the pose files a kinematic identification
//! reads (`tandem sim robot-session`, `tandem calib robot`), measured on the
//! twin's own robot, and the identification of both robots of a cell in
//! process ([`identify_robots`], [`identify_cell`]).
//!
//! For robot N of a cell and a seed: the twin's robots (the ones
//! `sim::twin::Twin` drills with for that cell and seed) measure the tracker
//! session first (`crate::session`), so that the base frame is the one
//! `calib base` finds from that session's own plane, circle and
//! mounting-hole files, with its error. Then robot N, at the calibration
//! station, is driven to random joint positions in the workspace of a
//! drilling robot (wrist in front of the base, the flange facing the panel
//! along the base's +X), and the tracker of its side measures a target on the
//! flange ([`RobotSessionSpec::target_in_flange_mm`]) with its noise, in its
//! frame; each point is written in the estimated base frame. The robot's
//! readings carry everything the twin's robot carries (kinematic errors,
//! repeatability noise, and whatever error sources its truth gains).
//!
//! Files: `robotN_poses.csv` (identification set), `robotN_check.csv`
//! (independent validation set), both in the format of `calib::poses`, and
//! `robotN_truth.json` (the true model, the target, the true and estimated
//! base frames). This module owns the measuring plan; the robots, tracker
//! and identification are in their own modules and crates.

use calib::base::{BaseInput, calibrate_base};
use calib::calfile::rows;
use calib::poses::{PoseMeasurement, format_poses_with};
use calib::robot::{IdOptions, RobotIdReport, identify};
use calib::tracker::parse_tracker;
use cell::layout::CellGeometry;
use geom::Point3;
use kin::RobotModel;
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use crate::robot::{SimError, SimRobot};
use crate::session::{SessionSpec, generate_with, tracker_stations};

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSessionSpec {
    /// The robot: 1 or 2.
    pub robot: usize,
    /// Poses of the identification set.
    pub poses: usize,
    /// Poses of the independent check set.
    pub check_poses: usize,
    /// Seed of everything random (the twin's seed).
    pub seed: u64,
    /// The tracker target on the flange (KUKA flange frame, mm): default
    /// 60 mm out of the flange and 150 mm off its centre.
    pub target_in_flange_mm: [f64; 3],
}

impl RobotSessionSpec {
    /// Robot `robot`'s session of `poses` poses and a check set of
    /// `check_poses`, under `seed`, with the default target.
    pub fn new(robot: usize, poses: usize, check_poses: usize, seed: u64) -> RobotSessionSpec {
        RobotSessionSpec {
            robot,
            poses,
            check_poses,
            seed,
            target_in_flange_mm: [60.0, 150.0, 0.0],
        }
    }
}

/// A generated robot session.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSession {
    /// The identification set.
    pub poses: Vec<PoseMeasurement>,
    /// The check set.
    pub check: Vec<PoseMeasurement>,
    /// The robot's true base in its tracker's frame.
    pub tracker_from_base_true: Isometry3<f64>,
    /// The base `calib base` found from the session's own files.
    pub tracker_from_base_estimated: Isometry3<f64>,
    /// The true model (the twin robot's truth).
    pub truth: RobotModel,
    /// Absolute accuracy of the nominal model against the truth (mm RMS).
    pub accuracy_mm: f64,
    /// The files: `robotN_poses.csv`, `robotN_check.csv`, `robotN_truth.json`.
    pub files: Vec<(String, String)>,
}

/// Joint ranges sampled for the drilling workspace (degrees; all within the
/// KR 500's limits): A1 +/-50, A2 -115..-35, A3 0..135, A4 +/-170, A5
/// +/-115, A6 +/-340.
const RANGES_DEG: [[f64; 2]; 6] = [
    [-50.0, 50.0],
    [-115.0, -35.0],
    [0.0, 135.0],
    [-170.0, 170.0],
    [-115.0, 115.0],
    [-340.0, 340.0],
];

/// Whether joints put the wrist in front of the base (800-2600 mm along X,
/// 300-2400 mm up) with the flange facing +X within 70 degrees.
fn in_drilling_workspace(model: &RobotModel, q: &[f64; 6]) -> bool {
    if !model.within_limits(q) {
        return false;
    }
    let w = model.wrist_centre(q);
    let facing = (model.forward(q).rotation * Vector3::x()).x;
    (800.0..=2600.0).contains(&w.x) && (300.0..=2400.0).contains(&w.z) && facing > 0.34
}

fn draw_joints(model: &RobotModel, rng: &mut ChaCha8Rng) -> [f64; 6] {
    loop {
        let mut q = [0.0; 6];
        for (qi, [lo, hi]) in q.iter_mut().zip(&RANGES_DEG) {
            *qi = rng.random_range(*lo..=*hi);
        }
        if in_drilling_workspace(model, &q) {
            return q;
        }
    }
}

/// Measures robot `spec.robot`'s session on the twin of `geometry`.
///
/// # Errors
/// [`SimError::InvalidSpec`] for a robot other than 1 or 2 or fewer than one
/// pose; [`SimError::Calibration`] when the session's base frame cannot be
/// calibrated; what the robots' moves return.
pub fn generate_robot_session(
    geometry: &CellGeometry,
    spec: &RobotSessionSpec,
) -> Result<RobotSession, SimError> {
    if !(spec.robot == 1 || spec.robot == 2) {
        return Err(SimError::InvalidSpec {
            field: "robot".into(),
            problem: format!("{} is not 1 or 2", spec.robot),
        });
    }
    if spec.poses == 0 || spec.check_poses == 0 {
        return Err(SimError::InvalidSpec {
            field: "poses".into(),
            problem: "the identification and check sets need at least one pose each".into(),
        });
    }
    let n = spec.robot;
    let k = n - 1;
    // The twin's robots, as `Twin::new` makes them, measure the tracker session.
    let session = SessionSpec::for_cell(geometry, spec.seed);
    let mut robots = session.robots(&geometry.model);
    let (files, truth) = generate_with(&session, &mut robots)?;
    let text = |name: &str| -> Result<&str, SimError> {
        files
            .iter()
            .find(|(f, _)| f == name)
            .map(|(_, t)| t.as_str())
            .ok_or_else(|| SimError::Calibration {
                what: format!("robot {n} base frame"),
                problem: format!("the session wrote no {name}"),
            })
    };
    let calibration = |e: calib::CalibError| SimError::Calibration {
        what: format!("robot {n} base frame"),
        problem: e.to_string(),
    };
    let names = [
        format!("robot{n}_plane.csv"),
        format!("robot{n}_circle.csv"),
        format!("robot{n}_xpoint.csv"),
    ];
    let [plane, circle, xpoint] = [&names[0], &names[1], &names[2]].map(|f| {
        text(f).and_then(|t| parse_tracker(f, t.as_bytes()).map_err(|e| calibration(e.into())))
    });
    let (plane, circle, xpoint) = (plane?, circle?, xpoint?);
    let base = calibrate_base(&BaseInput {
        plane: (&names[0], &plane),
        circle: (&names[1], &circle),
        x_point: (&names[2], &xpoint),
        point_sigma_mm: calib::pair::PairOptions::default().point_sigma_mm,
    })
    .map_err(calibration)?;
    let estimated = base.tracker_from_base;
    let tracker_from_base_true = if n == 1 {
        truth.tracker_from_base1
    } else {
        truth.tracker_from_base2
    };

    let trackers = tracker_stations(&robots, session.station_e1_mm, spec.seed ^ 0x7E57);
    let mut tracker = trackers[k].clone();
    let robot: &mut SimRobot = &mut robots[k];
    robot.move_e1(session.station_e1_mm)?;
    let target = Point3::from(spec.target_in_flange_mm);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x9051 ^ (n as u64) << 8);
    let mut measure = |count: usize,
                       prefix: &str,
                       rng: &mut ChaCha8Rng|
     -> Result<Vec<PoseMeasurement>, SimError> {
        (0..count)
            .map(|i| {
                let q = draw_joints(&robot.nominal, rng);
                robot.move_joints(q)?;
                let seen = tracker.measure(&(robot.flange_in_world() * target));
                Ok(PoseMeasurement {
                    name: format!("Robot{n}::{prefix}{:03}", i + 1),
                    joints_deg: q,
                    target_in_base: estimated.inverse() * seen,
                    line: 0,
                })
            })
            .collect()
    };
    let poses = measure(spec.poses, "P", &mut rng)?;
    let check = measure(spec.check_poses, "C", &mut rng)?;
    let accuracy_mm = robots[k].absolute_accuracy_mm(500, spec.seed);
    let truth_model = robots[k].truth.clone();

    let base_error = tracker_from_base_true.inverse() * estimated;
    let truth_json = json!({
        "note": format!(
            "ground truth of a tandem twin robot session (robot {n}, seed {}); 4x4 row-major, mm",
            spec.seed
        ),
        "robot": n,
        "seed": spec.seed,
        "truth_model": truth_model,
        "target_in_flange_mm": spec.target_in_flange_mm,
        "tracker_from_base_true": rows(&tracker_from_base_true),
        "tracker_from_base_estimated": rows(&estimated),
        "base_error": {
            "translation_mm": base_error.translation.vector.norm(),
            "rotation_deg": base_error.rotation.angle().to_degrees(),
        },
        "accuracy_mm": accuracy_mm,
        "poses": spec.poses,
        "check_poses": spec.check_poses,
    });
    let comment = |what: &str| {
        format!(
            "robot {n} {what}, twin seed {}: joints as the controller reports them (deg), \
             target {:?} mm on the flange, measured by tracker station {n} and expressed in \
             the base frame calibrated from the session's own plane/circle/xpoint files (mm)",
            spec.seed, spec.target_in_flange_mm
        )
    };
    let out_files = vec![
        (
            format!("robot{n}_poses.csv"),
            format_poses_with(&comment("identification poses"), &poses),
        ),
        (
            format!("robot{n}_check.csv"),
            format_poses_with(&comment("check poses"), &check),
        ),
        (
            format!("robot{n}_truth.json"),
            serde_json::to_string_pretty(&truth_json).unwrap_or_default() + "\n",
        ),
    ];
    Ok(RobotSession {
        poses,
        check,
        tracker_from_base_true,
        tracker_from_base_estimated: estimated,
        truth: truth_model,
        accuracy_mm,
        files: out_files,
    })
}

/// Both robots of the twin of `geometry` identified from their sessions
/// under `seed` (`poses` identification poses each), the target's offset on
/// the flange taken as known ([`IdOptions::known_target_mm`]): the reports,
/// robot 1 first.
///
/// # Errors
/// As [`generate_robot_session`]; [`SimError::Calibration`] when an
/// identification fails.
pub fn identify_robots(
    geometry: &CellGeometry,
    seed: u64,
    poses: usize,
) -> Result<[RobotIdReport; 2], SimError> {
    let one = |robot: usize| -> Result<RobotIdReport, SimError> {
        let spec = RobotSessionSpec::new(robot, poses, 1, seed);
        let s = generate_robot_session(geometry, &spec)?;
        // The target sits on a machined adapter whose offset is known, so
        // the flange's own offset along A6 (where the tool mounts) is
        // identified instead of the target's.
        let options = IdOptions {
            known_target_mm: Some(spec.target_in_flange_mm),
            ..IdOptions::default()
        };
        identify(
            &format!("robot{robot}_poses.csv"),
            &s.poses,
            &geometry.model,
            &options,
        )
        .map_err(|e| SimError::Calibration {
            what: format!("robot {robot} identification"),
            problem: e.to_string(),
        })
    };
    Ok([one(1)?, one(2)?])
}

/// `geometry` with both robots' identified models set
/// ([`CellGeometry::identified_models`]) from their sessions on the twin
/// under `seed` ([`identify_robots`], `poses` poses each): what a bench
/// compares against the nominal cell in process.
///
/// # Errors
/// As [`identify_robots`].
pub fn identify_cell(
    geometry: &CellGeometry,
    seed: u64,
    poses: usize,
) -> Result<CellGeometry, SimError> {
    let [r1, r2] = identify_robots(geometry, seed, poses)?;
    let mut g = geometry.clone();
    g.identified_models = [Some(r1.model), Some(r2.model)];
    g.validate().map_err(|e| SimError::InvalidSpec {
        field: e.field,
        problem: e.problem,
    })?;
    Ok(g)
}
