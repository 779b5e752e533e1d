//! The cell geometry: one type, [`CellGeometry`], for everything that says
//! where things are in a cell: each robot's rail in the world and its
//! measured direction of travel, the calibration station and
//! `base1_from_base2`, the end effector (tool point, tool length, approach
//! standoff, laser sensor mounting, scanner axes), and the panel's nominal
//! placement and shape.
//!
//! It is built from the cell config (the `[layout]` and `[end_effector]`
//! tables) and the calibration file; the planner, the hole cycle, the HMI's
//! cell view and the digital twin read it. The twin adds its errors to it;
//! this module holds no twin constants.
//!
//! # Frames
//!
//! - World: X across the cell from robot 1 towards robot 2, Y along the
//!   rails, Z up (as the shipped `data/cell/twin.toml` lays it out; any
//!   right-handed world works).
//! - `world_from_rail[k]`: robot `k + 1`'s rail frame, its base frame at
//!   `E1 = 0`, in the world (nominal, as installed).
//! - Base `k` at rail position `e`: `world_from_rail[k] * rail_from_base(e)`
//!   (the robot model's rail axis) for planning and commanding; for mapping
//!   between the two robots the *measured* rail direction
//!   ([`RailGeometry::direction_in_base`]) moves the calibrated bases from
//!   the station ([`CellGeometry::base2_from_base1`]).
//! - Tool: the flange frame moved `tool_length_mm` along flange X; the tool
//!   axis (flange X) points into the skin.
//! - Panel: the program's hole coordinates; `world_from_panel` places it.
//!
//! # Identified robot models
//!
//! `model` is the nominal model the robot controllers believe. A robot may
//! also have an identified model ([`CellGeometry::identified_models`],
//! `tandem calib robot --out`), a [`ChainModel`] whose base is the robot's
//! calibrated base frame. [`CellGeometry::command_in_base`] then solves the
//! joints with the identified model and commands the pose the nominal model
//! maps to them (pose pre-compensation), so the controller's own inverse
//! kinematics lands on the identified joints.

use geom::{Point3, Vector3};
use kin::RobotModel;
use kin::body::EndEffector;
use kin::chain::ChainModel;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};

/// A bad number or frame in a cell geometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cell geometry {field}: {problem}")]
pub struct GeometryError {
    /// The field, e.g. `world_from_rail[1]` or `end_effector.tool_length_mm`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

fn bad(field: impl Into<String>, problem: impl Into<String>) -> GeometryError {
    GeometryError {
        field: field.into(),
        problem: problem.into(),
    }
}

/// One robot's rail as measured: the direction its base travels in, and its
/// straightness.
#[derive(Debug, Clone, PartialEq)]
pub struct RailGeometry {
    /// Unit direction of travel of the base, in the base frame at the
    /// calibration station (from `calib rail`; the model's nominal axis when
    /// the rail was not measured).
    pub direction_in_base: Unit<Vector3>,
    /// Whether `direction_in_base` was measured (false: the model's axis).
    pub measured: bool,
    /// The straightness table of `calib rail`: per measured position, travel
    /// from the first position (mm) and the deviation from the fitted line,
    /// vertical and lateral (mm). Informative: the controller works each batch
    /// from one rail position, so the straightness error is common to a
    /// batch's datum holes and holes and the referencing takes it out.
    pub straightness: Vec<RailDeviation>,
}

/// One row of a rail's straightness table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RailDeviation {
    /// Travel from the first measured position (mm).
    pub along_mm: f64,
    /// Vertical deviation from the fitted line (mm).
    pub vertical_mm: f64,
    /// Lateral deviation from the fitted line (mm).
    pub lateral_mm: f64,
}

/// The panel's nominal shape: a section of a fuselage skin, a cylinder about
/// the panel's Y axis whose outer surface passes through the panel origin
/// with outward normal +X there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanelShape {
    /// Outer skin radius (mm).
    pub radius_mm: f64,
    /// Angle the section spans around its axis (degrees).
    pub arc_deg: f64,
    /// Length along the axis (mm).
    pub length_mm: f64,
    /// Skin thickness (mm).
    pub thickness_mm: f64,
}

/// The end effector, the same on both robots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndEffectorGeometry {
    /// Flange to the tool point along flange X (mm): at the clamp pose the
    /// tool point is on the skin.
    pub tool_length_mm: f64,
    /// Radius of the end effector's collision capsule (mm).
    pub radius_mm: f64,
    /// Distance from the skin along the tool axis at which a hole is
    /// approached, its normal measured and corrected, and from which it is
    /// left (mm).
    pub approach_standoff_mm: f64,
    /// Where each of the four laser displacement sensors' beams starts, in
    /// the tool frame (mm), sensors 1 to 4; the beams point along tool +X.
    pub lasers_in_tool: [Point3; 4],
    /// The line scanner's image x and y axes in the tool frame (unit): a
    /// reading `(x, y)` is the point `x * scanner_x + y * scanner_y` on the
    /// skin plane through the tool point.
    pub scanner_axes_in_tool: [Unit<Vector3>; 2],
}

impl EndEffectorGeometry {
    /// The tool frame in the flange frame.
    pub fn flange_from_tool(&self) -> Isometry3<f64> {
        Translation3::new(self.tool_length_mm, 0.0, 0.0).into()
    }

    /// The collision capsule the planner checks.
    pub fn capsule(&self) -> EndEffector {
        EndEffector {
            length_mm: self.tool_length_mm,
            radius_mm: self.radius_mm,
        }
    }

    /// A scanner reading `(x, y)` as a point in the tool frame.
    pub fn scanner_point(&self, x_mm: f64, y_mm: f64) -> Point3 {
        let [ax, ay] = self.scanner_axes_in_tool;
        Point3::from(ax.into_inner() * x_mm + ay.into_inner() * y_mm)
    }
}

/// Where everything is in a cell: one type for the planner, the hole cycle,
/// the operator views and the twin.
#[derive(Debug, Clone, PartialEq)]
pub struct CellGeometry {
    /// The robots' model (both robots are the same type).
    pub model: RobotModel,
    /// Each robot's rail frame (its base at `E1 = 0`) in the world, robot 1 first.
    pub world_from_rail: [Isometry3<f64>; 2],
    /// Each robot's rail as measured, robot 1 first.
    pub rails: [RailGeometry; 2],
    /// Rail position both robots stood at while the tracker measured the
    /// common points of the base calibration (mm).
    pub station_e1_mm: f64,
    /// Maps BASE2 to BASE1 coordinates, both bases at the station (the
    /// calibration); `None` before a calibration exists (planning needs none).
    pub base1_from_base2: Option<Isometry3<f64>>,
    /// The panel frame in the world (nominal placement).
    pub world_from_panel: Isometry3<f64>,
    /// The panel's nominal shape.
    pub panel: PanelShape,
    /// The end effector.
    pub end_effector: EndEffectorGeometry,
    /// Smallest allowed surface distance between the two robots' capsules (mm).
    pub min_clearance_mm: f64,
    /// Each robot's identified kinematic model, robot 1 first; `None`: the
    /// robot is commanded through `model` alone (see the module documentation).
    pub identified_models: [Option<ChainModel>; 2],
}

/// What to command a robot for a flange pose ([`CellGeometry::command_in_base`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Commanded {
    /// The joints the robot should reach (degrees).
    pub joints_deg: [f64; 6],
    /// The flange pose to command, in the robot's base (what the nominal
    /// model maps to `joints_deg`).
    pub flange_in_base: Isometry3<f64>,
}

/// A rail frame with no straightness table, along the model's axis.
pub fn nominal_rail(model: &RobotModel) -> RailGeometry {
    RailGeometry {
        direction_in_base: Unit::new_normalize(model.rail_axis()),
        measured: false,
        straightness: Vec::new(),
    }
}

/// The convex hull of `points`, counter-clockwise, without collinear points
/// (Andrew's monotone chain); non-finite points are left out.
fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.retain(|p| p[0].is_finite() && p[1].is_finite());
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
    for pass in [points.clone(), points.into_iter().rev().collect()] {
        let floor = hull.len();
        for p in pass {
            while hull.len() >= floor + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

fn isometry_finite(iso: &Isometry3<f64>) -> bool {
    iso.translation.vector.iter().all(|v| v.is_finite())
        && iso.rotation.coords.iter().all(|v| v.is_finite())
}

impl CellGeometry {
    /// The panel's outline seen from above: the convex hull of its skin
    /// (outer and inner surface, at its nominal placement) projected on the
    /// world's x y plane, counter-clockwise (mm). A section of a cylinder
    /// under 180 degrees is the union of its straight lines along the axis,
    /// so the hull of their ends, sampled every degree or finer around the
    /// arc, is its true outline to within the sampling's chord error.
    pub fn panel_outline_mm(&self) -> Vec<[f64; 2]> {
        let p = &self.panel;
        let half = p.arc_deg.to_radians() / 2.0;
        let steps = (p.arc_deg.ceil().max(1.0) as usize).min(360);
        let mut points = Vec::with_capacity(4 * (steps + 1));
        for i in 0..=steps {
            let phi = -half + 2.0 * half * i as f64 / steps as f64;
            for r in [p.radius_mm, p.radius_mm - p.thickness_mm] {
                for y in [-p.length_mm / 2.0, p.length_mm / 2.0] {
                    let on_skin = Point3::new(-p.radius_mm + r * phi.cos(), y, r * phi.sin());
                    let w = self.world_from_panel * on_skin;
                    points.push([w.x, w.y]);
                }
            }
        }
        convex_hull(points)
    }

    /// Checks every number: finite frames, positive lengths, a unit rail
    /// direction within 5 degrees of the model's axis, lasers not collinear.
    ///
    /// # Errors
    /// [`GeometryError`] naming the field.
    pub fn validate(&self) -> Result<(), GeometryError> {
        for (k, iso) in self.world_from_rail.iter().enumerate() {
            if !isometry_finite(iso) {
                return Err(bad(format!("world_from_rail[{k}]"), "not finite"));
            }
        }
        if !isometry_finite(&self.world_from_panel) {
            return Err(bad("world_from_panel", "not finite"));
        }
        for (k, chain) in self.identified_models.iter().enumerate() {
            if let Some(c) = chain {
                let n = &c.nominal;
                if n.opw_mm != self.model.opw_mm
                    || n.offsets_deg != self.model.offsets_deg
                    || n.sign_corrections != self.model.sign_corrections
                    || n.limits_deg != self.model.limits_deg
                {
                    return Err(bad(
                        format!("identified_models[{k}]"),
                        format!(
                            "identified for a robot whose nominal model ({}) is not the cell's ({})",
                            n.name, self.model.name
                        ),
                    ));
                }
            }
        }
        if let Some(b) = &self.base1_from_base2
            && !isometry_finite(b)
        {
            return Err(bad("base1_from_base2", "not finite"));
        }
        let axis = Unit::new_normalize(self.model.rail_axis());
        for (k, r) in self.rails.iter().enumerate() {
            let d = r.direction_in_base.into_inner();
            if !d.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("rails[{k}].direction_in_base"), "not finite"));
            }
            let angle = d.angle(&axis).to_degrees();
            if angle > 5.0 {
                return Err(bad(
                    format!("rails[{k}].direction_in_base"),
                    format!(
                        "{angle:.2} deg from the model's rail axis (more than 5 deg): not this robot's rail"
                    ),
                ));
            }
        }
        if !self.station_e1_mm.is_finite() {
            return Err(bad("station_e1_mm", "must be finite"));
        }
        if let Some(r) = self.model.rail
            && !(r.min_mm..=r.max_mm).contains(&self.station_e1_mm)
        {
            return Err(bad(
                "station_e1_mm",
                format!(
                    "{} mm is outside the rail's travel {} .. {} mm",
                    self.station_e1_mm, r.min_mm, r.max_mm
                ),
            ));
        }
        let p = &self.panel;
        for (field, v) in [
            ("panel.radius_mm", p.radius_mm),
            ("panel.arc_deg", p.arc_deg),
            ("panel.length_mm", p.length_mm),
            ("panel.thickness_mm", p.thickness_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("{v} must be positive and finite")));
            }
        }
        let e = &self.end_effector;
        if !(e.tool_length_mm.is_finite() && e.tool_length_mm > 0.0) {
            return Err(bad(
                "end_effector.tool_length_mm",
                format!("{} must be positive and finite", e.tool_length_mm),
            ));
        }
        for (field, v) in [
            ("end_effector.radius_mm", e.radius_mm),
            ("end_effector.approach_standoff_mm", e.approach_standoff_mm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v} must be finite and not negative")));
            }
        }
        for (i, l) in e.lasers_in_tool.iter().enumerate() {
            if !l.coords.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("end_effector.lasers[{i}]"), "not finite"));
            }
        }
        // The normal needs the beams' feet to span the plane across the tool
        // axis: the smaller spread of their (y, z) about the centroid.
        let n = e.lasers_in_tool.len() as f64;
        let (my, mz) = e
            .lasers_in_tool
            .iter()
            .fold((0.0, 0.0), |(y, z), p| (y + p.y / n, z + p.z / n));
        let (syy, szz, syz) = e
            .lasers_in_tool
            .iter()
            .fold((0.0, 0.0, 0.0), |(a, b, c), p| {
                let (dy, dz) = (p.y - my, p.z - mz);
                (a + dy * dy / n, b + dz * dz / n, c + dy * dz / n)
            });
        let half_trace = (syy + szz) / 2.0;
        let smaller = half_trace - (((syy - szz) / 2.0).powi(2) + syz * syz).sqrt();
        if smaller < 1.0 {
            return Err(bad(
                "end_effector.lasers",
                "the four beams are (nearly) collinear across the tool axis: no surface normal from them",
            ));
        }
        let [sx, sy] = e.scanner_axes_in_tool;
        if sx.dot(&sy).abs() > 1e-3 || sx.x.abs() > 1e-3 || sy.x.abs() > 1e-3 {
            return Err(bad(
                "end_effector.scanner_axes",
                "must be perpendicular to each other and to the tool axis (tool X)",
            ));
        }
        if !(self.min_clearance_mm.is_finite() && self.min_clearance_mm >= 0.0) {
            return Err(bad("min_clearance_mm", "must be finite and not negative"));
        }
        if let Some(r) = self.model.rail
            && !(r.speed_mm_s.is_finite()
                && r.speed_mm_s > 0.0
                && r.accel_mm_s2.is_finite()
                && r.accel_mm_s2 > 0.0)
        {
            return Err(bad("model.rail", "speed and acceleration must be positive"));
        }
        Ok(())
    }

    /// Robot `k`'s (0 or 1) base in the world at rail position `e1_mm`,
    /// nominal: how the robot itself places its base (what it is commanded in).
    pub fn world_from_base(&self, k: usize, e1_mm: f64) -> Isometry3<f64> {
        self.world_from_rail[k] * self.model.rail_from_base(e1_mm)
    }

    /// Every within-limit joint solution of robot `k` (0 or 1) for its
    /// flange at `flange_in_base`: through its identified model when it has
    /// one, else the nominal model.
    pub fn joint_solutions(&self, k: usize, flange_in_base: &Isometry3<f64>) -> Vec<[f64; 6]> {
        match self.identified_models.get(k).and_then(Option::as_ref) {
            Some(chain) => chain.inverse(flange_in_base),
            None => self
                .model
                .inverse(flange_in_base)
                .into_iter()
                .filter(|s| s.within_limits)
                .map(|s| s.joints_deg)
                .collect(),
        }
    }

    /// What to command robot `k` (0 or 1) for its flange to be at
    /// `flange_in_base`: of the within-limit joints
    /// ([`joint_solutions`](Self::joint_solutions)), those in `near`'s arm
    /// configuration (KUKA Status and Turn) when there are any, and of them
    /// the nearest `near` (the first solution without `near`); and the pose
    /// the nominal model maps to them. Without an identified model that pose
    /// is `flange_in_base` itself. `None` when no solution is within the
    /// limits.
    pub fn command_in_base(
        &self,
        k: usize,
        flange_in_base: &Isometry3<f64>,
        near: Option<&[f64; 6]>,
    ) -> Option<Commanded> {
        let all = self.joint_solutions(k, flange_in_base);
        let want = near.map(|n| self.model.arm_config(n));
        let same: Vec<[f64; 6]> = all
            .iter()
            .copied()
            .filter(|q| Some(self.model.arm_config(q)) == want)
            .collect();
        let pool = if same.is_empty() { all } else { same };
        let distance = |q: &[f64; 6]| -> f64 {
            near.map_or(0.0, |n| {
                q.iter().zip(n).map(|(a, b)| (a - b) * (a - b)).sum::<f64>()
            })
        };
        let q = pool
            .into_iter()
            .min_by(|a, b| distance(a).total_cmp(&distance(b)))?;
        let commanded = if self.identified_models.get(k).is_some_and(Option::is_some) {
            self.model.forward(&q)
        } else {
            *flange_in_base
        };
        Some(Commanded {
            joints_deg: q,
            flange_in_base: commanded,
        })
    }

    /// The flange pose robot `k` reaches at `joints_deg` and rail position
    /// `e1_mm`, in the world, as the cell believes it: through the
    /// identified model when the robot has one, else the nominal model.
    pub fn believed_flange_in_world(
        &self,
        k: usize,
        joints_deg: &[f64; 6],
        e1_mm: f64,
    ) -> Isometry3<f64> {
        let in_base = match self.identified_models.get(k).and_then(Option::as_ref) {
            Some(chain) => chain.forward(joints_deg),
            None => self.model.forward(joints_deg),
        };
        self.world_from_base(k, e1_mm) * in_base
    }

    /// Robot `k`'s base at `e1_mm` in its base at the calibration station,
    /// along the measured rail direction.
    pub fn station_base_from_base(&self, k: usize, e1_mm: f64) -> Isometry3<f64> {
        let d = self.rails[k].direction_in_base.into_inner();
        Isometry3::from_parts(
            Translation3::from(d * (e1_mm - self.station_e1_mm)),
            UnitQuaternion::identity(),
        )
    }

    /// `base2_from_base1` with robot 1's base at `e1_mm` and robot 2's at
    /// `e2_mm`: the calibration moved from the station along each rail's
    /// measured direction.
    ///
    /// # Errors
    /// [`GeometryError`] when the geometry has no calibration.
    pub fn base2_from_base1(
        &self,
        e1_mm: f64,
        e2_mm: f64,
    ) -> Result<Isometry3<f64>, GeometryError> {
        let cal = self
            .base1_from_base2
            .ok_or_else(|| bad("base1_from_base2", "no calibration loaded"))?;
        let b1_from_b2 = self.station_base_from_base(0, e1_mm).inverse()
            * cal
            * self.station_base_from_base(1, e2_mm);
        Ok(b1_from_b2.inverse())
    }

    /// Robot `to`'s base (at `e_to`) from robot `from`'s base (at `e_from`).
    ///
    /// # Errors
    /// [`GeometryError`] when the geometry has no calibration.
    pub fn base_from_base(
        &self,
        to: usize,
        e_to: f64,
        from: usize,
        e_from: f64,
    ) -> Result<Isometry3<f64>, GeometryError> {
        match (to, from) {
            (1, 0) => self.base2_from_base1(e_from, e_to),
            (0, 1) => Ok(self.base2_from_base1(e_to, e_from)?.inverse()),
            _ => Ok(Isometry3::identity()),
        }
    }
}
