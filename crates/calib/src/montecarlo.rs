//! Monte Carlo check of the registration error prediction, and the timing of
//! the two registration paths: the engine behind `tandem bench calib`.
//!
//! A simulated pair of robots (base1_from_base2 a 180 deg turn about Z, 4 m
//! apart, as in the source paper) and two tracker stations, one on each side of
//! the panel. Each trial measures the common points from both stations with
//! the tracker's anisotropic noise, fits Horn's transform, and records the error
//! of mapping two exact targets: the points' centroid and the far end of a
//! 30 m rail. The RMS over trials is set against the first-order prediction.
//! Deterministic under its seed. This module owns the experiment; printing is
//! the caller's.

use std::time::Instant;

use geom::uncertainty::{RegistrationUncertainty, fitzpatrick_tre};
use geom::{Point3, Vector3, register};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::instrument::TrackerModel;

/// The paper's three common points (Table 1, BASE1).
pub fn paper_points() -> Vec<Point3> {
    vec![
        Point3::new(1635.32, 5.08, 898.32),
        Point3::new(1582.66, 140.63, 898.93),
        Point3::new(2291.08, 323.59, 898.14),
    ]
}

/// Twelve points spread over 4 x 3 x 1.8 m around the panel between the robots.
pub fn spread_points() -> Vec<Point3> {
    let mut pts = Vec::new();
    for (i, x) in [0.0, 4000.0 / 3.0, 8000.0 / 3.0, 4000.0].iter().enumerate() {
        for (j, y) in [-1500.0, 0.0, 1500.0].iter().enumerate() {
            // Heights alternate so the set is well spread in all three directions.
            let z = [100.0, 1900.0, 1000.0][(i + j) % 3];
            pts.push(Point3::new(*x, *y, z));
        }
    }
    pts
}

/// The simulated cell's `base1_from_base2`.
pub fn cell_base1_from_base2() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(3983.59, -11.24, 4.29),
        UnitQuaternion::from_euler_angles(0.002, -0.001, std::f64::consts::PI - 0.0039),
    )
}

/// Tracker stations (BASE1 coordinates) for the measurements on each side.
pub fn stations() -> [Point3; 2] {
    [
        Point3::new(-2500.0, 3000.0, 1600.0),
        Point3::new(6500.0, 3000.0, 1600.0),
    ]
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct AccuracyRow {
    /// The point set.
    pub set: &'static str,
    /// Number of common points.
    pub points: usize,
    /// Where the error is evaluated.
    pub target: &'static str,
    /// Its distance from the points' centroid (mm).
    pub distance_mm: f64,
    /// RMS error over the trials (mm).
    pub measured_rms_mm: f64,
    /// First-order prediction with the per-point covariances (mm).
    pub predicted_rms_mm: f64,
    /// Fitzpatrick's isotropic formula with the same mean noise (mm).
    pub fitzpatrick_rms_mm: f64,
}

impl AccuracyRow {
    /// Measured over predicted.
    pub fn ratio(&self) -> f64 {
        self.measured_rms_mm / self.predicted_rms_mm
    }
}

fn cholesky_or_zero(c: &Matrix3<f64>) -> Matrix3<f64> {
    c.cholesky().map(|ch| ch.l()).unwrap_or_else(Matrix3::zeros)
}

/// Runs `trials` noisy registrations of `points` (BASE1) and scores the prediction.
pub fn accuracy(
    set: &'static str,
    points: &[Point3],
    trials: usize,
    seed: u64,
) -> Result<Vec<AccuracyRow>, geom::GeomError> {
    let tracker = TrackerModel::at500();
    let truth = cell_base1_from_base2();
    let [s1, s2] = stations();
    let in2: Vec<Point3> = points.iter().map(|p| truth.inverse() * p).collect();
    // Covariances in BASE1 axes; robot 2's measurement is rotated into BASE2 when applied.
    let c1: Vec<Matrix3<f64>> = points.iter().map(|p| tracker.covariance(&s1, p)).collect();
    let c2: Vec<Matrix3<f64>> = points.iter().map(|p| tracker.covariance(&s2, p)).collect();
    let l1: Vec<Matrix3<f64>> = c1.iter().map(cholesky_or_zero).collect();
    let l2: Vec<Matrix3<f64>> = c2.iter().map(cholesky_or_zero).collect();
    let combined: Vec<Matrix3<f64>> = c1.iter().zip(&c2).map(|(a, b)| a + b).collect();
    let prediction = RegistrationUncertainty::new(points, &combined, None)?;
    let n = points.len() as f64;
    let mean_fle = (combined.iter().map(|c| c.trace()).sum::<f64>() / n).sqrt();

    let centroid = prediction.centroid;
    let targets: [(&'static str, Point3); 2] = [
        ("centroid", centroid),
        (
            "30 m along the rail",
            centroid + Vector3::new(0.0, 30000.0, 0.0),
        ),
    ];
    let targets_in2: Vec<Point3> = targets.iter().map(|(_, t)| truth.inverse() * t).collect();
    let r2_from_1 = truth.rotation.inverse();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal3 = |rng: &mut ChaCha8Rng| {
        Vector3::new(
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        )
    };
    let mut sum2 = [0.0; 2];
    let mut m1 = vec![Point3::origin(); points.len()];
    let mut m2 = vec![Point3::origin(); points.len()];
    for _ in 0..trials {
        for i in 0..points.len() {
            m1[i] = points[i] + l1[i] * normal3(&mut rng);
            m2[i] = in2[i] + r2_from_1 * (l2[i] * normal3(&mut rng));
        }
        let est = register::horn(&m2, &m1)?;
        for (k, t2) in targets_in2.iter().enumerate() {
            sum2[k] += (est * t2 - targets[k].1).norm_squared();
        }
    }
    let mut rows = Vec::new();
    for (k, (name, t)) in targets.iter().enumerate() {
        rows.push(AccuracyRow {
            set,
            points: points.len(),
            target: name,
            distance_mm: (t - centroid).norm(),
            measured_rms_mm: (sum2[k] / trials.max(1) as f64).sqrt(),
            predicted_rms_mm: prediction.rms_at(t),
            fitzpatrick_rms_mm: fitzpatrick_tre(points, mean_fle, t)?,
        });
    }
    Ok(rows)
}

/// Timing of one registration path.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingRow {
    /// The path.
    pub method: &'static str,
    /// Point pairs.
    pub pairs: usize,
    /// Median wall time over the repetitions (ms).
    pub median_ms: f64,
    /// Fastest repetition (ms).
    pub min_ms: f64,
}

/// Times Horn's and the SVD registration on `pairs` point pairs.
pub fn timing(
    pairs: usize,
    repetitions: usize,
    seed: u64,
) -> Result<Vec<TimingRow>, geom::GeomError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = cell_base1_from_base2();
    let from: Vec<Point3> = (0..pairs)
        .map(|_| {
            Point3::new(
                rng.random_range(-15000.0..15000.0),
                rng.random_range(-2000.0..2000.0),
                rng.random_range(0.0..3000.0),
            )
        })
        .collect();
    let to: Vec<Point3> = from
        .iter()
        .map(|p| {
            truth * p
                + Vector3::new(
                    rng.random_range(-0.01..0.01),
                    rng.random_range(-0.01..0.01),
                    0.0,
                )
        })
        .collect();
    let mut rows = Vec::new();
    type Method = fn(&[Point3], &[Point3]) -> Result<Isometry3<f64>, geom::GeomError>;
    let methods: [(&'static str, Method); 2] = [
        ("Horn (quaternion)", register::horn),
        ("SVD (Arun/Kabsch)", register::svd),
    ];
    for (name, f) in methods {
        let mut times = Vec::with_capacity(repetitions);
        for _ in 0..repetitions.max(1) {
            let t0 = Instant::now();
            let est = f(&from, &to)?;
            times.push(t0.elapsed().as_secs_f64() * 1000.0);
            std::hint::black_box(est);
        }
        times.sort_by(f64::total_cmp);
        rows.push(TimingRow {
            method: name,
            pairs,
            median_ms: times[times.len() / 2],
            min_ms: times[0],
        });
    }
    Ok(rows)
}
