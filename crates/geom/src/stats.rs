//! The few distribution quantiles the calibration's noise tests need: the
//! standard normal quantile and the upper quantile of chi-squared.
//!
//! Chi-squared uses the Wilson-Hilferty approximation (1931): `(X / k)^(1/3)`
//! is nearly normal with mean `1 - 2 / (9k)` and variance `2 / (9k)`, so
//! `q_p(k) = k (1 - 2/(9k) + z_p sqrt(2/(9k)))^3`. Against the exact table
//! values its 95 % quantile is within 2.5 % at one degree of freedom, 0.6 %
//! at three and 0.1 % from ten on (the tests check it against the table);
//! that is ample for deciding whether residuals exceed an instrument, and
//! spares a statistics dependency. The normal quantile is Acklam's rational
//! approximation (relative error below 1.2e-9). This module owns these
//! numbers; it does not decide what a test's outcome means.

use crate::GeomError;

/// The standard normal distribution's quantile: `z` with `P(Z <= z) = p`.
pub fn normal_quantile(p: f64) -> Result<f64, GeomError> {
    if !(p > 0.0 && p < 1.0) {
        return Err(GeomError::OutOfDomain {
            what: "normal quantile probability",
            value: p,
            expected: "strictly between 0 and 1",
        });
    }
    // Acklam's coefficients.
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.024_25;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    Ok(if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    })
}

/// The `p` quantile of chi-squared on `dof` degrees of freedom
/// (Wilson-Hilferty; see the module doc for its accuracy).
pub fn chi_squared_quantile(p: f64, dof: usize) -> Result<f64, GeomError> {
    if dof == 0 {
        return Err(GeomError::OutOfDomain {
            what: "chi-squared degrees of freedom",
            value: 0.0,
            expected: "at least 1",
        });
    }
    let z = normal_quantile(p)?;
    let k = dof as f64;
    let v = 2.0 / (9.0 * k);
    Ok(k * (1.0 - v + z * v.sqrt()).max(0.0).powi(3))
}
