//! The cell's operator interface, shared by the web HMI and the OPC UA server.
//!
//! The workflow (the runner) publishes what the cell is doing as a
//! [`state::Snapshot`] through a [`hub::Hub`]; the HMI and the OPC UA server
//! subscribe to it and send operator [`hub::Command`]s (Start, Hold, Resume,
//! Abort) back through the same hub, which checks the sender's role against
//! the [`users::Users`] file and the cell's state machine before the runner
//! sees the command. Every command, accepted or refused, is kept in an audit
//! trail the runner writes to the journal; refused logins of both are
//! limited by one [`login::LoginLimiter`] rule set and audited the same way,
//! and both accept loops share [`slots::ConnectionSlots`].
//!
//! The job (program and panel serial) is chosen at Idle through the same
//! hub ([`job`]), which carries the request to the loader and its answer
//! back.
//!
//! No I/O here beyond reading and writing the users file, and recording an
//! operator's disposition of a hole in the journal the caller opens
//! ([`hub::Hub::dispose`]); no sockets.

pub mod hub;
pub mod job;
pub mod login;
pub mod slots;
pub mod state;
pub mod users;

pub use hub::{
    AckRefusal, AuditEntry, Checkpoint, Command, DisposeRefusal, Hub, Identity, Refusal,
    ResetRefusal,
};
pub use job::{
    JobRefusal, JobRequest, JobRequests, JobTicket, MeanMax, PanelSerial, Progress, RunSummary,
    SerialError,
};
pub use login::{Lockout, LoginLimiter, LoginLimits};
pub use slots::{ConnectionSlot, ConnectionSlots};
pub use state::{
    ALARM_WINDOW, Alarm, AlarmState, CalibrationView, CellState, Counts, HoleGeometry, HoleStatus,
    OperatingMode, PointNoiseView, PredictedErrorView, RailView, ResidualView, RobotRole,
    RobotView, Snapshot, mode_summary,
};
pub use users::{Role, Users, UsersError};
