//! The Tandem cell's network side, on tokio: the cell server (the upper
//! planning layer as a TCP server) and the robot client.
//!
//! - [`server`]: accepts robots, authenticates them (binary encoding:
//!   HMAC-SHA256 challenge-response; EKI encoding: controller-IP allowlist),
//!   broadcasts commands, collects replies by address code with timeouts,
//!   watches heartbeats, estimates each robot's clock offset;
//! - [`client`]: a robot's side of the link, driving a [`client::Robot`]
//!   implementation (the simulated robot, or a test double);
//! - [`link`]: one connection's framing for either encoding;
//! - [`keyfile`]: a robot's pre-shared key file, read within its size limit;
//! - [`clock`], [`stats`]: time base and latency statistics.
//!
//! The codecs are `proto`'s; this crate owns sockets, tasks and timing.

pub mod client;
pub mod clock;
pub mod keyfile;
pub mod link;
pub mod server;
pub mod stats;
