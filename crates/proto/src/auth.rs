//! The challenge-response handshake and the authenticated session.
//!
//! Handshake (all frames untagged, through [`crate::binary::encode`] /
//! [`crate::binary::decode`] with key `None`):
//!
//! 1. robot -> server `Hello { nonce: client_nonce }`, sender = the robot's address;
//! 2. server -> robot `Challenge { nonce: server_nonce }`;
//! 3. robot -> server `Auth { mac: client_mac(..) }`; the server checks it with [`verify`];
//! 4. server -> robot `Welcome { mac: server_mac(..), .. }`; the robot checks it
//!    (or `Refused`, and the server closes).
//!
//! Both ends then derive [`SessionKeys`] from the pre-shared key, the address
//! and both nonces, and wrap the connection in a [`Session`], which tags
//! outgoing frames and refuses incoming ones that are altered, replayed,
//! reordered or from the wrong sender.
//!
//! This module owns the pre-shared key ([`Psk`], its key-file format), the
//! MACs, the key derivation, nonces and the per-connection sequence state. It
//! does not own the byte layout ([`crate::binary`]), the handshake's state
//! machine or timeouts (the server's and the client's), nor any I/O.

use std::fmt;

use subtle::ConstantTimeEq;

use crate::binary::{self, DecodeError, Decoded, EncodeError};
use crate::msg::{Address, Frame, Message};

/// Shortest pre-shared key accepted (bytes).
pub const MIN_PSK_LEN: usize = 16;

const LABEL_CLIENT: &[u8] = b"tandem-auth-client";
const LABEL_SERVER: &[u8] = b"tandem-auth-server";
const LABEL_C2S: &[u8] = b"tandem-c2s";
const LABEL_S2C: &[u8] = b"tandem-s2c";

/// Why a key could not be made or a nonce drawn.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AuthError {
    /// The key is shorter than [`MIN_PSK_LEN`].
    #[error("pre-shared key of {len} bytes is too short, at least {min} needed")]
    KeyTooShort {
        /// Its length (bytes).
        len: usize,
        /// The minimum.
        min: usize,
    },
    /// The key file holds no hex digits.
    #[error("key file holds no key (only blanks and comments)")]
    KeyFileEmpty,
    /// A character in the key file is neither a hex digit, white space nor part of a comment.
    #[error("key file line {line}, column {column}: not a hex digit")]
    KeyFileBadChar {
        /// Line (1-based).
        line: usize,
        /// Column in characters (1-based).
        column: usize,
    },
    /// The key file holds an odd number of hex digits.
    #[error("key file holds {digits} hex digits, an odd number (two per byte)")]
    KeyFileOddDigits {
        /// How many digits.
        digits: usize,
    },
    /// The OS random source failed.
    #[error("OS random source failed: {reason}")]
    Random {
        /// The source's message.
        reason: String,
    },
}

/// A pre-shared key (at least [`MIN_PSK_LEN`] bytes). Its `Debug` does not show the key;
/// `==` compares in constant time.
#[derive(Clone)]
pub struct Psk {
    key: Vec<u8>,
}

impl fmt::Debug for Psk {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Psk(<{} bytes redacted>)", self.key.len())
    }
}

/// Constant-time comparison (the lengths are not secret).
impl PartialEq for Psk {
    fn eq(&self, other: &Psk) -> bool {
        bool::from(self.key.as_slice().ct_eq(other.key.as_slice()))
    }
}

impl Eq for Psk {}

impl Psk {
    /// A key from raw bytes; at least [`MIN_PSK_LEN`] of them.
    pub fn new(bytes: &[u8]) -> Result<Psk, AuthError> {
        if bytes.len() < MIN_PSK_LEN {
            return Err(AuthError::KeyTooShort {
                len: bytes.len(),
                min: MIN_PSK_LEN,
            });
        }
        Ok(Psk {
            key: bytes.to_vec(),
        })
    }

    /// A key from a key file's text: hex digits (either case), white space and
    /// line breaks ignored, `#` starts a comment up to the end of its line.
    pub fn parse_key_file(text: &str) -> Result<Psk, AuthError> {
        let mut digits: Vec<u8> = Vec::new();
        for (line_no, line) in text.lines().enumerate() {
            for (col, ch) in line.chars().enumerate() {
                if ch == '#' {
                    break;
                }
                if ch.is_whitespace() {
                    continue;
                }
                match ch.to_digit(16).and_then(|d| u8::try_from(d).ok()) {
                    Some(d) => digits.push(d),
                    None => {
                        return Err(AuthError::KeyFileBadChar {
                            line: line_no + 1,
                            column: col + 1,
                        });
                    }
                }
            }
        }
        if digits.is_empty() {
            return Err(AuthError::KeyFileEmpty);
        }
        if !digits.len().is_multiple_of(2) {
            return Err(AuthError::KeyFileOddDigits {
                digits: digits.len(),
            });
        }
        let bytes: Vec<u8> = digits
            .chunks_exact(2)
            .map(|p| p.iter().fold(0u8, |acc, d| (acc << 4) | d))
            .collect();
        Psk::new(&bytes)
    }

    /// The key's length (bytes).
    pub fn len(&self) -> usize {
        self.key.len()
    }

    /// Always false (a key has at least [`MIN_PSK_LEN`] bytes); here for symmetry with [`Psk::len`].
    pub fn is_empty(&self) -> bool {
        self.key.is_empty()
    }
}

/// The robot's proof: `HMAC-SHA256(psk, "tandem-auth-client" | address BE | server_nonce | client_nonce)`.
pub fn client_mac(
    psk: &Psk,
    address: Address,
    server_nonce: &[u8; 16],
    client_nonce: &[u8; 16],
) -> [u8; 32] {
    binary::hmac_sha256(
        &psk.key,
        &[
            LABEL_CLIENT,
            &address.to_be_bytes(),
            server_nonce,
            client_nonce,
        ],
    )
}

/// The server's proof: `HMAC-SHA256(psk, "tandem-auth-server" | address BE | client_nonce | server_nonce)`.
///
/// Arguments in the same order as [`client_mac`]; the nonces are swapped inside.
pub fn server_mac(
    psk: &Psk,
    address: Address,
    server_nonce: &[u8; 16],
    client_nonce: &[u8; 16],
) -> [u8; 32] {
    binary::hmac_sha256(
        &psk.key,
        &[
            LABEL_SERVER,
            &address.to_be_bytes(),
            client_nonce,
            server_nonce,
        ],
    )
}

/// Compares two MACs in constant time.
pub fn verify(expected: &[u8; 32], got: &[u8; 32]) -> bool {
    bool::from(expected.ct_eq(got))
}

/// Sixteen bytes from the OS random source, for a handshake nonce.
pub fn nonce() -> Result<[u8; 16], AuthError> {
    let mut buf = [0u8; 16];
    getrandom::fill(&mut buf).map_err(|e| AuthError::Random {
        reason: e.to_string(),
    })?;
    Ok(buf)
}

/// The two directions' session keys. Its `Debug` does not show the keys.
#[derive(Clone, PartialEq, Eq)]
pub struct SessionKeys {
    /// Tags frames from the robot to the server.
    pub client_to_server: [u8; 32],
    /// Tags frames from the server to the robot.
    pub server_to_client: [u8; 32],
}

impl fmt::Debug for SessionKeys {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SessionKeys(<redacted>)")
    }
}

impl SessionKeys {
    /// `HMAC-SHA256(psk, label | address BE | server_nonce | client_nonce)` with
    /// labels `"tandem-c2s"` and `"tandem-s2c"`.
    pub fn derive(
        psk: &Psk,
        address: Address,
        server_nonce: &[u8; 16],
        client_nonce: &[u8; 16],
    ) -> SessionKeys {
        let addr = address.to_be_bytes();
        SessionKeys {
            client_to_server: binary::hmac_sha256(
                &psk.key,
                &[LABEL_C2S, &addr, server_nonce, client_nonce],
            ),
            server_to_client: binary::hmac_sha256(
                &psk.key,
                &[LABEL_S2C, &addr, server_nonce, client_nonce],
            ),
        }
    }
}

/// Which end of the connection a [`Session`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The cell server: sends with `server_to_client`, receives with `client_to_server`.
    Server,
    /// A robot: sends with `client_to_server`, receives with `server_to_client`.
    Client,
}

/// Why a session refused to seal or open a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SessionError {
    /// The frame could not be decoded or its tag did not match ([`DecodeError::BadTag`]).
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The message could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// The frame's sequence number is not above the last accepted one (replayed or reordered).
    #[error("frame seq {seq} is not after the last accepted seq {last} (replayed or reordered)")]
    Replay {
        /// The frame's sequence number.
        seq: u64,
        /// The last accepted one.
        last: u64,
    },
    /// The frame's sender is not the session's peer.
    #[error("frame from address {found}, this session's peer is {expected}")]
    WrongSender {
        /// The peer's address.
        expected: Address,
        /// The frame's sender.
        found: Address,
    },
    /// Handshake messages do not travel inside a session.
    #[error("handshake message type {type_code} cannot be sealed in a session")]
    Handshake {
        /// The message's type code.
        type_code: u8,
    },
    /// The send sequence numbers are used up.
    #[error("send sequence numbers exhausted; reconnect")]
    SeqExhausted,
}

/// One authenticated connection's state: keys, addresses and sequence numbers.
///
/// A frame refused by [`Session::open`] leaves the state unchanged (a later
/// genuine frame is still accepted); since the byte stream's framing can no
/// longer be trusted, the caller should normally drop the connection.
pub struct Session {
    send_key: [u8; 32],
    recv_key: [u8; 32],
    local: Address,
    peer: Address,
    next_seq: u64,
    last_received: u64,
}

impl fmt::Debug for Session {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Session")
            .field("local", &self.local)
            .field("peer", &self.peer)
            .field("next_seq", &self.next_seq)
            .field("last_received", &self.last_received)
            .finish_non_exhaustive()
    }
}

impl Session {
    /// A session for `role`; `local` is this end's address (frames it seals
    /// carry it as sender), `peer` the other end's (frames it opens must carry
    /// it): on the server `local` = [`crate::msg::SERVER`], `peer` = the
    /// robot's address; on a robot the reverse.
    pub fn new(role: Role, keys: &SessionKeys, local: Address, peer: Address) -> Session {
        let (send_key, recv_key) = match role {
            Role::Server => (keys.server_to_client, keys.client_to_server),
            Role::Client => (keys.client_to_server, keys.server_to_client),
        };
        Session {
            send_key,
            recv_key,
            local,
            peer,
            next_seq: 1,
            last_received: 0,
        }
    }

    /// This end's address.
    pub fn local(&self) -> Address {
        self.local
    }

    /// The peer's address.
    pub fn peer(&self) -> Address {
        self.peer
    }

    /// The sequence number the next sealed frame will carry.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The last accepted incoming sequence number (0 before any).
    pub fn last_received(&self) -> u64 {
        self.last_received
    }

    /// Appends `message` as a tagged frame (sender = local, next sequence
    /// number) to `out`; returns the sequence number used. On error nothing is
    /// appended and the sequence number is not used.
    pub fn seal(
        &mut self,
        timestamp_us: u64,
        message: &Message,
        out: &mut Vec<u8>,
    ) -> Result<u64, SessionError> {
        if message.is_handshake() {
            return Err(SessionError::Handshake {
                type_code: message.type_code(),
            });
        }
        let seq = self.next_seq;
        let next = seq.checked_add(1).ok_or(SessionError::SeqExhausted)?;
        binary::encode_parts(
            seq,
            self.local,
            timestamp_us,
            message,
            Some(&self.send_key),
            out,
        )?;
        self.next_seq = next;
        Ok(seq)
    }

    /// Opens the frame at the start of `buf`: `Ok(None)` if more bytes are
    /// needed, else the frame and its length in bytes. Refuses handshake
    /// frames, bad tags, senders other than the peer and sequence numbers not
    /// above the last accepted one.
    pub fn open(&mut self, buf: &[u8]) -> Result<Option<(Frame, usize)>, SessionError> {
        let (frame, len) = match binary::decode(buf, Some(&self.recv_key))? {
            Decoded::NeedMore { .. } => return Ok(None),
            Decoded::Frame { frame, len } => (frame, len),
        };
        if frame.sender != self.peer {
            return Err(SessionError::WrongSender {
                expected: self.peer,
                found: frame.sender,
            });
        }
        if frame.seq <= self.last_received {
            return Err(SessionError::Replay {
                seq: frame.seq,
                last: self.last_received,
            });
        }
        self.last_received = frame.seq;
        Ok(Some((frame, len)))
    }
}
