//! The Tandem cell's EtherCAT bus backend over
//! [ethercrab](https://docs.rs/ethercrab): the process image of the `devices`
//! crate exchanged as the process data image (PDI) of an EtherCAT segment, by
//! a cyclic task on its own thread.
//!
//! This crate owns the backend ([`EthercatBackend`]), its configuration
//! ([`EthercatConfig`], [`SubDeviceMap`], [`PdiRange`]), its typed errors
//! ([`EthercatError`], [`ExchangeError`]), the application-layer state names
//! ([`AlState`]), the frame codec ([`frame`], sans-IO) and a simulated segment
//! to run the backend without hardware ([`sim`]). It does not own signal
//! names or meanings ([`devices::device`]) nor the image
//! ([`devices::process_image`]); it copies configured byte ranges between the
//! image and the PDI and reports bus faults. The binary pulls it in with its
//! cargo feature `ethercat` only.
//!
//! The simulated segment is bus-level test infrastructure, not the cell's
//! twin: it plays EtherCAT SubDevices (ESC registers, SII EEPROMs, working
//! counters, state machine, faults) and knows nothing of the cell's devices.
//! It stays here, next to the backend it tests, because it is the backend's
//! only wire without hardware ([`EthercatBackend::simulated`]) and this
//! crate's tests, examples and jitter benchmark run on it; elsewhere, the
//! backend would need a wire trait and its tests a dev-dependency cycle.
//!
//! # Bring-up
//!
//! [`EthercatBackend::open`] (a real NIC, through ethercrab's raw socket) and
//! [`EthercatBackend::simulated`] (a [`sim::SimSegment`]) check the config
//! against the layout, then bring the segment up on the bus thread:
//!
//! 1. discover the SubDevices, give them station addresses, read their SII
//!    EEPROMs and request PRE-OP (ethercrab's `init`);
//! 2. check the count and each position's name, vendor and product against
//!    [`EthercatConfig::subdevices`], and that each SubDevice is in PRE-OP;
//! 3. configure the sync managers and FMMUs, check each SubDevice's PDI is
//!    long enough for its mapped ranges, request SAFE-OP and check each
//!    SubDevice reached it;
//! 4. request OP and run process-data cycles until every SubDevice reports
//!    OP (at most [`EthercatConfig::state_timeout`]).
//!
//! A SubDevice that does not reach a state fails the constructor with
//! [`EthercatError::StateTransition`], naming its position, its name, the
//! state it is in and its AL status code. The whole bring-up is bounded by
//! [`EthercatConfig::bring_up_timeout`]. [`EthercatBackend::subdevices`]
//! reports what was found.
//!
//! # The cycle
//!
//! Once in OP, the bus thread runs one process-data exchange (ethercrab's
//! `tx_rx`: one LRW over the whole PDI plus an AL status read per SubDevice)
//! every [`EthercatConfig::cycle`] (1 ms by default), on absolute deadlines;
//! a late cycle is counted as an overrun and the schedule restarts from now.
//! Every cycle checks the working counter against the value the mapped PDI
//! implies (+1 per SubDevice with inputs, +2 per SubDevice with outputs) and
//! that every SubDevice still reports OP.
//!
//! [`Backend::exchange`] hands the outputs to the cycle and waits for the
//! first cycle that carried them, then returns its inputs. It returns an
//! error for:
//!
//! - a fault in any cycle since the previous exchange: a wrong working
//!   counter ([`EthercatError::WorkingCounter`], with the cycle number and
//!   the expected and actual counts), a SubDevice no longer in OP or no
//!   longer answering ([`EthercatError::NotOperational`], naming it, with
//!   the working counter), a frame that did not come back within
//!   [`EthercatConfig::pdu_timeout`] ([`EthercatError::CycleFailed`]);
//! - no cycle completed within [`EthercatConfig::stale_cycles`] cycle
//!   periods ([`EthercatError::Stale`]): old inputs are never returned as
//!   new ones;
//! - the bus thread stopped ([`EthercatError::Stopped`]).
//!
//! So one exchange blocks at most `stale_cycles × cycle` (10 ms with the
//! defaults). The typed error of the last failed exchange is kept in
//! [`EthercatBackend::last_error`]. Dropping the backend stops the cycle and
//! takes the segment back through SAFE-OP and PRE-OP to INIT.
//!
//! ```
//! use devices::{cell_layout, Devices, RobotId};
//! use devices_ethercat::{EthercatBackend, EthercatConfig, PdiRange, SubDeviceMap};
//! use devices_ethercat::sim::{SimSegment, SimSubDevice};
//!
//! let layout = cell_layout()?;
//! // One SubDevice carrying robot 1's pressure foot: 8 output and 12 input bytes.
//! let segment = SimSegment::new([SimSubDevice::new("TANDEM-FOOT", 0x0000_0e5a, 0x0001, 8, 12)])?;
//! let foot_out = layout.signal("foot1.clamp").map_or(0, |s| s.offset_bytes);
//! let foot_in = layout.signal("foot1.clamped").map_or(0, |s| s.offset_bytes);
//! let config = EthercatConfig {
//!     subdevices: vec![SubDeviceMap {
//!         outputs: vec![PdiRange { pdi_offset: 0, image_offset: foot_out, len: 8 }],
//!         inputs: vec![PdiRange { pdi_offset: 0, image_offset: foot_in, len: 12 }],
//!         ..SubDeviceMap::new(0, "TANDEM-FOOT", 0x0000_0e5a, 0x0001)
//!     }],
//!     // Lets a busy host pause the bus thread without the exchange
//!     // calling the inputs stale.
//!     stale_cycles: 1000,
//!     ..EthercatConfig::new("sim")
//! };
//! let bus = EthercatBackend::simulated(&layout, config, segment.clone())?;
//! let mut d = Devices::new(&layout, bus)?;
//! d.foot[RobotId::One.index()].clamp(&mut d.image, 1000.0)?;
//! d.cycle()?;
//! // The clamp bit and the force setpoint reached the SubDevice's outputs.
//! let out = segment.outputs(0)?;
//! assert_eq!(out[0] & 1, 1);
//! assert_eq!(f32::from_le_bytes([out[4], out[5], out[6], out[7]]), 1000.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`Backend::exchange`]: devices::Backend::exchange

mod backend;
mod config;
mod esc;
pub mod frame;
pub mod sim;
mod timing;

use std::fmt;
use std::time::Duration;

use devices::Direction;

pub use backend::{BusStats, EthercatBackend, MAX_PDI_BYTES, MAX_SUBDEVICES, SubDeviceInfo};
pub use config::{EthercatConfig, PdiRange, SubDeviceMap};
pub use timing::{CycleTiming, TimingSummary};

/// An EtherCAT application-layer (AL) state, as a SubDevice reports it in
/// its AL status register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AlState {
    /// INIT: no mailbox, no process data.
    Init,
    /// PRE-OP: mailbox, no process data.
    PreOp,
    /// BOOT: firmware update.
    Bootstrap,
    /// SAFE-OP: inputs exchanged, outputs held in their safe state.
    SafeOp,
    /// OP: inputs and outputs exchanged.
    Op,
    /// Any other value of the state bits (0 reads as this, e.g. from a
    /// SubDevice that did not answer).
    Other(u8),
}

impl AlState {
    /// The state from the low four bits of an AL status or control byte.
    pub fn from_bits(bits: u8) -> AlState {
        match bits & 0x0F {
            0x01 => AlState::Init,
            0x02 => AlState::PreOp,
            0x03 => AlState::Bootstrap,
            0x04 => AlState::SafeOp,
            0x08 => AlState::Op,
            other => AlState::Other(other),
        }
    }

    /// The state's code in the AL control and status registers.
    pub fn bits(self) -> u8 {
        match self {
            AlState::Init => 0x01,
            AlState::PreOp => 0x02,
            AlState::Bootstrap => 0x03,
            AlState::SafeOp => 0x04,
            AlState::Op => 0x08,
            AlState::Other(bits) => bits & 0x0F,
        }
    }

    fn from_ethercrab(state: ethercrab::SubDeviceState) -> AlState {
        use ethercrab::SubDeviceState as S;
        match state {
            S::None => AlState::Other(0),
            S::Init => AlState::Init,
            S::PreOp => AlState::PreOp,
            S::Bootstrap => AlState::Bootstrap,
            S::SafeOp => AlState::SafeOp,
            S::Op => AlState::Op,
            S::Other(bits) => AlState::Other(bits),
        }
    }
}

impl fmt::Display for AlState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AlState::Init => f.write_str("INIT"),
            AlState::PreOp => f.write_str("PRE-OP"),
            AlState::Bootstrap => f.write_str("BOOT"),
            AlState::SafeOp => f.write_str("SAFE-OP"),
            AlState::Op => f.write_str("OP"),
            AlState::Other(bits) => write!(f, "unknown state {bits:#x}"),
        }
    }
}

/// Why an exchange failed: the first fault since the previous exchange
/// (what [`EthercatBackend::last_error`] keeps) and how many more faulty
/// cycles followed it. The source of the [`devices::DeviceError::Bus`] that
/// [`Backend::exchange`](devices::Backend::exchange) returns.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "{first}{}",
    match more_faulty_cycles {
        0 => String::new(),
        n => format!(" (and {n} more faulty cycles since the previous exchange)"),
    }
)]
pub struct ExchangeError {
    /// The first fault.
    #[source]
    pub first: EthercatError,
    /// Faulty cycles after it, up to this exchange.
    pub more_faulty_cycles: u64,
}

/// Why the EtherCAT backend could not be built, brought up, or complete an
/// exchange.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EthercatError {
    /// The layout is big-endian; EtherCAT process data is little-endian, so
    /// every word would reach the SubDevices byte-swapped.
    #[error("ethercat needs a little-endian layout (EtherCAT process data is little-endian)")]
    BigEndian,
    /// The config lists no SubDevice.
    #[error("ethercat config: no subdevices listed")]
    NoSubDevices,
    /// The config lists more SubDevices than the backend supports.
    #[error("ethercat config: {count} subdevices listed, at most {max} are supported")]
    TooManySubDevices {
        /// SubDevices listed.
        count: usize,
        /// [`MAX_SUBDEVICES`].
        max: usize,
    },
    /// The positions listed are not 0, 1, 2, ... in some order.
    #[error(
        "ethercat config: subdevice positions must be 0..{count} each once, \
         position {position} is {problem}"
    )]
    BadPosition {
        /// The offending position.
        position: u16,
        /// Number of SubDevices listed.
        count: usize,
        /// `"listed twice"` or `"out of range"`.
        problem: &'static str,
    },
    /// A duration or count in the config is out of its range.
    #[error("ethercat config: {what} = {value} is outside {range}")]
    OutOfRange {
        /// The field.
        what: &'static str,
        /// Its value, as written.
        value: String,
        /// The accepted range.
        range: &'static str,
    },
    /// A mapped range has zero length.
    #[error("ethercat config: subdevice {position}: {direction} range #{index} has zero length")]
    EmptyRange {
        /// SubDevice position.
        position: u16,
        /// Area of the range.
        direction: Direction,
        /// Index of the range in its list.
        index: usize,
    },
    /// A mapped range ends past the process image area.
    #[error(
        "ethercat config: subdevice {position}: {direction} range #{index} \
         (image bytes {image_offset}..{image_offset}+{len}) ends past the \
         {area_len}-byte {direction} area of the process image"
    )]
    OutOfImage {
        /// SubDevice position.
        position: u16,
        /// Area of the range.
        direction: Direction,
        /// Index of the range in its list.
        index: usize,
        /// First image byte.
        image_offset: usize,
        /// Length.
        len: usize,
        /// Length of the image area.
        area_len: usize,
    },
    /// A mapped range ends past the largest PDI the backend supports.
    #[error(
        "ethercat config: subdevice {position}: {direction} range #{index} ends at PDI \
         byte {end}, past the maximum of {max}"
    )]
    OutOfPdi {
        /// SubDevice position.
        position: u16,
        /// Area of the range.
        direction: Direction,
        /// Index of the range in its list.
        index: usize,
        /// One past its last PDI byte.
        end: usize,
        /// [`MAX_PDI_BYTES`].
        max: usize,
    },
    /// Two ranges map the same process image byte.
    #[error(
        "ethercat config: {direction} image byte {byte} is mapped twice \
         (subdevice {first}, subdevice {second})"
    )]
    ImageOverlap {
        /// Area of the ranges.
        direction: Direction,
        /// The first shared image byte.
        byte: usize,
        /// Position of the SubDevice whose range was listed first.
        first: u16,
        /// Position of the SubDevice whose range was listed second.
        second: u16,
    },
    /// Two ranges of one SubDevice map the same PDI byte.
    #[error("ethercat config: subdevice {position}: {direction} PDI byte {byte} is mapped twice")]
    PdiOverlap {
        /// SubDevice position.
        position: u16,
        /// Area of the ranges.
        direction: Direction,
        /// The first shared PDI byte.
        byte: usize,
    },
    /// Opening the raw socket was refused: the process lacks `CAP_NET_RAW`.
    #[error(
        "ethercat {interface}: opening a raw socket was refused ({detail}); the binary \
         needs CAP_NET_RAW: `sudo setcap cap_net_raw,cap_net_admin=eip <binary>` \
         or run it as root (see crates/ethercat/ETHERCAT.md)"
    )]
    Permission {
        /// The network interface.
        interface: String,
        /// The operating system's message.
        detail: String,
    },
    /// The network interface does not exist or could not be opened.
    #[error("ethercat {interface}: cannot open the interface: {detail}")]
    Interface {
        /// The network interface.
        interface: String,
        /// The operating system's message.
        detail: String,
    },
    /// This platform has no raw-socket transport.
    #[error("ethercat {interface}: raw sockets are not supported on this platform")]
    Unsupported {
        /// The network interface.
        interface: String,
    },
    /// No frame came back at all during discovery.
    #[error(
        "ethercat {interface}: no EtherCAT frame came back within {timeout:?} \
         (link down, no SubDevice connected, or the wrong interface)"
    )]
    NoResponse {
        /// The network interface.
        interface: String,
        /// [`EthercatConfig::pdu_timeout`].
        timeout: Duration,
    },
    /// A different number of SubDevices answered than the config lists.
    #[error("ethercat: found {found} subdevices ({names}), the config lists {expected}")]
    CountMismatch {
        /// SubDevices found.
        found: usize,
        /// SubDevices listed.
        expected: usize,
        /// Names found, in ring order, comma separated.
        names: String,
    },
    /// The SubDevice at a position is not the one the config expects.
    #[error(
        "ethercat: subdevice {position} is `{found_name}` (vendor {found_vendor:#010x}, \
         product {found_product:#010x}), the config expects `{expected_name}` \
         (vendor {expected_vendor:#010x}, product {expected_product:#010x})"
    )]
    IdentityMismatch {
        /// Position in the ring.
        position: u16,
        /// Name from the config.
        expected_name: String,
        /// Vendor id from the config.
        expected_vendor: u32,
        /// Product code from the config.
        expected_product: u32,
        /// Name from the SubDevice's EEPROM.
        found_name: String,
        /// Vendor id from the SubDevice's EEPROM.
        found_vendor: u32,
        /// Product code from the SubDevice's EEPROM.
        found_product: u32,
    },
    /// A SubDevice's PDI is shorter than its mapped ranges need.
    #[error(
        "ethercat: subdevice {position} `{name}` has {available} {direction} bytes of \
         process data, its mapped ranges need {needed}"
    )]
    PdiTooShort {
        /// Position in the ring.
        position: u16,
        /// Its name.
        name: String,
        /// Inputs or outputs.
        direction: Direction,
        /// PDI bytes the SubDevice has.
        available: usize,
        /// One past the last mapped PDI byte.
        needed: usize,
    },
    /// The segment's PDI is longer than the backend supports.
    #[error("ethercat: the segment's process data is {len} bytes, at most {max} are supported")]
    PdiTooLarge {
        /// PDI length the SubDevices need.
        len: usize,
        /// [`MAX_PDI_BYTES`].
        max: usize,
    },
    /// A SubDevice did not reach the state requested during bring-up.
    #[error(
        "ethercat: subdevice {position} `{name}` did not reach {target}: it is in {state}{}",
        match code { Some(c) => format!(", AL status code {c}"), None => String::new() }
    )]
    StateTransition {
        /// Position in the ring.
        position: u16,
        /// Its name.
        name: String,
        /// The state requested.
        target: AlState,
        /// The state it reports (`Other(0)` if it did not answer).
        state: AlState,
        /// Its AL status code, if it reported one, e.g. `0x001d: Invalid
        /// Output Configuration`.
        code: Option<String>,
    },
    /// Another failure during bring-up, in ethercrab's words.
    #[error("ethercat bring-up: {step}: {detail}")]
    BringUp {
        /// The step that failed.
        step: &'static str,
        /// What went wrong.
        detail: String,
    },
    /// The bring-up did not finish in time.
    #[error("ethercat bring-up did not finish within {after:?}")]
    BringUpTimeout {
        /// [`EthercatConfig::bring_up_timeout`].
        after: Duration,
    },
    /// A cycle's working counter was not the expected one.
    #[error("ethercat cycle {cycle}: working counter {actual}, expected {expected}")]
    WorkingCounter {
        /// The cycle (counted from 1 after bring-up).
        cycle: u64,
        /// The working counter the mapped PDI implies.
        expected: u16,
        /// The working counter that came back.
        actual: u16,
    },
    /// A SubDevice left OP or stopped answering.
    #[error(
        "ethercat cycle {cycle}: subdevice {position} `{name}` is not in OP (reads as {state}), \
         working counter {actual_wkc}, expected {expected_wkc}"
    )]
    NotOperational {
        /// The cycle.
        cycle: u64,
        /// Position in the ring.
        position: u16,
        /// Its name.
        name: String,
        /// The state read back (`Other(0)` if it did not answer).
        state: AlState,
        /// The working counter the mapped PDI implies.
        expected_wkc: u16,
        /// The working counter that came back.
        actual_wkc: u16,
    },
    /// A cycle's exchange failed (frame lost, timed out, not sent).
    #[error("ethercat cycle {cycle}: {detail}")]
    CycleFailed {
        /// The cycle.
        cycle: u64,
        /// What went wrong, in ethercrab's words.
        detail: String,
    },
    /// No cycle completed within the stale limit.
    #[error(
        "ethercat: no cycle completed within {waited:?} ({cycles} cycles); inputs stale \
         (last good cycle: {})",
        match last_good_cycle { Some(c) => c.to_string(), None => "none".to_owned() }
    )]
    Stale {
        /// How long the exchange waited.
        waited: Duration,
        /// [`EthercatConfig::stale_cycles`].
        cycles: u32,
        /// The last cycle that completed without a fault.
        last_good_cycle: Option<u64>,
    },
    /// The bus thread has stopped; the backend must be rebuilt.
    #[error("ethercat: the bus has stopped: {reason}")]
    Stopped {
        /// Why it stopped.
        reason: String,
    },
}
