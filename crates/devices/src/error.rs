//! The device layer's error type: what a device call or a bus cycle reports.
//!
//! This module owns [`DeviceError`] and [`BusSource`], the typed error a
//! backend puts behind [`DeviceError::Bus`]. Layout and signal-access errors
//! are [`crate::process_image`]'s and arrive here wrapped; which device and
//! which robot an error concerns are named by [`crate::device::DeviceId`] and
//! [`crate::device::RobotId`]; a backend's own errors are its crate's
//! (`devices_modbus::ModbusError`, `devices_ethercat::ExchangeError`,
//! [`crate::on_thread::OnThreadError`]).

use std::error::Error;
use std::fmt;
use std::ops::Deref;
use std::sync::Arc;

use crate::device::{DeviceId, RobotId};
use crate::process_image::{Direction, ImageError, LayoutError};

/// The typed error behind a [`DeviceError::Bus`]: the backend's own error
/// value, shared so that [`DeviceError`] stays `Clone`.
///
/// It dereferences to the error itself, which is what
/// [`Error::source`] of the [`DeviceError`] returns, so the usual downcast
/// reaches the backend's type:
///
/// ```
/// use std::error::Error as _;
/// use devices::DeviceError;
///
/// let e = DeviceError::bus("test", std::io::Error::other("cable pulled"));
/// assert_eq!(e.to_string(), "backend `test`: cable pulled");
/// let io = e.source().and_then(|s| s.downcast_ref::<std::io::Error>());
/// assert_eq!(io.map(|e| e.kind()), Some(std::io::ErrorKind::Other));
/// assert!(e.bus_source::<std::io::Error>().is_some());
/// ```
///
/// Two sources are equal when they are the same value (one was cloned from
/// the other): error types in general have no equality.
#[derive(Clone)]
pub struct BusSource(Arc<dyn Error + Send + Sync + 'static>);

impl BusSource {
    /// Wraps `error`.
    pub fn new<E: Error + Send + Sync + 'static>(error: E) -> Self {
        BusSource(Arc::new(error))
    }
}

impl Deref for BusSource {
    type Target = dyn Error + Send + Sync + 'static;

    fn deref(&self) -> &Self::Target {
        &*self.0
    }
}

impl fmt::Debug for BusSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&*self.0, f)
    }
}

impl fmt::Display for BusSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(&*self.0, f)
    }
}

impl PartialEq for BusSource {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Why a device call or a bus cycle failed.
///
/// Device faults the workflow reacts to have their own variants
/// ([`ClampLost`](DeviceError::ClampLost), [`SpindleJam`](DeviceError::SpindleJam),
/// [`FeederEmpty`](DeviceError::FeederEmpty),
/// [`EmrNotReady`](DeviceError::EmrNotReady)); any other fault code a device
/// reports is a [`Fault`](DeviceError::Fault).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// The layout is not valid.
    #[error(transparent)]
    Layout(#[from] LayoutError),
    /// A signal is missing or of the wrong type or direction.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The backend was handed an area of the wrong length.
    #[error("backend `{backend}`: {direction} area is {actual} bytes, expected {expected}")]
    AreaSize {
        /// The backend's name.
        backend: String,
        /// The area.
        direction: Direction,
        /// Length the backend's layout has.
        expected: usize,
        /// Length it was given.
        actual: usize,
    },
    /// The bus exchange itself failed (timeout, lost frame, working
    /// counter); `source` is the backend's typed error.
    #[error("backend `{backend}`: {source}")]
    Bus {
        /// The backend's name.
        backend: String,
        /// What went wrong: the backend's own error
        /// ([`DeviceError::bus_source`] downcasts it).
        source: BusSource,
    },
    /// A command argument is out of the device's range or not finite.
    #[error("{device}: {what} = {value} is outside {min}..={max}")]
    InvalidArgument {
        /// The device.
        device: DeviceId,
        /// The argument.
        what: &'static str,
        /// The value given.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// The device is still busy with (or has not acknowledged) the previous
    /// command.
    #[error("{device} is busy")]
    Busy {
        /// The device.
        device: DeviceId,
    },
    /// A measurement came back invalid or not finite.
    #[error("{device}: reading `{signal}` is invalid ({value})")]
    BadReading {
        /// The device.
        device: DeviceId,
        /// The signal.
        signal: String,
        /// The value read.
        value: f64,
    },
    /// A pressure foot lost its clamp.
    #[error("pressure foot of {robot}: clamp lost")]
    ClampLost {
        /// The robot whose foot lost the clamp.
        robot: RobotId,
    },
    /// A pressure foot is clamped with a force outside the requested band.
    #[error("pressure foot of {robot}: clamp force {force_n} N outside {min_n}..={max_n} N")]
    ClampOutOfBand {
        /// The robot.
        robot: RobotId,
        /// Measured force.
        force_n: f32,
        /// Lower end of the band.
        min_n: f32,
        /// Upper end of the band.
        max_n: f32,
    },
    /// A spindle jammed.
    #[error("spindle of {robot}: jammed")]
    SpindleJam {
        /// The robot carrying the spindle.
        robot: RobotId,
    },
    /// The fastener feeder has no fasteners left.
    #[error("fastener feeder is empty")]
    FeederEmpty,
    /// An EMR gun is not ready to fire (not charged, or its charger faulted).
    #[error("EMR gun of {robot}: not ready")]
    EmrNotReady {
        /// The robot (side) carrying the gun.
        robot: RobotId,
    },
    /// A device reports a fault code with no variant of its own.
    #[error("{device}: fault code {code}")]
    Fault {
        /// The device.
        device: DeviceId,
        /// The device's fault code ([`crate::device::fault_code`]).
        code: u16,
    },
    /// A simulator configuration value is out of range.
    #[error("simulator config: {what} = {value} is not valid")]
    InvalidConfig {
        /// The configuration field.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// The safety PLC reports its circuit open: an emergency stop pressed, a
    /// guard open (safety door, light curtain), or both. The hardwired
    /// safety circuit has stopped the robots and the devices; the cell
    /// reads it to hold the job ([`crate::device::SafetyCircuit`]).
    #[error("safety circuit open: {}", crate::device::SafetyStatus { emergency_stop: *emergency_stop, guard_open: *guard_open })]
    SafetyStop {
        /// An emergency stop is pressed.
        emergency_stop: bool,
        /// A guard is open.
        guard_open: bool,
    },
    /// A wait for a device condition ran out of bus cycles.
    #[error("gave up after {cycles} bus cycles waiting for {waiting_for}")]
    Timeout {
        /// Bus cycles run.
        cycles: u64,
        /// What was awaited.
        waiting_for: &'static str,
    },
}

impl DeviceError {
    /// A [`DeviceError::Bus`] of the backend named `backend`, caused by
    /// `source`.
    pub fn bus<E: Error + Send + Sync + 'static>(backend: impl Into<String>, source: E) -> Self {
        DeviceError::Bus {
            backend: backend.into(),
            source: BusSource::new(source),
        }
    }

    /// The first error of type `E` behind a [`DeviceError::Bus`]: its source
    /// or that source's own sources, in order; `None` for other variants.
    pub fn bus_source<E: Error + 'static>(&self) -> Option<&E> {
        let DeviceError::Bus { source, .. } = self else {
            return None;
        };
        let mut next: Option<&(dyn Error + 'static)> = Some(&**source);
        while let Some(e) = next {
            if let Some(found) = e.downcast_ref::<E>() {
                return Some(found);
            }
            next = e.source();
        }
        None
    }
}
