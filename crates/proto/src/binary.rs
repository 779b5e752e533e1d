//! The compact binary encoding of [`Frame`]s: a fixed big-endian header, the
//! message's payload, and (for every non-handshake message) a 128-bit
//! HMAC-SHA256 tag over header and payload.
//!
//! ```text
//! magic "TD" (2) | version u8 | type u8 | payload_len u32 | seq u64 | sender u16
//! | timestamp_us u64 | payload (payload_len bytes) | tag (16 bytes, not for handshake)
//! ```
//!
//! Payloads: `f64` as IEEE-754 big-endian bits (NaN and infinities are refused
//! both ways), strings as `u16` length + UTF-8 (at most [`MAX_STRING`] bytes),
//! a broadcast as a `u16` section count (at most [`MAX_SECTIONS`]) followed by
//! the sections; every other message as its fields in declaration order. A
//! pose is `x y z a b c`; an optional arm configuration is a `u8` 0 (none) or
//! 1 followed by Status and Turn as `u8`s (at most 7 and 63). A section is
//! its address (`u16`), a command tag (`u8`: 1 move, 2 stop, 3 hold, 4
//! resume, 5 ping, 6 lead LIN, 7 follow, 8 end follow) and, for a move and
//! a lead LIN (whose motion must be 2, LIN; a status ends with its state
//! `u8`, its error code `u16` and its operating mode `u8`: 0 none, 1 T1, 2
//! T2, 3 AUT, 4 EXT):
//!
//! ```text
//! move_id u32 | x y z a b c f64 | config 0 / 1 S u8 T u8 | e1_mm f64 | motion u8 (1 PTP, 2 LIN)
//! | speed f64 | start_at_us u64            (78 bytes without a configuration, 80 with)
//! ```
//!
//! and for a follow (stop, hold, resume, ping and end follow have no
//! fields):
//!
//! ```text
//! move_id u32 | start_at_us u64            (12 bytes)
//! ```
//!
//! The `key` argument of [`encode`] and [`decode`] is the session key of the
//! direction the frame travels. [`decode`] with `None` is the handshake phase
//! and accepts handshake frames only (a tagged frame is
//! [`DecodeError::MissingKey`]); with `Some(key)` it is the session phase and
//! accepts tagged frames only (a handshake frame is
//! [`DecodeError::UnexpectedHandshake`]), so that altering a frame's type code
//! cannot strip its tag.
//!
//! This module owns the byte layout and the tag; it does not own sequence
//! numbers, replay protection, sender checks or the handshake (see
//! [`crate::auth`]), nor any I/O.

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::msg::{
    Address, ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand,
    OperatingMode, RobotState, Section, Status, VERSION,
};

/// The two bytes every frame starts with.
pub const MAGIC: [u8; 2] = *b"TD";
/// Length of the fixed header.
pub const HEADER_LEN: usize = 26;
/// Length of the truncated HMAC-SHA256 tag on non-handshake frames.
pub const TAG_LEN: usize = 16;
/// Largest payload accepted or produced (bytes).
pub const MAX_PAYLOAD: usize = 64 * 1024;
/// Largest string field (bytes of UTF-8).
pub const MAX_STRING: usize = 1024;
/// Largest number of sections in a broadcast.
pub const MAX_SECTIONS: usize = 256;

/// Largest type code defined by [`Message::type_code`].
const MAX_TYPE_CODE: u8 = 13;

/// Whether a type code is one of the handshake messages (untagged).
///
/// Matches [`Message::is_handshake`] for the codes of [`Message::type_code`].
pub fn is_handshake_code(code: u8) -> bool {
    (1..=5).contains(&code)
}

/// Why a frame could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// A non-handshake frame needs a key for its tag.
    #[error("message type {type_code} needs a session key for its tag")]
    MissingKey {
        /// The message's type code.
        type_code: u8,
    },
    /// The frame's version is not [`VERSION`].
    #[error("frame version {found}, this encoder writes version {VERSION}")]
    BadVersion {
        /// The frame's version.
        found: u8,
    },
    /// A floating-point field is NaN or infinite.
    #[error("field {field} is not finite ({value})")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A field is out of its range (string too long, speed out of (0, 1], ...).
    #[error("field {field}: {problem}")]
    BadField {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// The payload would exceed [`MAX_PAYLOAD`].
    #[error("payload of {len} bytes exceeds the limit of {max}")]
    TooLarge {
        /// Payload length.
        len: usize,
        /// The limit.
        max: usize,
    },
}

/// Why bytes could not be decoded as a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The frame does not start with [`MAGIC`].
    #[error("bad magic (not a Tandem binary frame)")]
    BadMagic,
    /// The frame's version is not [`VERSION`].
    #[error("protocol version {found}, expected {VERSION}")]
    BadVersion {
        /// The version in the frame.
        found: u8,
    },
    /// The type code is not one of [`Message::type_code`].
    #[error("unknown message type {code}")]
    UnknownType {
        /// The type code in the frame.
        code: u8,
    },
    /// The payload length exceeds [`MAX_PAYLOAD`].
    #[error("payload length {len} exceeds the limit of {max}")]
    TooLarge {
        /// Payload length in the header.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The tag does not match (altered frame or wrong key).
    #[error("authentication tag mismatch (altered frame or wrong key)")]
    BadTag,
    /// A tagged frame arrived but no key was given (handshake phase).
    #[error("tagged message type {type_code} received without a session key")]
    MissingKey {
        /// The frame's type code.
        type_code: u8,
    },
    /// A handshake frame arrived while a session key is in use.
    #[error("handshake message type {type_code} received inside a session")]
    UnexpectedHandshake {
        /// The frame's type code.
        type_code: u8,
    },
    /// A floating-point field is NaN or infinite.
    #[error("field {field} is not finite ({value})")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A field has a value outside its domain.
    #[error("field {field}: {problem}")]
    BadField {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// The payload has bytes after its last field.
    #[error("{extra} trailing bytes after the payload's fields")]
    Trailing {
        /// How many.
        extra: usize,
    },
    /// The payload ends before its fields do.
    #[error("payload ends inside field {field}")]
    Truncated {
        /// The field that did not fit.
        field: &'static str,
    },
}

/// A frame's fixed header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Protocol version.
    pub version: u8,
    /// Message type code ([`Message::type_code`]).
    pub type_code: u8,
    /// Payload length (bytes).
    pub payload_len: u32,
    /// Sender's sequence number.
    pub seq: u64,
    /// Sender's address.
    pub sender: Address,
    /// Sender's clock at send (us).
    pub timestamp_us: u64,
}

impl Header {
    /// Whether the frame is a handshake frame (no tag).
    pub fn is_handshake(&self) -> bool {
        is_handshake_code(self.type_code)
    }

    /// Payload length as `usize`.
    pub fn payload_len(&self) -> usize {
        usize::try_from(self.payload_len).unwrap_or(usize::MAX)
    }

    /// Total length of the frame: header, payload and tag if any.
    pub fn frame_len(&self) -> usize {
        let tag = if self.is_handshake() { 0 } else { TAG_LEN };
        HEADER_LEN
            .saturating_add(self.payload_len())
            .saturating_add(tag)
    }
}

/// The result of [`decode`].
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// A complete frame, `len` bytes long from the start of the buffer.
    Frame {
        /// The frame.
        frame: Frame,
        /// Bytes consumed.
        len: usize,
    },
    /// The buffer holds a valid beginning; at least `at_least` bytes in total are needed.
    NeedMore {
        /// Total bytes (from the buffer's start) needed before trying again.
        at_least: usize,
    },
}

/// HMAC-SHA256 of the concatenated `parts` under `key` (any length).
///
/// Infallible: HMAC's own key preparation (hash keys longer than the block,
/// zero-pad to the block) is done here so that the fixed-size constructor can
/// be used.
pub(crate) fn hmac_sha256(key: &[u8], parts: &[&[u8]]) -> [u8; 32] {
    let mut block = [0u8; 64];
    if key.len() > block.len() {
        let digest = Sha256::digest(key);
        for (d, s) in block.iter_mut().zip(digest.iter()) {
            *d = *s;
        }
    } else {
        for (d, s) in block.iter_mut().zip(key.iter()) {
            *d = *s;
        }
    }
    let mut mac = <Hmac<Sha256> as Mac>::new(&block.into());
    for part in parts {
        mac.update(part);
    }
    mac.finalize().into_bytes().into()
}

/// The tag of a frame: HMAC-SHA256 under `key` over `header_and_payload`, truncated to [`TAG_LEN`] bytes.
pub fn tag(key: &[u8; 32], header_and_payload: &[u8]) -> [u8; TAG_LEN] {
    let full = hmac_sha256(key, &[header_and_payload]);
    let mut out = [0u8; TAG_LEN];
    for (d, s) in out.iter_mut().zip(full.iter()) {
        *d = *s;
    }
    out
}

/// Appends the encoding of `frame` to `out`.
///
/// Non-handshake frames need `key` (the sending direction's session key);
/// for handshake frames the key is ignored. On error nothing is appended.
pub fn encode(frame: &Frame, key: Option<&[u8; 32]>, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    if frame.version != VERSION {
        return Err(EncodeError::BadVersion {
            found: frame.version,
        });
    }
    encode_parts(
        frame.seq,
        frame.sender,
        frame.timestamp_us,
        &frame.message,
        key,
        out,
    )
}

/// [`encode`] from the frame's parts (version [`VERSION`]), without building a [`Frame`].
pub(crate) fn encode_parts(
    seq: u64,
    sender: Address,
    timestamp_us: u64,
    message: &Message,
    key: Option<&[u8; 32]>,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let type_code = message.type_code();
    let key = match (message.is_handshake(), key) {
        (true, _) => None,
        (false, Some(k)) => Some(k),
        (false, None) => return Err(EncodeError::MissingKey { type_code }),
    };
    let start = out.len();
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(type_code);
    out.extend_from_slice(&0u32.to_be_bytes()); // patched below
    out.extend_from_slice(&seq.to_be_bytes());
    out.extend_from_slice(&sender.to_be_bytes());
    out.extend_from_slice(&timestamp_us.to_be_bytes());
    if let Err(e) = write_payload(message, out) {
        out.truncate(start);
        return Err(e);
    }
    let len = out.len().saturating_sub(start).saturating_sub(HEADER_LEN);
    let len32 = match u32::try_from(len) {
        Ok(l) if len <= MAX_PAYLOAD => l,
        _ => {
            out.truncate(start);
            return Err(EncodeError::TooLarge {
                len,
                max: MAX_PAYLOAD,
            });
        }
    };
    if let Some(slot) = out.get_mut(start + 4..start + 8) {
        slot.copy_from_slice(&len32.to_be_bytes());
    }
    if let Some(key) = key {
        let t = tag(key, out.get(start..).unwrap_or(&[]));
        out.extend_from_slice(&t);
    }
    Ok(())
}

/// Parses the header at the start of `buf`.
///
/// Checks magic, version, type code and the payload-length limit as soon as
/// the bytes holding them are present, so garbage is refused early; returns
/// `Ok(None)` while fewer than [`HEADER_LEN`] bytes are there.
pub fn peek_header(buf: &[u8]) -> Result<Option<Header>, DecodeError> {
    for (got, want) in buf.iter().zip(MAGIC.iter()) {
        if got != want {
            return Err(DecodeError::BadMagic);
        }
    }
    if let Some(&version) = buf.get(2)
        && version != VERSION
    {
        return Err(DecodeError::BadVersion { found: version });
    }
    if let Some(&code) = buf.get(3)
        && !(1..=MAX_TYPE_CODE).contains(&code)
    {
        return Err(DecodeError::UnknownType { code });
    }
    if let Some(b) = buf.get(4..8) {
        let len = usize::try_from(be_u32(b)).unwrap_or(usize::MAX);
        if len > MAX_PAYLOAD {
            return Err(DecodeError::TooLarge {
                len,
                max: MAX_PAYLOAD,
            });
        }
    }
    let Some(h) = buf.get(..HEADER_LEN) else {
        return Ok(None);
    };
    let mut r = Reader {
        rest: h.get(2..).unwrap_or(&[]),
    };
    Ok(Some(Header {
        version: r.u8("version")?,
        type_code: r.u8("type")?,
        payload_len: r.u32("payload_len")?,
        seq: r.u64("seq")?,
        sender: r.u16("sender")?,
        timestamp_us: r.u64("timestamp_us")?,
    }))
}

/// Decodes the frame at the start of `buf`.
///
/// `key` is the receiving direction's session key, or `None` during the
/// handshake (see the module docs for which frames each accepts). Checks
/// magic, version, type, length limit, then the tag (constant time), then the
/// payload. A valid but incomplete beginning is [`Decoded::NeedMore`].
pub fn decode(buf: &[u8], key: Option<&[u8; 32]>) -> Result<Decoded, DecodeError> {
    let Some(header) = peek_header(buf)? else {
        return Ok(Decoded::NeedMore {
            at_least: HEADER_LEN,
        });
    };
    let type_code = header.type_code;
    match (header.is_handshake(), key) {
        (true, Some(_)) => return Err(DecodeError::UnexpectedHandshake { type_code }),
        (false, None) => return Err(DecodeError::MissingKey { type_code }),
        _ => {}
    }
    let total = header.frame_len();
    let Some(frame_bytes) = buf.get(..total) else {
        return Ok(Decoded::NeedMore { at_least: total });
    };
    let body_end = HEADER_LEN.saturating_add(header.payload_len());
    let (body, got_tag) = frame_bytes
        .split_at_checked(body_end)
        .unwrap_or((frame_bytes, &[]));
    if let Some(key) = key {
        let want = tag(key, body);
        if !bool::from(want.as_slice().ct_eq(got_tag)) {
            return Err(DecodeError::BadTag);
        }
    }
    let payload = body.get(HEADER_LEN..).unwrap_or(&[]);
    let mut r = Reader { rest: payload };
    let message = read_payload(type_code, &mut r)?;
    r.finish()?;
    Ok(Decoded::Frame {
        frame: Frame {
            version: header.version,
            seq: header.seq,
            sender: header.sender,
            timestamp_us: header.timestamp_us,
            message,
        },
        len: total,
    })
}

fn be_u32(b: &[u8]) -> u32 {
    let mut a = [0u8; 4];
    for (d, s) in a.iter_mut().zip(b.iter()) {
        *d = *s;
    }
    u32::from_be_bytes(a)
}

// ---------------------------------------------------------------- encoding

const MOVE_FIELDS: [&str; 6] = ["move.x", "move.y", "move.z", "move.a", "move.b", "move.c"];
const JOINT_FIELDS: [&str; 6] = [
    "status.joints_deg[0]",
    "status.joints_deg[1]",
    "status.joints_deg[2]",
    "status.joints_deg[3]",
    "status.joints_deg[4]",
    "status.joints_deg[5]",
];
const POSE_FIELDS: [&str; 6] = [
    "status.pose.x",
    "status.pose.y",
    "status.pose.z",
    "status.pose.a",
    "status.pose.b",
    "status.pose.c",
];

fn pose_values(p: &Kuka) -> [f64; 6] {
    [p.x, p.y, p.z, p.a, p.b, p.c]
}

fn pose_from(v: [f64; 6]) -> Kuka {
    let [x, y, z, a, b, c] = v;
    Kuka { x, y, z, a, b, c }
}

fn put_f64(out: &mut Vec<u8>, field: &'static str, value: f64) -> Result<(), EncodeError> {
    if !value.is_finite() {
        return Err(EncodeError::NonFinite { field, value });
    }
    out.extend_from_slice(&value.to_bits().to_be_bytes());
    Ok(())
}

fn put_str(out: &mut Vec<u8>, field: &'static str, s: &str) -> Result<(), EncodeError> {
    let len = match u16::try_from(s.len()) {
        Ok(l) if s.len() <= MAX_STRING => l,
        _ => {
            return Err(EncodeError::BadField {
                field,
                problem: format!("{} bytes, at most {MAX_STRING} allowed", s.len()),
            });
        }
    };
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(s.as_bytes());
    Ok(())
}

fn check_address(address: Address) -> Result<(), String> {
    if address == 0 || address == u16::MAX {
        Err(format!("robot address {address} is outside 1..=65534"))
    } else {
        Ok(())
    }
}

fn check_speed(speed: f64) -> Result<(), String> {
    if speed > 0.0 && speed <= 1.0 {
        Ok(())
    } else {
        Err(format!("speed {speed} is outside (0, 1]"))
    }
}

fn command_tag(c: &Command) -> u8 {
    match c {
        Command::Move(_) => 1,
        Command::Stop => 2,
        Command::Hold => 3,
        Command::Resume => 4,
        Command::Ping => 5,
        Command::LeadLin(_) => 6,
        Command::Follow(_) => 7,
        Command::EndFollow => 8,
        Command::Correct(_) => 9,
    }
}

/// A lead LIN is a LIN: the message that says so says nothing else.
fn check_lead(m: &MoveCommand) -> Result<(), String> {
    match m.motion {
        MotionType::Lin => Ok(()),
        MotionType::Ptp => Err("a lead move is a LIN, not a PTP".to_string()),
    }
}

fn motion_code(m: MotionType) -> u8 {
    match m {
        MotionType::Ptp => 1,
        MotionType::Lin => 2,
    }
}

/// A status's operating mode on the wire: 0 none, 1 T1, 2 T2, 3 AUT, 4 EXT.
fn mode_code(m: Option<OperatingMode>) -> u8 {
    match m {
        None => 0,
        Some(OperatingMode::ManualReducedSpeed) => 1,
        Some(OperatingMode::ManualHighSpeed) => 2,
        Some(OperatingMode::Automatic) => 3,
        Some(OperatingMode::AutomaticExternal) => 4,
    }
}

fn state_code(s: RobotState) -> u8 {
    match s {
        RobotState::Idle => 0,
        RobotState::Moving => 1,
        RobotState::Held => 2,
        RobotState::Fault => 3,
    }
}

fn write_move(out: &mut Vec<u8>, m: &MoveCommand) -> Result<(), EncodeError> {
    out.extend_from_slice(&m.move_id.to_be_bytes());
    for (field, v) in MOVE_FIELDS.iter().zip(pose_values(&m.target)) {
        put_f64(out, field, v)?;
    }
    match m.config {
        None => out.push(0),
        Some(c) => out.extend_from_slice(&[1, c.status(), c.turn()]),
    }
    put_f64(out, "move.e1_mm", m.e1_mm)?;
    out.push(motion_code(m.motion));
    put_f64(out, "move.speed", m.speed)?;
    check_speed(m.speed).map_err(|problem| EncodeError::BadField {
        field: "move.speed",
        problem,
    })?;
    out.extend_from_slice(&m.start_at_us.to_be_bytes());
    Ok(())
}

fn write_payload(message: &Message, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    match message {
        Message::Hello { nonce } | Message::Challenge { nonce } => out.extend_from_slice(nonce),
        Message::Auth { mac } => out.extend_from_slice(mac),
        Message::Welcome { mac, heartbeat_ms } => {
            out.extend_from_slice(mac);
            out.extend_from_slice(&heartbeat_ms.to_be_bytes());
        }
        Message::Refused { reason } => put_str(out, "refused.reason", reason)?,
        Message::Heartbeat => {}
        Message::Broadcast { sections } => {
            let count = match u16::try_from(sections.len()) {
                Ok(c) if sections.len() <= MAX_SECTIONS => c,
                _ => {
                    return Err(EncodeError::BadField {
                        field: "broadcast.sections",
                        problem: format!(
                            "{} sections, at most {MAX_SECTIONS} allowed",
                            sections.len()
                        ),
                    });
                }
            };
            out.extend_from_slice(&count.to_be_bytes());
            for s in sections {
                check_address(s.address).map_err(|problem| EncodeError::BadField {
                    field: "section.address",
                    problem,
                })?;
                out.extend_from_slice(&s.address.to_be_bytes());
                out.push(command_tag(&s.command));
                match &s.command {
                    Command::Move(m) => write_move(out, m)?,
                    Command::LeadLin(m) => {
                        check_lead(m).map_err(|problem| EncodeError::BadField {
                            field: "lead.motion",
                            problem,
                        })?;
                        write_move(out, m)?;
                    }
                    Command::Follow(f) | Command::Correct(f) => {
                        out.extend_from_slice(&f.move_id.to_be_bytes());
                        out.extend_from_slice(&f.start_at_us.to_be_bytes());
                    }
                    Command::Stop
                    | Command::Hold
                    | Command::Resume
                    | Command::Ping
                    | Command::EndFollow => {}
                }
            }
        }
        Message::Ack { seq, move_id } => {
            out.extend_from_slice(&seq.to_be_bytes());
            out.extend_from_slice(&move_id.to_be_bytes());
        }
        Message::Done {
            move_id,
            started_us,
            duration_us,
        } => {
            out.extend_from_slice(&move_id.to_be_bytes());
            out.extend_from_slice(&started_us.to_be_bytes());
            out.extend_from_slice(&duration_us.to_be_bytes());
        }
        Message::Status(s) => {
            for (field, v) in JOINT_FIELDS.iter().zip(s.joints_deg) {
                put_f64(out, field, v)?;
            }
            for (field, v) in POSE_FIELDS.iter().zip(pose_values(&s.pose)) {
                put_f64(out, field, v)?;
            }
            put_f64(out, "status.e1_mm", s.e1_mm)?;
            out.push(state_code(s.state));
            out.extend_from_slice(&s.error_code.to_be_bytes());
            out.push(mode_code(s.mode));
        }
        Message::Error {
            move_id,
            code,
            text,
        } => {
            out.extend_from_slice(&move_id.to_be_bytes());
            out.extend_from_slice(&code.to_be_bytes());
            put_str(out, "error.text", text)?;
        }
        Message::TimeRequest { t0_us } => out.extend_from_slice(&t0_us.to_be_bytes()),
        Message::TimeReply {
            t0_us,
            t1_us,
            t2_us,
        } => {
            out.extend_from_slice(&t0_us.to_be_bytes());
            out.extend_from_slice(&t1_us.to_be_bytes());
            out.extend_from_slice(&t2_us.to_be_bytes());
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- decoding

/// A cursor over a payload that never reads past its end.
struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        let (head, tail) = self
            .rest
            .split_at_checked(n)
            .ok_or(DecodeError::Truncated { field })?;
        self.rest = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, field)?;
        <[u8; N]>::try_from(s).map_err(|_| DecodeError::Truncated { field })
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(u8::from_be_bytes(self.array(field)?))
    }

    fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_be_bytes(self.array(field)?))
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_be_bytes(self.array(field)?))
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_be_bytes(self.array(field)?))
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        let value = f64::from_bits(self.u64(field)?);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(DecodeError::NonFinite { field, value })
        }
    }

    fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let len = usize::from(self.u16(field)?);
        if len > MAX_STRING {
            return Err(DecodeError::BadField {
                field,
                problem: format!("{len} bytes, at most {MAX_STRING} allowed"),
            });
        }
        let bytes = self.take(len, field)?;
        match std::str::from_utf8(bytes) {
            Ok(s) => Ok(s.to_owned()),
            Err(e) => Err(DecodeError::BadField {
                field,
                problem: format!("not UTF-8: {e}"),
            }),
        }
    }

    fn finish(&self) -> Result<(), DecodeError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(DecodeError::Trailing {
                extra: self.rest.len(),
            })
        }
    }
}

fn read_move(r: &mut Reader<'_>) -> Result<MoveCommand, DecodeError> {
    let move_id = r.u32("move.move_id")?;
    let mut v = [0.0f64; 6];
    for (slot, field) in v.iter_mut().zip(MOVE_FIELDS) {
        *slot = r.f64(field)?;
    }
    let config = match r.u8("move.config")? {
        0 => None,
        1 => {
            let status = r.u8("move.config.status")?;
            let turn = r.u8("move.config.turn")?;
            Some(
                ArmConfig::new(status, turn).map_err(|e| DecodeError::BadField {
                    field: "move.config",
                    problem: e.to_string(),
                })?,
            )
        }
        other => {
            return Err(DecodeError::BadField {
                field: "move.config",
                problem: format!("presence tag {other}, expected 0 (none) or 1"),
            });
        }
    };
    let e1_mm = r.f64("move.e1_mm")?;
    let motion = match r.u8("move.motion")? {
        1 => MotionType::Ptp,
        2 => MotionType::Lin,
        other => {
            return Err(DecodeError::BadField {
                field: "move.motion",
                problem: format!("unknown motion type {other}"),
            });
        }
    };
    let speed = r.f64("move.speed")?;
    check_speed(speed).map_err(|problem| DecodeError::BadField {
        field: "move.speed",
        problem,
    })?;
    let start_at_us = r.u64("move.start_at_us")?;
    Ok(MoveCommand {
        move_id,
        target: pose_from(v),
        config,
        e1_mm,
        motion,
        speed,
        start_at_us,
    })
}

fn read_section(r: &mut Reader<'_>) -> Result<Section, DecodeError> {
    let address = r.u16("section.address")?;
    check_address(address).map_err(|problem| DecodeError::BadField {
        field: "section.address",
        problem,
    })?;
    let command = match r.u8("section.command")? {
        1 => Command::Move(read_move(r)?),
        2 => Command::Stop,
        3 => Command::Hold,
        4 => Command::Resume,
        5 => Command::Ping,
        6 => {
            let m = read_move(r)?;
            check_lead(&m).map_err(|problem| DecodeError::BadField {
                field: "lead.motion",
                problem,
            })?;
            Command::LeadLin(m)
        }
        7 => Command::Follow(FollowCommand {
            move_id: r.u32("follow.move_id")?,
            start_at_us: r.u64("follow.start_at_us")?,
        }),
        8 => Command::EndFollow,
        9 => Command::Correct(FollowCommand {
            move_id: r.u32("correct.move_id")?,
            start_at_us: r.u64("correct.start_at_us")?,
        }),
        other => {
            return Err(DecodeError::BadField {
                field: "section.command",
                problem: format!("unknown command tag {other}"),
            });
        }
    };
    Ok(Section { address, command })
}

fn read_payload(type_code: u8, r: &mut Reader<'_>) -> Result<Message, DecodeError> {
    Ok(match type_code {
        1 => Message::Hello {
            nonce: r.array("hello.nonce")?,
        },
        2 => Message::Challenge {
            nonce: r.array("challenge.nonce")?,
        },
        3 => Message::Auth {
            mac: r.array("auth.mac")?,
        },
        4 => Message::Welcome {
            mac: r.array("welcome.mac")?,
            heartbeat_ms: r.u32("welcome.heartbeat_ms")?,
        },
        5 => Message::Refused {
            reason: r.string("refused.reason")?,
        },
        6 => Message::Heartbeat,
        7 => {
            let count = usize::from(r.u16("broadcast.count")?);
            if count > MAX_SECTIONS {
                return Err(DecodeError::BadField {
                    field: "broadcast.count",
                    problem: format!("{count} sections, at most {MAX_SECTIONS} allowed"),
                });
            }
            let mut sections = Vec::with_capacity(count);
            for _ in 0..count {
                sections.push(read_section(r)?);
            }
            Message::Broadcast { sections }
        }
        8 => Message::Ack {
            seq: r.u64("ack.seq")?,
            move_id: r.u32("ack.move_id")?,
        },
        9 => Message::Done {
            move_id: r.u32("done.move_id")?,
            started_us: r.u64("done.started_us")?,
            duration_us: r.u64("done.duration_us")?,
        },
        10 => {
            let mut joints_deg = [0.0f64; 6];
            for (slot, field) in joints_deg.iter_mut().zip(JOINT_FIELDS) {
                *slot = r.f64(field)?;
            }
            let mut pose = [0.0f64; 6];
            for (slot, field) in pose.iter_mut().zip(POSE_FIELDS) {
                *slot = r.f64(field)?;
            }
            let e1_mm = r.f64("status.e1_mm")?;
            let state = match r.u8("status.state")? {
                0 => RobotState::Idle,
                1 => RobotState::Moving,
                2 => RobotState::Held,
                3 => RobotState::Fault,
                other => {
                    return Err(DecodeError::BadField {
                        field: "status.state",
                        problem: format!("unknown robot state {other}"),
                    });
                }
            };
            let error_code = r.u16("status.error_code")?;
            let mode = match r.u8("status.mode")? {
                0 => None,
                1 => Some(OperatingMode::ManualReducedSpeed),
                2 => Some(OperatingMode::ManualHighSpeed),
                3 => Some(OperatingMode::Automatic),
                4 => Some(OperatingMode::AutomaticExternal),
                other => {
                    return Err(DecodeError::BadField {
                        field: "status.mode",
                        problem: format!("unknown operating mode {other}"),
                    });
                }
            };
            Message::Status(Status {
                joints_deg,
                pose: pose_from(pose),
                e1_mm,
                state,
                error_code,
                mode,
            })
        }
        11 => Message::Error {
            move_id: r.u32("error.move_id")?,
            code: r.u16("error.code")?,
            text: r.string("error.text")?,
        },
        12 => Message::TimeRequest {
            t0_us: r.u64("time_request.t0_us")?,
        },
        13 => Message::TimeReply {
            t0_us: r.u64("time_reply.t0_us")?,
            t1_us: r.u64("time_reply.t1_us")?,
            t2_us: r.u64("time_reply.t2_us")?,
        },
        code => return Err(DecodeError::UnknownType { code }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hmac_matches_the_crate_for_all_key_lengths() {
        for len in [0usize, 1, 16, 32, 63, 64, 65, 100, 200] {
            let key: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
            let mut reference =
                <Hmac<Sha256> as Mac>::new_from_slice(&key).unwrap_or_else(|_| unreachable!());
            reference.update(b"hello ");
            reference.update(b"world");
            let want: [u8; 32] = reference.finalize().into_bytes().into();
            assert_eq!(
                hmac_sha256(&key, &[b"hello ", b"world"]),
                want,
                "key length {len}"
            );
        }
    }
}
