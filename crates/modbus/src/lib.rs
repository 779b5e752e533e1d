//! The Tandem cell's Modbus TCP bus backend: the process image of the
//! `devices` crate exchanged with one Modbus
//! server (a PLC, a bus coupler, a gateway), either as one block of holding
//! and input registers (the block rule, below) or signal by signal through
//! the coils, discrete inputs, holding and input registers a per-signal map
//! names, with raw types and scaling ([`map`]).
//!
//! This module owns the block rule ([`register_map`],
//! [`register_map_markdown`]), the connection settings ([`ModbusConfig`]), the
//! backend ([`ModbusBackend`], over `tokio-modbus`'s synchronous TCP client)
//! and its typed errors ([`ModbusError`]); [`map`] owns the per-signal map. It
//! does not own signal names or meanings ([`devices::device`]) nor the image
//! ([`devices::process_image`]); the simulated devices' server that stands for
//! it in the digital twin is `devices_sim::modbus`'s. [`map`] and the block
//! rule are sans-IO; only [`ModbusBackend`] opens a socket.
//!
//! # Register map rule (the block rule, when the config has no `map`)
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
//! use devices_modbus::{register_map, ModbusConfig};
//!
//! let layout = cell_layout()?.with_byte_order(ByteOrder::Big);
//! let config = ModbusConfig::new("127.0.0.1:502".parse().unwrap());
//! let map = register_map(&layout, &config);
//! let force = map.iter().find(|e| e.signal == "foot1.force_set_n").unwrap();
//! assert_eq!((force.register, force.words), (2, 2));
//! # Ok::<(), devices::LayoutError>(())
//! ```

pub mod map;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;
use std::fmt::Write as _;
use std::io;
use std::net::SocketAddr;
use std::ops::RangeInclusive;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tokio_modbus::client::sync::{Client as _, Context};
use tokio_modbus::{Request, Response, Slave};

use devices::backend::{Backend, check_area_sizes};
use devices::{ByteOrder, DeviceError, Direction, Layout, ProcessImage, SignalKind};
use map::{RegisterMap, SignalMap, Tables};

/// Most registers one write multiple registers request (function 16) may carry.
pub const MAX_WRITE_REGISTERS: u16 = 123;
/// Most registers one read input registers request (function 4) may ask for.
pub const MAX_READ_REGISTERS: u16 = 125;

/// The range of [`ModbusConfig::timeout`] (ms): a Modbus TCP request on
/// the cell's network answers in a few milliseconds; below 10 ms a busy PLC
/// fails requests it would answer, above 10 s one poll could stall the hole
/// cycle that long.
pub const TIMEOUT_MS: RangeInclusive<u64> = 10..=10_000;

/// The range of [`ModbusConfig::stale_after`] (ms): a read takes up to its
/// timeout, so below 10 ms every read would count as stale; above 10 s the
/// cell would act on inputs that old.
pub const STALE_AFTER_MS: RangeInclusive<u64> = 10..=10_000;

/// The range of [`ModbusConfig::reconnect_every`] (ms): at least 10 ms
/// between connection attempts (no busy loop against a PLC that is down),
/// at most a minute (a PLC that is back is found within that).
pub const RECONNECT_EVERY_MS: RangeInclusive<u64> = 10..=60_000;

/// Where one Modbus server is and how the image maps onto its registers.
///
/// Deserialisable from a cell config file; durations there are integer
/// milliseconds, and everything but `address` has a default:
///
/// ```
/// use devices_modbus::ModbusConfig;
///
/// let c: ModbusConfig =
///     serde_json::from_str(r#"{ "address": "10.0.0.5:502", "input_start": 100 }"#)?;
/// assert_eq!((c.unit, c.output_start, c.input_start), (1, 0, 100));
/// assert_eq!(c.timeout.as_millis(), 100);
/// # Ok::<(), serde_json::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Timeout of the connect and of each request (default 100 ms; within
    /// [`TIMEOUT_MS`]).
    #[serde(default = "default_timeout", with = "millis")]
    pub timeout: Duration,
    /// Age after which the inputs count as stale (default 500 ms; within
    /// [`STALE_AFTER_MS`]).
    #[serde(default = "default_stale_after", with = "millis")]
    pub stale_after: Duration,
    /// Least time between two connection attempts (default 250 ms; within
    /// [`RECONNECT_EVERY_MS`]).
    #[serde(default = "default_reconnect_every", with = "millis")]
    pub reconnect_every: Duration,
    /// The per-signal register map ([`map`]), keyed by signal name. Empty
    /// (the default): the whole image as one block of registers by the
    /// module docs' rule, from `output_start` and `input_start`. Not empty:
    /// every signal where it names, and the two starts are not used.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub map: BTreeMap<String, SignalMap>,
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
            map: BTreeMap::new(),
        }
    }
}

/// One of a Modbus server's four tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegisterTable {
    /// Coils (0xxxx): single bits, written with function 15, read with 1.
    Coil,
    /// Discrete inputs (1xxxx): single bits, read with function 2.
    DiscreteInput,
    /// Holding registers (4xxxx), written with function 16, read with 3.
    /// The outputs of the block rule.
    Holding,
    /// Input registers (3xxxx), read with function 4. The inputs of the
    /// block rule.
    Input,
}

impl RegisterTable {
    /// The table a signal of `direction` maps to under the block rule.
    pub fn of(direction: Direction) -> Self {
        match direction {
            Direction::Output => RegisterTable::Holding,
            Direction::Input => RegisterTable::Input,
        }
    }

    /// The traditional 1-based reference of address `register` (1 +
    /// address for coils, 10001 + for discrete inputs, 30001 + for input
    /// registers, 40001 + for holding registers).
    pub fn reference(self, register: u32) -> u32 {
        match self {
            RegisterTable::Coil => 1 + register,
            RegisterTable::DiscreteInput => 10_001 + register,
            RegisterTable::Holding => 40_001 + register,
            RegisterTable::Input => 30_001 + register,
        }
    }

    /// The table's name in a cell config (`coil`, `discrete_input`,
    /// `holding`, `input`).
    pub fn config_name(self) -> &'static str {
        match self {
            RegisterTable::Coil => "coil",
            RegisterTable::DiscreteInput => "discrete_input",
            RegisterTable::Holding => "holding",
            RegisterTable::Input => "input",
        }
    }

    /// The table's items in the plural, for messages.
    fn plural(self) -> &'static str {
        match self {
            RegisterTable::Coil => "coils",
            RegisterTable::DiscreteInput => "discrete inputs",
            RegisterTable::Holding => "holding registers",
            RegisterTable::Input => "input registers",
        }
    }
}

impl fmt::Display for RegisterTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RegisterTable::Coil => "coil",
            RegisterTable::DiscreteInput => "discrete input",
            RegisterTable::Holding => "holding",
            RegisterTable::Input => "input",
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
            "| `{}` | {} | {} (fn {}) | {} | {} | {} | {} |",
            e.signal,
            e.kind,
            e.table,
            map::function(e.table, e.direction),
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
    /// Writing `count` coils (function 15) or holding registers (16) from
    /// `start`.
    Write {
        /// The table.
        table: RegisterTable,
        /// First address.
        start: u16,
        /// Number of registers or coils.
        count: u16,
    },
    /// Reading `count` items of `table` from `start` (functions 1 to 4).
    Read {
        /// The table.
        table: RegisterTable,
        /// First address.
        start: u16,
        /// Number of registers or bits.
        count: u16,
    },
}

impl fmt::Display for Operation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Operation::Connect => f.write_str("connect"),
            Operation::Write {
                table,
                start,
                count,
            } => write!(
                f,
                "write {count} {} from {start} (fn {})",
                table.plural(),
                map::function(table, Direction::Output)
            ),
            Operation::Read {
                table,
                start,
                count,
            } => write!(
                f,
                "read {count} {} from {start} (fn {})",
                table.plural(),
                map::function(table, Direction::Input)
            ),
        }
    }
}

/// Why a Modbus backend could not be built, or why an exchange failed.
///
/// [`ModbusBackend::exchange`](Backend::exchange) reports these as
/// [`DeviceError::Bus`] with this error as its source;
/// [`ModbusBackend::last_error`] keeps it too.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModbusError {
    /// The per-signal register map is refused, or a value did not fit it.
    #[error(transparent)]
    Map(#[from] map::MapError),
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
    /// A duration in the config is out of its range ([`TIMEOUT_MS`],
    /// [`STALE_AFTER_MS`], [`RECONNECT_EVERY_MS`]).
    #[error("modbus config: {what} = {} ms is outside {}..={} ms", ms(*value), range.start(), range.end())]
    DurationOutOfRange {
        /// The field.
        what: &'static str,
        /// Its value.
        value: Duration,
        /// Its range (ms).
        range: RangeInclusive<u64>,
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
/// register map rule, or by the per-signal [`map`] the config gives.
///
/// Blocking: each exchange runs `tokio-modbus`'s synchronous client on a
/// private current-thread runtime, so call it from a plain thread (the bus
/// cycle thread, or `tokio::task::spawn_blocking`), never from inside an
/// async task, where tokio refuses to nest runtimes. One exchange takes at
/// most one [`ModbusConfig::timeout`] per request: one connect plus one
/// request per run (block rule: `ceil(out/123) + ceil(in/125)`).
///
/// ```no_run
/// use devices::{cell_layout, ByteOrder, Devices};
/// use devices_modbus::{ModbusBackend, ModbusConfig};
///
/// let layout = cell_layout()?.with_byte_order(ByteOrder::Big);
/// let config = ModbusConfig::new("10.0.0.5:502".parse().unwrap());
/// let mut d = Devices::new(&layout, ModbusBackend::new(&layout, config)?)?;
/// d.foot[0].clamp(&mut d.image, 1000.0)?;
/// d.cycle()?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct ModbusBackend {
    link: Link,
    name: String,
    output_bytes: usize,
    input_bytes: usize,
    mapping: Mapping,
    last_good_read: Option<Instant>,
    last_error: Option<ModbusError>,
    scratch_in: Vec<u8>,
}

/// How the image lands in the server's tables.
enum Mapping {
    /// The block rule: the areas as consecutive registers.
    Block {
        /// The output area as registers, reused every cycle.
        words_out: Vec<u16>,
    },
    /// A per-signal map, converted through an image of the layout.
    Signals(Box<SignalsState>),
}

/// The per-signal map's state.
struct SignalsState {
    map: RegisterMap,
    image: ProcessImage,
    tables: Tables,
}

/// The connection to the server.
struct Link {
    config: ModbusConfig,
    ctx: Option<Context>,
    last_attempt: Option<Instant>,
}

impl fmt::Debug for ModbusBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ModbusBackend")
            .field("config", &self.link.config)
            .field("connected", &self.link.ctx.is_some())
            .field("last_error", &self.last_error)
            .finish_non_exhaustive()
    }
}

/// The number of registers of an area of `bytes` starting at `start`, if it
/// fits below register 65536.
fn area_registers(direction: Direction, start: u16, bytes: usize) -> Result<u16, ModbusError> {
    let registers = bytes.div_ceil(2);
    let overflow = ModbusError::RegisterOverflow {
        direction,
        start,
        registers,
    };
    if usize::from(start) + registers > 65_536 {
        return Err(overflow);
    }
    // At most 65536 - start, so at most 65536; 65536 only with start 0 and
    // a 128 KiB area, which `Layout` does not allow.
    u16::try_from(registers).map_err(|_| overflow)
}

/// Checks `layout` against the block rule under `config`'s starts
/// (big-endian, multi-byte signals at even offsets, both areas below
/// register 65536) and returns how many holding registers the output area
/// takes and how many input registers the input area takes: what a server
/// standing for the block serves.
///
/// ```
/// use devices::{cell_layout, ByteOrder};
/// use devices_modbus::{block_registers, ModbusConfig, ModbusError};
///
/// let layout = cell_layout()?;
/// let config = ModbusConfig::new("127.0.0.1:502".parse().unwrap());
/// assert_eq!(block_registers(&layout, &config), Err(ModbusError::LittleEndian));
/// let layout = layout.with_byte_order(ByteOrder::Big);
/// assert_eq!(block_registers(&layout, &config), Ok((46, 78)));
/// # Ok::<(), devices::LayoutError>(())
/// ```
pub fn block_registers(layout: &Layout, config: &ModbusConfig) -> Result<(u16, u16), ModbusError> {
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
    Ok((
        area_registers(
            Direction::Output,
            config.output_start,
            layout.output_bytes(),
        )?,
        area_registers(Direction::Input, config.input_start, layout.input_bytes())?,
    ))
}

/// A duration in whole milliseconds, saturating.
fn ms(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

impl ModbusConfig {
    /// Checks each duration against its range; the first out of it, with
    /// its field's name.
    ///
    /// # Errors
    /// [`ModbusError::DurationOutOfRange`].
    pub fn check_durations(&self) -> Result<(), ModbusError> {
        for (what, value, range) in [
            ("timeout", self.timeout, TIMEOUT_MS),
            ("stale_after", self.stale_after, STALE_AFTER_MS),
            ("reconnect_every", self.reconnect_every, RECONNECT_EVERY_MS),
        ] {
            if !range.contains(&ms(value)) {
                return Err(ModbusError::DurationOutOfRange { what, value, range });
            }
        }
        Ok(())
    }
}

impl ModbusBackend {
    /// A backend for `layout` on the server `config` names. Checks the
    /// durations ([`ModbusConfig::check_durations`]) and either the per-signal map ([`map`]'s rules)
    /// or, without one, the layout against the block rule (big-endian,
    /// multi-byte signals at even offsets, both areas within the register
    /// space); does not connect yet (the first exchange does).
    pub fn new(layout: &Layout, config: ModbusConfig) -> Result<Self, ModbusError> {
        config.check_durations()?;
        let mapping = if config.map.is_empty() {
            block_registers(layout, &config)?;
            Mapping::Block {
                words_out: Vec::with_capacity(layout.output_bytes().div_ceil(2)),
            }
        } else {
            Mapping::Signals(Box::new(SignalsState {
                map: RegisterMap::new(layout, &config.map)?,
                image: ProcessImage::new(layout),
                tables: Tables::default(),
            }))
        };
        Ok(ModbusBackend {
            name: format!("modbus {} unit {}", config.address, config.unit),
            output_bytes: layout.output_bytes(),
            input_bytes: layout.input_bytes(),
            scratch_in: vec![0; layout.input_bytes().div_ceil(2) * 2],
            mapping,
            link: Link {
                config,
                ctx: None,
                last_attempt: None,
            },
            last_good_read: None,
            last_error: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModbusConfig {
        &self.link.config
    }

    /// The per-signal map in use, `None` under the block rule.
    pub fn register_map(&self) -> Option<&RegisterMap> {
        match &self.mapping {
            Mapping::Signals(s) => Some(&s.map),
            Mapping::Block { .. } => None,
        }
    }

    /// Whether a connection is open (as of the last exchange).
    pub fn is_connected(&self) -> bool {
        self.link.ctx.is_some()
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
        self.link.ctx = None;
    }

    fn stale(&self, age: Option<Duration>) -> ModbusError {
        ModbusError::Stale {
            address: self.link.config.address,
            age,
            limit: self.link.config.stale_after,
        }
    }

    fn cycle(&mut self, outputs: &[u8]) -> Result<(), ModbusError> {
        if self.link.ctx.is_none() {
            if let Err(retry_in) = self.link.connect_due() {
                return Err(match self.input_age() {
                    Some(a) if a <= self.link.config.stale_after => ModbusError::Disconnected {
                        address: self.link.config.address,
                        retry_in,
                    },
                    age => self.stale(age),
                });
            }
            self.link.connect()?;
        }
        let read_started = match &mut self.mapping {
            Mapping::Block { words_out } => {
                block_cycle(&mut self.link, words_out, outputs, &mut self.scratch_in)?
            }
            Mapping::Signals(s) => {
                let started = signals_cycle(&mut self.link, s, outputs)?;
                if let Some(dst) = self.scratch_in.get_mut(..s.image.inputs().len()) {
                    dst.copy_from_slice(s.image.inputs());
                }
                started
            }
        };
        if read_started.elapsed() > self.link.config.stale_after {
            return Err(self.stale(Some(read_started.elapsed())));
        }
        self.last_good_read = Some(read_started);
        Ok(())
    }
}

/// One cycle under the block rule: writes the output area, reads the input
/// area into `scratch_in`; returns when the reads started.
fn block_cycle(
    link: &mut Link,
    words_out: &mut Vec<u16>,
    outputs: &[u8],
    scratch_in: &mut [u8],
) -> Result<Instant, ModbusError> {
    words_out.clear();
    words_out.extend(outputs.chunks(2).map(|c| {
        u16::from_be_bytes([
            c.first().copied().unwrap_or(0),
            c.get(1).copied().unwrap_or(0),
        ])
    }));
    let mut start = link.config.output_start;
    for chunk in words_out.chunks(usize::from(MAX_WRITE_REGISTERS)) {
        let count = chunk.len() as u16;
        link.write_registers(start, chunk)?;
        start = start.wrapping_add(count);
    }

    let read_started = Instant::now();
    let input_start = link.config.input_start;
    let registers = scratch_in.len() / 2;
    let mut done = 0usize;
    while done < registers {
        let count = (registers - done).min(usize::from(MAX_READ_REGISTERS));
        // In range: checked against 65536 in `new`.
        let start = input_start + done as u16;
        let words = link.read_registers(RegisterTable::Input, start, count as u16)?;
        let from = done * 2;
        if let Some(dst) = scratch_in.get_mut(from..from + words.len() * 2) {
            for (pair, w) in dst.chunks_exact_mut(2).zip(&words) {
                pair.copy_from_slice(&w.to_be_bytes());
            }
        }
        done += count;
    }
    Ok(read_started)
}

/// One cycle under a per-signal map: encodes and writes the outputs, reads
/// every input run and decodes it into `image`; returns when the reads
/// started.
fn signals_cycle(
    link: &mut Link,
    state: &mut SignalsState,
    outputs: &[u8],
) -> Result<Instant, ModbusError> {
    let SignalsState { map, image, tables } = state;
    *tables = Tables::default();
    image.outputs_mut().copy_from_slice(outputs);
    map.encode(Direction::Output, image, tables)?;
    for run in map.writes() {
        match run.table {
            RegisterTable::Coil => {
                let bits = tables.bits(run.table, run.start, run.count);
                link.write_coils(run.start, &bits)?;
            }
            _ => {
                let words = tables.words(run.table, run.start, run.count);
                link.write_registers(run.start, &words)?;
            }
        }
    }
    let read_started = Instant::now();
    for run in map.reads() {
        match run.table {
            RegisterTable::Coil | RegisterTable::DiscreteInput => {
                let bits = link.read_bits(run.table, run.start, run.count)?;
                if let Some(t) = tables.bits_mut(run.table) {
                    t.extend((run.start..).zip(bits));
                }
            }
            RegisterTable::Holding | RegisterTable::Input => {
                let words = link.read_registers(run.table, run.start, run.count)?;
                if let Some(t) = tables.words_mut(run.table) {
                    t.extend((run.start..).zip(words));
                }
            }
        }
    }
    map.decode(Direction::Input, tables, image)?;
    Ok(read_started)
}

impl Link {
    /// `Err(time until due)` if the last connection attempt was less than
    /// `reconnect_every` ago.
    fn connect_due(&self) -> Result<(), Duration> {
        match self.last_attempt {
            Some(t) if t.elapsed() < self.config.reconnect_every => {
                Err(self.config.reconnect_every - t.elapsed().min(self.config.reconnect_every))
            }
            _ => Ok(()),
        }
    }

    fn connect(&mut self) -> Result<(), ModbusError> {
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

    fn malformed(&self, operation: Operation, detail: String) -> ModbusError {
        ModbusError::Malformed {
            address: self.config.address,
            operation,
            detail,
        }
    }

    /// One request on the open connection; its exception or transport error
    /// typed.
    fn call(
        &mut self,
        operation: Operation,
        request: Request<'_>,
    ) -> Result<Response, ModbusError> {
        let address = self.config.address;
        let Some(ctx) = self.ctx.as_mut() else {
            return Err(ModbusError::Disconnected {
                address,
                retry_in: Duration::ZERO,
            });
        };
        match ctx.call(request) {
            Ok(Ok(r)) => Ok(r),
            Ok(Err(code)) => Err(ModbusError::Exception {
                address,
                operation,
                code: u8::from(code),
                name: code.to_string(),
            }),
            Err(tokio_modbus::Error::Transport(e)) => Err(self.io_error(operation, &e)),
            Err(tokio_modbus::Error::Protocol(e)) => Err(self.malformed(operation, e.to_string())),
        }
    }

    fn write_registers(&mut self, start: u16, words: &[u16]) -> Result<(), ModbusError> {
        let count = words.len() as u16;
        let op = Operation::Write {
            table: RegisterTable::Holding,
            start,
            count,
        };
        match self.call(
            op,
            Request::WriteMultipleRegisters(start, Cow::Borrowed(words)),
        )? {
            Response::WriteMultipleRegisters(a, n) if a == start && n == count => Ok(()),
            other => Err(self.malformed(op, format!("unexpected response {other:?}"))),
        }
    }

    fn write_coils(&mut self, start: u16, bits: &[bool]) -> Result<(), ModbusError> {
        let count = bits.len() as u16;
        let op = Operation::Write {
            table: RegisterTable::Coil,
            start,
            count,
        };
        match self.call(op, Request::WriteMultipleCoils(start, Cow::Borrowed(bits)))? {
            Response::WriteMultipleCoils(a, n) if a == start && n == count => Ok(()),
            other => Err(self.malformed(op, format!("unexpected response {other:?}"))),
        }
    }

    fn read_registers(
        &mut self,
        table: RegisterTable,
        start: u16,
        count: u16,
    ) -> Result<Vec<u16>, ModbusError> {
        let op = Operation::Read {
            table,
            start,
            count,
        };
        let request = match table {
            RegisterTable::Holding => Request::ReadHoldingRegisters(start, count),
            _ => Request::ReadInputRegisters(start, count),
        };
        match (table, self.call(op, request)?) {
            (RegisterTable::Holding, Response::ReadHoldingRegisters(w))
            | (RegisterTable::Input, Response::ReadInputRegisters(w))
                if w.len() == usize::from(count) =>
            {
                Ok(w)
            }
            (_, other) => Err(self.malformed(op, format!("unexpected response {other:?}"))),
        }
    }

    fn read_bits(
        &mut self,
        table: RegisterTable,
        start: u16,
        count: u16,
    ) -> Result<Vec<bool>, ModbusError> {
        let op = Operation::Read {
            table,
            start,
            count,
        };
        let request = match table {
            RegisterTable::Coil => Request::ReadCoils(start, count),
            _ => Request::ReadDiscreteInputs(start, count),
        };
        // Bits come in whole bytes: up to 7 padding bits past `count`.
        let n = usize::from(count);
        match (table, self.call(op, request)?) {
            (RegisterTable::Coil, Response::ReadCoils(mut b))
            | (RegisterTable::DiscreteInput, Response::ReadDiscreteInputs(mut b))
                if b.len() >= n && b.len() < n + 8 =>
            {
                b.truncate(n);
                Ok(b)
            }
            (_, other) => Err(self.malformed(op, format!("unexpected response {other:?}"))),
        }
    }
}

impl Backend for ModbusBackend {
    fn exchange(&mut self, outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
        let sizes = (self.output_bytes, self.input_bytes);
        check_area_sizes(&self.name, sizes, outputs, inputs)?;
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
                    self.link.ctx = None;
                }
                let err = DeviceError::bus(self.name.clone(), e.clone());
                self.last_error = Some(e);
                Err(err)
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn durations_out_of_their_ranges_are_refused_by_name() {
        let layout = devices::cell_layout()
            .unwrap()
            .with_byte_order(devices::ByteOrder::Big);
        let ok = ModbusConfig::new("127.0.0.1:502".parse().unwrap());
        assert!(ok.check_durations().is_ok());
        for (config, field) in [
            (
                ModbusConfig {
                    timeout: Duration::ZERO,
                    ..ok.clone()
                },
                "timeout",
            ),
            (
                ModbusConfig {
                    stale_after: Duration::from_millis(u64::MAX),
                    ..ok.clone()
                },
                "stale_after",
            ),
            (
                ModbusConfig {
                    reconnect_every: Duration::from_millis(9),
                    ..ok.clone()
                },
                "reconnect_every",
            ),
        ] {
            match ModbusBackend::new(&layout, config) {
                Err(ModbusError::DurationOutOfRange { what, .. }) => assert_eq!(what, field),
                Err(e) => panic!("{field}: {e}"),
                Ok(_) => panic!("{field}: accepted"),
            }
        }
    }

    #[test]
    fn an_odd_area_takes_a_padded_register_and_an_area_past_65535_is_refused() {
        assert_eq!(area_registers(Direction::Output, 0, 3).unwrap(), 2);
        assert_eq!(area_registers(Direction::Input, 65_534, 4).unwrap(), 2);
        assert!(matches!(
            area_registers(Direction::Input, 65_535, 4),
            Err(ModbusError::RegisterOverflow {
                direction: Direction::Input,
                start: 65_535,
                registers: 2
            })
        ));
    }
}
