//! Motion durations that the planner and the simulator both use.
//!
//! This module owns the time a move takes and where it is at any instant:
//!
//! - [`Profile`]: a 1-D rest-to-rest velocity profile, trapezoidal, or
//!   triangular when the distance is too short to reach the speed limit;
//! - [`JointMove`]: a synchronised point-to-point (PTP) move of several joints,
//!   phase-synchronous as KUKA does it: every joint starts, stops accelerating,
//!   starts decelerating and stops at the same instants;
//! - [`linear_duration`]: a LIN move (translation at a Cartesian speed with
//!   the orientation interpolated alongside);
//! - [`rail_duration`]: a move of the seventh axis (the rail) on its own.
//!
//! It does not own kinematics (joint angles from poses), path geometry,
//! approximate positioning (blending of consecutive moves), jerk limits or the
//! controller's own planner: the profiles have piecewise-constant acceleration,
//! so durations are a model of the controller's, not a copy of them.
//!
//! Units: joints in degrees, deg/s and deg/s²; Cartesian motion in mm, mm/s
//! and mm/s²; time in seconds. Limits must be finite and greater than zero;
//! distances must be finite and may be negative (only their magnitude
//! matters for a duration).

use thiserror::Error;

/// Why a motion duration could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum MotionError {
    /// A distance or position is NaN or infinite.
    #[error("{what} is {value}: it must be a finite number")]
    NotFinite {
        /// The quantity (for example "distance").
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A speed or acceleration limit is NaN, infinite, zero or negative.
    #[error("{what} is {value}: it must be finite and greater than zero")]
    BadLimit {
        /// The limit (for example "speed").
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A joint's position or distance is NaN or infinite.
    #[error("joint A{} {what} is {value}: it must be a finite number", .joint + 1)]
    JointNotFinite {
        /// Zero-based joint index (shown as `A1`, `A2`, ... in the message).
        joint: usize,
        /// The quantity ("start position", "target position" or "distance").
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A joint's speed or acceleration limit is NaN, infinite, zero or negative.
    #[error("joint A{} {what} is {value}: it must be finite and greater than zero", .joint + 1)]
    JointBadLimit {
        /// Zero-based joint index (shown as `A1`, `A2`, ... in the message).
        joint: usize,
        /// The limit ("speed" or "acceleration").
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// The override is NaN or outside `(0, 1]`.
    #[error("override {value} is outside (0, 1]")]
    BadOverride {
        /// Its value.
        value: f64,
    },
    /// The limits are so small against the distance that the duration is not
    /// a finite number of seconds.
    #[error(
        "the move would take longer than any finite time: the limits are too small for the distance"
    )]
    DurationOverflow,
}

/// Checks that a limit is finite and greater than zero.
fn check_limit(what: &'static str, value: f64) -> Result<f64, MotionError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(MotionError::BadLimit { what, value })
    }
}

/// Checks that a quantity is finite.
fn check_finite(what: &'static str, value: f64) -> Result<f64, MotionError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(MotionError::NotFinite { what, value })
    }
}

/// Time-optimal rest-to-rest profile of a distance magnitude `d >= 0` with
/// limits `v > 0`, `a > 0`: `(peak speed, acceleration time, duration)`.
fn rest_to_rest(d: f64, v: f64, a: f64) -> (f64, f64, f64) {
    if d == 0.0 {
        return (0.0, 0.0, 0.0);
    }
    // Triangle: accelerate for sqrt(d/a), reaching sqrt(d a).
    let t_tri = (d / a).sqrt();
    let v_tri = a * t_tri;
    if v_tri <= v {
        (v_tri, t_tri, 2.0 * t_tri)
    } else {
        let ta = v / a;
        (v, ta, d / v + ta)
    }
}

/// A 1-D rest-to-rest velocity profile from 0 to a signed distance.
///
/// The speed ramps up at constant acceleration, cruises, and ramps down at
/// the same rate (trapezoid). When the distance is shorter than `v²/a` the
/// speed limit is never reached and the profile is a triangle. The switch
/// point is `|distance| = v_max² / a_max`, where both shapes coincide (the
/// cruise phase has zero length).
///
/// Durations: trapezoid `T = |d|/v + v/a`, triangle `T = 2 sqrt(|d|/a)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Signed distance.
    distance: f64,
    /// Magnitude of the distance.
    magnitude: f64,
    /// +1 or -1: the direction of motion.
    sign: f64,
    /// Magnitude of the cruise (or, for a triangle, peak) speed.
    peak_velocity: f64,
    /// Magnitude of the acceleration and deceleration.
    acceleration: f64,
    /// Length of the acceleration phase (equal to the deceleration phase).
    accel_time: f64,
    /// Total duration.
    duration: f64,
}

impl Profile {
    /// The time-optimal profile over `distance` (signed) within `v_max` and
    /// `a_max`, starting and ending at rest.
    ///
    /// # Errors
    /// [`MotionError::NotFinite`] for a NaN or infinite distance,
    /// [`MotionError::BadLimit`] for a limit that is not finite and positive,
    /// [`MotionError::DurationOverflow`] when the duration is not finite.
    ///
    /// ```
    /// use kin::motion::Profile;
    /// // 1000 mm at 500 mm/s and 1000 mm/s²: 0.5 s up, 1.5 s cruise, 0.5 s down.
    /// let p = Profile::new(1000.0, 500.0, 1000.0)?;
    /// assert!((p.duration() - 2.5).abs() < 1e-12);
    /// assert!((p.accel_time() - 0.5).abs() < 1e-12);
    /// # Ok::<(), kin::motion::MotionError>(())
    /// ```
    pub fn new(distance: f64, v_max: f64, a_max: f64) -> Result<Profile, MotionError> {
        let distance = check_finite("distance", distance)?;
        let v = check_limit("speed", v_max)?;
        let a = check_limit("acceleration", a_max)?;
        let magnitude = distance.abs();
        let (peak_velocity, accel_time, duration) = rest_to_rest(magnitude, v, a);
        if !duration.is_finite() {
            return Err(MotionError::DurationOverflow);
        }
        Ok(Profile {
            distance,
            magnitude,
            sign: if distance < 0.0 { -1.0 } else { 1.0 },
            peak_velocity,
            acceleration: if magnitude == 0.0 { 0.0 } else { a },
            accel_time,
            duration,
        })
    }

    /// A profile with given phase times: accelerate for `accel_time`, cruise
    /// until `duration - accel_time`, decelerate until `duration`. Callers
    /// guarantee `0 <= accel_time <= duration - accel_time` and finite values.
    fn with_timing(distance: f64, accel_time: f64, duration: f64) -> Profile {
        let magnitude = distance.abs();
        let cruise_end = duration - accel_time;
        let (peak_velocity, acceleration) = if magnitude == 0.0 || cruise_end <= 0.0 {
            (0.0, 0.0)
        } else {
            let v = magnitude / cruise_end;
            (v, v / accel_time)
        };
        Profile {
            distance,
            magnitude,
            sign: if distance < 0.0 { -1.0 } else { 1.0 },
            peak_velocity,
            acceleration,
            accel_time,
            duration,
        }
    }

    /// A profile that does not move and takes no time.
    const fn zero() -> Profile {
        Profile {
            distance: 0.0,
            magnitude: 0.0,
            sign: 1.0,
            peak_velocity: 0.0,
            acceleration: 0.0,
            accel_time: 0.0,
            duration: 0.0,
        }
    }

    /// Total duration in seconds (0 for a zero distance).
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Length of the acceleration phase in seconds; the deceleration phase is
    /// as long. Half the duration for a triangle.
    pub fn accel_time(&self) -> f64 {
        self.accel_time
    }

    /// The signed distance covered.
    pub fn distance(&self) -> f64 {
        self.distance
    }

    /// The largest speed reached (a magnitude): the cruise speed of a
    /// trapezoid, the peak of a triangle.
    pub fn peak_velocity(&self) -> f64 {
        self.peak_velocity
    }

    /// The magnitude of the acceleration and of the deceleration.
    pub fn acceleration(&self) -> f64 {
        self.acceleration
    }

    /// True when the profile never cruises (the speed limit is not reached,
    /// or is reached only for an instant at the switch point).
    pub fn is_triangular(&self) -> bool {
        self.duration - 2.0 * self.accel_time <= 0.0
    }

    /// Signed position and velocity at time `t` seconds after the start.
    ///
    /// `t` is clamped to `[0, duration]`: before the start the profile is at
    /// `(0, 0)`, after the end at `(distance, 0)`. A NaN `t` counts as 0.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let t = if t.is_nan() { 0.0 } else { t };
        if t >= self.duration {
            return (self.distance, 0.0);
        }
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        let (ta, tt) = (self.accel_time, self.duration);
        let (v, a) = (self.peak_velocity, self.acceleration);
        let (s, ds) = if t < ta {
            (0.5 * a * t * t, a * t)
        } else if t <= tt - ta {
            (v * (t - 0.5 * ta), v)
        } else {
            let left = tt - t;
            (self.magnitude - 0.5 * a * left * left, a * left)
        };
        (self.sign * s, self.sign * ds)
    }
}

/// A synchronised point-to-point move of `N` joints (six by default).
///
/// Phase-synchronous, as KUKA's PTP: all joints start together, end their
/// acceleration together, start decelerating together and stop together, so
/// the joint-space path is a straight line. Each joint follows a trapezoid
/// (or triangle) with the shared acceleration time `ta` and duration `T`, and
/// the pair `(ta, T)` is the fastest for which every joint stays within its
/// speed and acceleration limits, both scaled by the override (`speed *
/// override`, `accel * override²`).
///
/// With `c = T - ta` (the time the cruise ends), joint `i` needs
/// `|dᵢ| / c <= vᵢ` and `|dᵢ| / (c ta) <= aᵢ`, and `ta <= c`. So
/// `c = max(maxᵢ |dᵢ|/vᵢ, sqrt(maxᵢ |dᵢ|/aᵢ))`, `ta = maxᵢ (|dᵢ|/aᵢ) / c`.
/// The joint with the largest `|dᵢ|/aᵢ` always uses its full acceleration;
/// when the move cruises, the joint with the largest `|dᵢ|/vᵢ` uses its full
/// speed. The synchronised duration is never shorter than the slowest joint's
/// own time-optimal move, and is longer when different joints are limited
/// by speed and by acceleration.
///
/// `N = 7` covers a robot with its rail moved as a synchronised external axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMove<const N: usize = 6> {
    /// Start positions.
    from: [f64; N],
    /// Target positions.
    to: [f64; N],
    /// Each joint's profile (from 0 to `to - from`).
    profiles: [Profile; N],
    /// Shared acceleration time.
    accel_time: f64,
    /// Shared duration.
    duration: f64,
    /// The joint with the longest individual duration, if any joint moves.
    leading: Option<usize>,
}

impl<const N: usize> JointMove<N> {
    /// Plans the synchronised move from `from` to `to` (degrees) with joint
    /// limits `speed` (deg/s) and `accel` (deg/s²) scaled by
    /// `override_fraction` in `(0, 1]`.
    ///
    /// # Errors
    /// [`MotionError::BadOverride`] for an override that is NaN or outside
    /// `(0, 1]`; [`MotionError::JointNotFinite`] for a NaN or infinite
    /// position (or a distance that overflows);
    /// [`MotionError::JointBadLimit`] for a limit that is not finite and
    /// positive; [`MotionError::DurationOverflow`] when the duration is not
    /// finite. Limits are checked for every joint, moving or not.
    ///
    /// ```
    /// use kin::motion::JointMove;
    /// let from = [0.0; 6];
    /// let to = [90.0, -45.0, 30.0, 0.0, 10.0, 180.0];
    /// let speed = [100.0, 90.0, 90.0, 150.0, 150.0, 200.0];
    /// let accel = [200.0, 180.0, 180.0, 300.0, 300.0, 400.0];
    /// let m = JointMove::new(&from, &to, &speed, &accel, 1.0)?;
    /// assert_eq!(m.at(m.duration()), to);
    /// assert_eq!(m.leading_joint(), Some(0));
    /// # Ok::<(), kin::motion::MotionError>(())
    /// ```
    pub fn new(
        from: &[f64; N],
        to: &[f64; N],
        speed: &[f64; N],
        accel: &[f64; N],
        override_fraction: f64,
    ) -> Result<JointMove<N>, MotionError> {
        let ovr = override_fraction;
        if !(ovr > 0.0 && ovr <= 1.0) {
            return Err(MotionError::BadOverride { value: ovr });
        }
        let mut dist = [0.0; N];
        let mut v_lim = [0.0; N];
        let mut a_lim = [0.0; N];
        for j in 0..N {
            let not_finite = |what, value| MotionError::JointNotFinite {
                joint: j,
                what,
                value,
            };
            let bad_limit = |what, value| MotionError::JointBadLimit {
                joint: j,
                what,
                value,
            };
            if !from[j].is_finite() {
                return Err(not_finite("start position", from[j]));
            }
            if !to[j].is_finite() {
                return Err(not_finite("target position", to[j]));
            }
            if !(speed[j].is_finite() && speed[j] > 0.0) {
                return Err(bad_limit("speed", speed[j]));
            }
            if !(accel[j].is_finite() && accel[j] > 0.0) {
                return Err(bad_limit("acceleration", accel[j]));
            }
            dist[j] = to[j] - from[j];
            if !dist[j].is_finite() {
                return Err(not_finite("distance", dist[j]));
            }
            v_lim[j] = speed[j] * ovr;
            a_lim[j] = accel[j] * ovr * ovr;
        }

        // c >= |d|/v for every joint; c * ta >= |d|/a for every joint.
        let mut speed_bound: f64 = 0.0;
        let mut accel_bound: f64 = 0.0;
        let mut leading = None;
        let mut leading_time = 0.0;
        for j in 0..N {
            let d = dist[j].abs();
            if d == 0.0 {
                continue;
            }
            speed_bound = speed_bound.max(d / v_lim[j]);
            accel_bound = accel_bound.max(d / a_lim[j]);
            let (_, _, own) = rest_to_rest(d, v_lim[j], a_lim[j]);
            if own > leading_time {
                leading_time = own;
                leading = Some(j);
            }
        }
        if !(speed_bound.is_finite() && accel_bound.is_finite()) {
            return Err(MotionError::DurationOverflow);
        }
        // The cruise ends at c = max(speed bound, sqrt(accel bound)) with
        // ta = accel bound / c; when the root wins, ta = c exactly (triangle).
        let root = accel_bound.sqrt();
        let (cruise_end, accel_time) = if root >= speed_bound {
            (root, root)
        } else {
            (speed_bound, accel_bound / speed_bound)
        };
        if cruise_end == 0.0 {
            // Nothing moves (or the distances underflow every bound).
            return Ok(JointMove {
                from: *from,
                to: *to,
                profiles: [Profile::zero(); N],
                accel_time: 0.0,
                duration: 0.0,
                leading,
            });
        }
        let duration = cruise_end + accel_time;
        if !duration.is_finite() {
            return Err(MotionError::DurationOverflow);
        }
        let mut profiles = [Profile::zero(); N];
        for (p, &d) in profiles.iter_mut().zip(dist.iter()) {
            *p = Profile::with_timing(d, accel_time, duration);
        }
        Ok(JointMove {
            from: *from,
            to: *to,
            profiles,
            accel_time,
            duration,
            leading,
        })
    }

    /// Duration of the move in seconds (0 when no joint moves).
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The shared acceleration time in seconds (the deceleration phase is as
    /// long).
    pub fn accel_time(&self) -> f64 {
        self.accel_time
    }

    /// The leading joint (zero-based) in KUKA's sense: the one whose own
    /// time-optimal move at the scaled limits takes longest (the lowest index
    /// on a tie). `None` when no joint moves.
    pub fn leading_joint(&self) -> Option<usize> {
        self.leading
    }

    /// Joint `joint`'s profile (distance `to - from`), or `None` past the last
    /// joint.
    pub fn profile(&self, joint: usize) -> Option<&Profile> {
        self.profiles.get(joint)
    }

    /// Start positions.
    pub fn from(&self) -> &[f64; N] {
        &self.from
    }

    /// Target positions.
    pub fn to(&self) -> &[f64; N] {
        &self.to
    }

    /// Joint positions (degrees) at time `t` seconds after the start, clamped
    /// to `[0, duration]`; exactly the target at and after the end. A NaN `t`
    /// counts as 0.
    pub fn at(&self, t: f64) -> [f64; N] {
        let t = if t.is_nan() { 0.0 } else { t };
        if t >= self.duration {
            return self.to;
        }
        let mut q = self.from;
        for (qj, p) in q.iter_mut().zip(self.profiles.iter()) {
            *qj += p.at(t).0;
        }
        q
    }

    /// Joint velocities (deg/s) at time `t`, clamped as [`JointMove::at`].
    pub fn velocities_at(&self, t: f64) -> [f64; N] {
        let mut v = [0.0; N];
        for (vj, p) in v.iter_mut().zip(self.profiles.iter()) {
            *vj = p.at(t).1;
        }
        v
    }
}

/// Duration in seconds of a LIN move: `distance_mm` of translation at
/// `speed_mm_s` and `accel_mm_s2`, while the orientation turns through
/// `rotation_deg` (the angle of the relative rotation) at `rot_speed_deg_s`
/// and `rot_accel_deg_s2`.
///
/// Translation and rotation each get a rest-to-rest [`Profile`]; the move
/// takes the longer of the two (the other is slowed to match, as the
/// controller does). Signs of the distance and the angle are ignored. All four
/// limits are checked even when a distance is zero.
///
/// # Errors
/// [`MotionError::NotFinite`] for a NaN or infinite distance or angle,
/// [`MotionError::BadLimit`] for a limit that is not finite and positive,
/// [`MotionError::DurationOverflow`] when a duration is not finite.
///
/// ```
/// // 300 mm at 200 mm/s, 1000 mm/s²: 0.2 s ramps, 1.3 s cruise = 1.7 s.
/// let t = kin::motion::linear_duration(300.0, 5.0, 200.0, 1000.0, 60.0, 120.0)?;
/// assert!((t - 1.7).abs() < 1e-12);
/// # Ok::<(), kin::motion::MotionError>(())
/// ```
pub fn linear_duration(
    distance_mm: f64,
    rotation_deg: f64,
    speed_mm_s: f64,
    accel_mm_s2: f64,
    rot_speed_deg_s: f64,
    rot_accel_deg_s2: f64,
) -> Result<f64, MotionError> {
    let translation = Profile::new(distance_mm, speed_mm_s, accel_mm_s2)?;
    check_finite("rotation", rotation_deg)?;
    check_limit("rotation speed", rot_speed_deg_s)?;
    check_limit("rotation acceleration", rot_accel_deg_s2)?;
    let rotation = Profile::new(rotation_deg, rot_speed_deg_s, rot_accel_deg_s2)?;
    Ok(translation.duration().max(rotation.duration()))
}

/// Duration in seconds of a rail (seventh axis) move of `distance_mm`
/// (signed) at `speed_mm_s` and `accel_mm_s2`, rest to rest.
///
/// # Errors
/// As [`Profile::new`].
pub fn rail_duration(
    distance_mm: f64,
    speed_mm_s: f64,
    accel_mm_s2: f64,
) -> Result<f64, MotionError> {
    Ok(Profile::new(distance_mm, speed_mm_s, accel_mm_s2)?.duration())
}
