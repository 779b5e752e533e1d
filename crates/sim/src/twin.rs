//! The digital twin of a cell, built from the cell's own geometry
//! ([`CellGeometry`], read from the same cell description `tandem run`
//! reads): the two robots on their rails with their errors, the panel with its
//! fixture error, the laser displacement sensors and the line scanner on the
//! end effector, and the tracker session that calibrates the bases.
//!
//! The twin's error sources and their magnitudes live here and in the
//! sibling modules ([`ErrorModel`], [`SimPanel`], [`LaserSensors`],
//! [`LineScanner`]); the layout is the cell's. The shipped twin cell is
//! [`TWIN_CELL_TOML`] (`data/cell/twin.toml`).
//!
//! What the controller may know of the twin is its geometry (nominal) and
//! what the devices report; the truth (where the tools really are) is for
//! moving the robots' mirrors and for scoring.

use cell::hole::{Hole, Program};
use cell::layout::CellGeometry;
use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::panel::{PanelSpec, SimPanel};
use crate::robot::{ErrorModel, SimError, SimRobot};
use crate::sensors::{LaserSensors, LineScanner};
use crate::session::{SessionSpec, SessionTruth, generate_with};

/// The twin's cell description (`data/cell/twin.toml`): what `tandem demo`
/// builds its twin from without `--config`, and what `tandem config twin`
/// prints.
pub const TWIN_CELL_TOML: &str = include_str!("../../../data/cell/twin.toml");

/// The twin's own choices on top of the cell geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct TwinSpec {
    /// Seed of everything random.
    pub seed: u64,
    /// The robots' errors.
    pub errors: ErrorModel,
    /// The panel's fixture error: position (mm) and rotation (degrees),
    /// each a random direction of this size; default 1 mm and 0.05 deg.
    pub fixture_error: (f64, f64),
    /// Datum holes on the panel; default 8 (the most the panel model places).
    pub reference_holes: usize,
}

impl TwinSpec {
    /// The default twin under `seed`.
    pub fn new(seed: u64) -> TwinSpec {
        TwinSpec {
            seed,
            errors: ErrorModel::default(),
            fixture_error: (1.0, 0.05),
            reference_holes: 8,
        }
    }
}

/// Where a tool really was at a hole, against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoleScore {
    /// Distance of the true tool point from the true hole (mm).
    pub position_mm: f64,
    /// Angle of the true tool axis from the true hole axis (degrees).
    pub normal_deg: f64,
}

/// Both tools at one hole against the truth ([`Twin::score_pair`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairScore {
    /// The drilling (master) tool on its side.
    pub master: HoleScore,
    /// The other (slave) tool on the far side of the skin.
    pub slave: HoleScore,
    /// Lateral offset of the slave's tool axis from the master's tool point
    /// (mm), see [`coaxiality`].
    pub coaxiality_mm: f64,
    /// Angle between the two tool axes (degrees), 0 when they face each other.
    pub coaxiality_deg: f64,
}

/// The digital twin of one cell.
#[derive(Debug, Clone)]
pub struct Twin {
    /// The cell as the controller is told it is (nominal).
    pub geometry: CellGeometry,
    /// The two robots (nominal and true kinematics), robot 1 first.
    pub robots: [SimRobot; 2],
    /// The panel (nominal and true placement).
    pub panel: SimPanel,
    /// The laser displacement sensors (the cell's mounting, the twin's noise).
    pub lasers: LaserSensors,
    /// The line scanner.
    pub scanner: LineScanner,
    spec: TwinSpec,
    rng: ChaCha8Rng,
}

impl Twin {
    /// The twin of `geometry` under `spec`.
    ///
    /// # Errors
    /// [`SimError::InvalidSpec`] when the panel shape or the fixture error
    /// is unusable.
    pub fn new(geometry: &CellGeometry, spec: &TwinSpec) -> Result<Twin, SimError> {
        let session = SessionSpec {
            errors: spec.errors,
            ..SessionSpec::for_cell(geometry, spec.seed)
        };
        let robots = session.robots(&geometry.model);
        let shape = &geometry.panel;
        let panel_spec = PanelSpec {
            radius_mm: shape.radius_mm,
            arc_deg: shape.arc_deg,
            length_mm: shape.length_mm,
            thickness_mm: shape.thickness_mm,
            reference_holes: spec.reference_holes,
            ..PanelSpec::default()
        };
        let (fix_mm, fix_deg) = spec.fixture_error;
        let panel = SimPanel::new(
            panel_spec,
            geometry.world_from_panel,
            fix_mm,
            fix_deg,
            spec.seed,
        )?;
        let lasers = LaserSensors {
            offsets_mm: geometry.end_effector.lasers_in_tool,
            ..LaserSensors::default()
        };
        Ok(Twin {
            geometry: geometry.clone(),
            robots,
            panel,
            lasers,
            scanner: LineScanner::default(),
            rng: ChaCha8Rng::seed_from_u64(spec.seed ^ 0xDE40),
            spec: spec.clone(),
        })
    }

    /// Measures the tracker session on the twin's own robots (the files a
    /// calibrator would measure, and the truth beside them).
    ///
    /// # Errors
    /// [`SimError`] when a measuring pose cannot be reached.
    pub fn tracker_session(&mut self) -> Result<(Vec<(String, String)>, SessionTruth), SimError> {
        let session = SessionSpec {
            errors: self.spec.errors,
            ..SessionSpec::for_cell(&self.geometry, self.spec.seed)
        };
        generate_with(&session, &mut self.robots)
    }

    /// The program the demo drills: the panel's datum holes and its first
    /// `n` production holes, alternating the drilling side by hole.
    pub fn program(&self, n: usize) -> Program {
        let panel = &self.panel;
        let thickness = panel.spec.thickness_mm;
        let mut holes = Vec::new();
        for h in panel.reference_holes() {
            holes.push(Hole {
                id: h.id.clone(),
                position: h.position,
                normal: h.normal,
                diameter_mm: 4.9,
                fastener: "NAS1097AD6".into(),
                stack_mm: thickness,
                side: 1,
                reference: true,
            });
        }
        for (k, h) in panel.production_holes().take(n).enumerate() {
            let side = if k % 2 == 0 { 1 } else { 2 };
            let (position, normal) = if side == 1 {
                (h.position, h.normal)
            } else {
                (h.position - h.normal.into_inner() * thickness, -h.normal)
            };
            holes.push(Hole {
                id: h.id.clone(),
                position,
                normal,
                diameter_mm: 4.9,
                fastener: "NAS1097AD6".into(),
                stack_mm: thickness,
                side,
                reference: false,
            });
        }
        Program {
            source: "twin panel".into(),
            holes,
        }
    }

    /// Moves robot `k` (0 or 1) as its controller would for a command to
    /// `flange_in_world` (through the nominal model) at rail position
    /// `e1_mm`, linear or not, in arm configuration `config`; returns the
    /// move's modelled duration (s).
    ///
    /// # Errors
    /// [`SimError`] when the target is out of reach in that configuration.
    pub fn move_robot(
        &mut self,
        k: usize,
        flange_in_world: &Isometry3<f64>,
        e1_mm: f64,
        linear: bool,
        config: Option<geom::frame::ArmConfig>,
    ) -> Result<f64, SimError> {
        if linear {
            self.robots[k].move_lin(flange_in_world, Some(e1_mm), config)
        } else {
            self.robots[k].move_ptp(flange_in_world, Some(e1_mm), config)
        }
    }

    /// The true tool frame of robot `k` in the world, with the robot's
    /// repeatability noise drawn afresh.
    pub fn true_tool(&mut self, k: usize) -> Isometry3<f64> {
        self.robots[k].flange_in_world() * self.geometry.end_effector.flange_from_tool()
    }

    /// The four laser distances robot `k`'s end effector reads now (mm).
    ///
    /// # Errors
    /// [`SimError`] when a beam misses the panel or is out of range.
    pub fn laser_distances(&mut self, k: usize) -> Result<[f64; 4], SimError> {
        let tool = self.true_tool(k);
        self.lasers.measure(&mut self.rng, &tool, &self.panel)
    }

    /// What robot `k`'s line scanner would report now: the datum hole in its
    /// field nearest the tool axis, in its image coordinates along the end
    /// effector's scanner axes (mm); `None` when
    /// no datum hole is in the field.
    pub fn scanner_in_view(&mut self, k: usize) -> Option<(f64, f64)> {
        let tool = self.true_tool(k);
        let nearest = self
            .panel
            .reference_holes()
            .filter_map(|h| {
                let p = self.scanner.exact_hole(&tool, &self.panel, &h.id).ok()?;
                Some((h.id.clone(), p.y * p.y + p.z * p.z))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let p = self
            .scanner
            .find_hole(&mut self.rng, &tool, &self.panel, &nearest.0)
            .ok()?;
        let [sx, sy] = self.geometry.end_effector.scanner_axes_in_tool;
        Some((p.coords.dot(&sx), p.coords.dot(&sy)))
    }

    /// Robot `k`'s true tool point and axis now against the true hole, seen
    /// from the side `hole.side` drills from.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`] when the panel has no hole of that id.
    pub fn score(&mut self, k: usize, hole: &Hole) -> Result<HoleScore, SimError> {
        let tool = self.true_tool(k);
        self.score_tool(&tool, hole, hole.side)
    }

    /// Both tools at `hole` now, the master (`master`, 0 or 1) drilling from
    /// `hole.side` and the other robot on the far side, against the truth:
    /// each tool's position and axis error on its own side of the skin, and
    /// how coaxial the two tools are. Each tool is read once (one draw of
    /// its repeatability noise), so the three figures describe the same
    /// instant.
    ///
    /// The coaxiality offset is where the slave's tool axis crosses the plane
    /// through the master's tool point normal to the master's axis, measured
    /// from the master's tool point (mm); the angle is between the slave's
    /// axis and the master's axis reversed (degrees): both 0 when the two
    /// tools face each other on one line.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`] when the panel has no hole of that id.
    pub fn score_pair(&mut self, master: usize, hole: &Hole) -> Result<PairScore, SimError> {
        let master_tool = self.true_tool(master);
        let slave_tool = self.true_tool(1 - master);
        let far_side = if hole.side == 1 { 2 } else { 1 };
        let (coaxiality_mm, coaxiality_deg) = coaxiality(&master_tool, &slave_tool);
        Ok(PairScore {
            master: self.score_tool(&master_tool, hole, hole.side)?,
            slave: self.score_tool(&slave_tool, hole, far_side)?,
            coaxiality_mm,
            coaxiality_deg,
        })
    }

    /// A tool frame against the true hole `hole.id`, seen from `side`.
    fn score_tool(
        &self,
        tool: &Isometry3<f64>,
        hole: &Hole,
        side: u8,
    ) -> Result<HoleScore, SimError> {
        let (p, n) = self.panel.hole_true_in_world(&hole.id)?;
        let (true_point, true_normal): (Point3, Vector3) = if side == 1 {
            (p, n.into_inner())
        } else {
            (p - n.into_inner() * hole.stack_mm, -n.into_inner())
        };
        let tcp = Point3::from(tool.translation.vector);
        let axis = tool.rotation * Vector3::x();
        Ok(HoleScore {
            position_mm: (tcp - true_point).norm(),
            normal_deg: axis.angle(&-true_normal).to_degrees(),
        })
    }
}

/// How far two tools facing each other are from one common axis: the
/// lateral offset (mm) of `slave`'s axis from `master`'s tool point, in the
/// plane through that point normal to `master`'s axis, and the angle
/// (degrees) between `slave`'s axis and `master`'s reversed. Tool axes are
/// the frames' X. Axes at right angles (never met by two clamped tools)
/// give an infinite offset.
pub fn coaxiality(master: &Isometry3<f64>, slave: &Isometry3<f64>) -> (f64, f64) {
    let a_m = master.rotation * Vector3::x();
    let a_s = slave.rotation * Vector3::x();
    let p_m = master.translation.vector;
    let p_s = slave.translation.vector;
    let angle = a_s.angle(&-a_m).to_degrees();
    let cos = a_s.dot(&a_m);
    if cos.abs() < 1e-9 {
        return (f64::INFINITY, angle);
    }
    let t = (p_m - p_s).dot(&a_m) / cos;
    let crossing = p_s + a_s * t;
    ((crossing - p_m).norm(), angle)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A tool at `p` whose axis (X) points along `axis`.
    fn tool(p: [f64; 3], axis: Vector3) -> Isometry3<f64> {
        let r = UnitQuaternion::rotation_between(&Vector3::x(), &axis).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
        });
        Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), r)
    }

    #[test]
    fn tools_facing_each_other_on_one_line_are_coaxial() {
        // The master at the skin looking +X, the slave 3 mm on looking -X.
        let m = tool([100.0, 20.0, 5.0], Vector3::x());
        let s = tool([103.0, 20.0, 5.0], -Vector3::x());
        let (mm, deg) = coaxiality(&m, &s);
        assert!(mm < 1e-9 && deg < 1e-9, "{mm} mm, {deg} deg");
    }

    #[test]
    fn a_sideways_slave_is_off_by_its_offset_and_a_tilted_one_by_its_crossing() {
        let m = tool([0.0, 0.0, 0.0], Vector3::x());
        let s = tool([3.0, 0.12, -0.05], -Vector3::x());
        let (mm, deg) = coaxiality(&m, &s);
        assert!((mm - 0.13).abs() < 1e-9, "{mm}");
        assert!(deg < 1e-9);
        // Tilted by 1 deg about -Z, through a point 0.1 mm aside (+Y): its
        // axis, (-cos, +sin, 0), crosses the master's plane 3 mm back at
        // 0.1 + 3 tan(1 deg) mm from the tool point.
        let a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -1f64.to_radians());
        let s = tool([3.0, 0.1, 0.0], a * -Vector3::x());
        let (mm, deg) = coaxiality(&m, &s);
        let want = 0.1 + 3.0 * 1f64.to_radians().tan();
        assert!((mm - want).abs() < 1e-9, "{mm} against {want}");
        assert!((deg - 1.0).abs() < 1e-9, "{deg}");
    }
}
