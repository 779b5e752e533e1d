//! [`Trace`]: one robot's reported poses (`RIst`) during a live follow, on
//! the PC's clock, and [`follow_error`]: the follow error measured from two
//! traces afterwards, as the controllers report it.
//!
//! A trace is recorded on the endpoint's thread: its samples are
//! preallocated ([`Trace::for_duration`], [`TRACE_S`] of cycles by
//! default) and a sample beyond them is counted and dropped, so recording
//! never allocates within a cycle.
//!
//! The measurement, for each of the slave's documents: the slave's `RIst`
//! against [`Follow::slave_target_in_slave_base`] of the master's `RIst` at
//! the same instant. Both controllers' clocks (`IPOC`) are mapped onto the
//! PC's from the recorded arrivals, the corrector's way
//! ([`crate::ClockMap`]: the least `arrival - IPOC`, less the least
//! one-way delay), with the minimum taken over `clock_window` documents
//! centred on each document (the whole run is known afterwards, so the
//! window need not trail); the corrector's own maps are not used. The master's
//! pose at the slave's tick is interpolated between its two samples around
//! it (position linearly, orientation on the great arc); a slave document
//! whose tick is outside the master's samples is counted, not measured.
//! The error is the distance between the slave's tool point and the
//! target's (mm; the tool along the flange's X, `tool_length_mm`) and the
//! angle between their orientations (deg).
//!
//! This is the error as the controllers see themselves (`RIst`, the motor
//! side through the controller's model), not against a tracker's truth:
//! the servo's lag, the structure's sway and kinematic errors are not in
//! it unless the controller's report has them.

use std::collections::VecDeque;
use std::time::Duration;

use geom::frame::Kuka;
use geom::summary::MeanMax;
use nalgebra::{Isometry3, Point3, Translation3};
use rsi::Cycle;

use crate::clock::ms_to_s;
use crate::follow::Follow;

/// How long a trace holds by default (s).
pub const TRACE_S: f64 = 60.0;

/// One recorded document.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// When it arrived, on the PC's monotonic clock (s from the follow's
    /// start).
    pub arrival_s: f64,
    /// Its `IPOC` (ms, the controller's clock).
    pub ipoc: u64,
    /// Its `RIst`: the flange in the robot's base.
    pub pose: Kuka,
}

/// One robot's recorded documents, oldest first.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trace {
    samples: Vec<TraceSample>,
    dropped: u64,
}

impl Trace {
    /// A trace with room for `n` samples.
    pub fn with_capacity(n: usize) -> Trace {
        Trace {
            samples: Vec::with_capacity(n),
            dropped: 0,
        }
    }

    /// A trace with room for `duration` of documents at `cycle`.
    pub fn for_duration(cycle: Cycle, duration: Duration) -> Trace {
        let n = duration.as_secs_f64() / cycle.duration().as_secs_f64();
        Trace::with_capacity(n.ceil() as usize)
    }

    /// Records a document; beyond the room made, it is counted and dropped
    /// (nothing is allocated).
    pub fn record(&mut self, arrival_s: f64, ipoc: u64, pose: Kuka) {
        if self.samples.len() < self.samples.capacity() {
            self.samples.push(TraceSample {
                arrival_s,
                ipoc,
                pose,
            });
        } else {
            self.dropped += 1;
        }
    }

    /// The samples, oldest first.
    pub fn samples(&self) -> &[TraceSample] {
        &self.samples
    }

    /// The newest sample.
    pub fn last(&self) -> Option<&TraceSample> {
        self.samples.last()
    }

    /// Documents dropped for want of room.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The follow error measured from two traces ([`follow_error`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FollowErrorMeasure {
    /// Slave documents measured.
    pub samples: u64,
    /// Slave documents not measured: their tick outside the master's
    /// samples, or a pose not finite.
    pub unmatched: u64,
    /// The tool points' distance (mm); `None` with no sample measured.
    pub mm: Option<MeanMax>,
    /// The orientations' angle (deg); `None` with no sample measured.
    pub deg: Option<MeanMax>,
}

/// Each sample's tick on the PC's clock (s): `IPOC` plus the least
/// `arrival - IPOC` within `window` samples centred on it, less
/// `one_way_s`.
fn ticks_on_pc(samples: &[TraceSample], window: u32, one_way_s: f64) -> Vec<f64> {
    let n = samples.len();
    let half = (window.max(1) as usize) / 2;
    let offset = |i: usize| samples[i].arrival_s - ms_to_s(samples[i].ipoc);
    // A sliding minimum over [i - half, i + half], indices in a deque
    // whose offsets increase.
    let mut ticks = Vec::with_capacity(n);
    let mut q: VecDeque<usize> = VecDeque::new();
    let mut next = 0usize;
    for (i, sample) in samples.iter().enumerate() {
        let hi = (i + half).min(n.saturating_sub(1));
        while next <= hi {
            let o = offset(next);
            while q.back().is_some_and(|&b| offset(b) >= o) {
                q.pop_back();
            }
            q.push_back(next);
            next += 1;
        }
        while q.front().is_some_and(|&f| f + half < i) {
            q.pop_front();
        }
        let least = q.front().map_or(f64::NAN, |&f| offset(f));
        // As ClockMap::local_s maps with its (trailing) minimum.
        ticks.push(ms_to_s(sample.ipoc) + least - one_way_s);
    }
    ticks
}

/// The follow error of `slave`'s documents against `master`'s through
/// `follow`'s geometry and clock settings (`clock_window`, `one_way_s`;
/// see the module documentation).
pub fn follow_error(master: &Trace, slave: &Trace, follow: &Follow) -> FollowErrorMeasure {
    let c = follow.config();
    let tool = Point3::new(c.tool_length_mm, 0.0, 0.0);
    // The master's samples by tick, a later IPOC only.
    let mut last_ipoc = None;
    let master_samples: Vec<TraceSample> = master
        .samples()
        .iter()
        .filter(|s| {
            let later = last_ipoc.is_none_or(|l| s.ipoc > l);
            if later {
                last_ipoc = Some(s.ipoc);
            }
            later && s.arrival_s.is_finite()
        })
        .copied()
        .collect();
    let master_ticks = ticks_on_pc(&master_samples, c.clock_window, c.one_way_s);
    let slave_samples: Vec<TraceSample> = slave
        .samples()
        .iter()
        .filter(|s| s.arrival_s.is_finite())
        .copied()
        .collect();
    let slave_ticks = ticks_on_pc(&slave_samples, c.clock_window, c.one_way_s);
    let finite = |i: &Isometry3<f64>| {
        i.translation
            .vector
            .iter()
            .chain(i.rotation.coords.iter())
            .all(|v| v.is_finite())
    };
    let mut mm = Vec::with_capacity(slave_samples.len());
    let mut deg = Vec::with_capacity(slave_samples.len());
    let mut unmatched = (slave.samples().len() - slave_samples.len()) as u64;
    for (s, &t) in slave_samples.iter().zip(&slave_ticks) {
        let k = master_ticks.partition_point(|&m| m <= t);
        if k == 0 || k == master_ticks.len() && master_ticks.last() != Some(&t) {
            unmatched += 1;
            continue;
        }
        let (a, b) = if k == master_ticks.len() {
            (k - 1, k - 1)
        } else {
            (k - 1, k)
        };
        let (pa, pb) = (
            master_samples[a].pose.to_isometry(),
            master_samples[b].pose.to_isometry(),
        );
        let span = master_ticks[b] - master_ticks[a];
        let u = if span > 0.0 {
            ((t - master_ticks[a]) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let position = pa.translation.vector.lerp(&pb.translation.vector, u);
        let rotation = pa
            .rotation
            .try_slerp(&pb.rotation, u, 1e-9)
            .unwrap_or(pb.rotation);
        let master_at = Isometry3::from_parts(Translation3::from(position), rotation);
        let got = s.pose.to_isometry();
        if !(finite(&master_at) && finite(&got)) {
            unmatched += 1;
            continue;
        }
        let want = follow.slave_target_in_slave_base(&master_at);
        mm.push(((got * tool) - (want * tool)).norm());
        deg.push(got.rotation.angle_to(&want.rotation).to_degrees());
    }
    FollowErrorMeasure {
        samples: mm.len() as u64,
        unmatched,
        mm: MeanMax::of(mm.iter().copied()),
        deg: MeanMax::of(deg.iter().copied()),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::follow::FollowConfig;
    use nalgebra::{UnitQuaternion, Vector3};

    const V: f64 = 100.0;

    /// The master's flange at PC time `t` (s): along Y at `V` mm/s from
    /// t = 0.2 s to 1.2 s, standing before and after.
    fn master_at(t: f64) -> Isometry3<f64> {
        let s = t.clamp(0.2, 1.2) - 0.2;
        Isometry3::from_parts(
            Translation3::new(1700.0, -50.0 + V * s, 1800.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.1),
        )
    }

    fn follow() -> Follow {
        let base2_from_base1 = Isometry3::from_parts(
            Translation3::new(4040.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        )
        .inverse();
        Follow::new(FollowConfig::new(base2_from_base1, 300.0, 40.0, None)).unwrap()
    }

    /// Traces of 1.4 s at 4 ms: the master's clock offset by `m0` ms, the
    /// slave's by `s0` ms and 1.3 ms of phase, arrivals a deterministic
    /// jitter of up to 2 ms late (every tenth on time); the slave `lag_s`
    /// behind where the corrector wants it.
    fn traces(f: &Follow, lag_s: f64, m0: u64, s0: u64) -> (Trace, Trace) {
        let one_way = f.config().one_way_s;
        let jitter = |k: u64| {
            if k.is_multiple_of(10) {
                0.0
            } else {
                ((k * 7919) % 2000) as f64 * 1e-6
            }
        };
        let mut master = Trace::for_duration(Cycle::Ms4, Duration::from_secs(2));
        let mut slave = Trace::for_duration(Cycle::Ms4, Duration::from_secs(2));
        for k in 0..350u64 {
            let tm = 0.004 * k as f64;
            master.record(
                tm + one_way + jitter(k),
                m0 + 4 * k,
                Kuka::from_isometry(&master_at(tm)),
            );
            let ts = tm + 0.0013;
            let pose = f.slave_target_in_slave_base(&master_at(ts - lag_s));
            slave.record(
                ts + one_way + jitter(k + 3),
                s0 + 4 * k,
                Kuka::from_isometry(&pose),
            );
        }
        (master, slave)
    }

    #[test]
    fn an_exact_follower_has_no_error() {
        let f = follow();
        let (master, slave) = traces(&f, 0.0, 5_000_000, 12_345);
        let e = follow_error(&master, &slave, &f);
        assert!(e.samples > 340, "{e:?}");
        assert!(e.unmatched <= 1, "{e:?}");
        let mm = e.mm.unwrap();
        // Kuka's angles in degrees to 1e-12 and the interpolation between
        // samples of a constant speed: nothing but rounding.
        assert!(mm.max < 1e-6, "{e:?}");
        assert!(e.deg.unwrap().max < 1e-6, "{e:?}");
    }

    #[test]
    fn a_lagging_follower_is_off_by_the_lag_times_the_speed() {
        let f = follow();
        let lag = 0.012;
        let (master, slave) = traces(&f, lag, 77, 9_000_000);
        let e = follow_error(&master, &slave, &f);
        let mm = e.mm.unwrap();
        assert!((mm.max - V * lag).abs() < 1e-6, "{e:?}");
        // While the master moves (1 s of the 1.4 s, less the lag at each
        // end) the slave is V x lag behind, at rest it is on target.
        // (the ramps at both ends add up to lag x lag).
        let moving = 1.0 / 1.4;
        assert!((mm.mean - V * lag * moving).abs() < 0.05 * V * lag, "{e:?}");
        assert!(e.deg.unwrap().max < 1e-6, "{e:?}");
    }

    #[test]
    fn documents_beyond_the_room_are_dropped_and_counted() {
        let mut t = Trace::with_capacity(2);
        for k in 0..5 {
            t.record(0.0, k, Kuka::default());
        }
        assert_eq!((t.samples().len(), t.dropped()), (2, 3));
        assert_eq!(t.last().unwrap().ipoc, 1);
    }

    #[test]
    fn without_master_samples_nothing_is_measured() {
        let f = follow();
        let (_, slave) = traces(&f, 0.0, 0, 0);
        let e = follow_error(&Trace::default(), &slave, &f);
        assert_eq!((e.samples, e.unmatched), (0, 350));
        assert_eq!(e.mm, None);
    }
}
