//! Which point noise a prediction uses: the instrument's stated figure, or
//! the residuals' when a chi-squared test says the instrument does not
//! explain them.
//!
//! Under the hypothesis that every residual component is the instrument's
//! noise, `sum r^2 / sigma^2` follows chi-squared on the fit's degrees of
//! freedom. When it exceeds the upper [`CONFIDENCE`] quantile
//! ([`geom::stats::chi_squared_quantile`]), the points are noisier than the
//! instrument (robot-positioned targets, a target that moved, a noise figure
//! that is too low) and the residuals' own estimate is used: a prediction
//! never looks better than the data. This module owns that decision and its
//! wording; the fits that produce the residuals are elsewhere.

use geom::stats::chi_squared_quantile;

/// Probability of the quantile the residuals are tested against.
pub const CONFIDENCE: f64 = 0.95;

/// The outcome of testing a fit's residuals against the instrument.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseTest {
    /// Per-axis noise the instrument explains (mm).
    pub instrument_mm: f64,
    /// Per-axis noise the residuals imply (mm): `sqrt(sum r^2 / dof)`.
    pub from_residuals_mm: f64,
    /// Degrees of freedom of the residuals.
    pub dof: usize,
    /// `sum r^2 / instrument^2`.
    pub chi_squared: f64,
    /// The upper [`CONFIDENCE`] quantile of chi-squared on `dof`.
    pub quantile: f64,
}

impl NoiseTest {
    /// Tests `sum_sq_mm2`, the sum of squared residual components (mm^2),
    /// with `dof` degrees of freedom, against `instrument_mm` per axis.
    /// `None` when there are no degrees of freedom (the residuals are zero
    /// by construction and say nothing) or the instrument's figure is not
    /// positive.
    pub fn new(sum_sq_mm2: f64, dof: usize, instrument_mm: f64) -> Option<NoiseTest> {
        if dof == 0 || instrument_mm.is_nan() || instrument_mm <= 0.0 || !sum_sq_mm2.is_finite() {
            return None;
        }
        let quantile = chi_squared_quantile(CONFIDENCE, dof).ok()?;
        Some(NoiseTest {
            instrument_mm,
            from_residuals_mm: (sum_sq_mm2 / dof as f64).sqrt(),
            dof,
            chi_squared: sum_sq_mm2 / (instrument_mm * instrument_mm),
            quantile,
        })
    }

    /// The residuals exceed what the instrument explains.
    pub fn exceeds(&self) -> bool {
        self.chi_squared > self.quantile
    }

    /// The noise a prediction should use (mm per axis).
    pub fn used_mm(&self) -> f64 {
        if self.exceeds() {
            self.from_residuals_mm
        } else {
            self.instrument_mm
        }
    }

    /// Which noise was used and why, in words.
    pub fn explain(&self) -> String {
        let pct = CONFIDENCE * 100.0;
        if self.exceeds() {
            format!(
                "the residuals' {:.4} mm ({:.2} times the instrument's {:.4} mm): chi-squared \
                 {:.1} on {} degrees of freedom is over its {pct:.0} % quantile {:.1}",
                self.from_residuals_mm,
                self.from_residuals_mm / self.instrument_mm,
                self.instrument_mm,
                self.chi_squared,
                self.dof,
                self.quantile
            )
        } else {
            format!(
                "the instrument's {:.4} mm: the residuals' chi-squared {:.1} on {} degrees of \
                 freedom is within its {pct:.0} % quantile {:.1} (residuals imply {:.4} mm)",
                self.instrument_mm,
                self.chi_squared,
                self.dof,
                self.quantile,
                self.from_residuals_mm
            )
        }
    }
}
