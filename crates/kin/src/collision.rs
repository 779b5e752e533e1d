//! Capsule geometry for the minimum-distance check of every planned pose.
//!
//! This module owns the distance computations:
//!
//! - [`closest_points_segments`]: the exact closest points of two segments;
//! - [`Capsule`]: a segment swept by a sphere (a robot link, a tool, an end
//!   effector), and the surface distance between two capsules;
//! - [`min_distance`]: the closest pair between two sets of capsules (robot 1
//!   against robot 2), with a bounding-sphere rejection;
//! - [`CylinderPatch`]: a section of the fuselage skin (part of a cylinder,
//!   with a thickness), and its distance to a point or a capsule.
//!
//! It does not own where the capsules are (the robot model places them on
//! its links through forward kinematics), which pairs must be checked, the
//! clearance thresholds, or swept volumes between poses (continuous
//! collision): a planner samples the motion and checks each pose.
//!
//! Units: millimetres. Distances are surface to surface: positive is
//! clearance, negative is penetration (the overlap of the two shapes along
//! the line between their closest core points). Non-finite inputs give a NaN
//! distance, never a panic; [`min_distance`] returns a NaN pair in preference
//! to any number, so a pose with a bad coordinate never looks safe.

use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use thiserror::Error;

/// Why a collision shape could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum CollisionError {
    /// A point or direction has a NaN or infinite coordinate, or a number is
    /// NaN or infinite.
    #[error("{what} is not finite")]
    NotFinite {
        /// The quantity.
        what: &'static str,
    },
    /// A capsule radius or a skin half thickness is negative.
    #[error("{what} is {value}: it must not be negative")]
    Negative {
        /// The quantity.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A cylinder radius is zero or negative.
    #[error("cylinder radius is {value}: it must be greater than zero")]
    BadRadius {
        /// Its value.
        value: f64,
    },
    /// A direction vector has zero length.
    #[error("{what} has zero length")]
    ZeroDirection {
        /// The direction.
        what: &'static str,
    },
    /// The reference direction for angle 0 is (nearly) parallel to the axis.
    #[error("the reference direction for angle 0 is parallel to the cylinder axis")]
    ReferenceAlongAxis,
    /// The angle range is reversed or wider than a full turn.
    #[error("angle range [{start}, {end}] deg: need start <= end <= start + 360")]
    BadAngleRange {
        /// Start angle in degrees.
        start: f64,
        /// End angle in degrees.
        end: f64,
    },
    /// The length range is reversed.
    #[error("length range [{min}, {max}] mm: need min <= max")]
    BadLengthRange {
        /// Start along the axis in mm.
        min: f64,
        /// End along the axis in mm.
        max: f64,
    },
}

/// True when every coordinate is finite.
fn finite(p: &Point3) -> bool {
    p.coords.iter().all(|c| c.is_finite())
}

/// Parameter in `[0, 1]` of the point of segment `a + t v` closest to `p`.
fn segment_param(p: &Point3, a: &Point3, v: &Vector3) -> f64 {
    let vv = v.norm_squared();
    if vv > 0.0 {
        ((p - a).dot(v) / vv).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// The exact closest points of segments `p1 q1` and `p2 q2`: `(distance,
/// point on the first, point on the second)`.
///
/// The squared distance between `p1 + s (q1 - p1)` and `p2 + t (q2 - p2)` is a
/// convex quadratic over the unit square of `(s, t)`, so its minimum is at
/// the stationary point of the two lines when that lies inside the square,
/// or else on an edge of the square, where it is a point-to-segment problem.
/// All five candidates are evaluated and the smallest taken. The stationary
/// point is computed from cross products (error `~ eps / sin θ` in the
/// parameters for lines at angle `θ`, not the `eps / sin² θ` of the usual
/// normal equations) and is skipped for exactly parallel segments, where the
/// minimum is always also on an edge. So parallel, collinear, intersecting
/// and zero-length segments (points) need no special cases; the distance is
/// exact up to a few ulps of the coordinates.
///
/// With a non-finite coordinate the distance is NaN.
pub fn closest_points_segments(
    p1: &Point3,
    q1: &Point3,
    p2: &Point3,
    q2: &Point3,
) -> (f64, Point3, Point3) {
    if !(finite(p1) && finite(q1) && finite(p2) && finite(q2)) {
        return (f64::NAN, *p1, *p2);
    }
    let u = q1 - p1;
    let v = q2 - p2;
    let at1 = |s: f64| p1 + u * s;
    let at2 = |t: f64| p2 + v * t;

    let mut best: Option<(f64, Point3, Point3)> = None;
    let mut consider = |c1: Point3, c2: Point3| {
        let d2 = (c1 - c2).norm_squared();
        if best.is_none_or(|(b, _, _)| d2 < b) {
            best = Some((d2, c1, c2));
        }
    };

    // The stationary point of the two lines, when they are not parallel.
    let n = u.cross(&v);
    let nn = n.norm_squared();
    if nn > 0.0 {
        let w = p2 - p1;
        let s = w.cross(&v).dot(&n) / nn;
        let t = w.cross(&u).dot(&n) / nn;
        if (0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) {
            consider(at1(s), at2(t));
        }
    }
    // The four edges of the parameter square.
    consider(*p1, at2(segment_param(p1, p2, &v)));
    consider(*q1, at2(segment_param(q1, p2, &v)));
    consider(at1(segment_param(p2, p1, &u)), *p2);
    consider(at1(segment_param(q2, p1, &u)), *q2);

    match best {
        Some((d2, c1, c2)) => (d2.sqrt(), c1, c2),
        None => (f64::NAN, *p1, *p2),
    }
}

/// A segment `a b` swept by a sphere of `radius` (mm); `a == b` is a sphere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capsule {
    /// One end of the core segment.
    pub a: Point3,
    /// The other end of the core segment.
    pub b: Point3,
    /// Radius of the swept sphere (mm, not negative).
    pub radius: f64,
}

impl Capsule {
    /// A capsule with checked inputs.
    ///
    /// # Errors
    /// [`CollisionError::NotFinite`] for a non-finite coordinate or radius,
    /// [`CollisionError::Negative`] for a negative radius.
    pub fn new(a: Point3, b: Point3, radius: f64) -> Result<Capsule, CollisionError> {
        if !finite(&a) || !finite(&b) {
            return Err(CollisionError::NotFinite {
                what: "capsule end",
            });
        }
        if !radius.is_finite() {
            return Err(CollisionError::NotFinite {
                what: "capsule radius",
            });
        }
        if radius < 0.0 {
            return Err(CollisionError::Negative {
                what: "capsule radius",
                value: radius,
            });
        }
        Ok(Capsule { a, b, radius })
    }

    /// A sphere (a capsule with both ends at `center`), with checked inputs.
    ///
    /// # Errors
    /// As [`Capsule::new`].
    pub fn sphere(center: Point3, radius: f64) -> Result<Capsule, CollisionError> {
        Capsule::new(center, center, radius)
    }

    /// The capsule moved by a rigid transform (for example from a link frame
    /// into the world frame).
    pub fn transformed(&self, to_from_capsule: &Isometry3<f64>) -> Capsule {
        Capsule {
            a: to_from_capsule * self.a,
            b: to_from_capsule * self.b,
            radius: self.radius,
        }
    }

    /// The smallest sphere around the capsule that is centred on the
    /// segment's midpoint: `(centre, radius)`.
    pub fn bounding_sphere(&self) -> (Point3, f64) {
        let center = nalgebra::center(&self.a, &self.b);
        (center, 0.5 * (self.b - self.a).norm() + self.radius)
    }

    /// Surface distance to `other` (mm): the distance between the core
    /// segments minus both radii. Negative when they overlap: then its
    /// magnitude is the penetration depth along the line between the closest
    /// core points. NaN for non-finite coordinates.
    pub fn distance(&self, other: &Capsule) -> f64 {
        self.closest_points(other).0
    }

    /// Surface distance to `other` (as [`Capsule::distance`]) with the
    /// closest points of the two core segments (on this capsule's, then on
    /// the other's).
    pub fn closest_points(&self, other: &Capsule) -> (f64, Point3, Point3) {
        let (d, c1, c2) = closest_points_segments(&self.a, &self.b, &other.a, &other.b);
        (d - self.radius - other.radius, c1, c2)
    }
}

/// The closest pair between capsule sets `a` and `b`: `(surface distance,
/// index in a, index in b)`, or `None` when either set is empty.
///
/// A pair is skipped without the exact computation when its bounding
/// spheres are farther apart than the best distance found so far; the pair
/// whose bounding spheres are closest is computed first, so for robot-sized
/// sets (about 10 x 10) most pairs are skipped. On an exact tie the pair
/// that comes first in `a`-major order is returned, as a plain double loop
/// would. A NaN distance (from a non-finite coordinate) is returned at once
/// with its pair, in preference to any number.
pub fn min_distance(a: &[Capsule], b: &[Capsule]) -> Option<(f64, usize, usize)> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let spheres_b: Vec<(Point3, f64)> = b.iter().map(Capsule::bounding_sphere).collect();
    let lower_bound = |ca: &Point3, ra: f64, j: usize| -> f64 {
        let (cb, rb) = spheres_b[j];
        (ca - cb).norm() - ra - rb
    };

    // Seed with the pair whose bounding spheres are closest.
    let mut seed = (f64::INFINITY, 0, 0);
    for (i, cap) in a.iter().enumerate() {
        let (ca, ra) = cap.bounding_sphere();
        for j in 0..b.len() {
            let lb = lower_bound(&ca, ra, j);
            if lb < seed.0 {
                seed = (lb, i, j);
            }
        }
    }
    let (_, si, sj) = seed;
    let mut best = (a[si].distance(&b[sj]), si, sj);
    if best.0.is_nan() {
        return Some(best);
    }

    for (i, cap) in a.iter().enumerate() {
        let (ca, ra) = cap.bounding_sphere();
        for (j, other) in b.iter().enumerate() {
            if lower_bound(&ca, ra, j) > best.0 {
                continue;
            }
            let d = cap.distance(other);
            if d.is_nan() {
                return Some((d, i, j));
            }
            if d < best.0 || (d == best.0 && (i, j) < (best.1, best.2)) {
                best = (d, i, j);
            }
        }
    }
    Some(best)
}

/// Samples along a segment before the local refinement in
/// [`CylinderPatch::closest_to_segment`].
const SEGMENT_SAMPLES: usize = 17;

/// Golden-section refinement stops when the bracket is this short (mm along
/// the segment); the distance is then within this of the bracket's minimum.
const GOLDEN_TOLERANCE_MM: f64 = 1e-7;

/// Bound on golden-section iterations (reached only for segments longer than
/// about 10¹⁵ mm).
const GOLDEN_MAX_ITERATIONS: usize = 200;

/// A section of the fuselage skin: part of a cylinder with a thickness.
///
/// The mid-surface is the set of points `axis_point + h axis + radius (cos θ
/// reference + sin θ (axis × reference))` for `θ` in the angle range and `h`
/// in the length range. Angles are measured from `reference` and are
/// positive counter-clockwise looking down the axis (right-handed about
/// `axis`). The skin is the mid-surface thickened by `half_thickness` on each
/// side; at the edges of the patch it ends in a half-round rather than a
/// square cut (the two differ by less than `half_thickness`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderPatch {
    /// A point on the axis, the origin of the length coordinate.
    axis_point: Point3,
    /// Unit axis direction.
    axis: Vector3,
    /// Unit direction of angle 0, perpendicular to the axis.
    reference: Vector3,
    /// `axis × reference`: the unit direction of angle 90 degrees.
    binormal: Vector3,
    /// Radius of the mid-surface (mm).
    radius: f64,
    /// Angle range in degrees, as given.
    angle_deg: [f64; 2],
    /// Start angle in radians.
    start_rad: f64,
    /// Angular span in radians, in `[0, 2π]`.
    span_rad: f64,
    /// Length range along the axis (mm).
    length: [f64; 2],
    /// Half the skin thickness (mm).
    half_thickness: f64,
}

impl CylinderPatch {
    /// A skin patch around the axis through `axis_point` along `axis`, with
    /// angle 0 in the direction `reference`, mid-surface `radius` (mm),
    /// angles `angle_deg = [start, end]` (degrees, `start <= end <= start +
    /// 360`), `length_mm = [min, max]` along the axis from `axis_point`, and
    /// `half_thickness` (mm).
    ///
    /// `axis` is normalised; `reference` is made perpendicular to the axis
    /// (its axial component removed) and normalised.
    ///
    /// # Errors
    /// [`CollisionError::NotFinite`] for any non-finite number,
    /// [`CollisionError::ZeroDirection`] for a zero axis or reference,
    /// [`CollisionError::ReferenceAlongAxis`] when the reference is within
    /// about 10⁻⁹ rad of the axis, [`CollisionError::BadRadius`],
    /// [`CollisionError::BadAngleRange`], [`CollisionError::BadLengthRange`],
    /// [`CollisionError::Negative`] for a negative half thickness.
    ///
    /// ```
    /// use geom::{Point3, Vector3};
    /// use kin::collision::CylinderPatch;
    /// // A 2 m radius skin along X, the upper 120 degrees, 3 m long, 1.6 mm thick.
    /// let skin = CylinderPatch::new(Point3::origin(), Vector3::x(), Vector3::z(),
    ///                               2000.0, [-60.0, 60.0], [0.0, 3000.0], 0.8)?;
    /// let d = skin.distance_to_point(&Point3::new(1000.0, 0.0, 1900.0));
    /// assert!((d - 99.2).abs() < 1e-9);
    /// # Ok::<(), kin::collision::CollisionError>(())
    /// ```
    pub fn new(
        axis_point: Point3,
        axis: Vector3,
        reference: Vector3,
        radius: f64,
        angle_deg: [f64; 2],
        length_mm: [f64; 2],
        half_thickness: f64,
    ) -> Result<CylinderPatch, CollisionError> {
        let not_finite = |what| CollisionError::NotFinite { what };
        if !finite(&axis_point) {
            return Err(not_finite("axis point"));
        }
        if !axis.iter().all(|c| c.is_finite()) {
            return Err(not_finite("axis direction"));
        }
        if !reference.iter().all(|c| c.is_finite()) {
            return Err(not_finite("reference direction"));
        }
        if !radius.is_finite() {
            return Err(not_finite("cylinder radius"));
        }
        if !angle_deg.iter().all(|a| a.is_finite()) {
            return Err(not_finite("angle range"));
        }
        if !length_mm.iter().all(|l| l.is_finite()) {
            return Err(not_finite("length range"));
        }
        if !half_thickness.is_finite() {
            return Err(not_finite("half thickness"));
        }
        let axis_norm = axis.norm();
        if !(axis_norm > 0.0 && axis_norm.is_finite()) {
            return Err(CollisionError::ZeroDirection {
                what: "axis direction",
            });
        }
        let axis = axis / axis_norm;
        let ref_norm = reference.norm();
        if !(ref_norm > 0.0 && ref_norm.is_finite()) {
            return Err(CollisionError::ZeroDirection {
                what: "reference direction",
            });
        }
        let reference = reference / ref_norm;
        let perpendicular = reference - axis * reference.dot(&axis);
        let perp_norm = perpendicular.norm();
        if perp_norm <= 1e-9 {
            return Err(CollisionError::ReferenceAlongAxis);
        }
        let reference = perpendicular / perp_norm;
        if radius <= 0.0 {
            return Err(CollisionError::BadRadius { value: radius });
        }
        let [start, end] = angle_deg;
        if !(start <= end && end - start <= 360.0) {
            return Err(CollisionError::BadAngleRange { start, end });
        }
        let [min, max] = length_mm;
        if min > max {
            return Err(CollisionError::BadLengthRange { min, max });
        }
        if half_thickness < 0.0 {
            return Err(CollisionError::Negative {
                what: "half thickness",
                value: half_thickness,
            });
        }
        Ok(CylinderPatch {
            axis_point,
            axis,
            reference,
            binormal: axis.cross(&reference),
            radius,
            angle_deg,
            start_rad: start.to_radians(),
            span_rad: (end - start).to_radians().min(TAU),
            length: length_mm,
            half_thickness,
        })
    }

    /// The point on the axis where the length coordinate is 0.
    pub fn axis_point(&self) -> &Point3 {
        &self.axis_point
    }

    /// The unit axis direction.
    pub fn axis(&self) -> &Vector3 {
        &self.axis
    }

    /// The unit direction of angle 0 (perpendicular to the axis).
    pub fn reference(&self) -> &Vector3 {
        &self.reference
    }

    /// Radius of the mid-surface (mm).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The angle range `[start, end]` in degrees.
    pub fn angle_range_deg(&self) -> [f64; 2] {
        self.angle_deg
    }

    /// The length range `[min, max]` along the axis (mm).
    pub fn length_range(&self) -> [f64; 2] {
        self.length
    }

    /// Half the skin thickness (mm).
    pub fn half_thickness(&self) -> f64 {
        self.half_thickness
    }

    /// The point of the (unbounded) mid-surface cylinder at `angle_deg` and
    /// `length_mm` along the axis; inside the patch when both are in range.
    pub fn point_at(&self, angle_deg: f64, length_mm: f64) -> Point3 {
        let (sin, cos) = angle_deg.to_radians().sin_cos();
        self.axis_point
            + self.axis * length_mm
            + (self.reference * cos + self.binormal * sin) * self.radius
    }

    /// The point of the mid-surface patch closest to `p` (exact).
    ///
    /// The squared distance to the surface point at `(θ, h)` is `(h_p - h)² +
    /// ρ² + R² - 2 R ρ cos(φ - θ)` for `p` at axial coordinate `h_p`, radius
    /// `ρ` and angle `φ`, so the two coordinates separate: `h` is `h_p`
    /// clamped to the length range and `θ` is `φ` clamped (around the circle)
    /// to the nearer end of the angle range. A point on the axis is equally
    /// far from every point of an arc; one of them (always the same for the
    /// same input) is returned.
    pub fn closest_point(&self, p: &Point3) -> Point3 {
        let w = p - self.axis_point;
        let h = w.dot(&self.axis);
        let radial = w - self.axis * h;
        let x = radial.dot(&self.reference);
        let y = radial.dot(&self.binormal);
        // The direction from (x, y) only, so that it stays perpendicular to
        // the axis even when the point is so close to the axis that `radial`
        // is mostly rounding error.
        let rho = x.hypot(y);
        let h = h.clamp(self.length[0], self.length[1]);

        let phi = y.atan2(x);
        let mut delta = (phi - self.start_rad).rem_euclid(TAU);
        if delta >= TAU {
            delta = 0.0;
        }
        let direction = if delta <= self.span_rad && rho > 0.0 {
            (self.reference * x + self.binormal * y) / rho
        } else {
            let theta = if delta <= self.span_rad {
                self.start_rad + delta
            } else if delta - self.span_rad <= TAU - delta {
                self.start_rad + self.span_rad
            } else {
                self.start_rad
            };
            let (sin, cos) = theta.sin_cos();
            self.reference * cos + self.binormal * sin
        };
        self.axis_point + self.axis * h + direction * self.radius
    }

    /// Distance from `p` to the skin (mm): the distance to the closest point
    /// of the mid-surface minus the half thickness; negative inside the skin.
    pub fn distance_to_point(&self, p: &Point3) -> f64 {
        (p - self.closest_point(p)).norm() - self.half_thickness
    }

    /// The closest approach of segment `a b` to the mid-surface: `(distance,
    /// point on the segment, point on the mid-surface)`.
    ///
    /// The distance along a segment to a cylinder patch need not be convex
    /// (a segment through the cylinder comes close twice), so the segment is
    /// sampled at 17 evenly spaced points, and golden-section search refines
    /// the bracket of the best sample and of every other sample that is a
    /// local minimum of the samples, down to a bracket of 10⁻⁷ mm.
    ///
    /// Tolerance: the result is the distance of an actual point of the
    /// segment, so it never reports less than the true minimum. It is within
    /// 10⁻⁶ mm of the true minimum whenever the distance is unimodal within
    /// the sample bracket around the minimum, which holds for segments up to
    /// metres long against a fuselage-sized radius. In any case it is at most
    /// `length / 32` above the true minimum (the distance changes by at most
    /// the distance moved along the segment, and every point is within
    /// `length / 32` of a sample).
    pub fn closest_to_segment(&self, a: &Point3, b: &Point3) -> (f64, Point3, Point3) {
        let seg = b - a;
        let len = seg.norm();
        let eval = |t: f64| {
            let q = a + seg * t;
            let c = self.closest_point(&q);
            ((q - c).norm(), q, c)
        };
        if len.is_nan() || len <= 0.0 {
            return eval(0.0);
        }
        let last = SEGMENT_SAMPLES - 1;
        let param = |k: usize| k as f64 / last as f64;
        let mut samples = [0.0; SEGMENT_SAMPLES];
        let mut best = eval(0.0);
        let mut best_k = 0;
        for (k, g) in samples.iter_mut().enumerate() {
            let e = eval(param(k));
            *g = e.0;
            if e.0 < best.0 || best.0.is_nan() {
                best = e;
                best_k = k;
            }
        }
        if best.0.is_nan() {
            return best;
        }
        for k in 0..SEGMENT_SAMPLES {
            let left = if k > 0 { samples[k - 1] } else { f64::INFINITY };
            let right = if k < last {
                samples[k + 1]
            } else {
                f64::INFINITY
            };
            let g = samples[k];
            let local_min = g <= left && g <= right && (g < left || g < right);
            if k != best_k && !local_min {
                continue;
            }
            let lo = param(k.saturating_sub(1));
            let hi = param((k + 1).min(last));
            let found = golden_section(&eval, lo, hi, len);
            if found.0 < best.0 {
                best = found;
            }
        }
        best
    }

    /// Distance from capsule `c` to the skin (mm): the distance from its
    /// segment to the mid-surface ([`CylinderPatch::closest_to_segment`], with
    /// its tolerance) minus the half thickness and the capsule radius.
    /// Negative when they overlap.
    pub fn distance_to_capsule(&self, c: &Capsule) -> f64 {
        self.closest_to_segment(&c.a, &c.b).0 - self.half_thickness - c.radius
    }
}

/// Golden-section search for the minimum of `f` over `[lo, hi]` (segment
/// parameters; `len` is the segment length in mm), returning the best
/// evaluated value with its points.
fn golden_section<F>(f: &F, mut lo: f64, mut hi: f64, len: f64) -> (f64, Point3, Point3)
where
    F: Fn(f64) -> (f64, Point3, Point3),
{
    const INV_PHI: f64 = 0.618_033_988_749_894_8;
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let mut f1 = f(x1);
    let mut f2 = f(x2);
    let mut best = if f2.0 < f1.0 { f2 } else { f1 };
    for _ in 0..GOLDEN_MAX_ITERATIONS {
        if (hi - lo) * len <= GOLDEN_TOLERANCE_MM {
            break;
        }
        if f1.0 <= f2.0 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
            if f1.0 < best.0 {
                best = f1;
            }
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
            if f2.0 < best.0 {
                best = f2;
            }
        }
    }
    best
}
