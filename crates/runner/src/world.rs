//! What differs between a real cell and its digital twin, as seen from the
//! hole cycle: [`World`]. Sensor readings are not part of it: the laser
//! distances and the scanner's hole centres always come through the device
//! bus, on the twin fed by the twin, exactly as on a real cell.

use crate::{Move, RunnerError, Tracker};
use cell::hole::{Hole, RobotId};
use devices::{Backend, Devices};

/// Where one robot's tool really was at a hole, on its side of the skin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolScore {
    /// Distance of the true tool point from the true hole (mm).
    pub position_mm: f64,
    /// Angle of the true tool axis from the true hole axis (degrees).
    pub normal_deg: f64,
}

/// Where both tools really were at a hole, clamped, while the master
/// drilled (the twin only knows).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// The drilling (master) tool on its side.
    pub master: ToolScore,
    /// The slave's tool on the far side.
    pub slave: ToolScore,
    /// Lateral offset of the slave's tool axis from the master's tool point,
    /// in the plane normal to the master's axis (mm).
    pub coaxiality_mm: f64,
    /// Angle between the two tool axes (degrees; 0 when they face each other).
    pub coaxiality_deg: f64,
}

/// The world around the controller.
pub trait World<B: Backend> {
    /// A robot reports done for `m` (its target in the world, rail
    /// position, motion and arm configuration, as commanded). Returns the
    /// move's modelled duration (s); a real cell returns 0 (its time is what
    /// the robot took). The twin moves its mirror of the robot the same way
    /// and feeds the devices what their sensors now see.
    ///
    /// # Errors
    /// [`RunnerError::World`] when the world cannot follow.
    fn moved(&mut self, m: &Move, devices: &mut Devices<B>) -> Result<f64, RunnerError>;

    /// The cell's modelled time went on by `modelled_s` (a set of moves or
    /// a process step): the twin's clock. A real cell ignores it.
    fn elapsed(&mut self, _modelled_s: f64) {}

    /// The cell's laser trackers, when it has them (tracker guidance,
    /// [`crate::tracker`]); none by default.
    fn tracker(&mut self) -> Option<&mut dyn Tracker> {
        None
    }

    /// Called before the `n`-th hole of this run (fault injection in tests).
    fn before_hole(&mut self, _n: usize, _devices: &mut Devices<B>) {}

    /// Both tools against the truth at `hole` now (robot `master`
    /// drilling), when the world knows the truth (with the devices as they
    /// are now: the twin reads the feet's forces from them).
    ///
    /// # Errors
    /// [`RunnerError::World`] when the truth cannot be read.
    fn score(
        &mut self,
        _master: RobotId,
        _hole: &Hole,
        _devices: &mut Devices<B>,
    ) -> Result<Option<Score>, RunnerError> {
        Ok(None)
    }
}

/// A real cell: moves take the robots' own time, sensors are the devices'.
#[derive(Debug, Clone, Copy, Default)]
pub struct RealCell;

impl<B: Backend> World<B> for RealCell {
    fn moved(&mut self, _m: &Move, _devices: &mut Devices<B>) -> Result<f64, RunnerError> {
        Ok(0.0)
    }
}
