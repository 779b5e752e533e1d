//! The simulation backend: every device of the cell's signal map, with
//! plausible dynamics and noise, deterministic under a seed.
//!
//! This module owns [`SimBus`], its [`SimConfig`], the fault injection API
//! ([`Fault`]) and the sensor feed ([`SimBus::set_laser_distances`],
//! [`SimBus::set_scanner_reading`], [`Noise`]). It stands on the device side
//! of the bus: it reads the controller's outputs by signal name, steps each
//! device model and writes the inputs. It does not model robots, the panel or
//! the sensor geometry (that is the `sim` crate's digital twin): the laser
//! distances and the hole centre each scanner reports are true values set
//! from outside (from [`SimConfig::laser_mm`] and
//! [`SimConfig::hole_centre_mm`] until a caller such as the twin sets them),
//! plus the configured noise unless the caller asks for none.
//!
//! # Time
//!
//! Each [`exchange`](devices::Backend::exchange) is one bus cycle. By default a
//! cycle advances simulated time by [`SimConfig::cycle_s`]; after
//! [`SimBus::set_time`] the caller owns the clock and exchanges advance it
//! only by what `set_time` moved it. With [`SimConfig::instant`] every
//! operation completes in the cycle that starts it (tool changes too), for
//! fast workflow tests.
//!
//! # Models (per cycle)
//!
//! - Pressure foot: force follows the setpoint as a first-order lag
//!   ([`SimConfig::clamp_tau_s`]), measured with 1 % noise; `clamped` once
//!   within 2 % of the setpoint; stack thickness the true value
//!   ([`SimBus::set_stack_mm`]) with 0.01 mm noise while clamped.
//! - Spindle: drilling advances at the commanded feed, countersinking at
//!   [`SimConfig::csk_feed_mm_min`]; measured depths with 0.02 mm noise.
//! - Lasers and line scanner: the values set, with noise ([`Noise`]); the
//!   scanner takes [`SimConfig::scan_time_s`] per measurement and reports the
//!   hole centre set when the measurement ends; with no hole set it keeps
//!   measuring and never reports `valid`, as a real one with nothing in view.
//! - EMR gun: fires on the rising edge of `fire` when ready, delivering the
//!   setpoint within ±2 %; recharges for [`SimConfig::emr_recharge_s`].
//! - Tool magazine: a change takes [`SimConfig::tool_change_cycles`] cycles,
//!   counting the one that sees the request.
//! - Feeder: a feed takes [`SimConfig::feed_time_s`] and decrements the
//!   count; a feed requested while empty latches
//!   [`fault_code::FEEDER_EMPTY`] until refilled.
//!
//! - Safety circuit: closed (`estop_ok` and `guard_ok` true) unless an
//!   emergency stop is pressed or a guard opened, by [`Fault::EmergencyStop`]
//!   and [`Fault::GuardOpen`] until [`SimBus::clear`], or through the
//!   [`SafetyPanel`] a test keeps after handing the bus to a controller.
//!   The simulated devices do not stop by themselves when it opens (on a
//!   cell the hardwired circuit stops them); the controller reads it.
//!
//! Out-of-range or non-finite setpoints latch [`fault_code::PARAM`] (cleared
//! by the device's `reset`), as a real drive rejects a parameter; arbitrary
//! output bytes never panic the simulator.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use devices::backend::{Backend, check_area_sizes};
use devices::device::{
    CLAMP_FORCE_N, CSK_DEPTH_MM, DRILL_DEPTH_MM, DRILL_DIAMETER_MM, DRILL_FEED_MM_MIN,
    EMR_ENERGY_J, EmrGun, FASTENER_LENGTH_MM, FastenerFeeder, LaserSensors, LineScanner,
    PressureFoot, RobotId, SafetyCircuit, Spindle, ToolMagazine, fault_code,
};
use devices::{DeviceError, Layout, ProcessImage};

/// Parameters of the simulated devices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Complete every operation in the cycle that starts it.
    pub instant: bool,
    /// Simulated time per exchange while the bus owns the clock, s.
    pub cycle_s: f64,
    /// Time constant of the clamp force, s.
    pub clamp_tau_s: f64,
    /// Relative noise (1 sigma) of the measured clamp force.
    pub clamp_noise_rel: f64,
    /// True stack thickness, mm.
    pub stack_mm: f64,
    /// Noise (1 sigma) of the measured stack thickness, mm.
    pub stack_noise_mm: f64,
    /// Noise (1 sigma) of measured drilled and countersink depths, mm.
    pub depth_noise_mm: f64,
    /// Feed of the countersink stroke, mm/min.
    pub csk_feed_mm_min: f64,
    /// True laser distances per robot, mm, sensors 1 to 4.
    pub laser_mm: [[f64; 4]; 2],
    /// Noise (1 sigma) of the laser distances, mm.
    pub laser_noise_mm: f64,
    /// True hole centre seen by each robot's line scanner, mm (x, y).
    pub hole_centre_mm: [[f64; 2]; 2],
    /// Noise (1 sigma) of the hole centre, mm.
    pub scanner_noise_mm: f64,
    /// Time per scanner measurement, s.
    pub scan_time_s: f64,
    /// Delivered EMR energy lies within this fraction of the setpoint.
    pub emr_energy_tol_rel: f64,
    /// EMR recharge time after a shot, s.
    pub emr_recharge_s: f64,
    /// Fasteners in the feeder at start.
    pub feeder_count: u16,
    /// Time per feed, s.
    pub feed_time_s: f64,
    /// Tool slots in the magazine (tools 1..=slots exist).
    pub magazine_slots: u16,
    /// Tool mounted at start (0: none).
    pub initial_tool: u16,
    /// Bus cycles per tool change.
    pub tool_change_cycles: u32,
}

impl Default for SimConfig {
    /// Plausible real-time values: 4 ms cycle, 0.15 s clamp lag, 1 % force
    /// noise, 6.35 mm stack, 0.5 s EMR recharge, 50-cycle tool change.
    fn default() -> Self {
        SimConfig {
            instant: false,
            cycle_s: 0.004,
            clamp_tau_s: 0.15,
            clamp_noise_rel: 0.01,
            stack_mm: 6.35,
            stack_noise_mm: 0.01,
            depth_noise_mm: 0.02,
            csk_feed_mm_min: 120.0,
            laser_mm: [[30.0; 4]; 2],
            laser_noise_mm: 0.005,
            hole_centre_mm: [[0.0; 2]; 2],
            scanner_noise_mm: 0.01,
            scan_time_s: 0.05,
            emr_energy_tol_rel: 0.02,
            emr_recharge_s: 0.5,
            feeder_count: 200,
            feed_time_s: 0.3,
            magazine_slots: 8,
            initial_tool: 1,
            tool_change_cycles: 50,
        }
    }
}

impl SimConfig {
    /// The default configuration in instant mode.
    pub fn instant() -> Self {
        SimConfig {
            instant: true,
            ..SimConfig::default()
        }
    }

    fn validate(&self) -> Result<(), DeviceError> {
        let positive = [
            ("cycle_s", self.cycle_s),
            ("clamp_tau_s", self.clamp_tau_s),
            ("csk_feed_mm_min", self.csk_feed_mm_min),
        ];
        let non_negative = [
            ("clamp_noise_rel", self.clamp_noise_rel),
            ("stack_mm", self.stack_mm),
            ("stack_noise_mm", self.stack_noise_mm),
            ("depth_noise_mm", self.depth_noise_mm),
            ("laser_noise_mm", self.laser_noise_mm),
            ("scanner_noise_mm", self.scanner_noise_mm),
            ("scan_time_s", self.scan_time_s),
            ("emr_energy_tol_rel", self.emr_energy_tol_rel),
            ("emr_recharge_s", self.emr_recharge_s),
            ("feed_time_s", self.feed_time_s),
        ];
        for (what, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(DeviceError::InvalidConfig { what, value });
            }
        }
        for (what, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DeviceError::InvalidConfig { what, value });
            }
        }
        for value in self.laser_mm.iter().flatten() {
            if !value.is_finite() {
                return Err(DeviceError::InvalidConfig {
                    what: "laser_mm",
                    value: *value,
                });
            }
        }
        for value in self.hole_centre_mm.iter().flatten() {
            if !value.is_finite() {
                return Err(DeviceError::InvalidConfig {
                    what: "hole_centre_mm",
                    value: *value,
                });
            }
        }
        if self.initial_tool > self.magazine_slots {
            return Err(DeviceError::InvalidConfig {
                what: "initial_tool",
                value: f64::from(self.initial_tool),
            });
        }
        Ok(())
    }
}

/// Whether a sensor value set on the simulator is reported with the
/// simulator's measurement noise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum Noise {
    /// Each reading is the value set plus normal noise of the configured
    /// sigma ([`SimConfig::laser_noise_mm`], [`SimConfig::scanner_noise_mm`]).
    #[default]
    Added,
    /// Each reading is exactly the value set (rounded to the signal's `f32`):
    /// for a caller with a noise model of its own, such as the digital
    /// twin's sensors.
    Off,
}

/// What one robot's laser sensors see: the true distance of each sensor,
/// `None` for a sensor with no surface in range.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LaserTruth {
    mm: [Option<f64>; 4],
    noise: Noise,
}

/// A fault to inject into the simulated devices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Fault {
    /// The robot's spindle jams now: it stops and latches
    /// [`fault_code::SPINDLE_JAM`] until its `reset`.
    SpindleJam(RobotId),
    /// The feeder runs dry now: the count drops to zero and
    /// [`fault_code::FEEDER_EMPTY`] holds until [`SimBus::refill`].
    FeederEmpty,
    /// The robot's pressure foot loses its clamp now: force drops, `clamped`
    /// clears, [`fault_code::CLAMP_LOST`] latches until its `reset`.
    ClampLost(RobotId),
    /// The robot's EMR gun cannot charge: not ready, with
    /// [`fault_code::EMR_NOT_READY`], until [`SimBus::clear`].
    EmrNotReady(RobotId),
    /// One laser sensor (1..=4) of the robot loses the surface: invalid until
    /// [`SimBus::clear`]. Other sensor numbers are ignored.
    LaserBlocked {
        /// The robot.
        robot: RobotId,
        /// Sensor number, 1..=4.
        sensor: u8,
    },
    /// An emergency stop is pressed: the safety PLC's `estop_ok` drops
    /// until [`SimBus::clear`] (released and the circuit reset).
    EmergencyStop,
    /// A guard opens (a safety door, a light curtain): `guard_ok` drops
    /// until [`SimBus::clear`].
    GuardOpen,
}

/// The cell's E-stop buttons and guards on the simulated bus, shared with
/// every clone of the [`SimBus`] it came from ([`SimBus::safety_panel`]):
/// a test keeps it to press the E-stop or open a guard while a controller
/// owns the bus.
#[derive(Debug, Clone, Default)]
pub struct SafetyPanel(Arc<AtomicU8>);

/// [`SafetyPanel`]'s bit for a pressed E-stop.
const PANEL_ESTOP: u8 = 1;
/// [`SafetyPanel`]'s bit for an open guard.
const PANEL_GUARD: u8 = 2;

impl SafetyPanel {
    fn set(&self, bit: u8, on: bool) {
        if on {
            self.0.fetch_or(bit, Ordering::SeqCst);
        } else {
            self.0.fetch_and(!bit, Ordering::SeqCst);
        }
    }

    /// Presses (`true`) or releases and resets (`false`) the emergency stop.
    pub fn set_emergency_stop(&self, pressed: bool) {
        self.set(PANEL_ESTOP, pressed);
    }

    /// Opens (`true`) or closes (`false`) a guard.
    pub fn set_guard_open(&self, open: bool) {
        self.set(PANEL_GUARD, open);
    }

    /// An E-stop is pressed.
    pub fn emergency_stop(&self) -> bool {
        self.0.load(Ordering::SeqCst) & PANEL_ESTOP != 0
    }

    /// A guard is open.
    pub fn guard_open(&self) -> bool {
        self.0.load(Ordering::SeqCst) & PANEL_GUARD != 0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Idle,
    Running { left: f64 },
    Done,
}

#[derive(Debug, Clone)]
struct FootSim {
    force_n: f64,
    latched: u16,
}

#[derive(Debug, Clone)]
struct SpindleSim {
    op: Op,
    countersinking: bool,
    progress_mm: f64,
    target_mm: f64,
    rate_mm_s: f64,
    depth_mm: f32,
    csk_mm: f32,
    load_pct: f32,
    latched: u16,
    prev_drill: bool,
    prev_csk: bool,
}

#[derive(Debug, Clone)]
struct ScannerSim {
    op: Op,
    /// The hole centre the next measurement finds, `None`: no hole in view.
    hole: Option<[f64; 2]>,
    noise: Noise,
    seq: u16,
    x_mm: f32,
    y_mm: f32,
    prev_trigger: bool,
}

#[derive(Debug, Clone)]
struct EmrSim {
    charge_left_s: f64,
    fired: bool,
    energy_j: f32,
    latched: u16,
    not_ready: bool,
    prev_fire: bool,
}

#[derive(Debug, Clone)]
struct MagazineSim {
    tool: u16,
    target: u16,
    left_cycles: u32,
    busy: bool,
    done: bool,
    latched: u16,
    prev_change: bool,
}

#[derive(Debug, Clone)]
struct FeederSim {
    op: Op,
    remaining: u16,
    latched: u16,
    prev_feed: bool,
}

/// The bound device handles, for their signal names.
#[derive(Debug, Clone)]
struct Names {
    foot: [PressureFoot; 2],
    spindle: [Spindle; 2],
    lasers: [LaserSensors; 2],
    scanner: [LineScanner; 2],
    emr: [EmrGun; 2],
    magazine: ToolMagazine,
    feeder: FastenerFeeder,
    safety: SafetyCircuit,
}

/// The simulation backend: a [`Backend`] whose devices are models.
///
/// ```
/// use devices::{cell_layout, DrillParams, Devices};
/// use devices_sim::{SimBus, SimConfig};
///
/// let layout = cell_layout()?;
/// let mut d = Devices::new(&layout, SimBus::new(&layout, SimConfig::default(), 1)?)?;
/// let drill = DrillParams { diameter_mm: 4.8, depth_mm: 6.0, feed_mm_min: 600.0 };
/// d.spindle[0].start_drill(&mut d.image, drill)?;
/// // 6 mm at 10 mm/s takes 0.6 s: 150 cycles of 4 ms.
/// let cycles = d.cycle_until(1000, "drill done", |d| d.spindle[0].is_done(&d.image))?;
/// assert!((140..=160).contains(&cycles));
/// # Ok::<(), devices::DeviceError>(())
/// ```
#[derive(Debug, Clone)]
pub struct SimBus {
    config: SimConfig,
    rng: ChaCha8Rng,
    image: ProcessImage,
    names: Names,
    foot: [FootSim; 2],
    spindle: [SpindleSim; 2],
    lasers: [LaserTruth; 2],
    laser_blocked: [[bool; 4]; 2],
    scanner: [ScannerSim; 2],
    emr: [EmrSim; 2],
    magazine: MagazineSim,
    feeder: FeederSim,
    panel: SafetyPanel,
    now_s: f64,
    last_s: f64,
    external_clock: bool,
    exchanges: u64,
}

impl SimBus {
    /// A simulator for the devices of `layout` (which must carry every
    /// device's signal map), seeded with `seed`.
    pub fn new(layout: &Layout, config: SimConfig, seed: u64) -> Result<Self, DeviceError> {
        config.validate()?;
        let names = Names {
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
        };
        let foot = FootSim {
            force_n: 0.0,
            latched: fault_code::NONE,
        };
        let spindle = SpindleSim {
            op: Op::Idle,
            countersinking: false,
            progress_mm: 0.0,
            target_mm: 0.0,
            rate_mm_s: 0.0,
            depth_mm: 0.0,
            csk_mm: 0.0,
            load_pct: 0.0,
            latched: fault_code::NONE,
            prev_drill: false,
            prev_csk: false,
        };
        let scanner = |robot: RobotId| ScannerSim {
            op: Op::Idle,
            hole: config.hole_centre_mm.get(robot.index()).copied(),
            noise: Noise::Added,
            seq: 0,
            x_mm: 0.0,
            y_mm: 0.0,
            prev_trigger: false,
        };
        let emr = EmrSim {
            charge_left_s: 0.0,
            fired: false,
            energy_j: 0.0,
            latched: fault_code::NONE,
            not_ready: false,
            prev_fire: false,
        };
        Ok(SimBus {
            rng: ChaCha8Rng::seed_from_u64(seed),
            image: ProcessImage::new(layout),
            names,
            foot: [foot.clone(), foot],
            spindle: [spindle.clone(), spindle],
            lasers: config.laser_mm.map(|mm| LaserTruth {
                mm: mm.map(Some),
                noise: Noise::Added,
            }),
            laser_blocked: [[false; 4]; 2],
            scanner: RobotId::ALL.map(scanner),
            emr: [emr.clone(), emr],
            magazine: MagazineSim {
                tool: config.initial_tool,
                target: config.initial_tool,
                left_cycles: 0,
                busy: false,
                done: false,
                latched: fault_code::NONE,
                prev_change: false,
            },
            feeder: FeederSim {
                op: Op::Idle,
                remaining: config.feeder_count,
                latched: fault_code::NONE,
                prev_feed: false,
            },
            panel: SafetyPanel::default(),
            config,
            now_s: 0.0,
            last_s: 0.0,
            external_clock: false,
            exchanges: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Injects `fault`; it shows in the inputs from the next exchange on.
    pub fn inject(&mut self, fault: Fault) {
        match fault {
            Fault::SpindleJam(r) => {
                if let Some(s) = self.spindle.get_mut(r.index()) {
                    s.latched = fault_code::SPINDLE_JAM;
                    s.op = Op::Idle;
                    s.load_pct = 130.0;
                }
            }
            Fault::FeederEmpty => {
                self.feeder.remaining = 0;
                self.feeder.latched = fault_code::FEEDER_EMPTY;
                self.feeder.op = Op::Idle;
            }
            Fault::ClampLost(r) => {
                if let Some(f) = self.foot.get_mut(r.index()) {
                    f.latched = fault_code::CLAMP_LOST;
                    f.force_n = 0.0;
                }
            }
            Fault::EmrNotReady(r) => {
                if let Some(e) = self.emr.get_mut(r.index()) {
                    e.not_ready = true;
                }
            }
            Fault::LaserBlocked { robot, sensor } => {
                if let Some(b) = self
                    .laser_blocked
                    .get_mut(robot.index())
                    .and_then(|b| b.get_mut(usize::from(sensor).wrapping_sub(1)))
                {
                    *b = true;
                }
            }
            Fault::EmergencyStop => self.panel.set_emergency_stop(true),
            Fault::GuardOpen => self.panel.set_guard_open(true),
        }
    }

    /// The E-stops and guards of this bus, for a test to press and open
    /// while a controller owns the bus.
    pub fn safety_panel(&self) -> SafetyPanel {
        self.panel.clone()
    }

    /// The bus with `panel` as its E-stops and guards (one a caller made
    /// before the bus, to keep).
    pub fn with_safety_panel(mut self, panel: SafetyPanel) -> Self {
        self.panel = panel;
        self
    }

    /// Removes a lasting injected condition: the EMR charger works again, a
    /// laser sees the surface again, the feeder is refilled to
    /// [`SimConfig::feeder_count`], the E-stop is released (and the safety
    /// circuit reset), the guard closed. Latched faults (jam, clamp lost) stay
    /// until the device's `reset`.
    pub fn clear(&mut self, fault: Fault) {
        match fault {
            Fault::EmrNotReady(r) => {
                if let Some(e) = self.emr.get_mut(r.index()) {
                    e.not_ready = false;
                }
            }
            Fault::LaserBlocked { robot, sensor } => {
                if let Some(b) = self
                    .laser_blocked
                    .get_mut(robot.index())
                    .and_then(|b| b.get_mut(usize::from(sensor).wrapping_sub(1)))
                {
                    *b = false;
                }
            }
            Fault::FeederEmpty => self.refill(self.config.feeder_count),
            Fault::EmergencyStop => self.panel.set_emergency_stop(false),
            Fault::GuardOpen => self.panel.set_guard_open(false),
            Fault::SpindleJam(_) | Fault::ClampLost(_) => {}
        }
    }

    /// Sets the feeder's count to `count`; a refill clears the empty fault.
    pub fn refill(&mut self, count: u16) {
        self.feeder.remaining = count;
        if count > 0 && self.feeder.latched == fault_code::FEEDER_EMPTY {
            self.feeder.latched = fault_code::NONE;
        }
    }

    /// Sets the true stack thickness, mm; ignored unless finite and not
    /// negative.
    pub fn set_stack_mm(&mut self, mm: f64) {
        if mm.is_finite() && mm >= 0.0 {
            self.config.stack_mm = mm;
        }
    }

    /// Sets what the laser sensors of `robot` see from the next exchange
    /// on: the true distance of each of sensors 1 to 4, mm, `None` for a
    /// sensor with no surface in range (it reports invalid), reported with
    /// or without the simulator's noise. A sensor blocked by
    /// [`Fault::LaserBlocked`] stays invalid until cleared.
    ///
    /// # Errors
    /// [`DeviceError::InvalidConfig`] for a distance that is not finite;
    /// nothing is changed then.
    pub fn set_laser_distances(
        &mut self,
        robot: RobotId,
        mm: [Option<f64>; 4],
        noise: Noise,
    ) -> Result<(), DeviceError> {
        if let Some(&value) = mm.iter().flatten().find(|v| !v.is_finite()) {
            return Err(DeviceError::InvalidConfig {
                what: "laser distance",
                value,
            });
        }
        if let Some(l) = self.lasers.get_mut(robot.index()) {
            *l = LaserTruth { mm, noise };
        }
        Ok(())
    }

    /// Sets the hole centre, mm (x, y, in the scanner's frame), that the line
    /// scanner of `robot` finds at the end of its next measurement, `None`
    /// for no hole in view (a triggered scanner then keeps measuring and
    /// never reports `valid`), reported with or without the simulator's
    /// noise. A result already reported stays until the trigger drops.
    ///
    /// # Errors
    /// [`DeviceError::InvalidConfig`] for a coordinate that is not finite;
    /// nothing is changed then.
    pub fn set_scanner_reading(
        &mut self,
        robot: RobotId,
        centre_mm: Option<[f64; 2]>,
        noise: Noise,
    ) -> Result<(), DeviceError> {
        if let Some(&value) = centre_mm.iter().flatten().find(|v| !v.is_finite()) {
            return Err(DeviceError::InvalidConfig {
                what: "hole centre",
                value,
            });
        }
        if let Some(st) = self.scanner.get_mut(robot.index()) {
            st.hole = centre_mm;
            st.noise = noise;
        }
        Ok(())
    }

    /// Takes over the clock: simulated time is now `t_s` seconds, and
    /// exchanges no longer advance it by themselves. A time that is not
    /// finite or earlier than the current one leaves the time unchanged.
    pub fn set_time(&mut self, t_s: f64) {
        self.external_clock = true;
        if t_s.is_finite() && t_s >= self.now_s {
            self.now_s = t_s;
        }
    }

    /// The force robot `robot`'s pressure foot truly pushes with now (N,
    /// without the measurement's noise; 0 when unclamped): what the twin's
    /// robot and skin are loaded with.
    pub fn foot_force_n(&self, robot: RobotId) -> f64 {
        self.foot.get(robot.index()).map_or(0.0, |f| f.force_n)
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.now_s
    }

    /// Exchanges run so far.
    pub fn exchanges(&self) -> u64 {
        self.exchanges
    }

    /// The current tool in the magazine model.
    pub fn tool(&self) -> u16 {
        self.magazine.tool
    }

    /// Fasteners left in the feeder model.
    pub fn fasteners_left(&self) -> u16 {
        self.feeder.remaining
    }

    fn gauss(&mut self) -> f64 {
        self.rng.sample(StandardNormal)
    }

    fn step_all(&mut self) -> Result<(), DeviceError> {
        if !self.external_clock {
            self.now_s += self.config.cycle_s;
        }
        let dt = (self.now_s - self.last_s).max(0.0);
        self.last_s = self.now_s;
        for r in RobotId::ALL {
            self.step_foot(r, dt)?;
            self.step_spindle(r, dt)?;
            self.step_lasers(r)?;
            self.step_scanner(r, dt)?;
            self.step_emr(r, dt)?;
        }
        self.step_magazine()?;
        self.step_feeder(dt)?;
        let s = self.names.safety.signal_names();
        self.image
            .set_input(&s.estop_ok, !self.panel.emergency_stop())?;
        self.image
            .set_input(&s.guard_ok, !self.panel.guard_open())?;
        Ok(())
    }

    fn step_foot(&mut self, r: RobotId, dt: f64) -> Result<(), DeviceError> {
        let i = r.index();
        let (noise_force, noise_stack) = (self.gauss(), self.gauss());
        let (instant, tau) = (self.config.instant, self.config.clamp_tau_s);
        let (rel, stack, stack_noise) = (
            self.config.clamp_noise_rel,
            self.config.stack_mm,
            self.config.stack_noise_mm,
        );
        let (Some(n), Some(st)) = (self.names.foot.get(i), self.foot.get_mut(i)) else {
            return Ok(());
        };
        let s = n.signal_names();
        let img = &mut self.image;
        let cmd: bool = img.get(&s.clamp)?;
        let set: f32 = img.get(&s.force_set_n)?;
        if img.get::<bool>(&s.reset)? {
            st.latched = fault_code::NONE;
        }
        if cmd && st.latched == fault_code::NONE && !CLAMP_FORCE_N.contains(&set) {
            st.latched = fault_code::PARAM;
        }
        let active = cmd && st.latched == fault_code::NONE;
        let target = if active { f64::from(set) } else { 0.0 };
        st.force_n = if instant {
            target
        } else {
            target + (st.force_n - target) * (-dt / tau).exp()
        };
        let clamped = active && (st.force_n - target).abs() <= 0.02 * target;
        let measured = st.force_n * (1.0 + rel * noise_force);
        let stack_mm = if clamped {
            stack + stack_noise * noise_stack
        } else {
            0.0
        };
        img.set_input(&s.clamped, clamped)?;
        img.set_input(&s.fault, st.latched != fault_code::NONE)?;
        img.set_input(&s.fault_code, st.latched)?;
        img.set_input(&s.force_n, measured as f32)?;
        img.set_input(&s.stack_mm, stack_mm as f32)?;
        Ok(())
    }

    fn step_spindle(&mut self, r: RobotId, dt: f64) -> Result<(), DeviceError> {
        let i = r.index();
        let (n_depth, n_load) = (self.gauss(), self.gauss());
        let instant = self.config.instant;
        let depth_noise = self.config.depth_noise_mm;
        let csk_rate = self.config.csk_feed_mm_min / 60.0;
        let (Some(n), Some(st)) = (self.names.spindle.get(i), self.spindle.get_mut(i)) else {
            return Ok(());
        };
        let s = n.signal_names();
        let img = &mut self.image;
        let drill: bool = img.get(&s.drill)?;
        let csk: bool = img.get(&s.countersink)?;
        let diameter: f32 = img.get(&s.diameter_mm)?;
        if img.get::<bool>(&s.reset)? {
            st.latched = fault_code::NONE;
            if st.load_pct > 100.0 {
                st.load_pct = 0.0;
            }
        }
        let rising_drill = drill && !st.prev_drill;
        let rising_csk = csk && !st.prev_csk;
        st.prev_drill = drill;
        st.prev_csk = csk;
        let mut just_done = false;
        if st.latched != fault_code::NONE {
            st.op = Op::Idle;
        } else {
            match st.op {
                Op::Idle if rising_drill || rising_csk => {
                    let depth: f32 = img.get(&s.depth_set_mm)?;
                    let feed: f32 = img.get(&s.feed_mm_min)?;
                    let csk_depth: f32 = img.get(&s.csk_set_mm)?;
                    let ok = if drill && csk {
                        false
                    } else if drill {
                        DRILL_DIAMETER_MM.contains(&diameter)
                            && DRILL_DEPTH_MM.contains(&depth)
                            && DRILL_FEED_MM_MIN.contains(&feed)
                    } else {
                        CSK_DEPTH_MM.contains(&csk_depth)
                    };
                    if ok {
                        st.countersinking = csk;
                        st.progress_mm = 0.0;
                        (st.target_mm, st.rate_mm_s) = if csk {
                            (f64::from(csk_depth), csk_rate)
                        } else {
                            (f64::from(depth), f64::from(feed) / 60.0)
                        };
                        // Work left, in seconds; none has passed in this cycle.
                        st.op = Op::Running {
                            left: if instant {
                                0.0
                            } else {
                                st.target_mm / st.rate_mm_s
                            },
                        };
                    } else {
                        st.latched = fault_code::PARAM;
                    }
                }
                Op::Running { left } => {
                    if (st.countersinking && !csk) || (!st.countersinking && !drill) {
                        st.op = Op::Idle; // aborted
                    } else {
                        let left = if instant { 0.0 } else { left - dt };
                        st.progress_mm = (st.target_mm - left.max(0.0) * st.rate_mm_s).max(0.0);
                        st.op = Op::Running { left };
                    }
                }
                Op::Done if !drill && !csk => st.op = Op::Idle,
                _ => {}
            }
            if let Op::Running { left } = st.op
                && left <= 0.0
            {
                st.progress_mm = st.target_mm;
                st.op = Op::Done;
                just_done = true;
            }
        }
        let running = matches!(st.op, Op::Running { .. });
        let measured = (st.progress_mm + depth_noise * n_depth) as f32;
        if running || just_done {
            if st.countersinking {
                st.csk_mm = measured;
            } else {
                st.depth_mm = measured;
            }
        }
        if st.latched == fault_code::NONE {
            st.load_pct = if running {
                let base = 15.0 + 2.0 * f64::from(diameter.clamp(0.0, 25.0));
                (base * (1.0 + 0.02 * n_load)) as f32
            } else {
                0.0
            };
        }
        img.set_input(&s.busy, running)?;
        img.set_input(&s.done, st.op == Op::Done)?;
        img.set_input(&s.fault, st.latched != fault_code::NONE)?;
        img.set_input(&s.fault_code, st.latched)?;
        img.set_input(&s.depth_mm, st.depth_mm)?;
        img.set_input(&s.csk_mm, st.csk_mm)?;
        img.set_input(&s.load_pct, st.load_pct)?;
        Ok(())
    }

    fn step_lasers(&mut self, r: RobotId) -> Result<(), DeviceError> {
        let i = r.index();
        let z: [f64; 4] = [self.gauss(), self.gauss(), self.gauss(), self.gauss()];
        let (Some(n), Some(truth), Some(blocked)) = (
            self.names.lasers.get(i),
            self.lasers.get(i),
            self.laser_blocked.get(i),
        ) else {
            return Ok(());
        };
        let noise = match truth.noise {
            Noise::Added => self.config.laser_noise_mm,
            Noise::Off => 0.0,
        };
        let s = n.signal_names();
        let names = [
            (&s.valid1, &s.d1_mm),
            (&s.valid2, &s.d2_mm),
            (&s.valid3, &s.d3_mm),
            (&s.valid4, &s.d4_mm),
        ];
        for ((((valid, d), t), b), z) in names.into_iter().zip(truth.mm).zip(blocked).zip(z) {
            let value = t.filter(|_| !*b).map(|t| t + noise * z);
            self.image.set_input(valid, value.is_some())?;
            self.image.set_input(d, value.unwrap_or(0.0) as f32)?;
        }
        Ok(())
    }

    fn step_scanner(&mut self, r: RobotId, dt: f64) -> Result<(), DeviceError> {
        let i = r.index();
        let (zx, zy) = (self.gauss(), self.gauss());
        let instant = self.config.instant;
        let scan_time = self.config.scan_time_s;
        let scanner_noise = self.config.scanner_noise_mm;
        let (Some(n), Some(st)) = (self.names.scanner.get(i), self.scanner.get_mut(i)) else {
            return Ok(());
        };
        let noise = match st.noise {
            Noise::Added => scanner_noise,
            Noise::Off => 0.0,
        };
        let s = n.signal_names();
        let img = &mut self.image;
        let trigger: bool = img.get(&s.trigger)?;
        let rising = trigger && !st.prev_trigger;
        st.prev_trigger = trigger;
        st.op = match st.op {
            _ if !trigger => Op::Idle,
            Op::Idle if rising => Op::Running {
                left: if instant { 0.0 } else { scan_time },
            },
            Op::Running { left } => Op::Running {
                left: if instant { 0.0 } else { left - dt },
            },
            op => op,
        };
        if let Op::Running { left } = st.op
            && left <= 0.0
        {
            match st.hole {
                Some([x, y]) => {
                    st.op = Op::Done;
                    st.seq = st.seq.wrapping_add(1);
                    st.x_mm = (x + noise * zx) as f32;
                    st.y_mm = (y + noise * zy) as f32;
                }
                // Nothing in view: measure again.
                None => {
                    st.op = Op::Running {
                        left: if instant { 0.0 } else { scan_time },
                    }
                }
            }
        }
        img.set_input(&s.valid, st.op == Op::Done)?;
        img.set_input(&s.seq, st.seq)?;
        img.set_input(&s.x_mm, st.x_mm)?;
        img.set_input(&s.y_mm, st.y_mm)?;
        Ok(())
    }

    fn step_emr(&mut self, r: RobotId, dt: f64) -> Result<(), DeviceError> {
        let i = r.index();
        let tol = self.config.emr_energy_tol_rel;
        let u: f64 = self.rng.random_range(-1.0..=1.0);
        let instant = self.config.instant;
        let recharge = self.config.emr_recharge_s;
        let (Some(n), Some(st)) = (self.names.emr.get(i), self.emr.get_mut(i)) else {
            return Ok(());
        };
        let s = n.signal_names();
        let img = &mut self.image;
        let fire: bool = img.get(&s.fire)?;
        let set: f32 = img.get(&s.energy_set_j)?;
        if img.get::<bool>(&s.reset)? {
            st.latched = fault_code::NONE;
        }
        let rising = fire && !st.prev_fire;
        st.prev_fire = fire;
        st.charge_left_s = if instant {
            0.0
        } else {
            (st.charge_left_s - dt).max(0.0)
        };
        if !fire {
            st.fired = false;
        }
        let ready = |st: &EmrSim| {
            !st.fired && !st.not_ready && st.latched == fault_code::NONE && st.charge_left_s <= 0.0
        };
        if rising && ready(st) {
            if EMR_ENERGY_J.contains(&set) {
                st.fired = true;
                st.energy_j = (f64::from(set) * (1.0 + tol * u)) as f32;
                st.charge_left_s = if instant { 0.0 } else { recharge };
            } else {
                st.latched = fault_code::PARAM;
            }
        }
        let code = if st.latched != fault_code::NONE {
            st.latched
        } else if st.not_ready {
            fault_code::EMR_NOT_READY
        } else {
            fault_code::NONE
        };
        img.set_input(&s.ready, ready(st))?;
        img.set_input(&s.fired, st.fired)?;
        img.set_input(&s.fault, code != fault_code::NONE)?;
        img.set_input(&s.fault_code, code)?;
        img.set_input(&s.energy_j, st.energy_j)?;
        Ok(())
    }

    fn step_magazine(&mut self) -> Result<(), DeviceError> {
        let instant = self.config.instant;
        let slots = self.config.magazine_slots;
        let cycles = self.config.tool_change_cycles.max(1);
        let st = &mut self.magazine;
        let s = self.names.magazine.signal_names();
        let img = &mut self.image;
        let change: bool = img.get(&s.change)?;
        let req: u16 = img.get(&s.tool_req)?;
        if img.get::<bool>(&s.reset)? {
            st.latched = fault_code::NONE;
        }
        let rising = change && !st.prev_change;
        st.prev_change = change;
        if st.done && !change {
            st.done = false;
        }
        if rising && !st.busy && !st.done && st.latched == fault_code::NONE {
            if req == 0 || req > slots {
                st.latched = fault_code::BAD_TOOL;
            } else if req == st.tool {
                st.done = true;
            } else {
                st.busy = true;
                st.target = req;
                st.tool = 0; // the old tool is off, the new one not yet on
                st.left_cycles = if instant { 1 } else { cycles };
            }
        }
        if st.busy {
            st.left_cycles = st.left_cycles.saturating_sub(1);
            if st.left_cycles == 0 {
                st.busy = false;
                st.tool = st.target;
                st.done = change;
            }
        }
        img.set_input(&s.busy, st.busy)?;
        img.set_input(&s.done, st.done)?;
        img.set_input(&s.fault, st.latched != fault_code::NONE)?;
        img.set_input(&s.fault_code, st.latched)?;
        img.set_input(&s.tool, st.tool)?;
        Ok(())
    }

    fn step_feeder(&mut self, dt: f64) -> Result<(), DeviceError> {
        let instant = self.config.instant;
        let feed_time = self.config.feed_time_s;
        let st = &mut self.feeder;
        let s = self.names.feeder.signal_names();
        let img = &mut self.image;
        let feed: bool = img.get(&s.feed)?;
        let type_code: u16 = img.get(&s.type_code)?;
        let length: f32 = img.get(&s.length_mm)?;
        if img.get::<bool>(&s.reset)? && st.latched == fault_code::PARAM {
            st.latched = fault_code::NONE;
        }
        if st.remaining > 0 && st.latched == fault_code::FEEDER_EMPTY {
            st.latched = fault_code::NONE;
        }
        let rising = feed && !st.prev_feed;
        st.prev_feed = feed;
        st.op = match st.op {
            Op::Idle if rising && st.latched == fault_code::NONE => {
                if type_code == 0 || !FASTENER_LENGTH_MM.contains(&length) {
                    st.latched = fault_code::PARAM;
                    Op::Idle
                } else if st.remaining == 0 {
                    st.latched = fault_code::FEEDER_EMPTY;
                    Op::Idle
                } else {
                    Op::Running {
                        left: if instant { 0.0 } else { feed_time },
                    }
                }
            }
            Op::Running { left } => Op::Running {
                left: if instant { 0.0 } else { left - dt },
            },
            Op::Done if !feed => Op::Idle,
            op => op,
        };
        if let Op::Running { left } = st.op
            && left <= 0.0
        {
            st.remaining = st.remaining.saturating_sub(1);
            st.op = Op::Done;
        }
        img.set_input(&s.fed, st.op == Op::Done)?;
        img.set_input(&s.busy, matches!(st.op, Op::Running { .. }))?;
        img.set_input(&s.fault, st.latched != fault_code::NONE)?;
        img.set_input(&s.fault_code, st.latched)?;
        img.set_input(&s.remaining, st.remaining)?;
        Ok(())
    }
}

impl Backend for SimBus {
    fn exchange(&mut self, outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
        let sizes = (self.image.outputs().len(), self.image.inputs().len());
        check_area_sizes(self.name(), sizes, outputs, inputs)?;
        self.image.outputs_mut().copy_from_slice(outputs);
        self.step_all()?;
        inputs.copy_from_slice(self.image.inputs());
        self.exchanges = self.exchanges.saturating_add(1);
        Ok(())
    }

    fn name(&self) -> &str {
        "sim"
    }
}
