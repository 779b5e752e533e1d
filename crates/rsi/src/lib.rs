//! KUKA.RobotSensorInterface (RSI) over Ethernet for Tandem.
//!
//! Every interpolation cycle (4 ms, or 12 ms on older controllers) the
//! controller sends a UDP datagram with an XML document, `<Rob Type="KUKA">`
//! ([`RobotDoc`]), and expects the answer `<Sen Type="...">` ([`Answer`]),
//! with the document's `IPOC` echoed, before the next cycle; an answer too
//! late is counted, and after the configured number of late answers the
//! controller ends the corrected motion.
//!
//! This crate owns:
//! - the sans-IO codec of both documents ([`robot`], [`answer`]): decoding
//!   from `&[u8]` into a caller's struct and encoding into a caller's buffer,
//!   without allocating;
//! - the correction limits ([`limits`]) and the cycle statistics
//!   ([`stats`]) the endpoint keeps;
//! - the UDP endpoint ([`endpoint`]): a socket on its own thread that answers
//!   every document through a [`Corrector`];
//! - the simulated controller ([`robot_sim`], sans-IO) and its socket loop
//!   ([`sim_link`]);
//! - the newest pose of one robot shared with another's endpoint
//!   ([`shared`]);
//! - the thread settings for real time ([`realtime`]).
//!
//! It does not own the robot program or its RSI configuration (those are in
//! `robot/kuka/`), nor a motion plan: what the corrections are is the
//! corrector's business.
//!
//! ```
//! use rsi::{Answer, Label, RobotDoc};
//!
//! let mut doc = RobotDoc::default();
//! doc.decode(br#"<Rob Type="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/><Delay D="0"/><IPOC>4711</IPOC></Rob>"#)?;
//! assert_eq!(doc.r_ist.map(|p| p.z), Some(3.0));
//!
//! let answer = Answer {
//!     sen_type: Label::new("Tandem").unwrap_or_default(),
//!     rkorr: Some(geom::frame::Kuka::default()),
//!     ipoc: doc.ipoc,
//!     ..Answer::default()
//! };
//! let mut buf = [0u8; 512];
//! let n = answer.encode(&mut buf)?;
//! assert!(buf[..n].ends_with(b"<IPOC>4711</IPOC></Sen>"));
//! # Ok::<(), rsi::RsiError>(())
//! ```

pub mod answer;
pub mod endpoint;
mod error;
pub mod extras;
mod label;
pub mod limits;
mod out;
pub mod realtime;
pub mod robot;
pub mod robot_sim;
mod scan;
pub mod shared;
pub mod sim_link;
pub mod stats;
pub mod timing;

pub use answer::Answer;
pub use endpoint::{
    AnswerLayout, Correction, Corrector, Ended, Endpoint, EndpointConfig, EndpointError, Report,
    Running, ZeroCorrection,
};
pub use error::{Found, RsiError};
pub use extras::{Extra, Extras};
pub use label::Label;
pub use limits::{Limiter, Limits, Mode};
pub use realtime::{Realtime, RealtimeOutcome, Setting};
pub use robot::RobotDoc;
pub use robot_sim::{Received, RsiRobotSim, SimConfig, SimConfigError, SimStats, SimStop};
pub use shared::{LatestPose, Sample};
pub use stats::{CycleStats, LatencyHistogram};
pub use timing::{Cycle, IpocStep, IpocTracker};
