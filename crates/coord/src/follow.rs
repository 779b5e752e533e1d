//! [`Follow`]: the slave's correction each RSI cycle from the master's
//! actual pose.
//!
//! The master's documents ([`Follow::master_document`]) give its actual
//! flange pose in its base (`RIst`, `$TOOL` the flange) at its clock's tick
//! (`IPOC`); the last three are kept. For each slave document
//! ([`Follow::slave_correction`]) the corrector works out when the
//! correction it answers now will be reached by the slave's tool, on the
//! PC's clock:
//!
//! ```text
//! reached = tick of the slave's document (its IPOC on the PC's clock)
//!         + delay cycles x cycle       (the controller applies it then)
//!         + lead                       (fine interpolation and servo lag)
//! ```
//!
//! and predicts the master's pose at that moment on the master's clock:
//! its position by the parabola through the last three samples (its
//! acceleration bounded by `max_accel_mm_s2`), its orientation turning on at
//! the last two samples' rate, neither extrapolated beyond
//! `max_extrapolation_s` (counted). Both clocks are mapped with [`ClockMap`], so
//! network jitter moves only which sample is the newest, not the times.
//! The prediction goes through [`cell::process::slave_pose`] (the slave's
//! tool on the master's axis, `gap_mm` beyond its tool point, facing it)
//! and becomes the `#ABSOLUTE` correction from the slave's programmed pose,
//! in the TOOL frame (the RSI context's `RefCorrSys`), kept within the
//! limits by [`rsi::Limiter`]. Without a master pose yet (or without the
//! slave's programmed pose, or a joint solution for the target), the last
//! correction is answered again: under `#ABSOLUTE` no correction would send
//! the slave back to where it was programmed. Documents with damaged
//! (non-finite) poses are ignored.
//!
//! Kinematics: without identified models, poses are the controllers'
//! Cartesian ones, and the error of each robot's own model stays in the
//! result. With the cell's geometry holding both robots' identified models
//! ([`FollowConfig::identified`]), the master's pose is `RIst` moved by
//! its identified model's difference from the nominal one at the axes it
//! reports (`AIPos`), and the slave is commanded the
//! pose its controller's model maps to the joints its identified model
//! needs for the target ([`CellGeometry::command_in_base`], the hole
//! cycle's way); that costs an inverse of the identified model each cycle.

use cell::hole::RobotId;
use cell::layout::CellGeometry;
use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rsi::{Correction, Cycle, Limiter, Limits, Mode, RobotDoc};

use crate::clock::{ClockMap, ms_to_s};

/// The follow corrector's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowConfig {
    /// The master (the drilling robot); the other robot is driven.
    pub master: RobotId,
    /// The slave's base from the master's at the robots' rail positions
    /// (the calibration: `cell::layout::CellGeometry::base_from_base`).
    pub slave_base_from_master_base: Isometry3<f64>,
    /// The tool's length along the flange's X (mm), both robots.
    pub tool_length_mm: f64,
    /// The slave's tool point beyond the master's along the master's tool
    /// axis (mm): the skin stack and both tools' stand-off.
    pub gap_mm: f64,
    /// The slave's programmed flange pose in its base while corrected (its pose
    /// at `RSI_ON`): the corrections are from it. `None`: the `RSol` of the
    /// first slave document (where the slave stands when the corrector
    /// starts; corrected motion must begin with the corrector running).
    pub slave_origin_in_slave_base: Option<Isometry3<f64>>,
    /// The slave's RSI cycle.
    pub slave_cycle: Cycle,
    /// Cycles from an answer to the slave's applying it.
    pub slave_delay_cycles: u32,
    /// From the slave's applying a correction to its tool's reaching it
    /// (s): the fine interpolator's cycle and the servo's lag, as identified
    /// on the cell.
    pub slave_lead_s: f64,
    /// The least one-way delay from a controller's tick to its document's
    /// arrival at the PC (s).
    pub one_way_s: f64,
    /// The longest the master's pose is extrapolated (s); beyond, it is held.
    pub max_extrapolation_s: f64,
    /// The largest acceleration of the master's flange the prediction
    /// believes (mm/s^2): a parabola through samples that arrived damaged
    /// in time (a controller's late cycle) is cut to it.
    pub max_accel_mm_s2: f64,
    /// The PC's correction limits.
    pub limits: Limits,
    /// Documents per window of the clocks' minimum filter.
    pub clock_window: u32,
    /// The cell's geometry, when both robots have identified models
    /// (`identified_models`): poses then go through them (see the module
    /// documentation). `None`: the controllers' own models.
    pub identified: Option<CellGeometry>,
}

impl FollowConfig {
    /// The settings with Tandem's defaults for everything but the geometry:
    /// robot 1 the master, a 4 ms slave that applies a correction 2 cycles on, 6 ms of lead, 0.1
    /// ms of least network delay, extrapolation up to 100 ms, accelerations
    /// up to 5 m/s^2 (beyond a KR 500's LIN acceleration), the
    /// [`Limits::FOLLOW`] limits, windows of 250 documents (1 s at 4 ms).
    pub fn new(
        slave_base_from_master_base: Isometry3<f64>,
        tool_length_mm: f64,
        gap_mm: f64,
        slave_origin_in_slave_base: Option<Isometry3<f64>>,
    ) -> Self {
        FollowConfig {
            master: RobotId::One,
            slave_base_from_master_base,
            tool_length_mm,
            gap_mm,
            slave_origin_in_slave_base,
            slave_cycle: Cycle::Ms4,
            slave_delay_cycles: 2,
            slave_lead_s: 0.006,
            one_way_s: 1.0e-4,
            max_extrapolation_s: 0.1,
            max_accel_mm_s2: 5000.0,
            limits: Limits::FOLLOW,
            clock_window: 250,
            identified: None,
        }
    }
}

/// A setting the corrector cannot work with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FollowError {
    /// A number is not finite, or negative where it must not be.
    #[error("follow setting {name} = {value} is not usable ({why})")]
    Setting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// A limit is not a positive finite number.
    #[error("follow limit {name} must be a positive finite number")]
    Limit {
        /// The limit.
        name: &'static str,
    },
}

/// What the corrector counted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FollowStats {
    /// Master documents taken.
    pub master_documents: u64,
    /// Master documents ignored (no `RIst`, or not newer than the last).
    pub master_ignored: u64,
    /// Slave cycles answered with a new correction.
    pub corrections: u64,
    /// Slave cycles answered with the last correction again (no master pose,
    /// or the clocks not known yet).
    pub held: u64,
    /// Slave cycles whose prediction reached past `max_extrapolation_s`.
    pub extrapolation_capped: u64,
    /// Slave cycles without a joint solution of the identified model for
    /// the target (the last correction answered again).
    pub unreachable: u64,
    /// Slave cycles whose correction the limits cut.
    pub clamped: u64,
    /// The longest extrapolation used (s).
    pub max_extrapolation_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    ipoc: u64,
    position: Vector3<f64>,
    rotation: UnitQuaternion<f64>,
}

/// The follow corrector of the slave's RSI endpoint.
#[derive(Debug, Clone)]
pub struct Follow {
    config: FollowConfig,
    master_clock: ClockMap,
    slave_clock: ClockMap,
    /// The master's last samples, newest last.
    history: Vec<Sample>,
    limiter: Limiter,
    last: [f64; 6],
    stats: FollowStats,
}

/// Samples kept of the master.
const HISTORY: usize = 3;

impl Follow {
    /// A corrector with no master pose yet.
    ///
    /// # Errors
    /// [`FollowError`] naming the first unusable setting.
    pub fn new(config: FollowConfig) -> Result<Follow, FollowError> {
        let bad = |name, value, why| Err(FollowError::Setting { name, value, why });
        for (name, value) in [
            ("tool_length_mm", config.tool_length_mm),
            ("gap_mm", config.gap_mm),
            ("slave_lead_s", config.slave_lead_s),
            ("one_way_s", config.one_way_s),
            ("max_extrapolation_s", config.max_extrapolation_s),
            ("max_accel_mm_s2", config.max_accel_mm_s2),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(name, value, "a finite number, not negative");
            }
        }
        let iso_ok = |i: &Isometry3<f64>| {
            i.translation.vector.iter().all(|v| v.is_finite())
                && i.rotation.coords.iter().all(|v| v.is_finite())
        };
        if !iso_ok(&config.slave_base_from_master_base) {
            return bad(
                "slave_base_from_master_base",
                f64::NAN,
                "a finite transform",
            );
        }
        if config
            .slave_origin_in_slave_base
            .is_some_and(|o| !iso_ok(&o))
        {
            return bad("slave_origin_in_slave_base", f64::NAN, "a finite transform");
        }
        if let Some(g) = &config.identified
            && g.identified_models.iter().any(Option::is_none)
        {
            return bad(
                "identified",
                f64::NAN,
                "a geometry with both robots' identified models",
            );
        }
        if let Some(name) = config.limits.invalid() {
            return Err(FollowError::Limit { name });
        }
        Ok(Follow {
            master_clock: ClockMap::new(config.clock_window, config.one_way_s),
            slave_clock: ClockMap::new(config.clock_window, config.one_way_s),
            history: Vec::with_capacity(HISTORY),
            limiter: Limiter::new(config.limits, Mode::Absolute),
            last: [0.0; 6],
            stats: FollowStats::default(),
            config,
        })
    }

    /// The settings.
    pub fn config(&self) -> &FollowConfig {
        &self.config
    }

    /// The counts so far.
    pub fn stats(&self) -> FollowStats {
        self.stats
    }

    /// The master's flange in its base as the cell believes it from its
    /// document: `RIst`, or with identified models `RIst` moved by the
    /// identified model's difference from the nominal one at `AIPos`.
    pub fn master_flange(&self, doc: &RobotDoc) -> Option<Isometry3<f64>> {
        match &self.config.identified {
            Some(g) => {
                // RIst times the identified model's correction at the axes:
                // the axes are sent to 1e-4 deg (micrometres at the tool),
                // too coarse to extrapolate, the correction varies slowly.
                let axes = doc.ai_pos?;
                let chain = g.identified_models[self.config.master.index()].as_ref()?;
                let nominal_from_identified =
                    g.model.forward(&axes).inverse() * chain.forward(&axes);
                Some(doc.r_ist?.to_isometry() * nominal_from_identified)
            }
            None => doc.r_ist.map(|p| p.to_isometry()),
        }
    }

    /// The pose to command the slave (in its base) for its flange to be at
    /// `want_in_slave_base`: `want_in_slave_base` itself, or with identified models
    /// the pose the controller's model maps to the identified model's joints
    /// nearest `near`; `None` when those have no solution.
    pub fn slave_command(
        &self,
        want_in_slave_base: &Isometry3<f64>,
        near: Option<&[f64; 6]>,
    ) -> Option<Isometry3<f64>> {
        match &self.config.identified {
            Some(g) => g
                .command_in_base(self.config.master.other().index(), want_in_slave_base, near)
                .map(|c| c.flange_in_base),
            None => Some(*want_in_slave_base),
        }
    }

    /// Takes the master's document that arrived at `arrival_s`; one
    /// without a usable pose (none, or not finite) is counted and ignored.
    pub fn master_document(&mut self, arrival_s: f64, doc: &RobotDoc) {
        let Some(iso) = self.master_flange(doc).filter(|i| {
            i.translation
                .vector
                .iter()
                .chain(i.rotation.coords.iter())
                .all(|v| v.is_finite())
        }) else {
            self.stats.master_ignored += 1;
            return;
        };
        if self.history.last().is_some_and(|s| s.ipoc >= doc.ipoc) {
            self.stats.master_ignored += 1;
            return;
        }
        self.master_clock.observe(doc.ipoc, arrival_s);
        if self.history.len() == HISTORY {
            self.history.remove(0);
        }
        self.history.push(Sample {
            t_s: ms_to_s(doc.ipoc),
            ipoc: doc.ipoc,
            position: iso.translation.vector,
            rotation: iso.rotation,
        });
        self.stats.master_documents += 1;
    }

    /// The master's flange in its base predicted at its clock's `t_s`, and the
    /// extrapolation used (s); `None` before its first document.
    pub fn predicted_master(&self, t_s: f64) -> Option<(Isometry3<f64>, f64)> {
        let newest = *self.history.last()?;
        let h = (t_s - newest.t_s).clamp(0.0, self.config.max_extrapolation_s);
        let mut position = newest.position;
        let mut rotation = newest.rotation;
        let n = self.history.len();
        if n >= 2 {
            let prev = self.history[n - 2];
            let dt = newest.t_s - prev.t_s;
            let mut velocity = (newest.position - prev.position) / dt;
            if n >= 3 {
                // The parabola through the three: its slope and curvature at
                // the newest.
                let first = self.history[n - 3];
                let dt0 = prev.t_s - first.t_s;
                let v0 = (prev.position - first.position) / dt0;
                let mut accel = (velocity - v0) / ((dt + dt0) / 2.0);
                let most = self.config.max_accel_mm_s2;
                if accel.norm() > most {
                    accel *= most / accel.norm();
                }
                velocity += accel * (dt / 2.0);
                position += accel * (h * h / 2.0);
            }
            position += velocity * h;
            let turn = prev.rotation.rotation_to(&newest.rotation).scaled_axis() / dt;
            rotation = UnitQuaternion::from_scaled_axis(turn * h) * newest.rotation;
        }
        Some((
            Isometry3::from_parts(Translation3::from(position), rotation),
            t_s - newest.t_s,
        ))
    }

    /// The slave's target flange pose in its base for the master's flange at
    /// `master_flange_in_master_base`.
    pub fn slave_target_in_slave_base(
        &self,
        master_flange_in_master_base: &Isometry3<f64>,
    ) -> Isometry3<f64> {
        cell::process::slave_pose(
            master_flange_in_master_base,
            &self.config.slave_base_from_master_base,
            self.config.tool_length_mm,
            self.config.gap_mm,
        )
    }

    /// Fills `out` with the correction for the slave's document that arrived
    /// at `arrival_s` (see the module documentation).
    pub fn slave_correction(&mut self, arrival_s: f64, doc: &RobotDoc, out: &mut Correction) {
        self.slave_clock.observe(doc.ipoc, arrival_s);
        if self.config.slave_origin_in_slave_base.is_none() {
            match doc
                .r_sol
                .filter(|p| p.values().iter().all(|v| v.is_finite()))
            {
                Some(p) => self.config.slave_origin_in_slave_base = Some(p.to_isometry()),
                None => {
                    self.stats.held += 1;
                    out.rkorr = Kuka::from_values(self.last);
                    return;
                }
            }
        }
        let c = &self.config;
        let applied_ipoc = doc
            .ipoc
            .saturating_add(u64::from(c.slave_delay_cycles) * c.slave_cycle.ms());
        let predicted = self
            .slave_clock
            .local_s(applied_ipoc)
            .map(|applied| applied + c.slave_lead_s)
            .and_then(|reached| self.master_clock.controller_s(reached))
            .and_then(|t| self.predicted_master(t));
        let Some((master, extrapolation)) = predicted else {
            self.stats.held += 1;
            out.rkorr = Kuka::from_values(self.last);
            return;
        };
        if extrapolation > self.config.max_extrapolation_s {
            self.stats.extrapolation_capped += 1;
        }
        self.stats.max_extrapolation_s = self.stats.max_extrapolation_s.max(extrapolation);
        let target = self.slave_target_in_slave_base(&master);
        let Some(command) = self.slave_command(&target, doc.ai_pos.as_ref()) else {
            self.stats.unreachable += 1;
            out.rkorr = Kuka::from_values(self.last);
            return;
        };
        let origin = self
            .config
            .slave_origin_in_slave_base
            .unwrap_or_else(Isometry3::identity);
        let correction = origin.inverse() * command;
        let mut v = Kuka::from_isometry(&correction).values();
        if self.limiter.cartesian(&mut v) {
            self.stats.clamped += 1;
        }
        self.last = v;
        self.stats.corrections += 1;
        out.rkorr = Kuka::from_values(v);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    /// The master's flange at its clock's `t` (s): a line along Y at
    /// `v` mm/s, its tool (flange X) pointing along -X of its base.
    fn master_at(t: f64, v: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(1800.0, -300.0 + v * t, 1200.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        )
    }

    fn doc(pose: &Isometry3<f64>, ipoc: u64) -> RobotDoc {
        RobotDoc {
            r_ist: Some(Kuka::from_isometry(pose)),
            ipoc,
            ..RobotDoc::default()
        }
    }

    fn slave_base_from_master_base() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(3600.0, 150.0, -20.0),
            UnitQuaternion::from_euler_angles(0.001, -0.002, std::f64::consts::PI),
        )
    }

    fn corrector(v: f64) -> Follow {
        let mut f = Follow::new(FollowConfig::new(
            slave_base_from_master_base(),
            400.0,
            30.0,
            None,
        ))
        .unwrap();
        let origin = f.slave_target_in_slave_base(&master_at(0.0, v));
        f.config.slave_origin_in_slave_base = Some(origin);
        f
    }

    #[test]
    fn without_a_master_pose_the_correction_is_held() {
        let mut f = corrector(100.0);
        let mut out = Correction::default();
        f.slave_correction(1.0, &doc(&Isometry3::identity(), 4), &mut out);
        assert_eq!(out.rkorr, Kuka::default());
        assert_eq!(f.stats().held, 1);
    }

    proptest! {
        /// On a master moving steadily, and whatever the jitter and the
        /// clocks' offsets, the slave is sent where the master's tool will
        /// be when the correction has reached the slave's tool.
        #[test]
        fn the_slave_is_sent_where_the_master_will_be(
            v in -300.0..300.0f64,
            master_phase in 0.0..4.0e-3f64,
            slave_phase in 0.0..4.0e-3f64,
            master_base in 0..10_000_000u64,
            slave_base in 0..10_000_000u64,
            jitter in proptest::collection::vec(0.0..1.5e-3f64, 30),
        ) {
            let mut f = corrector(v);
            let one_way = f.config.one_way_s;
            let mut out = Correction::default();
            // Each clock ticks every 4 ms at its phase on the PC's clock,
            // counting from its own base; the first documents come with the
            // least delay, so the clocks are mapped exactly.
            for (k, j) in jitter.iter().enumerate() {
                let tick = 4.0e-3 * k as f64;
                let j = if k == 0 { 0.0 } else { *j };
                let master_tick = tick + master_phase;
                f.master_document(
                    master_tick + one_way + j,
                    &doc(&master_at(master_tick, v), master_base + 4 * k as u64),
                );
                f.slave_correction(
                    tick + slave_phase + one_way + j,
                    &doc(&Isometry3::identity(), slave_base + 4 * k as u64),
                    &mut out,
                );
            }
            let reached = 4.0e-3 * 29.0 + slave_phase + 0.008 + f.config.slave_lead_s;
            let want = f.slave_target_in_slave_base(&master_at(reached, v));
            let got = f.config.slave_origin_in_slave_base.unwrap() * out.rkorr.to_isometry();
            prop_assert!(
                (got.translation.vector - want.translation.vector).norm() < 1e-3,
                "got {:?}, want {:?}", got.translation, want.translation
            );
            prop_assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
            prop_assert_eq!(f.stats().held, 0);
        }
    }

    #[test]
    fn a_step_beyond_the_limit_is_cut_and_counted() {
        let mut f = corrector(100.0);
        let mut out = Correction::default();
        // The master stands 100 mm from where the slave was programmed.
        let far = master_at(1.0, 100.0);
        f.master_document(0.0001, &doc(&far, 0));
        f.slave_correction(0.0001, &doc(&Isometry3::identity(), 0), &mut out);
        assert_eq!(f.stats().clamped, 1);
        let step = Vector3::new(out.rkorr.x, out.rkorr.y, out.rkorr.z);
        assert!(step.amax() <= Limits::FOLLOW.per_cycle_mm + 1e-12);
    }

    /// A pose of arbitrary numbers, NaN and infinities among them.
    fn any_kuka() -> impl Strategy<Value = Kuka> {
        let v = prop_oneof![
            8 => -5.0e3..5.0e3f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => any::<f64>(),
        ];
        proptest::array::uniform6(v).prop_map(Kuka::from_values)
    }

    proptest! {
        /// Whatever the documents say (damaged poses, IPOC out of order,
        /// arrivals in any order), the corrector never panics, and every
        /// correction it answers is finite and within the limits: a step of
        /// at most one cycle's limit from the last.
        #[test]
        fn any_documents_give_bounded_corrections(
            docs in proptest::collection::vec(
                (any::<bool>(), proptest::option::of(any_kuka()), proptest::option::of(any_kuka()), 0..2_000u64, -1.0..1.0f64),
                1..60,
            ),
        ) {
            let mut f = corrector(100.0);
            let l = f.config.limits;
            let mut last = [0.0f64; 6];
            let mut t = 0.0;
            for (master, ist, sol, ipoc, dt) in docs {
                t += dt.abs() * 0.01;
                let doc = RobotDoc { r_ist: ist, r_sol: sol, ipoc, ..RobotDoc::default() };
                if master {
                    f.master_document(t, &doc);
                } else {
                    let mut out = Correction::default();
                    f.slave_correction(t, &doc, &mut out);
                    let v = out.rkorr.values();
                    for (i, (x, y)) in v.iter().zip(last).enumerate() {
                        prop_assert!(x.is_finite(), "{v:?}");
                        let (step, total) = if i < 3 {
                            (l.per_cycle_mm, l.total_mm)
                        } else {
                            (l.per_cycle_deg, l.total_deg)
                        };
                        prop_assert!((x - y).abs() <= step + 1e-9, "{v:?} after {last:?}");
                        prop_assert!(x.abs() <= total + 1e-9);
                    }
                    last = v;
                }
            }
        }
    }

    #[test]
    fn old_or_empty_master_documents_are_ignored() {
        let mut f = corrector(100.0);
        f.master_document(0.0, &doc(&master_at(0.0, 100.0), 8));
        f.master_document(0.0, &doc(&master_at(0.0, 100.0), 8));
        f.master_document(0.0, &RobotDoc::default());
        assert_eq!(f.stats().master_documents, 1);
        assert_eq!(f.stats().master_ignored, 2);
    }

    #[test]
    fn without_an_origin_the_first_slave_document_s_set_point_is_it() {
        let mut f = corrector(100.0);
        f.config.slave_origin_in_slave_base = None;
        let mut out = Correction::default();
        // The master stands; the slave's first document says where it was
        // programmed: 10 mm from where it should be.
        let master = master_at(0.0, 100.0);
        let want = f.slave_target_in_slave_base(&master);
        let programmed = want * Translation3::new(0.0, 0.0, -10.0);
        let slave_doc = RobotDoc {
            r_sol: Some(Kuka::from_isometry(&programmed)),
            ipoc: 0,
            ..RobotDoc::default()
        };
        for k in 0..10u64 {
            let t = 0.004 * k as f64 + 1e-4;
            f.master_document(t, &doc(&master, 4 * k));
            let d = RobotDoc {
                ipoc: 4 * k,
                ..slave_doc.clone()
            };
            f.slave_correction(t, &d, &mut out);
        }
        let origin = f.config.slave_origin_in_slave_base.unwrap();
        assert!((origin.translation.vector - programmed.translation.vector).norm() < 1e-6);
        assert!((out.rkorr.z - 10.0).abs() < 1e-9, "{:?}", out.rkorr);
    }

    #[test]
    fn unusable_settings_are_named() {
        let mut c = FollowConfig::new(Isometry3::identity(), 400.0, 30.0, None);
        c.slave_lead_s = f64::NAN;
        let e = Follow::new(c).unwrap_err();
        assert!(e.to_string().contains("slave_lead_s"), "{e}");
    }
}
