//! One connection's framing, for either encoding: bytes from the socket go in,
//! frames come out; messages go in, bytes for the socket come out.
//!
//! Binary links carry the authenticated session of `proto::auth` once the
//! handshake is done (handshake frames travel untagged before). EKI links
//! carry `proto::eki` XML and no authentication (see the README's trust
//! boundaries). This module owns the per-connection codec state; sockets are
//! the server's and the client's.

use proto::auth::Session;
use proto::msg::{Address, Frame, Message, VERSION};
use proto::{binary, eki};

/// Which encoding a link speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// The compact binary encoding with HMAC tags.
    Binary,
    /// KUKA EthernetKRL XML.
    Eki,
}

impl std::fmt::Display for Encoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Encoding::Binary => "binary",
            Encoding::Eki => "eki",
        })
    }
}

/// Which end of the link this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The cell server.
    Server,
    /// A robot.
    Robot,
}

/// Why a link failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// A binary frame could not be decoded or encoded.
    #[error("binary frame: {0}")]
    Binary(String),
    /// An EKI message could not be decoded or encoded.
    #[error("EKI message: {0}")]
    Eki(String),
    /// The authenticated session refused a frame (altered, replayed, wrong sender).
    #[error("session: {0}")]
    Session(String),
    /// More bytes are buffered than any frame may have.
    #[error("{0} bytes buffered without a complete frame")]
    Overflow(usize),
}

/// Largest number of bytes a link buffers while waiting for a frame's end.
pub const MAX_BUFFER: usize = binary::HEADER_LEN + binary::MAX_PAYLOAD + binary::TAG_LEN + 1024;

/// A connection's codec state.
pub struct Link {
    encoding: Encoding,
    side: Side,
    local: Address,
    peer: Address,
    session: Option<Session>,
    seq: u64,
    buf: Vec<u8>,
}

impl Link {
    /// A new link; `peer` may be unknown (0) until the handshake names it.
    pub fn new(encoding: Encoding, side: Side, local: Address, peer: Address) -> Self {
        Link {
            encoding,
            side,
            local,
            peer,
            session: None,
            seq: 0,
            buf: Vec::with_capacity(4096),
        }
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Sets the peer's address (after its Hello).
    pub fn set_peer(&mut self, peer: Address) {
        self.peer = peer;
    }

    /// Sets this end's address.
    pub fn set_local(&mut self, local: Address) {
        self.local = local;
    }

    /// Installs the authenticated session (binary links, after the handshake).
    pub fn set_session(&mut self, session: Session) {
        self.session = Some(session);
    }

    /// Appends bytes read from the socket.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete frame in the buffer, if any.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, LinkError> {
        if self.buf.is_empty() {
            return Ok(None);
        }
        let (frame, len) = match self.encoding {
            Encoding::Binary => match &mut self.session {
                Some(s) => match s
                    .open(&self.buf)
                    .map_err(|e| LinkError::Session(e.to_string()))?
                {
                    Some(x) => x,
                    None => return self.need_more(),
                },
                None => match binary::decode(&self.buf, None)
                    .map_err(|e| LinkError::Binary(e.to_string()))?
                {
                    binary::Decoded::Frame { frame, len } => (frame, len),
                    binary::Decoded::NeedMore { .. } => return self.need_more(),
                },
            },
            Encoding::Eki => {
                let decoded = match self.side {
                    Side::Server => eki::decode_from_robot(&self.buf),
                    Side::Robot => eki::decode_to_robot(&self.buf),
                }
                .map_err(|e| LinkError::Eki(e.to_string()))?;
                match decoded {
                    eki::EkiDecoded::Frame { frame, len } => (frame, len),
                    eki::EkiDecoded::NeedMore => return self.need_more(),
                }
            }
        };
        self.buf.drain(..len.min(self.buf.len()));
        Ok(Some(frame))
    }

    fn need_more(&self) -> Result<Option<Frame>, LinkError> {
        if self.buf.len() > MAX_BUFFER {
            Err(LinkError::Overflow(self.buf.len()))
        } else {
            Ok(None)
        }
    }

    /// Encodes `message` for the socket; returns the sequence number used.
    pub fn encode(
        &mut self,
        timestamp_us: u64,
        message: &Message,
        out: &mut Vec<u8>,
    ) -> Result<u64, LinkError> {
        match self.encoding {
            Encoding::Binary => {
                if let (Some(s), false) = (&mut self.session, message.is_handshake()) {
                    return s
                        .seal(timestamp_us, message, out)
                        .map_err(|e| LinkError::Session(e.to_string()));
                }
                let frame = Frame {
                    version: VERSION,
                    seq: 0,
                    sender: self.local,
                    timestamp_us,
                    message: message.clone(),
                };
                binary::encode(&frame, None, out).map_err(|e| LinkError::Binary(e.to_string()))?;
                Ok(0)
            }
            Encoding::Eki => {
                self.seq += 1;
                let frame = Frame {
                    version: VERSION,
                    seq: self.seq,
                    sender: self.local,
                    timestamp_us,
                    message: message.clone(),
                };
                match self.side {
                    Side::Server => eki::encode_to_robot(&frame, self.peer, out),
                    Side::Robot => eki::encode_from_robot(&frame, out),
                }
                .map_err(|e| LinkError::Eki(e.to_string()))?;
                Ok(self.seq)
            }
        }
    }
}
