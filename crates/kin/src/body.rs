//! The robot's body as capsules, for minimum-distance checks robot-robot and
//! robot-panel at every planned pose.
//!
//! Capsules, in the base frame: the base column (fixed, from the floor to the
//! shoulder height), the upper arm (A2 to A3), the forearm (A3 to the wrist
//! centre; the small elbow offset lies inside it), the wrist (wrist centre to
//! the flange), and optionally the end effector along the flange's X axis.
//! Radii come from the model file. This module owns the body model; distances
//! are [`crate::collision`]'s.

use geom::Point3;
use nalgebra::Isometry3;

use crate::collision::{Capsule, CollisionError};
use crate::model::RobotModel;

/// An end effector as one capsule along the flange's X axis (out of the flange).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndEffector {
    /// Length from the flange (mm).
    pub length_mm: f64,
    /// Radius (mm).
    pub radius_mm: f64,
}

impl RobotModel {
    /// The body's capsules in `frame_from_base` (identity for the base frame),
    /// at the given joints, with the end effector if any.
    pub fn capsules(
        &self,
        joints_deg: &[f64; 6],
        frame_from_base: &Isometry3<f64>,
        end_effector: Option<EndEffector>,
    ) -> Result<Vec<Capsule>, CollisionError> {
        let [_, shoulder, elbow, _, wrist, _] = self.arm_points(joints_deg);
        let flange = self.forward(joints_deg);
        let r = self.link_radii_mm;
        let p = |v: nalgebra::Vector3<f64>| Point3::from(v);
        let column_top = Point3::new(0.0, 0.0, self.opw_mm.c1);
        let mut out = vec![
            Capsule::new(Point3::origin(), column_top, r[0])?,
            Capsule::new(column_top, p(shoulder), r[1])?,
            Capsule::new(p(shoulder), p(elbow), r[1])?,
            Capsule::new(p(elbow), p(wrist), r[2])?,
            Capsule::new(p(wrist), Point3::from(flange.translation.vector), r[3])?,
        ];
        if let Some(e) = end_effector {
            let tip = flange * Point3::new(e.length_mm, 0.0, 0.0);
            out.push(Capsule::new(
                Point3::from(flange.translation.vector),
                tip,
                e.radius_mm.max(r[4]),
            )?);
        }
        Ok(out
            .into_iter()
            .map(|c| c.transformed(frame_from_base))
            .collect())
    }
}
