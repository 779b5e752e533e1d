//! Robot models for Tandem.
//!
//! - [`model`]: a six-axis KUKA robot with a spherical wrist as data (OPW
//!   parameters, joint limits, speeds), read from a model file;
//! - [`opw`]: its forward and inverse kinematics in KUKA's conventions;
//! - [`config`]: KUKA's arm configuration (Status and Turn) of joint values,
//!   and the inverse-kinematics solution of a given configuration;
//! - [`chain`]: a general serial-chain model that carries real geometric
//!   errors (axis tilts, zero offsets, base correction), made from a model,
//!   with its parameter Jacobian and inverse kinematics;
//! - [`motion`]: motion durations (synchronised point-to-point, linear, rail);
//! - [`collision`]: capsule geometry and minimum distances.
//!
//! Pure computation: no I/O beyond parsing a model file's text, no async.

pub mod body;
pub mod chain;
pub mod collision;
pub mod config;
pub mod model;
pub mod motion;
pub mod opw;
pub mod rail;

pub use config::ArmConfig;
pub use model::RobotModel;
pub use opw::IkSolution;
