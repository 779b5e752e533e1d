//! A simulated laser tracker: where a point is in the tracker's frame, exactly
//! and as measured with the instrument's noise.
//!
//! This module owns [`SimTracker`]: its station in the world
//! (`world_from_tracker`), its accuracy model ([`TrackerModel`], MPE read as
//! two sigma) and a seeded noise source. A measurement is the exact point in
//! the tracker frame plus a normal error drawn from
//! [`TrackerModel::covariance`] seen from the tracker's origin: a radial
//! (along the beam) and a transverse part, both growing with range.
//!
//! It does not own the noise model itself (in [`calib::instrument`]), line of
//! sight, target (SMR) centring errors, temperature or refraction, nor where
//! trackers stand in a cell.

use calib::instrument::TrackerModel;
use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A laser tracker standing somewhere in the world.
#[derive(Debug, Clone)]
pub struct SimTracker {
    /// The tracker's frame in the world (mm); its origin is the station.
    pub world_from_tracker: Isometry3<f64>,
    /// The accuracy model the noise is drawn from.
    pub model: TrackerModel,
    rng: ChaCha8Rng,
}

impl SimTracker {
    /// A tracker at `world_from_tracker` with accuracy `model`, its noise
    /// seeded by `seed`.
    pub fn new(world_from_tracker: Isometry3<f64>, model: TrackerModel, seed: u64) -> Self {
        SimTracker {
            world_from_tracker,
            model,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The tracker's station (its frame's origin) in the world.
    pub fn station_in_world(&self) -> Point3 {
        Point3::from(self.world_from_tracker.translation.vector)
    }

    /// `point_in_world` in the tracker's frame, without noise.
    pub fn exact(&self, point_in_world: &Point3) -> Point3 {
        self.world_from_tracker
            .inverse_transform_point(point_in_world)
    }

    /// `point_in_world` in the tracker's frame as measured: the exact point
    /// plus a normal error of covariance `model.covariance(origin, point)`.
    ///
    /// The error is drawn along the beam and two directions across it, each
    /// with the covariance's standard deviation in that direction (three
    /// normal draws per call, always, so the sequence of draws does not depend
    /// on the points). A non-finite point comes back unchanged.
    pub fn measure(&mut self, point_in_world: &Point3) -> Point3 {
        let exact = self.exact(point_in_world);
        let z: [f64; 3] = [
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
            self.rng.sample(StandardNormal),
        ];
        if !exact.coords.iter().all(|c| c.is_finite()) {
            return exact;
        }
        let cov = self.model.covariance(&Point3::origin(), &exact);
        let (radial, t1, t2) = beam_axes(&exact.coords);
        let sigma = |u: &Vector3| u.dot(&(cov * u)).max(0.0).sqrt();
        let noise =
            radial * (sigma(&radial) * z[0]) + t1 * (sigma(&t1) * z[1]) + t2 * (sigma(&t2) * z[2]);
        exact + noise
    }
}

/// The beam direction to `point` (the tracker frame's Z for the origin, as in
/// [`TrackerModel::covariance`]) and two unit directions across it: `(radial,
/// transverse 1, transverse 2)`, right-handed. Transverse 1 is horizontal
/// (perpendicular to the tracker's Z) unless the beam is vertical.
pub fn beam_axes(point: &Vector3) -> (Vector3, Vector3, Vector3) {
    let n = point.norm();
    let radial = if n > 0.0 { point / n } else { Vector3::z() };
    let helper = if radial.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let t1 = helper.cross(&radial).normalize();
    let t2 = radial.cross(&t1);
    (radial, t1, t2)
}
