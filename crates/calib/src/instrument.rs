//! The measuring instrument's noise: a laser tracker's maximum permissible
//! error (MPE) turned into a covariance per measured point.
//!
//! ISO 10360-10 states a tracker's MPE as a distance (along the beam) part and
//! a transverse (angular) part, each `a + b * range`. Tandem reads the MPE as a
//! two-sigma bound (a conforming instrument stays inside it about 95 % of the
//! time), so one standard deviation is half the MPE; this matches the
//! manufacturers' remark that typical results are half the MPE. This module
//! owns that model; it does not know where the tracker stands in a cell (the
//! caller passes the station).

use geom::{Point3, Vector3};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// A laser tracker's accuracy specification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerModel {
    /// Instrument name as it will appear in calibration files.
    pub name: String,
    /// Distance MPE: constant part (um).
    pub distance_mpe_um: f64,
    /// Distance MPE: part growing with range (um per m).
    pub distance_mpe_um_per_m: f64,
    /// Transverse MPE: constant part (um).
    pub transverse_mpe_um: f64,
    /// Transverse MPE: part growing with range (um per m).
    pub transverse_mpe_um_per_m: f64,
}

impl TrackerModel {
    /// Leica Absolute Tracker AT500 (manual, ISO 10360-10): distance
    /// 10 um + 0.3 um/m, transverse 15 um + 6 um/m.
    pub fn at500() -> Self {
        TrackerModel {
            name: "Leica AT500 (MPE: distance 10 um + 0.3 um/m, transverse 15 um + 6 um/m)".into(),
            distance_mpe_um: 10.0,
            distance_mpe_um_per_m: 0.3,
            transverse_mpe_um: 15.0,
            transverse_mpe_um_per_m: 6.0,
        }
    }

    /// One standard deviation along the beam at `range_m` (mm).
    pub fn sigma_distance_mm(&self, range_m: f64) -> f64 {
        (self.distance_mpe_um + self.distance_mpe_um_per_m * range_m) / 2.0 / 1000.0
    }

    /// One standard deviation across the beam, per transverse axis, at `range_m` (mm).
    pub fn sigma_transverse_mm(&self, range_m: f64) -> f64 {
        (self.transverse_mpe_um + self.transverse_mpe_um_per_m * range_m) / 2.0 / 1000.0
    }

    /// The per-axis standard deviation of an isotropic error with the same
    /// total variance, at `range_m` (mm).
    pub fn isotropic_sigma_mm(&self, range_m: f64) -> f64 {
        let r = self.sigma_distance_mm(range_m);
        let t = self.sigma_transverse_mm(range_m);
        ((r * r + 2.0 * t * t) / 3.0).sqrt()
    }

    /// Covariance (mm^2) of a point measured from `station`, in the frame both are given in.
    pub fn covariance(&self, station: &Point3, point: &Point3) -> Matrix3<f64> {
        let beam = point - station;
        let range_m = beam.norm() / 1000.0;
        let sr = self.sigma_distance_mm(range_m);
        let st = self.sigma_transverse_mm(range_m);
        let u = if beam.norm() > 0.0 {
            beam / beam.norm()
        } else {
            Vector3::z()
        };
        let radial = u * u.transpose();
        radial * (sr * sr) + (Matrix3::identity() - radial) * (st * st)
    }
}

/// Default working range for predictions when the station is unknown (m).
pub const DEFAULT_RANGE_M: f64 = 5.0;
