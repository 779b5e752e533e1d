//! Kinematic identification of one robot from tracker measurements of a
//! target on its flange at many poses: the geometric parameters of a
//! [`ChainModel`] (link lengths and offsets, joint zeros, axis tilts, the
//! base-frame correction) and the target's offset on the flange, by
//! Levenberg-Marquardt on the position residuals.
//!
//! # Which parameters
//!
//! The chain has more numbers than points on a flange can tell apart (a
//! translation along a joint axis moves nothing; the target's offset along A6
//! is the flange's). The complete, minimal set is found numerically, twice,
//! by ordered Gram-Schmidt (QR in a fixed order of preference, each column
//! scaled to unit length): once on many random poses of the nominal model
//! (what no pose set can separate: [`RobotIdReport::redundant`]), then on
//! the given poses (what this pose set cannot: [`RobotIdReport::unidentifiable`],
//! for example A6's parameters when A6 never moves). A parameter is dropped
//! when its column's part outside the span of those kept before it is below
//! [`IdOptions::structural_tolerance`] or [`IdOptions::pose_tolerance`]. The
//! order ([`preference_order`]) keeps the names one would look for: the
//! target, the joint zeros, the OPW lengths, then the base correction, then
//! the other positions and the tilts; of two parameters that act alike, the
//! later one is dropped.
//!
//! # Figures
//!
//! `rms_before_mm` is the nominal model with the target offset that fits it
//! best (linear least squares; the known one with
//! [`IdOptions::known_target_mm`]), `rms_after_mm` the identified model. Each
//! identified parameter's sigma is from the residual variance and
//! `(J^T J)^-1`. Observability (pose-selection advice) is from the singular
//! values of the identification Jacobian with lengths in mm and angles in
//! mrad (1 mrad moves a point 1 mm at 1 m): Borm and Menq's
//! `O1 = (prod sigma_i)^(1/m) / sqrt(n)` (m parameters, n poses; larger is
//! better) and the condition number.
//!
//! Joint compliance (A2/A3 bending under gravity) is not identified: it
//! needs the arm's masses, which the model does not carry. This module does
//! not read files (see [`crate::poses`]) or decide where models are used.

use kin::RobotModel;
use kin::chain::{ChainModel, ChainParam};
use nalgebra::{DMatrix, DVector, Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::CalibError;
use crate::poses::PoseMeasurement;

/// Tuning of [`identify`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdOptions {
    /// Random poses of the structural analysis.
    pub structural_poses: usize,
    /// Relative size below which a column counts as dependent in the
    /// structural analysis (exact data: only rounding is below it).
    pub structural_tolerance: f64,
    /// Relative size below which a column counts as dependent on the given
    /// poses: a parameter whose sigma would be more than `1 / tolerance` times
    /// that of a well-measured one is not identified.
    pub pose_tolerance: f64,
    /// Largest Levenberg-Marquardt iterations.
    pub max_iterations: usize,
    /// The target's offset on the flange when it is known (a machined
    /// adapter; KUKA flange frame, mm): then it is not identified, and the
    /// flange's own offset along A6 (`flange z`) and A6's zero become
    /// identifiable. `None`: identified with the rest.
    pub known_target_mm: Option<[f64; 3]>,
}

impl Default for IdOptions {
    fn default() -> Self {
        IdOptions {
            structural_poses: 200,
            structural_tolerance: 1e-7,
            pose_tolerance: 1e-4,
            max_iterations: 100,
            known_target_mm: None,
        }
    }
}

/// One parameter of the identification: a chain parameter or a target coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdParam {
    /// A number of the chain model.
    Chain(ChainParam),
    /// The target's offset on the flange, KUKA flange frame (0..3 = X, Y, Z; mm).
    Target(usize),
}

impl IdParam {
    /// Its name (`target x` or the chain parameter's).
    pub fn name(&self) -> String {
        match self {
            IdParam::Chain(p) => p.name(),
            IdParam::Target(c) => format!("target {}", ["x", "y", "z"][*c]),
        }
    }

    /// `mm` or `deg`.
    pub fn unit(&self) -> &'static str {
        match self {
            IdParam::Chain(p) => p.unit(),
            IdParam::Target(_) => "mm",
        }
    }

    fn is_angle(&self) -> bool {
        matches!(self, IdParam::Chain(p) if p.is_angle())
    }
}

/// The order in which parameters are kept when several act alike (see the
/// module documentation).
pub fn preference_order() -> Vec<IdParam> {
    use ChainParam::*;
    let mut v: Vec<IdParam> = (0..3).map(IdParam::Target).collect();
    let mut chain: Vec<ChainParam> = (0..6).map(JointZero).collect();
    chain.extend([
        JointPosition(1, 0),
        JointPosition(1, 2),
        JointPosition(2, 2),
        JointPosition(3, 0),
        JointPosition(3, 2),
        JointPosition(1, 1),
        // c4, the flange's offset along A6.
        FlangePosition(2),
    ]);
    chain.extend((0..3).map(BasePosition));
    chain.extend((0..3).map(BaseRotation));
    for p in ChainParam::all() {
        if !chain.contains(&p) {
            chain.push(p);
        }
    }
    v.extend(chain.into_iter().map(IdParam::Chain));
    v
}

/// One identified parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifiedParameter {
    /// Its name.
    pub name: String,
    /// `mm` or `deg`.
    pub unit: &'static str,
    /// The nominal value (for the target: the nominal model's best fit).
    pub nominal: f64,
    /// The identified value.
    pub identified: f64,
    /// One standard deviation of the identified value.
    pub sigma: f64,
}

/// How well the poses determine the parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observability {
    /// Borm and Menq's O1 (mm per mm or per mrad, per pose; larger is better).
    pub o1: f64,
    /// Largest over smallest singular value.
    pub condition_number: f64,
    /// Smallest singular value.
    pub singular_min: f64,
    /// Largest singular value.
    pub singular_max: f64,
    /// Poses used.
    pub poses: usize,
    /// Parameters identified.
    pub parameters: usize,
}

/// The result of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobotIdReport {
    /// The identified parameters, in [`preference_order`].
    pub parameters: Vec<IdentifiedParameter>,
    /// RMS position residual of the nominal model with its best target (mm).
    pub rms_before_mm: f64,
    /// RMS position residual of the identified model (mm).
    pub rms_after_mm: f64,
    /// Largest position residual of the identified model (mm).
    pub max_after_mm: f64,
    /// Parameters of the minimal set that these poses cannot identify (kept nominal).
    pub unidentifiable: Vec<String>,
    /// Parameters no set of point measurements can separate from those kept (kept nominal).
    pub redundant: Vec<String>,
    /// Pose-selection figures.
    pub observability: Observability,
    /// The identified model.
    pub model: ChainModel,
    /// The identified target offset on the flange (mm, flange frame).
    pub target_in_flange_mm: Vector3<f64>,
    /// The target offset the nominal model fits best (mm, flange frame).
    pub nominal_target_in_flange_mm: Vector3<f64>,
    /// Levenberg-Marquardt iterations taken.
    pub iterations: usize,
}

/// How far a model's predictions are from measured poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    /// Mean distance (mm).
    pub mean_mm: f64,
    /// Largest distance (mm).
    pub max_mm: f64,
    /// RMS distance (mm).
    pub rms_mm: f64,
    /// Poses compared.
    pub points: usize,
}

/// The distances between `model`'s prediction of the target at each pose
/// and its measured position.
pub fn validate_model(
    model: &ChainModel,
    target_in_flange_mm: &Vector3<f64>,
    poses: &[PoseMeasurement],
) -> Validation {
    let t = Point3::from(*target_in_flange_mm);
    let d: Vec<f64> = poses
        .iter()
        .map(|p| (model.forward(&p.joints_deg) * t - p.target_in_base).norm())
        .collect();
    let n = d.len().max(1) as f64;
    Validation {
        mean_mm: d.iter().sum::<f64>() / n,
        max_mm: d.iter().copied().fold(0.0, f64::max),
        rms_mm: (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
        points: d.len(),
    }
}

/// The target offset that fits `model` best to the poses (linear least squares).
pub fn fit_target(model: &ChainModel, poses: &[PoseMeasurement]) -> Vector3<f64> {
    // p = R t + o; t = mean(R^T (p - o)) since R^T R = I.
    let mut sum = Vector3::zeros();
    for p in poses {
        let f = model.forward(&p.joints_deg);
        sum += f.rotation.inverse() * (p.target_in_base.coords - f.translation.vector);
    }
    sum / poses.len().max(1) as f64
}

/// Stacked residuals (measured minus predicted) and the Jacobian of the
/// prediction for `params`.
fn linearise(
    model: &ChainModel,
    target: &Vector3<f64>,
    poses: &[(&[f64; 6], Point3<f64>)],
    params: &[IdParam],
) -> (DVector<f64>, DMatrix<f64>) {
    let chain: Vec<ChainParam> = params
        .iter()
        .filter_map(|p| match p {
            IdParam::Chain(c) => Some(*c),
            IdParam::Target(_) => None,
        })
        .collect();
    let t = Point3::from(*target);
    let mut r = DVector::zeros(3 * poses.len());
    let mut jac = DMatrix::zeros(3 * poses.len(), params.len());
    for (i, (q, measured)) in poses.iter().enumerate() {
        let (p, jc) = model.point_jacobian(q, &t, &chain);
        let rot: Matrix3<f64> = model.forward(q).rotation.to_rotation_matrix().into_inner();
        let d = measured - p;
        r.fixed_rows_mut::<3>(3 * i).copy_from(&d);
        let mut k_chain = 0;
        for (k, param) in params.iter().enumerate() {
            let col: Vector3<f64> = match param {
                IdParam::Chain(_) => {
                    let c = jc.column(k_chain).into_owned();
                    k_chain += 1;
                    c
                }
                IdParam::Target(c) => rot.column(*c).into_owned(),
            };
            jac.fixed_view_mut::<3, 1>(3 * i, k).copy_from(&col);
        }
    }
    (r, jac)
}

/// Ordered Gram-Schmidt: the indices of `candidates` whose unit-scaled
/// column keeps more than `tolerance` outside the span of those kept before.
fn independent(jac: &DMatrix<f64>, tolerance: f64) -> Vec<bool> {
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut keep = vec![false; jac.ncols()];
    for (k, kept) in keep.iter_mut().enumerate() {
        let c = jac.column(k).into_owned();
        let norm = c.norm();
        if norm == 0.0 || !norm.is_finite() {
            continue;
        }
        let mut v = c / norm;
        // Twice, for numerical orthogonality.
        for _ in 0..2 {
            for b in &basis {
                let d = b.dot(&v);
                v -= b * d;
            }
        }
        let rest = v.norm();
        if rest > tolerance {
            basis.push(v / rest);
            *kept = true;
        }
    }
    keep
}

fn apply(
    model: &mut ChainModel,
    target: &mut Vector3<f64>,
    params: &[IdParam],
    step: &DVector<f64>,
) {
    for (p, d) in params.iter().zip(step.iter()) {
        match p {
            IdParam::Chain(c) => model.set(*c, model.get(*c) + d),
            IdParam::Target(c) => target[*c] += d,
        }
    }
}

fn rms(r: &DVector<f64>) -> f64 {
    (r.norm_squared() / (r.len() / 3).max(1) as f64).sqrt()
}

/// Identifies the chain of a robot whose nominal model is `nominal` from
/// `poses` (read from `file`, which names it in errors).
///
/// # Errors
/// [`CalibError::Input`] when there are fewer equations than parameters,
/// when a pose is outside the joint limits, or when the iteration fails.
pub fn identify(
    file: &str,
    poses: &[PoseMeasurement],
    nominal: &RobotModel,
    options: &IdOptions,
) -> Result<RobotIdReport, CalibError> {
    let input = |problem: String| CalibError::Input {
        file: file.into(),
        problem,
    };
    for p in poses {
        if !nominal.within_limits(&p.joints_deg) {
            return Err(input(format!(
                "line {}: pose {:?} {:?} is outside the joint limits of {}",
                p.line, p.name, p.joints_deg, nominal.name
            )));
        }
    }
    let start = ChainModel::from_nominal(nominal);
    let known = options.known_target_mm.map(Vector3::from);
    let order: Vec<IdParam> = preference_order()
        .into_iter()
        .filter(|p| known.is_none() || !matches!(p, IdParam::Target(_)))
        .collect();

    // Structural: random poses, a target off every axis.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
    let random: Vec<([f64; 6], Point3<f64>)> = (0..options.structural_poses.max(10))
        .map(|_| {
            let mut q = [0.0; 6];
            for (qi, [lo, hi]) in q.iter_mut().zip(&nominal.limits_deg) {
                *qi = rng.random_range(*lo..=*hi);
            }
            (q, Point3::origin())
        })
        .collect();
    let refs: Vec<(&[f64; 6], Point3<f64>)> = random.iter().map(|(q, p)| (q, *p)).collect();
    let generic = known.unwrap_or(Vector3::new(83.0, 151.0, -37.0));
    let (_, jac) = linearise(&start, &generic, &refs, &order);
    let structural = independent(&jac, options.structural_tolerance);
    let minimal: Vec<IdParam> = order
        .iter()
        .zip(&structural)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    let redundant: Vec<String> = order
        .iter()
        .zip(&structural)
        .filter(|(_, k)| !**k)
        .map(|(p, _)| p.name())
        .collect();

    let data: Vec<(&[f64; 6], Point3<f64>)> = poses
        .iter()
        .map(|p| (&p.joints_deg, p.target_in_base))
        .collect();
    let nominal_target = known.unwrap_or_else(|| fit_target(&start, poses));
    let (r0, jac) = linearise(&start, &nominal_target, &data, &minimal);
    let rms_before_mm = rms(&r0);
    let on_poses = independent(&jac, options.pose_tolerance);
    let params: Vec<IdParam> = minimal
        .iter()
        .zip(&on_poses)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    let unidentifiable: Vec<String> = minimal
        .iter()
        .zip(&on_poses)
        .filter(|(_, k)| !**k)
        .map(|(p, _)| p.name())
        .collect();
    let m = params.len();
    if 3 * poses.len() <= m {
        return Err(input(format!(
            "{} poses give {} equations for {m} parameters: measure at least {} poses \
             (several times that for a good identification)",
            poses.len(),
            3 * poses.len(),
            m / 3 + 1
        )));
    }

    // Levenberg-Marquardt on the unit-scaled columns, through the SVD.
    let mut model = start.clone();
    let mut target = nominal_target;
    let (mut r, mut jac) = linearise(&model, &target, &data, &params);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-6;
    let mut iterations = 0;
    for _ in 0..options.max_iterations {
        iterations += 1;
        let scale: Vec<f64> = (0..m).map(|k| jac.column(k).norm().max(1e-300)).collect();
        let mut js = jac.clone();
        for (k, s) in scale.iter().enumerate() {
            js.column_mut(k).scale_mut(1.0 / s);
        }
        let svd = js.svd(true, true);
        let (Some(u), Some(vt)) = (&svd.u, &svd.v_t) else {
            return Err(input("the identification Jacobian has no SVD".into()));
        };
        let utr = u.transpose() * &r;
        let mut improved = false;
        for _ in 0..20 {
            let mut z = DVector::zeros(m);
            for k in 0..m {
                let s = svd.singular_values[k];
                z[k] = s / (s * s + lambda) * utr[k];
            }
            let mut step = vt.transpose() * z;
            for (k, s) in scale.iter().enumerate() {
                step[k] /= s;
            }
            let mut trial = model.clone();
            let mut trial_target = target;
            apply(&mut trial, &mut trial_target, &params, &step);
            let (tr, tj) = linearise(&trial, &trial_target, &data, &params);
            let trial_cost = tr.norm_squared();
            if trial_cost.is_finite() && trial_cost <= cost {
                let gain = cost - trial_cost;
                model = trial;
                target = trial_target;
                r = tr;
                jac = tj;
                lambda = (lambda / 10.0).max(1e-12);
                improved = gain > cost * 1e-15 && gain > 1e-24;
                cost = trial_cost;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !cost.is_finite() {
        return Err(input("the identification diverged".into()));
    }

    // Sigmas: s^2 (J^T J)^-1, through the SVD of the scaled Jacobian.
    let dof = (3 * poses.len() - m) as f64;
    let s2 = cost / dof;
    let scale: Vec<f64> = (0..m).map(|k| jac.column(k).norm().max(1e-300)).collect();
    let mut js = jac.clone();
    for (k, s) in scale.iter().enumerate() {
        js.column_mut(k).scale_mut(1.0 / s);
    }
    let svd = js.clone().svd(false, true);
    let mut sigma = vec![0.0; m];
    if let Some(vt) = &svd.v_t {
        for (k, sg) in sigma.iter_mut().enumerate() {
            let mut var = 0.0;
            for i in 0..m {
                let s = svd.singular_values[i];
                if s > 0.0 {
                    var += (vt[(i, k)] / s).powi(2);
                }
            }
            *sg = (s2 * var).sqrt() / scale[k];
        }
    }

    // Observability: lengths in mm, angles in mrad.
    let mut jp = jac.clone();
    for (k, p) in params.iter().enumerate() {
        if p.is_angle() {
            // mm per degree -> mm per mrad.
            jp.column_mut(k).scale_mut(0.18 / std::f64::consts::PI);
        }
    }
    let sv = jp.singular_values();
    let singular_max = sv.max();
    let singular_min = sv.min();
    let log_mean = sv.iter().map(|s| s.max(1e-300).ln()).sum::<f64>() / m.max(1) as f64;
    let observability = Observability {
        o1: log_mean.exp() / (poses.len() as f64).sqrt(),
        condition_number: singular_max / singular_min,
        singular_min,
        singular_max,
        poses: poses.len(),
        parameters: m,
    };

    let value = |mdl: &ChainModel, t: &Vector3<f64>, p: &IdParam| match p {
        IdParam::Chain(c) => mdl.get(*c),
        IdParam::Target(c) => t[*c],
    };
    let parameters = params
        .iter()
        .zip(&sigma)
        .map(|(p, s)| IdentifiedParameter {
            name: p.name(),
            unit: p.unit(),
            nominal: value(&start, &nominal_target, p),
            identified: value(&model, &target, p),
            sigma: *s,
        })
        .collect();
    let after = validate_model(&model, &target, poses);
    model.source = format!(
        "identified from {file}: {} poses, {m} parameters, {:.4} mm RMS (nominal {:.4} mm)",
        poses.len(),
        after.rms_mm,
        rms_before_mm
    );
    Ok(RobotIdReport {
        parameters,
        rms_before_mm,
        rms_after_mm: after.rms_mm,
        max_after_mm: after.max_mm,
        unidentifiable,
        redundant,
        observability,
        model,
        target_in_flange_mm: target,
        nominal_target_in_flange_mm: nominal_target,
        iterations,
    })
}
