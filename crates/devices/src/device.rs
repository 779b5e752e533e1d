//! The cell's fieldbus devices as typed interfaces over a process image, and
//! their signal maps.
//!
//! This module owns what each signal *means*: the signal map of every device
//! (names, types, offsets within the device's block), the command and status
//! calls the workflow uses, the range checks on setpoints, and the mapping of
//! device fault codes to [`DeviceError`]s. It does not own the bytes
//! ([`crate::process_image`]), the bus ([`crate::Backend`]), the workflow that
//! sequences the calls (the `cell` crate) nor the geometry that turns laser
//! distances into a surface normal.
//!
//! # Model
//!
//! A device struct is a stateless handle: the signal names it was bound to
//! (`signal_names`, e.g. [`PressureFoot::signal_names`], for the device side
//! of a bus: a simulator or a gateway).
//! Every call takes the [`ProcessImage`]; commands write outputs, status calls
//! read the inputs of the last bus cycle, and nothing happens on the bus until
//! [`Devices::cycle`]. So a command issued now is seen by the device on the
//! next cycle, and its effect is visible one cycle (or more) later.
//!
//! Commands follow the usual PLC handshake: the controller raises a command
//! bit and holds it; the device raises `busy`, then `done` (or `fired`,
//! `fed`); the controller drops the command (`finish`) and the device drops
//! `done`. A start call refuses with [`DeviceError::Busy`] while the device is
//! busy or still shows `done` from the last command. A faulted device refuses
//! new commands with the typed error for its fault until the fault is
//! acknowledged (`acknowledge_fault`, which drops the commands and raises the
//! device's `reset` bit; the next command drops it again).
//!
//! # Signal maps
//!
//! Names are `<prefix>.<signal>`; the prefix carries the robot number for
//! per-robot devices (`foot1`, `foot2`, `spindle1`, `lasers1`, `scanner1`,
//! `emr1`, ...) and none for the cell's shared ones (`magazine`, `feeder`).
//! Names are the contract between the workflow and a bus: a Modbus or EtherCAT
//! layout may put the blocks anywhere (each device's `signals` function builds
//! its block at given bases), but must use these names and types. Offsets
//! below are relative to the device's block; bools are `byte.bit`.
//!
//! | Device (block size) | Position | Signal | Type | Unit |
//! |---|---|---|---|---|
//! | [`PressureFoot`] `footN` (out 8 B, in 12 B) | out +0.0 | `clamp` | bool | command |
//! | | out +0.1 | `reset` | bool | fault acknowledge |
//! | | out +4 | `force_set_n` | f32 | N |
//! | | in +0.0 | `clamped` | bool | |
//! | | in +0.1 | `fault` | bool | |
//! | | in +2 | `fault_code` | u16 | [`fault_code`] |
//! | | in +4 | `force_n` | f32 | N, measured |
//! | | in +8 | `stack_mm` | f32 | mm, measured while clamped |
//! | [`Spindle`] `spindleN` (out 20 B, in 16 B) | out +0.0 | `drill` | bool | command |
//! | | out +0.1 | `countersink` | bool | command |
//! | | out +0.2 | `reset` | bool | fault acknowledge |
//! | | out +4 | `diameter_mm` | f32 | mm |
//! | | out +8 | `depth_set_mm` | f32 | mm |
//! | | out +12 | `feed_mm_min` | f32 | mm/min |
//! | | out +16 | `csk_set_mm` | f32 | mm |
//! | | in +0.0 | `busy` | bool | |
//! | | in +0.1 | `done` | bool | |
//! | | in +0.2 | `fault` | bool | |
//! | | in +2 | `fault_code` | u16 | [`fault_code`] |
//! | | in +4 | `depth_mm` | f32 | mm, measured |
//! | | in +8 | `csk_mm` | f32 | mm, measured |
//! | | in +12 | `load_pct` | f32 | % of rated torque |
//! | [`LaserSensors`] `lasersN` (out 0 B, in 20 B) | in +0.0..+0.3 | `valid1`..`valid4` | bool | |
//! | | in +4, +8, +12, +16 | `d1_mm`..`d4_mm` | f32 | mm |
//! | [`LineScanner`] `scannerN` (out 4 B, in 12 B) | out +0.0 | `trigger` | bool | command |
//! | | in +0.0 | `valid` | bool | |
//! | | in +2 | `seq` | u16 | measurement counter |
//! | | in +4 | `x_mm` | f32 | mm, hole centre |
//! | | in +8 | `y_mm` | f32 | mm, hole centre |
//! | [`EmrGun`] `emrN` (out 8 B, in 8 B) | out +0.0 | `fire` | bool | command |
//! | | out +0.1 | `reset` | bool | fault acknowledge |
//! | | out +4 | `energy_set_j` | f32 | J |
//! | | in +0.0 | `ready` | bool | charged |
//! | | in +0.1 | `fired` | bool | |
//! | | in +0.2 | `fault` | bool | |
//! | | in +2 | `fault_code` | u16 | [`fault_code`] |
//! | | in +4 | `energy_j` | f32 | J, delivered |
//! | [`ToolMagazine`] `magazine` (out 4 B, in 8 B) | out +0.0 | `change` | bool | command |
//! | | out +0.1 | `reset` | bool | fault acknowledge |
//! | | out +2 | `tool_req` | u16 | tool (pressure foot) number |
//! | | in +0.0 | `busy` | bool | |
//! | | in +0.1 | `done` | bool | |
//! | | in +0.2 | `fault` | bool | |
//! | | in +2 | `fault_code` | u16 | [`fault_code`] |
//! | | in +4 | `tool` | u16 | current tool, 0 none |
//! | [`FastenerFeeder`] `feeder` (out 8 B, in 8 B) | out +0.0 | `feed` | bool | command |
//! | | out +0.1 | `reset` | bool | fault acknowledge |
//! | | out +2 | `type_code` | u16 | fastener type |
//! | | out +4 | `length_mm` | f32 | mm |
//! | | in +0.0 | `fed` | bool | fastener at the end effector |
//! | | in +0.1 | `busy` | bool | |
//! | | in +0.2 | `fault` | bool | |
//! | | in +2 | `fault_code` | u16 | [`fault_code`] |
//! | | in +4 | `remaining` | u16 | fasteners left |
//! | [`SafetyCircuit`] `safety` (out 0 B, in 4 B) | in +0.0 | `estop_ok` | bool | no emergency stop pressed |
//! | | in +0.1 | `guard_ok` | bool | safety doors closed, light curtains clear |
//!
//! [`cell_layout`] places the blocks one after another in the order foot1,
//! foot2, spindle1, spindle2, lasers1, lasers2, scanner1, scanner2, emr1, emr2,
//! magazine, feeder, safety (little-endian), giving a 92-byte output area and a
//! 156-byte input area:
//!
//! | Block | Out base | In base |
//! |---|---|---|
//! | foot1, foot2 | 0, 8 | 0, 12 |
//! | spindle1, spindle2 | 16, 36 | 24, 40 |
//! | lasers1, lasers2 | (none) | 56, 76 |
//! | scanner1, scanner2 | 56, 60 | 96, 108 |
//! | emr1, emr2 | 64, 72 | 120, 128 |
//! | magazine | 80 | 136 |
//! | feeder | 84 | 144 |
//! | safety | (none) | 152 |
//!
//! # Safety inputs
//!
//! The `safety` block is the safety PLC's status as the cell controller
//! reads it; the controller does not implement the safety function. The
//! hardwired safety circuit (emergency stops, door switches, light curtains,
//! the robots' own safety controllers) stops the robots and the devices by
//! itself; Tandem reads its state to show it to the operator, to hold the
//! job in its safe state and to refuse Start while it is open. Both bits are
//! true when all is well, so a bus that delivers zeros (an unmapped or
//! unwired input) reads as an open circuit, never as a safe one.
//!
//! Every end effector (foot, spindle, sensors, EMR gun) exists once per robot,
//! because the planner may make either robot the drilling master for a hole;
//! the tool magazine and the fastener feeder are shared by the cell.

use std::fmt;
use std::ops::RangeInclusive;

pub use cellid::RobotId;
use serde::{Deserialize, Serialize};

use crate::backend::Backend;
use crate::error::DeviceError;
use crate::process_image::{
    Direction, ImageError, Layout, LayoutError, ProcessImage, Signal, SignalKind,
};

pub mod fault_code {
    //! The fault codes devices report in their `fault_code` input, shared
    //! by the device signal maps, shared by every device and
    //! by the simulator. A real device's vendor codes are translated into
    //! these by its backend; codes not listed here surface as
    //! [`crate::DeviceError::Fault`].

    /// No fault.
    pub const NONE: u16 = 0;
    /// A setpoint was out of range or not a finite number.
    pub const PARAM: u16 = 1;
    /// The pressure foot lost its clamp (pressure loss, slip).
    pub const CLAMP_LOST: u16 = 2;
    /// The spindle jammed (overload); latched until acknowledged.
    pub const SPINDLE_JAM: u16 = 3;
    /// The fastener feeder is empty; clears when refilled.
    pub const FEEDER_EMPTY: u16 = 4;
    /// The EMR gun's charger cannot charge; clears when it can again.
    pub const EMR_NOT_READY: u16 = 5;
    /// The tool magazine was asked for a tool it does not hold.
    pub const BAD_TOOL: u16 = 6;
}

/// Accepted clamp force setpoints, N (robot cells clamp at 500-1500 N).
pub const CLAMP_FORCE_N: RangeInclusive<f32> = 50.0..=1500.0;
/// Accepted drill diameters, mm.
pub const DRILL_DIAMETER_MM: RangeInclusive<f32> = 1.0..=25.0;
/// Accepted drilling depths, mm.
pub const DRILL_DEPTH_MM: RangeInclusive<f32> = 0.1..=60.0;
/// Accepted drilling feeds, mm/min.
pub const DRILL_FEED_MM_MIN: RangeInclusive<f32> = 1.0..=5000.0;
/// Accepted countersink depths, mm.
pub const CSK_DEPTH_MM: RangeInclusive<f32> = 0.1..=10.0;
/// Accepted EMR energy setpoints, J.
pub const EMR_ENERGY_J: RangeInclusive<f32> = 1.0..=10_000.0;
/// Accepted fastener lengths, mm.
pub const FASTENER_LENGTH_MM: RangeInclusive<f32> = 1.0..=100.0;

/// Names one device of the cell, for errors and logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum DeviceId {
    /// A robot's pressure foot.
    Foot(RobotId),
    /// A robot's spindle (drill and countersink unit).
    Spindle(RobotId),
    /// A robot's laser displacement sensors.
    Lasers(RobotId),
    /// A robot's 2D line scanner.
    Scanner(RobotId),
    /// A robot's electromagnetic riveting gun.
    Emr(RobotId),
    /// The cell's tool (pressure foot) magazine.
    Magazine,
    /// The cell's fastener feeder.
    Feeder,
}

impl fmt::Display for DeviceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceId::Foot(r) => write!(f, "pressure foot of {r}"),
            DeviceId::Spindle(r) => write!(f, "spindle of {r}"),
            DeviceId::Lasers(r) => write!(f, "laser sensors of {r}"),
            DeviceId::Scanner(r) => write!(f, "line scanner of {r}"),
            DeviceId::Emr(r) => write!(f, "EMR gun of {r}"),
            DeviceId::Magazine => f.write_str("tool magazine"),
            DeviceId::Feeder => f.write_str("fastener feeder"),
        }
    }
}

/// The typed error for fault `code` of `device`.
pub fn fault_error(device: DeviceId, code: u16) -> DeviceError {
    match (device, code) {
        (DeviceId::Foot(robot), fault_code::CLAMP_LOST) => DeviceError::ClampLost { robot },
        (DeviceId::Spindle(robot), fault_code::SPINDLE_JAM) => DeviceError::SpindleJam { robot },
        (DeviceId::Feeder, fault_code::FEEDER_EMPTY) => DeviceError::FeederEmpty,
        (DeviceId::Emr(robot), fault_code::EMR_NOT_READY) => DeviceError::EmrNotReady { robot },
        (device, code) => DeviceError::Fault { device, code },
    }
}

fn check_range(
    device: DeviceId,
    what: &'static str,
    value: f32,
    range: &RangeInclusive<f32>,
) -> Result<(), DeviceError> {
    if range.contains(&value) {
        Ok(())
    } else {
        Err(DeviceError::InvalidArgument {
            device,
            what,
            value: f64::from(value),
            min: f64::from(*range.start()),
            max: f64::from(*range.end()),
        })
    }
}

fn check_nonzero(device: DeviceId, what: &'static str, value: u16) -> Result<(), DeviceError> {
    if value == 0 {
        Err(DeviceError::InvalidArgument {
            device,
            what,
            value: 0.0,
            min: 1.0,
            max: f64::from(u16::MAX),
        })
    } else {
        Ok(())
    }
}

/// `Err` with the typed fault error if `fault` is set.
fn check_fault(
    img: &ProcessImage,
    device: DeviceId,
    fault: &str,
    code: &str,
) -> Result<(), DeviceError> {
    if img.get::<bool>(fault)? {
        Err(fault_error(device, img.get::<u16>(code)?))
    } else {
        Ok(())
    }
}

/// Declares a device's signal map: a struct of bound names plus the block's
/// signal list and the layout check.
macro_rules! signal_map {
    (
        $(#[$meta:meta])*
        $name:ident, out $out_bytes:literal, in $in_bytes:literal {
            $($field:ident : $kind:ident, $dir:ident, $off:literal, $bit:literal;)*
        }
    ) => {
        $(#[$meta])*
        ///
        /// The full names a device handle was bound to (`<prefix>.<field>`),
        /// from its `signal_names`; built only by binding.
        #[derive(Debug, Clone, PartialEq, Eq)]
        #[non_exhaustive]
        pub struct $name {
            $(
                #[doc = concat!("`<prefix>.", stringify!($field), "`.")]
                pub $field: String,
            )*
        }

        impl $name {
            const OUT_BYTES: usize = $out_bytes;
            const IN_BYTES: usize = $in_bytes;

            fn signals(prefix: &str, out_base: usize, in_base: usize) -> Vec<Signal> {
                vec![$(Signal::new(
                    format!("{prefix}.{}", stringify!($field)),
                    SignalKind::$kind,
                    Direction::$dir,
                    match Direction::$dir {
                        Direction::Output => out_base,
                        Direction::Input => in_base,
                    }
                    .saturating_add($off),
                    $bit,
                ),)*]
            }

            fn bind(layout: &Layout, prefix: &str) -> Result<Self, ImageError> {
                let names = $name {
                    $($field: format!("{prefix}.{}", stringify!($field)),)*
                };
                $(layout.require(&names.$field, SignalKind::$kind, Direction::$dir)?;)*
                Ok(names)
            }
        }
    };
}

signal_map! {
    /// Signal names of one pressure foot.
    FootSignals, out 8, in 12 {
        clamp: Bool, Output, 0, 0;
        reset: Bool, Output, 0, 1;
        force_set_n: F32, Output, 4, 0;
        clamped: Bool, Input, 0, 0;
        fault: Bool, Input, 0, 1;
        fault_code: U16, Input, 2, 0;
        force_n: F32, Input, 4, 0;
        stack_mm: F32, Input, 8, 0;
    }
}

signal_map! {
    /// Signal names of one spindle.
    SpindleSignals, out 20, in 16 {
        drill: Bool, Output, 0, 0;
        countersink: Bool, Output, 0, 1;
        reset: Bool, Output, 0, 2;
        diameter_mm: F32, Output, 4, 0;
        depth_set_mm: F32, Output, 8, 0;
        feed_mm_min: F32, Output, 12, 0;
        csk_set_mm: F32, Output, 16, 0;
        busy: Bool, Input, 0, 0;
        done: Bool, Input, 0, 1;
        fault: Bool, Input, 0, 2;
        fault_code: U16, Input, 2, 0;
        depth_mm: F32, Input, 4, 0;
        csk_mm: F32, Input, 8, 0;
        load_pct: F32, Input, 12, 0;
    }
}

signal_map! {
    /// Signal names of one set of laser displacement sensors.
    LaserSignals, out 0, in 20 {
        valid1: Bool, Input, 0, 0;
        valid2: Bool, Input, 0, 1;
        valid3: Bool, Input, 0, 2;
        valid4: Bool, Input, 0, 3;
        d1_mm: F32, Input, 4, 0;
        d2_mm: F32, Input, 8, 0;
        d3_mm: F32, Input, 12, 0;
        d4_mm: F32, Input, 16, 0;
    }
}

signal_map! {
    /// Signal names of one line scanner.
    ScannerSignals, out 4, in 12 {
        trigger: Bool, Output, 0, 0;
        valid: Bool, Input, 0, 0;
        seq: U16, Input, 2, 0;
        x_mm: F32, Input, 4, 0;
        y_mm: F32, Input, 8, 0;
    }
}

signal_map! {
    /// Signal names of one EMR gun.
    EmrSignals, out 8, in 8 {
        fire: Bool, Output, 0, 0;
        reset: Bool, Output, 0, 1;
        energy_set_j: F32, Output, 4, 0;
        ready: Bool, Input, 0, 0;
        fired: Bool, Input, 0, 1;
        fault: Bool, Input, 0, 2;
        fault_code: U16, Input, 2, 0;
        energy_j: F32, Input, 4, 0;
    }
}

signal_map! {
    /// Signal names of the tool magazine.
    MagazineSignals, out 4, in 8 {
        change: Bool, Output, 0, 0;
        reset: Bool, Output, 0, 1;
        tool_req: U16, Output, 2, 0;
        busy: Bool, Input, 0, 0;
        done: Bool, Input, 0, 1;
        fault: Bool, Input, 0, 2;
        fault_code: U16, Input, 2, 0;
        tool: U16, Input, 4, 0;
    }
}

signal_map! {
    /// Signal names of the fastener feeder.
    FeederSignals, out 8, in 8 {
        feed: Bool, Output, 0, 0;
        reset: Bool, Output, 0, 1;
        type_code: U16, Output, 2, 0;
        length_mm: F32, Output, 4, 0;
        fed: Bool, Input, 0, 0;
        busy: Bool, Input, 0, 1;
        fault: Bool, Input, 0, 2;
        fault_code: U16, Input, 2, 0;
        remaining: U16, Input, 4, 0;
    }
}

signal_map! {
    /// Signal names of the safety PLC's status inputs.
    SafetySignals, out 0, in 4 {
        estop_ok: Bool, Input, 0, 0;
        guard_ok: Bool, Input, 0, 1;
    }
}

/// Implements the block-shape and binding functions every device shares.
macro_rules! device_block {
    ($device:ident, $signals:ident, per robot $prefix:literal) => {
        impl $device {
            /// Bytes the device's block takes in the output area.
            pub const OUT_BYTES: usize = $signals::OUT_BYTES;
            /// Bytes the device's block takes in the input area.
            pub const IN_BYTES: usize = $signals::IN_BYTES;

            /// The device's signals for `robot`, its block starting at
            /// `out_base` in the output area and `in_base` in the input area.
            pub fn signals(robot: RobotId, out_base: usize, in_base: usize) -> Vec<Signal> {
                $signals::signals(
                    &format!(concat!($prefix, "{}"), robot.number()),
                    out_base,
                    in_base,
                )
            }

            /// Binds the device of `robot` to `layout`, checking that every
            /// signal of its map is there with the right type and direction.
            pub fn bind(layout: &Layout, robot: RobotId) -> Result<Self, DeviceError> {
                Ok($device {
                    robot,
                    s: $signals::bind(layout, &format!(concat!($prefix, "{}"), robot.number()))?,
                })
            }

            /// The robot carrying the device.
            pub fn robot(&self) -> RobotId {
                self.robot
            }

            /// The names of the signals the device is bound to, for the
            /// device side of the bus (a simulator, a gateway).
            pub fn signal_names(&self) -> &$signals {
                &self.s
            }
        }
    };
    ($device:ident, $signals:ident, shared $prefix:literal) => {
        impl $device {
            /// Bytes the device's block takes in the output area.
            pub const OUT_BYTES: usize = $signals::OUT_BYTES;
            /// Bytes the device's block takes in the input area.
            pub const IN_BYTES: usize = $signals::IN_BYTES;

            /// The device's signals, its block starting at `out_base` in the
            /// output area and `in_base` in the input area.
            pub fn signals(out_base: usize, in_base: usize) -> Vec<Signal> {
                $signals::signals($prefix, out_base, in_base)
            }

            /// Binds the device to `layout`, checking that every signal of
            /// its map is there with the right type and direction.
            pub fn bind(layout: &Layout) -> Result<Self, DeviceError> {
                Ok($device {
                    s: $signals::bind(layout, $prefix)?,
                })
            }

            /// The names of the signals the device is bound to, for the
            /// device side of the bus (a simulator, a gateway).
            pub fn signal_names(&self) -> &$signals {
                &self.s
            }
        }
    };
}

// ---------------------------------------------------------------- pressure foot

/// A robot's pressure foot: clamps the stack with a force setpoint and
/// measures the force and the stack thickness. Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PressureFoot {
    robot: RobotId,
    s: FootSignals,
}

device_block!(PressureFoot, FootSignals, per robot "foot");

/// What a pressure foot reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FootStatus {
    /// The foot is clamped at its setpoint.
    pub clamped: bool,
    /// Measured clamp force, N.
    pub force_n: f32,
    /// Measured stack thickness, mm (meaningful while clamped).
    pub stack_mm: f32,
    /// The foot reports a fault.
    pub fault: bool,
    /// Its fault code ([`fault_code`]).
    pub fault_code: u16,
}

impl PressureFoot {
    fn id(&self) -> DeviceId {
        DeviceId::Foot(self.robot)
    }

    /// Commands a clamp at `force_n` (within [`CLAMP_FORCE_N`]). Refused with
    /// the fault's error while the foot is faulted.
    pub fn clamp(&self, img: &mut ProcessImage, force_n: f32) -> Result<(), DeviceError> {
        check_range(self.id(), "clamp force_n", force_n, &CLAMP_FORCE_N)?;
        self.check(img)?;
        img.set(&self.s.force_set_n, force_n)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.clamp, true)?;
        Ok(())
    }

    /// Commands the foot to unclamp.
    pub fn release(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        img.set(&self.s.clamp, false)?;
        img.set(&self.s.reset, false)?;
        Ok(())
    }

    /// Drops the clamp command and raises `reset` to acknowledge a fault.
    pub fn acknowledge_fault(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        img.set(&self.s.clamp, false)?;
        img.set(&self.s.reset, true)?;
        Ok(())
    }

    /// The foot's inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<FootStatus, DeviceError> {
        Ok(FootStatus {
            clamped: img.get(&self.s.clamped)?,
            force_n: img.get(&self.s.force_n)?,
            stack_mm: img.get(&self.s.stack_mm)?,
            fault: img.get(&self.s.fault)?,
            fault_code: img.get(&self.s.fault_code)?,
        })
    }

    /// `Err` with the typed error ([`DeviceError::ClampLost`], ...) if the
    /// foot reports a fault.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        check_fault(img, self.id(), &self.s.fault, &self.s.fault_code)
    }

    /// The force band check: `Ok(true)` when clamped with the measured force
    /// in `min_n..=max_n`, `Ok(false)` while not clamped (yet),
    /// [`DeviceError::ClampOutOfBand`] when clamped outside the band, and the
    /// fault's error (e.g. [`DeviceError::ClampLost`]) when faulted.
    pub fn clamped_within(
        &self,
        img: &ProcessImage,
        min_n: f32,
        max_n: f32,
    ) -> Result<bool, DeviceError> {
        check_range(self.id(), "band min_n", min_n, &(0.0..=f32::MAX))?;
        check_range(self.id(), "band max_n", max_n, &(min_n..=f32::MAX))?;
        self.check(img)?;
        let st = self.status(img)?;
        if !st.clamped {
            return Ok(false);
        }
        if (min_n..=max_n).contains(&st.force_n) {
            Ok(true)
        } else {
            Err(DeviceError::ClampOutOfBand {
                robot: self.robot,
                force_n: st.force_n,
                min_n,
                max_n,
            })
        }
    }

    /// The measured stack thickness, mm, once clamped; `None` before.
    pub fn stack_mm(&self, img: &ProcessImage) -> Result<Option<f32>, DeviceError> {
        self.check(img)?;
        let st = self.status(img)?;
        if !st.clamped {
            return Ok(None);
        }
        if !st.stack_mm.is_finite() {
            return Err(DeviceError::BadReading {
                device: self.id(),
                signal: self.s.stack_mm.clone(),
                value: f64::from(st.stack_mm),
            });
        }
        Ok(Some(st.stack_mm))
    }
}

// ---------------------------------------------------------------------- spindle

/// A robot's spindle: drills to depth and countersinks. Signal map: module
/// docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spindle {
    robot: RobotId,
    s: SpindleSignals,
}

device_block!(Spindle, SpindleSignals, per robot "spindle");

/// A drilling command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DrillParams {
    /// Drill diameter, mm ([`DRILL_DIAMETER_MM`]).
    pub diameter_mm: f32,
    /// Depth to drill, mm ([`DRILL_DEPTH_MM`]).
    pub depth_mm: f32,
    /// Feed, mm/min ([`DRILL_FEED_MM_MIN`]).
    pub feed_mm_min: f32,
}

/// What a spindle reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpindleStatus {
    /// Drilling or countersinking.
    pub busy: bool,
    /// The commanded operation has finished.
    pub done: bool,
    /// The spindle reports a fault.
    pub fault: bool,
    /// Its fault code ([`fault_code`]).
    pub fault_code: u16,
    /// Measured drilled depth, mm.
    pub depth_mm: f32,
    /// Measured countersink depth, mm.
    pub csk_mm: f32,
    /// Spindle load, % of rated torque.
    pub load_pct: f32,
}

impl Spindle {
    fn id(&self) -> DeviceId {
        DeviceId::Spindle(self.robot)
    }

    fn check_idle(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        self.check(img)?;
        if img.get::<bool>(&self.s.busy)? || img.get::<bool>(&self.s.done)? {
            return Err(DeviceError::Busy { device: self.id() });
        }
        Ok(())
    }

    /// Starts drilling with `params`. Refused if a parameter is out of range,
    /// the spindle is faulted, or it is not idle.
    pub fn start_drill(
        &self,
        img: &mut ProcessImage,
        params: DrillParams,
    ) -> Result<(), DeviceError> {
        let id = self.id();
        check_range(id, "diameter_mm", params.diameter_mm, &DRILL_DIAMETER_MM)?;
        check_range(id, "depth_mm", params.depth_mm, &DRILL_DEPTH_MM)?;
        check_range(id, "feed_mm_min", params.feed_mm_min, &DRILL_FEED_MM_MIN)?;
        self.check_idle(img)?;
        img.set(&self.s.diameter_mm, params.diameter_mm)?;
        img.set(&self.s.depth_set_mm, params.depth_mm)?;
        img.set(&self.s.feed_mm_min, params.feed_mm_min)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.countersink, false)?;
        img.set(&self.s.drill, true)?;
        Ok(())
    }

    /// Starts countersinking to `depth_mm` ([`CSK_DEPTH_MM`]).
    pub fn start_countersink(
        &self,
        img: &mut ProcessImage,
        depth_mm: f32,
    ) -> Result<(), DeviceError> {
        check_range(self.id(), "csk depth_mm", depth_mm, &CSK_DEPTH_MM)?;
        self.check_idle(img)?;
        img.set(&self.s.csk_set_mm, depth_mm)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.drill, false)?;
        img.set(&self.s.countersink, true)?;
        Ok(())
    }

    /// Drops the command bits: acknowledges `done`, or aborts a running
    /// operation.
    pub fn finish(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        img.set(&self.s.drill, false)?;
        img.set(&self.s.countersink, false)?;
        Ok(())
    }

    /// Drops the commands and raises `reset` to acknowledge a fault.
    pub fn acknowledge_fault(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        self.finish(img)?;
        img.set(&self.s.reset, true)?;
        Ok(())
    }

    /// The spindle's inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<SpindleStatus, DeviceError> {
        Ok(SpindleStatus {
            busy: img.get(&self.s.busy)?,
            done: img.get(&self.s.done)?,
            fault: img.get(&self.s.fault)?,
            fault_code: img.get(&self.s.fault_code)?,
            depth_mm: img.get(&self.s.depth_mm)?,
            csk_mm: img.get(&self.s.csk_mm)?,
            load_pct: img.get(&self.s.load_pct)?,
        })
    }

    /// `Err` with the typed error ([`DeviceError::SpindleJam`], ...) if the
    /// spindle reports a fault.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        check_fault(img, self.id(), &self.s.fault, &self.s.fault_code)
    }

    /// `Ok(true)` once the commanded operation is done; the fault's error
    /// if the spindle faulted.
    pub fn is_done(&self, img: &ProcessImage) -> Result<bool, DeviceError> {
        self.check(img)?;
        Ok(img.get(&self.s.done)?)
    }
}

// --------------------------------------------------------------- laser sensors

/// A robot's four laser displacement sensors on the pressure foot: raw
/// distances only (the normal is computed elsewhere). Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LaserSensors {
    robot: RobotId,
    s: LaserSignals,
}

device_block!(LaserSensors, LaserSignals, per robot "lasers");

/// What the laser sensors report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaserStatus {
    /// Distances, mm, sensors 1 to 4.
    pub distances_mm: [f32; 4],
    /// Whether each sensor sees the surface in range.
    pub valid: [bool; 4],
}

impl LaserSensors {
    fn id(&self) -> DeviceId {
        DeviceId::Lasers(self.robot)
    }

    fn names(&self) -> [(&str, &str); 4] {
        [
            (&self.s.valid1, &self.s.d1_mm),
            (&self.s.valid2, &self.s.d2_mm),
            (&self.s.valid3, &self.s.d3_mm),
            (&self.s.valid4, &self.s.d4_mm),
        ]
    }

    /// The sensors' inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<LaserStatus, DeviceError> {
        let mut st = LaserStatus {
            distances_mm: [0.0; 4],
            valid: [false; 4],
        };
        for ((valid, d), (v_name, d_name)) in st
            .valid
            .iter_mut()
            .zip(st.distances_mm.iter_mut())
            .zip(self.names())
        {
            *valid = img.get(v_name)?;
            *d = img.get(d_name)?;
        }
        Ok(st)
    }

    /// The four distances, mm; [`DeviceError::BadReading`] naming the first
    /// sensor that is invalid or not finite.
    pub fn read(&self, img: &ProcessImage) -> Result<[f32; 4], DeviceError> {
        let st = self.status(img)?;
        for ((valid, d), (_, d_name)) in st.valid.iter().zip(st.distances_mm).zip(self.names()) {
            if !valid || !d.is_finite() {
                return Err(DeviceError::BadReading {
                    device: self.id(),
                    signal: d_name.to_owned(),
                    value: f64::from(d),
                });
            }
        }
        Ok(st.distances_mm)
    }
}

// ---------------------------------------------------------------- line scanner

/// A robot's 2D line scanner: triggered, it reports the centre of the hole in
/// view. Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LineScanner {
    robot: RobotId,
    s: ScannerSignals,
}

device_block!(LineScanner, ScannerSignals, per robot "scanner");

/// A hole centre read by a line scanner, in the scanner's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HoleCentre {
    /// X, mm.
    pub x_mm: f32,
    /// Y, mm.
    pub y_mm: f32,
    /// The scanner's measurement counter.
    pub seq: u16,
}

impl LineScanner {
    fn id(&self) -> DeviceId {
        DeviceId::Scanner(self.robot)
    }

    /// Raises the trigger: the scanner measures and holds the result while
    /// the trigger stays high.
    pub fn trigger(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        Ok(img.set(&self.s.trigger, true)?)
    }

    /// Drops the trigger; the scanner drops `valid`.
    pub fn release(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        Ok(img.set(&self.s.trigger, false)?)
    }

    /// The hole centre once the scanner reports one, `None` before;
    /// [`DeviceError::BadReading`] if a coordinate is not finite.
    pub fn readout(&self, img: &ProcessImage) -> Result<Option<HoleCentre>, DeviceError> {
        if !img.get::<bool>(&self.s.valid)? {
            return Ok(None);
        }
        let centre = HoleCentre {
            x_mm: img.get(&self.s.x_mm)?,
            y_mm: img.get(&self.s.y_mm)?,
            seq: img.get(&self.s.seq)?,
        };
        for (v, name) in [(centre.x_mm, &self.s.x_mm), (centre.y_mm, &self.s.y_mm)] {
            if !v.is_finite() {
                return Err(DeviceError::BadReading {
                    device: self.id(),
                    signal: name.clone(),
                    value: f64::from(v),
                });
            }
        }
        Ok(Some(centre))
    }
}

// --------------------------------------------------------------------- EMR gun

/// A robot's electromagnetic riveting gun: fires a set energy. Signal map:
/// module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmrGun {
    robot: RobotId,
    s: EmrSignals,
}

device_block!(EmrGun, EmrSignals, per robot "emr");

/// What an EMR gun reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmrStatus {
    /// Charged and able to fire.
    pub ready: bool,
    /// Has fired on the current command.
    pub fired: bool,
    /// The gun reports a fault.
    pub fault: bool,
    /// Its fault code ([`fault_code`]).
    pub fault_code: u16,
    /// Energy delivered by the last shot, J.
    pub energy_j: f32,
}

impl EmrGun {
    fn id(&self) -> DeviceId {
        DeviceId::Emr(self.robot)
    }

    /// Checks the gun can take a fire command now: no fault, ready, not still
    /// showing the last shot.
    fn check_can_fire(&self, img: &ProcessImage, energy_j: f32) -> Result<(), DeviceError> {
        check_range(self.id(), "energy_j", energy_j, &EMR_ENERGY_J)?;
        self.check(img)?;
        if img.get::<bool>(&self.s.fired)? {
            return Err(DeviceError::Busy { device: self.id() });
        }
        if !img.get::<bool>(&self.s.ready)? {
            return Err(DeviceError::EmrNotReady { robot: self.robot });
        }
        Ok(())
    }

    fn arm(&self, img: &mut ProcessImage, energy_j: f32) -> Result<(), DeviceError> {
        img.set(&self.s.energy_set_j, energy_j)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.fire, true)?;
        Ok(())
    }

    /// Commands a shot of `energy_j` ([`EMR_ENERGY_J`]). Refused with
    /// [`DeviceError::EmrNotReady`] if the gun is not ready, the fault's error
    /// if faulted, [`DeviceError::Busy`] until the last shot is finished.
    /// To fire both sides in the same bus cycle use [`Devices::fire_both`].
    pub fn fire(&self, img: &mut ProcessImage, energy_j: f32) -> Result<(), DeviceError> {
        self.check_can_fire(img, energy_j)?;
        self.arm(img, energy_j)
    }

    /// Drops the fire command (acknowledges the shot); the gun recharges.
    pub fn finish(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        Ok(img.set(&self.s.fire, false)?)
    }

    /// Drops the fire command and raises `reset` to acknowledge a fault.
    pub fn acknowledge_fault(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        self.finish(img)?;
        img.set(&self.s.reset, true)?;
        Ok(())
    }

    /// The gun's inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<EmrStatus, DeviceError> {
        Ok(EmrStatus {
            ready: img.get(&self.s.ready)?,
            fired: img.get(&self.s.fired)?,
            fault: img.get(&self.s.fault)?,
            fault_code: img.get(&self.s.fault_code)?,
            energy_j: img.get(&self.s.energy_j)?,
        })
    }

    /// `Err` with the typed error ([`DeviceError::EmrNotReady`], ...) if the
    /// gun reports a fault.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        check_fault(img, self.id(), &self.s.fault, &self.s.fault_code)
    }

    /// The delivered energy, J, once the gun has fired; `None` before; the
    /// fault's error if faulted.
    pub fn delivered_j(&self, img: &ProcessImage) -> Result<Option<f32>, DeviceError> {
        self.check(img)?;
        if img.get::<bool>(&self.s.fired)? {
            Ok(Some(img.get(&self.s.energy_j)?))
        } else {
            Ok(None)
        }
    }
}

// ---------------------------------------------------------------- tool magazine

/// The cell's tool magazine: changes the pressure foot / tool on request.
/// Which robot docks is the motion layer's business. Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ToolMagazine {
    s: MagazineSignals,
}

device_block!(ToolMagazine, MagazineSignals, shared "magazine");

/// What the tool magazine reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MagazineStatus {
    /// Current tool number, 0 for none.
    pub tool: u16,
    /// A change is running.
    pub busy: bool,
    /// The requested change has finished.
    pub done: bool,
    /// The magazine reports a fault.
    pub fault: bool,
    /// Its fault code ([`fault_code`]).
    pub fault_code: u16,
}

impl ToolMagazine {
    /// Requests tool `tool` (1 or more). Refused while faulted or not idle.
    pub fn request(&self, img: &mut ProcessImage, tool: u16) -> Result<(), DeviceError> {
        check_nonzero(DeviceId::Magazine, "tool", tool)?;
        self.check(img)?;
        if img.get::<bool>(&self.s.busy)? || img.get::<bool>(&self.s.done)? {
            return Err(DeviceError::Busy {
                device: DeviceId::Magazine,
            });
        }
        img.set(&self.s.tool_req, tool)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.change, true)?;
        Ok(())
    }

    /// Drops the change command (acknowledges `done`).
    pub fn finish(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        Ok(img.set(&self.s.change, false)?)
    }

    /// Drops the command and raises `reset` to acknowledge a fault.
    pub fn acknowledge_fault(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        self.finish(img)?;
        img.set(&self.s.reset, true)?;
        Ok(())
    }

    /// The magazine's inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<MagazineStatus, DeviceError> {
        Ok(MagazineStatus {
            tool: img.get(&self.s.tool)?,
            busy: img.get(&self.s.busy)?,
            done: img.get(&self.s.done)?,
            fault: img.get(&self.s.fault)?,
            fault_code: img.get(&self.s.fault_code)?,
        })
    }

    /// `Err` with the typed error if the magazine reports a fault.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        check_fault(img, DeviceId::Magazine, &self.s.fault, &self.s.fault_code)
    }

    /// `Ok(true)` once the magazine reports `done` with the requested tool
    /// in place; the fault's error if faulted.
    pub fn is_done(&self, img: &ProcessImage) -> Result<bool, DeviceError> {
        self.check(img)?;
        Ok(img.get::<bool>(&self.s.done)?
            && img.get::<u16>(&self.s.tool)? == img.get::<u16>(&self.s.tool_req)?)
    }
}

// -------------------------------------------------------------- fastener feeder

/// The cell's fastener feeder: blows a fastener of a given type and length to
/// the end effector. Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FastenerFeeder {
    s: FeederSignals,
}

device_block!(FastenerFeeder, FeederSignals, shared "feeder");

/// A fastener to feed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fastener {
    /// The feeder's type code (1 or more).
    pub type_code: u16,
    /// Length, mm ([`FASTENER_LENGTH_MM`]).
    pub length_mm: f32,
}

/// What the fastener feeder reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeederStatus {
    /// A fastener is ready at the end effector.
    pub fed: bool,
    /// Feeding.
    pub busy: bool,
    /// The feeder reports a fault.
    pub fault: bool,
    /// Its fault code ([`fault_code`]).
    pub fault_code: u16,
    /// Fasteners left.
    pub remaining: u16,
}

impl FastenerFeeder {
    /// Requests `fastener`. Refused with [`DeviceError::FeederEmpty`] when
    /// empty, the fault's error when faulted, [`DeviceError::Busy`] when not
    /// idle.
    pub fn request(&self, img: &mut ProcessImage, fastener: Fastener) -> Result<(), DeviceError> {
        check_nonzero(DeviceId::Feeder, "type_code", fastener.type_code)?;
        check_range(
            DeviceId::Feeder,
            "length_mm",
            fastener.length_mm,
            &FASTENER_LENGTH_MM,
        )?;
        self.check(img)?;
        if img.get::<u16>(&self.s.remaining)? == 0 {
            return Err(DeviceError::FeederEmpty);
        }
        if img.get::<bool>(&self.s.busy)? || img.get::<bool>(&self.s.fed)? {
            return Err(DeviceError::Busy {
                device: DeviceId::Feeder,
            });
        }
        img.set(&self.s.type_code, fastener.type_code)?;
        img.set(&self.s.length_mm, fastener.length_mm)?;
        img.set(&self.s.reset, false)?;
        img.set(&self.s.feed, true)?;
        Ok(())
    }

    /// Drops the feed command (the fastener has been taken).
    pub fn finish(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        Ok(img.set(&self.s.feed, false)?)
    }

    /// Drops the command and raises `reset` to acknowledge a fault.
    pub fn acknowledge_fault(&self, img: &mut ProcessImage) -> Result<(), DeviceError> {
        self.finish(img)?;
        img.set(&self.s.reset, true)?;
        Ok(())
    }

    /// The feeder's inputs as of the last bus cycle.
    pub fn status(&self, img: &ProcessImage) -> Result<FeederStatus, DeviceError> {
        Ok(FeederStatus {
            fed: img.get(&self.s.fed)?,
            busy: img.get(&self.s.busy)?,
            fault: img.get(&self.s.fault)?,
            fault_code: img.get(&self.s.fault_code)?,
            remaining: img.get(&self.s.remaining)?,
        })
    }

    /// `Err` with the typed error ([`DeviceError::FeederEmpty`], ...) if the
    /// feeder reports a fault.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        check_fault(img, DeviceId::Feeder, &self.s.fault, &self.s.fault_code)
    }

    /// `Ok(true)` once a fastener is ready at the end effector; the fault's
    /// error if faulted.
    pub fn is_fed(&self, img: &ProcessImage) -> Result<bool, DeviceError> {
        self.check(img)?;
        Ok(img.get(&self.s.fed)?)
    }
}

// ------------------------------------------------------------ safety circuit

/// The safety PLC's status inputs: whether an emergency stop is pressed and
/// whether a guard (safety door, light curtain) is open. Read only: the
/// hardwired safety circuit stops the cell; the controller reads its state
/// (module docs, Safety inputs). Signal map: module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SafetyCircuit {
    s: SafetySignals,
}

device_block!(SafetyCircuit, SafetySignals, shared "safety");

/// What the safety circuit reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SafetyStatus {
    /// An emergency stop is pressed (the E-stop circuit is open).
    pub emergency_stop: bool,
    /// A guard is open: a safety door open or a light curtain interrupted.
    pub guard_open: bool,
}

impl SafetyStatus {
    /// Whether the circuit is closed: no E-stop pressed, every guard closed.
    pub fn is_closed(self) -> bool {
        !self.emergency_stop && !self.guard_open
    }
}

impl fmt::Display for SafetyStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match (self.emergency_stop, self.guard_open) {
            (false, false) => "closed",
            (true, false) => "emergency stop pressed",
            (false, true) => "guard open (safety door or light curtain)",
            (true, true) => "emergency stop pressed and guard open (safety door or light curtain)",
        })
    }
}

impl SafetyCircuit {
    /// The circuit's state as of the last bus cycle (a zero input reads as
    /// pressed and open).
    pub fn status(&self, img: &ProcessImage) -> Result<SafetyStatus, DeviceError> {
        Ok(SafetyStatus {
            emergency_stop: !img.get::<bool>(&self.s.estop_ok)?,
            guard_open: !img.get::<bool>(&self.s.guard_ok)?,
        })
    }

    /// `Err` with [`DeviceError::SafetyStop`] while the circuit is open.
    pub fn check(&self, img: &ProcessImage) -> Result<(), DeviceError> {
        let st = self.status(img)?;
        if st.is_closed() {
            Ok(())
        } else {
            Err(DeviceError::SafetyStop {
                emergency_stop: st.emergency_stop,
                guard_open: st.guard_open,
            })
        }
    }
}

// ------------------------------------------------------------------- the cell

/// The cell's default layout: every device's block one after another, as
/// tabled in the module docs, little-endian.
pub fn cell_layout() -> Result<Layout, LayoutError> {
    let mut signals = Vec::new();
    let (mut out, mut inp) = (0usize, 0usize);
    for robot in RobotId::ALL {
        signals.extend(PressureFoot::signals(robot, out, inp));
        out += PressureFoot::OUT_BYTES;
        inp += PressureFoot::IN_BYTES;
    }
    for robot in RobotId::ALL {
        signals.extend(Spindle::signals(robot, out, inp));
        out += Spindle::OUT_BYTES;
        inp += Spindle::IN_BYTES;
    }
    for robot in RobotId::ALL {
        signals.extend(LaserSensors::signals(robot, out, inp));
        out += LaserSensors::OUT_BYTES;
        inp += LaserSensors::IN_BYTES;
    }
    for robot in RobotId::ALL {
        signals.extend(LineScanner::signals(robot, out, inp));
        out += LineScanner::OUT_BYTES;
        inp += LineScanner::IN_BYTES;
    }
    for robot in RobotId::ALL {
        signals.extend(EmrGun::signals(robot, out, inp));
        out += EmrGun::OUT_BYTES;
        inp += EmrGun::IN_BYTES;
    }
    signals.extend(ToolMagazine::signals(out, inp));
    out += ToolMagazine::OUT_BYTES;
    inp += ToolMagazine::IN_BYTES;
    signals.extend(FastenerFeeder::signals(out, inp));
    out += FastenerFeeder::OUT_BYTES;
    inp += FastenerFeeder::IN_BYTES;
    signals.extend(SafetyCircuit::signals(out, inp));
    out += SafetyCircuit::OUT_BYTES;
    inp += SafetyCircuit::IN_BYTES;
    Layout::new(inp, out, signals)
}

/// All the cell's fieldbus devices over one process image and one backend.
///
/// Device handles are public fields indexed by [`RobotId::index`]; pass
/// `&mut devices.image` (or `&devices.image`) to their calls, then run
/// [`Devices::cycle`] to exchange the image with the bus:
///
/// ```
/// use devices::{cell_layout, Backend, DeviceError, Devices, RobotId};
///
/// /// A bus on which no device answers: every input reads zero.
/// struct Silent;
///
/// impl Backend for Silent {
///     fn exchange(&mut self, _outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
///         inputs.fill(0);
///         Ok(())
///     }
///     fn name(&self) -> &str {
///         "silent"
///     }
/// }
///
/// let layout = cell_layout()?;
/// let mut d = Devices::new(&layout, Silent)?;
/// let r1 = RobotId::One.index();
/// d.foot[r1].clamp(&mut d.image, 1000.0)?;
/// let clamped = d.cycle_until(5, "clamp", |d| d.foot[r1].clamped_within(&d.image, 950.0, 1050.0));
/// assert!(matches!(clamped, Err(DeviceError::Timeout { cycles: 5, .. })));
/// assert_eq!(d.cycles(), 5);
/// # Ok::<(), devices::DeviceError>(())
/// ```
///
/// `devices_sim::SimBus` is a backend whose devices all answer.
pub struct Devices<B: Backend = Box<dyn Backend>> {
    /// Pressure feet of robot 1 and robot 2.
    pub foot: [PressureFoot; 2],
    /// Spindles of robot 1 and robot 2.
    pub spindle: [Spindle; 2],
    /// Laser displacement sensors of robot 1 and robot 2.
    pub lasers: [LaserSensors; 2],
    /// Line scanners of robot 1 and robot 2.
    pub scanner: [LineScanner; 2],
    /// EMR guns of robot 1 and robot 2.
    pub emr: [EmrGun; 2],
    /// The tool magazine.
    pub magazine: ToolMagazine,
    /// The fastener feeder.
    pub feeder: FastenerFeeder,
    /// The safety PLC's status inputs.
    pub safety: SafetyCircuit,
    /// The process image every device call reads and writes.
    pub image: ProcessImage,
    backend: B,
    cycles: u64,
}

impl<B: Backend> fmt::Debug for Devices<B> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Devices")
            .field("backend", &self.backend.name())
            .field("cycles", &self.cycles)
            .finish_non_exhaustive()
    }
}

impl<B: Backend> Devices<B> {
    /// Binds every device to `layout` (checking all their signals) and
    /// builds a zeroed image over it, exchanged through `backend`.
    pub fn new(layout: &Layout, backend: B) -> Result<Self, DeviceError> {
        Ok(Devices {
            foot: [
                PressureFoot::bind(layout, RobotId::One)?,
                PressureFoot::bind(layout, RobotId::Two)?,
            ],
            spindle: [
                Spindle::bind(layout, RobotId::One)?,
                Spindle::bind(layout, RobotId::Two)?,
            ],
            lasers: [
                LaserSensors::bind(layout, RobotId::One)?,
                LaserSensors::bind(layout, RobotId::Two)?,
            ],
            scanner: [
                LineScanner::bind(layout, RobotId::One)?,
                LineScanner::bind(layout, RobotId::Two)?,
            ],
            emr: [
                EmrGun::bind(layout, RobotId::One)?,
                EmrGun::bind(layout, RobotId::Two)?,
            ],
            magazine: ToolMagazine::bind(layout)?,
            feeder: FastenerFeeder::bind(layout)?,
            safety: SafetyCircuit::bind(layout)?,
            image: ProcessImage::new(layout),
            backend,
            cycles: 0,
        })
    }

    /// Runs one bus exchange: sends the outputs, receives the inputs.
    pub fn cycle(&mut self) -> Result<(), DeviceError> {
        let (outputs, inputs) = self.image.exchange_areas();
        self.backend.exchange(outputs, inputs)?;
        self.cycles = self.cycles.saturating_add(1);
        Ok(())
    }

    /// Runs bus cycles until `done` returns `Ok(true)` and returns how many
    /// ran; `done`'s error as soon as it returns one, and
    /// [`DeviceError::Timeout`] after `max_cycles` cycles.
    pub fn cycle_until(
        &mut self,
        max_cycles: u64,
        waiting_for: &'static str,
        mut done: impl FnMut(&Self) -> Result<bool, DeviceError>,
    ) -> Result<u64, DeviceError> {
        for n in 1..=max_cycles {
            self.cycle()?;
            if done(self)? {
                return Ok(n);
            }
        }
        Err(DeviceError::Timeout {
            cycles: max_cycles,
            waiting_for,
        })
    }

    /// [`Devices::cycle_until`] that also stops with
    /// [`DeviceError::SafetyStop`] as soon as a cycle's inputs show the
    /// safety circuit open: a device the safety circuit has stopped will not
    /// finish what it was waiting for.
    pub fn cycle_while_safe(
        &mut self,
        max_cycles: u64,
        waiting_for: &'static str,
        mut done: impl FnMut(&Self) -> Result<bool, DeviceError>,
    ) -> Result<u64, DeviceError> {
        self.cycle_until(max_cycles, waiting_for, |d| {
            d.safety.check(&d.image)?;
            done(d)
        })
    }

    /// Arms both EMR guns in the same output image, so they fire on the same
    /// bus cycle; either both are armed or, on any error, neither.
    pub fn fire_both(&mut self, energy_j: [f32; 2]) -> Result<(), DeviceError> {
        let [e1, e2] = energy_j;
        let [g1, g2] = &self.emr;
        g1.check_can_fire(&self.image, e1)?;
        g2.check_can_fire(&self.image, e2)?;
        g1.arm(&mut self.image, e1)?;
        g2.arm(&mut self.image, e2)?;
        Ok(())
    }

    /// Zeroes every output: all commands off. The fault reaction of last
    /// resort; the next [`Devices::cycle`] sends it.
    pub fn stop_all(&mut self) {
        self.image.clear_outputs();
    }

    /// Bus cycles run so far.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// The backend.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The backend, mutably (e.g. to inject faults into a simulator).
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }
}
