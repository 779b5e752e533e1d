//! [`LiveFollow`]: the follow corrector on two RSI endpoints, one per
//! controller, each on its own thread: the cell PC's side of coordinated
//! motion on real sockets.
//!
//! The master's endpoint answers no correction and publishes each
//! document's `RIst`, axes and arrival into a [`rsi::LatestPose`]; the
//! slave's endpoint owns the [`Follow`] corrector, takes the newest master
//! sample each of its cycles (a sample it already took is not taken again)
//! and answers the slave's correction. Both threads stamp arrivals on one
//! monotonic clock. Nothing on either cycle blocks or allocates but the
//! corrector's counts, copied into a mutex the caller may read (never held
//! across a cycle's work).
//!
//! Either on two endpoints of its own ([`LiveFollow::spawn`], bound with
//! [`endpoint_configs`]) or on the sockets of two robots' [`RsiPort`]s
//! ([`LiveFollow::spawn_on`], served with [`endpoint_configs`]' settings
//! at the ports' cycle: one socket per robot serves its fine corrections
//! and its follows, one run at a time). Each thread records its robot's
//! `RIst` on the PC's clock ([`Trace`], [`TRACE_S`] of cycles made room
//! for before the first document); [`LiveFollow::join`] measures the
//! follow error from both ([`crate::trace::follow_error`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rsi::{
    Correction, Cycle, Endpoint, EndpointConfig, EndpointError, LatestPose, Limits, Mode, Report,
    RobotDoc, Sample,
};

use crate::follow::{Follow, FollowStats};
use crate::port::RsiPort;
use crate::trace::{FollowErrorMeasure, TRACE_S, Trace, follow_error};

/// What the master's thread returns.
type MasterServed = (Trace, Result<Report, EndpointError>);
/// What the slave's thread returns.
type SlaveServed = (Trace, Follow, Result<Report, EndpointError>);

/// Both endpoints running.
#[derive(Debug)]
pub struct LiveFollow {
    stop: Arc<AtomicBool>,
    master: JoinHandle<MasterServed>,
    slave: JoinHandle<SlaveServed>,
    stats: Arc<Mutex<FollowStats>>,
}

/// What the two endpoints and the corrector counted, what the robots
/// reported, and the follow error measured from it.
#[derive(Debug)]
pub struct LiveReport {
    /// The master's endpoint.
    pub master: Report,
    /// The slave's endpoint.
    pub slave: Report,
    /// The corrector.
    pub follow: FollowStats,
    /// The master's `RIst` as it came.
    pub master_trace: Trace,
    /// The slave's `RIst` as it came.
    pub slave_trace: Trace,
    /// The follow error of the slave's documents (see
    /// [`crate::trace`]).
    pub follow_error: FollowErrorMeasure,
}

/// The endpoints' settings for coordinated motion at `cycle`: the master's
/// Tandem's defaults (`#RELATIVE`, no correction is answered), the slave's
/// `#ABSOLUTE` within [`Limits::FOLLOW`].
pub fn endpoint_configs(cycle: Cycle) -> (EndpointConfig, EndpointConfig) {
    let master = EndpointConfig::new(cycle);
    let slave = EndpointConfig {
        mode: Mode::Absolute,
        limits: Limits::FOLLOW,
        ..EndpointConfig::new(cycle)
    };
    (master, slave)
}

impl LiveFollow {
    /// Starts `master`'s and `slave`'s endpoints (bound with
    /// [`endpoint_configs`]) with `follow` driving the slave.
    ///
    /// # Errors
    /// [`EndpointError`] when a thread cannot start.
    pub fn spawn(
        master: Endpoint,
        slave: Endpoint,
        follow: Follow,
    ) -> Result<LiveFollow, EndpointError> {
        let (mc, sc) = (master.config().clone(), slave.config().clone());
        LiveFollow::start(Arc::new(master), mc, Arc::new(slave), sc, follow)
    }

    /// Starts the follow on `master`'s and `slave`'s ports, served with
    /// [`endpoint_configs`] at each port's cycle (the ports' real-time
    /// settings kept): start it before the robots are told `LeadLin` and
    /// `Follow`, and serve no fine correction on either port until it is
    /// joined.
    ///
    /// # Errors
    /// [`EndpointError`] when a thread cannot start.
    pub fn spawn_on(
        master: &RsiPort,
        slave: &RsiPort,
        follow: Follow,
    ) -> Result<LiveFollow, EndpointError> {
        let on = |port: &RsiPort, config: EndpointConfig| {
            let endpoint = port.endpoint();
            let config = EndpointConfig {
                realtime: endpoint.config().realtime,
                ..config
            };
            (endpoint, config)
        };
        let (me, mc) = on(master, endpoint_configs(master.cycle()).0);
        let (se, sc) = on(slave, endpoint_configs(slave.cycle()).1);
        LiveFollow::start(me, mc, se, sc, follow)
    }

    fn start(
        master: Arc<Endpoint>,
        master_config: EndpointConfig,
        slave: Arc<Endpoint>,
        slave_config: EndpointConfig,
        follow: Follow,
    ) -> Result<LiveFollow, EndpointError> {
        let epoch = Instant::now();
        let room = Duration::from_secs_f64(TRACE_S);
        let shared = Arc::new(LatestPose::new());
        let stats = Arc::new(Mutex::new(follow.stats()));
        let stop = Arc::new(AtomicBool::new(false));
        let publish = Arc::clone(&shared);
        let flag = Arc::clone(&stop);
        let master = std::thread::Builder::new()
            .name("rsi-lead".to_string())
            .spawn(move || {
                let cfg = master_config;
                let outcome = rsi::realtime::apply_to_current_thread(&cfg.realtime);
                let mut trace = Trace::for_duration(cfg.cycle, room);
                let report = master.serve_with(
                    &cfg,
                    &mut |doc: &RobotDoc, _out: &mut Correction| {
                        let arrival_s = epoch.elapsed().as_secs_f64();
                        if let Some(pose) = doc.r_ist {
                            publish.publish_sample(&Sample {
                                pose,
                                axes: doc.ai_pos,
                                ipoc: doc.ipoc,
                                arrival_s,
                            });
                            trace.record(arrival_s, doc.ipoc, pose);
                        }
                    },
                    &flag,
                );
                let report = report.map(|mut r| {
                    r.realtime = outcome;
                    r
                });
                (trace, report)
            })
            .map_err(|e| EndpointError::Thread(e.to_string()))?;
        let counts = Arc::clone(&stats);
        let flag = Arc::clone(&stop);
        let slave = std::thread::Builder::new()
            .name("rsi-follow".to_string())
            .spawn(move || {
                let cfg = slave_config;
                let outcome = rsi::realtime::apply_to_current_thread(&cfg.realtime);
                let mut trace = Trace::for_duration(cfg.cycle, room);
                let mut follow = follow;
                let mut master_doc = RobotDoc::default();
                let mut taken: Option<u64> = None;
                let report = slave.serve_with(
                    &cfg,
                    &mut |doc: &RobotDoc, out: &mut Correction| {
                        let now = epoch.elapsed().as_secs_f64();
                        if let Some(pose) = doc.r_ist {
                            trace.record(now, doc.ipoc, pose);
                        }
                        if let Some(s) = shared.read_sample()
                            && taken != Some(s.ipoc)
                        {
                            taken = Some(s.ipoc);
                            master_doc.r_ist = Some(s.pose);
                            master_doc.ai_pos = s.axes;
                            master_doc.ipoc = s.ipoc;
                            follow.master_document(s.arrival_s, &master_doc);
                        }
                        follow.slave_correction(now, doc, out);
                        *counts.lock().unwrap_or_else(PoisonError::into_inner) = follow.stats();
                    },
                    &flag,
                );
                let report = report.map(|mut r| {
                    r.realtime = outcome;
                    r
                });
                (trace, follow, report)
            });
        let slave = match slave {
            Ok(s) => s,
            Err(e) => {
                stop.store(true, Ordering::Relaxed);
                let _ = master.join();
                return Err(EndpointError::Thread(e.to_string()));
            }
        };
        Ok(LiveFollow {
            stop,
            master,
            slave,
            stats,
        })
    }

    /// The corrector's counts so far.
    pub fn stats(&self) -> FollowStats {
        *self.stats.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Whether either endpoint has ended by itself (its robot silent or
    /// never come, its count reached): the caller then stops the other.
    pub fn any_finished(&self) -> bool {
        self.master.is_finished() || self.slave.is_finished()
    }

    /// Asks both endpoints to stop (they do within 50 ms).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Waits for both to end (stop them first, or they serve until their
    /// robots are silent) and measures the follow error.
    ///
    /// # Errors
    /// The first endpoint's error (the other is still waited for), or
    /// [`EndpointError::Thread`] after a panic.
    pub fn join(self) -> Result<LiveReport, EndpointError> {
        let panicked = || EndpointError::Thread("it panicked".to_string());
        let master = self.master.join();
        let slave = self.slave.join();
        let (master_trace, master) = master.map_err(|_| panicked())?;
        let (slave_trace, follow, slave) = slave.map_err(|_| panicked())?;
        let follow_error = follow_error(&master_trace, &slave_trace, &follow);
        Ok(LiveReport {
            master: master?,
            slave: slave?,
            follow: follow.stats(),
            master_trace,
            slave_trace,
            follow_error,
        })
    }
}
