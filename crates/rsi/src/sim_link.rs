//! The simulated controller on a UDP socket: every cycle (on a fixed
//! schedule from the start) it sends [`RsiRobotSim`]'s document to the
//! endpoint, takes the answers that arrive until the cycle's deadline, and
//! ends the cycle. Stops at a count, when the controller stops (late limit,
//! `Stop`), or when told to.

use std::io;
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::error::RsiError;
use crate::robot_sim::{Received, RsiRobotSim, SimStop};
use crate::stats::LatencyHistogram;

/// Why the link ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEnd {
    /// The configured count of cycles was sent.
    Count,
    /// The controller stopped corrected motion.
    Stopped(SimStop),
    /// It was told to stop.
    Interrupted,
}

/// Why the link failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The socket failed.
    #[error("RSI socket: {0}")]
    Socket(#[from] io::Error),
    /// A document could not be encoded.
    #[error("RSI document: {0}")]
    Encode(#[source] Box<RsiError>),
}

/// Runs `sim` against the endpoint at `target` from `socket` for `count`
/// cycles (all if `None`), until it stops or `stop` is set. Records in
/// `round_trips` the time from sending each document to taking its answer
/// (answers in time only): what the controller sees, scheduling delays of
/// both sides included.
///
/// The cycle's deadline comes as a datagram too: a timer thread sends the
/// cycle's number to `socket` at each deadline, so the loop blocks in one
/// `recv_from` that returns on the answer or on the deadline, whichever comes
/// first, at the precision of a sleep (a socket's receive timeout would be
/// rounded up to the kernel's tick, 1 to 10 ms). An answer that arrived
/// before the deadline is queued before its tick.
pub fn run(
    sim: &mut RsiRobotSim,
    socket: &UdpSocket,
    target: SocketAddr,
    count: Option<u64>,
    stop: &AtomicBool,
    round_trips: &mut LatencyHistogram,
) -> Result<LinkEnd, LinkError> {
    run_moving(
        sim,
        socket,
        target,
        count,
        stop,
        round_trips,
        &mut |_, _| {},
    )
}

/// [`run`] with `on_cycle` called before each cycle's document with the
/// cycle's number: where the caller moves the controller's programmed pose
/// (a path, as the program's motion would) or reads where it stands.
pub fn run_moving(
    sim: &mut RsiRobotSim,
    socket: &UdpSocket,
    target: SocketAddr,
    count: Option<u64>,
    stop: &AtomicBool,
    round_trips: &mut LatencyHistogram,
    on_cycle: &mut dyn FnMut(&mut RsiRobotSim, u64),
) -> Result<LinkEnd, LinkError> {
    let cycle = sim.config().cycle.duration();
    let mut me = socket.local_addr()?;
    if me.ip().is_unspecified() {
        me.set_ip(match me {
            SocketAddr::V4(_) => Ipv4Addr::LOCALHOST.into(),
            SocketAddr::V6(_) => Ipv6Addr::LOCALHOST.into(),
        });
    }
    let ticker = UdpSocket::bind(SocketAddr::new(me.ip(), 0))?;
    let tick_from = ticker.local_addr()?;
    socket.set_read_timeout(None)?;
    let done_ticking = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let timer = scope.spawn(|| tick(&ticker, me, cycle, &done_ticking));
        let result = cycles(
            sim,
            socket,
            target,
            tick_from,
            count,
            stop,
            round_trips,
            on_cycle,
        );
        done_ticking.store(true, Ordering::Relaxed);
        let _ = timer.join();
        result
    })
}

/// Sends cycle `k`'s number at `start + (k + 1) * cycle`, until `done`.
fn tick(ticker: &UdpSocket, to: SocketAddr, cycle: Duration, done: &AtomicBool) {
    let start = Instant::now();
    let mut k = 0u64;
    while !done.load(Ordering::Relaxed) {
        let deadline = start + cycle * (k as u32 + 1);
        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        if ticker.send_to(&k.to_le_bytes(), to).is_err() {
            return;
        }
        k += 1;
    }
}

#[allow(clippy::too_many_arguments)]
fn cycles(
    sim: &mut RsiRobotSim,
    socket: &UdpSocket,
    target: SocketAddr,
    tick_from: SocketAddr,
    count: Option<u64>,
    stop: &AtomicBool,
    round_trips: &mut LatencyHistogram,
    on_cycle: &mut dyn FnMut(&mut RsiRobotSim, u64),
) -> Result<LinkEnd, LinkError> {
    let mut tx = vec![0u8; 16_384];
    let mut rx = vec![0u8; 65_536];
    let mut k = 0u64;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(LinkEnd::Interrupted);
        }
        on_cycle(sim, k);
        let n = sim
            .next_document(&mut tx)
            .map_err(|e| LinkError::Encode(Box::new(e)))?;
        let sent_at = Instant::now();
        match socket.send_to(&tx[..n], target) {
            Ok(_) => {}
            // Nobody there (yet): the cycle goes unanswered.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
            Err(e) => return Err(e.into()),
        }
        // Until this cycle's deadline (a tick of this cycle or a later one).
        loop {
            match socket.recv_from(&mut rx) {
                Ok((len, from)) if from == tick_from => {
                    let ticked = rx[..len]
                        .try_into()
                        .map(u64::from_le_bytes)
                        .unwrap_or(u64::MAX);
                    if ticked >= k {
                        break;
                    }
                }
                Ok((len, from)) if from == target => {
                    if sim.receive(&rx[..len]) == Received::OnTime {
                        round_trips.record(sent_at.elapsed());
                    }
                }
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::ConnectionRefused
                            | io::ErrorKind::ConnectionReset
                            | io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e.into()),
            }
        }
        if let Err(stopped) = sim.end_cycle() {
            return Ok(LinkEnd::Stopped(stopped));
        }
        k += 1;
        if count.is_some_and(|c| k >= c) {
            return Ok(LinkEnd::Count);
        }
    }
}
