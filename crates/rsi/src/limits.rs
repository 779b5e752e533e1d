//! Correction limits: how far one cycle's correction and the sum of all may
//! move the robot, and the clamping that keeps every answer within them.
//!
//! `RSI_ON(#RELATIVE)` makes each cycle's correction an increment added to
//! the sum so far; `RSI_ON(#ABSOLUTE)` makes it the whole correction since
//! `RSI_ON`. Either way the limiter follows the sum: a correction whose step
//! is beyond the per-cycle limit, or whose sum is beyond the total limit, is
//! cut to the limit (per component: X, Y, Z in mm, A, B, C in deg, A1..A6 in
//! deg), and the cycle is counted as clamped. A value that is NaN or infinite
//! is replaced by no correction, and counted the same way. The controller's
//! own correction limits (the context's `PosCorr` and `AxisCorr` objects)
//! remain: these are the PC's, kept inside them so the robot never needs to
//! refuse one.
//!
//! The sum is of what was sent. Under `#RELATIVE` an answer the controller
//! counted late is not applied, so the robot's correction can stand short of
//! this sum (never beyond it): a corrector should work from the robot's
//! reported pose (`RIst`), not from what it sent.

/// The correction mode of `RSI_ON`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// `#RELATIVE`: each answer's correction adds to the previous ones.
    #[default]
    Relative,
    /// `#ABSOLUTE`: each answer's correction is the whole correction.
    Absolute,
}

/// The PC's correction limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// The most one cycle may move X, Y or Z (mm).
    pub per_cycle_mm: f64,
    /// The most one cycle may turn A, B or C (deg).
    pub per_cycle_deg: f64,
    /// The most the sum of corrections may move X, Y or Z (mm).
    pub total_mm: f64,
    /// The most the sum may turn A, B or C (deg).
    pub total_deg: f64,
    /// The most one cycle may move an axis (deg).
    pub axis_per_cycle_deg: f64,
    /// The most the sum may move an axis (deg).
    pub axis_total_deg: f64,
}

impl Limits {
    /// Tandem's limits for fine corrections at a hole: 0.5 mm and 0.1 deg a
    /// cycle (125 mm/s and 25 deg/s at 4 ms), 5 mm and 2 deg in all, axes
    /// 0.1 deg a cycle and 2 deg in all. `robot/kuka/TandemRsi.rsix` sets the
    /// controller's limits to the same totals.
    pub const TANDEM: Limits = Limits {
        per_cycle_mm: 0.5,
        per_cycle_deg: 0.1,
        total_mm: 5.0,
        total_deg: 2.0,
        axis_per_cycle_deg: 0.1,
        axis_total_deg: 2.0,
    };

    /// Tandem's limits for driving the slave along a path from the master's
    /// pose (`coord::follow`, under `#ABSOLUTE`): 4 mm and 0.5 deg a cycle
    /// (1 m/s at 4 ms, 333 mm/s at 12 ms), 1500 mm and 20 deg in all (a
    /// 1 m move with room for the approach), axes as [`Limits::TANDEM`]. A
    /// context driving the slave so needs `PosCorr` limits as wide, which
    /// `robot/kuka/TandemRsi.rsix` (made for fine corrections) does not have.
    pub const FOLLOW: Limits = Limits {
        per_cycle_mm: 4.0,
        per_cycle_deg: 0.5,
        total_mm: 1500.0,
        total_deg: 20.0,
        axis_per_cycle_deg: 0.1,
        axis_total_deg: 2.0,
    };

    /// The first limit that is not a positive finite number, by name.
    pub fn invalid(&self) -> Option<&'static str> {
        [
            ("per_cycle_mm", self.per_cycle_mm),
            ("per_cycle_deg", self.per_cycle_deg),
            ("total_mm", self.total_mm),
            ("total_deg", self.total_deg),
            ("axis_per_cycle_deg", self.axis_per_cycle_deg),
            ("axis_total_deg", self.axis_total_deg),
        ]
        .into_iter()
        .find(|(_, v)| !(v.is_finite() && *v > 0.0))
        .map(|(n, _)| n)
    }
}

impl Default for Limits {
    fn default() -> Self {
        Limits::TANDEM
    }
}

/// Keeps the corrections within [`Limits`], following their sum.
#[derive(Debug, Clone, PartialEq)]
pub struct Limiter {
    limits: Limits,
    mode: Mode,
    cartesian_sum: [f64; 6],
    axes_sum: [f64; 6],
}

impl Limiter {
    /// A limiter with nothing corrected yet.
    pub fn new(limits: Limits, mode: Mode) -> Self {
        Limiter {
            limits,
            mode,
            cartesian_sum: [0.0; 6],
            axes_sum: [0.0; 6],
        }
    }

    /// Limits one cycle's Cartesian correction `X Y Z A B C` in place (as the
    /// mode reads it); true when anything was cut.
    pub fn cartesian(&mut self, v: &mut [f64; 6]) -> bool {
        let l = self.limits;
        let step = [l.per_cycle_mm, l.per_cycle_mm, l.per_cycle_mm]
            .into_iter()
            .chain([l.per_cycle_deg; 3]);
        let total = [l.total_mm, l.total_mm, l.total_mm]
            .into_iter()
            .chain([l.total_deg; 3]);
        let mut cut = false;
        for (i, (s, t)) in step.zip(total).enumerate() {
            cut |= limit_one(self.mode, &mut v[i], &mut self.cartesian_sum[i], s, t);
        }
        cut
    }

    /// Limits one cycle's axis correction A1..A6 in place; true when cut.
    pub fn axes(&mut self, v: &mut [f64; 6]) -> bool {
        let (s, t) = (self.limits.axis_per_cycle_deg, self.limits.axis_total_deg);
        let mut cut = false;
        for (x, sum) in v.iter_mut().zip(self.axes_sum.iter_mut()) {
            cut |= limit_one(self.mode, x, sum, s, t);
        }
        cut
    }

    /// The sum of the Cartesian corrections sent so far.
    pub fn cartesian_sum(&self) -> [f64; 6] {
        self.cartesian_sum
    }

    /// The sum of the axis corrections sent so far.
    pub fn axes_sum(&self) -> [f64; 6] {
        self.axes_sum
    }
}

/// One component, as the mode reads it: the step cut to `step`, the sum
/// cut to `total`, the value rewritten; true when the value was changed.
fn limit_one(mode: Mode, value: &mut f64, sum: &mut f64, step: f64, total: f64) -> bool {
    let asked = *value;
    match mode {
        Mode::Relative => {
            let mut v = if asked.is_finite() {
                asked.clamp(-step, step)
            } else {
                0.0
            };
            let s = *sum + v;
            if s > total {
                v = total - *sum;
                *sum = total;
            } else if s < -total {
                v = -total - *sum;
                *sum = -total;
            } else {
                *sum = s;
            }
            *value = v;
        }
        Mode::Absolute => {
            let v = if !asked.is_finite() {
                *sum
            } else if (asked - *sum).abs() <= step {
                asked
            } else {
                *sum + (asked - *sum).signum() * step
            };
            *sum = v.clamp(-total, total);
            *value = *sum;
        }
    }
    asked != *value
}
