//! Pure geometry for Tandem: frames and poses, KUKA `X Y Z A B C`, least-squares
//! fits, rigid registration and its uncertainty, and a figure's mean and
//! largest value ([`summary::MeanMax`]).
//!
//! This crate owns the mathematics the calibration workflows and the cell rely
//! on. It does no I/O, no logging and no async; every function takes points and
//! returns numbers or a typed [`GeomError`]. Units: millimetres for lengths at
//! every public boundary; angles are degrees where they are KUKA angles
//! ([`frame::Kuka`]) and radians inside the math.
//!
//! Transforms are named by what they map: `base1_from_base2 * p_in_base2 =
//! p_in_base1`. The registration functions return `to_from_from`, the transform
//! that maps the `from` points onto the `to` points.
//!
//! ```
//! use geom::{register, Point3};
//! use nalgebra::{Isometry3, Vector3};
//!
//! let base1_from_base2 = Isometry3::new(Vector3::new(3983.6, -11.2, 4.3), Vector3::new(0.0, 0.0, 3.1));
//! let in_base2 = [Point3::new(0.0, 0.0, 0.0), Point3::new(1000.0, 0.0, 0.0),
//!                 Point3::new(0.0, 800.0, 0.0), Point3::new(0.0, 0.0, 600.0)];
//! let in_base1: Vec<_> = in_base2.iter().map(|p| base1_from_base2 * p).collect();
//! let fitted = register::horn(&in_base2, &in_base1)?;
//! assert!((fitted.translation.vector - base1_from_base2.translation.vector).norm() < 1e-9);
//! # Ok::<(), geom::GeomError>(())
//! ```

pub mod diagnose;
mod error;
pub mod fit;
pub mod frame;
pub mod register;
pub mod stats;
pub mod summary;
pub mod uncertainty;

pub use error::GeomError;

/// A point in millimetres.
pub type Point3 = nalgebra::Point3<f64>;
/// A vector in millimetres (or a unit direction).
pub type Vector3 = nalgebra::Vector3<f64>;

/// Checks that every coordinate is finite; names the first bad point.
pub(crate) fn check_finite(points: &[Point3]) -> Result<(), GeomError> {
    match points
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        Some(index) => Err(GeomError::NotFinite { index }),
        None => Ok(()),
    }
}

/// The centroid of a non-empty slice (the caller checks non-emptiness).
pub(crate) fn centroid(points: &[Point3]) -> Point3 {
    let sum = points
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + p.coords);
    Point3::from(sum / points.len().max(1) as f64)
}
