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
//!   controller, each on its thread (`tandem follow`).
//!
//! [`clock`] and [`follow`] are sans-IO: times are the caller's (seconds on
//! the PC's monotonic clock), documents come decoded ([`rsi::RobotDoc`]),
//! corrections go out as [`rsi::Correction`]. The twin runs the same
//! corrector cycle by cycle in `sim::follow`.

pub mod clock;
pub mod follow;
pub mod live;

pub use clock::ClockMap;
pub use follow::{Follow, FollowConfig, FollowError, FollowStats};
pub use live::{LiveFollow, LiveReport};
