//! The robots' error sources beyond their kinematics, each with its
//! magnitude and where the figure comes from, and the machine-readable
//! summary of every error source of the twin ([`ErrorSource`]).
//!
//! This module owns the physics of:
//!
//! - [`Compliance`]: the joints deflect by `torque / stiffness` under the
//!   arm's own weight, the end effector's and the pressure foot's clamp force
//!   (static, links rigid, joint torques by virtual work);
//! - [`Backlash`]: lost motion per axis, taken up on the flank the joint's
//!   load torque pushes it to, or behind the side an unloaded joint last
//!   moved towards;
//! - [`RailDrive`]: the rack and pinion of E1 (a cyclic error with the
//!   pinion's circumference as its period, and a scale error);
//! - [`Thermal`]: the rail's growth from its fixed point as the hall warms
//!   over a shift.
//!
//! [`crate::robot::SimRobot`] applies them to its truth; the kinematic
//! perturbations, repeatability and rail straightness stay in
//! [`crate::robot::ErrorModel`]. It does not own the panel's errors (in
//! [`crate::panel`]), the mounting errors of tool and sensors (in
//! [`crate::twin`]) or the tracker's noise (in [`calib::instrument`]).

use serde::{Deserialize, Serialize};

/// Gravitational acceleration (m/s^2), standard value.
pub const GRAVITY_M_S2: f64 = 9.806_65;

/// The joints' stiffness and the masses that load them.
///
/// Stiffness: the static joint stiffness of KUKA heavy robots identified by
/// Dumas, Caro, Garnier and Furet ("Joint stiffness identification of
/// six-revolute industrial serial robots", Robotics and Computer-Integrated
/// Manufacturing 27, 2011, on a KR 240-2) and by Jubien, Abba and Gautier
/// ("Joint stiffness identification of a heavy Kuka robot with a low-cost
/// clamped end-effector procedure", ICINCO 2014, on A1-A2 of a KR 500) is of
/// order 1e6-1e7 Nm/rad for A1-A3 and 1e5-1e6 Nm/rad for the wrist. The
/// figures here are within those orders, not either paper's values
/// (an assumption: no identification of this robot exists).
///
/// Masses: assumptions for a KR 500-class arm (about 2.4 t in all; KUKA
/// publishes no link masses): upper arm 400 kg at its middle, forearm with
/// the wrist motors 250 kg at 35 % of the way from the elbow to the wrist,
/// wrist 60 kg at the wrist centre, and a drilling and riveting end effector
/// of 250 kg (such end effectors are 200-400 kg) 200 mm in front of the
/// flange along its X. A2's hydropneumatic counterbalance (KR 500-class arms
/// have one; its characteristic is not published) is assumed to carry 80 %
/// of A2's gravity torque.
///
/// Clamp force: the skin pushes the tool centre point back along the tool
/// axis with the clamp force, and friction across the axis holds the foot
/// where it touched down, up to 0.3 times the clamp force (an assumption:
/// dry friction of a polymer foot pad on aluminium is 0.2-0.4); a robot
/// that gives sideways more than that holds lets the foot slide (skid).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Compliance {
    /// Joint stiffness of A1..A6 (Nm/rad).
    pub stiffness_nm_per_rad: [f64; 6],
    /// Mass of the upper arm (A2 to A3), at its middle (kg).
    pub upper_arm_kg: f64,
    /// Mass of the forearm (A3 to the wrist), at
    /// [`Compliance::forearm_com_fraction`] of the way (kg).
    pub forearm_kg: f64,
    /// Where the forearm's mass sits, as a fraction of the way from the
    /// elbow to the wrist centre.
    pub forearm_com_fraction: f64,
    /// Mass of the wrist, at the wrist centre (kg).
    pub wrist_kg: f64,
    /// Mass of the end effector (kg).
    pub end_effector_kg: f64,
    /// The end effector's centre of mass along the flange's X (mm).
    pub end_effector_com_mm: f64,
    /// The fraction of A2's gravity torque the counterbalance carries.
    pub counterbalance: f64,
    /// Friction coefficient between the pressure foot and the skin: how
    /// much sideways force (times the clamp force) holds the foot in place
    /// while the robot gives under the clamp force.
    pub foot_friction: f64,
    /// Whether the joints deflect under gravity.
    pub gravity: bool,
    /// Whether the joints deflect under the pressure foot's clamp force.
    pub clamp_force: bool,
}

impl Default for Compliance {
    fn default() -> Self {
        Compliance {
            stiffness_nm_per_rad: [7.0e6, 1.0e7, 7.0e6, 1.0e6, 1.0e6, 5.0e5],
            upper_arm_kg: 400.0,
            forearm_kg: 250.0,
            forearm_com_fraction: 0.35,
            wrist_kg: 60.0,
            end_effector_kg: 250.0,
            end_effector_com_mm: 200.0,
            counterbalance: 0.8,
            foot_friction: 0.3,
            gravity: true,
            clamp_force: true,
        }
    }
}

/// Lost motion of each axis's gearbox: the output turns through this band
/// before the input's motion is taken up on the other flank.
///
/// 1 arcmin for every axis: the lost-motion figure of RV-type cycloidal
/// reducers (Nabtesco RV-N and RV-E data sheets: lost motion 1 arcmin or
/// less), the class of gearbox in heavy robots' main axes; the wrist axes are
/// assumed the same class. A joint whose static load torque (gravity and
/// clamp force, from [`Compliance`]'s model) is above `preload_nm` rests on
/// the flank that torque pushes it to, half the band from mid position in
/// the torque's direction, whichever way it came; a joint below it lags half
/// the band behind the side it last moved towards, as a play (hysteresis)
/// operator: after a reversal shorter than the band the input has moved
/// within it and the link has not. 100 Nm is an assumption:
/// the order of the output-side friction of a heavy robot's axis, which a
/// smaller torque does not overcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Backlash {
    /// Lost motion of A1..A6 (arcmin).
    pub lost_motion_arcmin: [f64; 6],
    /// The load torque above which a joint rests on the loaded flank (Nm).
    pub preload_nm: f64,
}

impl Default for Backlash {
    fn default() -> Self {
        Backlash {
            lost_motion_arcmin: [1.0; 6],
            preload_nm: 100.0,
        }
    }
}

impl Backlash {
    /// The offset of each joint (degrees) for places in the band `dir`
    /// (+1 or -1 on the flank behind a move in + or -, 0 at mid band, in
    /// between after a reversal shorter than the band) and static load
    /// torques `torque_nm`.
    pub fn offsets_deg(&self, dir: &[f64; 6], torque_nm: &[f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (((o, b), d), t) in out
            .iter_mut()
            .zip(&self.lost_motion_arcmin)
            .zip(dir)
            .zip(torque_nm)
        {
            let side = if t.abs() > self.preload_nm {
                t.signum()
            } else {
                -d
            };
            *o = side * b / 60.0 / 2.0;
        }
        out
    }
}

/// The rack and pinion that drive E1.
///
/// The pinion: module 4, 30 teeth (an assumption typical of linear units
/// for robots of this size), so a pitch circumference of
/// `pi * 4 * 30 = 377 mm`; its runout makes a cyclic position error of that
/// period. Amplitude 0.010 mm: half the runout tolerance of a DIN 3962
/// quality 6 gear of that size (about 0.020 mm). Scale error 0.020 mm per
/// m: the cumulative pitch tolerance of quality 6 ground racks (rack makers'
/// data sheets give about 0.020-0.030 mm per metre of rack); its sign is
/// drawn from the seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RailDrive {
    /// The pinion's pitch circumference: the cyclic error's period (mm).
    pub pinion_circumference_mm: f64,
    /// Amplitude of the cyclic error (mm).
    pub cyclic_mm: f64,
    /// Scale error of the rack (um per m of travel).
    pub scale_um_per_m: f64,
}

impl Default for RailDrive {
    fn default() -> Self {
        RailDrive {
            pinion_circumference_mm: std::f64::consts::PI * 4.0 * 30.0,
            cyclic_mm: 0.010,
            scale_um_per_m: 20.0,
        }
    }
}

impl RailDrive {
    /// How far the carriage truly is from the commanded `e1_mm` (mm, along
    /// the rail), for a cyclic phase `phase` (rad) and scale sign `sign`.
    pub fn error_mm(&self, e1_mm: f64, phase: f64, sign: f64) -> f64 {
        let c = self.pinion_circumference_mm;
        let cyclic = if c > 0.0 {
            self.cyclic_mm * (std::f64::consts::TAU * e1_mm / c + phase).sin()
        } else {
            0.0
        };
        cyclic + sign * self.scale_um_per_m * 1e-6 * e1_mm
    }
}

/// The rail's thermal growth over a shift.
///
/// Steel grows 11.5 um per m per K (the linear expansion coefficient of
/// structural steel, EN 1993-1-1). The hall warms by 3 K over an 8 h shift,
/// linearly, then stays (an assumption: a day shift in an unconditioned
/// hall; conditioned assembly halls hold +/-1 K). The rail is fixed at
/// E1 = 0 and grows from there (an assumption: the rail's anchor at its
/// start, the rest on sliding clamps); the rack grows with it, so a
/// commanded E1 lands farther out by the growth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thermal {
    /// Linear expansion coefficient of the rail (um per m per K).
    pub expansion_um_per_m_k: f64,
    /// Temperature rise over the ramp (K).
    pub rise_k: f64,
    /// Length of the ramp (h); after it the temperature stays.
    pub ramp_h: f64,
    /// The rail's fixed point (mm of E1).
    pub fixed_e1_mm: f64,
}

impl Default for Thermal {
    fn default() -> Self {
        Thermal {
            expansion_um_per_m_k: 11.5,
            rise_k: 3.0,
            ramp_h: 8.0,
            fixed_e1_mm: 0.0,
        }
    }
}

impl Thermal {
    /// The temperature rise (K) at `time_s` seconds into the run.
    pub fn rise_at_k(&self, time_s: f64) -> f64 {
        let ramp_s = self.ramp_h * 3600.0;
        if time_s.is_nan() || time_s <= 0.0 {
            return 0.0;
        }
        if ramp_s > 0.0 {
            self.rise_k * (time_s / ramp_s).min(1.0)
        } else {
            self.rise_k
        }
    }

    /// How far a point of the rail at `e1_mm` has moved along the rail by
    /// `time_s` (mm): `alpha * dT(t) * (e1 - fixed)`.
    pub fn growth_mm(&self, e1_mm: f64, time_s: f64) -> f64 {
        self.expansion_um_per_m_k * 1e-6 * self.rise_at_k(time_s) * (e1_mm - self.fixed_e1_mm)
    }
}

/// One magnitude of an error source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Quantity {
    /// What the number is (for example "amplitude" or "A2 stiffness").
    pub what: String,
    /// The value.
    pub value: f64,
    /// Its unit (for example "mm", "arcmin", "Nm/rad").
    pub unit: String,
}

impl Quantity {
    /// A quantity.
    pub fn new(what: &str, value: f64, unit: &str) -> Quantity {
        Quantity {
            what: what.into(),
            value,
            unit: unit.into(),
        }
    }
}

/// One error source of the twin, as the twin's summary lists it
/// (`twin_errors` in the demo's report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorSource {
    /// The source (for example "joint compliance under gravity").
    pub name: String,
    /// Whether the twin applies it.
    pub enabled: bool,
    /// Its magnitudes (as configured, whether enabled or not).
    pub magnitude: Vec<Quantity>,
    /// Where the figures come from (data sheet, paper, or the assumption
    /// and why).
    pub source: String,
}
