//! The Tandem cell's fieldbus side: end effectors, tool magazine and fastener
//! feeder as typed devices over a process image, exchanged through a
//! pluggable bus backend.
//!
//! The crate has these layers, each its own module:
//!
//! - [`process_image`]: named, typed signals laid out in an input and an
//!   output byte area ([`Layout`], [`ProcessImage`]), what a fieldbus PDO or
//!   a Modbus register map is.
//! - [`backend`]: the [`Backend`] trait, one bus cycle (write outputs, read
//!   inputs), and the area-size check every backend makes.
//! - [`device`]: the devices ([`PressureFoot`], [`Spindle`], [`LaserSensors`],
//!   [`LineScanner`], [`EmrGun`], [`ToolMagazine`], [`FastenerFeeder`]) and
//!   the safety PLC's status inputs ([`SafetyCircuit`]) with
//!   their signal maps, the cell's layout ([`cell_layout`]) and the
//!   [`Devices`] aggregate over one image and one backend.
//! - [`on_thread`]: [`on_thread::OnThread`], any backend on its own thread.
//!
//! The backends are crates of their own: `devices-modbus` (Modbus TCP),
//! `devices-ethercat` (EtherCAT, ethercrab) and, for the digital twin,
//! `devices-sim` (the simulated devices, with noise and fault injection, and
//! their Modbus TCP server). This crate opens no socket and simulates
//! nothing; it does not sequence a hole (the workflow does), nor compute
//! normals from laser distances.
//!
//! A backend is whatever moves the two areas; here one whose only device is
//! robot 1's pressure foot, clamping at once at the force asked:
//!
//! ```
//! use devices::backend::check_area_sizes;
//! use devices::{cell_layout, Backend, DeviceError, Devices, ProcessImage, RobotId};
//!
//! /// The device side of the bus: reads the outputs and writes the inputs
//! /// by signal name.
//! struct Foot1 {
//!     image: ProcessImage,
//! }
//!
//! impl Backend for Foot1 {
//!     fn exchange(&mut self, outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
//!         let sizes = (self.image.outputs().len(), self.image.inputs().len());
//!         check_area_sizes("foot1", sizes, outputs, inputs)?;
//!         self.image.outputs_mut().copy_from_slice(outputs);
//!         let clamp: bool = self.image.get("foot1.clamp")?;
//!         let force_n: f32 = self.image.get("foot1.force_set_n")?;
//!         self.image.set_input("foot1.clamped", clamp)?;
//!         self.image.set_input("foot1.force_n", if clamp { force_n } else { 0.0 })?;
//!         inputs.copy_from_slice(self.image.inputs());
//!         Ok(())
//!     }
//!     fn name(&self) -> &str {
//!         "foot1"
//!     }
//! }
//!
//! let layout = cell_layout()?;
//! let mut d = Devices::new(&layout, Foot1 { image: ProcessImage::new(&layout) })?;
//! let r1 = RobotId::One.index();
//! d.foot[r1].clamp(&mut d.image, 1000.0)?;
//! // Nothing has crossed the bus yet.
//! assert!(!d.foot[r1].clamped_within(&d.image, 950.0, 1050.0)?);
//! d.cycle()?;
//! assert!(d.foot[r1].clamped_within(&d.image, 950.0, 1050.0)?);
//! # Ok::<(), devices::DeviceError>(())
//! ```

pub mod backend;
pub mod device;
mod error;
pub mod on_thread;
pub mod process_image;

pub use backend::Backend;
pub use device::{
    DeviceId, Devices, DrillParams, EmrGun, EmrStatus, Fastener, FastenerFeeder, FeederStatus,
    FootStatus, HoleCentre, LaserSensors, LaserStatus, LineScanner, MagazineStatus, PressureFoot,
    RobotId, SafetyCircuit, SafetyStatus, Spindle, SpindleStatus, ToolMagazine, cell_layout,
    fault_code,
};
pub use error::{BusSource, DeviceError};
pub use process_image::{
    ByteOrder, Direction, ImageError, Layout, LayoutError, ProcessImage, Signal, SignalKind,
    SignalType, Value,
};
