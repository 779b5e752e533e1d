//! Rigid registration of paired points: Horn's unit-quaternion method, an
//! independent SVD solution, weighted points and a robust mode.
//!
//! Every function returns `to_from_from`, the rigid transform `T` minimising
//! `sum w_i |to_i - T from_i|^2`. This module owns the estimators; it does not
//! judge the point geometry (see [`crate::diagnose`]) or predict the error (see
//! [`crate::uncertainty`]).
//!
//! # Horn's method as the source paper writes it
//! With the centred points `1p_i` and `2p_i` (equations 3-4), the paper forms
//! `C = (1/n) sum 1p_i 2p_i^T` (6), `Delta = [A23, A31, A12]^T` with
//! `A = C - C^T` (7), the symmetric 4x4 matrix
//! `R = [[tr C, Delta^T], [Delta, C + C^T - tr(C) I3]]` (5), takes the unit
//! eigenvector of its largest eigenvalue as the quaternion, builds `Rot` by (8)
//! and `Pos` by (9). Built this way, `Rot` maps the *first* factor of `C` onto
//! the second (Horn 1987: `M = sum r_l r_r^T` gives `r_r = R r_l`), so
//! [`horn`] puts `from` first and `to` second, and takes
//! `Pos = mean(to) - Rot mean(from)`. The paper's equation (9),
//! `Pos = mean(1p) - Rot mean(2p)`, pairs the labels the other way round; that
//! is harmless only because its rotation is close to 180 degrees, where a
//! rotation and its inverse nearly coincide.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Quaternion, Rotation3, SymmetricEigen, Translation3,
    UnitQuaternion,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{GeomError, Point3, Vector3, check_finite};

fn check_pairs(from: &[Point3], to: &[Point3]) -> Result<(), GeomError> {
    if from.len() != to.len() {
        return Err(GeomError::LengthMismatch {
            from: from.len(),
            to: to.len(),
        });
    }
    if from.len() < 3 {
        return Err(GeomError::TooFewPoints {
            what: "rigid registration",
            needed: 3,
            got: from.len(),
        });
    }
    check_finite(from)?;
    check_finite(to)?;
    crate::diagnose::check_not_collinear("rigid registration", from)?;
    crate::diagnose::check_not_collinear("rigid registration", to)?;
    Ok(())
}

/// Checks one weight per point, finite and non-negative, not all zero; returns their sum.
pub(crate) fn check_weights(weights: &[f64], n: usize) -> Result<f64, GeomError> {
    if weights.len() != n {
        return Err(GeomError::LengthMismatch {
            from: n,
            to: weights.len(),
        });
    }
    if let Some((index, &value)) = weights
        .iter()
        .enumerate()
        .find(|(_, w)| !w.is_finite() || **w < 0.0)
    {
        return Err(GeomError::BadWeight { index, value });
    }
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return Err(GeomError::BadWeight {
            index: 0,
            value: 0.0,
        });
    }
    Ok(total)
}

fn weighted_centroid(points: &[Point3], weights: &[f64], total: f64) -> Point3 {
    let sum = points
        .iter()
        .zip(weights)
        .fold(Vector3::zeros(), |acc, (p, w)| acc + p.coords * *w);
    Point3::from(sum / total)
}

/// The paper's equation (8): the rotation matrix of a unit quaternion `q0 + q1 i + q2 j + q3 k`.
pub fn rotation_from_quaternion(q: [f64; 4]) -> Matrix3<f64> {
    let [q0, q1, q2, q3] = q;
    Matrix3::new(
        q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3,
        2.0 * (q1 * q2 - q0 * q3),
        2.0 * (q1 * q3 + q0 * q2),
        2.0 * (q1 * q2 + q0 * q3),
        q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3,
        2.0 * (q2 * q3 - q0 * q1),
        2.0 * (q1 * q3 - q0 * q2),
        2.0 * (q2 * q3 + q0 * q1),
        q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3,
    )
}

/// The paper's matrix `R` of equation (5), built from `C` of equation (6).
pub fn horn_matrix(c: &Matrix3<f64>) -> Matrix4<f64> {
    let a = c - c.transpose();
    let delta = Vector3::new(a[(1, 2)], a[(2, 0)], a[(0, 1)]);
    let tr = c.trace();
    let lower = c + c.transpose() - Matrix3::identity() * tr;
    let mut r = Matrix4::zeros();
    r[(0, 0)] = tr;
    for i in 0..3 {
        r[(0, i + 1)] = delta[i];
        r[(i + 1, 0)] = delta[i];
        for j in 0..3 {
            r[(i + 1, j + 1)] = lower[(i, j)];
        }
    }
    r
}

/// Horn's unit-quaternion registration (the paper's equations 3-10), unweighted.
pub fn horn(from: &[Point3], to: &[Point3]) -> Result<Isometry3<f64>, GeomError> {
    check_pairs(from, to)?;
    Ok(horn_unchecked(from, to, None))
}

/// Horn's method with a non-negative weight per pair (e.g. `1 / sigma_i^2`).
pub fn horn_weighted(
    from: &[Point3],
    to: &[Point3],
    weights: &[f64],
) -> Result<Isometry3<f64>, GeomError> {
    check_pairs(from, to)?;
    check_weights(weights, from.len())?;
    Ok(horn_unchecked(from, to, Some(weights)))
}

/// Horn's method without input checks; `weights` already validated.
pub(crate) fn horn_unchecked(
    from: &[Point3],
    to: &[Point3],
    weights: Option<&[f64]>,
) -> Isometry3<f64> {
    let n = from.len();
    let ones;
    let w = match weights {
        Some(w) => w,
        None => {
            ones = vec![1.0; n];
            &ones
        }
    };
    let total: f64 = w.iter().sum();
    let from_mean = weighted_centroid(from, w, total);
    let to_mean = weighted_centroid(to, w, total);
    // (6): C = sum w_i from_i to_i^T / sum w_i, on centred points (3)-(4).
    let mut c = Matrix3::zeros();
    for ((f, t), wi) in from.iter().zip(to).zip(w) {
        c += (f - from_mean) * (t - to_mean).transpose() * *wi;
    }
    c /= total;
    // (5), (7): the symmetric 4x4 matrix; its top eigenvector is the quaternion.
    let eig = SymmetricEigen::new(horn_matrix(&c));
    let mut best = 0;
    for k in 1..4 {
        if eig.eigenvalues[k] > eig.eigenvalues[best] {
            best = k;
        }
    }
    let v = eig.eigenvectors.column(best);
    let norm = v.norm();
    let q = [v[0] / norm, v[1] / norm, v[2] / norm, v[3] / norm];
    // (8): Rot from q; (9): Pos = mean(to) - Rot mean(from).
    let rot = rotation_from_quaternion(q);
    let pos = to_mean.coords - rot * from_mean.coords;
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    Isometry3::from_parts(Translation3::from(pos), rotation)
}

/// The independent SVD solution (Arun 1987 / Kabsch, with the reflection fix).
pub fn svd(from: &[Point3], to: &[Point3]) -> Result<Isometry3<f64>, GeomError> {
    check_pairs(from, to)?;
    Ok(svd_unchecked(from, to))
}

pub(crate) fn svd_unchecked(from: &[Point3], to: &[Point3]) -> Isometry3<f64> {
    let from_mean = crate::centroid(from);
    let to_mean = crate::centroid(to);
    let mut h = Matrix3::zeros();
    for (f, t) in from.iter().zip(to) {
        h += (f - from_mean) * (t - to_mean).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        // nalgebra always returns both when asked; identity is never reached in practice.
        return Isometry3::identity();
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, if d == 0.0 { 1.0 } else { d }));
    let r = v * fix * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let pos = to_mean.coords - rotation * from_mean.coords;
    Isometry3::from_parts(Translation3::from(pos), rotation)
}

/// Distance of each mapped point from its partner: `|to_i - T from_i|` (mm).
pub fn residuals(to_from_from: &Isometry3<f64>, from: &[Point3], to: &[Point3]) -> Vec<f64> {
    from.iter()
        .zip(to)
        .map(|(f, t)| (t - to_from_from * f).norm())
        .collect()
}

/// Settings of [`robust`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustOptions {
    /// Expected per-axis standard deviation of a residual from good points (mm),
    /// both point sets combined. The inlier threshold never goes below
    /// `4.03 * sigma_mm * residual_scale` (the 99.9 % point of a 3D residual).
    pub sigma_mm: f64,
    /// Random minimal subsets to try when there are too many to try them all.
    pub max_subsets: usize,
    /// Seed, so that a run can be repeated exactly.
    pub seed: u64,
}

impl Default for RobustOptions {
    fn default() -> Self {
        RobustOptions {
            sigma_mm: 0.02,
            max_subsets: 2000,
            seed: 0x7a4d_e11a,
        }
    }
}

/// The outcome of [`robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit {
    /// Horn's fit to the inliers.
    pub transform: Isometry3<f64>,
    /// Per point: kept (`true`) or rejected as an outlier.
    pub inliers: Vec<bool>,
    /// The residual above which a point was rejected (mm).
    pub threshold_mm: f64,
    /// Estimated per-axis standard deviation of good residuals (mm).
    pub scale_mm: f64,
}

impl RobustFit {
    /// Indices of the rejected points.
    pub fn outliers(&self) -> Vec<usize> {
        self.inliers
            .iter()
            .enumerate()
            .filter_map(|(i, ok)| (!ok).then_some(i))
            .collect()
    }
}

/// 99.9 % quantile of the chi distribution with 3 degrees of freedom.
const CHI3_999: f64 = 4.033;
/// Median of the chi distribution with 3 degrees of freedom.
const CHI3_MEDIAN: f64 = 1.538;

/// Robust registration: least median of squares over minimal 3-point subsets
/// (all of them when there are few, else `max_subsets` seeded random ones),
/// then Horn's fit to the inliers, repeated until the inlier set settles.
///
/// Needs at least 4 points (3 always fit exactly) and tolerates up to half of
/// them being outliers.
pub fn robust(
    from: &[Point3],
    to: &[Point3],
    options: &RobustOptions,
) -> Result<RobustFit, GeomError> {
    check_pairs(from, to)?;
    let n = from.len();
    if n < 4 {
        return Err(GeomError::TooFewPoints {
            what: "robust registration",
            needed: 4,
            got: n,
        });
    }
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    let mut squared = vec![0.0; n];
    let mut try_subset = |idx: [usize; 3], best: &mut Option<(f64, Isometry3<f64>)>| {
        let f = [from[idx[0]], from[idx[1]], from[idx[2]]];
        let t = [to[idx[0]], to[idx[1]], to[idx[2]]];
        if !well_shaped(&f) || !well_shaped(&t) {
            return;
        }
        let candidate = horn_unchecked(&f, &t, None);
        for (s, (a, b)) in squared.iter_mut().zip(from.iter().zip(to)) {
            *s = (b - candidate * a).norm_squared();
        }
        let mid = n / 2;
        let (_, median, _) = squared.select_nth_unstable_by(mid, f64::total_cmp);
        let score = *median;
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            *best = Some((score, candidate));
        }
    };
    let all_subsets = n * (n - 1) * (n - 2) / 6;
    if all_subsets <= options.max_subsets {
        for i in 0..n {
            for j in i + 1..n {
                for k in j + 1..n {
                    try_subset([i, j, k], &mut best);
                }
            }
        }
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
        for _ in 0..options.max_subsets {
            let i = rng.random_range(0..n);
            let j = rng.random_range(0..n);
            let k = rng.random_range(0..n);
            if i != j && j != k && i != k {
                try_subset([i, j, k], &mut best);
            }
        }
    }
    let Some((median_sq, mut transform)) = best else {
        return Err(GeomError::Collinear {
            what: "robust registration (no well-shaped 3-point subset)",
            off_line_mm: 0.0,
            along_mm: 0.0,
        });
    };
    // Rousseeuw's small-sample correction for the LMedS scale.
    let correction = 1.0 + 5.0 / (n as f64 - 3.0);
    let mut scale = correction * median_sq.sqrt() / CHI3_MEDIAN;
    let floor = options.sigma_mm.max(0.0);
    let mut threshold = CHI3_999 * scale.max(floor).max(1e-9);
    let mut inliers = vec![false; n];
    for _ in 0..20 {
        let res = residuals(&transform, from, to);
        let next: Vec<bool> = res.iter().map(|r| *r <= threshold).collect();
        let count = next.iter().filter(|k| **k).count();
        if count < 3 || count * 2 < n {
            return Err(GeomError::TooFewInliers {
                inliers: count,
                total: n,
                threshold_mm: threshold,
            });
        }
        let settled = next == inliers;
        inliers = next;
        if settled {
            break;
        }
        let (f, t): (Vec<Point3>, Vec<Point3>) = from
            .iter()
            .zip(to)
            .zip(&inliers)
            .filter(|(_, keep)| **keep)
            .map(|((a, b), _)| (*a, *b))
            .unzip();
        transform = horn_unchecked(&f, &t, None);
        let res_in: f64 = f
            .iter()
            .zip(&t)
            .map(|(a, b)| (b - transform * a).norm_squared())
            .sum();
        let dof = (3 * f.len()).saturating_sub(6).max(1) as f64;
        scale = (res_in / dof).sqrt();
        threshold = CHI3_999 * scale.max(floor).max(1e-9);
    }
    Ok(RobustFit {
        transform,
        inliers,
        threshold_mm: threshold,
        scale_mm: scale,
    })
}

/// A triangle whose smallest height is not tiny against its longest side.
fn well_shaped(p: &[Point3; 3]) -> bool {
    let a = p[1] - p[0];
    let b = p[2] - p[0];
    let c = p[2] - p[1];
    let longest = a.norm().max(b.norm()).max(c.norm());
    if longest <= f64::MIN_POSITIVE {
        return false;
    }
    let area2 = a.cross(&b).norm();
    area2 / (longest * longest) > 1e-3
}
