//! The cell protocol's messages, independent of any encoding.
//!
//! The server (the upper planning layer) talks to robots identified by an
//! address code. A [`Message::Broadcast`] reaches every robot and carries one
//! [`Section`] per addressed robot; each robot acts on its own section only.
//! Replies ([`Message::Ack`], [`Message::Done`], [`Message::Status`],
//! [`Message::Error`]) carry the robot's code as the frame's sender.
//!
//! Times are microseconds on the sender's clock (`timestamp_us`), except
//! `start_at_us` in a [`MoveCommand`], which is on the *receiving robot's*
//! clock: the server converts with its estimate of that robot's clock offset
//! ([`Message::TimeRequest`] / [`Message::TimeReply`], NTP-style), so that
//! robots with different clocks start together. Lengths are mm, angles
//! degrees. Poses are KUKA frames ([`Kuka`], X Y Z A B C) and arm
//! configurations KUKA's Status and Turn ([`ArmConfig`]), both from
//! [`geom::frame`] and re-exported here. This module owns the message set;
//! encodings are in [`crate::binary`] and [`crate::eki`].

pub use cellid::OperatingMode;
pub use geom::frame::{ArmConfig, Kuka};

/// A robot's address code (1..=65534). 0 is the server.
pub type Address = u16;

/// The server's address code.
pub const SERVER: Address = 0;

/// Protocol version carried in every frame (2: a move carries the arm
/// configuration; 3: a status carries the operating mode; 4: the commands of
/// corrected motion, [`Command::LeadLin`], [`Command::Follow`] and
/// [`Command::EndFollow`]; 5: a fine correction over RSI,
/// [`Command::Correct`], and [`RsiFailure::Ended`]).
pub const VERSION: u8 = 5;

/// How the robot moves to the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionType {
    /// Point to point, synchronised joint motion.
    Ptp,
    /// Linear in Cartesian space. The arm cannot change its Status on the
    /// line (that would pass a singularity); its Turn bits follow the axes.
    Lin,
}

/// A motion command for one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveCommand {
    /// The server's id of this move (echoed in Ack and Done).
    pub move_id: u32,
    /// Target pose of the flange (no tool) in the robot's base frame at the
    /// target rail position [`MoveCommand::e1_mm`]: the base travels with the
    /// rail (the runner sends `inverse(world_from_base(k, e1_mm)) *
    /// flange_in_world`). A controller whose rail is a mathematically coupled
    /// linear unit reads Cartesian positions in its world instead; the KRL
    /// program converts (`RAIL_COUPLED`, `robot/kuka/README.md`, "Frames").
    pub target: Kuka,
    /// The arm configuration (KUKA Status and Turn) the robot must reach the
    /// target in: the solution the planner checked. `None`: the robot
    /// chooses (a PTP takes the solution nearest its current joints, a LIN
    /// keeps its current configuration).
    pub config: Option<ArmConfig>,
    /// Target rail position (mm).
    pub e1_mm: f64,
    /// Motion type.
    pub motion: MotionType,
    /// Speed override, 0 < speed <= 1.
    pub speed: f64,
    /// When to start, on the receiving robot's clock (us); 0 = at once.
    pub start_at_us: u64,
}

/// The driven robot's part of a coordinated move: from `start_at_us` on, it
/// moves by KUKA RSI corrections alone (`RSI_ON(#ABSOLUTE)` in the context
/// `TandemFollow`, `RSI_MOVECORR`), each cycle's correction the whole offset
/// from where it stood at the start, in its TOOL frame (the flange), as the
/// cell PC's follow corrector (`coord::Follow`) answers its RSI documents.
/// It ends when an RSI answer asks to (`Stop` 1), on
/// [`Command::EndFollow`], on [`Command::Stop`] or when the controller's
/// late limit ends RSI; the first two report [`Message::Done`] with this
/// `move_id`, a failed RSI call [`Message::Error`] with the RSI error code
/// (`robot/kuka/README.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowCommand {
    /// The server's id of this corrected motion (echoed in Ack and Done).
    pub move_id: u32,
    /// When to switch corrections on, on the receiving robot's clock (us);
    /// 0 = at once.
    pub start_at_us: u64,
}

/// What one robot is told to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Move.
    Move(MoveCommand),
    /// The leading robot's part of a coordinated move: a LIN (the command's
    /// `motion` must be [`MotionType::Lin`]) with RSI on in the context
    /// `TandemRsi` (`#RELATIVE`) and no correction answered, so that the
    /// robot's RSI documents report where it is every cycle of the move
    /// (`RIst`, the flange in its base) to the corrector that drives the
    /// other robot. Acknowledged and reported as a [`Command::Move`]; a
    /// failed RSI call is [`Message::Error`] with the RSI error code.
    LeadLin(MoveCommand),
    /// Start being driven over RSI: see [`FollowCommand`].
    Follow(FollowCommand),
    /// End a [`Command::Follow`] or a [`Command::Correct`]: corrections off
    /// where the robot stands (`Done` of its id); nothing when the robot is
    /// not moving by corrections.
    EndFollow,
    /// A fine correction at a hole over RSI (the normal correction, the
    /// tracker's correction): from `start_at_us` the robot moves by RSI
    /// corrections alone (`RSI_MOVE`: the context `TandemRsi`, whose
    /// limits of 5 mm and 2 deg in all bound it, under `RSI_ON(#ABSOLUTE)`,
    /// each answer the whole offset in the TOOL frame, the flange, from
    /// where it stood), until the cell PC's answer carries `Stop` 1 with the
    /// digital output 1 of `DiO` set (the PC's end). Acknowledged, then
    /// [`Message::Done`] with `move_id`; corrected motion that the
    /// controller ended by itself (its late limit, a limit object) is
    /// [`Message::Error`] with [`RsiFailure::Ended`], a failed RSI call
    /// its code. The fields are a [`FollowCommand`]'s.
    Correct(FollowCommand),
    /// Stop at once (the current move is abandoned).
    Stop,
    /// Hold: decelerate on the path and wait.
    Hold,
    /// Resume a held move.
    Resume,
    /// Do nothing but acknowledge (used to measure response times).
    Ping,
}

/// One robot's part of a broadcast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Section {
    /// The robot it is for.
    pub address: Address,
    /// What it is to do.
    pub command: Command,
}

/// A robot's state as it reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotState {
    /// Ready for a command.
    Idle,
    /// Executing a move.
    Moving,
    /// Held.
    Held,
    /// Faulted (see the error code).
    Fault,
}

/// A robot's status report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// Joints A1..A6 (deg).
    pub joints_deg: [f64; 6],
    /// Flange pose in the robot's base frame at the current rail position
    /// [`Status::e1_mm`] (the frame of [`MoveCommand::target`]).
    pub pose: Kuka,
    /// Rail position (mm).
    pub e1_mm: f64,
    /// State.
    pub state: RobotState,
    /// 0 when all is well.
    pub error_code: u16,
    /// The controller's operating mode (KUKA `$MODE_OP`); `None` when it
    /// reports none it knows (`#INVALID`).
    pub mode: Option<OperatingMode>,
}

/// A failed RSI call of corrected motion ([`Command::LeadLin`],
/// [`Command::Follow`]), as the robot reports it: [`Message::Error`] with
/// [`RsiFailure::code`] (10 + the call's number, `RSI_FAIL` in
/// `robot/kuka/tandem_cell.dat`) and [`RsiFailure::text`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RsiFailure {
    /// `RSI_CREATE` of the context `TandemRsi` (the leading robot's).
    CreateTandemRsi,
    /// `RSI_ON`: corrections could not be switched on.
    On,
    /// `RSI_OFF`.
    Off,
    /// `RSI_DELETE`.
    Delete,
    /// `RSI_CREATE` of the context `TandemFollow` (the driven robot's).
    CreateTandemFollow,
    /// Corrected motion ([`Command::Follow`], [`Command::Correct`]) ended
    /// by the controller, not by the cell PC's answer or
    /// [`Command::EndFollow`]: the Ethernet object's late limit, or a
    /// limit of the context. The robot stands where the corrections had
    /// brought it.
    Ended,
}

impl RsiFailure {
    /// Every failure, in code order.
    pub const ALL: [RsiFailure; 6] = [
        RsiFailure::CreateTandemRsi,
        RsiFailure::On,
        RsiFailure::Off,
        RsiFailure::Delete,
        RsiFailure::CreateTandemFollow,
        RsiFailure::Ended,
    ];

    /// The error code (11..=16).
    pub fn code(self) -> u16 {
        match self {
            RsiFailure::CreateTandemRsi => 11,
            RsiFailure::On => 12,
            RsiFailure::Off => 13,
            RsiFailure::Delete => 14,
            RsiFailure::CreateTandemFollow => 15,
            RsiFailure::Ended => 16,
        }
    }

    /// The failure of an error code, if it is one.
    pub fn from_code(code: u16) -> Option<RsiFailure> {
        RsiFailure::ALL.into_iter().find(|f| f.code() == code)
    }

    /// The error's text, as the KRL program sends it.
    pub fn text(self) -> &'static str {
        match self {
            RsiFailure::CreateTandemRsi => "RSI_CREATE TandemRsi failed",
            RsiFailure::On => "RSI_ON failed",
            RsiFailure::Off => "RSI_OFF failed",
            RsiFailure::Delete => "RSI_DELETE failed",
            RsiFailure::CreateTandemFollow => "RSI_CREATE TandemFollow failed",
            RsiFailure::Ended => "RSI ended by the controller (late limit or a limit object)",
        }
    }
}

/// Every message of the protocol.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// Robot -> server: I hold this address; here is my nonce.
    Hello {
        /// Client nonce for the handshake.
        nonce: [u8; 16],
    },
    /// Server -> robot: prove you hold the key for the address.
    Challenge {
        /// Server nonce.
        nonce: [u8; 16],
    },
    /// Robot -> server: `HMAC-SHA256(key, "tandem-auth-client" | address | server nonce | client nonce)`.
    Auth {
        /// The MAC.
        mac: [u8; 32],
    },
    /// Server -> robot: accepted; the server's proof of the same key,
    /// `HMAC-SHA256(key, "tandem-auth-server" | address | client nonce | server nonce)`.
    Welcome {
        /// The MAC.
        mac: [u8; 32],
        /// Heartbeat period the robot must keep (ms).
        heartbeat_ms: u32,
    },
    /// Server -> robot: refused, with the reason; the server closes the connection.
    Refused {
        /// Why.
        reason: String,
    },
    /// Either way: I am alive.
    Heartbeat,
    /// Server -> all robots: one section per addressed robot.
    Broadcast {
        /// The sections.
        sections: Vec<Section>,
    },
    /// Robot -> server: received and accepted the command in broadcast `seq`.
    Ack {
        /// Sequence number of the broadcast frame acknowledged.
        seq: u64,
        /// The move acknowledged (0 for non-move commands).
        move_id: u32,
    },
    /// Robot -> server: the move finished.
    Done {
        /// The move.
        move_id: u32,
        /// When it actually started, robot clock (us).
        started_us: u64,
        /// How long it took (us).
        duration_us: u64,
    },
    /// Robot -> server: status.
    Status(Status),
    /// Robot -> server: something went wrong.
    Error {
        /// The move concerned (0 if none).
        move_id: u32,
        /// Error code.
        code: u16,
        /// Text for the operator.
        text: String,
    },
    /// Server -> robot: clock probe, server send time (server clock, us).
    TimeRequest {
        /// Server time at send.
        t0_us: u64,
    },
    /// Robot -> server: the probe's times (robot clock for t1 receive and t2 send).
    TimeReply {
        /// Echoed server send time.
        t0_us: u64,
        /// Robot receive time.
        t1_us: u64,
        /// Robot send time.
        t2_us: u64,
    },
}

impl Message {
    /// The message's type code in the binary encoding.
    pub fn type_code(&self) -> u8 {
        match self {
            Message::Hello { .. } => 1,
            Message::Challenge { .. } => 2,
            Message::Auth { .. } => 3,
            Message::Welcome { .. } => 4,
            Message::Refused { .. } => 5,
            Message::Heartbeat => 6,
            Message::Broadcast { .. } => 7,
            Message::Ack { .. } => 8,
            Message::Done { .. } => 9,
            Message::Status(_) => 10,
            Message::Error { .. } => 11,
            Message::TimeRequest { .. } => 12,
            Message::TimeReply { .. } => 13,
        }
    }

    /// The handshake messages travel before a session key exists and carry no tag.
    pub fn is_handshake(&self) -> bool {
        matches!(
            self,
            Message::Hello { .. }
                | Message::Challenge { .. }
                | Message::Auth { .. }
                | Message::Welcome { .. }
                | Message::Refused { .. }
        )
    }
}

/// A framed message.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Protocol version ([`VERSION`]).
    pub version: u8,
    /// Sender's sequence number, strictly increasing per connection and direction.
    pub seq: u64,
    /// Sender's address code ([`SERVER`] for the server).
    pub sender: Address,
    /// Sender's clock at send (us).
    pub timestamp_us: u64,
    /// The message.
    pub message: Message,
}
