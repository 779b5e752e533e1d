//! The UDP endpoint the controller's RSI Ethernet object talks to: a
//! `std::net::UdpSocket` served by one thread of its own, which for every
//! robot document decodes it, asks the [`Corrector`] for the cycle's
//! correction, keeps it within the [`Limits`], encodes the answer with the
//! `IPOC` echoed and sends it back, then records the latency and counts.
//!
//! The hot path allocates nothing: the receive and send buffers, the decoded
//! document and the latency histogram are made before the first datagram
//! and reused. No async runtime is involved. The thread can run at a
//! `SCHED_FIFO` priority and pinned to a CPU ([`Realtime`]).
//!
//! The endpoint serves one robot: the first address that sends a document
//! becomes the robot, datagrams from others are counted and ignored.
//!
//! Driving one robot from the other's actual pose: a corrector gets each
//! cycle's whole [`RobotDoc`] (`RIst`, axes, extras). Two endpoints (one per
//! controller) can share a [`crate::shared::LatestPose`]: the master's
//! corrector publishes its `RIst` every cycle, the slave's reads the newest
//! one in its own cycle, without a lock or an allocation.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use geom::frame::Kuka;

use crate::answer::Answer;
use crate::error::RsiError;
use crate::label::Label;
use crate::limits::{Limiter, Limits, Mode};
use crate::realtime::{self, Realtime, RealtimeOutcome};
use crate::robot::{RobotDoc, kuka_from, kuka_values};
use crate::stats::CycleStats;
use crate::timing::{Cycle, IpocStep, IpocTracker};

/// One cycle's correction, filled in by a [`Corrector`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Correction {
    /// The Cartesian correction `RKorr` (mm, deg; an increment under
    /// `#RELATIVE`).
    pub rkorr: Kuka,
    /// The axis correction `AK` A1..A6 (deg).
    pub ak: [f64; 6],
    /// The digital outputs `DiO` (kept from the previous cycle unless changed).
    pub dio: u16,
    /// End the corrected motion (`Stop`).
    pub stop: bool,
}

/// Computes each cycle's correction from the robot's document. Runs on the
/// endpoint's thread within the cycle: it must not block, and should not
/// allocate.
pub trait Corrector: Send {
    /// Fills `out` (zero correction, the previous outputs, no stop) for the
    /// document `doc`.
    fn correct(&mut self, doc: &RobotDoc, out: &mut Correction);
}

impl<F> Corrector for F
where
    F: FnMut(&RobotDoc, &mut Correction) + Send,
{
    fn correct(&mut self, doc: &RobotDoc, out: &mut Correction) {
        self(doc, out)
    }
}

/// Answers every document with no correction.
#[derive(Debug, Clone, Copy, Default)]
pub struct ZeroCorrection;

impl Corrector for ZeroCorrection {
    fn correct(&mut self, _doc: &RobotDoc, _out: &mut Correction) {}
}

/// Which elements the answer carries: what the Ethernet configuration's
/// RECEIVE list has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AnswerLayout {
    /// `RKorr X..C`.
    pub rkorr: bool,
    /// `AK A1..A6`.
    pub ak: bool,
    /// `DiO`.
    pub dio: bool,
    /// `Stop`.
    pub stop: bool,
}

impl AnswerLayout {
    /// What `robot/kuka/TandemRsi.xml` receives: `RKorr`, `DiO`, `Stop`.
    pub const TANDEM: AnswerLayout = AnswerLayout {
        rkorr: true,
        ak: false,
        dio: true,
        stop: true,
    };
}

impl Default for AnswerLayout {
    fn default() -> Self {
        AnswerLayout::TANDEM
    }
}

/// How the endpoint runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EndpointConfig {
    /// The answer's `Sen Type` (the configuration's `SENTYPE`).
    pub sen_type: Label,
    /// The controller's cycle.
    pub cycle: Cycle,
    /// An answer sent later than this after its document arrived is counted
    /// late (default: the cycle).
    pub late_after: Duration,
    /// How much `IPOC` advances per cycle (default: the cycle in ms).
    pub ipoc_step: u64,
    /// The elements of the answer.
    pub layout: AnswerLayout,
    /// `RSI_ON`'s correction mode.
    pub mode: Mode,
    /// The PC's correction limits.
    pub limits: Limits,
    /// End after answering this many documents.
    pub count: Option<u64>,
    /// End if no robot has sent anything for this long.
    pub wait_for_robot: Option<Duration>,
    /// End when the robot, once started, is silent this long.
    pub silent_after: Duration,
    /// The thread's real-time settings (with [`Endpoint::spawn`]).
    pub realtime: Realtime,
}

impl Default for EndpointConfig {
    fn default() -> Self {
        EndpointConfig::new(Cycle::Ms4)
    }
}

impl EndpointConfig {
    /// Tandem's defaults for `cycle`: `Sen Type="Tandem"`, late after one
    /// cycle, the Tandem answer layout and limits, `#RELATIVE`, no end
    /// but a robot silent for 1 s.
    pub fn new(cycle: Cycle) -> Self {
        EndpointConfig {
            sen_type: Label::new(SEN_TYPE).unwrap_or_default(),
            cycle,
            late_after: cycle.duration(),
            ipoc_step: cycle.ms(),
            layout: AnswerLayout::TANDEM,
            mode: Mode::Relative,
            limits: Limits::TANDEM,
            count: None,
            wait_for_robot: None,
            silent_after: Duration::from_secs(1),
            realtime: Realtime::default(),
        }
    }
}

/// The `SENTYPE` of `robot/kuka/TandemRsi.xml`.
pub const SEN_TYPE: &str = "Tandem";

/// The `PORT` of `robot/kuka/TandemRsi.xml`: where the controller sends.
pub const DEFAULT_PORT: u16 = 59152;

/// Why an endpoint could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EndpointError {
    /// The address could not be bound.
    #[error("{addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The system's reason.
        source: io::Error,
    },
    /// The socket failed while serving.
    #[error("RSI socket: {0}")]
    Socket(#[source] io::Error),
    /// A correction limit is not a positive number.
    #[error("RSI endpoint: the correction limit {name} must be a positive number")]
    Limit {
        /// The limit's name.
        name: &'static str,
    },
    /// A setting is out of range.
    #[error("RSI endpoint: {0}")]
    Config(&'static str),
    /// An answer could not be encoded (not from the corrector's numbers,
    /// which are limited first).
    #[error("RSI answer: {0}")]
    Encode(#[source] Box<RsiError>),
    /// The endpoint's thread could not be started or ended by a panic.
    #[error("RSI endpoint thread: {0}")]
    Thread(String),
}

/// Why an endpoint stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// It answered the configured count.
    Count,
    /// It was told to stop.
    Stopped,
    /// The robot went silent.
    RobotSilent,
    /// No robot sent anything in time.
    NoRobot,
}

/// What an endpoint did.
#[derive(Debug, Clone)]
pub struct Report {
    /// The counts and latencies.
    pub stats: CycleStats,
    /// The robot's address, once one sent.
    pub peer: Option<SocketAddr>,
    /// The last datagram that was not a robot document, and why.
    pub last_undecodable: Option<RsiError>,
    /// What became of the real-time settings.
    pub realtime: RealtimeOutcome,
    /// Why it stopped.
    pub ended: Ended,
}

/// A bound endpoint, not yet serving.
#[derive(Debug)]
pub struct Endpoint {
    socket: UdpSocket,
    config: EndpointConfig,
}

/// An endpoint serving on its own thread.
#[derive(Debug)]
pub struct Running {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<Report, EndpointError>>,
}

impl Running {
    /// Asks the endpoint to stop (it does within 50 ms).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Whether it has stopped by itself.
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    /// Waits for it to stop and returns its report.
    pub fn join(self) -> Result<Report, EndpointError> {
        self.thread
            .join()
            .map_err(|_| EndpointError::Thread("it panicked".to_string()))?
    }
}

/// How often the loop looks at its stop flag and timeouts while no datagram
/// comes.
const POLL: Duration = Duration::from_millis(50);
/// The largest UDP payload.
const RECEIVE_BYTES: usize = 65_536;
/// Room for any answer (six numbers written in full are a few hundred bytes
/// each at worst).
const SEND_BYTES: usize = 8_192;

/// Refuses settings an endpoint cannot serve with.
fn check(config: &EndpointConfig) -> Result<(), EndpointError> {
    if let Some(name) = config.limits.invalid() {
        return Err(EndpointError::Limit { name });
    }
    if config.late_after.is_zero() {
        return Err(EndpointError::Config("the late limit must be above zero"));
    }
    if config.count == Some(0) {
        return Err(EndpointError::Config("the count must be at least 1"));
    }
    Ok(())
}

impl Endpoint {
    /// Binds `addr` (port 0 for any free port).
    pub fn bind(addr: SocketAddr, config: EndpointConfig) -> Result<Endpoint, EndpointError> {
        check(&config)?;
        let socket =
            UdpSocket::bind(addr).map_err(|source| EndpointError::Bind { addr, source })?;
        socket
            .set_read_timeout(Some(POLL))
            .map_err(EndpointError::Socket)?;
        Ok(Endpoint { socket, config })
    }

    /// Its settings.
    pub fn config(&self) -> &EndpointConfig {
        &self.config
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Serves on a thread of its own (`rsi-endpoint`), with the configured
    /// real-time settings.
    pub fn spawn<C: Corrector + 'static>(self, mut corrector: C) -> Result<Running, EndpointError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("rsi-endpoint".to_string())
            .spawn(move || {
                let outcome = realtime::apply_to_current_thread(&self.config.realtime);
                let mut report = self.serve(&mut corrector, &flag)?;
                report.realtime = outcome;
                Ok(report)
            })
            .map_err(|e| EndpointError::Thread(e.to_string()))?;
        Ok(Running { stop, thread })
    }

    /// Serves on the calling thread until an end condition or `stop`, with
    /// the settings it was bound with.
    pub fn serve<C: Corrector + ?Sized>(
        &self,
        corrector: &mut C,
        stop: &AtomicBool,
    ) -> Result<Report, EndpointError> {
        self.serve_with(&self.config, corrector, stop)
    }

    /// Serves on the calling thread as [`Endpoint::serve`], with `config`
    /// instead of the settings it was bound with: one bound socket per robot
    /// serves runs of different kinds (a fine correction, a follow) one
    /// after the other. `config` is checked as [`Endpoint::bind`] checks
    /// its own; its real-time settings are the caller's to apply.
    ///
    /// # Errors
    /// [`EndpointError::Limit`] or [`EndpointError::Config`] for unusable
    /// settings, else as [`Endpoint::serve`].
    pub fn serve_with<C: Corrector + ?Sized>(
        &self,
        config: &EndpointConfig,
        corrector: &mut C,
        stop: &AtomicBool,
    ) -> Result<Report, EndpointError> {
        check(config)?;
        let cfg = config;
        let mut rx = vec![0u8; RECEIVE_BYTES];
        let mut tx = vec![0u8; SEND_BYTES];
        let mut doc = Box::<RobotDoc>::default();
        let mut stats = CycleStats::default();
        let mut ipoc = IpocTracker::new(cfg.ipoc_step);
        let mut limiter = Limiter::new(cfg.limits, cfg.mode);
        let mut peer: Option<SocketAddr> = None;
        let mut last_undecodable = None;
        let mut dio = 0u16;
        let started = Instant::now();
        let mut last_seen = started;
        let report = |stats, peer, last_undecodable, ended| Report {
            stats,
            peer,
            last_undecodable,
            realtime: RealtimeOutcome::default(),
            ended,
        };
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(report(stats, peer, last_undecodable, Ended::Stopped));
            }
            let (n, from) = match self.socket.recv_from(&mut rx) {
                Ok(r) => r,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    if peer.is_some() && last_seen.elapsed() >= cfg.silent_after {
                        return Ok(report(stats, peer, last_undecodable, Ended::RobotSilent));
                    }
                    if peer.is_none() && cfg.wait_for_robot.is_some_and(|w| started.elapsed() >= w)
                    {
                        return Ok(report(stats, peer, last_undecodable, Ended::NoRobot));
                    }
                    continue;
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionReset
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(EndpointError::Socket(e)),
            };
            let received_at = Instant::now();
            match peer {
                None => peer = Some(from),
                Some(p) if p != from => {
                    stats.other_peers += 1;
                    continue;
                }
                Some(_) => {}
            }
            last_seen = received_at;
            stats.received += 1;
            if let Err(e) = doc.decode(&rx[..n]) {
                stats.undecodable += 1;
                last_undecodable = Some(e);
                continue;
            }
            match ipoc.observe(doc.ipoc) {
                IpocStep::InSequence => {}
                IpocStep::Missing(k) => stats.missing += k,
                IpocStep::NotLater => stats.not_later += 1,
            }
            if doc.delay.is_some() {
                stats.robot_late = doc.delay;
            }
            let mut c = Correction {
                dio,
                ..Correction::default()
            };
            corrector.correct(&doc, &mut c);
            let mut clamped = false;
            let mut answer = Answer {
                sen_type: cfg.sen_type,
                ipoc: doc.ipoc,
                ..Answer::default()
            };
            if cfg.layout.rkorr {
                let mut v = kuka_values(&c.rkorr);
                clamped |= limiter.cartesian(&mut v);
                answer.rkorr = Some(kuka_from(v));
            }
            if cfg.layout.ak {
                let mut v = c.ak;
                clamped |= limiter.axes(&mut v);
                answer.ak = Some(v);
            }
            if cfg.layout.dio {
                dio = c.dio;
                answer.dio = Some(dio);
            }
            if cfg.layout.stop {
                answer.stop = Some(c.stop);
            }
            if clamped {
                stats.clamped += 1;
            }
            let len = answer
                .encode(&mut tx)
                .map_err(|e| EndpointError::Encode(Box::new(e)))?;
            match self.socket.send_to(&tx[..len], from) {
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::ConnectionRefused | io::ErrorKind::WouldBlock
                    ) => {}
                Err(e) => return Err(EndpointError::Socket(e)),
            }
            let latency = received_at.elapsed();
            stats.latency.record(latency);
            stats.answered += 1;
            if latency > cfg.late_after {
                stats.late += 1;
            }
            if cfg.count.is_some_and(|c| stats.answered >= c) {
                return Ok(report(stats, peer, last_undecodable, Ended::Count));
            }
        }
    }
}
