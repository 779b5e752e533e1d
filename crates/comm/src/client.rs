//! The robot's side of the link: connect, authenticate (or, for EKI, just
//! say hello), then acknowledge every command addressed to this robot at once,
//! execute moves at their `start_at` time on the robot's clock, report Done,
//! answer clock probes, and keep a heartbeat and a status stream going.
//!
//! What a move does is a [`Robot`] implementation's business (the digital
//! twin's simulated robot in `tandem robot-sim`, test doubles in the tests).
//! Corrected motion: a [`Command::LeadLin`] is run as a move (its Done after
//! its duration); a [`Command::Follow`] has no duration of its own, so while
//! one runs the client asks the robot every [`FOLLOW_POLL`] whether it has
//! ended ([`Robot::follow_ended`]) and then reports Done or the error. A
//! [`Command::Correct`] (a fine correction over RSI) is run the same way: it
//! too is motion by corrections alone, ended by the cell PC's answer.

use std::net::SocketAddr;
use std::time::Duration;

use proto::auth::{self, Psk, Role, Session, SessionKeys};
use proto::msg::{
    Address, Command, FollowCommand, Message, MoveCommand, RsiFailure, SERVER, Status,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::time::Instant;

use crate::clock::now_us;
use crate::link::{Encoding, Link, Side};
use crate::server::CommError;

/// What the client drives.
pub trait Robot: Send {
    /// Starts a move; returns its duration, or an error code and text.
    fn start_move(&mut self, command: &MoveCommand) -> Result<Duration, (u16, String)>;
    /// The current status.
    fn status(&mut self) -> Status;
    /// Stop at once (a follow too).
    fn stop(&mut self);
    /// Starts a lead LIN: the move of [`Robot::start_move`] (a LIN) while
    /// the robot's RSI documents report where it is. A robot without RSI
    /// refuses it, as a controller whose `RSI_ON` fails.
    fn start_lead_lin(&mut self, command: &MoveCommand) -> Result<Duration, (u16, String)> {
        let _ = command;
        Err(no_rsi())
    }
    /// Starts following over RSI at the command's start time. A robot
    /// without RSI refuses it, as a controller whose `RSI_ON` fails.
    fn start_follow(&mut self, command: &FollowCommand) -> Result<(), (u16, String)> {
        let _ = command;
        Err(no_rsi())
    }
    /// Starts a fine correction over RSI at the command's start time
    /// ([`Command::Correct`]); its end is reported by
    /// [`Robot::follow_ended`], as a follow's. A robot without RSI refuses
    /// it, as a controller whose `RSI_ON` fails.
    fn start_correct(&mut self, command: &FollowCommand) -> Result<(), (u16, String)> {
        let _ = command;
        Err(no_rsi())
    }
    /// Ends a follow or a correction (Done follows from
    /// [`Robot::follow_ended`]).
    fn end_follow(&mut self) {}
    /// Whether the running lead LIN's corrected motion was ended by the
    /// controller (its RSI late limit): then the robot has stopped, and
    /// the code and text of the error to report instead of Done.
    fn lead_failed(&mut self) -> Option<(u16, String)> {
        None
    }
    /// Whether the follow started last has ended: `Some(Ok(()))` when it
    /// ended as asked (by the corrector's answer or [`Robot::end_follow`]),
    /// `Some(Err(code, text))` when it failed; `None` while it runs.
    fn follow_ended(&mut self) -> Option<Result<(), (u16, String)>> {
        Some(Err(no_rsi()))
    }
}

/// The error of a robot without RSI: its `RSI_ON` fails.
fn no_rsi() -> (u16, String) {
    (
        RsiFailure::On.code(),
        format!("{}: this robot has no RSI", RsiFailure::On.text()),
    )
}

/// How often a running follow is asked whether it has ended.
pub const FOLLOW_POLL: Duration = Duration::from_millis(10);

/// A follow running: its id and start time (robot clock, us).
struct Following {
    move_id: u32,
    start_at_us: u64,
}

/// Client settings.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// The cell server.
    pub server: SocketAddr,
    /// This robot's address code.
    pub address: Address,
    /// The pre-shared key (binary encoding).
    pub key: Option<Psk>,
    /// The encoding.
    pub encoding: Encoding,
    /// Send a status report every this many heartbeats.
    pub status_every: u32,
}

/// A move waiting for its start time (`started_us` is None), then running.
struct Running {
    move_id: u32,
    /// A lead LIN: asked every [`FOLLOW_POLL`] whether its RSI failed.
    lead: bool,
    deadline: Instant,
    start_at_us: u64,
    started_us: Option<u64>,
    duration: Duration,
}

/// The timer wakes this much before a start time; the rest is spun, because
/// tokio's timer has a 1 ms granularity and two robots must start together.
const SPIN_BEFORE_START: Duration = Duration::from_millis(2);

/// Connects, authenticates and serves commands until the server goes away.
pub async fn run(config: &ClientConfig, robot: &mut dyn Robot) -> Result<(), CommError> {
    let io = |context: &str| {
        let context = context.to_string();
        move |source| CommError::Io { context, source }
    };
    let stream = TcpStream::connect(config.server)
        .await
        .map_err(io("connect"))?;
    let _ = stream.set_nodelay(true);
    let (mut rd, mut wr) = stream.into_split();
    let mut link = Link::new(config.encoding, Side::Robot, config.address, SERVER);
    let mut out = Vec::with_capacity(1024);
    let mut rbuf = vec![0u8; 16 * 1024];

    macro_rules! send {
        ($msg:expr) => {{
            out.clear();
            let seq = link.encode(now_us(), &$msg, &mut out)?;
            wr.write_all(&out).await.map_err(io("send"))?;
            seq
        }};
    }
    macro_rules! recv {
        () => {{
            loop {
                if let Some(f) = link.next_frame()? {
                    break f;
                }
                let n = rd.read(&mut rbuf).await.map_err(io("receive"))?;
                if n == 0 {
                    return Err(CommError::Io {
                        context: "receive".into(),
                        source: std::io::Error::new(
                            std::io::ErrorKind::UnexpectedEof,
                            "server closed the connection",
                        ),
                    });
                }
                link.push(&rbuf[..n]);
            }
        }};
    }

    let client_nonce = auth::nonce().map_err(|e| CommError::Handshake(e.to_string()))?;
    send!(Message::Hello {
        nonce: client_nonce
    });
    let heartbeat_ms = match config.encoding {
        Encoding::Eki => match recv!().message {
            Message::Welcome { heartbeat_ms, .. } => heartbeat_ms,
            Message::Refused { reason } => {
                return Err(CommError::Handshake(format!("refused: {reason}")));
            }
            _ => return Err(CommError::Handshake("expected welcome".into())),
        },
        Encoding::Binary => {
            let Some(psk) = &config.key else {
                return Err(CommError::Handshake(
                    "the binary encoding needs a key".into(),
                ));
            };
            let server_nonce = match recv!().message {
                Message::Challenge { nonce } => nonce,
                Message::Refused { reason } => {
                    return Err(CommError::Handshake(format!("refused: {reason}")));
                }
                _ => return Err(CommError::Handshake("expected a challenge".into())),
            };
            send!(Message::Auth {
                mac: auth::client_mac(psk, config.address, &server_nonce, &client_nonce)
            });
            let (mac, hb) = match recv!().message {
                Message::Welcome { mac, heartbeat_ms } => (mac, heartbeat_ms),
                Message::Refused { reason } => {
                    return Err(CommError::Handshake(format!("refused: {reason}")));
                }
                _ => return Err(CommError::Handshake("expected welcome".into())),
            };
            let expected = auth::server_mac(psk, config.address, &server_nonce, &client_nonce);
            if !auth::verify(&expected, &mac) {
                return Err(CommError::Handshake(
                    "the server could not prove it holds the key".into(),
                ));
            }
            let keys = SessionKeys::derive(psk, config.address, &server_nonce, &client_nonce);
            link.set_session(Session::new(Role::Client, &keys, config.address, SERVER));
            hb
        }
    };
    let range = crate::server::HEARTBEAT_MS;
    let period = Duration::from_millis(u64::from(heartbeat_ms).clamp(*range.start(), *range.end()));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut beats = 0u32;
    let mut running: Option<Running> = None;
    let mut following: Option<Following> = None;
    let mut poll = tokio::time::interval(FOLLOW_POLL);
    poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    send!(Message::Status(robot.status()));

    loop {
        let next_deadline = running
            .as_ref()
            .map(|r| r.deadline)
            .unwrap_or_else(|| Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            biased;
            read = rd.read(&mut rbuf) => {
                let n = read.map_err(io("receive"))?;
                if n == 0 {
                    return Ok(());
                }
                link.push(&rbuf[..n]);
                while let Some(frame) = link.next_frame()? {
                    let t1 = now_us();
                    match frame.message {
                        Message::Broadcast { sections } => {
                            let Some(own) = sections.iter().find(|s| s.address == config.address) else {
                                continue;
                            };
                            match own.command {
                                Command::Move(m) | Command::LeadLin(m) => {
                                    send!(Message::Ack { seq: frame.seq, move_id: m.move_id });
                                    let started = match own.command {
                                        Command::LeadLin(_) => robot.start_lead_lin(&m),
                                        _ => robot.start_move(&m),
                                    };
                                    match started {
                                        Ok(duration) => {
                                            let wait = Duration::from_micros(m.start_at_us.saturating_sub(now_us()));
                                            running = Some(Running {
                                                move_id: m.move_id,
                                                lead: matches!(own.command, Command::LeadLin(_)),
                                                deadline: Instant::now() + wait.saturating_sub(SPIN_BEFORE_START),
                                                start_at_us: m.start_at_us,
                                                started_us: None,
                                                duration,
                                            });
                                        }
                                        Err((code, text)) => {
                                            send!(Message::Error { move_id: m.move_id, code, text });
                                        }
                                    }
                                }
                                Command::Follow(f) | Command::Correct(f) => {
                                    send!(Message::Ack { seq: frame.seq, move_id: f.move_id });
                                    if running.is_some() || following.is_some() {
                                        send!(Message::Error { move_id: f.move_id, code: 3, text: "busy".into() });
                                    } else {
                                        let started = match own.command {
                                            Command::Correct(_) => robot.start_correct(&f),
                                            _ => robot.start_follow(&f),
                                        };
                                        match started {
                                            Ok(()) => {
                                                // 0 is "at once": the follow starts now.
                                                let start_at_us = if f.start_at_us == 0 { now_us() } else { f.start_at_us };
                                                following = Some(Following { move_id: f.move_id, start_at_us });
                                            }
                                            Err((code, text)) => {
                                                send!(Message::Error { move_id: f.move_id, code, text });
                                            }
                                        }
                                    }
                                }
                                Command::EndFollow => {
                                    send!(Message::Ack { seq: frame.seq, move_id: 0 });
                                    if following.is_some() {
                                        robot.end_follow();
                                    }
                                }
                                // A follow is not held: the robot moves as the
                                // leading one does, which the Hold stops (the
                                // KRL's ON_MSG does not brake it either).
                                Command::Hold if following.is_some() => {
                                    send!(Message::Ack { seq: frame.seq, move_id: 0 });
                                }
                                Command::Stop | Command::Hold => {
                                    send!(Message::Ack { seq: frame.seq, move_id: 0 });
                                    robot.stop();
                                    running = None;
                                    following = None;
                                }
                                Command::Resume | Command::Ping => {
                                    send!(Message::Ack { seq: frame.seq, move_id: 0 });
                                }
                            }
                        }
                        Message::TimeRequest { t0_us } => {
                            send!(Message::TimeReply { t0_us, t1_us: t1, t2_us: now_us() });
                        }
                        Message::Heartbeat => {}
                        Message::Refused { reason } => return Err(CommError::Handshake(format!("refused: {reason}"))),
                        _ => {}
                    }
                }
            }
            _ = tokio::time::sleep_until(next_deadline), if running.is_some() => {
                match running.take() {
                    // The start time has come: the move starts now (the time
                    // reported is when it really did), and ends after its duration.
                    Some(r) if r.started_us.is_none() => {
                        // Spin the last stretch to the start time (bounded).
                        let guard = std::time::Instant::now();
                        while now_us() < r.start_at_us && guard.elapsed() < SPIN_BEFORE_START * 2 {
                            std::hint::spin_loop();
                        }
                        running = Some(Running {
                            started_us: Some(now_us()),
                            deadline: Instant::now() + r.duration,
                            ..r
                        });
                    }
                    Some(r) => {
                        send!(Message::Done {
                            move_id: r.move_id,
                            started_us: r.started_us.unwrap_or_default(),
                            duration_us: r.duration.as_micros() as u64,
                        });
                        send!(Message::Status(robot.status()));
                    }
                    None => {}
                }
            }
            _ = poll.tick(), if following.is_some() || running.as_ref().is_some_and(|r| r.lead) => {
                if running.as_ref().is_some_and(|r| r.lead)
                    && let Some((code, text)) = robot.lead_failed()
                    && let Some(r) = running.take()
                {
                    send!(Message::Error { move_id: r.move_id, code, text });
                    send!(Message::Status(robot.status()));
                }
                if following.is_none() {
                    continue;
                }
                if let Some(ended) = robot.follow_ended()
                    && let Some(f) = following.take()
                {
                    match ended {
                        Ok(()) => {
                            let now = now_us();
                            send!(Message::Done {
                                move_id: f.move_id,
                                started_us: f.start_at_us,
                                duration_us: now.saturating_sub(f.start_at_us),
                            });
                        }
                        Err((code, text)) => {
                            send!(Message::Error { move_id: f.move_id, code, text });
                        }
                    }
                    send!(Message::Status(robot.status()));
                }
            }
            _ = tick.tick() => {
                beats += 1;
                if config.status_every > 0 && beats.is_multiple_of(config.status_every) {
                    send!(Message::Status(robot.status()));
                } else {
                    send!(Message::Heartbeat);
                }
            }
        }
    }
}
