//! A figure over many values summed up as its mean and its largest value
//! ([`MeanMax`]): the one type the cell's reports use for them (a run's
//! summary, the follow error, the coincidence test).

use serde::{Deserialize, Serialize};

/// A figure's mean and largest value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanMax {
    /// Mean.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

impl MeanMax {
    /// No values: both NaN.
    pub const NONE: MeanMax = MeanMax {
        mean: f64::NAN,
        max: f64::NAN,
    };

    /// Of `values` (the finite ones); `None` when there are none.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<MeanMax> {
        let (mut n, mut sum, mut max) = (0usize, 0.0, f64::NEG_INFINITY);
        for v in values.into_iter().filter(|v| v.is_finite()) {
            n += 1;
            sum += v;
            max = max.max(v);
        }
        (n > 0).then(|| MeanMax {
            mean: sum / n as f64,
            max,
        })
    }

    /// [`MeanMax::of`], [`MeanMax::NONE`] without a finite value.
    pub fn of_or_none(values: impl IntoIterator<Item = f64>) -> MeanMax {
        MeanMax::of(values).unwrap_or(MeanMax::NONE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_largest_of_the_finite_values() {
        let m = MeanMax::of([1.0, f64::NAN, 3.0, 2.0]).unwrap_or(MeanMax::NONE);
        assert_eq!(
            m,
            MeanMax {
                mean: 2.0,
                max: 3.0
            }
        );
        assert_eq!(MeanMax::of([f64::INFINITY]), None);
        assert!(MeanMax::of_or_none(std::iter::empty()).mean.is_nan());
    }
}
