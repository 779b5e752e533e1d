//! The RSI object of `tandem robot-sim --server ... --rsi ADDR`: what a
//! controller running `robot/kuka/tandem_cell.src` does with RSI for the
//! cell's commands of corrected motion. A lead LIN ([`Lead`]) sends the
//! controller's RSI documents (context `TandemRsi`, `#RELATIVE`) toward the
//! endpoint while the LIN runs, the corrections answered applied to the
//! programmed path; a follow ([`Follow`]) moves by the answers alone
//! (`TandemFollow`, `#ABSOLUTE`) until an answer asks to stop, the
//! command ends it or the late limit is reached; a fine correction
//! ([`Context::Correct`]) is the same in `TandemRsi`, whose limits are the
//! correction's. Each run is a thread with
//! its own UDP socket around [`rsi::sim_link`]; the RSI endpoint's address
//! is the robot-sim's `--rsi`, as `TandemRsi.xml`'s `IP_NUMBER` and `PORT`
//! are the controller's.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use geom::frame::Kuka;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rsi::sim_link::{self, LinkEnd};
use rsi::{Cycle, LatencyHistogram, Limits, Mode, RsiRobotSim, SimConfig, SimStop};

/// The controller's RSI settings (the robot-sim's `--rsi`, `--cycle-ms`,
/// `--delay-cycles` and `--late-limit`).
#[derive(Debug, Clone, Copy)]
pub struct RsiSetup {
    /// The cell PC's RSI endpoint.
    pub target: SocketAddr,
    /// The RSI cycle.
    pub cycle: Cycle,
    /// Cycles from an answer to its effect.
    pub delay_cycles: usize,
    /// Late answers after which the controller stops.
    pub late_limit: u64,
}

/// The RSI context a run of corrections alone is in, as the KRL creates
/// it: its `PosCorr` limits hold the whole correction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Context {
    /// `TandemFollow` (`RSI_FOLLOW`, a [`proto::msg::Command::Follow`]):
    /// limits as wide as a coordinated move ([`Limits::FOLLOW`]'s totals).
    Follow,
    /// `TandemRsi` (`RSI_MOVE`, a [`proto::msg::Command::Correct`]): the
    /// fine correction's limits ([`Limits::TANDEM`]'s totals, 5 mm and
    /// 2 deg).
    Correct,
}

impl Context {
    /// The context's `PosCorr` limits (mm per axis, deg of rotation).
    pub fn pos_corr_limits(self) -> (f64, f64) {
        let l = match self {
            Context::Follow => Limits::FOLLOW,
            Context::Correct => Limits::TANDEM,
        };
        (l.total_mm, l.total_deg)
    }
}

impl RsiSetup {
    /// The simulated controller at `RSI_ON` in `mode`, standing at `pose`
    /// (the flange in the base) with `axes`, `e1_mm` as its `EIPos` E1.
    fn sim(
        &self,
        mode: Mode,
        pose: Kuka,
        axes: [f64; 6],
        e1_mm: f64,
    ) -> Result<RsiRobotSim, String> {
        self.sim_in(mode, pose, axes, e1_mm, None)
    }

    /// [`RsiSetup::sim`] with the context's `PosCorr` limits.
    fn sim_in(
        &self,
        mode: Mode,
        pose: Kuka,
        axes: [f64; 6],
        e1_mm: f64,
        pos_corr_limits: Option<(f64, f64)>,
    ) -> Result<RsiRobotSim, String> {
        RsiRobotSim::new(SimConfig {
            pos_corr_limits,
            cycle: self.cycle,
            delay_cycles: self.delay_cycles,
            late_limit: self.late_limit,
            mode,
            start_pose: pose,
            start_axes: axes,
            external: Some([e1_mm, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ..SimConfig::default()
        })
        .map_err(|e| e.to_string())
    }

    /// Checks the settings as the controller's `RSI_ON` would take them.
    ///
    /// # Errors
    /// The delay or the late limit out of range, named.
    pub fn check(&self) -> Result<(), String> {
        self.sim(
            Mode::Relative,
            SimConfig::default().start_pose,
            [0.0; 6],
            0.0,
        )
        .map(|_| ())
    }

    fn socket(&self) -> Result<UdpSocket, String> {
        let local: SocketAddr = if self.target.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        UdpSocket::bind(local).map_err(|e| format!("RSI socket {local}: {e}"))
    }
}

/// How a run ended: the link's end and the corrected pose (`RSol`) then.
#[derive(Debug, Clone, Copy)]
pub struct RunEnd {
    /// Why the documents stopped.
    pub end: LinkEnd,
    /// Where the corrections had brought the flange (in the base).
    pub pose: Kuka,
}

/// One RSI run on its thread.
#[derive(Debug)]
struct Run {
    stop: Arc<AtomicBool>,
    /// The corrected pose (`RSol`) of the last cycle's document.
    latest: Arc<Mutex<Kuka>>,
    thread: JoinHandle<Result<RunEnd, String>>,
}

impl Run {
    /// Runs `sim` from `start_at_us` (robot clock) on, calling `on_cycle`
    /// with the cycle's time since the start (s) before each document,
    /// for `count` cycles or until it stops.
    fn spawn(
        setup: &RsiSetup,
        mut sim: RsiRobotSim,
        start_at_us: u64,
        count: Option<u64>,
        mut on_cycle: impl FnMut(&mut RsiRobotSim, f64) + Send + 'static,
    ) -> Result<Run, String> {
        let socket = setup.socket()?;
        let target = setup.target;
        let cycle_s = setup.cycle.duration().as_secs_f64();
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = Arc::clone(&stop);
        let latest = Arc::new(Mutex::new(sim.pose()));
        let publish = Arc::clone(&latest);
        let thread = std::thread::Builder::new()
            .name("rsi-object".into())
            .spawn(move || {
                // RSI_ON is before the start time; the documents run from it.
                while comm::clock::now_us() < start_at_us && !stopped.load(Ordering::Relaxed) {
                    let left = start_at_us.saturating_sub(comm::clock::now_us());
                    std::thread::sleep(Duration::from_micros(left.min(2_000)));
                }
                let mut round_trips = LatencyHistogram::default();
                let end = sim_link::run_moving(
                    &mut sim,
                    &socket,
                    target,
                    count,
                    &stopped,
                    &mut round_trips,
                    &mut |sim, k| {
                        on_cycle(sim, k as f64 * cycle_s);
                        *publish.lock().unwrap_or_else(PoisonError::into_inner) = sim.pose();
                    },
                )
                .map_err(|e| e.to_string())?;
                Ok(RunEnd {
                    end,
                    pose: sim.pose(),
                })
            })
            .map_err(|e| format!("RSI thread: {e}"))?;
        Ok(Run {
            stop,
            latest,
            thread,
        })
    }

    fn latest(&self) -> Kuka {
        *self.latest.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    fn join(self) -> Result<RunEnd, String> {
        self.thread
            .join()
            .unwrap_or_else(|_| Err("the RSI thread panicked".into()))
    }
}

/// The programmed pose of a LIN from `from` to `to` at the share `u` (0..1)
/// of its time: position on the line and rotation on the great arc, by a
/// smooth profile (`3u^2 - 2u^3`: no step in speed at either end, as an
/// interpolator's ramps).
pub fn lin_pose(from: &Isometry3<f64>, to: &Isometry3<f64>, u: f64) -> Isometry3<f64> {
    let u = u.clamp(0.0, 1.0);
    let s = u * u * (3.0 - 2.0 * u);
    let p = from.translation.vector.lerp(&to.translation.vector, s);
    let r: UnitQuaternion<f64> = from
        .rotation
        .try_slerp(&to.rotation, s, 1e-9)
        .unwrap_or(to.rotation);
    Isometry3::from_parts(Translation3::from(p), r)
}

/// How long a lead LIN's documents go on after the LIN has ended, the
/// robot at rest (`LEAD_TAIL` in `robot/kuka/tandem_cell.dat`): the driven
/// robot's corrector predicts the master from its last samples, which must
/// show it standing before they end.
pub const LEAD_TAIL: Duration = Duration::from_millis(100);

/// A lead LIN's RSI documents: from the LIN's start to [`LEAD_TAIL`] after
/// its end.
#[derive(Debug)]
pub struct Lead {
    run: Run,
}

impl Lead {
    /// Starts the documents of a LIN from `from` to `to` (flange in the
    /// base; `axes` from `from_axes` to `to_axes`) taking `duration` from
    /// `start_at_us` (robot clock), now: the robot stands at `from` until
    /// then. The answers' corrections (none from the cell's corrector) are
    /// applied to the programmed path.
    ///
    /// # Errors
    /// The socket or the thread cannot be made (as `RSI_ON` failing).
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        setup: &RsiSetup,
        from: Kuka,
        to: Kuka,
        from_axes: [f64; 6],
        to_axes: [f64; 6],
        e1_mm: f64,
        start_at_us: u64,
        duration: Duration,
    ) -> Result<Lead, String> {
        let sim = setup.sim(Mode::Relative, from, from_axes, e1_mm)?;
        let (a, b) = (from.to_isometry(), to.to_isometry());
        let total = duration.as_secs_f64();
        // RSI_ON comes before the start time (as in the KRL's EXEC_MOVE): the
        // documents run from now, the robot standing until the LIN starts.
        let wait = start_at_us.saturating_sub(comm::clock::now_us()) as f64 * 1e-6;
        // Until the start, the LIN's cycles, then the robot at rest until
        // RSI_OFF.
        let cycle_s = setup.cycle.duration().as_secs_f64();
        let cycles = ((wait + total + LEAD_TAIL.as_secs_f64()) / cycle_s).ceil() as u64 + 1;
        let run = Run::spawn(setup, sim, 0, Some(cycles), move |sim, t| {
            let t = t - wait;
            let u = if total > 0.0 { t / total } else { 1.0 };
            let pose = Kuka::from_isometry(&lin_pose(&a, &b, u));
            let uc = u.clamp(0.0, 1.0);
            let mut axes = from_axes;
            for (x, (p, q)) in axes.iter_mut().zip(from_axes.iter().zip(to_axes)) {
                *x = p + (q - p) * uc;
            }
            sim.set_programmed(pose);
            // The measured pose is the corrected set-point; the axes are
            // interpolated (RsiRobotSim has no kinematics).
            let corrected = sim.pose();
            sim.set_measured(Some((corrected, axes)));
        })?;
        Ok(Lead { run })
    }

    /// Whether the documents have ended.
    pub fn is_finished(&self) -> bool {
        self.run.is_finished()
    }

    /// Ends the documents now (a Stop).
    pub fn stop(self) {
        self.run.stop();
        let _ = self.run.join();
    }

    /// Waits for the end.
    ///
    /// # Errors
    /// The socket failed.
    pub fn join(self) -> Result<RunEnd, String> {
        self.run.join()
    }
}

/// A follow or a fine correction: the robot moved by the answers'
/// absolute corrections alone.
#[derive(Debug)]
pub struct Follow {
    run: Run,
}

impl Follow {
    /// Starts moving by corrections in `context` from `start_at_us` (robot
    /// clock), standing at `pose` (the flange in the base) with `axes`.
    ///
    /// # Errors
    /// The socket or the thread cannot be made (as `RSI_ON` failing).
    pub fn start(
        setup: &RsiSetup,
        context: Context,
        pose: Kuka,
        axes: [f64; 6],
        e1_mm: f64,
        start_at_us: u64,
    ) -> Result<Follow, String> {
        let sim = setup.sim_in(
            Mode::Absolute,
            pose,
            axes,
            e1_mm,
            Some(context.pos_corr_limits()),
        )?;
        let run = Run::spawn(setup, sim, start_at_us, None, |_, _| {})?;
        Ok(Follow { run })
    }

    /// Whether it has ended by itself (an answer's `Stop`, the late limit).
    pub fn is_finished(&self) -> bool {
        self.run.is_finished()
    }

    /// Where the corrections have brought the flange so far (in the base).
    pub fn pose_now(&self) -> Kuka {
        self.run.latest()
    }

    /// Asks it to end at its next cycle (EndFollow), without waiting.
    pub fn request_end(&self) {
        self.run.stop();
    }

    /// Ends it (EndFollow, Stop) and waits.
    ///
    /// # Errors
    /// The socket failed.
    pub fn end(self) -> Result<RunEnd, String> {
        self.run.stop();
        self.run.join()
    }
}

/// What a run's end says to the operator, for the robot-sim's standard error.
pub fn describe(end: &LinkEnd) -> String {
    match end {
        LinkEnd::Count => "the LIN's documents sent".into(),
        LinkEnd::Stopped(s @ SimStop::LateLimit { .. }) => s.to_string(),
        LinkEnd::Stopped(s @ SimStop::StopRequested { .. }) => s.to_string(),
        LinkEnd::Interrupted => "ended by the cell".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lin_profile_starts_and_ends_at_rest_on_the_line() {
        let a = Kuka {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            a: 0.0,
            b: 90.0,
            c: 0.0,
        }
        .to_isometry();
        let b = Kuka {
            x: 100.0,
            y: 0.0,
            z: 0.0,
            a: 10.0,
            b: 90.0,
            c: 0.0,
        }
        .to_isometry();
        let at = |u: f64| lin_pose(&a, &b, u).translation.vector.x;
        assert!(at(0.0).abs() < 1e-12 && (at(1.0) - 100.0).abs() < 1e-9);
        assert!((at(0.5) - 50.0).abs() < 1e-9);
        // At rest at both ends: the first and last steps are small.
        assert!(at(0.01) < 0.05 && 100.0 - at(0.99) < 0.05);
        assert!((at(1.5) - 100.0).abs() < 1e-9, "held at the end");
        let r = lin_pose(&a, &b, 1.0).rotation.angle_to(&b.rotation);
        assert!(r < 1e-9);
    }
}
