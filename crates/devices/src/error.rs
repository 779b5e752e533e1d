//! The device layer's error type: what a device call or a bus cycle reports.
//!
//! This module owns [`DeviceError`] only. Layout and signal-access errors are
//! [`crate::process_image`]'s and arrive here wrapped; which device and which
//! robot an error concerns are named by [`crate::device::DeviceId`] and
//! [`crate::device::Robot`].

use crate::device::{DeviceId, Robot};
use crate::process_image::{Direction, ImageError, LayoutError};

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
    /// The bus exchange itself failed (timeout, lost frame, working counter).
    #[error("backend `{backend}`: {detail}")]
    Bus {
        /// The backend's name.
        backend: String,
        /// What went wrong, in the backend's words.
        detail: String,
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
        robot: Robot,
    },
    /// A pressure foot is clamped with a force outside the requested band.
    #[error("pressure foot of {robot}: clamp force {force_n} N outside {min_n}..={max_n} N")]
    ClampOutOfBand {
        /// The robot.
        robot: Robot,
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
        robot: Robot,
    },
    /// The fastener feeder has no fasteners left.
    #[error("fastener feeder is empty")]
    FeederEmpty,
    /// An EMR gun is not ready to fire (not charged, or its charger faulted).
    #[error("EMR gun of {robot}: not ready")]
    EmrNotReady {
        /// The robot (side) carrying the gun.
        robot: Robot,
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
    /// A wait for a device condition ran out of bus cycles.
    #[error("gave up after {cycles} bus cycles waiting for {waiting_for}")]
    Timeout {
        /// Bus cycles run.
        cycles: u64,
        /// What was awaited.
        waiting_for: &'static str,
    },
}
