//! `RsiRobotSim`: the controller's side of RSI as a state machine, without
//! sockets or clocks. Each cycle it makes the robot document (poses, axes,
//! its count of late answers, `IPOC`), takes the answers that arrive, and at
//! the cycle's end counts a cycle without an answer of its `IPOC` as late; at
//! the late limit it stops corrected motion, as the RSI Ethernet object's
//! `Timeout` makes a controller do. [`crate::sim_link`] runs it on a socket.
//!
//! The model: the robot stands at its programmed pose (what the program's
//! motion would give; [`RsiRobotSim::set_programmed`] moves it) with the sum
//! of the corrections applied on top, in the TOOL frame (`RKorr` composes on
//! the right of the pose). A correction answered in cycle `k` takes effect
//! in the document of cycle `k + delay_cycles`. `AK` adds to the axes. The
//! axes are not computed from the pose (there are no kinematics here): with
//! `RKorr` they stay as they were. `RIst` equals `RSol` and `AIPos` equals
//! `ASPos` unless the caller models the servo: [`RsiRobotSim::set_measured`]
//! gives the measured (actual) pose and axes the document reports instead,
//! as the twin's coordinated-motion experiment does.
//!
//! The late count: public sources do not say whether a controller's
//! `Timeout` counts consecutive late answers or all of them since
//! `RSI_ON`; this model counts all of them, the stricter reading, and
//! reports the count in `Delay D`.

use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::answer::Answer;
use crate::error::RsiError;
use crate::limits::Mode;
use crate::robot::RobotDoc;
use crate::timing::Cycle;

/// The most cycles a correction may be delayed.
pub const MAX_DELAY_CYCLES: usize = 64;

/// The late limit of `robot/kuka/TandemRsi.rsix` (its Ethernet object's
/// `Timeout`), the default here.
pub const DEFAULT_LATE_LIMIT: u64 = 100;

/// The simulated controller's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The RSI cycle.
    pub cycle: Cycle,
    /// Cycles from an answer to its correction's effect (1 = the next
    /// document shows it).
    pub delay_cycles: usize,
    /// Late answers after which the controller stops (the Ethernet
    /// object's `Timeout`).
    pub late_limit: u64,
    /// `RSI_ON`'s mode.
    pub mode: Mode,
    /// The pose at `RSI_ON` (mm, deg, in the base).
    pub start_pose: Kuka,
    /// The axes at `RSI_ON` (deg).
    pub start_axes: [f64; 6],
    /// The external axes (E1 the rail, mm), sent as `EIPos`/`ESPos` if given.
    pub external: Option<[f64; 6]>,
    /// The first document's `IPOC`.
    pub first_ipoc: u64,
    /// Decimal places of the values sent (the Ethernet object's
    /// `Precision`); the state itself is kept exact.
    pub precision: u8,
    /// The context's `PosCorr` limits on the whole Cartesian correction
    /// (mm per axis X, Y, Z; deg of rotation, `MaxRotAngle`): a correction
    /// beyond them is held at them, as the controller's object does. `None`
    /// for none.
    pub pos_corr_limits: Option<(f64, f64)>,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            cycle: Cycle::Ms4,
            delay_cycles: 2,
            late_limit: DEFAULT_LATE_LIMIT,
            mode: Mode::Relative,
            start_pose: Kuka {
                x: 1815.0,
                y: 0.0,
                z: 2290.0,
                a: 0.0,
                b: 90.0,
                c: 0.0,
            },
            start_axes: [0.0, -90.0, 90.0, 0.0, 0.0, 0.0],
            external: None,
            first_ipoc: 1_000,
            precision: 4,
            pos_corr_limits: None,
        }
    }
}

/// `correction` held within `mm` on each axis and `deg` of rotation (the
/// rotation kept about its axis), as a `PosCorr` object limits it.
fn held_within(correction: &Isometry3<f64>, mm: f64, deg: f64) -> Isometry3<f64> {
    let v = correction.translation.vector.map(|x| x.clamp(-mm, mm));
    let limit = deg.to_radians();
    let rotation = match correction.rotation.axis_angle() {
        Some((axis, angle)) if angle > limit => UnitQuaternion::from_axis_angle(&axis, limit),
        _ => correction.rotation,
    };
    Isometry3::from_parts(Translation3::from(v), rotation)
}

/// A setting the simulated controller cannot take.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SimConfigError {
    /// The delay is 0 or beyond [`MAX_DELAY_CYCLES`].
    #[error("the correction delay must be 1..={max} cycles, not {cycles}")]
    Delay {
        /// What was asked.
        cycles: usize,
        /// The most.
        max: usize,
    },
    /// The late limit is 0.
    #[error("the late limit must be at least 1")]
    LateLimit,
}

/// Why the simulated controller ended corrected motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SimStop {
    /// Too many late answers.
    #[error("RSI stopped: {late} answers were late or missing (the controller's limit is {limit})")]
    LateLimit {
        /// Late answers counted.
        late: u64,
        /// The limit.
        limit: u64,
    },
    /// An answer asked to end (`Stop` 1).
    #[error("RSI ended by the answer to IPOC {ipoc} (Stop 1)")]
    StopRequested {
        /// The answered cycle.
        ipoc: u64,
    },
}

/// What became of one received answer.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// The answer to this cycle's document, in time.
    OnTime,
    /// An answer to another cycle's document (too late for it): ignored.
    Stale {
        /// Its `IPOC`.
        ipoc: u64,
    },
    /// A second answer to this cycle: ignored.
    Duplicate,
    /// Not an answer.
    Undecodable(RsiError),
}

/// What the simulated controller counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimStats {
    /// Documents sent.
    pub sent: u64,
    /// Cycles answered in time.
    pub answered: u64,
    /// Cycles without an answer in time.
    pub late: u64,
    /// Answers to another cycle.
    pub stale: u64,
    /// Datagrams that were not an answer.
    pub undecodable: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Pending {
    rkorr: Option<Kuka>,
    ak: Option<[f64; 6]>,
}

/// The simulated RSI controller.
#[derive(Debug, Clone)]
pub struct RsiRobotSim {
    config: SimConfig,
    ipoc: u64,
    cycle: u64,
    in_cycle: bool,
    answered: bool,
    stop_asked: bool,
    stats: SimStats,
    line: [Pending; MAX_DELAY_CYCLES + 1],
    programmed: Kuka,
    tool_correction: Isometry3<f64>,
    axes_correction: [f64; 6],
    measured: Option<(Kuka, [f64; 6])>,
    doc: Box<RobotDoc>,
    answer: Answer,
}

impl RsiRobotSim {
    /// A controller at `RSI_ON`, before its first cycle.
    pub fn new(config: SimConfig) -> Result<Self, SimConfigError> {
        if !(1..=MAX_DELAY_CYCLES).contains(&config.delay_cycles) {
            return Err(SimConfigError::Delay {
                cycles: config.delay_cycles,
                max: MAX_DELAY_CYCLES,
            });
        }
        if config.late_limit == 0 {
            return Err(SimConfigError::LateLimit);
        }
        Ok(RsiRobotSim {
            ipoc: config.first_ipoc,
            programmed: config.start_pose,
            config,
            cycle: 0,
            in_cycle: false,
            answered: false,
            stop_asked: false,
            stats: SimStats::default(),
            line: [Pending::default(); MAX_DELAY_CYCLES + 1],
            tool_correction: Isometry3::identity(),
            axes_correction: [0.0; 6],
            measured: None,
            doc: Box::default(),
            answer: Answer::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Sets the programmed (uncorrected) pose of the cycles to come.
    pub fn set_programmed(&mut self, pose: Kuka) {
        self.programmed = pose;
    }

    /// Sets the measured pose (`RIst`, mm and deg in the base) and axes
    /// (`AIPos`, deg) of the documents to come, where the caller models the
    /// servo's lag; `None` reports the set-point (`RSol`, `ASPos`) as
    /// measured.
    pub fn set_measured(&mut self, measured: Option<(Kuka, [f64; 6])>) {
        self.measured = measured;
    }

    /// The corrected pose (`RSol`) now.
    pub fn pose(&self) -> Kuka {
        Kuka::from_isometry(&(self.programmed.to_isometry() * self.tool_correction))
    }

    /// The axes (`ASPos`) now.
    pub fn axes(&self) -> [f64; 6] {
        let mut a = self.config.start_axes;
        for (x, c) in a.iter_mut().zip(self.axes_correction) {
            *x += c;
        }
        a
    }

    /// The counts so far.
    pub fn stats(&self) -> SimStats {
        self.stats
    }

    /// The current cycle's `IPOC`.
    pub fn ipoc(&self) -> u64 {
        self.ipoc
    }

    /// Starts the next cycle: applies the corrections due now and encodes
    /// the cycle's document into `buf` (its length returned).
    pub fn next_document(&mut self, buf: &mut [u8]) -> Result<usize, RsiError> {
        if self.in_cycle {
            // The previous cycle was not ended by the caller: end it now.
            let _ = self.end_cycle();
        }
        self.in_cycle = true;
        self.answered = false;
        let slot = self.slot(self.cycle);
        let due = std::mem::take(&mut self.line[slot]);
        if let Some(k) = due.rkorr {
            let delta = k.to_isometry();
            self.tool_correction = match self.config.mode {
                Mode::Relative => self.tool_correction * delta,
                Mode::Absolute => delta,
            };
            if let Some((mm, deg)) = self.config.pos_corr_limits {
                self.tool_correction = held_within(&self.tool_correction, mm, deg);
            }
        }
        if let Some(a) = due.ak {
            for (c, d) in self.axes_correction.iter_mut().zip(a) {
                *c = match self.config.mode {
                    Mode::Relative => *c + d,
                    Mode::Absolute => d,
                };
            }
        }
        let scale = 10f64.powi(i32::from(self.config.precision.min(15)));
        let round = |v: f64| (v * scale).round() / scale;
        let round_pose = |p: Kuka| Kuka {
            x: round(p.x),
            y: round(p.y),
            z: round(p.z),
            a: round(p.a),
            b: round(p.b),
            c: round(p.c),
        };
        let pose = round_pose(self.pose());
        let axes = self.axes().map(round);
        let (measured_pose, measured_axes) = match self.measured {
            Some((m, a)) => (round_pose(m), a.map(round)),
            None => (pose, axes),
        };
        let external = self.config.external.map(|e| e.map(round));
        let doc = &mut self.doc;
        doc.clear();
        doc.r_ist = Some(measured_pose);
        doc.r_sol = Some(pose);
        doc.ai_pos = Some(measured_axes);
        doc.as_pos = Some(axes);
        doc.ei_pos = external;
        doc.es_pos = external;
        doc.delay = Some(self.stats.late);
        doc.ipoc = self.ipoc;
        let n = doc.encode(buf)?;
        self.stats.sent += 1;
        Ok(n)
    }

    /// Takes one datagram received during the current cycle.
    pub fn receive(&mut self, bytes: &[u8]) -> Received {
        if let Err(e) = self.answer.decode(bytes) {
            self.stats.undecodable += 1;
            return Received::Undecodable(e);
        }
        if !self.in_cycle || self.answer.ipoc != self.ipoc {
            self.stats.stale += 1;
            return Received::Stale {
                ipoc: self.answer.ipoc,
            };
        }
        if self.answered {
            return Received::Duplicate;
        }
        self.answered = true;
        self.stats.answered += 1;
        let slot = self.slot(self.cycle + self.config.delay_cycles as u64);
        self.line[slot] = Pending {
            rkorr: self.answer.rkorr,
            ak: self.answer.ak,
        };
        if self.answer.stop == Some(true) {
            self.stop_asked = true;
        }
        Received::OnTime
    }

    /// Ends the current cycle: without an answer it counts late; at the late
    /// limit, or when an answer asked to stop, corrected motion ends.
    pub fn end_cycle(&mut self) -> Result<(), SimStop> {
        if self.in_cycle {
            self.in_cycle = false;
            if !self.answered {
                self.stats.late += 1;
            }
            self.cycle += 1;
            self.ipoc += self.config.cycle.ms();
        }
        if self.stats.late >= self.config.late_limit {
            return Err(SimStop::LateLimit {
                late: self.stats.late,
                limit: self.config.late_limit,
            });
        }
        if self.stop_asked {
            return Err(SimStop::StopRequested {
                ipoc: self.ipoc - self.config.cycle.ms(),
            });
        }
        Ok(())
    }

    fn slot(&self, cycle: u64) -> usize {
        (cycle % self.line.len() as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_correction_past_the_context_limits_is_held_at_them() {
        let big = Isometry3::from_parts(
            Translation3::new(7.0, -9.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 3f64.to_radians()),
        );
        let held = held_within(&big, 5.0, 2.0);
        assert_eq!(held.translation.vector, Vector3::new(5.0, -5.0, 1.0));
        assert!((held.rotation.angle().to_degrees() - 2.0).abs() < 1e-9);
        let axis = held.rotation.axis().unwrap();
        assert!((axis.into_inner() - Vector3::z()).norm() < 1e-9);
        let small = Isometry3::translation(0.3, 0.0, -0.2);
        assert_eq!(held_within(&small, 5.0, 2.0), small);
    }
}
