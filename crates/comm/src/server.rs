//! The cell server: the upper planning layer's side of the robot link.
//!
//! Robots connect as clients. A binary client proves it holds its address
//! code's pre-shared key by HMAC-SHA256 challenge-response, and the server
//! proves the same back; after that every frame is tagged and sequenced
//! (`proto::auth::Session`). An EKI client (a KUKA controller running the KRL
//! program in `robot/kuka/`) cannot compute an HMAC: it is accepted only from
//! an allowlisted controller IP, and only for the address code bound to that
//! IP. An address code is held by one connection at a time; an unknown code,
//! a failed proof or a duplicate is refused and reported with the peer's
//! address as a [`CellEvent::Refused`]. A peer that has not authenticated
//! is told only [`REFUSED_BEFORE_AUTHENTICATION`]: which codes exist, which
//! are held and which controller each belongs to stay in the cell's events.
//!
//! [`Cell::broadcast`] sends one broadcast frame to every connected robot
//! (the paper's topology: all robots receive it, each acts on its own
//! section) and collects the acknowledgements of the addressed ones. A robot
//! silent for `lost_after_beats` heartbeat periods is declared lost
//! ([`CellEvent::Lost`]); one that reconnects is taken back after a fresh
//! handshake and its first status report, which the [`CellEvent::Joined`]
//! event carries (with `rejoined`) so the cell can check its state. Each robot's clock offset is
//! estimated NTP-style from time probes (the sample with the shortest round trip wins), and a move's
//! `start_at_us`, given on the server's clock, is converted to the robot's.

use std::collections::{HashMap, HashSet};
use std::net::{IpAddr, SocketAddr};
use std::ops::RangeInclusive;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::auth::{self, Psk, Role, Session, SessionKeys};
use proto::msg::{Address, Command, Message, SERVER, Section, Status};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio::task::JoinHandle;

use crate::clock::{now_us, offset_sample};
use crate::link::{Encoding, Link, LinkError, Side};

/// The heartbeat periods a cell may use (ms). A robot clamps the period
/// it is given into this range ([`crate::client`]): below 5 ms a period is
/// shorter than a controller's interpolation cycle (KUKA: 4 ms, 12 ms for
/// EKI's fastest channel), above 10 s a lost robot goes unnoticed for too
/// long to stop the other one safely.
pub const HEARTBEAT_MS: RangeInclusive<u64> = 5..=10_000;

/// The silent heartbeat periods after which a robot may be declared lost.
/// At the longest heartbeat this bounds the watchdog at 1000 s, and keeps
/// `heartbeat × lost_after_beats` far from any overflow.
pub const LOST_AFTER_BEATS: RangeInclusive<u32> = 1..=100;

/// The handshake timeouts a cell may use (ms): the handshake is two round
/// trips and the robot's first status report, tens of milliseconds on a
/// cell's network; below 100 ms a healthy controller may be refused, above
/// a minute an unauthenticated connection holds its socket for nothing.
pub const HANDSHAKE_TIMEOUT_MS: RangeInclusive<u64> = 100..=60_000;

/// Server settings.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Pre-shared key per address code (binary robots).
    pub keys: HashMap<Address, Psk>,
    /// Controller IP -> address code (EKI robots).
    pub eki_allow: HashMap<IpAddr, Address>,
    /// Address code -> the only IP a binary robot may connect from (robots
    /// not listed may connect from anywhere, their key authenticates them).
    pub binary_from: HashMap<Address, IpAddr>,
    /// Heartbeat period, within [`HEARTBEAT_MS`].
    pub heartbeat: Duration,
    /// Silent periods after which a robot is lost, within [`LOST_AFTER_BEATS`].
    pub lost_after_beats: u32,
    /// Time allowed for a handshake, within [`HANDSHAKE_TIMEOUT_MS`].
    pub handshake_timeout: Duration,
    /// Clock probes right after joining.
    pub clock_probes: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            keys: HashMap::new(),
            eki_allow: HashMap::new(),
            binary_from: HashMap::new(),
            heartbeat: Duration::from_millis(100),
            lost_after_beats: 3,
            handshake_timeout: Duration::from_secs(2),
            clock_probes: 16,
        }
    }
}

impl ServerConfig {
    /// Checks the timing settings against their ranges ([`HEARTBEAT_MS`],
    /// [`LOST_AFTER_BEATS`], [`HANDSHAKE_TIMEOUT_MS`]).
    ///
    /// # Errors
    /// [`CommError::Config`] naming the first setting out of its range.
    pub fn check(&self) -> Result<(), CommError> {
        let ms = |d: Duration| u64::try_from(d.as_millis()).unwrap_or(u64::MAX);
        let out = |what: &'static str, value: String, range: String| CommError::Config {
            what,
            value,
            range,
        };
        let heartbeat = ms(self.heartbeat);
        if !HEARTBEAT_MS.contains(&heartbeat) {
            return Err(out(
                "heartbeat",
                format!("{:?}", self.heartbeat),
                format!("{HEARTBEAT_MS:?} ms"),
            ));
        }
        if !LOST_AFTER_BEATS.contains(&self.lost_after_beats) {
            return Err(out(
                "lost_after_beats",
                self.lost_after_beats.to_string(),
                format!("{LOST_AFTER_BEATS:?}"),
            ));
        }
        if !HANDSHAKE_TIMEOUT_MS.contains(&ms(self.handshake_timeout)) {
            return Err(out(
                "handshake_timeout",
                format!("{:?}", self.handshake_timeout),
                format!("{HANDSHAKE_TIMEOUT_MS:?} ms"),
            ));
        }
        Ok(())
    }
}

/// Something the cell must know about.
#[derive(Debug, Clone, PartialEq)]
pub enum CellEvent {
    /// A robot authenticated and joined.
    Joined {
        /// Its code.
        address: Address,
        /// Where from.
        peer: SocketAddr,
        /// Its encoding.
        encoding: Encoding,
        /// It had been connected before (a reconnect).
        rejoined: bool,
        /// Its first status report, read before it is taken into the cell
        /// (None if it sent none within the handshake timeout).
        status: Option<Status>,
    },
    /// A robot was lost (silent, disconnected or misbehaving).
    Lost {
        /// Its code.
        address: Address,
        /// Why.
        reason: String,
    },
    /// A connection was refused.
    Refused {
        /// Where from.
        peer: SocketAddr,
        /// Why.
        reason: String,
    },
    /// A status report.
    Status {
        /// From.
        address: Address,
        /// The report.
        status: Status,
    },
    /// A move finished.
    Done {
        /// From.
        address: Address,
        /// The move.
        move_id: u32,
        /// When it started, server clock (us).
        started_server_us: i64,
        /// How long it took (us).
        duration_us: u64,
    },
    /// A robot reported an error.
    RobotError {
        /// From.
        address: Address,
        /// The move concerned.
        move_id: u32,
        /// Code.
        code: u16,
        /// Text.
        text: String,
    },
}

/// Why a server operation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CommError {
    /// Socket trouble.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// Robots did not join in time.
    #[error("robots {missing:?} did not join within {timeout_ms} ms")]
    NotJoined {
        /// Who is missing.
        missing: Vec<Address>,
        /// The wait.
        timeout_ms: u64,
    },
    /// A broadcast addressed a robot that is not connected.
    #[error("robot {0} is not connected")]
    NotConnected(Address),
    /// The handshake failed.
    #[error("handshake: {0}")]
    Handshake(String),
    /// A link error.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A server setting is out of its range ([`ServerConfig::check`]).
    #[error("server setting {what} = {value} is outside {range}")]
    Config {
        /// The setting.
        what: &'static str,
        /// Its value.
        value: String,
        /// The range it must be in.
        range: String,
    },
}

/// The outcome of one broadcast.
#[derive(Debug, Clone, PartialEq)]
pub struct BroadcastReport {
    /// Per addressed robot that acknowledged: its round trip (command sent to ack received).
    pub acks: Vec<(Address, Duration)>,
    /// Addressed robots that did not acknowledge in time.
    pub missing: Vec<Address>,
    /// Command sent to the last acknowledgement, when all acknowledged.
    pub completed: Option<Duration>,
}

enum Outgoing {
    Broadcast {
        id: u64,
        sections: Arc<Vec<Section>>,
    },
    Close,
}

struct RobotEntry {
    tx: mpsc::UnboundedSender<Outgoing>,
    conn: u64,
    offset_us: i64,
}

struct Pending {
    sent: Instant,
    waiting: HashSet<Address>,
    acks: Vec<(Address, Duration)>,
    done: Option<oneshot::Sender<()>>,
}

struct Shared {
    config: ServerConfig,
    robots: Mutex<HashMap<Address, RobotEntry>>,
    seen: Mutex<HashSet<Address>>,
    pending: Mutex<HashMap<u64, Pending>>,
    events: broadcast::Sender<CellEvent>,
    next_id: std::sync::atomic::AtomicU64,
}

impl Shared {
    fn new(config: ServerConfig) -> Shared {
        let (events, _) = broadcast::channel(4096);
        Shared {
            config,
            robots: Mutex::new(HashMap::new()),
            seen: Mutex::new(HashSet::new()),
            pending: Mutex::new(HashMap::new()),
            events,
            next_id: std::sync::atomic::AtomicU64::new(1),
        }
    }

    fn emit(&self, e: CellEvent) {
        let _ = self.events.send(e);
    }

    fn ack(&self, id: u64, address: Address) {
        let mut pending = lock(&self.pending);
        if let Some(p) = pending.get_mut(&id)
            && p.waiting.remove(&address)
        {
            p.acks.push((address, p.sent.elapsed()));
            if p.waiting.is_empty()
                && let Some(tx) = p.done.take()
            {
                let _ = tx.send(());
            }
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A running cell server.
pub struct Cell {
    shared: Arc<Shared>,
    tasks: Vec<JoinHandle<()>>,
    local: SocketAddr,
    local_eki: Option<SocketAddr>,
}

impl Drop for Cell {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

impl Cell {
    /// Starts serving binary robots on `listener` and, if given, EKI robots on `eki`.
    ///
    /// # Errors
    /// [`CommError::Config`] for a timing setting out of its range
    /// ([`ServerConfig::check`]), [`CommError::Io`] for a listener whose
    /// address cannot be read.
    pub fn start(
        listener: TcpListener,
        eki: Option<TcpListener>,
        config: ServerConfig,
    ) -> Result<Cell, CommError> {
        config.check()?;
        let local = listener.local_addr().map_err(|source| CommError::Io {
            context: "listener address".into(),
            source,
        })?;
        let local_eki = match &eki {
            Some(l) => Some(l.local_addr().map_err(|source| CommError::Io {
                context: "EKI listener address".into(),
                source,
            })?),
            None => None,
        };
        let shared = Arc::new(Shared::new(config));
        let mut tasks = vec![tokio::spawn(accept_loop(
            listener,
            Encoding::Binary,
            shared.clone(),
        ))];
        if let Some(l) = eki {
            tasks.push(tokio::spawn(accept_loop(l, Encoding::Eki, shared.clone())));
        }
        Ok(Cell {
            shared,
            tasks,
            local,
            local_eki,
        })
    }

    /// Where binary robots connect.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Where EKI robots connect, if enabled.
    pub fn local_eki_addr(&self) -> Option<SocketAddr> {
        self.local_eki
    }

    /// A receiver of the cell's events (from now on).
    pub fn events(&self) -> broadcast::Receiver<CellEvent> {
        self.shared.events.subscribe()
    }

    /// The connected robots, sorted.
    pub fn robots(&self) -> Vec<Address> {
        let mut v: Vec<Address> = lock(&self.shared.robots).keys().copied().collect();
        v.sort_unstable();
        v
    }

    /// The estimated clock offset of a robot (robot clock minus server clock, us).
    pub fn clock_offset_us(&self, address: Address) -> Option<i64> {
        lock(&self.shared.robots).get(&address).map(|r| r.offset_us)
    }

    /// Waits until all `addresses` are connected.
    pub async fn wait_for_robots(
        &self,
        addresses: &[Address],
        timeout: Duration,
    ) -> Result<(), CommError> {
        // A timeout too long to add to now is no deadline.
        let deadline = Instant::now().checked_add(timeout);
        loop {
            let missing: Vec<Address> = {
                let robots = lock(&self.shared.robots);
                addresses
                    .iter()
                    .copied()
                    .filter(|a| !robots.contains_key(a))
                    .collect()
            };
            if missing.is_empty() {
                return Ok(());
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(CommError::NotJoined {
                    missing,
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Broadcasts `sections` to every connected robot and waits up to
    /// `timeout` for the acknowledgements of the addressed ones.
    pub async fn broadcast(
        &self,
        sections: Vec<Section>,
        timeout: Duration,
    ) -> Result<BroadcastReport, CommError> {
        let addressed: HashSet<Address> = sections.iter().map(|s| s.address).collect();
        let id = self
            .shared
            .next_id
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        let sections = Arc::new(sections);
        {
            let robots = lock(&self.shared.robots);
            if let Some(a) = addressed.iter().find(|a| !robots.contains_key(a)) {
                return Err(CommError::NotConnected(*a));
            }
            lock(&self.shared.pending).insert(
                id,
                Pending {
                    sent: Instant::now(),
                    waiting: addressed.clone(),
                    acks: Vec::new(),
                    done: Some(tx),
                },
            );
            for r in robots.values() {
                let _ = r.tx.send(Outgoing::Broadcast {
                    id,
                    sections: sections.clone(),
                });
            }
        }
        let _ = tokio::time::timeout(timeout, rx).await;
        let p = lock(&self.shared.pending).remove(&id);
        let Some(p) = p else {
            return Ok(BroadcastReport {
                acks: Vec::new(),
                missing: addressed.into_iter().collect(),
                completed: None,
            });
        };
        let completed = p
            .waiting
            .is_empty()
            .then(|| p.acks.iter().map(|(_, d)| *d).max().unwrap_or_default());
        let mut missing: Vec<Address> = p.waiting.into_iter().collect();
        missing.sort_unstable();
        Ok(BroadcastReport {
            acks: p.acks,
            missing,
            completed,
        })
    }

    /// Disconnects a robot (it may reconnect).
    pub fn disconnect(&self, address: Address) {
        if let Some(r) = lock(&self.shared.robots).get(&address) {
            let _ = r.tx.send(Outgoing::Close);
        }
    }
}

async fn accept_loop(listener: TcpListener, encoding: Encoding, shared: Arc<Shared>) {
    let mut conn = 0u64;
    loop {
        let Ok((stream, peer)) = listener.accept().await else {
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        };
        conn += 1;
        let shared = shared.clone();
        tokio::spawn(async move {
            connection(stream, peer, encoding, shared, conn).await;
        });
    }
}

struct Conn {
    rd: OwnedReadHalf,
    wr: OwnedWriteHalf,
    link: Link,
    out: Vec<u8>,
    rbuf: Vec<u8>,
}

impl Conn {
    async fn send(&mut self, message: &Message) -> Result<u64, CommError> {
        self.out.clear();
        let seq = self.link.encode(now_us(), message, &mut self.out)?;
        self.wr
            .write_all(&self.out)
            .await
            .map_err(|source| CommError::Io {
                context: "send".into(),
                source,
            })?;
        Ok(seq)
    }

    /// The next frame, reading from the socket as needed.
    async fn recv(&mut self) -> Result<proto::Frame, CommError> {
        loop {
            if let Some(f) = self.link.next_frame()? {
                return Ok(f);
            }
            let n = self
                .rd
                .read(&mut self.rbuf)
                .await
                .map_err(|source| CommError::Io {
                    context: "receive".into(),
                    source,
                })?;
            if n == 0 {
                return Err(CommError::Io {
                    context: "receive".into(),
                    source: std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        "connection closed",
                    ),
                });
            }
            self.link.push(&self.rbuf[..n]);
        }
    }
}

/// A robot's hold on its address code, from registration to the end of its
/// connection's task however that ends (returned, failed, panicked or
/// aborted): dropping it frees the address (if this connection still holds
/// it), stops pending broadcasts waiting for the robot, and reports the
/// robot [`CellEvent::Lost`].
struct Held {
    shared: Arc<Shared>,
    address: Address,
    conn_id: u64,
    /// Why the connection ended; set when its loop returns.
    reason: Option<String>,
}

impl Drop for Held {
    fn drop(&mut self) {
        let address = self.address;
        {
            let mut robots = lock(&self.shared.robots);
            if robots.get(&address).is_some_and(|r| r.conn == self.conn_id) {
                robots.remove(&address);
            }
        }
        for p in lock(&self.shared.pending).values_mut() {
            if p.waiting.remove(&address) && p.waiting.is_empty() {
                p.done.take().map(|tx| tx.send(()));
            }
        }
        let reason = self
            .reason
            .take()
            .unwrap_or_else(|| "its connection's task ended unexpectedly".into());
        self.shared.emit(CellEvent::Lost { address, reason });
    }
}

/// What a peer that has not authenticated is told when it is refused: no
/// more than that (which address codes exist, which are held and which
/// controller each belongs to is the cell's business); the reason itself
/// goes to the cell's events.
pub const REFUSED_BEFORE_AUTHENTICATION: &str =
    "refused by the cell server (the reason is in the cell's log)";

/// Refuses `peer`: `told` is what it is sent, `reason` what the cell's
/// events get.
async fn refuse(conn: &mut Conn, shared: &Shared, peer: SocketAddr, reason: String, told: &str) {
    let _ = conn
        .send(&Message::Refused {
            reason: told.to_string(),
        })
        .await;
    let _ = conn.wr.shutdown().await;
    shared.emit(CellEvent::Refused { peer, reason });
}

async fn connection(
    stream: TcpStream,
    peer: SocketAddr,
    encoding: Encoding,
    shared: Arc<Shared>,
    conn_id: u64,
) {
    let _ = stream.set_nodelay(true);
    let (rd, wr) = stream.into_split();
    let mut conn = Conn {
        rd,
        wr,
        link: Link::new(encoding, Side::Server, SERVER, 0),
        out: Vec::with_capacity(1024),
        rbuf: vec![0u8; 16 * 1024],
    };
    let hs = tokio::time::timeout(
        shared.config.handshake_timeout,
        handshake(&mut conn, &shared, peer, encoding),
    )
    .await;
    let address = match hs.unwrap_or_else(|_| Err("handshake timed out".into())) {
        Ok(a) => a,
        Err(reason) => {
            refuse(
                &mut conn,
                &shared,
                peer,
                reason,
                REFUSED_BEFORE_AUTHENTICATION,
            )
            .await;
            return;
        }
    };
    // Check the robot's state before taking it into the cell: its first
    // status report (a robot sends one right after the handshake).
    let status = tokio::time::timeout(shared.config.handshake_timeout, async {
        loop {
            match conn.recv().await {
                Ok(f) => {
                    if let Message::Status(s) = f.message {
                        return Some(s);
                    }
                }
                Err(_) => return None,
            }
        }
    })
    .await
    .ok()
    .flatten();
    let (tx, mut rx) = mpsc::unbounded_channel();
    let registered = match lock(&shared.robots).entry(address) {
        std::collections::hash_map::Entry::Occupied(_) => false,
        std::collections::hash_map::Entry::Vacant(v) => {
            v.insert(RobotEntry {
                tx,
                conn: conn_id,
                offset_us: 0,
            });
            true
        }
    };
    if !registered {
        // The robot has authenticated: it may know why.
        let reason = format!("address {address} is already held by another connection");
        refuse(&mut conn, &shared, peer, reason.clone(), &reason).await;
        return;
    }
    let mut held = Held {
        shared: shared.clone(),
        address,
        conn_id,
        reason: None,
    };
    let rejoined = !lock(&shared.seen).insert(address);
    shared.emit(CellEvent::Joined {
        address,
        peer,
        encoding,
        rejoined,
        status,
    });
    held.reason = Some(serve_robot(&mut conn, &shared, address, &mut rx).await);
    // The address is free again before the socket is closed.
    drop(held);
    let _ = conn.wr.shutdown().await;
}

/// The heartbeat period a Welcome gives the robot (ms).
fn heartbeat_ms(config: &ServerConfig) -> u32 {
    u32::try_from(config.heartbeat.as_millis()).unwrap_or(u32::MAX)
}

/// Runs the handshake; the robot's address, or why it was refused.
async fn handshake(
    conn: &mut Conn,
    shared: &Shared,
    peer: SocketAddr,
    encoding: Encoding,
) -> Result<Address, String> {
    let hello = conn.recv().await.map_err(|e| format!("no hello: {e}"))?;
    let Message::Hello {
        nonce: client_nonce,
    } = hello.message
    else {
        return Err("the first frame was not a hello".into());
    };
    let address = hello.sender;
    conn.link.set_peer(address);
    // Refuse a code that is already held before completing the handshake (a
    // race between two handshakes is caught again when the robot is registered).
    if lock(&shared.robots).contains_key(&address) {
        return Err(format!(
            "address {address} is already held by another connection"
        ));
    }
    match encoding {
        Encoding::Eki => {
            let Some(bound) = shared.config.eki_allow.get(&peer.ip()) else {
                return Err(format!(
                    "EKI controller {} is not on the allowlist",
                    peer.ip()
                ));
            };
            if *bound != address {
                return Err(format!(
                    "EKI controller {} is bound to address {bound}, not {address}",
                    peer.ip()
                ));
            }
            conn.send(&Message::Welcome {
                mac: [0; 32],
                heartbeat_ms: heartbeat_ms(&shared.config),
            })
            .await
            .map_err(|e| e.to_string())?;
        }
        Encoding::Binary => {
            let Some(psk) = shared.config.keys.get(&address) else {
                return Err(format!("unknown address code {address}"));
            };
            if let Some(ip) = shared.config.binary_from.get(&address)
                && *ip != peer.ip()
            {
                return Err(format!(
                    "address {address} connects from {}, its controller is {ip}",
                    peer.ip()
                ));
            }
            let server_nonce = auth::nonce().map_err(|e| e.to_string())?;
            conn.send(&Message::Challenge {
                nonce: server_nonce,
            })
            .await
            .map_err(|e| e.to_string())?;
            let reply = conn.recv().await.map_err(|e| format!("no auth: {e}"))?;
            let Message::Auth { mac } = reply.message else {
                return Err("expected auth".into());
            };
            let expected = auth::client_mac(psk, address, &server_nonce, &client_nonce);
            if reply.sender != address || !auth::verify(&expected, &mac) {
                return Err(format!("authentication failed for address {address}"));
            }
            let proof = auth::server_mac(psk, address, &server_nonce, &client_nonce);
            conn.send(&Message::Welcome {
                mac: proof,
                heartbeat_ms: heartbeat_ms(&shared.config),
            })
            .await
            .map_err(|e| e.to_string())?;
            let keys = SessionKeys::derive(psk, address, &server_nonce, &client_nonce);
            conn.link
                .set_session(Session::new(Role::Server, &keys, SERVER, address));
        }
    }
    Ok(address)
}

/// The joined robot's loop; returns why it ended.
async fn serve_robot(
    conn: &mut Conn,
    shared: &Shared,
    address: Address,
    rx: &mut mpsc::UnboundedReceiver<Outgoing>,
) -> String {
    // Checked when the cell started (ServerConfig::check); the arithmetic
    // stays checked all the same.
    let period = shared.config.heartbeat.max(Duration::from_millis(1));
    let lost_after = period.saturating_mul(shared.config.lost_after_beats.max(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_rx = Instant::now();
    let mut seq_to_id: HashMap<u64, u64> = HashMap::new();
    let mut best_rtt = i64::MAX;
    let mut offset = 0i64;
    let mut probes_left = shared.config.clock_probes;
    let mut ticks = 0u64;
    if probes_left > 0 {
        probes_left -= 1;
        if let Err(e) = conn.send(&Message::TimeRequest { t0_us: now_us() }).await {
            return e.to_string();
        }
    }
    loop {
        tokio::select! {
            biased;
            out = rx.recv() => {
                match out {
                    Some(Outgoing::Broadcast { id, sections }) => {
                        let own: Vec<Section> = sections
                            .iter()
                            .map(|s| convert_start(s, address, offset))
                            .collect();
                        match conn.send(&Message::Broadcast { sections: own }).await {
                            Ok(seq) => {
                                seq_to_id.insert(seq, id);
                                if seq_to_id.len() > 4096 {
                                    let floor = seq.saturating_sub(2048);
                                    seq_to_id.retain(|s, _| *s >= floor);
                                }
                            }
                            Err(e) => return e.to_string(),
                        }
                    }
                    Some(Outgoing::Close) | None => return "disconnected by the server".into(),
                }
            }
            frame = conn.recv() => {
                let frame = match frame {
                    Ok(f) => f,
                    Err(e) => return e.to_string(),
                };
                last_rx = Instant::now();
                match frame.message {
                    Message::Ack { seq, .. } => {
                        if let Some(id) = seq_to_id.remove(&seq) {
                            shared.ack(id, address);
                        }
                    }
                    Message::TimeReply { t0_us, t1_us, t2_us } => {
                        let (o, rtt) = offset_sample(t0_us, t1_us, t2_us, now_us());
                        if rtt >= 0 && rtt <= best_rtt {
                            best_rtt = rtt;
                            offset = o;
                            if let Some(r) = lock(&shared.robots).get_mut(&address) {
                                r.offset_us = o;
                            }
                        }
                        if probes_left > 0 {
                            probes_left -= 1;
                            if let Err(e) = conn.send(&Message::TimeRequest { t0_us: now_us() }).await {
                                return e.to_string();
                            }
                        }
                    }
                    Message::Done { move_id, started_us, duration_us } => shared.emit(CellEvent::Done {
                        address,
                        move_id,
                        started_server_us: started_us as i64 - offset,
                        duration_us,
                    }),
                    Message::Status(status) => shared.emit(CellEvent::Status { address, status }),
                    Message::Error { move_id, code, text } => shared.emit(CellEvent::RobotError { address, move_id, code, text }),
                    Message::Heartbeat => {}
                    other => return format!("unexpected {:?} from robot {address}", other.type_code()),
                }
            }
            _ = tick.tick() => {
                if last_rx.elapsed() > lost_after {
                    return format!("silent for {} ms ({} heartbeat periods)", last_rx.elapsed().as_millis(), shared.config.lost_after_beats);
                }
                ticks += 1;
                let message = if ticks.is_multiple_of(20) {
                    // Keep the clock estimate fresh (drift), one probe at a time.
                    best_rtt = best_rtt.saturating_add(best_rtt / 4 + 50);
                    Message::TimeRequest { t0_us: now_us() }
                } else {
                    Message::Heartbeat
                };
                if let Err(e) = conn.send(&message).await {
                    return e.to_string();
                }
            }
        }
    }
}

/// The robot's own section with its `start_at` moved to the robot's clock
/// (a move's, a lead LIN's, a follow's and a correction's).
fn convert_start(s: &Section, address: Address, offset_us: i64) -> Section {
    let moved = |at: u64| (at as i64).saturating_add(offset_us).max(1) as u64;
    if s.address != address {
        return *s;
    }
    let command = match s.command {
        Command::Move(mut m) if m.start_at_us != 0 => {
            m.start_at_us = moved(m.start_at_us);
            Command::Move(m)
        }
        Command::LeadLin(mut m) if m.start_at_us != 0 => {
            m.start_at_us = moved(m.start_at_us);
            Command::LeadLin(m)
        }
        Command::Follow(mut f) if f.start_at_us != 0 => {
            f.start_at_us = moved(f.start_at_us);
            Command::Follow(f)
        }
        Command::Correct(mut f) if f.start_at_us != 0 => {
            f.start_at_us = moved(f.start_at_us);
            Command::Correct(f)
        }
        other => other,
    };
    Section {
        address: s.address,
        command,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shared state with robot `address` registered by connection 7, a
    /// broadcast waiting for its acknowledgement, and that connection's hold.
    fn registered(address: Address) -> (Arc<Shared>, oneshot::Receiver<()>, Held) {
        let shared = Arc::new(Shared::new(ServerConfig::default()));
        let (tx, _rx) = mpsc::unbounded_channel();
        lock(&shared.robots).insert(
            address,
            RobotEntry {
                tx,
                conn: 7,
                offset_us: 0,
            },
        );
        let (done, waiting) = oneshot::channel();
        lock(&shared.pending).insert(
            1,
            Pending {
                sent: Instant::now(),
                waiting: HashSet::from([address]),
                acks: Vec::new(),
                done: Some(done),
            },
        );
        let held = Held {
            shared: shared.clone(),
            address,
            conn_id: 7,
            reason: None,
        };
        (shared, waiting, held)
    }

    #[tokio::test]
    async fn a_connection_task_that_panics_frees_its_address_and_reports_the_robot_lost() {
        let (shared, waiting, held) = registered(1);
        let mut events = shared.events.subscribe();
        let task = tokio::spawn(async move {
            let _held = held;
            panic!("a bug in the connection's loop");
        });
        assert!(task.await.unwrap_err().is_panic());
        assert!(lock(&shared.robots).is_empty(), "address 1 is free again");
        assert!(waiting.await.is_ok(), "the broadcast stopped waiting");
        match events.try_recv().unwrap() {
            CellEvent::Lost { address: 1, reason } => {
                assert!(reason.contains("ended unexpectedly"), "{reason}");
            }
            other => panic!("expected Lost, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn an_aborted_connection_task_frees_its_address() {
        let (shared, _waiting, held) = registered(2);
        let task = tokio::spawn(async move {
            let _held = held;
            std::future::pending::<()>().await;
        });
        task.abort();
        assert!(task.await.unwrap_err().is_cancelled());
        assert!(lock(&shared.robots).is_empty());
    }

    #[test]
    fn a_newer_connection_of_the_same_robot_keeps_its_address() {
        let (shared, _waiting, mut held) = registered(1);
        held.conn_id = 6;
        drop(held);
        assert!(lock(&shared.robots).contains_key(&1));
    }

    #[tokio::test]
    async fn a_cell_does_not_start_with_settings_out_of_range() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let config = ServerConfig {
            heartbeat: Duration::from_millis(9_223_372_036_854_775_807),
            lost_after_beats: u32::MAX,
            ..ServerConfig::default()
        };
        match Cell::start(listener, None, config) {
            Err(e @ CommError::Config { .. }) => {
                assert!(
                    e.to_string().starts_with("server setting heartbeat = "),
                    "{e}"
                );
            }
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("a cell started with a heartbeat of 292 million years"),
        }
    }

    #[test]
    fn timing_settings_out_of_range_are_refused_by_name() {
        let ok = ServerConfig::default();
        assert!(ok.check().is_ok());
        let cases = [
            (
                ServerConfig {
                    heartbeat: Duration::from_millis(1),
                    ..ok.clone()
                },
                "heartbeat",
            ),
            (
                ServerConfig {
                    heartbeat: Duration::from_millis(9_223_372_036_854_775_807),
                    ..ok.clone()
                },
                "heartbeat",
            ),
            (
                ServerConfig {
                    lost_after_beats: u32::MAX,
                    ..ok.clone()
                },
                "lost_after_beats",
            ),
            (
                ServerConfig {
                    lost_after_beats: 0,
                    ..ok.clone()
                },
                "lost_after_beats",
            ),
            (
                ServerConfig {
                    handshake_timeout: Duration::ZERO,
                    ..ok.clone()
                },
                "handshake_timeout",
            ),
        ];
        for (config, setting) in cases {
            match config.check() {
                Err(CommError::Config { what, .. }) => assert_eq!(what, setting),
                other => panic!("{setting}: {other:?}"),
            }
        }
    }

    #[test]
    fn start_times_of_corrected_motion_go_to_the_robots_clock() {
        use proto::msg::{FollowCommand, Kuka, MotionType, MoveCommand};
        let lin = MoveCommand {
            move_id: 1,
            target: Kuka {
                x: 1.0,
                y: 0.0,
                z: 0.0,
                a: 0.0,
                b: 0.0,
                c: 0.0,
            },
            config: None,
            e1_mm: 0.0,
            motion: MotionType::Lin,
            speed: 1.0,
            start_at_us: 5_000,
        };
        let lead = Section {
            address: 1,
            command: Command::LeadLin(lin),
        };
        let follow = Section {
            address: 2,
            command: Command::Follow(FollowCommand {
                move_id: 2,
                start_at_us: 5_000,
            }),
        };
        match convert_start(&lead, 1, 300).command {
            Command::LeadLin(m) => assert_eq!(m.start_at_us, 5_300),
            other => panic!("{other:?}"),
        }
        match convert_start(&follow, 2, -1_000).command {
            Command::Follow(f) => assert_eq!(f.start_at_us, 4_000),
            other => panic!("{other:?}"),
        }
        // Another robot's section is left as it is.
        assert_eq!(convert_start(&follow, 1, 300), follow);
    }
}
