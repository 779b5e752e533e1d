//! The crate's one error type: what went wrong, with the numbers that show it.

/// Why a geometric computation could not give a trustworthy answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeomError {
    /// Fewer points than the computation needs.
    #[error("{what} needs at least {needed} points, got {got}")]
    TooFewPoints {
        /// The computation.
        what: &'static str,
        /// Minimum number of points.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// Two point lists that must pair up have different lengths.
    #[error("point lists differ in length: {from} and {to}")]
    LengthMismatch {
        /// Length of the first list.
        from: usize,
        /// Length of the second list.
        to: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("point {index} has a coordinate that is not a finite number")]
    NotFinite {
        /// Zero-based index of the point.
        index: usize,
    },
    /// All points lie on one line, so a plane or rotation is undefined.
    #[error(
        "{what}: the points are collinear (RMS {off_line_mm:.3e} mm off their best line, \
         {along_mm:.3} mm along it); measure points off that line"
    )]
    Collinear {
        /// The computation.
        what: &'static str,
        /// RMS distance of the points from their best-fit line.
        off_line_mm: f64,
        /// RMS spread of the points along that line.
        along_mm: f64,
    },
    /// All points coincide, so no direction is defined.
    #[error("{what}: the points coincide (RMS spread {spread_mm:.3e} mm)")]
    Coincident {
        /// The computation.
        what: &'static str,
        /// RMS distance of the points from their centroid.
        spread_mm: f64,
    },
    /// A weight is negative, not finite, or all weights are zero.
    #[error("weight {index} is {value}: weights must be finite, non-negative and not all zero")]
    BadWeight {
        /// Index of the offending weight (the first one, or 0 when all are zero).
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A 4x4 matrix is not a rigid transform.
    #[error("matrix is not a rigid transform: {reason}")]
    NotRigid {
        /// What is wrong with it.
        reason: String,
    },
    /// An iterative fit did not settle.
    #[error("{what} did not converge in {iterations} iterations")]
    NoConvergence {
        /// The computation.
        what: &'static str,
        /// Iterations spent.
        iterations: usize,
    },
    /// Robust registration found too few points that agree with one transform.
    #[error(
        "robust registration: only {inliers} of {total} points agree within {threshold_mm:.4} mm; \
         the point sets do not describe one rigid motion"
    )]
    TooFewInliers {
        /// Points that agreed with the best transform.
        inliers: usize,
        /// Points given.
        total: usize,
        /// The inlier threshold used.
        threshold_mm: f64,
    },
    /// A number outside the domain of a function (a probability outside
    /// `(0, 1)`, zero degrees of freedom).
    #[error("{what}: {value} is outside its domain ({expected})")]
    OutOfDomain {
        /// The argument.
        what: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// A KUKA Status or Turn with bits that are not carried.
    #[error(
        "Status {status} / Turn {turn}: Status has bits 0-2 (0..=7), Turn bits 0-5 for A1-A6 (0..=63)"
    )]
    BadArmConfig {
        /// The Status given.
        status: u8,
        /// The Turn given.
        turn: u8,
    },
}
