//! A fine correction over RSI ([`FineCorrection`]): one robot moved from
//! where it stands to a target close by (the normal correction at a hole,
//! the tracker's correction) by RSI corrections alone, as the cell
//! protocol's `Correct` asks (`RSI_MOVE` in `robot/kuka/tandem_cell.src`:
//! the context `TandemRsi` under `RSI_ON(#ABSOLUTE)`).
//!
//! The first document's `RSol` is where the robot stood at `RSI_ON`, the
//! origin of its `#ABSOLUTE` corrections, which are in its TOOL frame (the
//! flange). The offset to the target, `origin⁻¹ · target`, is answered on
//! a smooth ramp (`3u² − 2u³` of the way, translation on the line and
//! rotation on the great arc, no step in speed at either end) at most
//! [`CorrectionConfig::speed_mm_s`] and [`CorrectionConfig::speed_deg_s`]
//! on average, then held. Once a document shows the robot at the target
//! (`RSol` within [`CorrectionConfig::tolerance_mm`] and
//! [`CorrectionConfig::tolerance_deg`], and `RIst` within twice that when
//! the robot sends it), the answer carries `Stop` 1 with the PC's end flag
//! ([`END_FLAG`], digital output 1 of `DiO`), and the robot answers `Done`.
//! An offset beyond the context's limits is not moved: the correction ends
//! at once, not reached, and the cell makes the move another way.
//!
//! Sans-IO: documents come decoded ([`rsi::RobotDoc`]), corrections go out
//! as [`rsi::Correction`]; [`crate::port::RsiPort`] runs it on an endpoint.

use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rsi::{Correction, Cycle, Limits, RobotDoc};

/// The digital output (bit 0 of the answer's `DiO`, `$OUT[801]` on the
/// controller) the cell PC sets with `Stop` 1: the KRL tells the PC's end
/// of corrected motion from the controller's (the late limit, a limit
/// object), which it reports as error 16.
pub const END_FLAG: u16 = 1;

/// How a fine correction is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionConfig {
    /// Where the flange is to go, in the robot's base (the frame of the
    /// robot's `RSol`).
    pub target_in_base: Isometry3<f64>,
    /// The controller's RSI cycle.
    pub cycle: Cycle,
    /// The ramp's mean translation speed (mm/s).
    pub speed_mm_s: f64,
    /// The ramp's mean rotation speed (deg/s).
    pub speed_deg_s: f64,
    /// How close `RSol` must come to the target (mm).
    pub tolerance_mm: f64,
    /// How close its rotation must come (deg).
    pub tolerance_deg: f64,
    /// The context's limits on the whole correction (mm on each axis, deg
    /// of rotation): `TandemRsi.rsix`'s `PosCorr`.
    pub limit_mm: f64,
    /// See [`CorrectionConfig::limit_mm`].
    pub limit_deg: f64,
    /// Cycles after the ramp's end within which the robot must show the
    /// target (the controller's delay and its servo's settling), else the
    /// correction ends not reached.
    pub settle_cycles: u64,
}

impl CorrectionConfig {
    /// Tandem's fine correction to `target_in_base` at `cycle`: 20 mm/s and
    /// 5 deg/s on average (at most 1.5 times that at mid-ramp, 0.12 mm and
    /// 0.03 deg a 4 ms cycle, well inside [`Limits::TANDEM`]'s 0.5 mm and
    /// 0.1 deg), reached to 0.002 mm and 0.002 deg (RSI carries four
    /// decimals), within [`Limits::TANDEM`]'s totals (5 mm, 2 deg), settled
    /// within 0.4 s.
    pub fn new(target_in_base: Isometry3<f64>, cycle: Cycle) -> Self {
        let settle_cycles = (400 / cycle.ms()).max(1);
        CorrectionConfig {
            target_in_base,
            cycle,
            speed_mm_s: 20.0,
            speed_deg_s: 5.0,
            tolerance_mm: 0.002,
            tolerance_deg: 0.002,
            limit_mm: Limits::TANDEM.total_mm,
            limit_deg: Limits::TANDEM.total_deg,
            settle_cycles,
        }
    }
}

/// Why a fine correction ended without reaching its target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NotReached {
    /// The offset from where the robot stood is beyond the context's
    /// limits; nothing was moved.
    BeyondLimits {
        /// The largest axis of the offset (mm).
        mm: f64,
        /// Its rotation (deg).
        deg: f64,
    },
    /// The robot did not show the target within the settling cycles.
    NotSettled {
        /// Its distance from the target then (mm).
        mm: f64,
        /// Its rotation from the target then (deg).
        deg: f64,
    },
    /// The robot's documents carried no usable `RSol`.
    NoPose,
}

impl std::fmt::Display for NotReached {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotReached::BeyondLimits { mm, deg } => write!(
                f,
                "the correction ({mm:.3} mm, {deg:.3} deg) is beyond the RSI context's limits"
            ),
            NotReached::NotSettled { mm, deg } => write!(
                f,
                "the robot did not reach the target over RSI ({mm:.4} mm, {deg:.4} deg off)"
            ),
            NotReached::NoPose => write!(f, "the robot's RSI documents carry no pose"),
        }
    }
}

/// How a fine correction ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionOutcome {
    /// Reached, or why not.
    pub result: Result<(), NotReached>,
    /// The robot's last `RSol`: where the corrections brought the flange
    /// (in the base); `None` when it sent none.
    pub pose_in_base: Option<Kuka>,
    /// Documents answered.
    pub cycles: u64,
    /// The ramp's length (cycles).
    pub ramp_cycles: u64,
}

/// Where the correction is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// No document yet.
    Waiting,
    /// Answering the ramp, then holding the offset.
    Moving {
        offset: Isometry3<f64>,
        ramp_cycles: u64,
        k: u64,
    },
    /// `Stop` answered with the correction `held` (under `#ABSOLUTE` every
    /// answer carries the whole correction, so a document after the end
    /// is answered the same).
    Ended {
        outcome: CorrectionOutcome,
        held: Kuka,
    },
}

/// The corrector of one fine correction (see the module documentation).
#[derive(Debug, Clone)]
pub struct FineCorrection {
    config: CorrectionConfig,
    phase: Phase,
    cycles: u64,
    last_pose: Option<Kuka>,
}

/// The largest axis of `offset`'s translation (mm) and its rotation (deg).
fn size(offset: &Isometry3<f64>) -> (f64, f64) {
    (
        offset.translation.vector.amax(),
        offset.rotation.angle().to_degrees(),
    )
}

/// The distance (mm) and rotation (deg) between two poses.
fn apart(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation).to_degrees(),
    )
}

/// The share `s` (0..1) of `offset`: translation on the line, rotation on
/// the great arc from none.
fn part_of(offset: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::identity()
        .try_slerp(&offset.rotation, s, 1e-12)
        .unwrap_or(offset.rotation);
    Isometry3::from_parts(Translation3::from(offset.translation.vector * s), r)
}

impl FineCorrection {
    /// The corrector for `config`.
    pub fn new(config: CorrectionConfig) -> Self {
        FineCorrection {
            config,
            phase: Phase::Waiting,
            cycles: 0,
            last_pose: None,
        }
    }

    /// Its settings.
    pub fn config(&self) -> &CorrectionConfig {
        &self.config
    }

    /// How it ended, once it has (`Stop` answered).
    pub fn outcome(&self) -> Option<CorrectionOutcome> {
        match self.phase {
            Phase::Ended { outcome, .. } => Some(outcome),
            _ => None,
        }
    }

    /// How it stands now: its outcome if it has ended, else not settled
    /// (the caller ended it first: the robot stopped sending, the cell
    /// gave up waiting).
    pub fn outcome_now(&self) -> CorrectionOutcome {
        if let Some(o) = self.outcome() {
            return o;
        }
        let (result, ramp_cycles) = match (&self.phase, self.last_pose) {
            (Phase::Moving { ramp_cycles, .. }, Some(p)) => {
                let (mm, deg) = apart(&p.to_isometry(), &self.config.target_in_base);
                (Err(NotReached::NotSettled { mm, deg }), *ramp_cycles)
            }
            _ => (Err(NotReached::NoPose), 0),
        };
        CorrectionOutcome {
            result,
            pose_in_base: self.last_pose,
            cycles: self.cycles,
            ramp_cycles,
        }
    }

    /// The ramp's length for `offset` (cycles, at least one).
    fn ramp_cycles(&self, offset: &Isometry3<f64>) -> u64 {
        let c = &self.config;
        let t = (offset.translation.vector.norm() / c.speed_mm_s)
            .max(offset.rotation.angle().to_degrees() / c.speed_deg_s);
        let cycle_s = c.cycle.duration().as_secs_f64();
        // (less a hair, so that a whole number of cycles is not one more)
        ((t / cycle_s - 1e-9).ceil() as u64).max(1)
    }

    fn end(&mut self, out: &mut Correction, result: Result<(), NotReached>, ramp_cycles: u64) {
        out.stop = true;
        out.dio |= END_FLAG;
        self.phase = Phase::Ended {
            outcome: CorrectionOutcome {
                result,
                pose_in_base: self.last_pose,
                cycles: self.cycles,
                ramp_cycles,
            },
            held: out.rkorr,
        };
    }

    /// Fills `out` for the robot's document `doc` (see the module
    /// documentation). After the end, every answer repeats the last
    /// correction with `Stop` 1 and the flag.
    pub fn correct(&mut self, doc: &RobotDoc, out: &mut Correction) {
        self.cycles += 1;
        let pose = doc
            .r_sol
            .filter(|p| p.values().iter().all(|v| v.is_finite()));
        if pose.is_some() {
            self.last_pose = pose;
        }
        match self.phase {
            Phase::Waiting => {
                let Some(p) = pose else {
                    self.end(out, Err(NotReached::NoPose), 0);
                    return;
                };
                let offset = p.to_isometry().inverse() * self.config.target_in_base;
                let (mm, deg) = size(&offset);
                if mm > self.config.limit_mm || deg > self.config.limit_deg {
                    self.end(out, Err(NotReached::BeyondLimits { mm, deg }), 0);
                    return;
                }
                let ramp_cycles = self.ramp_cycles(&offset);
                self.phase = Phase::Moving {
                    offset,
                    ramp_cycles,
                    k: 0,
                };
                self.answer_ramp(doc, out);
            }
            Phase::Moving { .. } => self.answer_ramp(doc, out),
            Phase::Ended { held, .. } => {
                out.rkorr = held;
                out.stop = true;
                out.dio |= END_FLAG;
            }
        }
    }

    fn answer_ramp(&mut self, doc: &RobotDoc, out: &mut Correction) {
        let Phase::Moving {
            offset,
            ramp_cycles,
            k,
        } = self.phase
        else {
            return;
        };
        let c = self.config;
        // This cycle's document shows the corrections of earlier cycles:
        // once the ramp is answered in full, the robot is waited for.
        if k >= ramp_cycles
            && let Some(p) = self.last_pose
        {
            let (mm, deg) = apart(&p.to_isometry(), &c.target_in_base);
            let actual_ok = doc.r_ist.is_none_or(|a| {
                let (amm, adeg) = apart(&a.to_isometry(), &c.target_in_base);
                amm <= 2.0 * c.tolerance_mm && adeg <= 2.0 * c.tolerance_deg
            });
            out.rkorr = Kuka::from_isometry(&offset);
            if mm <= c.tolerance_mm && deg <= c.tolerance_deg && actual_ok {
                self.end(out, Ok(()), ramp_cycles);
                return;
            }
            if k >= ramp_cycles + c.settle_cycles {
                self.end(out, Err(NotReached::NotSettled { mm, deg }), ramp_cycles);
                return;
            }
        }
        let u = ((k + 1) as f64 / ramp_cycles as f64).min(1.0);
        let s = u * u * (3.0 - 2.0 * u);
        out.rkorr = Kuka::from_isometry(&part_of(&offset, s));
        self.phase = Phase::Moving {
            offset,
            ramp_cycles,
            k: k + 1,
        };
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    /// A controller under `#ABSOLUTE`: each answer's correction takes
    /// effect `delay` cycles later, `RSol` the origin moved by it.
    struct Controller {
        origin: Isometry3<f64>,
        pending: Vec<Kuka>,
        applied: Kuka,
        delay: usize,
        follows: bool,
    }

    impl Controller {
        /// At [`origin`], applying answers `delay` cycles late, or none.
        fn at_origin(delay: usize, follows: bool) -> Controller {
            Controller {
                origin: origin(),
                pending: Vec::new(),
                applied: Kuka::default(),
                delay,
                follows,
            }
        }

        fn doc(&self, ipoc: u64) -> RobotDoc {
            let pose = Kuka::from_isometry(&(self.origin * self.applied.to_isometry()));
            RobotDoc {
                r_sol: Some(pose),
                r_ist: Some(pose),
                ipoc,
                ..RobotDoc::default()
            }
        }

        fn answer(&mut self, k: Kuka) {
            if !self.follows {
                return;
            }
            self.pending.push(k);
            if self.pending.len() > self.delay {
                self.applied = self.pending.remove(0);
            }
        }
    }

    fn origin() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(1800.0, -250.0, 1400.0),
            UnitQuaternion::from_euler_angles(0.1, 1.4, -0.3),
        )
    }

    /// Runs `c` against `ctl` for at most `max` cycles; returns the
    /// answers.
    fn run(c: &mut FineCorrection, ctl: &mut Controller, max: u64) -> Vec<Correction> {
        let mut answers = Vec::new();
        for i in 0..max {
            let mut out = Correction::default();
            c.correct(&ctl.doc(1000 + 4 * i), &mut out);
            ctl.answer(out.rkorr);
            answers.push(out);
            if out.stop {
                break;
            }
        }
        answers
    }

    fn offset(dx: f64, dy: f64, dz: f64, axis: Vector3<f64>, deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(dx, dy, dz),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()),
        )
    }

    #[test]
    fn a_correction_ramps_to_the_target_and_ends_with_the_flag() {
        let target = origin() * offset(0.8, -0.3, 0.2, Vector3::new(0.0, 1.0, 0.2), 0.4);
        let mut c = FineCorrection::new(CorrectionConfig::new(target, Cycle::Ms4));
        let mut ctl = Controller::at_origin(2, true);
        let answers = run(&mut c, &mut ctl, 1000);
        let o = c.outcome().unwrap();
        assert_eq!(o.result, Ok(()));
        let last = answers.last().unwrap();
        assert!(last.stop && last.dio & END_FLAG != 0);
        assert!(answers[..answers.len() - 1].iter().all(|a| !a.stop));
        // 0.88 mm at 20 mm/s is 44 ms, 0.4 deg at 5 deg/s 80 ms: 20 cycles.
        assert_eq!(o.ramp_cycles, 20);
        assert_eq!(o.cycles, 20 + 3, "the ramp, then the delay of two cycles");
        let (mm, deg) = apart(&o.pose_in_base.unwrap().to_isometry(), &target);
        assert!(mm < 0.002 && deg < 0.002, "{mm} mm, {deg} deg");
        // Smooth: no cycle's step is above 1.5 times the mean speed's.
        for w in answers.windows(2) {
            let step = (w[1].rkorr.to_isometry().translation.vector
                - w[0].rkorr.to_isometry().translation.vector)
                .norm();
            assert!(step <= 1.5 * 20.0 * 0.004 + 1e-9, "{step} mm in a cycle");
        }
        // A document after the end is answered with the whole correction.
        let mut out = Correction::default();
        c.correct(&ctl.doc(9999), &mut out);
        assert!(out.stop && out.rkorr == last.rkorr);
    }

    #[test]
    fn a_correction_beyond_the_context_limits_moves_nothing() {
        let target = origin() * offset(6.0, 0.0, 0.0, Vector3::z(), 0.1);
        let mut c = FineCorrection::new(CorrectionConfig::new(target, Cycle::Ms4));
        let mut ctl = Controller::at_origin(2, true);
        let answers = run(&mut c, &mut ctl, 100);
        assert_eq!(answers.len(), 1);
        assert!(answers[0].stop && answers[0].rkorr == Kuka::default());
        match c.outcome().unwrap().result {
            Err(NotReached::BeyondLimits { mm, .. }) => assert!((mm - 6.0).abs() < 1e-9),
            other => panic!("{other:?}"),
        }
        let turned = origin() * offset(0.0, 0.0, 0.0, Vector3::y(), 2.5);
        let mut c = FineCorrection::new(CorrectionConfig::new(turned, Cycle::Ms4));
        run(&mut c, &mut ctl, 100);
        assert!(matches!(
            c.outcome().unwrap().result,
            Err(NotReached::BeyondLimits { .. })
        ));
    }

    #[test]
    fn a_robot_that_does_not_move_ends_not_settled() {
        let target = origin() * offset(0.5, 0.0, 0.0, Vector3::z(), 0.0);
        let mut c = FineCorrection::new(CorrectionConfig::new(target, Cycle::Ms12));
        let mut ctl = Controller::at_origin(2, false);
        let answers = run(&mut c, &mut ctl, 10_000);
        let o = c.outcome().unwrap();
        // 25 ms is 3 cycles of 12 ms; 400 ms to settle is 33 more.
        assert_eq!(o.ramp_cycles, 3);
        assert_eq!(answers.len(), 3 + 33 + 1);
        match o.result {
            Err(NotReached::NotSettled { mm, .. }) => assert!((mm - 0.5).abs() < 1e-6),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn documents_without_a_pose_end_it_at_once() {
        let mut c = FineCorrection::new(CorrectionConfig::new(origin(), Cycle::Ms4));
        let mut out = Correction::default();
        c.correct(&RobotDoc::default(), &mut out);
        assert!(out.stop);
        assert_eq!(c.outcome().unwrap().result, Err(NotReached::NoPose));
        let fresh = FineCorrection::new(CorrectionConfig::new(origin(), Cycle::Ms4));
        assert_eq!(fresh.outcome_now().result, Err(NotReached::NoPose));
    }

    proptest! {
        #[test]
        fn every_correction_within_the_limits_is_reached(
            dx in -4.9f64..4.9, dy in -4.9f64..4.9, dz in -4.9f64..4.9,
            ax in -1.0f64..1.0, ay in -1.0f64..1.0, deg in 0.0f64..1.9,
            delay in 1usize..6, slow in any::<bool>(),
        ) {
            let axis = Vector3::new(ax, ay, 1.0);
            let target = origin() * offset(dx, dy, dz, axis, deg);
            let cycle = if slow { Cycle::Ms12 } else { Cycle::Ms4 };
            let mut c = FineCorrection::new(CorrectionConfig::new(target, cycle));
            let mut ctl = Controller::at_origin(delay, true);
            let answers = run(&mut c, &mut ctl, 100_000);
            let o = c.outcome().unwrap();
            prop_assert_eq!(o.result, Ok(()));
            // The ramp and the delay; less when the target is met sooner.
            prop_assert!(o.cycles <= o.ramp_cycles + delay as u64 + 1);
            let (mm, d) = apart(&o.pose_in_base.unwrap().to_isometry(), &target);
            prop_assert!(mm < 0.002 && d < 0.002);
            // Within the endpoint's per-cycle limits (0.5 mm, 0.1 deg).
            for w in answers.windows(2) {
                let a = w[0].rkorr.values();
                let b = w[1].rkorr.values();
                for i in 0..3 {
                    prop_assert!((b[i] - a[i]).abs() <= 0.5);
                }
            }
        }
    }
}
