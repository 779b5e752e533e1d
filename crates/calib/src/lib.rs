//! Laser-tracker calibration workflows for Tandem, built on [`geom`].
//!
//! - [`base`]: one robot's base frame in the tracker's frame (plane, A1
//!   circle, mounting-hole point), as the source paper does it;
//! - [`pair`]: `base1_from_base2` from common points, with residuals, a robust
//!   mode, the predicted error over the cell and warnings;
//! - [`rail`]: the seventh axis' direction and straightness;
//! - [`validate`]: the coincidence test and ISO 9283 figures;
//! - [`robot`]: kinematic identification of one robot from a target
//!   measured at many poses ([`poses`]: the pose file);
//! - [`session`]: all of these from one folder of tracker files;
//! - [`calfile`]: the versioned calibration file the cell reads;
//! - [`noise`]: the chi-squared test that picks the instrument's or the
//!   residuals' noise for a prediction;
//! - [`tracker`]: the tracker point-file reader; [`report`]: text and JSON.
//!
//! The crate reads tracker and calibration files and writes calibration files;
//! it does no plotting and has no command line (the `tandem` binary does).
//!
//! ```
//! use calib::pair::{calibrate_pair, PairOptions};
//! use calib::tracker::parse_tracker;
//!
//! let base1 = parse_tracker("base1.csv", b"P1,0,0,0\nP2,1000,0,0\nP3,0,800,0\nP4,0,0,600\n")?;
//! // The same points seen from a robot turned 180 deg about Z, 4 m away.
//! let base2 = parse_tracker("base2.csv", b"P1,4000,0,0\nP2,3000,0,0\nP3,4000,-800,0\nP4,4000,0,600\n")?;
//! let report = calibrate_pair("base1.csv", &base1, "base2.csv", &base2, &PairOptions::default())?;
//! assert!(report.rms_mm < 1e-9);
//! assert!((report.base1_from_base2.translation.vector.x - 4000.0).abs() < 1e-9);
//! # Ok::<(), calib::CalibError>(())
//! ```

pub mod base;
pub mod calfile;
mod error;
pub mod instrument;
pub mod matching;
pub mod montecarlo;
pub mod noise;
pub mod pair;
pub mod poses;
pub mod rail;
pub mod report;
pub mod robot;
pub mod session;
pub mod tracker;
pub mod validate;

pub use error::CalibError;
