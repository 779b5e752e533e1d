//! The digital twin of a cell, built from the cell's own geometry
//! ([`CellGeometry`], read from the same cell description `tandem run`
//! reads): the two robots on their rails with their errors, the panel with its
//! fixture error, the laser displacement sensors and the line scanner on the
//! end effector, and the tracker session that calibrates the bases.
//!
//! The twin's error sources and their magnitudes live here (the mounting
//! errors of tool and sensors, [`Mounting`]) and in the sibling modules
//! ([`ErrorModel`] and [`crate::errors`], [`SimPanel`] and [`SkinErrors`],
//! [`LaserSensors`], [`LineScanner`], the tracker's [`TrackerModel`]);
//! [`Twin::error_sources`] lists them all with their switches, magnitudes
//! and sources. The layout is the cell's. The shipped twin cell is
//! [`TWIN_CELL_TOML`] (`data/cell/twin.toml`).
//!
//! **The twin's clock** ([`Twin::clock_s`]) is the cell's modelled time
//! since the run began, as its caller advances it ([`Twin::advance_clock`]:
//! the twin world adds each commanded move's and process step's modelled
//! duration); the rail's thermal growth is evaluated at it. The tracker
//! session is measured at time 0.
//!
//! **Loads.** [`Twin::set_tool_load`] tells the twin a pressure foot
//! pushes with a force: the robot's joints deflect under it, and the skin
//! deflects under the feet's net push at the clamp point.
//!
//! What the controller may know of the twin is its geometry (nominal) and
//! what the devices report; the truth (where the tools really are) is for
//! moving the robots' mirrors and for scoring.

use cell::hole::{Hole, Program, RobotId};
use cell::layout::CellGeometry;
use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use calib::instrument::TrackerModel;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::errors::{ErrorSource, Quantity};
use crate::panel::{ClampLoad, PanelSpec, SimPanel, SkinErrors};
use crate::robot::{ErrorModel, SimError, SimRobot};
use crate::sensors::{LaserSensors, LineScanner};
use crate::session::{SessionSpec, SessionTruth, generate_with};

/// The twin's cell description (`data/cell/twin.toml`): what `tandem demo`
/// builds its twin from without `--config`, and what `tandem config twin`
/// prints.
pub const TWIN_CELL_TOML: &str = include_str!("../../../data/cell/twin.toml");

/// The groups of error sources [`TwinSpec::without`] switches off, each a
/// switch of [`Twin::error_sources`]: the robots' kinematic parameters,
/// repeatability, rail straightness, joint compliance (gravity and clamp),
/// gearbox backlash, the rack and pinion, thermal growth, the tool's and
/// sensors' mountings, the panel's fixture placement, its shape, its
/// deflection under the clamp, and the lasers' and scanner's noise (the
/// tracker's noise stays: it is the calibration's instrument).
pub const SOURCE_GROUPS: &[&str] = &[
    "kinematics",
    "repeatability",
    "rail-straightness",
    "compliance",
    "backlash",
    "rail-drive",
    "thermal",
    "mounting",
    "fixture",
    "skin-shape",
    "skin-deflection",
    "sensor-noise",
];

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
    /// The true skin's shape error and deflection under the feet.
    pub skin: SkinErrors,
    /// How far the true tool centre point and sensors are from their
    /// mountings in the cell description; `None`: exactly there.
    pub mounting: Option<Mounting>,
    /// Whether the lasers and the line scanner read with their noise
    /// ([`LaserSensors::sigma_mm`], [`LineScanner::sigma_mm`]).
    pub sensor_noise: bool,
}

/// The true tool centre point's and sensors' offsets from the cell
/// description's, each a rigid offset of exactly these sizes in a direction
/// drawn from the seed (fixed for the run).
///
/// 0.05 mm and 0.02 deg each: an assumption of what is left after a TCP
/// calibration (a tracker or calibration-sphere TCP measurement leaves a few
/// hundredths of a millimetre and of a degree), and after calibrating the
/// lasers and the scanner to the tool the same way.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mounting {
    /// Offset of the true tool centre point (mm).
    pub tcp_mm: f64,
    /// Turn of the true tool axes (degrees).
    pub tcp_deg: f64,
    /// Offset of the laser block from its described mounting (mm).
    pub lasers_mm: f64,
    /// Turn of the laser block (degrees).
    pub lasers_deg: f64,
    /// Offset of the line scanner from its described mounting (mm).
    pub scanner_mm: f64,
    /// Turn of the line scanner (degrees).
    pub scanner_deg: f64,
}

impl Default for Mounting {
    fn default() -> Self {
        Mounting {
            tcp_mm: 0.05,
            tcp_deg: 0.02,
            lasers_mm: 0.05,
            lasers_deg: 0.02,
            scanner_mm: 0.05,
            scanner_deg: 0.02,
        }
    }
}

impl TwinSpec {
    /// The default twin under `seed`.
    pub fn new(seed: u64) -> TwinSpec {
        TwinSpec {
            seed,
            errors: ErrorModel::default(),
            fixture_error: (1.0, 0.05),
            reference_holes: 8,
            skin: SkinErrors::realistic(),
            mounting: Some(Mounting::default()),
            sensor_noise: true,
        }
    }

    /// The same twin with one group of its error sources switched off
    /// (one of [`SOURCE_GROUPS`]): what an error budget compares against.
    ///
    /// # Errors
    /// [`SimError::InvalidSpec`] naming the group when it is not one of
    /// [`SOURCE_GROUPS`].
    pub fn without(mut self, group: &str) -> Result<TwinSpec, SimError> {
        let e = &mut self.errors;
        match group {
            "kinematics" => {
                e.link_sigma_mm = 0.0;
                e.joint_zero_sigma_deg = 0.0;
            }
            "repeatability" => e.repeatability_sigma_mm = 0.0,
            "rail-straightness" => e.rail_straightness_mm = 0.0,
            "compliance" => e.compliance = None,
            "backlash" => e.backlash = None,
            "rail-drive" => e.rail_drive = None,
            "thermal" => e.thermal = None,
            "mounting" => self.mounting = None,
            "fixture" => self.fixture_error = (0.0, 0.0),
            "skin-shape" => self.skin.shape = None,
            "skin-deflection" => self.skin.deflection = None,
            "sensor-noise" => self.sensor_noise = false,
            other => {
                return Err(SimError::InvalidSpec {
                    field: "error source group".into(),
                    problem: format!("{other:?} is not one of {}", SOURCE_GROUPS.join(", ")),
                });
            }
        }
        Ok(self)
    }

    /// The twin with no error at all: robots, rails, panel placement and
    /// shape, mountings and every sensor exact (the tracker keeps its noise:
    /// it is an instrument of the session, not of the twin's truth).
    pub fn exact(seed: u64) -> TwinSpec {
        TwinSpec {
            seed,
            errors: ErrorModel::none(),
            fixture_error: (0.0, 0.0),
            reference_holes: 8,
            skin: SkinErrors::default(),
            mounting: None,
            sensor_noise: false,
        }
    }
}

/// How far behind the tool centre point a tool axis is followed to find the
/// skin (mm): more than the standoff and the deflections.
const FOOT_SEARCH_MM: f64 = 50.0;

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
    /// The true tool frame in the described one, and the lasers' and the
    /// scanner's true frames in the true tool frame (identity without
    /// mounting errors).
    tool_from_true_tool: Isometry3<f64>,
    true_tool_from_lasers: Isometry3<f64>,
    true_tool_from_scanner: Isometry3<f64>,
    /// The clamp force each foot pushes with now (N).
    tool_loads_n: [f64; 2],
    clock_s: f64,
    spec: TwinSpec,
    rng: ChaCha8Rng,
}

/// A rigid offset of exactly `mm` and `deg` in directions drawn from `rng`.
pub(crate) fn offset(rng: &mut ChaCha8Rng, mm: f64, deg: f64) -> Isometry3<f64> {
    let mut unit = || loop {
        let v = Vector3::new(
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        );
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    };
    let (t, r) = (unit() * mm, unit() * deg.to_radians());
    Isometry3::from_parts(
        nalgebra::Translation3::from(t),
        nalgebra::UnitQuaternion::from_scaled_axis(r),
    )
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
        )?
        .with_skin_errors(spec.skin, spec.seed)?;
        let mut draw = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x3_0F57);
        let m = spec.mounting;
        let [tool, lasers_mount, scanner_mount] = match m {
            Some(m) => [
                offset(&mut draw, m.tcp_mm, m.tcp_deg),
                offset(&mut draw, m.lasers_mm, m.lasers_deg),
                offset(&mut draw, m.scanner_mm, m.scanner_deg),
            ],
            None => [Isometry3::identity(); 3],
        };
        let mut lasers = LaserSensors {
            offsets_mm: geometry.end_effector.lasers_in_tool,
            ..LaserSensors::default()
        };
        let mut scanner = LineScanner::default();
        if !spec.sensor_noise {
            lasers.sigma_mm = 0.0;
            scanner.sigma_mm = 0.0;
        }
        Ok(Twin {
            geometry: geometry.clone(),
            robots,
            panel,
            lasers,
            scanner,
            tool_from_true_tool: tool,
            true_tool_from_lasers: lasers_mount,
            true_tool_from_scanner: scanner_mount,
            tool_loads_n: [0.0; 2],
            clock_s: 0.0,
            rng: ChaCha8Rng::seed_from_u64(spec.seed ^ 0xDE40),
            spec: spec.clone(),
        })
    }

    /// Every error source of the twin: its switch, its magnitudes (as
    /// configured) and where they come from. Sources that are off list the
    /// figures they would have by default.
    pub fn error_sources(&self) -> Vec<ErrorSource> {
        let e = &self.spec.errors;
        let q = Quantity::new;
        let src = |name: &str, enabled: bool, magnitude: Vec<Quantity>, source: &str| ErrorSource {
            name: name.into(),
            enabled,
            magnitude,
            source: source.into(),
        };
        let compliance = e.compliance.unwrap_or_default();
        let k = compliance.stiffness_nm_per_rad;
        let backlash = e.backlash.unwrap_or_default();
        let drive = e.rail_drive.unwrap_or_default();
        let thermal = e.thermal.unwrap_or_default();
        let shape = self.spec.skin.shape.unwrap_or_default();
        let deflection = self.spec.skin.deflection.unwrap_or_default();
        let mounting = self.spec.mounting.unwrap_or_default();
        let tracker = TrackerModel::at500();
        let (fix_mm, fix_deg) = self.spec.fixture_error;
        vec![
            src(
                "robot kinematic parameters",
                e.link_sigma_mm != 0.0 || e.joint_zero_sigma_deg != 0.0,
                vec![
                    q("OPW length sigma", e.link_sigma_mm, "mm"),
                    q("A2-A6 zero sigma", e.joint_zero_sigma_deg, "deg"),
                ],
                "tuned so that the whole robot (with its deflection and backlash) is 1-2 mm RMS accurate, the paper's figure for the KR 500",
            ),
            src(
                "robot repeatability",
                e.repeatability_sigma_mm != 0.0,
                vec![q("per-axis sigma", e.repeatability_sigma_mm, "mm")],
                "ISO 9283 RP about 0.1 mm (KR 500-class data sheets give +/-0.08 mm)",
            ),
            src(
                "rail straightness",
                e.rail_straightness_mm != 0.0,
                vec![q(
                    "sag and waviness amplitude",
                    e.rail_straightness_mm,
                    "mm",
                )],
                "assumption: no published figure for the cell's rails",
            ),
            src(
                "joint compliance under gravity",
                e.compliance.is_some_and(|c| c.gravity),
                vec![
                    q("A1 stiffness", k[0], "Nm/rad"),
                    q("A2 stiffness", k[1], "Nm/rad"),
                    q("A3 stiffness", k[2], "Nm/rad"),
                    q("A4 stiffness", k[3], "Nm/rad"),
                    q("A5 stiffness", k[4], "Nm/rad"),
                    q("A6 stiffness", k[5], "Nm/rad"),
                    q("upper arm mass", compliance.upper_arm_kg, "kg"),
                    q("forearm mass", compliance.forearm_kg, "kg"),
                    q("wrist mass", compliance.wrist_kg, "kg"),
                    q("end effector mass", compliance.end_effector_kg, "kg"),
                    q("A2 counterbalance share", compliance.counterbalance, "1"),
                ],
                "stiffness within the orders identified for KUKA heavy robots (Dumas et al. 2011, KR 240-2; Jubien et al. 2014, KR 500): 1e6-1e7 Nm/rad for A1-A3; masses and counterbalance share are assumptions for a KR 500-class arm",
            ),
            src(
                "joint compliance under the clamp force",
                e.compliance.is_some_and(|c| c.clamp_force),
                vec![
                    q("A1 stiffness", k[0], "Nm/rad"),
                    q("A2 stiffness", k[1], "Nm/rad"),
                    q("A3 stiffness", k[2], "Nm/rad"),
                    q("foot friction coefficient", compliance.foot_friction, "1"),
                ],
                "friction 0.3 assumed (dry polymer pad on aluminium, 0.2-0.4); the pressure foot's force as the simulated bus has it (the cell's clamp_force_n while clamped) along the tool axis, through the joint stiffness of the gravity entry",
            ),
            src(
                "gearbox backlash (lost motion)",
                e.backlash.is_some(),
                backlash
                    .lost_motion_arcmin
                    .iter()
                    .enumerate()
                    .map(|(i, v)| q(&format!("A{} lost motion", i + 1), *v, "arcmin"))
                    .chain([q("load torque holding a flank", backlash.preload_nm, "Nm")])
                    .collect(),
                "RV-type reducer data sheets (lost motion 1 arcmin or less); wrist axes assumed the same class; the 100 Nm above which the load holds a joint on one flank is an assumption (output-side friction)",
            ),
            src(
                "E1 rack and pinion",
                e.rail_drive.is_some(),
                vec![
                    q(
                        "cyclic period (pinion circumference)",
                        drive.pinion_circumference_mm,
                        "mm",
                    ),
                    q("cyclic amplitude", drive.cyclic_mm, "mm"),
                    q("scale error", drive.scale_um_per_m, "um/m"),
                ],
                "module 4, 30-tooth pinion assumed; runout of a DIN 3962 quality 6 gear; cumulative pitch tolerance of quality 6 racks",
            ),
            src(
                "rail thermal growth",
                e.thermal.is_some(),
                vec![
                    q(
                        "expansion coefficient",
                        thermal.expansion_um_per_m_k,
                        "um/(m K)",
                    ),
                    q("temperature rise", thermal.rise_k, "K"),
                    q("over", thermal.ramp_h, "h"),
                    q("fixed point", thermal.fixed_e1_mm, "mm of E1"),
                ],
                "structural steel (EN 1993-1-1); the +3 K over an 8 h shift and the fixed point at E1 = 0 are assumptions",
            ),
            src(
                "tool centre point mounting",
                self.spec.mounting.is_some(),
                vec![
                    q("offset", mounting.tcp_mm, "mm"),
                    q("turn", mounting.tcp_deg, "deg"),
                ],
                "assumption: what a TCP calibration leaves",
            ),
            src(
                "laser sensors mounting",
                self.spec.mounting.is_some(),
                vec![
                    q("offset", mounting.lasers_mm, "mm"),
                    q("turn", mounting.lasers_deg, "deg"),
                ],
                "assumption: what a sensor-to-tool calibration leaves",
            ),
            src(
                "line scanner mounting",
                self.spec.mounting.is_some(),
                vec![
                    q("offset", mounting.scanner_mm, "mm"),
                    q("turn", mounting.scanner_deg, "deg"),
                ],
                "assumption: what a sensor-to-tool calibration leaves",
            ),
            src(
                "panel fixture placement",
                fix_mm != 0.0 || fix_deg != 0.0,
                vec![q("offset", fix_mm, "mm"), q("turn", fix_deg, "deg")],
                "assumption: a panel fixture placed to about 1 mm in the cell",
            ),
            src(
                "panel shape",
                self.spec.skin.shape.is_some(),
                vec![q("largest deviation", shape.amplitude_mm, "mm")],
                "assumption: formed-skin surface profile tolerances of about +/-0.3-0.5 mm",
            ),
            src(
                "panel deflection under the clamp",
                self.spec.skin.deflection.is_some(),
                vec![
                    q("frame pitch", deflection.frame_pitch_mm, "mm"),
                    q("Young's modulus", deflection.modulus_mpa, "MPa"),
                    q("skin thickness", self.panel.spec.thickness_mm, "mm"),
                ],
                "clamped-clamped beam between frames under the feet's net force, no stringers (an upper bound); 21 in frame pitch; 2024-T3 aluminium",
            ),
            src(
                "laser displacement noise",
                self.lasers.sigma_mm != 0.0,
                vec![q("sigma", self.lasers.sigma_mm, "mm")],
                "assumption: triangulation sensors of this range repeat to a few micrometres",
            ),
            src(
                "line scanner noise",
                self.scanner.sigma_mm != 0.0,
                vec![q("sigma per axis", self.scanner.sigma_mm, "mm")],
                "assumption: hole-centre finding on a 2D profile sensor",
            ),
            src(
                "laser tracker noise",
                true,
                vec![
                    q("distance MPE", tracker.distance_mpe_um, "um"),
                    q("distance MPE per m", tracker.distance_mpe_um_per_m, "um/m"),
                    q("transverse MPE", tracker.transverse_mpe_um, "um"),
                    q(
                        "transverse MPE per m",
                        tracker.transverse_mpe_um_per_m,
                        "um/m",
                    ),
                ],
                "Leica AT500 MPE (ISO 10360-10), read as two sigma (calib::instrument::TrackerModel::at500, the one home of the figure)",
            ),
        ]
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
                side: RobotId::One,
                reference: true,
            });
        }
        for (k, h) in panel.production_holes().take(n).enumerate() {
            let side = if k % 2 == 0 {
                RobotId::One
            } else {
                RobotId::Two
            };
            let (position, normal) = if side == RobotId::One {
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

    /// The true tool frame in the flange frame (the described one with the
    /// tool's mounting error).
    pub fn flange_from_true_tool(&self) -> Isometry3<f64> {
        self.geometry.end_effector.flange_from_tool() * self.tool_from_true_tool
    }

    /// The true tool frame of robot `k` in the world where it stands (its
    /// last arrival's repeatability scatter included).
    pub fn true_tool(&self, k: usize) -> Isometry3<f64> {
        self.robots[k].flange_in_world() * self.flange_from_true_tool()
    }

    /// The true tool frame of robot `k` in the world, without noise.
    pub fn true_tool_exact(&self, k: usize) -> Isometry3<f64> {
        self.robots[k].flange_in_world_exact() * self.flange_from_true_tool()
    }

    /// The seed the twin was made with (its robots' errors, its panel, its
    /// trackers' stations are drawn from it).
    pub fn seed(&self) -> u64 {
        self.spec.seed
    }

    /// The twin's clock: the cell's modelled time since the run began (s).
    pub fn clock_s(&self) -> f64 {
        self.clock_s
    }

    /// Advances the twin's clock by `dt_s` (ignored unless finite and
    /// positive) and tells the robots.
    pub fn advance_clock(&mut self, dt_s: f64) {
        if dt_s.is_finite() && dt_s > 0.0 {
            self.clock_s += dt_s;
            for r in &mut self.robots {
                r.set_time_s(self.clock_s);
            }
        }
    }

    /// Robot `k`'s pressure foot pushes on the skin with `force_n` (N; 0:
    /// unclamped): the robot carries it back along its true tool axis, and
    /// the skin deflects under the feet's net push where robot `k`'s tool
    /// axis meets it (the first loaded robot's point, when both push).
    pub fn set_tool_load(&mut self, k: usize, force_n: f64) {
        let force = if force_n.is_finite() && force_n > 0.0 {
            force_n
        } else {
            0.0
        };
        if k > 1 || self.tool_loads_n[k] == force {
            return;
        }
        self.tool_loads_n[k] = force;
        let tcp = self.flange_from_true_tool();
        self.robots[k].set_tool_load(force, tcp);
        self.panel.set_clamp(None);
        let mut at = None;
        let mut inward = 0.0;
        for j in 0..2 {
            let f = self.tool_loads_n[j];
            if f == 0.0 {
                continue;
            }
            let tool = self.true_tool_exact(j);
            let axis = tool.rotation * Vector3::x();
            let from = Point3::from(tool.translation.vector) - axis * FOOT_SEARCH_MM;
            let Some(hit) = self.panel.true_surface_hit(&from, &axis) else {
                continue;
            };
            let outward = if hit.outer {
                hit.normal.into_inner()
            } else {
                -hit.normal.into_inner()
            };
            inward += f * axis.dot(&-outward);
            if at.is_none() {
                let p = self
                    .panel
                    .world_from_panel_true
                    .inverse_transform_point(&hit.point);
                at = Some(self.panel.panel_coords(&p));
            }
        }
        self.panel.set_clamp(at.map(|(y_mm, arc_mm)| ClampLoad {
            y_mm,
            arc_mm,
            inward_force_n: inward,
        }));
    }

    /// The clamp force robot `k`'s foot pushes with now (N).
    pub fn tool_load_n(&self, k: usize) -> f64 {
        self.tool_loads_n.get(k).copied().unwrap_or(0.0)
    }

    /// The four laser distances robot `k`'s end effector reads now (mm),
    /// from the lasers' true mounting.
    ///
    /// # Errors
    /// [`SimError`] when a beam misses the panel or is out of range.
    pub fn laser_distances(&mut self, k: usize) -> Result<[f64; 4], SimError> {
        let lasers = self.true_tool(k) * self.true_tool_from_lasers;
        self.lasers.measure(&mut self.rng, &lasers, &self.panel)
    }

    /// What robot `k`'s line scanner would report now: the datum hole in its
    /// field nearest the tool axis, in its image coordinates along the end
    /// effector's scanner axes (mm); `None` when
    /// no datum hole is in the field.
    pub fn scanner_in_view(&mut self, k: usize) -> Option<(f64, f64)> {
        let tool = self.true_tool(k) * self.true_tool_from_scanner;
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

    /// Robot `k`'s true tool now against the true hole, seen from the side
    /// `hole.side` drills from: the position error is where the true tool
    /// axis meets the true (shaped, deflected) skin, which is where the
    /// drill makes the hole, against the true hole centre (the tool centre
    /// point's own distance where the axis misses the skin); the normal
    /// error is the true tool axis against the true skin normal there.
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
    /// how coaxial the two tools are, each where it stands (its last
    /// arrival's repeatability scatter included), at the same instant.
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
        let far_side = hole.side.other();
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
        side: RobotId,
    ) -> Result<HoleScore, SimError> {
        let (p, n) = self.panel.hole_true_in_world(&hole.id)?;
        let (true_point, true_normal): (Point3, Vector3) = if side == RobotId::One {
            (p, n.into_inner())
        } else {
            (p - n.into_inner() * hole.stack_mm, -n.into_inner())
        };
        let tcp = Point3::from(tool.translation.vector);
        let axis = tool.rotation * Vector3::x();
        let drilled = self
            .panel
            .true_surface_hit(&(tcp - axis * FOOT_SEARCH_MM), &axis)
            .map_or(tcp, |h| h.point);
        Ok(HoleScore {
            position_mm: (drilled - true_point).norm(),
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

    #[test]
    fn each_group_switches_off_exactly_its_sources_and_an_unknown_one_is_named() {
        let full = TwinSpec::new(7);
        for group in SOURCE_GROUPS {
            let off = full.clone().without(group).unwrap();
            assert_ne!(off, full, "{group} changed nothing");
            // Switching the same group off twice changes nothing more.
            assert_eq!(off.clone().without(group).unwrap(), off, "{group}");
        }
        let err = full.without("gravity").unwrap_err().to_string();
        assert!(
            err.contains("\"gravity\"") && err.contains("kinematics"),
            "{err}"
        );
    }
}
