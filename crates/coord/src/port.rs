//! [`RsiPort`]: one robot's RSI endpoint, bound for a whole run, serving
//! one [`FineCorrection`] at a time on a thread of its own
//! ([`LiveCorrection`]): the cell PC's side of the protocol's `Correct`.
//!
//! Between corrections the controller sends nothing (RSI is off), so the
//! socket is kept and a correction's thread serves it from the robot's
//! first document to the answer that ends it. The thread ends itself once
//! that answer is sent (within the endpoint's 50 ms poll, the robot then
//! silent); [`LiveCorrection::finish`] stops it in any case and returns the
//! outcome with the endpoint's counts.

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use rsi::{
    Correction, Cycle, Endpoint, EndpointConfig, EndpointError, Limits, Mode, Realtime, Report,
    RobotDoc,
};

use crate::correct::{CorrectionOutcome, FineCorrection};

/// The endpoint settings of fine corrections at `cycle`: `#ABSOLUTE`,
/// within [`Limits::TANDEM`] (0.5 mm and 0.1 deg a cycle, 5 mm and 2 deg
/// in all, as `TandemRsi.rsix`), a robot that has not sent within 2 s of
/// the start given up, `realtime` for the thread.
pub fn correction_config(cycle: Cycle, realtime: Realtime) -> EndpointConfig {
    EndpointConfig {
        mode: Mode::Absolute,
        limits: Limits::TANDEM,
        wait_for_robot: Some(Duration::from_secs(2)),
        realtime,
        ..EndpointConfig::new(cycle)
    }
}

/// One robot's RSI endpoint for fine corrections.
#[derive(Debug, Clone)]
pub struct RsiPort {
    endpoint: Arc<Endpoint>,
}

/// What a correction's thread returns.
type Served = (FineCorrection, Result<Report, EndpointError>);

/// A fine correction being served. Dropped unfinished, it asks its thread
/// to stop and leaves it to end.
#[derive(Debug)]
pub struct LiveCorrection {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Served>>,
}

impl Drop for LiveCorrection {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl RsiPort {
    /// Binds `addr` (port 0: any free port) for corrections at `cycle`.
    ///
    /// # Errors
    /// [`EndpointError::Bind`] naming the address.
    pub fn bind(
        addr: SocketAddr,
        cycle: Cycle,
        realtime: Realtime,
    ) -> Result<RsiPort, EndpointError> {
        Ok(RsiPort {
            endpoint: Arc::new(Endpoint::bind(addr, correction_config(cycle, realtime))?),
        })
    }

    /// The bound address (where the robot's `TandemRsi.xml` sends).
    ///
    /// # Errors
    /// The socket's.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.endpoint.local_addr()
    }

    /// The endpoint (for another kind of run on the same socket, as
    /// [`crate::LiveFollow::spawn_on`]).
    pub(crate) fn endpoint(&self) -> Arc<Endpoint> {
        Arc::clone(&self.endpoint)
    }

    /// The controller's cycle it expects.
    pub fn cycle(&self) -> Cycle {
        self.endpoint.config().cycle
    }

    /// Serves `correction` on a thread of its own (`rsi-correct`) from now:
    /// start it before the robot is told to `Correct`.
    ///
    /// # Errors
    /// [`EndpointError::Thread`] when the thread cannot start.
    pub fn start(&self, correction: FineCorrection) -> Result<LiveCorrection, EndpointError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let endpoint = Arc::clone(&self.endpoint);
        let thread = std::thread::Builder::new()
            .name("rsi-correct".to_string())
            .spawn(move || {
                let outcome = rsi::realtime::apply_to_current_thread(&endpoint.config().realtime);
                let mut correction = correction;
                let ended = Arc::clone(&flag);
                let report = endpoint.serve(
                    &mut |doc: &RobotDoc, out: &mut Correction| {
                        correction.correct(doc, out);
                        if out.stop {
                            // The answer that ends it is sent this cycle;
                            // the loop ends at its next look at the flag.
                            ended.store(true, Ordering::Relaxed);
                        }
                    },
                    &flag,
                );
                let report = report.map(|mut r| {
                    r.realtime = outcome;
                    r
                });
                (correction, report)
            })
            .map_err(|e| EndpointError::Thread(e.to_string()))?;
        Ok(LiveCorrection {
            stop,
            thread: Some(thread),
        })
    }
}

impl LiveCorrection {
    /// Whether its thread has ended (the answer that ends it sent, or the
    /// robot never came or went silent).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops it (if it has not stopped), waits for it and returns how the
    /// correction ended with the endpoint's counts. Blocks up to the
    /// endpoint's 50 ms poll.
    ///
    /// # Errors
    /// The endpoint's error, or [`EndpointError::Thread`] after a panic.
    pub fn finish(mut self) -> Result<(CorrectionOutcome, Report), EndpointError> {
        self.stop.store(true, Ordering::Relaxed);
        let thread = self
            .thread
            .take()
            .ok_or_else(|| EndpointError::Thread("already finished".to_string()))?;
        let (correction, report) = thread
            .join()
            .map_err(|_| EndpointError::Thread("it panicked".to_string()))?;
        Ok((correction.outcome_now(), report?))
    }
}
