//! The digital twin of a Tandem cell, deterministic under a seed.
//!
//! - [`robot`]: a simulated robot: the nominal model the controller believes
//!   and a "true" one with perturbed kinematics, plus repeatability noise;
//! - [`coincidence`]: the paper's coincidence test (Fig. 7) on the twin,
//!   first and second (tracker-corrected) positioning, behind `tandem
//!   experiment coincidence`;
//! - [`follow`]: the paper's cooperative-motion test (both robots moving
//!   together, the slave driven over RSI from the master's actual pose),
//!   behind `tandem experiment follow`;
//! - [`errors`]: the robots' compliance, backlash, rail drive and thermal
//!   growth, and the summary of every error source of the twin;
//! - [`guidance`]: the two laser trackers of a tracker-guided hole cycle
//!   (datum holes and each robot's tool frame, with their errors);
//! - [`tracker`]: a laser tracker measuring from a station with its MPE noise;
//! - [`panel`]: a fuselage skin section with holes, placed with a fixture error;
//! - [`sensors`]: the pressure foot's laser displacement sensors and the 2D
//!   line scanner;
//! - [`session`]: the tracker session generator behind `tandem sim tracker-session`;
//! - [`robot_session`]: the pose files of a robot's kinematic identification,
//!   measured on the twin's robot, and both robots identified in process;
//! - [`twin`]: the twin of a cell built from its geometry (`data/cell/twin.toml`
//!   is the shipped one): robots, panel, sensors, tracker session, scoring.

pub mod coincidence;
pub mod errors;
pub mod follow;
pub mod guidance;
pub mod panel;
pub mod robot;
pub mod robot_session;
pub mod sensors;
pub mod session;
pub mod tracker;
pub mod twin;
