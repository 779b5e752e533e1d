//! A section of fuselage skin with its holes, placed in the cell by a fixture
//! that is not quite where the controller believes.
//!
//! This module owns the panel's geometry ([`PanelSpec`]), its hole list
//! ([`Hole`]: a production pattern and reference holes), its nominal and true
//! placements in the world ([`SimPanel`]), and exact ray intersections with
//! the true skin (what the pressure foot's lasers see, in
//! [`crate::sensors`]).
//!
//! **Panel frame.** The origin is on the outer skin surface at the middle of
//! the section; X is the outward surface normal there; Y runs along the
//! cylinder axis (the fuselage axis, which runs along the rails); Z runs
//! around the circumference (X × Y). The cylinder axis is the line through
//! `(-radius, y, 0)` for every `y`. A point at arc angle `phi` (radians,
//! positive towards +Z) and axial position `y` on the outer surface is
//! `(-R + R cos phi, y, R sin phi)`, its outward normal `(cos phi, 0, sin
//! phi)`; the section spans `|phi| <= arc / 2`, `|y| <= length / 2`. The skin
//! runs from the outer radius `R` inwards to `R - thickness`.
//!
//! **The true skin** ([`SkinErrors`]) is not the nominal cylinder: it
//! deviates along its normal by a smooth low-order shape error
//! ([`ShapeError`]) and, while a pressure foot pushes on it, by a local
//! deflection ([`SkinDeflection`], [`SimPanel::set_clamp`]). Both move the
//! skin along the nominal normal by [`SimPanel::skin_offset_mm`] (outwards
//! positive, the thickness unchanged); the rays ([`SimPanel::true_surface_hit`]),
//! the true holes ([`SimPanel::hole_true_in_world`]) and so the lasers, the
//! scanner and the scoring all see that one surface.
//!
//! It does not own CAD hole lists, stringers, the collision check (only the
//! conversion to [`kin::collision::CylinderPatch`], on the nominal
//! cylinder), or the skin's deflection between frames beyond the bay that
//! is loaded. The cut edges of the section are not surfaces here: a ray
//! meets only the outer and inner skin.

use geom::{Point3, Vector3};
use kin::collision::CylinderPatch;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::robot::SimError;

/// The most reference holes a panel can have: four at the pattern's corners,
/// then four at the middles of its sides.
pub const MAX_REFERENCE_HOLES: usize = 8;

/// The panel's geometry and hole pattern.
///
/// The production pattern is a grid of `hole_rows` rows around the
/// circumference by `hole_columns` columns along the axis, `hole_pitch_mm`
/// apart both ways (arc length around, straight along), centred on the panel
/// origin. Reference holes sit one pitch outside the pattern, diagonally out
/// from its corners (the first four), then one pitch out from the middle of
/// each side (up to [`MAX_REFERENCE_HOLES`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PanelSpec {
    /// Outer skin radius (mm); default 2000.
    pub radius_mm: f64,
    /// Angle the section spans around the axis (degrees); default 40.
    pub arc_deg: f64,
    /// Length of the section along the axis (mm); default 6000.
    pub length_mm: f64,
    /// Skin thickness (mm); default 4.
    pub thickness_mm: f64,
    /// Rows of production holes (around the circumference); default 4.
    pub hole_rows: usize,
    /// Columns of production holes (along the axis); default 48.
    pub hole_columns: usize,
    /// Distance between neighbouring holes (mm); default 25.
    pub hole_pitch_mm: f64,
    /// Hole diameter (mm); default 4.8 (a 3/16 in fastener).
    pub hole_diameter_mm: f64,
    /// Number of reference holes, at most [`MAX_REFERENCE_HOLES`]; default 4.
    pub reference_holes: usize,
}

impl Default for PanelSpec {
    fn default() -> Self {
        PanelSpec {
            radius_mm: 2000.0,
            arc_deg: 40.0,
            length_mm: 6000.0,
            thickness_mm: 4.0,
            hole_rows: 4,
            hole_columns: 48,
            hole_pitch_mm: 25.0,
            hole_diameter_mm: 4.8,
            reference_holes: 4,
        }
    }
}

impl PanelSpec {
    /// The outer-surface point at axial position `y_mm` and arc length
    /// `arc_mm` from the panel origin (positive towards +Z), and the outward
    /// normal there, in the panel frame.
    pub fn outer_surface_at(&self, y_mm: f64, arc_mm: f64) -> (Point3, Unit<Vector3>) {
        let r = self.radius_mm;
        let phi = arc_mm / r;
        let (s, c) = phi.sin_cos();
        (
            Point3::new(-r + r * c, y_mm, r * s),
            Unit::new_unchecked(Vector3::new(c, 0.0, s)),
        )
    }

    /// Checks the numbers; returns the first problem.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: String| SimError::InvalidSpec {
            field: format!("panel.{field}"),
            problem,
        };
        let positive = [
            ("radius_mm", self.radius_mm),
            ("arc_deg", self.arc_deg),
            ("length_mm", self.length_mm),
            ("thickness_mm", self.thickness_mm),
            ("hole_pitch_mm", self.hole_pitch_mm),
            ("hole_diameter_mm", self.hole_diameter_mm),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    field,
                    format!("{v} must be finite and greater than zero"),
                ));
            }
        }
        if self.arc_deg >= 360.0 {
            return Err(bad(
                "arc_deg",
                format!("{} must be less than 360", self.arc_deg),
            ));
        }
        if self.thickness_mm >= self.radius_mm {
            return Err(bad(
                "thickness_mm",
                format!(
                    "{} must be less than the radius {}",
                    self.thickness_mm, self.radius_mm
                ),
            ));
        }
        if self.hole_diameter_mm >= self.hole_pitch_mm {
            return Err(bad(
                "hole_diameter_mm",
                format!(
                    "{} must be less than the pitch {}",
                    self.hole_diameter_mm, self.hole_pitch_mm
                ),
            ));
        }
        if self.reference_holes > MAX_REFERENCE_HOLES {
            return Err(bad(
                "reference_holes",
                format!(
                    "{} is more than {MAX_REFERENCE_HOLES}",
                    self.reference_holes
                ),
            ));
        }
        if self.hole_rows.saturating_mul(self.hole_columns) > 1_000_000 {
            return Err(bad("hole_rows", "more than a million holes".into()));
        }
        Ok(())
    }

    /// Every hole's `(id, y, arc, reference)`, production holes first (row by row).
    fn layout(&self) -> Vec<(String, f64, f64, bool)> {
        let p = self.hole_pitch_mm;
        let half = |n: usize| if n > 1 { (n - 1) as f64 / 2.0 * p } else { 0.0 };
        let (half_arc, half_y) = (half(self.hole_rows), half(self.hole_columns));
        let mut out = Vec::with_capacity(self.hole_rows * self.hole_columns + self.reference_holes);
        for r in 0..self.hole_rows {
            for c in 0..self.hole_columns {
                let arc = r as f64 * p - half_arc;
                let y = c as f64 * p - half_y;
                out.push((format!("R{:02}C{:03}", r + 1, c + 1), y, arc, false));
            }
        }
        let (ra, ry) = (half_arc + p, half_y + p);
        let spots = [
            (-ry, -ra),
            (ry, -ra),
            (ry, ra),
            (-ry, ra),
            (0.0, -ra),
            (ry, 0.0),
            (0.0, ra),
            (-ry, 0.0),
        ];
        for (k, (y, arc)) in spots.iter().take(self.reference_holes).enumerate() {
            out.push((format!("REF{}", k + 1), *y, *arc, true));
        }
        out
    }
}

/// The true skin's smooth shape error: a random combination of the
/// low-order modes `u, v, u v, 2u^2 - 1, 2v^2 - 1` (`u`, `v` the axial and
/// arc positions scaled to -1..1 over the section) drawn from the seed and
/// scaled so that its largest deviation over the section is `amplitude_mm`.
///
/// 0.4 mm: an assumption from sheet-metal profile tolerances (formed
/// aircraft skins are held to a surface profile of about +/-0.3-0.5 mm
/// against their nominal shape before assembly), the middle of that band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShapeError {
    /// The largest deviation from the nominal cylinder along its normal (mm).
    pub amplitude_mm: f64,
}

impl Default for ShapeError {
    fn default() -> Self {
        ShapeError { amplitude_mm: 0.4 }
    }
}

/// The skin's local deflection under a pressure foot.
///
/// Model: the skin between the two fuselage frames either side of the
/// clamp point is a beam clamped at both frames (the bay's span the frame
/// pitch `s`), of the skin's thickness and a width of one frame pitch,
/// under the net force the feet push it with along its normal (the
/// master's and the slave's forces oppose; equal forces leave it in
/// place). The deflection line is the clamped-clamped beam's under a point
/// load (at the load `F a^3 b^3 / (3 E I s^3)`, `a`, `b` the distances to
/// the frames); around the circumference it falls off as
/// `cos^2(pi d / s)` to zero at half a pitch. Stringers are left out, so
/// the skin is softer here than in a stiffened panel: an upper bound.
///
/// Figures: frame pitch 533.4 mm (21 in, the frame pitch of narrow-body
/// fuselages); Young's modulus 71 GPa (2024-T3 aluminium, the usual skin
/// alloy; material data sheets give 72-73 GPa, 71 GPa is the conservative
/// design value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SkinDeflection {
    /// Distance between the frames that support the skin (mm).
    pub frame_pitch_mm: f64,
    /// Young's modulus of the skin (MPa).
    pub modulus_mpa: f64,
}

impl Default for SkinDeflection {
    fn default() -> Self {
        SkinDeflection {
            frame_pitch_mm: 533.4,
            modulus_mpa: 71_000.0,
        }
    }
}

impl SkinDeflection {
    /// The deflection (mm, along the push) at the load point of a net force
    /// `force_n` at `a_mm` from one frame, for skin thickness `thickness_mm`.
    pub fn at_load_mm(&self, force_n: f64, a_mm: f64, thickness_mm: f64) -> f64 {
        let s = self.frame_pitch_mm;
        let a = a_mm.clamp(0.0, s);
        let b = s - a;
        let ei = self.modulus_mpa * s * thickness_mm.powi(3) / 12.0;
        force_n * a.powi(3) * b.powi(3) / (3.0 * ei * s.powi(3))
    }
}

/// The true skin's errors; each is off when `None`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SkinErrors {
    /// The shape error.
    pub shape: Option<ShapeError>,
    /// The deflection under the pressure feet.
    pub deflection: Option<SkinDeflection>,
}

impl SkinErrors {
    /// Both, at their default figures.
    pub fn realistic() -> SkinErrors {
        SkinErrors {
            shape: Some(ShapeError::default()),
            deflection: Some(SkinDeflection::default()),
        }
    }
}

/// The net push of the pressure feet on the skin, panel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClampLoad {
    /// Axial position of the clamp point (mm).
    pub y_mm: f64,
    /// Arc position of the clamp point (mm).
    pub arc_mm: f64,
    /// The net force along the inward normal (N; negative pushes outwards).
    pub inward_force_n: f64,
}

/// A hole of the panel, in the panel frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hole {
    /// Unique id: `RrrCccc` (1-based row and column) for production holes,
    /// `REFk` for reference holes.
    pub id: String,
    /// Centre, on the outer surface, panel frame (mm).
    pub position: Point3,
    /// Outward surface normal, panel frame.
    pub normal: Unit<Vector3>,
    /// Diameter (mm).
    pub diameter_mm: f64,
    /// Whether it is a reference hole (measured to locate the panel), not a
    /// production hole.
    pub reference: bool,
}

/// Where a ray meets the skin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceHit {
    /// The point, in the frame the ray was given in.
    pub point: Point3,
    /// The surface normal there, facing the ray (`normal . direction <= 0`).
    pub normal: Unit<Vector3>,
    /// Distance from the ray's origin (mm).
    pub distance_mm: f64,
    /// Whether it is the outer skin surface (else the inner one).
    pub outer: bool,
}

/// A panel in the cell: where the controller believes it is, where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct SimPanel {
    /// The geometry.
    pub spec: PanelSpec,
    /// The placement the controller believes (the fixture's drawing).
    pub world_from_panel_nominal: Isometry3<f64>,
    /// The placement in the simulated world.
    pub world_from_panel_true: Isometry3<f64>,
    /// Every hole, production holes first.
    pub holes: Vec<Hole>,
    /// The true skin's errors.
    pub skin: SkinErrors,
    /// The shape error's mode coefficients, scaled to its amplitude.
    shape_modes: [f64; 5],
    /// The feet's push now.
    clamp: Option<ClampLoad>,
}

impl SimPanel {
    /// A panel of `spec` believed at `world_from_panel_nominal` and truly at
    /// `world_from_panel_nominal * error`, `error` a rigid transform (in the
    /// panel frame, about its origin) that translates by exactly
    /// `fixture_error_mm` and turns by exactly `fixture_error_deg`, each in a
    /// random direction drawn from `seed`.
    ///
    /// # Errors
    /// [`SimError::InvalidSpec`] for a bad spec, a negative or non-finite
    /// fixture error, or holes that do not fit in the section (with half a
    /// diameter of margin); [`SimError::NotFinite`] for a non-finite placement.
    pub fn new(
        spec: PanelSpec,
        world_from_panel_nominal: Isometry3<f64>,
        fixture_error_mm: f64,
        fixture_error_deg: f64,
        seed: u64,
    ) -> Result<Self, SimError> {
        spec.validate()?;
        for (field, v) in [
            ("fixture_error_mm", fixture_error_mm),
            ("fixture_error_deg", fixture_error_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::InvalidSpec {
                    field: field.into(),
                    problem: format!("{v} must be finite and not negative"),
                });
            }
        }
        if !isometry_finite(&world_from_panel_nominal) {
            return Err(SimError::NotFinite {
                what: "world_from_panel_nominal".into(),
            });
        }
        let mut holes = Vec::new();
        let half_arc_rad = spec.arc_deg.to_radians() / 2.0;
        let margin = spec.hole_diameter_mm / 2.0;
        for (id, y, arc, reference) in spec.layout() {
            let phi = arc / spec.radius_mm;
            if y.abs() + margin > spec.length_mm / 2.0
                || phi.abs() + margin / spec.radius_mm > half_arc_rad
            {
                return Err(SimError::InvalidSpec {
                    field: "panel.hole pattern".into(),
                    problem: format!(
                        "hole {id} at y = {y} mm, arc = {arc} mm does not fit in the {} mm x {} deg section",
                        spec.length_mm, spec.arc_deg
                    ),
                });
            }
            let (position, normal) = spec.outer_surface_at(y, arc);
            holes.push(Hole {
                id,
                position,
                normal,
                diameter_mm: spec.hole_diameter_mm,
                reference,
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let shift = random_unit(&mut rng).into_inner() * fixture_error_mm;
        let turn = random_unit(&mut rng).into_inner() * fixture_error_deg.to_radians();
        let error = Isometry3::from_parts(
            Translation3::from(shift),
            UnitQuaternion::from_scaled_axis(turn),
        );
        Ok(SimPanel {
            spec,
            world_from_panel_nominal,
            world_from_panel_true: world_from_panel_nominal * error,
            holes,
            skin: SkinErrors::default(),
            shape_modes: [0.0; 5],
            clamp: None,
        })
    }

    /// The panel with the true skin's errors `skin`, the shape's modes
    /// drawn from `seed`.
    ///
    /// # Errors
    /// [`SimError::InvalidSpec`] for a negative or non-finite amplitude,
    /// frame pitch or modulus.
    pub fn with_skin_errors(mut self, skin: SkinErrors, seed: u64) -> Result<SimPanel, SimError> {
        let bad = |field: &str, v: f64| SimError::InvalidSpec {
            field: format!("skin.{field}"),
            problem: format!("{v} must be finite and not negative"),
        };
        let mut modes = [0.0; 5];
        if let Some(shape) = skin.shape {
            let a = shape.amplitude_mm;
            if !(a.is_finite() && a >= 0.0) {
                return Err(bad("amplitude_mm", a));
            }
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5_4A9E);
            for m in modes.iter_mut() {
                *m = rng.sample(StandardNormal);
            }
            let mut peak: f64 = 0.0;
            for i in 0..=20 {
                for j in 0..=20 {
                    let (u, v) = (i as f64 / 10.0 - 1.0, j as f64 / 10.0 - 1.0);
                    peak = peak.max(shape_sum(&modes, u, v).abs());
                }
            }
            let scale = if peak > 0.0 { a / peak } else { 0.0 };
            for m in modes.iter_mut() {
                *m *= scale;
            }
        }
        if let Some(d) = skin.deflection {
            for (field, v) in [
                ("frame_pitch_mm", d.frame_pitch_mm),
                ("modulus_mpa", d.modulus_mpa),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(field, v));
                }
            }
        }
        self.skin = skin;
        self.shape_modes = modes;
        Ok(self)
    }

    /// The feet's net push on the skin now (`None`: nothing pushes).
    pub fn set_clamp(&mut self, load: Option<ClampLoad>) {
        self.clamp = load;
    }

    /// The feet's net push on the skin now.
    pub fn clamp(&self) -> Option<ClampLoad> {
        self.clamp
    }

    /// Axial and arc position (mm) of a point in the panel frame.
    pub fn panel_coords(&self, point_in_panel: &Point3) -> (f64, f64) {
        let r = self.spec.radius_mm;
        (
            point_in_panel.y,
            r * point_in_panel.z.atan2(point_in_panel.x + r),
        )
    }

    /// How far the true skin is from the nominal cylinder at axial position
    /// `y_mm` and arc position `arc_mm`, along the outward normal (mm): the
    /// shape error less the deflection under the feet's push.
    pub fn skin_offset_mm(&self, y_mm: f64, arc_mm: f64) -> f64 {
        let spec = &self.spec;
        let shape = if self.skin.shape.is_some() {
            let u = 2.0 * y_mm / spec.length_mm;
            let v = 2.0 * arc_mm / (spec.radius_mm * spec.arc_deg.to_radians());
            shape_sum(&self.shape_modes, u, v)
        } else {
            0.0
        };
        let deflection = match (self.skin.deflection, self.clamp) {
            (Some(d), Some(c)) => deflection_at(&d, &c, spec.thickness_mm, y_mm, arc_mm),
            _ => 0.0,
        };
        shape - deflection
    }

    /// The skin offset's slopes along the axis and around the arc (mm/mm).
    fn skin_slopes(&self, y_mm: f64, arc_mm: f64) -> (f64, f64) {
        let h = 0.5;
        let dy = (self.skin_offset_mm(y_mm + h, arc_mm) - self.skin_offset_mm(y_mm - h, arc_mm))
            / (2.0 * h);
        let ds = (self.skin_offset_mm(y_mm, arc_mm + h) - self.skin_offset_mm(y_mm, arc_mm - h))
            / (2.0 * h);
        (dy, ds)
    }

    /// The true skin's point and outward normal, panel frame, at the
    /// nominal outer-surface point `nominal` with outward normal `n0`.
    fn true_skin_point(&self, nominal: &Point3, n0: &Unit<Vector3>) -> (Point3, Unit<Vector3>) {
        let (y, arc) = self.panel_coords(nominal);
        let off = self.skin_offset_mm(y, arc);
        if off == 0.0 && self.skin.shape.is_none() && self.clamp.is_none() {
            return (*nominal, *n0);
        }
        let (dy, ds) = self.skin_slopes(y, arc);
        let around = Vector3::new(-n0.z, 0.0, n0.x);
        let n = n0.into_inner() - Vector3::y() * dy - around * ds;
        (nominal + n0.into_inner() * off, Unit::new_normalize(n))
    }

    /// The fixture error: `panel_nominal_from_panel_true`.
    pub fn fixture_error(&self) -> Isometry3<f64> {
        self.world_from_panel_nominal.inverse() * self.world_from_panel_true
    }

    /// The hole with id `id`.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`].
    pub fn hole(&self, id: &str) -> Result<&Hole, SimError> {
        self.holes
            .iter()
            .find(|h| h.id == id)
            .ok_or_else(|| SimError::UnknownHole { id: id.into() })
    }

    /// The reference holes.
    pub fn reference_holes(&self) -> impl Iterator<Item = &Hole> {
        self.holes.iter().filter(|h| h.reference)
    }

    /// The production holes.
    pub fn production_holes(&self) -> impl Iterator<Item = &Hole> {
        self.holes.iter().filter(|h| !h.reference)
    }

    /// Hole `id`'s centre and outward normal in the world where the
    /// controller believes them (nominal placement).
    ///
    /// # Errors
    /// [`SimError::UnknownHole`].
    pub fn hole_nominal_in_world(&self, id: &str) -> Result<(Point3, Unit<Vector3>), SimError> {
        let h = self.hole(id)?;
        Ok(place(&self.world_from_panel_nominal, h))
    }

    /// Hole `id`'s centre and outward normal in the world as they truly are.
    ///
    /// # Errors
    /// [`SimError::UnknownHole`].
    pub fn hole_true_in_world(&self, id: &str) -> Result<(Point3, Unit<Vector3>), SimError> {
        let h = self.hole(id)?;
        let (p, n) = self.true_skin_point(&h.position, &h.normal);
        let w = &self.world_from_panel_true;
        Ok((w * p, w * n))
    }

    /// Where the ray `origin_world + s direction_world` (`s >= 0`) first
    /// meets the TRUE outer or inner skin within the section, and the surface
    /// normal there facing the ray (the outward normal for a ray from outside
    /// hitting the outer skin), both in the world. Exact ray-cylinder
    /// intersection. `None` when the ray misses, or for a zero or non-finite
    /// ray.
    pub fn intersect_true_surface(
        &self,
        origin_world: &Point3,
        direction_world: &Vector3,
    ) -> Option<(Point3, Unit<Vector3>)> {
        self.true_surface_hit(origin_world, direction_world)
            .map(|h| (h.point, h.normal))
    }

    /// As [`SimPanel::intersect_true_surface`], with the distance along the
    /// ray and which surface was hit.
    pub fn true_surface_hit(
        &self,
        origin_world: &Point3,
        direction_world: &Vector3,
    ) -> Option<SurfaceHit> {
        surface_hit(
            &self.spec,
            &self.world_from_panel_true,
            Some(self),
            origin_world,
            direction_world,
        )
    }

    /// As [`SimPanel::true_surface_hit`], against the panel where the
    /// controller believes it (nominal placement).
    pub fn nominal_surface_hit(
        &self,
        origin_world: &Point3,
        direction_world: &Vector3,
    ) -> Option<SurfaceHit> {
        surface_hit(
            &self.spec,
            &self.world_from_panel_nominal,
            None,
            origin_world,
            direction_world,
        )
    }

    /// The skin at its TRUE placement as a collision shape, in the world:
    /// the mid-surface (radius `R - t/2`) with half thickness `t/2`. Angle 0
    /// is the panel's X; the patch's angles run the other way from the
    /// panel's arc coordinate (right-handed about +Y), which does not matter
    /// for the symmetric range used.
    ///
    /// # Errors
    /// [`SimError::InvalidSpec`] if the collision module refuses the shape
    /// (not expected for a validated spec).
    pub fn to_collision_patch(&self) -> Result<CylinderPatch, SimError> {
        patch(&self.spec, &self.world_from_panel_true)
    }

    /// As [`SimPanel::to_collision_patch`], at the nominal placement (what a
    /// planner in the controller would check against).
    ///
    /// # Errors
    /// As [`SimPanel::to_collision_patch`].
    pub fn nominal_collision_patch(&self) -> Result<CylinderPatch, SimError> {
        patch(&self.spec, &self.world_from_panel_nominal)
    }
}

fn patch(spec: &PanelSpec, world_from_panel: &Isometry3<f64>) -> Result<CylinderPatch, SimError> {
    let t = spec.thickness_mm;
    let half = spec.arc_deg / 2.0;
    CylinderPatch::new(
        world_from_panel * Point3::new(-spec.radius_mm, 0.0, 0.0),
        world_from_panel * Vector3::y(),
        world_from_panel * Vector3::x(),
        spec.radius_mm - t / 2.0,
        [-half, half],
        [-spec.length_mm / 2.0, spec.length_mm / 2.0],
        t / 2.0,
    )
    .map_err(|e| SimError::InvalidSpec {
        field: "collision patch".into(),
        problem: e.to_string(),
    })
}

fn place(world_from_panel: &Isometry3<f64>, h: &Hole) -> (Point3, Unit<Vector3>) {
    (world_from_panel * h.position, world_from_panel * h.normal)
}

fn isometry_finite(iso: &Isometry3<f64>) -> bool {
    iso.translation.vector.iter().all(|v| v.is_finite())
        && iso.rotation.coords.iter().all(|v| v.is_finite())
}

/// A uniformly random unit vector.
fn random_unit(rng: &mut ChaCha8Rng) -> Unit<Vector3> {
    loop {
        let v = Vector3::new(
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        );
        let n = v.norm();
        if n > 1e-6 {
            return Unit::new_unchecked(v / n);
        }
    }
}

/// The exact first hit of a ray on the outer or inner skin of a panel placed
/// at `world_from_panel`.
/// Rays starting farther than this from the panel's origin (mm, 10 km) are
/// reported as missing it.
pub const MAX_RAY_ORIGIN_MM: f64 = 1e7;

/// Iterations of the true skin's ray intersection (each moves the
/// cylinder to the skin offset at the previous hit; the offset's slopes are
/// below 1e-3, so three steps leave nanometres).
const SKIN_ITERATIONS: usize = 3;

fn surface_hit(
    spec: &PanelSpec,
    world_from_panel: &Isometry3<f64>,
    skin: Option<&SimPanel>,
    origin_world: &Point3,
    direction_world: &Vector3,
) -> Option<SurfaceHit> {
    let len = direction_world.norm();
    if !(len > 0.0 && len.is_finite() && origin_world.coords.iter().all(|c| c.is_finite())) {
        return None;
    }
    let o = world_from_panel.inverse_transform_point(origin_world);
    // Beyond this distance from the panel a hit point cannot be computed to
    // any useful precision in f64 (and no sensor or tool is that far away).
    if o.coords.norm() > MAX_RAY_ORIGIN_MM {
        return None;
    }
    let d = world_from_panel.inverse_transform_vector(&(direction_world / len));
    let mut shift = 0.0;
    let mut found = cylinder_hit(spec, &o, &d, shift)?;
    if let Some(panel) = skin {
        for _ in 0..SKIN_ITERATIONS {
            let p = o + d * found.0;
            let (y, arc) = panel.panel_coords(&p);
            shift = panel.skin_offset_mm(y, arc);
            found = cylinder_hit(spec, &o, &d, shift)?;
        }
    }
    let (s, outer) = found;
    let p = o + d * s;
    let r_out = spec.radius_mm;
    let (x, z) = (p.x + r_out, p.z);
    let n0 = Vector3::new(x, 0.0, z).normalize();
    let mut n = match skin {
        Some(panel) => {
            let (y, arc) = panel.panel_coords(&p);
            let (dy, ds) = panel.skin_slopes(y, arc);
            let around = Vector3::new(-n0.z, 0.0, n0.x);
            (n0 - Vector3::y() * dy - around * ds).normalize()
        }
        None => n0,
    };
    if n.dot(&d) > 0.0 {
        n = -n;
    }
    Some(SurfaceHit {
        point: world_from_panel * p,
        normal: Unit::new_normalize(world_from_panel * n),
        distance_mm: s,
        outer,
    })
}

/// The first hit `(distance, outer)` of the ray `o + s d` (panel frame, `d`
/// a unit vector) on the outer or inner skin moved `shift` mm outwards.
fn cylinder_hit(spec: &PanelSpec, o: &Point3, d: &Vector3, shift: f64) -> Option<(f64, bool)> {
    let r_out = spec.radius_mm;
    let half_arc = spec.arc_deg.to_radians() / 2.0;
    let half_len = spec.length_mm / 2.0;
    // Axis-centred coordinates in the XZ plane.
    let (qx, qz) = (o.x + r_out, o.z);
    let a = d.x * d.x + d.z * d.z;
    if a.is_nan() || a <= 1e-300 {
        return None; // Parallel to the axis: never crosses a cylinder.
    }
    let bh = qx * d.x + qz * d.z;
    let rho = qx.hypot(qz);
    let mut best: Option<(f64, bool)> = None;
    for (r, outer) in [
        (r_out + shift, true),
        (r_out - spec.thickness_mm + shift, false),
    ] {
        let c = (rho - r) * (rho + r);
        let disc = bh * bh - a * c;
        if disc < 0.0 {
            continue;
        }
        let root = disc.sqrt();
        let q = -(bh + if bh >= 0.0 { root } else { -root });
        let mut roots = [q / a, if q != 0.0 { c / q } else { q / a }];
        roots.sort_by(f64::total_cmp);
        for s in roots {
            if s.is_nan() || s < 0.0 || best.is_some_and(|(b, _)| s >= b) {
                continue;
            }
            let (x, y, z) = (qx + s * d.x, o.y + s * d.y, qz + s * d.z);
            let phi = z.atan2(x);
            if y.abs() <= half_len && phi.abs() <= half_arc {
                best = Some((s, outer));
                break;
            }
        }
    }
    best
}

/// The shape error's mode sum at scaled positions `u`, `v`.
fn shape_sum(modes: &[f64; 5], u: f64, v: f64) -> f64 {
    let basis = [u, v, u * v, 2.0 * u * u - 1.0, 2.0 * v * v - 1.0];
    modes.iter().zip(basis).map(|(m, b)| m * b).sum()
}

/// The skin's deflection along the inward normal (mm) at `(y, arc)` under
/// `load` ([`SkinDeflection`]'s model). Frames stand at `(k + 1/2)` pitches
/// from the panel's origin.
fn deflection_at(d: &SkinDeflection, load: &ClampLoad, thickness: f64, y: f64, arc: f64) -> f64 {
    let s = d.frame_pitch_mm;
    let bay = (load.y_mm / s + 0.5).floor();
    let lo = (bay - 0.5) * s;
    let (x, a) = (y - lo, load.y_mm - lo);
    let around = arc - load.arc_mm;
    if !(0.0..=s).contains(&x) || around.abs() >= s / 2.0 {
        return 0.0;
    }
    let b = s - a;
    let ei = d.modulus_mpa * s * thickness.powi(3) / 12.0;
    let f = load.inward_force_n;
    let w = if x <= a {
        f * b * b * x * x * (3.0 * a * s - (3.0 * a + b) * x) / (6.0 * ei * s.powi(3))
    } else {
        let xr = s - x;
        f * a * a * xr * xr * (3.0 * b * s - (3.0 * b + a) * xr) / (6.0 * ei * s.powi(3))
    };
    w * (std::f64::consts::PI * around / s).cos().powi(2)
}
