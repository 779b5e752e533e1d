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

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use rsi::{
    Correction, Cycle, Endpoint, EndpointConfig, EndpointError, LatestPose, Limits, Mode, Report,
    RobotDoc, Running, Sample,
};

use crate::follow::{Follow, FollowStats};

/// Both endpoints running.
#[derive(Debug)]
pub struct LiveFollow {
    master: Running,
    slave: Running,
    stats: Arc<Mutex<FollowStats>>,
}

/// What the two endpoints and the corrector counted.
#[derive(Debug)]
pub struct LiveReport {
    /// The master's endpoint.
    pub master: Report,
    /// The slave's endpoint.
    pub slave: Report,
    /// The corrector.
    pub follow: FollowStats,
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
        let epoch = Instant::now();
        let shared = Arc::new(LatestPose::new());
        let stats = Arc::new(Mutex::new(follow.stats()));
        let publish = Arc::clone(&shared);
        let master = master.spawn(move |doc: &RobotDoc, _out: &mut Correction| {
            if let Some(pose) = doc.r_ist {
                publish.publish_sample(&Sample {
                    pose,
                    axes: doc.ai_pos,
                    ipoc: doc.ipoc,
                    arrival_s: epoch.elapsed().as_secs_f64(),
                });
            }
        })?;
        let counts = Arc::clone(&stats);
        let mut follow = follow;
        let mut master_doc = RobotDoc::default();
        let mut taken: Option<u64> = None;
        let slave = slave.spawn(move |doc: &RobotDoc, out: &mut Correction| {
            let now = epoch.elapsed().as_secs_f64();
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
        });
        let slave = match slave {
            Ok(s) => s,
            Err(e) => {
                master.stop();
                let _ = master.join();
                return Err(e);
            }
        };
        Ok(LiveFollow {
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

    /// Asks both endpoints to stop.
    pub fn stop(&self) {
        self.master.stop();
        self.slave.stop();
    }

    /// Waits for both to end.
    ///
    /// # Errors
    /// The first endpoint's error (the other is still waited for).
    pub fn join(self) -> Result<LiveReport, EndpointError> {
        let master = self.master.join();
        let slave = self.slave.join();
        let follow = *self.stats.lock().unwrap_or_else(PoisonError::into_inner);
        Ok(LiveReport {
            master: master?,
            slave: slave?,
            follow,
        })
    }
}
