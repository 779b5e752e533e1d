//! Writes the sample tracker session shipped in `data/sample/`: the files a
//! calibrator would measure on a dual-robot cell, with the ground truth beside
//! them, from a fixed seed.
//!
//! `cargo run -p calib --example sample_session -- data/sample`
//!
//! The cell: robot 1's base seen from tracker station 1, robot 2's from
//! station 2 on the other side of the panel; base1_from_base2 close to the
//! source paper's (a 180 deg turn about Z, 4 m apart); both rails along BASE
//! +Y over 30 m with a little sag and waviness; tracker noise from the AT500's
//! MPE; robot repeatability 0.03 mm on robot-positioned points.

#![allow(clippy::unwrap_used)] // a fixed, known-good generator: a failure here is a bug to see at once

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use calib::calfile::rows;
use calib::instrument::TrackerModel;
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

struct Tracker {
    model: TrackerModel,
    rng: ChaCha8Rng,
}

impl Tracker {
    /// Measures a point given in the tracker's frame (station at the origin).
    fn measure(&mut self, p: &Point3) -> Point3 {
        let cov = self.model.covariance(&Point3::origin(), p);
        let l = cov.cholesky().map(|c| c.l()).unwrap_or_else(Matrix3::zeros);
        let n = Vector3::new(
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
        );
        p + l * n
    }

    fn jitter(&mut self, sigma: f64) -> Vector3 {
        Vector3::new(
            self.rng.sample::<f64, _>(StandardNormal) * sigma,
            self.rng.sample::<f64, _>(StandardNormal) * sigma,
            self.rng.sample::<f64, _>(StandardNormal) * sigma,
        )
    }
}

fn write(dir: &Path, name: &str, header: &str, points: &[(String, Point3)]) {
    let mut s = String::new();
    let _ = writeln!(s, "// {header}");
    let _ = writeln!(s, "name,x,y,z");
    for (n, p) in points {
        let _ = writeln!(s, "{n},{:.4},{:.4},{:.4}", p.x, p.y, p.z);
    }
    std::fs::write(dir.join(name), s).unwrap();
}

fn base_measurement(t: &mut Tracker, dir: &Path, n: usize, tracker_from_base: &Isometry3<f64>) {
    // Base plane: 12 points on the mounting surface around the robot's foot.
    let plane: Vec<(String, Point3)> = (0..12)
        .map(|i| {
            let a = (i as f64 * 30.0 + 7.0).to_radians();
            let r = if i % 2 == 0 { 650.0 } else { 900.0 };
            let form = 0.004 * (3.0 * a).sin(); // a few microns of surface form
            let p = tracker_from_base * Point3::new(r * a.cos(), r * a.sin(), form);
            (format!("Robot{n}::Plane::P{:02}", i + 1), t.measure(&p))
        })
        .collect();
    write(
        dir,
        &format!("robot{n}_plane.csv"),
        &format!("robot {n} base mounting plane, tracker station {n}"),
        &plane,
    );
    // A1 circle: flange target at 2450 mm radius, 1800 mm up, A1 from -60 to +60 deg.
    let circle: Vec<(String, Point3)> = (0..13)
        .map(|i| {
            let a = (-60.0 + 10.0 * i as f64).to_radians();
            let wobble = t.jitter(0.02); // A1 bearing runout and robot repeatability
            let p = tracker_from_base
                * (Point3::new(2450.0 * a.cos(), 2450.0 * a.sin(), 1800.0) + wobble);
            (format!("Robot{n}::A1::C{:02}", i + 1), t.measure(&p))
        })
        .collect();
    write(
        dir,
        &format!("robot{n}_circle.csv"),
        &format!("robot {n} flange target, A1 turned alone"),
        &circle,
    );
    // Mounting-hole point at A1 = 0 (Y = 0), measured three times.
    let x: Vec<(String, Point3)> = (0..3)
        .map(|_| {
            let p = tracker_from_base * (Point3::new(2300.0, 0.0, 1500.0) + t.jitter(0.01));
            (format!("Robot{n}::Flange::L1"), t.measure(&p))
        })
        .collect();
    write(
        dir,
        &format!("robot{n}_xpoint.csv"),
        &format!("robot {n} flange mounting hole at A1 = 0"),
        &x,
    );
}

fn rail_measurement(
    t: &mut Tracker,
    dir: &Path,
    n: usize,
    tracker_from_base: &Isometry3<f64>,
    rail_in_base: &Vector3,
) {
    let up = Vector3::z();
    let lateral = rail_in_base.cross(&up).normalize();
    let pts: Vec<(String, Point3)> = (0..13)
        .map(|i| {
            let s = 2500.0 * i as f64;
            let u = s / 30000.0;
            let sag = -0.12 * (std::f64::consts::PI * u).sin();
            let wave = 0.05 * (2.0 * std::f64::consts::TAU * u).sin();
            let p = Point3::new(0.0, 0.0, 1200.0) + rail_in_base * s + up * sag + lateral * wave;
            (
                format!("Rail{n}::E1_{:05}", s as i64),
                t.measure(&(tracker_from_base * p)),
            )
        })
        .collect();
    write(
        dir,
        &format!("robot{n}_rail.csv"),
        &format!("robot {n} carriage target at E1 = 0..30000 mm"),
        &pts,
    );
}

fn main() {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "data/sample".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let mut t = Tracker {
        model: TrackerModel::at500(),
        rng: ChaCha8Rng::seed_from_u64(2016),
    };
    let tracker1_from_base1 = Isometry3::from_parts(
        Translation3::new(3200.0, -2500.0, -1450.0),
        UnitQuaternion::from_euler_angles(0.0004, -0.0003, 0.52),
    );
    let tracker2_from_base2 = Isometry3::from_parts(
        Translation3::new(-2900.0, 2700.0, -1380.0),
        UnitQuaternion::from_euler_angles(-0.0002, 0.0005, -2.61),
    );
    let base1_from_base2 = Isometry3::from_parts(
        Translation3::new(3983.59, -11.24, 4.29),
        UnitQuaternion::from_euler_angles(0.0021, -0.0043, std::f64::consts::PI - 0.0039),
    );
    base_measurement(&mut t, &dir, 1, &tracker1_from_base1);
    base_measurement(&mut t, &dir, 2, &tracker2_from_base2);
    let rail1 = Vector3::new(0.0008, 1.0, 0.0002).normalize();
    let rail2 = Vector3::new(-0.0006, -1.0, 0.0003).normalize();
    rail_measurement(&mut t, &dir, 1, &tracker1_from_base1, &rail1);
    rail_measurement(&mut t, &dir, 2, &tracker2_from_base2, &rail2);

    // Common points: 12 nests spread over 4 x 3 x 1.8 m around the panel, each
    // measured from both stations and expressed in that robot's base.
    let (mut b1, mut b2) = (Vec::new(), Vec::new());
    for (k, p1) in calib::montecarlo::spread_points().iter().enumerate() {
        let name = format!("N{:02}", k + 1);
        let m1 = tracker1_from_base1.inverse() * t.measure(&(tracker1_from_base1 * p1));
        let p2 = base1_from_base2.inverse() * p1;
        let m2 = tracker2_from_base2.inverse() * t.measure(&(tracker2_from_base2 * p2));
        b1.push((format!("Cell::Common::{name}"), m1));
        b2.push((format!("Cell::Common::{name}"), m2));
    }
    write(&dir, "base1.csv", "common points in BASE1 (station 1)", &b1);
    write(&dir, "base2.csv", "common points in BASE2 (station 2)", &b2);

    // Coincidence test: both robots at 30 commanded points (the paper's Table 2
    // pattern: X constant, Y and Z stepped), orientation (180, 0, 180), after a
    // closed-loop correction; two points repeated over 5 cycles.
    let (mut v1, mut v2) = (Vec::new(), Vec::new());
    for k in 0..30usize {
        let commanded = Point3::new(
            1955.0,
            349.71 - 50.0 * (k / 10) as f64,
            994.81 - 50.0 * (k % 10) as f64,
        );
        let cycles = if k == 0 || k == 29 { 5 } else { 1 };
        for _ in 0..cycles {
            let r1 = commanded + t.jitter(0.03);
            let r2 = base1_from_base2.inverse() * (commanded + t.jitter(0.03));
            let m1 = tracker1_from_base1.inverse() * t.measure(&(tracker1_from_base1 * r1));
            let m2 = tracker2_from_base2.inverse() * t.measure(&(tracker2_from_base2 * r2));
            v1.push((format!("V{:02}", k + 1), m1));
            v2.push((format!("V{:02}", k + 1), m2));
        }
    }
    write(
        &dir,
        "validate_base1.csv",
        "robot 1 attained points in BASE1",
        &v1,
    );
    write(
        &dir,
        "validate_base2.csv",
        "robot 2 attained points in BASE2",
        &v2,
    );

    let truth = serde_json::json!({
        "note": "ground truth of the sample session (seed 2016); 4x4 row-major, mm",
        "base1_from_base2": rows(&base1_from_base2),
        "tracker_from_base1": rows(&tracker1_from_base1),
        "tracker_from_base2": rows(&tracker2_from_base2),
        "rail1_direction_in_base1": [rail1.x, rail1.y, rail1.z],
        "rail2_direction_in_base2": [rail2.x, rail2.y, rail2.z],
    });
    std::fs::write(
        dir.join("truth.json"),
        serde_json::to_string_pretty(&truth).unwrap() + "\n",
    )
    .unwrap();
    println!("sample session written to {}", dir.display());
}
