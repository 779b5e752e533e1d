//! The twin's laser trackers of a tracker-guided hole cycle
//! ([`HoleTrackers`]): one per side of the panel, each measuring the datum
//! holes from its side (a target in a hole adapter) and its robot's tool
//! frame (a six-degree-of-freedom probe on the end effector), with their
//! instruments' errors.
//!
//! The figures and where they come from:
//! - position noise: the tracker's MPE model ([`TrackerModel::at500`],
//!   the AT500 manual's distance and transverse MPE read as two sigma),
//!   growing with range;
//! - the probe's orientation noise: 0.01 deg read as two sigma per axis, the
//!   rotation accuracy a 6DoF probe of this class is sold with (an
//!   assumption for this twin: not in the field facts);
//! - the probe sits [`PROBE_LEVER_MM`] behind the tool centre point on the
//!   end effector, so its orientation noise moves the measured tool point;
//! - the probe's calibrated relation to the true tool is off by
//!   [`PROBE_RELATION_MM`] and [`PROBE_RELATION_DEG`] in directions drawn
//!   from the seed, fixed for the run (an assumption: what a tracker
//!   measurement of the tool's axis on a fixture leaves);
//! - a hole adapter centres its target in a datum hole to
//!   [`ADAPTER_SIGMA_MM`] per axis across the hole (an assumption from hole
//!   adapters' stated centring of a few micrometres).
//!
//! The stations stand [`STATION_BACK_MM`] back from the skin on each side,
//! [`STATION_UP_MM`] above the panel's origin, with line of sight over the
//! robots. Line of sight itself, refraction and temperature gradients in
//! the beam, and the time a reading takes while the robot settles are left
//! out.

use calib::instrument::TrackerModel;
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::robot::SimError;
use crate::tracker::SimTracker;
use crate::twin::{Twin, offset};

/// Seed offset of the hole trackers' draws.
const SEED: u64 = 0x6D0F_7A11;

/// How far the probe is behind the tool centre point, along the tool axis
/// (mm).
pub const PROBE_LEVER_MM: f64 = 300.0;
/// The probe's orientation noise, per axis, one sigma (degrees).
pub const PROBE_SIGMA_DEG: f64 = 0.005;
/// The error of the probe's calibrated relation to the tool (mm).
pub const PROBE_RELATION_MM: f64 = 0.02;
/// The same, in orientation (degrees).
pub const PROBE_RELATION_DEG: f64 = 0.01;
/// A hole adapter's centring of the target, per axis, one sigma (mm).
pub const ADAPTER_SIGMA_MM: f64 = 0.005;
/// How far each station stands back from the skin (mm).
pub const STATION_BACK_MM: f64 = 1500.0;
/// How high above the panel's origin each station stands (mm).
pub const STATION_UP_MM: f64 = 2000.0;

/// The two hole trackers, robot 1's side first.
#[derive(Debug, Clone)]
pub struct HoleTrackers {
    trackers: [SimTracker; 2],
    /// The true tool frame in the frame the probe reports as the tool's
    /// (the relation's calibration error), per robot.
    probe_error: [Isometry3<f64>; 2],
    rng: ChaCha8Rng,
}

/// Three standard normal draws.
fn normal3(rng: &mut ChaCha8Rng) -> Vector3 {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

impl HoleTrackers {
    /// The trackers of `twin`'s cell, their noise drawn from the twin's seed.
    /// Each station's frame is turned about the vertical (by 30 deg and
    /// -120 deg), so that nothing may assume the trackers' axes are the
    /// world's.
    pub fn new(twin: &Twin) -> HoleTrackers {
        let seed = twin.seed() ^ SEED;
        let panel = twin.geometry.world_from_panel;
        // The panel frame's -X faces robot 1 (the outer skin); robot 2 is on
        // the other side.
        let out = panel.rotation * -Vector3::x();
        let station = |k: usize, yaw_deg: f64| {
            let side = if k == 0 { out } else { -out };
            let p =
                panel.translation.vector + side * STATION_BACK_MM + Vector3::z() * STATION_UP_MM;
            Isometry3::from_parts(
                Translation3::from(p),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
            )
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let probe_error = [0, 1].map(|_| offset(&mut rng, PROBE_RELATION_MM, PROBE_RELATION_DEG));
        HoleTrackers {
            trackers: [
                SimTracker::new(station(0, 30.0), TrackerModel::at500(), seed ^ 1),
                SimTracker::new(station(1, -120.0), TrackerModel::at500(), seed ^ 2),
            ],
            probe_error,
            rng,
        }
    }

    /// Tracker `side`'s station frame in the world.
    pub fn world_from_tracker(&self, side: usize) -> Isometry3<f64> {
        self.trackers[side.min(1)].world_from_tracker
    }

    /// Datum hole `id`'s centre on robot `side`'s skin as tracker `side`
    /// measures it (mm, its frame): the true centre, the adapter's centring
    /// and the tracker's noise.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`] for a hole the panel does not have.
    pub fn datum_hole(&mut self, twin: &Twin, side: usize, id: &str) -> Result<Point3, SimError> {
        let (p, n) = twin.panel.hole_true_in_world(id)?;
        let centre = if side == 0 {
            p
        } else {
            p - n.into_inner() * twin.geometry.panel.thickness_mm
        };
        // Centring across the hole: the draw's component along the normal
        // is the target's seat on the skin, taken as exact.
        let d = normal3(&mut self.rng) * ADAPTER_SIGMA_MM;
        let across = d - n.into_inner() * d.dot(&n);
        Ok(self.trackers[side.min(1)].measure(&(centre + across)))
    }

    /// Robot `k`'s tool frame as tracker `k` measures it through the probe
    /// (its frame): the true tool through the probe relation's error, the
    /// probe's position noise (the tracker's, at the probe) and orientation
    /// noise, carried to the tool point over the probe's lever.
    pub fn tool(&mut self, twin: &Twin, k: usize) -> Isometry3<f64> {
        let k = k.min(1);
        let reported = twin.true_tool(k) * self.probe_error[k].inverse();
        let lever = Translation3::new(-PROBE_LEVER_MM, 0.0, 0.0);
        let probe = reported * lever;
        let seen = self.trackers[k].measure(&Point3::from(probe.translation.vector));
        let turn =
            UnitQuaternion::from_scaled_axis(normal3(&mut self.rng) * PROBE_SIGMA_DEG.to_radians());
        let tracker_from_world = self.trackers[k].world_from_tracker.inverse();
        let probe_in_tracker = Isometry3::from_parts(
            Translation3::from(seen.coords),
            tracker_from_world.rotation * probe.rotation * turn,
        );
        probe_in_tracker * lever.inverse()
    }
}
