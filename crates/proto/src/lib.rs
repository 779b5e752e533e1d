//! Sans-IO codecs of the Tandem cell protocol: bytes in, messages out;
//! messages in, bytes out; no sockets.
//!
//! - [`msg`]: the message set (hello/authentication, heartbeat, broadcast
//!   commands with per-robot sections, status, acknowledge, done, error, clock
//!   probes);
//! - [`binary`]: the compact length-prefixed binary encoding with an
//!   HMAC-SHA256 tag, and [`auth`]: the challenge-response handshake and the
//!   per-connection session that rejects altered and replayed frames;
//! - [`eki`]: the KUKA EthernetKRL XML dialect a KRL program reads and writes.

pub mod auth;
pub mod binary;
pub mod eki;
pub mod msg;

pub use msg::{
    Address, ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand,
    RobotState, RsiFailure, Section, Status,
};
