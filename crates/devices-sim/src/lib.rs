//! The Tandem cell's devices as a digital twin: the device side of the bus,
//! simulated, so that the cell controller runs its real device code (the
//! `devices` crate, and the Modbus backend) against no hardware.
//!
//! - [`bus`]: [`SimBus`], every device of the cell's signal map (pressure
//!   feet, spindles, lasers, line scanners, EMR guns, tool magazine, fastener
//!   feeder, the safety PLC's E-stop and guard inputs) with plausible
//!   dynamics and noise under a seed, fault injection ([`Fault`], and a
//!   [`SafetyPanel`] to press the E-stop and open a guard) and the sensor feed ([`SimBus::set_laser_distances`],
//!   [`SimBus::set_scanner_reading`], [`Noise`]). It is a
//!   [`devices::Backend`], so [`devices::Devices`] drives it like a bus.
//! - [`modbus`]: [`modbus::ModbusSim`], a [`SimBus`] as a Modbus TCP server
//!   with the register map the Modbus backend (`devices-modbus`) uses, block
//!   or per-signal (`tandem device-sim`).
//!
//! The crate stands apart from `sim`, the twin of the robots, the laser
//! tracker, the panel and the sensor geometry: that crate is geometry and
//! noise with no fieldbus type and no socket, this one is the fieldbus side
//! of the twin, on `devices` and `devices-modbus`. What the geometry measures
//! (laser distances, hole centres) reaches the simulated devices through the
//! sensor feed, set by the caller that owns both. A simulated EtherCAT
//! segment, which plays the bus rather than the devices, is
//! `devices_ethercat::sim`'s.
//!
//! ```
//! use devices::{cell_layout, Devices, DrillParams, RobotId};
//! use devices_sim::{SimBus, SimConfig};
//!
//! let layout = cell_layout()?;
//! let mut d = Devices::new(&layout, SimBus::new(&layout, SimConfig::instant(), 42)?)?;
//! let (r1, r2) = (RobotId::One.index(), RobotId::Two.index());
//!
//! // Both feet clamp; the band check holds once the force has settled.
//! d.foot[r1].clamp(&mut d.image, 1000.0)?;
//! d.foot[r2].clamp(&mut d.image, 1000.0)?;
//! d.cycle_until(10, "clamp", |d| d.foot[r1].clamped_within(&d.image, 950.0, 1050.0))?;
//!
//! // Robot 1 drills.
//! let params = DrillParams { diameter_mm: 4.8, depth_mm: 6.35, feed_mm_min: 300.0 };
//! d.spindle[r1].start_drill(&mut d.image, params)?;
//! d.cycle_until(10, "drill", |d| d.spindle[r1].is_done(&d.image))?;
//! let depth = d.spindle[r1].status(&d.image)?.depth_mm;
//! assert!((depth - 6.35).abs() < 0.1);
//! # Ok::<(), devices::DeviceError>(())
//! ```

pub mod bus;
pub mod modbus;

pub use bus::{Fault, Noise, SafetyPanel, SimBus, SimConfig};
