//! Least-squares fits: plane, line and 3D circle.
//!
//! Plane and line fits are orthogonal (total least squares, through the
//! principal axes of the points). The circle fit is geometric: it minimises the
//! sum of squared distances from the points to the circle, starting from Kasa's
//! algebraic fit, which alone is biased small on short arcs. This module owns
//! the fits and their residual statistics; it does not decide whether a fit is
//! good enough for a purpose (the calibration workflows do).

use nalgebra::{Matrix3, SymmetricEigen, Unit, Vector2};

use crate::{GeomError, Point3, Vector3, centroid, check_finite};

/// Principal axes of a point cloud, largest spread first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrincipalAxes {
    /// The centroid.
    pub centroid: Point3,
    /// Unit axes, by decreasing spread.
    pub axes: [Unit<Vector3>; 3],
    /// RMS distance of the points from the centroid along each axis (mm).
    pub spread_mm: [f64; 3],
}

/// Principal axes of `points` (at least one point).
pub fn principal_axes(points: &[Point3]) -> Result<PrincipalAxes, GeomError> {
    if points.is_empty() {
        return Err(GeomError::TooFewPoints {
            what: "principal axes",
            needed: 1,
            got: 0,
        });
    }
    check_finite(points)?;
    let c = centroid(points);
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = p - c;
        scatter += d * d.transpose();
    }
    scatter /= points.len() as f64;
    let eig = SymmetricEigen::new(scatter);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let axis = |k: usize| Unit::new_normalize(eig.eigenvectors.column(order[k]).into_owned());
    let spread = |k: usize| eig.eigenvalues[order[k]].max(0.0).sqrt();
    // Make the set right-handed so callers can use it as a frame.
    let (a0, a1) = (axis(0), axis(1));
    let a2 = Unit::new_normalize(a0.cross(&a1));
    Ok(PrincipalAxes {
        centroid: c,
        axes: [a0, a1, a2],
        spread_mm: [spread(0), spread(1), spread(2)],
    })
}

/// A plane through `point` with unit `normal`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// A point on the plane (the centroid for a fitted plane).
    pub point: Point3,
    /// Unit normal.
    pub normal: Unit<Vector3>,
}

impl Plane {
    /// Signed distance of `p` from the plane, positive on the normal's side.
    pub fn signed_distance(&self, p: &Point3) -> f64 {
        (p - self.point).dot(&self.normal)
    }

    /// Orthogonal projection of `p` onto the plane.
    pub fn project(&self, p: &Point3) -> Point3 {
        p - self.normal.into_inner() * self.signed_distance(p)
    }

    /// Where the line `origin + s * direction` meets the plane, if it is not parallel.
    pub fn intersect_line(&self, origin: &Point3, direction: &Vector3) -> Option<Point3> {
        let denom = direction.dot(&self.normal);
        if denom.abs() < 1e-12 * direction.norm() {
            return None;
        }
        let s = (self.point - origin).dot(&self.normal) / denom;
        Some(origin + direction * s)
    }
}

/// A fitted plane and how well the points fit it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// The plane.
    pub plane: Plane,
    /// Signed distance of each point from the plane (mm).
    pub residuals_mm: Vec<f64>,
    /// RMS of the residuals (mm).
    pub rms_mm: f64,
    /// Flatness: peak-to-valley of the residuals (mm).
    pub flatness_mm: f64,
}

/// Orthogonal least-squares plane through at least 3 non-collinear points.
pub fn fit_plane(points: &[Point3]) -> Result<PlaneFit, GeomError> {
    if points.len() < 3 {
        return Err(GeomError::TooFewPoints {
            what: "plane fit",
            needed: 3,
            got: points.len(),
        });
    }
    let pa = principal_axes(points)?;
    check_not_degenerate("plane fit", &pa)?;
    let plane = Plane {
        point: pa.centroid,
        normal: pa.axes[2],
    };
    let residuals_mm: Vec<f64> = points.iter().map(|p| plane.signed_distance(p)).collect();
    Ok(PlaneFit {
        plane,
        rms_mm: rms(&residuals_mm),
        flatness_mm: peak_to_valley(&residuals_mm),
        residuals_mm,
    })
}

/// A line through `point` along unit `direction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// A point on the line (the centroid for a fitted line).
    pub point: Point3,
    /// Unit direction.
    pub direction: Unit<Vector3>,
}

impl Line {
    /// Signed position of the foot of `p` along the line from `point` (mm).
    pub fn along(&self, p: &Point3) -> f64 {
        (p - self.point).dot(&self.direction)
    }

    /// Vector from the line to `p`, perpendicular to it.
    pub fn offset(&self, p: &Point3) -> Vector3 {
        let d = p - self.point;
        d - self.direction.into_inner() * d.dot(&self.direction)
    }
}

/// A fitted line and how far the points lie from it.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    /// The line; its direction points from the first point towards the last.
    pub line: Line,
    /// Perpendicular distance of each point from the line (mm).
    pub residuals_mm: Vec<f64>,
    /// RMS of the distances (mm).
    pub rms_mm: f64,
    /// Largest distance (mm).
    pub max_mm: f64,
}

/// Orthogonal least-squares line through at least 2 distinct points.
pub fn fit_line(points: &[Point3]) -> Result<LineFit, GeomError> {
    if points.len() < 2 {
        return Err(GeomError::TooFewPoints {
            what: "line fit",
            needed: 2,
            got: points.len(),
        });
    }
    let pa = principal_axes(points)?;
    let scale = pa.spread_mm[0];
    if scale <= f64::MIN_POSITIVE || scale < 1e-12 * pa.centroid.coords.norm() {
        return Err(GeomError::Coincident {
            what: "line fit",
            spread_mm: scale,
        });
    }
    let mut direction = pa.axes[0];
    if let (Some(first), Some(last)) = (points.first(), points.last())
        && (last - first).dot(&direction) < 0.0
    {
        direction = -direction;
    }
    let line = Line {
        point: pa.centroid,
        direction,
    };
    let residuals_mm: Vec<f64> = points.iter().map(|p| line.offset(p).norm()).collect();
    Ok(LineFit {
        line,
        rms_mm: rms(&residuals_mm),
        max_mm: residuals_mm.iter().copied().fold(0.0, f64::max),
        residuals_mm,
    })
}

/// A circle in space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle3 {
    /// Centre.
    pub centre: Point3,
    /// Unit normal of the circle's plane (the axis direction).
    pub normal: Unit<Vector3>,
    /// Radius (mm).
    pub radius: f64,
}

/// A fitted 3D circle and its residual statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct CircleFit {
    /// The geometric (least squares distance) fit.
    pub circle: Circle3,
    /// Kasa's algebraic fit in the same plane, the starting point; kept for comparison.
    pub algebraic: Circle3,
    /// In-plane radial residual of each point: distance from the centre minus radius (mm).
    pub radial_residuals_mm: Vec<f64>,
    /// RMS of the radial residuals (mm).
    pub rms_mm: f64,
    /// RMS distance of the points from the circle's plane (mm).
    pub plane_rms_mm: f64,
    /// Angle the points cover on the circle (degrees, 0..360): 360 minus the largest gap.
    pub arc_deg: f64,
    /// Gauss-Newton/Levenberg-Marquardt iterations used.
    pub iterations: usize,
}

/// Geometric 3D circle fit through at least 3 non-collinear points.
///
/// The points are projected onto their least-squares plane; Kasa's algebraic
/// circle gives the start; Levenberg-Marquardt then minimises
/// `sum (|p_i - c| - r)^2` in the plane. (A small hand-written solver: three
/// unknowns do not warrant a general optimisation dependency.)
pub fn fit_circle(points: &[Point3]) -> Result<CircleFit, GeomError> {
    if points.len() < 3 {
        return Err(GeomError::TooFewPoints {
            what: "circle fit",
            needed: 3,
            got: points.len(),
        });
    }
    let pa = principal_axes(points)?;
    check_not_degenerate("circle fit", &pa)?;
    let origin = pa.centroid;
    let (u, v, normal) = (pa.axes[0], pa.axes[1], pa.axes[2]);
    let uv: Vec<Vector2<f64>> = points
        .iter()
        .map(|p| {
            let d = p - origin;
            Vector2::new(d.dot(&u), d.dot(&v))
        })
        .collect();
    let plane_rms_mm = rms(&points
        .iter()
        .map(|p| (p - origin).dot(&normal))
        .collect::<Vec<_>>());

    let (kc, kr) = kasa(&uv)?;
    let (centre2, radius, iterations) = geometric_circle(&uv, kc, kr)?;
    let to3 = |c: Vector2<f64>| origin + u.into_inner() * c.x + v.into_inner() * c.y;
    let radial: Vec<f64> = uv.iter().map(|p| (p - centre2).norm() - radius).collect();
    let mut angles: Vec<f64> = uv
        .iter()
        .map(|p| {
            let d = p - centre2;
            d.y.atan2(d.x)
        })
        .collect();
    Ok(CircleFit {
        circle: Circle3 {
            centre: to3(centre2),
            normal,
            radius,
        },
        algebraic: Circle3 {
            centre: to3(kc),
            normal,
            radius: kr,
        },
        rms_mm: rms(&radial),
        radial_residuals_mm: radial,
        plane_rms_mm,
        arc_deg: arc_covered_deg(&mut angles),
        iterations,
    })
}

/// Kasa's algebraic fit: minimise `sum (x^2 + y^2 + D x + E y + F)^2`.
fn kasa(uv: &[Vector2<f64>]) -> Result<(Vector2<f64>, f64), GeomError> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in uv {
        let row = Vector3::new(p.x, p.y, 1.0);
        ata += row * row.transpose();
        atb += row * -(p.x * p.x + p.y * p.y);
    }
    let sol = ata
        .cholesky()
        .map(|c| c.solve(&atb))
        .ok_or(GeomError::Collinear {
            what: "circle fit",
            off_line_mm: 0.0,
            along_mm: 0.0,
        })?;
    let centre = Vector2::new(-sol.x / 2.0, -sol.y / 2.0);
    let r2 = centre.norm_squared() - sol.z;
    Ok((centre, r2.max(0.0).sqrt()))
}

/// Levenberg-Marquardt on `(cx, cy, r)` from an initial circle.
fn geometric_circle(
    uv: &[Vector2<f64>],
    centre: Vector2<f64>,
    radius: f64,
) -> Result<(Vector2<f64>, f64, usize), GeomError> {
    const MAX_ITERATIONS: usize = 200;
    let cost = |c: &Vector2<f64>, r: f64| -> f64 {
        uv.iter()
            .map(|p| {
                let e = (p - c).norm() - r;
                e * e
            })
            .sum()
    };
    let (mut c, mut r) = (centre, radius);
    let mut current = cost(&c, r);
    let mut lambda = 1e-3;
    let scale = radius.abs().max(1.0);
    for iteration in 1..=MAX_ITERATIONS {
        let mut jtj = Matrix3::zeros();
        let mut jte = Vector3::zeros();
        for p in uv {
            let d = p - c;
            let dist = d.norm();
            if dist <= f64::MIN_POSITIVE {
                continue;
            }
            let jac = Vector3::new(-d.x / dist, -d.y / dist, -1.0);
            let e = dist - r;
            jtj += jac * jac.transpose();
            jte += jac * e;
        }
        let mut improved = false;
        for _ in 0..30 {
            let mut damped = jtj;
            for k in 0..3 {
                damped[(k, k)] += lambda * (jtj[(k, k)] + 1e-12);
            }
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-jte))) else {
                lambda *= 10.0;
                continue;
            };
            let nc = c + Vector2::new(step.x, step.y);
            let nr = r + step.z;
            let next = cost(&nc, nr);
            if next <= current {
                let converged = step.norm() < 1e-13 * scale || (current - next) <= 1e-15 * current;
                c = nc;
                r = nr;
                current = next;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if converged {
                    return Ok((c, r.abs(), iteration));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            // No step lowers the cost: we are at the minimum to rounding.
            return Ok((c, r.abs(), iteration));
        }
    }
    Err(GeomError::NoConvergence {
        what: "geometric circle fit",
        iterations: MAX_ITERATIONS,
    })
}

/// 360 degrees minus the largest angular gap between consecutive points.
fn arc_covered_deg(angles: &mut [f64]) -> f64 {
    if angles.len() < 2 {
        return 0.0;
    }
    angles.sort_by(f64::total_cmp);
    let mut largest_gap = 0.0f64;
    for w in angles.windows(2) {
        largest_gap = largest_gap.max(w[1] - w[0]);
    }
    if let (Some(first), Some(last)) = (angles.first(), angles.last()) {
        largest_gap = largest_gap.max(first + std::f64::consts::TAU - last);
    }
    (360.0 - largest_gap.to_degrees()).max(0.0)
}

/// Errors when the points coincide or lie on one line (spread ratio at most
/// [`crate::diagnose::COLLINEAR_RATIO`]).
pub(crate) fn check_not_degenerate(
    what: &'static str,
    pa: &PrincipalAxes,
) -> Result<(), GeomError> {
    let [s0, s1, _] = pa.spread_mm;
    if s0 <= f64::MIN_POSITIVE || s0 < 1e-12 * pa.centroid.coords.norm() {
        return Err(GeomError::Coincident {
            what,
            spread_mm: s0,
        });
    }
    if s1 <= crate::diagnose::COLLINEAR_RATIO * s0 {
        return Err(GeomError::Collinear {
            what,
            off_line_mm: s1,
            along_mm: s0,
        });
    }
    Ok(())
}

/// Root mean square (0 for an empty slice).
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

/// Largest minus smallest value (0 for an empty slice).
pub fn peak_to_valley(values: &[f64]) -> f64 {
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    if values.is_empty() { 0.0 } else { max - min }
}
