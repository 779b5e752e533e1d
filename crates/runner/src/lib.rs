//! The hole cycle of a Tandem cell as a library, driven by `tandem run` on a
//! real cell and by `tandem demo` on the twin of the same cell description.
//!
//! Per batch (one master): a pressure-foot change when the master changes
//! (journaled), then referencing from the datum holes with the master's line
//! scanner and laser sensors (journaled, a robust best fit). Per hole, each
//! step journaled before it is commanded and finished after, around one
//! helper ([`Runner`]'s `step`): approach at a standoff along the tool axis,
//! the surface normal from the laser sensors corrected about the hole point
//! before contact, a linear advance to the skin, the slave placed from the
//! master's corrected pose through the calibration (approach and advance
//! likewise), clamping within the force band, drilling and countersinking,
//! fastener feed, electromagnetic riveting on both sides in one bus cycle,
//! unclamping and a linear retract of both tools. Operators command Start,
//! Hold, Resume and Abort through the [`control::Hub`] at the checkpoints
//! between holes. A lost robot, a device fault or an Abort stop the cell in
//! its safe state: robots stopped, device outputs off, the running step
//! failed in the journal. The safety PLC's E-stop and guard inputs
//! (`devices::SafetyCircuit`) are read before every hole, in every wait on
//! a device and every 100 ms while robots move: when the circuit opens the cell goes to its safe state and
//! is Held (not Faulted), and after Resume works the hole again from its
//! approach (unless its drilling had begun). [`watch`] keeps the robots'
//! connection, status text and operating mode in the hub.
//!
//! The poses, rail positions and arm configurations the planner chose and
//! checked are the ones commanded. Sensor readings come through the device
//! bus only; what differs between the twin and a real cell is behind
//! [`World`].
//!
//! This crate owns the sequence and its interlocks; the geometry is
//! [`cell::layout`] and [`cell::process`], the journal [`journal`],
//! the robot link [`comm`], the devices [`devices`].
//!
//! With tracker guidance ([`Runner::with_tracker_guidance`], the paper's
//! second, tracker-corrected positioning) both tools are brought onto each
//! hole by a laser tracker on each side before clamping ([`tracker`]).
//!
//! A coordinated move of both robots (the master's LIN, the slave driven
//! over RSI from the master's actual pose) is [`coordinated`]'s.

pub mod coordinated;
mod cycle;
mod error;
pub mod pace;
pub mod tracker;
pub mod watch;
pub mod world;

pub use coordinated::{CoordinatedReport, coordinated_lin};
pub use cycle::{
    FineCounts, FineReport, GIVE_UP_AFTER, HoleResult, Move, Outcome, Runner, batch_rail_position,
    planned_rows,
};
pub use error::RunnerError;
pub use pace::Pace;
pub use tracker::Tracker;
pub use watch::watch_robots;
pub use world::{RealCell, Score, ToolScore, World};
