//! A Modbus TCP bus backend: the process image exchanged as holding and
//! input registers of one Modbus server (a PLC, a bus coupler, a gateway).
//!
//! This module owns the register map rule ([`register_map`],
//! [`register_map_markdown`]), the connection settings ([`ModbusConfig`]), the
//! backend ([`ModbusBackend`], over `tokio-modbus`'s synchronous TCP client)
//! and its typed errors ([`ModbusError`]). It does not own signal names or
//! meanings ([`crate::device`]) nor the image ([`crate::process_image`]).
//!
//! # Register map rule
//!
//! - **Outputs** (controller to devices): the whole output area is written
//!   every cycle as consecutive **holding registers** starting at
//!   [`ModbusConfig::output_start`], with function 16 (write multiple
//!   registers). Register `output_start + k` holds bytes `2k` (high byte) and
//!   `2k + 1` (low byte) of the area; an odd-length area is padded with a zero
//!   low byte.
//! - **Inputs** (devices to controller): the whole input area is read every
//!   cycle as consecutive **input registers** starting at
//!   [`ModbusConfig::input_start`], with function 4 (read input registers);
//!   register `input_start + k` fills bytes `2k`, `2k + 1` the same way (a
//!   padding low byte is dropped).
//! - The layout must be [`ByteOrder::Big`]: a `u16` is then one register, an
//!   `i32` or `f32` two registers, high word first (the usual "ABCD" order of
//!   Modbus devices), and a bool at byte `b`, bit `n` is bit `n + 8` (even
//!   `b`) or bit `n` (odd `b`) of its register. A little-endian layout would
//!   put every word byte-swapped on the wire, so [`ModbusBackend::new`]
//!   refuses it ([`ModbusError::LittleEndian`]), and refuses multi-byte
//!   signals at odd byte offsets ([`ModbusError::Misaligned`]), which would
//!   straddle registers.
//! - Modbus limits a request to 123 registers written
//!   ([`MAX_WRITE_REGISTERS`]) and 125 read ([`MAX_READ_REGISTERS`]): larger
//!   areas go out as several requests, in address order, writes first.
//! - Addresses are the zero-based protocol addresses of the frames; in the
//!   traditional 1-based notation holding register `r` is `4xxxx` = 40001 +
//!   `r` and input register `r` is 30001 + `r`. The whole map must fit below
//!   65536 ([`ModbusError::RegisterOverflow`]).
//!
//! [`register_map`] lists where every signal lands under this rule, and
//! [`register_map_markdown`] renders it as a table for the cell's docs.
//!
//! # Failures
//!
//! The backend connects on the first exchange. Every request has
//! [`ModbusConfig::timeout`]; an I/O error, a timeout or a malformed reply
//! (bad header, wrong transaction id, wrong function, wrong count) drops the
//! connection and fails the exchange with [`DeviceError::Bus`] naming the
//! server and the request; a later exchange reconnects, at most once every
//! [`ModbusConfig::reconnect_every`] (exchanges in between fail at once). An
//! exception response fails the exchange but keeps the connection.
//! [`ModbusBackend::last_error`] keeps the typed [`ModbusError`] behind the
//! last failure.
//!
//! Inputs are only ever copied from a complete, successful read: a failed
//! exchange leaves `inputs` untouched, and a read that completes more than
//! [`ModbusConfig::stale_after`] after it started fails as
//! [`ModbusError::Stale`], as do exchanges while disconnected once the last
//! good read is older than that, so old values never pass for fresh ones.
//!
//! ```
//! use devices::{cell_layout, ByteOrder};
//! use devices::modbus::{register_map, ModbusConfig};
//!
//! let layout = cell_layout()?.with_byte_order(ByteOrder::Big);
//! let config = ModbusConfig::new("127.0.0.1:502".parse().unwrap());
//! let map = register_map(&layout, &config);
//! let force = map.iter().find(|e| e.signal == "foot1.force_set_n").unwrap();
//! assert_eq!((force.register, force.words), (2, 2));
//! # Ok::<(), devices::LayoutError>(())
//! ```

use std::borrow::Cow;
use std::fmt;
use std::fmt::Write as _;
use std::io;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tokio_modbus::client::sync::{Client as _, Context};
use tokio_modbus::{Request, Response, Slave};

use crate::backend::Backend;
use crate::error::DeviceError;
use crate::process_image::{ByteOrder, Direction, Layout, SignalKind};

/// Most registers one write multiple registers request (function 16) may carry.
pub const MAX_WRITE_REGISTERS: u16 = 123;
/// Most registers one read input registers request (function 4) may ask for.
pub const MAX_READ_REGISTERS: u16 = 125;

/// Where one Modbus server is and how the image maps onto its registers.
///
/// Deserialisable from a cell config file; durations there are integer
/// milliseconds, and everything but `address` has a default:
///
/// ```
/// use devices::modbus::ModbusConfig;
///
/// let c: ModbusConfig =
///     serde_json::from_str(r#"{ "address": "10.0.0.5:502", "input_start": 100 }"#)?;
/// assert_eq!((c.unit, c.output_start, c.input_start), (1, 0, 100));
/// assert_eq!(c.timeout.as_millis(), 100);
/// # Ok::<(), serde_json::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusConfig {
    /// The server's address, e.g. `10.0.0.5:502`.
    pub address: SocketAddr,
    /// Unit identifier sent in every request (default 1; gateways route by it).
    #[serde(default = "default_unit")]
    pub unit: u8,
    /// First holding register of the output area (default 0).
    #[serde(default)]
    pub output_start: u16,
    /// First input register of the input area (default 0).
    #[serde(default)]
    pub input_start: u16,
    /// Timeout of the connect and of each request (default 100 ms).
    #[serde(default = "default_timeout", with = "millis")]
    pub timeout: Duration,
    /// Age after which the inputs count as stale (default 500 ms).
    #[serde(default = "default_stale_after", with = "millis")]
    pub stale_after: Duration,
    /// Least time between two connection attempts (default 250 ms).
    #[serde(default = "default_reconnect_every", with = "millis")]
    pub reconnect_every: Duration,
}

fn default_unit() -> u8 {
    1
}
fn default_timeout() -> Duration {
    Duration::from_millis(100)
}
fn default_stale_after() -> Duration {
    Duration::from_millis(500)
}
fn default_reconnect_every() -> Duration {
    Duration::from_millis(250)
}

mod millis {
    //! Serde for a [`Duration`] as integer milliseconds.

    use std::time::Duration;

    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
        u64::deserialize(d).map(Duration::from_millis)
    }
}

impl ModbusConfig {
    /// A config for the server at `address` with every default: unit 1, both
    /// areas from register 0, 100 ms timeout, stale after 500 ms, reconnect
    /// at most every 250 ms.
    pub fn new(address: SocketAddr) -> Self {
        ModbusConfig {
            address,
            unit: default_unit(),
            output_start: 0,
            input_start: 0,
            timeout: default_timeout(),
            stale_after: default_stale_after(),
            reconnect_every: default_reconnect_every(),
        }
    }
}

/// Which register table a [`RegisterEntry`] lives in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RegisterTable {
    /// Holding registers (4xxxx), written with function 16: the outputs.
    Holding,
    /// Input registers (3xxxx), read with function 4: the inputs.
    Input,
}

impl RegisterTable {
    /// The table a signal of `direction` maps to.
    pub fn of(direction: Direction) -> Self {
        match direction {
            Direction::Output => RegisterTable::Holding,
            Direction::Input => RegisterTable::Input,
        }
    }

    /// The traditional 1-based reference of register `register` (40001 +
    /// register for holding, 30001 + register for input registers).
    pub fn reference(self, register: u32) -> u32 {
        match self {
            RegisterTable::Holding => 40_001 + register,
            RegisterTable::Input => 30_001 + register,
        }
    }
}

impl fmt::Display for RegisterTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RegisterTable::Holding => "holding (fn 16)",
            RegisterTable::Input => "input (fn 4)",
        })
    }
}

/// Where one signal lands in the server's registers (see the module docs'
/// register map rule).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegisterEntry {
    /// The signal's name.
    pub signal: String,
    /// Its type.
    pub kind: SignalKind,
    /// Its area.
    pub direction: Direction,
    /// The register table its area maps to.
    pub table: RegisterTable,
    /// Zero-based protocol address of its first register. A `u32`, so a map
    /// that runs past 65535 shows as such rather than wrapping
    /// ([`ModbusBackend::new`] refuses it).
    pub register: u32,
    /// For a bool, its bit in the register (0 = least significant).
    pub bit: Option<u8>,
    /// Number of registers it spans.
    pub words: u16,
}

/// Where every signal of `layout` lands under `config`'s starts, in the
/// layout's signal order. Assumes the big-endian register rule of the module
/// docs whatever `layout.byte_order()` says (the backend refuses other
/// layouts).
pub fn register_map(layout: &Layout, config: &ModbusConfig) -> Vec<RegisterEntry> {
    layout
        .signals()
        .iter()
        .map(|s| {
            let start = match s.direction {
                Direction::Output => config.output_start,
                Direction::Input => config.input_start,
            };
            let first = s.offset_bytes / 2;
            let last = (s.offset_bytes + s.kind.size_bytes() - 1) / 2;
            let bit = (s.kind == SignalKind::Bool).then(|| {
                if s.offset_bytes % 2 == 0 {
                    s.bit + 8
                } else {
                    s.bit
                }
            });
            RegisterEntry {
                signal: s.name.clone(),
                kind: s.kind,
                direction: s.direction,
                table: RegisterTable::of(s.direction),
                register: u32::from(start).saturating_add(u32::try_from(first).unwrap_or(u32::MAX)),
                bit,
                words: u16::try_from(last - first + 1).unwrap_or(u16::MAX),
            }
        })
        .collect()
}

/// The register map of `layout` under `config` as a Markdown table, one row
/// per signal: name, type, register table and function, zero-based register,
/// its 1-based reference (40001.../30001...), bit (bools) and register count;
/// preceded by a line giving each area's register range.
pub fn register_map_markdown(layout: &Layout, config: &ModbusConfig) -> String {
    let mut md = String::new();
    let out_regs = layout.output_bytes().div_ceil(2);
    let in_regs = layout.input_bytes().div_ceil(2);
    // Writing to a String cannot fail.
    let _ = writeln!(
        md,
        "Outputs: {out_regs} holding registers from {}; inputs: {in_regs} input registers \
         from {} (big-endian, high word first).\n",
        config.output_start, config.input_start
    );
    md.push_str("| Signal | Type | Table | Register | Ref | Bit | Words |\n");
    md.push_str("|---|---|---|---|---|---|---|\n");
    for e in register_map(layout, config) {
        let bit = e.bit.map(|b| b.to_string()).unwrap_or_default();
        let _ = writeln!(
            md,
            "| `{}` | {} | {} | {} | {} | {} | {} |",
            e.signal,
            e.kind,
            e.table,
            e.register,
            e.table.reference(e.register),
            bit,
            e.words
        );
    }
    md
}

/// One request of a bus cycle, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operation {
    /// Opening the TCP connection.
    Connect,
    /// Writing `count` holding registers from `start` (function 16).
    Write {
        /// First register.
        start: u16,
        /// Number of registers.
        count: u16,
    },
    /// Reading `count` input registers from `start` (function 4).
    Read {
        /// First register.
        start: u16,
        /// Number of registers.
        count: u16,
    },
}

impl fmt::Display for Operation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Operation::Connect => f.write_str("connect"),
            Operation::Write { start, count } => {
                write!(f, "write {count} holding registers from {start} (fn 16)")
            }
            Operation::Read { start, count } => {
                write!(f, "read {count} input registers from {start} (fn 4)")
            }
        }
    }
}

/// Why a Modbus backend could not be built, or why an exchange failed.
///
/// [`ModbusBackend::exchange`](Backend::exchange) reports these as
/// [`DeviceError::Bus`] (with this error's text as detail);
/// [`ModbusBackend::last_error`] keeps the typed value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ModbusError {
    /// The layout is little-endian; Modbus registers are big-endian.
    #[error("the layout is little-endian; a Modbus layout must use ByteOrder::Big")]
    LittleEndian,
    /// A multi-byte signal starts at an odd byte and would straddle registers.
    #[error("signal `{signal}` ({kind}) starts at odd {direction} byte {offset_bytes}")]
    Misaligned {
        /// The signal.
        signal: String,
        /// Its type.
        kind: SignalKind,
        /// Its area.
        direction: Direction,
        /// Its offset.
        offset_bytes: usize,
    },
    /// An area's registers run past address 65535.
    #[error("{direction} area: {registers} registers from {start} run past register 65535")]
    RegisterOverflow {
        /// The area.
        direction: Direction,
        /// Its first register.
        start: u16,
        /// Its number of registers.
        registers: usize,
    },
    /// A duration in the config is zero.
    #[error("modbus config: {what} must be more than zero")]
    ZeroDuration {
        /// The field.
        what: &'static str,
    },
    /// A request (or the connect) got no answer in time.
    #[error("{address}: {operation}: no answer within {after:?}")]
    Timeout {
        /// The server.
        address: SocketAddr,
        /// What was attempted.
        operation: Operation,
        /// The timeout.
        after: Duration,
    },
    /// The connection failed (refused, reset, closed).
    #[error("{address}: {operation}: {detail}")]
    Io {
        /// The server.
        address: SocketAddr,
        /// What was attempted.
        operation: Operation,
        /// The I/O error.
        detail: String,
    },
    /// The server answered with a Modbus exception.
    #[error("{address}: {operation}: exception {code:#04x} ({name})")]
    Exception {
        /// The server.
        address: SocketAddr,
        /// What was attempted.
        operation: Operation,
        /// The exception code (2 = illegal data address, ...).
        code: u8,
        /// Its name.
        name: String,
    },
    /// The reply was not a valid answer to the request (bad header, wrong
    /// transaction id, function or count, undecodable bytes).
    #[error("{address}: {operation}: malformed reply: {detail}")]
    Malformed {
        /// The server.
        address: SocketAddr,
        /// What was attempted.
        operation: Operation,
        /// What was wrong.
        detail: String,
    },
    /// Not connected, and the next connection attempt is not due yet.
    #[error("{address}: not connected, next attempt in {retry_in:?}")]
    Disconnected {
        /// The server.
        address: SocketAddr,
        /// Time until a reconnect is allowed.
        retry_in: Duration,
    },
    /// The inputs are older than `stale_after`: no good read since `age`
    /// (`None`: never), or the read itself took that long.
    #[error(
        "{address}: inputs stale (last good read {}, limit {limit:?})",
        match age { Some(a) => format!("{a:?} ago"), None => "never".to_owned() }
    )]
    Stale {
        /// The server.
        address: SocketAddr,
        /// Age of the last good read, `None` if there was none.
        age: Option<Duration>,
        /// [`ModbusConfig::stale_after`].
        limit: Duration,
    },
}

impl ModbusError {
    /// Whether the connection should be dropped after this error.
    fn drops_connection(&self) -> bool {
        matches!(
            self,
            ModbusError::Timeout { .. } | ModbusError::Io { .. } | ModbusError::Malformed { .. }
        )
    }
}

/// A [`Backend`] talking Modbus TCP to one server, by the module docs'
/// register map rule.
///
/// Blocking: each exchange runs `tokio-modbus`'s synchronous client on a
/// private current-thread runtime, so call it from a plain thread (the bus
/// cycle thread, or `tokio::task::spawn_blocking`), never from inside an
/// async task, where tokio refuses to nest runtimes. One exchange takes at
/// most one [`ModbusConfig::timeout`] per request: one connect plus
/// `ceil(out/123) + ceil(in/125)` requests.
///
/// ```no_run
/// use devices::{cell_layout, ByteOrder, Devices};
/// use devices::modbus::{ModbusBackend, ModbusConfig};
///
/// let layout = cell_layout()?.with_byte_order(ByteOrder::Big);
/// let config = ModbusConfig::new("10.0.0.5:502".parse().unwrap());
/// let mut d = Devices::new(&layout, ModbusBackend::new(&layout, config)?)?;
/// d.foot[0].clamp(&mut d.image, 1000.0)?;
/// d.cycle()?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct ModbusBackend {
    config: ModbusConfig,
    name: String,
    output_bytes: usize,
    input_bytes: usize,
    ctx: Option<Context>,
    last_attempt: Option<Instant>,
    last_good_read: Option<Instant>,
    last_error: Option<ModbusError>,
    words_out: Vec<u16>,
    scratch_in: Vec<u8>,
}

impl fmt::Debug for ModbusBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ModbusBackend")
            .field("config", &self.config)
            .field("connected", &self.ctx.is_some())
            .field("last_error", &self.last_error)
            .finish_non_exhaustive()
    }
}

fn check_registers(direction: Direction, start: u16, bytes: usize) -> Result<(), ModbusError> {
    let registers = bytes.div_ceil(2);
    if usize::from(start) + registers > 65_536 {
        return Err(ModbusError::RegisterOverflow {
            direction,
            start,
            registers,
        });
    }
    Ok(())
}

impl ModbusBackend {
    /// A backend for `layout` on the server `config` names. Checks the
    /// layout (big-endian, multi-byte signals at even offsets, both areas
    /// within the register space) and the durations (non-zero); does not
    /// connect yet (the first exchange does).
    pub fn new(layout: &Layout, config: ModbusConfig) -> Result<Self, ModbusError> {
        if layout.byte_order() != ByteOrder::Big {
            return Err(ModbusError::LittleEndian);
        }
        if let Some(s) = layout
            .signals()
            .iter()
            .find(|s| s.kind != SignalKind::Bool && s.offset_bytes % 2 != 0)
        {
            return Err(ModbusError::Misaligned {
                signal: s.name.clone(),
                kind: s.kind,
                direction: s.direction,
                offset_bytes: s.offset_bytes,
            });
        }
        check_registers(
            Direction::Output,
            config.output_start,
            layout.output_bytes(),
        )?;
        check_registers(Direction::Input, config.input_start, layout.input_bytes())?;
        for (what, d) in [
            ("timeout", config.timeout),
            ("stale_after", config.stale_after),
            ("reconnect_every", config.reconnect_every),
        ] {
            if d.is_zero() {
                return Err(ModbusError::ZeroDuration { what });
            }
        }
        Ok(ModbusBackend {
            name: format!("modbus {} unit {}", config.address, config.unit),
            output_bytes: layout.output_bytes(),
            input_bytes: layout.input_bytes(),
            words_out: Vec::with_capacity(layout.output_bytes().div_ceil(2)),
            scratch_in: vec![0; layout.input_bytes().div_ceil(2) * 2],
            config,
            ctx: None,
            last_attempt: None,
            last_good_read: None,
            last_error: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModbusConfig {
        &self.config
    }

    /// Whether a connection is open (as of the last exchange).
    pub fn is_connected(&self) -> bool {
        self.ctx.is_some()
    }

    /// The typed error of the last failed exchange, cleared by a successful
    /// one.
    pub fn last_error(&self) -> Option<&ModbusError> {
        self.last_error.as_ref()
    }

    /// Age of the inputs of the last successful exchange, `None` before one.
    pub fn input_age(&self) -> Option<Duration> {
        self.last_good_read.map(|t| t.elapsed())
    }

    /// Drops the connection (the next exchange reconnects, subject to
    /// [`ModbusConfig::reconnect_every`]).
    pub fn disconnect(&mut self) {
        self.ctx = None;
    }

    fn stale_or_disconnected(&self, retry_in: Duration) -> ModbusError {
        let age = self.input_age();
        match age {
            Some(a) if a <= self.config.stale_after => ModbusError::Disconnected {
                address: self.config.address,
                retry_in,
            },
            _ => ModbusError::Stale {
                address: self.config.address,
                age,
                limit: self.config.stale_after,
            },
        }
    }

    fn io_error(&self, operation: Operation, e: &io::Error) -> ModbusError {
        let address = self.config.address;
        match e.kind() {
            io::ErrorKind::TimedOut => ModbusError::Timeout {
                address,
                operation,
                after: self.config.timeout,
            },
            io::ErrorKind::InvalidData => ModbusError::Malformed {
                address,
                operation,
                detail: e.to_string(),
            },
            _ => ModbusError::Io {
                address,
                operation,
                detail: e.to_string(),
            },
        }
    }

    fn connect(&mut self) -> Result<(), ModbusError> {
        if let Some(t) = self.last_attempt {
            let since = t.elapsed();
            if since < self.config.reconnect_every {
                return Err(self.stale_or_disconnected(self.config.reconnect_every - since));
            }
        }
        self.last_attempt = Some(Instant::now());
        let ctx = tokio_modbus::client::sync::tcp::connect_slave_with_timeout(
            self.config.address,
            Slave(self.config.unit),
            Some(self.config.timeout),
        )
        .map_err(|e| self.io_error(Operation::Connect, &e))?;
        self.ctx = Some(ctx);
        Ok(())
    }

    /// One request on the open connection, its reply checked against it.
    fn call(&mut self, operation: Operation, request: Request<'_>) -> Result<(), ModbusError> {
        let address = self.config.address;
        let Some(ctx) = self.ctx.as_mut() else {
            return Err(ModbusError::Disconnected {
                address,
                retry_in: Duration::ZERO,
            });
        };
        let malformed = |detail: String| ModbusError::Malformed {
            address,
            operation,
            detail,
        };
        let response = match ctx.call(request) {
            Ok(Ok(r)) => r,
            Ok(Err(code)) => {
                return Err(ModbusError::Exception {
                    address,
                    operation,
                    code: u8::from(code),
                    name: code.to_string(),
                });
            }
            Err(tokio_modbus::Error::Transport(e)) => return Err(self.io_error(operation, &e)),
            Err(tokio_modbus::Error::Protocol(e)) => return Err(malformed(e.to_string())),
        };
        match (operation, response) {
            (Operation::Write { start, count }, Response::WriteMultipleRegisters(a, n))
                if a == start && n == count =>
            {
                Ok(())
            }
            (Operation::Read { start, count }, Response::ReadInputRegisters(words))
                if words.len() == usize::from(count) =>
            {
                let from = usize::from(start - self.config.input_start) * 2;
                let dst = self
                    .scratch_in
                    .get_mut(from..from + words.len() * 2)
                    .ok_or_else(|| malformed("reply outside the input area".to_owned()))?;
                for (pair, w) in dst.chunks_exact_mut(2).zip(&words) {
                    pair.copy_from_slice(&w.to_be_bytes());
                }
                Ok(())
            }
            (_, other) => Err(malformed(format!("unexpected response {other:?}"))),
        }
    }

    fn cycle(&mut self, outputs: &[u8]) -> Result<(), ModbusError> {
        if self.ctx.is_none() {
            self.connect()?;
        }
        self.words_out.clear();
        self.words_out.extend(outputs.chunks(2).map(|c| {
            u16::from_be_bytes([
                c.first().copied().unwrap_or(0),
                c.get(1).copied().unwrap_or(0),
            ])
        }));
        let words = std::mem::take(&mut self.words_out);
        let result = self.write_all(&words);
        self.words_out = words;
        result?;

        let read_started = Instant::now();
        let registers = self.input_bytes.div_ceil(2);
        let mut done = 0usize;
        while done < registers {
            let count = (registers - done).min(usize::from(MAX_READ_REGISTERS));
            // In range: checked against 65536 in `new`.
            let start = self.config.input_start + done as u16;
            let op = Operation::Read {
                start,
                count: count as u16,
            };
            self.call(op, Request::ReadInputRegisters(start, count as u16))?;
            done += count;
        }
        if read_started.elapsed() > self.config.stale_after {
            return Err(ModbusError::Stale {
                address: self.config.address,
                age: Some(read_started.elapsed()),
                limit: self.config.stale_after,
            });
        }
        self.last_good_read = Some(read_started);
        Ok(())
    }

    fn write_all(&mut self, words: &[u16]) -> Result<(), ModbusError> {
        let mut start = self.config.output_start;
        for chunk in words.chunks(usize::from(MAX_WRITE_REGISTERS)) {
            let count = chunk.len() as u16;
            self.call(
                Operation::Write { start, count },
                Request::WriteMultipleRegisters(start, Cow::Borrowed(chunk)),
            )?;
            start = start.wrapping_add(count);
        }
        Ok(())
    }
}

impl Backend for ModbusBackend {
    fn exchange(&mut self, outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
        for (direction, expected, actual) in [
            (Direction::Output, self.output_bytes, outputs.len()),
            (Direction::Input, self.input_bytes, inputs.len()),
        ] {
            if expected != actual {
                return Err(DeviceError::AreaSize {
                    backend: self.name.clone(),
                    direction,
                    expected,
                    actual,
                });
            }
        }
        match self.cycle(outputs) {
            Ok(()) => {
                if let Some(src) = self.scratch_in.get(..inputs.len()) {
                    inputs.copy_from_slice(src);
                }
                self.last_error = None;
                Ok(())
            }
            Err(e) => {
                if e.drops_connection() {
                    self.ctx = None;
                }
                let err = DeviceError::Bus {
                    backend: self.name.clone(),
                    detail: e.to_string(),
                };
                self.last_error = Some(e);
                Err(err)
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}
