//! Tracker guidance: the paper's second, tracker-corrected positioning,
//! brought into the hole cycle ([`Tracker`], [`lateral_error`]).
//!
//! A laser tracker stands on each side of the panel. Once per run each one
//! registers the panel from its side: a target in a hole adapter at every
//! datum hole, fitted to the holes' nominal positions as the scanner's
//! referencing is (rigid fit, residual model). At every hole, with both
//! tools at the skin and the pressure feet still clear of it, each tracker
//! measures its robot's tool frame (a six-degree-of-freedom probe on the end
//! effector), and the robot is moved across its own tool axis by what is
//! left between its tool point and the hole, as its tracker registered it,
//! until it is within [`LATERAL_TOLERANCE_MM`] (at most
//! [`MAX_CORRECTIONS`] moves). The correction is taken in the tool's own
//! frame, so neither the trackers' placement in the world nor the robots'
//! base calibration enters it: the two tools meet because each is brought to
//! the same panel's holes.
//!
//! This module owns the tracker interface the cycle reads and the
//! correction's arithmetic. It does not own the sequence (the cycle's clamp
//! step) nor a tracker's driver: the twin implements [`Tracker`]
//! (`twin::TwinWorld`); no real tracker's interface is built yet.

use cell::hole::RobotId;
use geom::{Point3, Vector3};
use nalgebra::Isometry3;

use crate::RunnerError;

/// A tool point within this distance of its hole across the tool axis (mm)
/// is not corrected again: about a tracker's noise at a few metres and half
/// a robot's repeatability.
pub const LATERAL_TOLERANCE_MM: f64 = 0.03;

/// At most this many tracker-corrected moves per tool and hole: each move
/// lands with the robot's repeatability scatter, so the loop ends on the
/// last one whether or not it is within tolerance.
pub const MAX_CORRECTIONS: usize = 5;

/// Modelled time of one tracker reading of a tool (s): a 6DoF probe's
/// measurement at rest.
pub const TOOL_READING_S: f64 = 0.2;

/// Modelled time of measuring one datum hole with a target in a hole
/// adapter (s): the adapter set by hand and read.
pub const DATUM_READING_S: f64 = 15.0;

/// The laser trackers of a tracker-guided cell, one per side: tracker `k`
/// sees robot `k`'s tool and the panel from robot `k`'s side, each in its
/// own frame.
pub trait Tracker {
    /// The datum holes `ids` as tracker `side` measures them: the centre of
    /// each on the skin on robot `side`'s side (mm, tracker `side`'s frame).
    ///
    /// # Errors
    /// [`RunnerError::World`] when a hole cannot be measured (named).
    fn datum_holes(
        &mut self,
        side: RobotId,
        ids: &[String],
    ) -> Result<Vec<(String, Point3)>, RunnerError>;

    /// Robot `k`'s tool frame as tracker `k` measures it now (its probe's
    /// frame through the probe's calibrated relation to the tool): the tool
    /// point and the tool axis (X) in tracker `k`'s frame.
    ///
    /// # Errors
    /// [`RunnerError::World`] when the probe is not in view.
    fn tool(&mut self, k: RobotId) -> Result<Isometry3<f64>, RunnerError>;
}

/// Where `target` (a point in the tracker's frame) is from the measured
/// tool frame `tool_in_tracker`, across the tool axis, in the tool's own
/// frame: the lateral move (its X component is 0) that brings the tool
/// point onto the line through `target` along the tool axis.
pub fn lateral_error(tool_in_tracker: &Isometry3<f64>, target: &Point3) -> Vector3 {
    let local = tool_in_tracker.inverse_transform_point(target);
    Vector3::new(0.0, local.y, local.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn the_lateral_error_is_across_the_tool_axis_in_the_tools_frame() {
        // A tool at (10, 0, 0) with its axis along world Y (turned +90 deg
        // about Z: tool X = world Y, tool Y = world -X).
        let tool = Isometry3::from_parts(
            Translation3::new(10.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        // A target 5 mm further along the axis, 0.1 mm towards world -X and
        // 0.2 mm up.
        let target = Point3::new(9.9, 5.0, 0.2);
        let e = lateral_error(&tool, &target);
        assert!((e - Vector3::new(0.0, 0.1, 0.2)).norm() < 1e-12, "{e}");
        // Applied in the tool frame, the tool point lands on the target's
        // line along the axis.
        let moved = tool * Translation3::from(e);
        let left = lateral_error(&moved, &target);
        assert!(left.norm() < 1e-12, "{left}");
    }
}
