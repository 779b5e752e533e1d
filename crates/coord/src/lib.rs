//! Coordinated motion of Tandem's two robots: the slave holds its tool
//! coaxial to the master's while both move, driven every RSI cycle from the
//! master's actual pose.
//!
//! Both controllers run RSI. The master follows its own programmed path and
//! its documents report where it actually is (`RIst`); the slave stands at
//! its programmed pose and is moved by `#ABSOLUTE` corrections alone.
//! Every slave cycle [`Follow`] predicts where the master will be when that
//! cycle's correction has reached the slave's tool, maps the prediction
//! through the calibrated relation of the bases onto the slave's side of the
//! skin ([`cell::process::slave_pose`]) and answers the correction that puts
//! the slave there.
//!
//! This crate owns:
//! - [`clock`]: a controller's clock (its `IPOC`) mapped onto the cell PC's,
//!   from the documents' arrival times;
//! - [`follow`]: the follow corrector, its settings and its counts;
//! - [`live`]: the corrector on two of `rsi`'s endpoints, one per
//!   controller, each on its thread (`tandem follow`);
//! - [`correct`]: a fine correction at a hole, one robot moved by RSI
//!   corrections alone to a target close by (the protocol's `Correct`);
//! - [`port`]: one robot's endpoint kept for a run, serving one fine
//!   correction or follow at a time (the runner's);
//! - [`trace`]: the robots' reported poses during a live follow and the
//!   follow error measured from them.
//!
//! [`clock`], [`follow`] and [`correct`] are sans-IO: times are the caller's (seconds on
//! the PC's monotonic clock), documents come decoded ([`rsi::RobotDoc`]),
//! corrections go out as [`rsi::Correction`]. The twin runs the same
//! corrector cycle by cycle in `sim::follow`.

pub mod clock;
pub mod correct;
pub mod follow;
pub mod live;
pub mod port;
pub mod trace;

pub use clock::ClockMap;
pub use correct::{CorrectionConfig, CorrectionOutcome, FineCorrection, NotReached};
pub use follow::{Follow, FollowConfig, FollowError, FollowStats};
pub use live::{LiveFollow, LiveReport};
pub use port::{LiveCorrection, RsiPort};
pub use trace::{FollowErrorMeasure, Trace, TraceSample, follow_error};
