//! The KUKA EthernetKRL (EKI) XML dialect of the cell protocol, sans-IO.
//!
//! A KRL program reads received values by XPath-like tags
//! (`Tandem/Cmd/@X`) and cannot select among repeated elements, so an EKI robot
//! is sent only its own part of a broadcast: **one message = one command**.
//!
//! Server -> robot (the controller's `RECEIVE` side), one `<Cmd>` in a
//! `<Tandem>` root:
//!
//! ```xml
//! <Tandem><Cmd Type="Move" Seq="12" Time="81234.5" Addr="1" Id="7" X="1500.25" Y="0"
//!   Z="900" A="0" B="90" C="0" S="2" T="10" E1="3000" Motion="LIN" Speed="0.5"
//!   StartAt="40000"/></Tandem>
//! ```
//!
//! `X Y Z A B C S T E1` are the components of KUKA's `E6POS` under KUKA's own
//! names: `S` and `T` are the arm configuration (Status 0..=7, Turn 0..=63,
//! [`ArmConfig`]), both `-1` for a move without one (the controller then keeps
//! its current Status and Turn). `Time` is the frame's timestamp. `X Y Z A B C`
//! are the flange (no tool) in the robot's base at the message's own `E1`, the
//! base travelling with the rail, both ways (a `Move`'s target, a `Status`'s
//! pose: [`MoveCommand::target`]); the KRL program maps that frame to the
//! controller's, coupled rail or not (`robot/kuka/README.md`, "Frames").
//!
//! Robot -> server (the controller's `SEND` side), one `<Msg>` in a `<Robot>`
//! root, e.g. `<Robot><Msg Type="Ack" Addr="1" Seq="40" Time="39990" AckSeq="12" Id="7"/></Robot>`.
//! The attributes of each `Type` are listed on [`encode_to_robot`] and
//! [`encode_from_robot`]; every tag is in [`RECEIVE_TAGS`] / [`SEND_TAGS`], which
//! the controller's configuration file (`robot/kuka/TandemCell.xml`) must
//! declare (a test checks it).
//!
//! Conventions, forced by KRL:
//! - Times are **milliseconds** (the [`Frame`] keeps microseconds): written as
//!   exact decimals (`1234.567`), read as any decimal (rounded to the nearest
//!   microsecond). KRL `REAL` is 32-bit (24-bit mantissa): a time is exact to
//!   1 ms on the controller only below 2^24 ms (4.66 h), so robot clocks are
//!   to be kept small (the KRL program restarts its clock at every connection)
//!   and the server's `Time` is only diagnostic there. `T0` of a time request is
//!   declared `STRING` on the controller so that the robot echoes it exactly.
//! - KRL `INT` is signed 32-bit: sequence numbers are sent **modulo
//!   [`SEQ_MODULUS`] (2^31)** both ways, so the `seq` of a decoded frame and of
//!   an [`Message::Ack`] is the original one modulo 2^31 (the server compares
//!   acknowledgements with `seq % SEQ_MODULUS`). Move ids and the heartbeat
//!   period must be below 2^31 (encoding fails otherwise).
//! - Other numbers are written with Rust's shortest round-trip `f64`
//!   formatting; NaN and infinities are refused both ways.
//! - Text is XML-escaped (`& < > " '`, and tab, CR, LF as character references
//!   so that attribute normalisation cannot change them); other control
//!   characters cannot be carried by XML 1.0 and are refused when encoding.
//! - The decoder reads only the attributes of the message's `Type` and ignores
//!   any other attribute: `EKI_Send` may send every declared element,
//!   including ones left over from an earlier message.
//!
//! There is no authentication in EKI (KRL cannot compute an HMAC): `Hello`
//! carries only the robot's address, decodes with an all-zero nonce, and
//! `Welcome` has no MAC (it decodes with an all-zero one). The server must bind
//! each EKI address to an allowlisted controller IP; that check is not here.
//!
//! Framing: messages are concatenated on the TCP stream; one ends with its
//! root's end tag (or a self-closing root). Whitespace between messages is
//! skipped. A message longer than [`MAX_MESSAGE`] bytes (the controller's
//! `BUFFSIZE`) is an error, on decoding and on encoding.
//!
//! This module owns the XML layout, the tag lists and the framing; it owns no
//! sockets, no sequence checks, no IP allowlist and no KRL (that is in
//! `robot/kuka/`).

use crate::msg::{
    Address, ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand,
    OperatingMode, RobotState, SERVER, Section, Status, VERSION,
};
use quick_xml::Reader;
use quick_xml::events::{BytesStart, Event};

/// Largest message, bytes (the controller's `BUFFSIZE`; larger ones close the
/// connection there, and are refused here).
pub const MAX_MESSAGE: usize = 16 * 1024;

/// Sequence numbers (`Seq`, `AckSeq`) travel modulo this (KRL `INT` is 32-bit signed).
pub const SEQ_MODULUS: u64 = 1 << 31;

/// Root element of server -> robot messages.
pub const TO_ROBOT_ROOT: &str = "Tandem";

/// Root element of robot -> server messages (the path given to `EKI_Send`).
pub const FROM_ROBOT_ROOT: &str = "Robot";

const TO_ROBOT_CHILD: &str = "Cmd";
const FROM_ROBOT_CHILD: &str = "Msg";

/// `S` and `T` of a move without an arm configuration.
const NO_CONFIG: i32 = -1;

/// The values `S` may take.
const S_RANGE: &str = "-1 (no configuration) or 0..=7 (KUKA Status bits 0-2)";

/// The values `T` may take.
const T_RANGE: &str = "-1 (no configuration) or 0..=63 (KUKA Turn bits of A1-A6)";

/// Longest attribute value quoted in an error.
const MAX_QUOTED: usize = 40;

/// Result of a decode attempt on the start of a stream buffer.
#[derive(Debug, Clone, PartialEq)]
pub enum EkiDecoded {
    /// A whole message: the frame, and `len`, the bytes it took from the start
    /// of the buffer (leading whitespace included), to drain.
    Frame {
        /// The decoded frame.
        frame: Frame,
        /// Bytes consumed from the buffer's start.
        len: usize,
    },
    /// The buffer holds no whole message yet; read more and call again.
    NeedMore,
}

/// The EKI element types of the controller's configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EkiType {
    /// `REAL` (32-bit float in KRL).
    Real,
    /// `INT` (32-bit signed in KRL).
    Int,
    /// `BOOL`.
    Bool,
    /// `STRING` (a `CHAR[]` in KRL).
    String,
}

impl EkiType {
    /// The name used in the configuration file's `Type` attribute (`REAL`, ...).
    pub fn config_name(self) -> &'static str {
        match self {
            EkiType::Real => "REAL",
            EkiType::Int => "INT",
            EkiType::Bool => "BOOL",
            EkiType::String => "STRING",
        }
    }
}

// Tags of the server -> robot message.
const R_TYPE: &str = "Tandem/Cmd/@Type";
const R_SEQ: &str = "Tandem/Cmd/@Seq";
const R_TIME: &str = "Tandem/Cmd/@Time";
const R_ADDR: &str = "Tandem/Cmd/@Addr";
const R_ID: &str = "Tandem/Cmd/@Id";
const R_X: &str = "Tandem/Cmd/@X";
const R_Y: &str = "Tandem/Cmd/@Y";
const R_Z: &str = "Tandem/Cmd/@Z";
const R_A: &str = "Tandem/Cmd/@A";
const R_B: &str = "Tandem/Cmd/@B";
const R_C: &str = "Tandem/Cmd/@C";
const R_S: &str = "Tandem/Cmd/@S";
const R_TURN: &str = "Tandem/Cmd/@T";
const R_E1: &str = "Tandem/Cmd/@E1";
const R_MOTION: &str = "Tandem/Cmd/@Motion";
const R_SPEED: &str = "Tandem/Cmd/@Speed";
const R_START_AT: &str = "Tandem/Cmd/@StartAt";
const R_T0: &str = "Tandem/Cmd/@T0";
const R_HEARTBEAT: &str = "Tandem/Cmd/@HeartbeatMs";
const R_TEXT: &str = "Tandem/Cmd/@Text";

/// Every tag the robot reads, with the type it is declared with in the
/// controller's configuration (the root `Tandem`, which carries the
/// `Set_Flag`, is not listed).
pub const RECEIVE_TAGS: &[(&str, EkiType)] = &[
    (R_TYPE, EkiType::String),
    (R_SEQ, EkiType::Int),
    (R_TIME, EkiType::Real),
    (R_ADDR, EkiType::Int),
    (R_ID, EkiType::Int),
    (R_X, EkiType::Real),
    (R_Y, EkiType::Real),
    (R_Z, EkiType::Real),
    (R_A, EkiType::Real),
    (R_B, EkiType::Real),
    (R_C, EkiType::Real),
    (R_S, EkiType::Int),
    (R_TURN, EkiType::Int),
    (R_E1, EkiType::Real),
    (R_MOTION, EkiType::String),
    (R_SPEED, EkiType::Real),
    (R_START_AT, EkiType::Real),
    // STRING, not REAL: the robot echoes it exactly in TimeReply (a 32-bit
    // REAL would round a server time in microseconds-as-ms).
    (R_T0, EkiType::String),
    (R_HEARTBEAT, EkiType::Int),
    (R_TEXT, EkiType::String),
];

// Tags of the robot -> server message.
const S_TYPE: &str = "Robot/Msg/@Type";
const S_ADDR: &str = "Robot/Msg/@Addr";
const S_SEQ: &str = "Robot/Msg/@Seq";
const S_TIME: &str = "Robot/Msg/@Time";
const S_ACK_SEQ: &str = "Robot/Msg/@AckSeq";
const S_ID: &str = "Robot/Msg/@Id";
const S_STARTED: &str = "Robot/Msg/@Started";
const S_DURATION: &str = "Robot/Msg/@Duration";
const S_JOINTS: [&str; 6] = [
    "Robot/Msg/@A1",
    "Robot/Msg/@A2",
    "Robot/Msg/@A3",
    "Robot/Msg/@A4",
    "Robot/Msg/@A5",
    "Robot/Msg/@A6",
];
const S_X: &str = "Robot/Msg/@X";
const S_Y: &str = "Robot/Msg/@Y";
const S_Z: &str = "Robot/Msg/@Z";
const S_A: &str = "Robot/Msg/@A";
const S_B: &str = "Robot/Msg/@B";
const S_C: &str = "Robot/Msg/@C";
const S_E1: &str = "Robot/Msg/@E1";
const S_STATE: &str = "Robot/Msg/@State";
/// A status's `Mode` when the controller reports none it knows.
const MODE_NONE: &str = "INVALID";
const S_ERR: &str = "Robot/Msg/@Err";
const S_MODE: &str = "Robot/Msg/@Mode";
const S_CODE: &str = "Robot/Msg/@Code";
const S_TEXT: &str = "Robot/Msg/@Text";
const S_T0: &str = "Robot/Msg/@T0";
const S_T1: &str = "Robot/Msg/@T1";
const S_T2: &str = "Robot/Msg/@T2";

/// Every tag the robot writes (SEND elements carry no type in the configuration).
pub const SEND_TAGS: &[&str] = &[
    S_TYPE,
    S_ADDR,
    S_SEQ,
    S_TIME,
    S_ACK_SEQ,
    S_ID,
    S_STARTED,
    S_DURATION,
    S_JOINTS[0],
    S_JOINTS[1],
    S_JOINTS[2],
    S_JOINTS[3],
    S_JOINTS[4],
    S_JOINTS[5],
    S_X,
    S_Y,
    S_Z,
    S_A,
    S_B,
    S_C,
    S_E1,
    S_STATE,
    S_ERR,
    S_MODE,
    S_CODE,
    S_TEXT,
    S_T0,
    S_T1,
    S_T2,
];

/// Why an EKI message could not be encoded or decoded. Attribute problems
/// name the attribute by its full tag (`Tandem/Cmd/@X`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EkiError {
    /// No message end within [`MAX_MESSAGE`] bytes of the buffer (decoding).
    #[error("EKI message longer than {limit} bytes without its end")]
    TooLarge {
        /// The limit ([`MAX_MESSAGE`]).
        limit: usize,
    },
    /// The encoded message would exceed [`MAX_MESSAGE`] (encoding).
    #[error("encoded EKI message would be {len} bytes, more than {limit}")]
    MessageTooLong {
        /// Its length.
        len: usize,
        /// The limit ([`MAX_MESSAGE`]).
        limit: usize,
    },
    /// Not well-formed XML, or XML this dialect does not allow.
    #[error("malformed EKI XML at byte {offset}: {reason}")]
    Malformed {
        /// Offset in the buffer given to the decoder.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
    /// The root element is not the one of this direction.
    #[error("EKI message root is <{found}>, expected <{expected}>")]
    WrongRoot {
        /// The expected root.
        expected: &'static str,
        /// The root found.
        found: String,
    },
    /// The root has no command/message element.
    #[error("EKI message <{root}> has no <{child}> element")]
    MissingElement {
        /// The root.
        root: &'static str,
        /// The missing element.
        child: &'static str,
    },
    /// An element other than the one expected, or a second one.
    #[error("unexpected element <{found}> in EKI message <{root}>")]
    UnexpectedElement {
        /// The root.
        root: &'static str,
        /// The element found.
        found: String,
    },
    /// An attribute the message's type needs is missing.
    #[error("EKI attribute {tag} is missing")]
    MissingAttribute {
        /// The attribute's tag.
        tag: &'static str,
    },
    /// An attribute that must be a number is not one.
    #[error("EKI attribute {tag} = {value:?} is not a number")]
    BadNumber {
        /// The attribute's tag.
        tag: &'static str,
        /// Its value (the start of it).
        value: String,
    },
    /// A NaN or infinity, read or to be written.
    #[error("EKI attribute {tag} = {value:?} is not finite")]
    NotFinite {
        /// The attribute's tag.
        tag: &'static str,
        /// Its value.
        value: String,
    },
    /// A number outside the attribute's range (or not an integer where one is needed).
    #[error("EKI attribute {tag} = {value:?} is out of range: {range}")]
    OutOfRange {
        /// The attribute's tag.
        tag: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        range: &'static str,
    },
    /// An enumerated attribute (`Type`, `Motion`, `State`) with an unknown value.
    #[error("EKI attribute {tag} = {value:?} is not a known value")]
    UnknownValue {
        /// The attribute's tag.
        tag: &'static str,
        /// Its value (the start of it).
        value: String,
    },
    /// Text that is not valid UTF-8, has a bad escape, or (encoding) holds a
    /// character XML 1.0 cannot carry.
    #[error("EKI attribute {tag} is not valid text: {reason}")]
    BadText {
        /// The attribute's tag.
        tag: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The message kind is not sent to EKI robots (encoding server -> robot).
    #[error("{message} is not sent to robots over EKI")]
    NotToRobot {
        /// The message kind.
        message: &'static str,
    },
    /// The message kind is not sent by EKI robots (encoding robot -> server).
    #[error("{message} is not sent by robots over EKI")]
    NotFromRobot {
        /// The message kind.
        message: &'static str,
    },
    /// A broadcast has no section for the robot it is encoded for.
    #[error("broadcast has no section for address {address}")]
    NoSection {
        /// The robot's address.
        address: Address,
    },
    /// A broadcast has several sections for the robot it is encoded for.
    #[error("broadcast has {count} sections for address {address}")]
    DuplicateSection {
        /// The robot's address.
        address: Address,
        /// How many.
        count: usize,
    },
}

fn message_name(message: &Message) -> &'static str {
    match message {
        Message::Hello { .. } => "Hello",
        Message::Challenge { .. } => "Challenge",
        Message::Auth { .. } => "Auth",
        Message::Welcome { .. } => "Welcome",
        Message::Refused { .. } => "Refused",
        Message::Heartbeat => "Heartbeat",
        Message::Broadcast { .. } => "Broadcast",
        Message::Ack { .. } => "Ack",
        Message::Done { .. } => "Done",
        Message::Status(_) => "Status",
        Message::Error { .. } => "Error",
        Message::TimeRequest { .. } => "TimeRequest",
        Message::TimeReply { .. } => "TimeReply",
    }
}

/// The attribute name of a tag (`Tandem/Cmd/@X` -> `X`).
fn attr_name(tag: &'static str) -> &'static str {
    tag.rsplit_once('@').map_or(tag, |(_, name)| name)
}

fn quoted(value: &str) -> String {
    value.chars().take(MAX_QUOTED).collect()
}

// ---------------------------------------------------------------- encoding

/// Builds one message; numbers and text are checked as they are written.
struct Writer {
    s: String,
}

impl Writer {
    fn new(root: &str, child: &str) -> Self {
        let mut s = String::with_capacity(256);
        s.push('<');
        s.push_str(root);
        s.push_str("><");
        s.push_str(child);
        Writer { s }
    }

    fn raw(&mut self, tag: &'static str, value: &str) {
        self.s.push(' ');
        self.s.push_str(attr_name(tag));
        self.s.push_str("=\"");
        self.s.push_str(value);
        self.s.push('"');
    }

    fn real(&mut self, tag: &'static str, v: f64) -> Result<(), EkiError> {
        if !v.is_finite() {
            return Err(EkiError::NotFinite {
                tag,
                value: v.to_string(),
            });
        }
        self.raw(tag, &v.to_string());
        Ok(())
    }

    /// A KRL INT (0..=i32::MAX here).
    fn int(&mut self, tag: &'static str, v: u64) -> Result<(), EkiError> {
        if v > i32::MAX as u64 {
            return Err(EkiError::OutOfRange {
                tag,
                value: v.to_string(),
                range: "0..=2147483647 (KRL INT)",
            });
        }
        self.raw(tag, &v.to_string());
        Ok(())
    }

    fn seq(&mut self, tag: &'static str, seq: u64) {
        self.raw(tag, &(seq % SEQ_MODULUS).to_string());
    }

    fn address(&mut self, tag: &'static str, address: Address) -> Result<(), EkiError> {
        if address == SERVER || address == Address::MAX {
            return Err(EkiError::OutOfRange {
                tag,
                value: address.to_string(),
                range: "1..=65534 (a robot address)",
            });
        }
        self.raw(tag, &address.to_string());
        Ok(())
    }

    fn ms(&mut self, tag: &'static str, us: u64) {
        self.raw(tag, &format_ms(us));
    }

    fn text(&mut self, tag: &'static str, text: &str) -> Result<(), EkiError> {
        let escaped = escape_text(tag, text)?;
        self.raw(tag, &escaped);
        Ok(())
    }

    fn finish(mut self, root: &str, out: &mut Vec<u8>) -> Result<(), EkiError> {
        self.s.push_str("/></");
        self.s.push_str(root);
        self.s.push('>');
        if self.s.len() > MAX_MESSAGE {
            return Err(EkiError::MessageTooLong {
                len: self.s.len(),
                limit: MAX_MESSAGE,
            });
        }
        out.extend_from_slice(self.s.as_bytes());
        Ok(())
    }
}

/// Microseconds as exact decimal milliseconds (`1234567` -> `1234.567`).
fn format_ms(us: u64) -> String {
    let ms = us / 1000;
    let frac = us % 1000;
    if frac == 0 {
        return ms.to_string();
    }
    let digits = format!("{frac:03}");
    format!("{ms}.{}", digits.trim_end_matches('0'))
}

fn escape_text(tag: &'static str, text: &str) -> Result<String, EkiError> {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' => out.push_str("&#9;"),
            '\n' => out.push_str("&#10;"),
            '\r' => out.push_str("&#13;"),
            c if c < ' ' || c == '\u{FFFE}' || c == '\u{FFFF}' => {
                return Err(EkiError::BadText {
                    tag,
                    reason: format!(
                        "character U+{:04X} cannot be carried by XML 1.0",
                        u32::from(c)
                    ),
                });
            }
            c => out.push(c),
        }
    }
    Ok(out)
}

/// Encodes a server -> robot message for the robot `address` and appends it
/// to `out` (nothing is appended on error).
///
/// Every message has `Type`, `Seq` (the frame's, modulo [`SEQ_MODULUS`]),
/// `Time` (the frame's timestamp, ms) and `Addr` (`address`). Per kind:
/// - [`Message::Broadcast`]: only the section for `address` (error if it has
///   none, or several); `Type` is the command: `Move` (with `Id`, `X Y Z A B C`,
///   `S T` (Status and Turn, both `-1` without a configuration), `E1`,
///   `Motion` `PTP|LIN`, `Speed`, `StartAt` in robot ms, 0 = at once), `Stop`,
///   `Hold`, `Resume`, `Ping`; `LeadLin` ([`Command::LeadLin`]: a Move's
///   attributes but `Motion`, since it is always a LIN; a command whose
///   motion is PTP is [`EkiError::OutOfRange`]); `Follow`
///   ([`Command::Follow`]: `Id`, `StartAt`); `EndFollow`;
/// - [`Message::Heartbeat`]; [`Message::TimeRequest`] (`T0`, ms);
///   [`Message::Welcome`] (`HeartbeatMs`; the MAC is not sent);
///   [`Message::Refused`] (`Text`).
///
/// Other kinds are [`EkiError::NotToRobot`]. The frame's `sender` and
/// `version` are not sent.
pub fn encode_to_robot(frame: &Frame, address: Address, out: &mut Vec<u8>) -> Result<(), EkiError> {
    let mut w = Writer::new(TO_ROBOT_ROOT, TO_ROBOT_CHILD);
    let type_name = match &frame.message {
        Message::Broadcast { sections } => {
            let mut mine = sections.iter().filter(|s| s.address == address);
            let section = mine.next().ok_or(EkiError::NoSection { address })?;
            let extra = mine.count();
            if extra > 0 {
                return Err(EkiError::DuplicateSection {
                    address,
                    count: extra + 1,
                });
            }
            match section.command {
                Command::Move(_) => "Move",
                Command::Stop => "Stop",
                Command::Hold => "Hold",
                Command::Resume => "Resume",
                Command::Ping => "Ping",
                Command::LeadLin(_) => "LeadLin",
                Command::Follow(_) => "Follow",
                Command::EndFollow => "EndFollow",
                Command::Correct(_) => "Correct",
            }
        }
        Message::Heartbeat => "Heartbeat",
        Message::TimeRequest { .. } => "TimeRequest",
        Message::Welcome { .. } => "Welcome",
        Message::Refused { .. } => "Refused",
        other => {
            return Err(EkiError::NotToRobot {
                message: message_name(other),
            });
        }
    };
    w.raw(R_TYPE, type_name);
    w.seq(R_SEQ, frame.seq);
    w.ms(R_TIME, frame.timestamp_us);
    w.address(R_ADDR, address)?;
    match &frame.message {
        Message::Broadcast { sections } => match sections.iter().find(|s| s.address == address) {
            Some(Section {
                command: Command::Move(m),
                ..
            }) => write_move(&mut w, m, true)?,
            Some(Section {
                command: Command::LeadLin(m),
                ..
            }) => {
                if m.motion != MotionType::Lin {
                    return Err(EkiError::OutOfRange {
                        tag: R_MOTION,
                        value: "PTP".into(),
                        range: "LIN (a LeadLin is a LIN)",
                    });
                }
                write_move(&mut w, m, false)?;
            }
            Some(Section {
                command: Command::Follow(f) | Command::Correct(f),
                ..
            }) => {
                w.int(R_ID, u64::from(f.move_id))?;
                w.ms(R_START_AT, f.start_at_us);
            }
            _ => {}
        },
        Message::TimeRequest { t0_us } => w.ms(R_T0, *t0_us),
        Message::Welcome { heartbeat_ms, .. } => w.int(R_HEARTBEAT, u64::from(*heartbeat_ms))?,
        Message::Refused { reason } => w.text(R_TEXT, reason)?,
        _ => {}
    }
    w.finish(TO_ROBOT_ROOT, out)
}

/// A move's attributes (`Motion` only when `with_motion`: a `LeadLin` is
/// always a LIN).
fn write_move(w: &mut Writer, m: &MoveCommand, with_motion: bool) -> Result<(), EkiError> {
    w.int(R_ID, u64::from(m.move_id))?;
    w.real(R_X, m.target.x)?;
    w.real(R_Y, m.target.y)?;
    w.real(R_Z, m.target.z)?;
    w.real(R_A, m.target.a)?;
    w.real(R_B, m.target.b)?;
    w.real(R_C, m.target.c)?;
    let (status, turn) = match m.config {
        Some(c) => (c.status().to_string(), c.turn().to_string()),
        None => (NO_CONFIG.to_string(), NO_CONFIG.to_string()),
    };
    w.raw(R_S, &status);
    w.raw(R_TURN, &turn);
    w.real(R_E1, m.e1_mm)?;
    if with_motion {
        w.raw(
            R_MOTION,
            match m.motion {
                MotionType::Ptp => "PTP",
                MotionType::Lin => "LIN",
            },
        );
    }
    w.real(R_SPEED, m.speed)?;
    w.ms(R_START_AT, m.start_at_us);
    Ok(())
}

/// Encodes a robot -> server message (what the robot simulator in EKI mode
/// sends) and appends it to `out` (nothing is appended on error).
///
/// Every message has `Type`, `Addr` (the frame's sender), `Seq` (modulo
/// [`SEQ_MODULUS`]) and `Time` (the frame's timestamp, robot ms). Per kind:
/// `Hello` (the nonce is not sent), `Heartbeat`; `Ack`: `AckSeq` (modulo
/// [`SEQ_MODULUS`]), `Id`; `Done`: `Id`, `Started`, `Duration` (ms); `Status`:
/// `A1`..`A6`, `X Y Z A B C`, `E1`, `State` (`Idle|Moving|Held|Fault`), `Err`,
/// `Mode` (`$MODE_OP`: `T1|T2|AUT|EXT`, `INVALID` for none);
/// `Error`: `Id`, `Code`, `Text`; `TimeReply`: `T0 T1 T2` (ms). Other kinds
/// are [`EkiError::NotFromRobot`].
pub fn encode_from_robot(frame: &Frame, out: &mut Vec<u8>) -> Result<(), EkiError> {
    let type_name = match &frame.message {
        Message::Hello { .. } => "Hello",
        Message::Heartbeat => "Heartbeat",
        Message::Ack { .. } => "Ack",
        Message::Done { .. } => "Done",
        Message::Status(_) => "Status",
        Message::Error { .. } => "Error",
        Message::TimeReply { .. } => "TimeReply",
        other => {
            return Err(EkiError::NotFromRobot {
                message: message_name(other),
            });
        }
    };
    let mut w = Writer::new(FROM_ROBOT_ROOT, FROM_ROBOT_CHILD);
    w.raw(S_TYPE, type_name);
    w.address(S_ADDR, frame.sender)?;
    w.seq(S_SEQ, frame.seq);
    w.ms(S_TIME, frame.timestamp_us);
    match &frame.message {
        Message::Ack { seq, move_id } => {
            w.seq(S_ACK_SEQ, *seq);
            w.int(S_ID, u64::from(*move_id))?;
        }
        Message::Done {
            move_id,
            started_us,
            duration_us,
        } => {
            w.int(S_ID, u64::from(*move_id))?;
            w.ms(S_STARTED, *started_us);
            w.ms(S_DURATION, *duration_us);
        }
        Message::Status(st) => {
            for (tag, v) in S_JOINTS.iter().zip(st.joints_deg) {
                w.real(tag, v)?;
            }
            w.real(S_X, st.pose.x)?;
            w.real(S_Y, st.pose.y)?;
            w.real(S_Z, st.pose.z)?;
            w.real(S_A, st.pose.a)?;
            w.real(S_B, st.pose.b)?;
            w.real(S_C, st.pose.c)?;
            w.real(S_E1, st.e1_mm)?;
            w.raw(
                S_STATE,
                match st.state {
                    RobotState::Idle => "Idle",
                    RobotState::Moving => "Moving",
                    RobotState::Held => "Held",
                    RobotState::Fault => "Fault",
                },
            );
            w.int(S_ERR, u64::from(st.error_code))?;
            w.raw(S_MODE, st.mode.map_or(MODE_NONE, OperatingMode::kuka_name));
        }
        Message::Error {
            move_id,
            code,
            text,
        } => {
            w.int(S_ID, u64::from(*move_id))?;
            w.int(S_CODE, u64::from(*code))?;
            w.text(S_TEXT, text)?;
        }
        Message::TimeReply {
            t0_us,
            t1_us,
            t2_us,
        } => {
            w.ms(S_T0, *t0_us);
            w.ms(S_T1, *t1_us);
            w.ms(S_T2, *t2_us);
        }
        _ => {}
    }
    w.finish(FROM_ROBOT_ROOT, out)
}

// ---------------------------------------------------------------- framing

enum Scan {
    /// The message ends before this offset.
    End(usize),
    Incomplete,
    Bad(usize, &'static str),
}

fn is_ws(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\r' | b'\n')
}

fn find(hay: &[u8], from: usize, needle: &[u8]) -> Option<usize> {
    hay.get(from..)?
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|p| p + from)
}

/// Finds the end of the XML element starting the window (after a prolog of
/// comments and processing instructions), without validating it.
fn scan(w: &[u8]) -> Scan {
    let mut i = 0;
    let mut depth = 0usize;
    loop {
        while let Some(&b) = w.get(i) {
            if b == b'<' {
                break;
            }
            if depth == 0 && !is_ws(b) {
                return Scan::Bad(i, "text outside the root element");
            }
            i += 1;
        }
        let Some(rest) = w.get(i..).filter(|r| !r.is_empty()) else {
            return Scan::Incomplete;
        };
        const COMMENT: &[u8] = b"<!--";
        const CDATA: &[u8] = b"<![CDATA[";
        if rest.len() < CDATA.len() && (COMMENT.starts_with(rest) || CDATA.starts_with(rest)) {
            return Scan::Incomplete;
        }
        if rest.starts_with(COMMENT) {
            match find(w, i + COMMENT.len(), b"-->") {
                Some(p) => i = p + 3,
                None => return Scan::Incomplete,
            }
            continue;
        }
        if rest.starts_with(CDATA) {
            if depth == 0 {
                return Scan::Bad(i, "CDATA outside the root element");
            }
            match find(w, i + CDATA.len(), b"]]>") {
                Some(p) => i = p + 3,
                None => return Scan::Incomplete,
            }
            continue;
        }
        if rest.starts_with(b"<!") {
            return Scan::Bad(i, "DOCTYPE and markup declarations are not allowed");
        }
        if rest.starts_with(b"<?") {
            match find(w, i + 2, b"?>") {
                Some(p) => i = p + 2,
                None => return Scan::Incomplete,
            }
            continue;
        }
        if rest.starts_with(b"</") {
            let Some(gt) = find(w, i + 2, b">") else {
                return Scan::Incomplete;
            };
            if depth == 0 {
                return Scan::Bad(i, "end tag without a start tag");
            }
            depth -= 1;
            i = gt + 1;
            if depth == 0 {
                return Scan::End(i);
            }
            continue;
        }
        // A start tag: up to the '>' outside quoted attribute values.
        let mut j = i + 1;
        let mut quote: Option<u8> = None;
        loop {
            let Some(&b) = w.get(j) else {
                return Scan::Incomplete;
            };
            match quote {
                _ if b == b'<' => return Scan::Bad(j, "'<' inside a tag"),
                Some(q) if b == q => quote = None,
                Some(_) => {}
                None if b == b'"' || b == b'\'' => quote = Some(b),
                None if b == b'>' => break,
                None => {}
            }
            j += 1;
        }
        let self_closing = j > i + 1 && w.get(j - 1) == Some(&b'/');
        i = j + 1;
        if self_closing {
            if depth == 0 {
                return Scan::End(i);
            }
        } else {
            depth += 1;
        }
    }
}

/// The attributes of the message's one child element, raw (escaped) values.
struct Attrs {
    list: Vec<(Vec<u8>, Vec<u8>)>,
}

fn malformed(offset: usize, reason: impl Into<String>) -> EkiError {
    EkiError::Malformed {
        offset,
        reason: reason.into(),
    }
}

fn element_name(e: &BytesStart<'_>) -> String {
    String::from_utf8_lossy(e.name().as_ref()).into_owned()
}

fn collect_attrs(e: &BytesStart<'_>, at: usize) -> Result<Attrs, EkiError> {
    let mut list = Vec::new();
    for a in e.attributes() {
        let a = a.map_err(|err| malformed(at, format!("bad attribute: {err}")))?;
        list.push((a.key.as_ref().to_vec(), a.value.into_owned()));
    }
    Ok(Attrs { list })
}

/// Where the parser is in a message.
struct Parse {
    root: &'static str,
    child: &'static str,
    in_root: bool,
    in_child: bool,
    attrs: Option<Attrs>,
}

impl Parse {
    fn element(&mut self, e: &BytesStart<'_>, empty: bool, at: usize) -> Result<(), EkiError> {
        let name = element_name(e);
        if !self.in_root {
            if name != self.root {
                return Err(EkiError::WrongRoot {
                    expected: self.root,
                    found: name,
                });
            }
            if empty {
                return Err(EkiError::MissingElement {
                    root: self.root,
                    child: self.child,
                });
            }
            self.in_root = true;
            return Ok(());
        }
        if self.in_child || name != self.child || self.attrs.is_some() {
            return Err(EkiError::UnexpectedElement {
                root: self.root,
                found: name,
            });
        }
        self.attrs = Some(collect_attrs(e, at)?);
        self.in_child = !empty;
        Ok(())
    }
}

/// Parses one framed message (`msg`, at `base` in the caller's buffer).
fn parse_message(
    msg: &[u8],
    base: usize,
    root: &'static str,
    child: &'static str,
) -> Result<Attrs, EkiError> {
    let mut reader = Reader::from_reader(msg);
    reader.config_mut().check_comments = true;
    let mut p = Parse {
        root,
        child,
        in_root: false,
        in_child: false,
        attrs: None,
    };
    loop {
        let pos = usize::try_from(reader.buffer_position()).unwrap_or(0);
        let at = base.saturating_add(pos);
        let event = reader.read_event().map_err(|err| {
            let e = usize::try_from(reader.error_position()).unwrap_or(0);
            malformed(base.saturating_add(e), err.to_string())
        })?;
        match event {
            Event::Decl(_) | Event::PI(_) | Event::Comment(_) => {}
            Event::Text(t) => {
                if !t.iter().copied().all(is_ws) {
                    return Err(malformed(at, "text is not allowed"));
                }
            }
            Event::GeneralRef(_) | Event::CData(_) => {
                return Err(malformed(at, "text is not allowed"));
            }
            Event::DocType(_) => return Err(malformed(at, "DOCTYPE is not allowed")),
            Event::Start(e) => p.element(&e, false, at)?,
            Event::Empty(e) => p.element(&e, true, at)?,
            Event::End(e) => {
                if p.in_child {
                    p.in_child = false;
                } else {
                    let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                    if name != root {
                        return Err(malformed(at, format!("unexpected end tag </{name}>")));
                    }
                    return p.attrs.ok_or(EkiError::MissingElement { root, child });
                }
            }
            Event::Eof => {
                return Err(malformed(
                    base.saturating_add(msg.len()),
                    format!("<{root}> is not closed"),
                ));
            }
        }
    }
}

fn decode(
    buf: &[u8],
    root: &'static str,
    child: &'static str,
    build: fn(&Attrs) -> Result<Frame, EkiError>,
) -> Result<EkiDecoded, EkiError> {
    let start = buf.iter().position(|&b| !is_ws(b)).unwrap_or(buf.len());
    if start == buf.len() {
        return if buf.len() > MAX_MESSAGE {
            Err(EkiError::TooLarge { limit: MAX_MESSAGE })
        } else {
            Ok(EkiDecoded::NeedMore)
        };
    }
    let avail = &buf[start..];
    let window = &avail[..avail.len().min(MAX_MESSAGE)];
    let end = match scan(window) {
        Scan::End(n) => start + n,
        Scan::Incomplete if avail.len() >= MAX_MESSAGE => {
            return Err(EkiError::TooLarge { limit: MAX_MESSAGE });
        }
        Scan::Incomplete => return Ok(EkiDecoded::NeedMore),
        Scan::Bad(off, reason) => return Err(malformed(start + off, reason)),
    };
    let attrs = parse_message(&buf[start..end], start, root, child)?;
    let frame = build(&attrs)?;
    Ok(EkiDecoded::Frame { frame, len: end })
}

/// Decodes the first server -> robot message of `buf` (what the robot
/// simulator in EKI mode uses). A command gives a [`Message::Broadcast`] with
/// one section, for the `Addr` of the message; the frame's sender is
/// [`SERVER`], its version [`VERSION`], its `seq` the one sent (modulo
/// [`SEQ_MODULUS`]); a `Welcome` has an all-zero MAC. `Addr` of the other kinds
/// is checked but not returned.
pub fn decode_to_robot(buf: &[u8]) -> Result<EkiDecoded, EkiError> {
    decode(buf, TO_ROBOT_ROOT, TO_ROBOT_CHILD, build_to_robot)
}

/// Decodes the first robot -> server message of `buf` (what the server uses).
/// The frame's sender is the message's `Addr`, its version [`VERSION`]; a
/// `Hello` has an all-zero nonce.
pub fn decode_from_robot(buf: &[u8]) -> Result<EkiDecoded, EkiError> {
    decode(buf, FROM_ROBOT_ROOT, FROM_ROBOT_CHILD, build_from_robot)
}

// ---------------------------------------------------------------- values

impl Attrs {
    fn raw(&self, tag: &'static str) -> Result<&[u8], EkiError> {
        let name = attr_name(tag).as_bytes();
        self.list
            .iter()
            .find(|(k, _)| k.as_slice() == name)
            .map(|(_, v)| v.as_slice())
            .ok_or(EkiError::MissingAttribute { tag })
    }

    fn text(&self, tag: &'static str) -> Result<String, EkiError> {
        let raw = self.raw(tag)?;
        let s = std::str::from_utf8(raw).map_err(|e| EkiError::BadText {
            tag,
            reason: e.to_string(),
        })?;
        quick_xml::escape::unescape(s)
            .map(|c| c.into_owned())
            .map_err(|e| EkiError::BadText {
                tag,
                reason: e.to_string(),
            })
    }

    /// A number's text (unescaped, trimmed).
    fn number_text(&self, tag: &'static str) -> Result<String, EkiError> {
        let raw = self.raw(tag)?;
        let s = std::str::from_utf8(raw).map_err(|_| EkiError::BadNumber {
            tag,
            value: String::from_utf8_lossy(raw)
                .chars()
                .take(MAX_QUOTED)
                .collect(),
        })?;
        let s = quick_xml::escape::unescape(s).map_err(|_| EkiError::BadNumber {
            tag,
            value: quoted(s),
        })?;
        Ok(s.trim().to_string())
    }

    fn real(&self, tag: &'static str) -> Result<f64, EkiError> {
        let s = self.number_text(tag)?;
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(EkiError::NotFinite {
                tag,
                value: quoted(&s),
            }),
            Err(_) => Err(EkiError::BadNumber {
                tag,
                value: quoted(&s),
            }),
        }
    }

    fn decimal(&self, tag: &'static str) -> Result<(Decimal, String), EkiError> {
        let s = self.number_text(tag)?;
        match Decimal::parse(&s) {
            Some(d) => Ok((d, s)),
            None => match s.parse::<f64>() {
                Ok(v) if !v.is_finite() => Err(EkiError::NotFinite {
                    tag,
                    value: quoted(&s),
                }),
                _ => Err(EkiError::BadNumber {
                    tag,
                    value: quoted(&s),
                }),
            },
        }
    }

    /// An integer in `0..=max`.
    fn int(&self, tag: &'static str, max: u64, range: &'static str) -> Result<u64, EkiError> {
        let (d, s) = self.decimal(tag)?;
        match d.to_u64(0, true) {
            Some(v) if v <= max => Ok(v),
            _ => Err(EkiError::OutOfRange {
                tag,
                value: quoted(&s),
                range,
            }),
        }
    }

    fn krl_int(&self, tag: &'static str) -> Result<u64, EkiError> {
        self.int(tag, i32::MAX as u64, "0..=2147483647 (KRL INT)")
    }

    fn u32_id(&self, tag: &'static str) -> Result<u32, EkiError> {
        let v = self.krl_int(tag)?;
        Ok(u32::try_from(v).unwrap_or(u32::MAX))
    }

    fn u16(&self, tag: &'static str) -> Result<u16, EkiError> {
        let v = self.int(tag, u64::from(u16::MAX), "0..=65535")?;
        Ok(u16::try_from(v).unwrap_or(u16::MAX))
    }

    fn address(&self, tag: &'static str) -> Result<Address, EkiError> {
        let v = self.int(tag, u64::from(Address::MAX), "1..=65534 (a robot address)")?;
        match Address::try_from(v) {
            Ok(a) if a != SERVER && a != Address::MAX => Ok(a),
            _ => Err(EkiError::OutOfRange {
                tag,
                value: v.to_string(),
                range: "1..=65534 (a robot address)",
            }),
        }
    }

    /// Milliseconds, to microseconds (rounded to the nearest).
    fn ms(&self, tag: &'static str) -> Result<u64, EkiError> {
        let (d, s) = self.decimal(tag)?;
        d.to_u64(3, false).ok_or(EkiError::OutOfRange {
            tag,
            value: quoted(&s),
            range: "0..=18446744073709551.615 ms",
        })
    }

    fn pose(&self, tags: [&'static str; 6]) -> Result<Kuka, EkiError> {
        Ok(Kuka {
            x: self.real(tags[0])?,
            y: self.real(tags[1])?,
            z: self.real(tags[2])?,
            a: self.real(tags[3])?,
            b: self.real(tags[4])?,
            c: self.real(tags[5])?,
        })
    }

    /// `S` and `T`: both `-1` (no configuration) or Status 0..=7 and Turn 0..=63.
    fn config(&self) -> Result<Option<ArmConfig>, EkiError> {
        let status = self.config_part(R_S, ArmConfig::STATUS_MASK, S_RANGE)?;
        let turn = self.config_part(R_TURN, ArmConfig::TURN_MASK, T_RANGE)?;
        match (status, turn) {
            (None, None) => Ok(None),
            (Some(s), Some(t)) => {
                ArmConfig::new(s, t)
                    .map(Some)
                    .map_err(|_| EkiError::OutOfRange {
                        tag: R_S,
                        value: s.to_string(),
                        range: S_RANGE,
                    })
            }
            (Some(_), None) => Err(EkiError::OutOfRange {
                tag: R_TURN,
                value: NO_CONFIG.to_string(),
                range: "-1 only together with S = -1",
            }),
            (None, Some(t)) => Err(EkiError::OutOfRange {
                tag: R_TURN,
                value: t.to_string(),
                range: "-1 when S is -1 (no configuration)",
            }),
        }
    }

    /// One of `S`, `T`: `-1` is `None`, else an integer in `0..=max`.
    fn config_part(
        &self,
        tag: &'static str,
        max: u8,
        range: &'static str,
    ) -> Result<Option<u8>, EkiError> {
        let (d, s) = self.decimal(tag)?;
        if d.is_minus_one() {
            return Ok(None);
        }
        match d.to_u64(0, true) {
            Some(v) if v <= u64::from(max) => Ok(Some(u8::try_from(v).unwrap_or(max))),
            _ => Err(EkiError::OutOfRange {
                tag,
                value: quoted(&s),
                range,
            }),
        }
    }

    fn kind(&self, tag: &'static str) -> Result<String, EkiError> {
        Ok(self.text(tag)?.trim().to_string())
    }
}

/// An exact decimal `mant * 10^exp`.
struct Decimal {
    negative: bool,
    mant: u128,
    exp: i32,
}

impl Decimal {
    /// `[+-]digits[.digits][(e|E)[+-]digits]`; keeps 36 significant digits.
    fn parse(s: &str) -> Option<Decimal> {
        let b = s.as_bytes();
        let mut i = 0;
        let mut negative = false;
        if let Some(&c) = b.first()
            && (c == b'+' || c == b'-')
        {
            negative = c == b'-';
            i = 1;
        }
        let mut mant: u128 = 0;
        let mut sig = 0u32;
        let mut exp: i32 = 0;
        let mut digits = 0usize;
        let mut after_dot = false;
        while let Some(&c) = b.get(i) {
            if c == b'.' && !after_dot {
                after_dot = true;
            } else if c.is_ascii_digit() {
                digits += 1;
                let d = u128::from(c - b'0');
                if sig < 36 {
                    if mant != 0 || d != 0 {
                        sig += 1;
                    }
                    mant = mant * 10 + d;
                    if after_dot {
                        exp = exp.saturating_sub(1);
                    }
                } else if !after_dot {
                    exp = exp.saturating_add(1);
                }
            } else {
                break;
            }
            i += 1;
        }
        if digits == 0 {
            return None;
        }
        if let Some(&c) = b.get(i)
            && (c == b'e' || c == b'E')
        {
            i += 1;
            let mut eneg = false;
            if let Some(&c) = b.get(i)
                && (c == b'+' || c == b'-')
            {
                eneg = c == b'-';
                i += 1;
            }
            let mut e: i32 = 0;
            let mut edigits = 0;
            while let Some(&c) = b.get(i).filter(|c| c.is_ascii_digit()) {
                e = e
                    .saturating_mul(10)
                    .saturating_add(i32::from(c - b'0'))
                    .min(100_000);
                edigits += 1;
                i += 1;
            }
            if edigits == 0 {
                return None;
            }
            exp = exp.saturating_add(if eneg { -e } else { e });
        }
        (i == b.len()).then_some(Decimal {
            negative,
            mant,
            exp,
        })
    }

    /// Whether the value is exactly -1.
    fn is_minus_one(&self) -> bool {
        self.negative
            && Decimal {
                negative: false,
                mant: self.mant,
                exp: self.exp,
            }
            .to_u64(0, true)
                == Some(1)
    }

    /// `value * 10^scale` as a `u64`: exactly (`exact`, else `None` if not an
    /// integer) or rounded half up; `None` if negative or too large.
    fn to_u64(&self, scale: i32, exact: bool) -> Option<u64> {
        if self.mant == 0 {
            return Some(0);
        }
        if self.negative {
            return None;
        }
        let e = self.exp.saturating_add(scale);
        if e >= 0 {
            let p = 10u128.checked_pow(u32::try_from(e).ok()?)?;
            return u64::try_from(self.mant.checked_mul(p)?).ok();
        }
        let k = e.unsigned_abs();
        if k > 38 {
            // mant < 10^36: the value is below 0.01.
            return if exact { None } else { Some(0) };
        }
        let p = 10u128.pow(k);
        let (q, r) = (self.mant / p, self.mant % p);
        if exact && r != 0 {
            return None;
        }
        let q = if !exact && r >= p - r { q + 1 } else { q };
        u64::try_from(q).ok()
    }
}

/// A `Move`'s or a `LeadLin`'s attributes but `Motion`.
fn read_move(a: &Attrs, motion: MotionType) -> Result<MoveCommand, EkiError> {
    Ok(MoveCommand {
        move_id: a.u32_id(R_ID)?,
        target: a.pose([R_X, R_Y, R_Z, R_A, R_B, R_C])?,
        config: a.config()?,
        e1_mm: a.real(R_E1)?,
        motion,
        speed: a.real(R_SPEED)?,
        start_at_us: a.ms(R_START_AT)?,
    })
}

fn build_to_robot(a: &Attrs) -> Result<Frame, EkiError> {
    let kind = a.kind(R_TYPE)?;
    let seq = a.krl_int(R_SEQ)?;
    let timestamp_us = a.ms(R_TIME)?;
    let address = a.address(R_ADDR)?;
    let section = |command: Command| Message::Broadcast {
        sections: vec![Section { address, command }],
    };
    let message = match kind.as_str() {
        "Move" => {
            let motion = match a.kind(R_MOTION)?.as_str() {
                "PTP" => MotionType::Ptp,
                "LIN" => MotionType::Lin,
                other => {
                    return Err(EkiError::UnknownValue {
                        tag: R_MOTION,
                        value: quoted(other),
                    });
                }
            };
            section(Command::Move(read_move(a, motion)?))
        }
        "LeadLin" => section(Command::LeadLin(read_move(a, MotionType::Lin)?)),
        "Follow" => section(Command::Follow(FollowCommand {
            move_id: a.u32_id(R_ID)?,
            start_at_us: a.ms(R_START_AT)?,
        })),
        "EndFollow" => section(Command::EndFollow),
        "Correct" => section(Command::Correct(FollowCommand {
            move_id: a.u32_id(R_ID)?,
            start_at_us: a.ms(R_START_AT)?,
        })),
        "Stop" => section(Command::Stop),
        "Hold" => section(Command::Hold),
        "Resume" => section(Command::Resume),
        "Ping" => section(Command::Ping),
        "Heartbeat" => Message::Heartbeat,
        "TimeRequest" => Message::TimeRequest { t0_us: a.ms(R_T0)? },
        "Welcome" => Message::Welcome {
            mac: [0; 32],
            heartbeat_ms: u32::try_from(a.krl_int(R_HEARTBEAT)?).unwrap_or(u32::MAX),
        },
        "Refused" => Message::Refused {
            reason: a.text(R_TEXT)?,
        },
        other => {
            return Err(EkiError::UnknownValue {
                tag: R_TYPE,
                value: quoted(other),
            });
        }
    };
    Ok(Frame {
        version: VERSION,
        seq,
        sender: SERVER,
        timestamp_us,
        message,
    })
}

fn build_from_robot(a: &Attrs) -> Result<Frame, EkiError> {
    let kind = a.kind(S_TYPE)?;
    let sender = a.address(S_ADDR)?;
    let seq = a.krl_int(S_SEQ)?;
    let timestamp_us = a.ms(S_TIME)?;
    let message = match kind.as_str() {
        "Hello" => Message::Hello { nonce: [0; 16] },
        "Heartbeat" => Message::Heartbeat,
        "Ack" => Message::Ack {
            seq: a.krl_int(S_ACK_SEQ)?,
            move_id: a.u32_id(S_ID)?,
        },
        "Done" => Message::Done {
            move_id: a.u32_id(S_ID)?,
            started_us: a.ms(S_STARTED)?,
            duration_us: a.ms(S_DURATION)?,
        },
        "Status" => {
            let mut joints_deg = [0.0; 6];
            for (j, tag) in joints_deg.iter_mut().zip(S_JOINTS) {
                *j = a.real(tag)?;
            }
            let pose = a.pose([S_X, S_Y, S_Z, S_A, S_B, S_C])?;
            let e1_mm = a.real(S_E1)?;
            let state = match a.kind(S_STATE)?.as_str() {
                "Idle" => RobotState::Idle,
                "Moving" => RobotState::Moving,
                "Held" => RobotState::Held,
                "Fault" => RobotState::Fault,
                other => {
                    return Err(EkiError::UnknownValue {
                        tag: S_STATE,
                        value: quoted(other),
                    });
                }
            };
            let mode =
                match a.kind(S_MODE)?.as_str() {
                    MODE_NONE => None,
                    name => Some(OperatingMode::from_kuka(name).ok_or_else(|| {
                        EkiError::UnknownValue {
                            tag: S_MODE,
                            value: quoted(name),
                        }
                    })?),
                };
            Message::Status(Status {
                joints_deg,
                pose,
                e1_mm,
                state,
                error_code: a.u16(S_ERR)?,
                mode,
            })
        }
        "Error" => Message::Error {
            move_id: a.u32_id(S_ID)?,
            code: a.u16(S_CODE)?,
            text: a.text(S_TEXT)?,
        },
        "TimeReply" => Message::TimeReply {
            t0_us: a.ms(S_T0)?,
            t1_us: a.ms(S_T1)?,
            t2_us: a.ms(S_T2)?,
        },
        other => {
            return Err(EkiError::UnknownValue {
                tag: S_TYPE,
                value: quoted(other),
            });
        }
    };
    Ok(Frame {
        version: VERSION,
        seq,
        sender,
        timestamp_us,
        message,
    })
}
