//! Uncertainty of a rigid registration: the predicted target registration error
//! (TRE) anywhere, and the covariance of the transform.
//!
//! Two predictors:
//! - [`fitzpatrick_tre`], Fitzpatrick, West and Maurer (IEEE TMI 17:694, 1998):
//!   `TRE^2(r) = (FLE^2 / N) (1 + 1/3 sum_k d_k^2 / f_k^2)` for identical,
//!   isotropic point errors;
//! - [`RegistrationUncertainty`], first-order propagation of any per-point
//!   covariance (anisotropic tracker noise, different noise per point, weights)
//!   through the least-squares solution. For identical isotropic noise it equals
//!   Fitzpatrick's formula.
//!
//! The linearisation: near the solution, an error `e_i` on point `i` (in the
//! target frame, centred coordinates `q_i`) moves the estimate by a small
//! translation `dt` (at the centroid) and rotation `dw`, found from
//! `min sum w_i |dt + dw x q_i - e_i|^2`; a target `r` then moves by
//! `dt + dw x (r - centroid)`.
//!
//! A registration between two frames that were themselves estimated (each
//! robot's base frame built from tracker measurements, mapped through which
//! the common points reach the fit) inherits their error: if frame `F` is off
//! by a small motion `[dt; dw]` in its own coordinates, every point expressed
//! through it moves rigidly with it, and so does the fitted transform.
//! [`FrameUncertainty`] is that contribution at a target, [`ChainUncertainty`]
//! the registration's and the frames' together (independent measurements, so
//! their covariances add). This module owns those predictions; it does not
//! know what noise an instrument has (the caller supplies covariances).

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector6};

use crate::{GeomError, Point3, Vector3, check_finite};

/// `[v]x`, the matrix with `[v]x w = v x w`.
fn skew(v: &Vector3) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// First-order uncertainty of a registration, expressed in its target (`to`) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationUncertainty {
    /// Weighted centroid of the fiducials in the target frame.
    pub centroid: Point3,
    /// Covariance of `[dt (mm) at the centroid; dw (rad)]`.
    pub covariance_at_centroid: Matrix6<f64>,
    /// Number of fiducials.
    pub n: usize,
}

impl RegistrationUncertainty {
    /// Propagates per-point covariances (mm^2, target frame, both point sets
    /// combined: `cov_to + R cov_from R^T`) through a (weighted) registration.
    ///
    /// `fiducials` are the points in the target frame; `weights` default to 1.
    pub fn new(
        fiducials: &[Point3],
        point_covariances: &[Matrix3<f64>],
        weights: Option<&[f64]>,
    ) -> Result<Self, GeomError> {
        let n = fiducials.len();
        if point_covariances.len() != n {
            return Err(GeomError::LengthMismatch {
                from: n,
                to: point_covariances.len(),
            });
        }
        if n < 3 {
            return Err(GeomError::TooFewPoints {
                what: "registration uncertainty",
                needed: 3,
                got: n,
            });
        }
        check_finite(fiducials)?;
        crate::diagnose::check_not_collinear("registration uncertainty", fiducials)?;
        let ones = vec![1.0; n];
        let w = weights.unwrap_or(&ones);
        let total = crate::register::check_weights(w, n)?;
        let centroid = Point3::from(
            fiducials
                .iter()
                .zip(w)
                .fold(Vector3::zeros(), |acc, (p, wi)| acc + p.coords * *wi)
                / total,
        );
        // Residual model: e_i ~ J_i x, J_i = [I, -[q_i]x], x = [dt; dw].
        let jac = |q: &Vector3| {
            let mut j = nalgebra::Matrix3x6::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(q)));
            j
        };
        let mut h = Matrix6::zeros();
        let mut s = Matrix6::zeros();
        for ((p, cov), wi) in fiducials.iter().zip(point_covariances).zip(w) {
            let j = jac(&(p - centroid));
            let jt = j.transpose();
            h += jt * j * *wi;
            s += jt * cov * j * (*wi * *wi);
        }
        let h_inv = h.try_inverse().ok_or(GeomError::Collinear {
            what: "registration uncertainty",
            off_line_mm: 0.0,
            along_mm: 0.0,
        })?;
        let covariance_at_centroid = h_inv * s * h_inv.transpose();
        Ok(RegistrationUncertainty {
            centroid,
            covariance_at_centroid,
            n,
        })
    }

    /// Same noise on every point: isotropic, `sigma_mm` per axis (both sets combined).
    pub fn isotropic(fiducials: &[Point3], sigma_mm: f64) -> Result<Self, GeomError> {
        let cov = Matrix3::identity() * (sigma_mm * sigma_mm);
        Self::new(fiducials, &vec![cov; fiducials.len()], None)
    }

    /// Covariance (mm^2) of where the registration puts a target at `target`.
    pub fn covariance_at(&self, target: &Point3) -> Matrix3<f64> {
        let d = target - self.centroid;
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&d)));
        j * self.covariance_at_centroid * j.transpose()
    }

    /// Predicted RMS target registration error at `target` (mm).
    pub fn rms_at(&self, target: &Point3) -> f64 {
        self.covariance_at(target).trace().max(0.0).sqrt()
    }

    /// The largest predicted RMS error over an axis-aligned box, and where.
    ///
    /// The squared error is a convex quadratic in the target, so its maximum
    /// over the box is at one of the eight corners.
    pub fn worst_in_box(&self, min: &Point3, max: &Point3) -> (Point3, f64) {
        worst_corner(min, max, |p| self.rms_at(p))
    }

    /// Covariance of the transform's parameters `[t (mm); w (rad)]`, with the
    /// translation taken at the target frame's origin (the transform's own
    /// translation vector) and `w` a small rotation vector.
    pub fn transform_covariance(&self) -> Matrix6<f64> {
        // t_origin = dt + dw x (0 - c) = dt + [c]x dw
        let mut a = Matrix6::identity();
        a.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&skew(&self.centroid.coords));
        a * self.covariance_at_centroid * a.transpose()
    }

    /// Standard deviations of the transform's parameters: `[tx, ty, tz]` in mm
    /// and `[wx, wy, wz]` in degrees.
    pub fn transform_sigmas(&self) -> ([f64; 3], [f64; 3]) {
        sigmas(&self.transform_covariance())
    }
}

/// The corner of an axis-aligned box where `rms` is largest, and its value.
/// (Every predictor here has a squared error convex in the target, so the
/// largest over the box is at a corner.)
fn worst_corner(min: &Point3, max: &Point3, rms: impl Fn(&Point3) -> f64) -> (Point3, f64) {
    let mut worst = (*min, rms(min));
    for corner in 1..8 {
        let p = Point3::new(
            if corner & 1 != 0 { max.x } else { min.x },
            if corner & 2 != 0 { max.y } else { min.y },
            if corner & 4 != 0 { max.z } else { min.z },
        );
        let e = rms(&p);
        if e > worst.1 {
            worst = (p, e);
        }
    }
    worst
}

/// The uncertainty of an estimated frame `F`, seen from frame `A`.
///
/// The estimate is the true frame moved by a small motion `[dt; dw]` (mm,
/// rad) in `F`'s own coordinates, `f_est = f_true * exp([dt; dw])`, with
/// covariance `covariance`; a point fixed in `F`, at `x` in `F`, then
/// appears moved by `R (dt + dw x x)` in `A` (`R` the rotation of
/// `a_from_f`). For a registration whose points reached it through `F`,
/// that is the error the frame adds at a target (the sign does not matter
/// to a covariance).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameUncertainty {
    /// Maps `F` coordinates to `A` coordinates.
    pub a_from_f: Isometry3<f64>,
    /// Covariance of `[dt (mm); dw (rad)]`, in `F`'s coordinates.
    pub covariance: Matrix6<f64>,
}

impl FrameUncertainty {
    /// Covariance (mm^2, `A` axes) of the frame's error at `target_in_a`.
    pub fn covariance_at(&self, target_in_a: &Point3) -> Matrix3<f64> {
        let x = self.a_from_f.inverse() * target_in_a;
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-skew(&x.coords)));
        let r = self.a_from_f.rotation.to_rotation_matrix().into_inner();
        r * j * self.covariance * j.transpose() * r.transpose()
    }

    /// Predicted RMS error the frame adds at `target_in_a` (mm).
    pub fn rms_at(&self, target_in_a: &Point3) -> f64 {
        self.covariance_at(target_in_a).trace().max(0.0).sqrt()
    }

    /// Covariance of the error motion `[t (mm) at A's origin; w (rad)]` in
    /// `A`'s axes (the adjoint of `a_from_f` applied to `covariance`).
    pub fn covariance_in_a(&self) -> Matrix6<f64> {
        let r = self.a_from_f.rotation.to_rotation_matrix().into_inner();
        let t = self.a_from_f.translation.vector;
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&(skew(&t) * r));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad * self.covariance * ad.transpose()
    }
}

/// A registration's uncertainty together with that of the estimated frames
/// its points came through (all independent), in the registration's target
/// frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainUncertainty {
    /// The registration's own part (the common points' noise).
    pub registration: RegistrationUncertainty,
    /// The frames' parts (each `a_from_f` maps into the registration's target frame).
    pub frames: Vec<FrameUncertainty>,
}

impl ChainUncertainty {
    /// Covariance (mm^2) of where the chain puts a target at `target`.
    pub fn covariance_at(&self, target: &Point3) -> Matrix3<f64> {
        self.frames
            .iter()
            .fold(self.registration.covariance_at(target), |acc, f| {
                acc + f.covariance_at(target)
            })
    }

    /// Predicted RMS error at `target` (mm).
    pub fn rms_at(&self, target: &Point3) -> f64 {
        self.covariance_at(target).trace().max(0.0).sqrt()
    }

    /// Predicted RMS error at `target` of the frames alone (mm).
    pub fn frames_rms_at(&self, target: &Point3) -> f64 {
        self.frames
            .iter()
            .fold(0.0, |acc, f| acc + f.covariance_at(target).trace().max(0.0))
            .sqrt()
    }

    /// The largest predicted RMS error over an axis-aligned box, and where
    /// (a corner: the squared error is a sum of convex quadratics).
    pub fn worst_in_box(&self, min: &Point3, max: &Point3) -> (Point3, f64) {
        worst_corner(min, max, |p| self.rms_at(p))
    }

    /// Covariance of the transform's parameters `[t (mm); w (rad)]` with the
    /// translation at the target frame's origin, as
    /// [`RegistrationUncertainty::transform_covariance`], frames included.
    pub fn transform_covariance(&self) -> Matrix6<f64> {
        self.frames
            .iter()
            .fold(self.registration.transform_covariance(), |acc, f| {
                acc + f.covariance_in_a()
            })
    }

    /// Standard deviations of the transform's parameters: `[tx, ty, tz]` in
    /// mm and `[wx, wy, wz]` in degrees, frames included.
    pub fn transform_sigmas(&self) -> ([f64; 3], [f64; 3]) {
        sigmas(&self.transform_covariance())
    }
}

fn sigmas(cov: &Matrix6<f64>) -> ([f64; 3], [f64; 3]) {
    let d: Vector6<f64> = cov.diagonal().map(|v| v.max(0.0).sqrt());
    (
        [d[0], d[1], d[2]],
        [d[3].to_degrees(), d[4].to_degrees(), d[5].to_degrees()],
    )
}

/// Fitzpatrick's expected TRE at `target` for `fle_rms_mm`, the RMS (3D) fiducial
/// localisation error, identical and isotropic on every fiducial.
pub fn fitzpatrick_tre(
    fiducials: &[Point3],
    fle_rms_mm: f64,
    target: &Point3,
) -> Result<f64, GeomError> {
    let n = fiducials.len();
    if n < 3 {
        return Err(GeomError::TooFewPoints {
            what: "Fitzpatrick TRE",
            needed: 3,
            got: n,
        });
    }
    let axes = crate::diagnose::check_not_collinear("Fitzpatrick TRE", fiducials)?;
    let d = target - axes.centroid;
    let mut sum = 0.0;
    for k in 0..3 {
        let axis = axes.axes[k].into_inner();
        // Distance of the target from principal axis k.
        let dk2 = (d - axis * d.dot(&axis)).norm_squared();
        // RMS distance of the fiducials from principal axis k: the other two spreads.
        let fk2: f64 = (0..3)
            .filter(|&m| m != k)
            .map(|m| axes.spread_mm[m].powi(2))
            .sum();
        sum += dk2 / fk2;
    }
    Ok((fle_rms_mm * fle_rms_mm / n as f64 * (1.0 + sum / 3.0)).sqrt())
}

/// FLE (3D RMS) estimated from registration residuals: `FRE^2 = (1 - 2/N) FLE^2`.
pub fn fle_from_residuals(residuals_mm: &[f64]) -> Option<f64> {
    let n = residuals_mm.len();
    if n <= 2 {
        return None;
    }
    let fre2 = residuals_mm.iter().map(|r| r * r).sum::<f64>() / n as f64;
    Some((fre2 / (1.0 - 2.0 / n as f64)).sqrt())
}
