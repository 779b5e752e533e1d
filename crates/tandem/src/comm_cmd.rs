//! `tandem robot-sim`, `tandem ping` and `tandem bench comm`: the robot link
//! on the command line.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::{Args, ValueEnum};
use comm::client::{self, ClientConfig, Robot};
use comm::link::Encoding;
use comm::server::{Cell, CellEvent, ServerConfig};
use comm::stats::{Summary, summarize};
use geom::frame::Kuka;
use kin::RobotModel;
use proto::auth::Psk;
use proto::msg::{
    Address, Command, FollowCommand, MotionType, MoveCommand, RobotState, RsiFailure, Section,
    Status,
};
use serde_json::json;
use sim::robot::{ErrorModel, SimRobot};

use crate::Failure;

/// The link's encoding on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EncodingArg {
    /// Compact binary frames with HMAC-SHA256 authentication.
    Binary,
    /// KUKA EthernetKRL XML (no authentication; IP allowlist).
    Eki,
}

impl From<EncodingArg> for Encoding {
    fn from(e: EncodingArg) -> Self {
        match e {
            EncodingArg::Binary => Encoding::Binary,
            EncodingArg::Eki => Encoding::Eki,
        }
    }
}

/// `tandem robot-sim`.
#[derive(Debug, Args)]
pub struct RobotSimArgs {
    /// The cell server, HOST:PORT. With --rsi too, the robot's RSI object
    /// sends toward that endpoint for the cell's LeadLin and Follow.
    #[arg(long, required_unless_present = "rsi")]
    server: Option<SocketAddr>,
    /// This robot's address code.
    #[arg(long, required_unless_present = "rsi", requires = "server")]
    address: Option<Address>,
    /// Pre-shared key file (hex) for the binary encoding.
    #[arg(long)]
    key: Option<PathBuf>,
    /// Encoding.
    #[arg(long, value_enum, default_value_t = EncodingArg::Binary)]
    encoding: EncodingArg,
    /// Speed factor of simulated time (2 = twice real time), or "instant".
    #[arg(long, default_value = "1")]
    speed: String,
    /// Shift this robot's clock (ms), to exercise the clock synchronisation.
    #[arg(
        long = "clock-offset-ms",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    clock_offset_ms: f64,
    /// Seed of the simulated robot's errors.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The operating mode the simulated controller reports (KUKA `T1`,
    /// `T2`, `AUT` or `EXT`); the cell starts only in AUT or EXT.
    #[arg(long, default_value = "EXT", value_parser = parse_mode)]
    mode: proto::msg::OperatingMode,
    /// Raw TCP echo instead of a robot (the physical floor for `bench comm`).
    #[arg(long, hide = true)]
    echo: bool,
    /// A KUKA controller speaking RSI instead.
    #[command(flatten)]
    rsi: crate::rsi_cmd::RsiSimArgs,
}

/// The digital twin's robot behind the link. A move with an arm
/// configuration goes to exactly that configuration's solution or is refused
/// (error code 1, as an unreachable pose); a LIN follows its line in one
/// Status ([`SimRobot::move_lin`]). With an RSI object (`--rsi`), a lead
/// LIN also sends the RSI documents of its path, and a follow moves the
/// robot by the RSI answers ([`crate::robot_rsi`]); without one both are
/// refused as a failed `RSI_ON`.
struct TwinRobot {
    robot: SimRobot,
    instant: bool,
    mode: proto::msg::OperatingMode,
    rsi: Option<crate::robot_rsi::RsiSetup>,
    lead: Option<crate::robot_rsi::Lead>,
    follow: Option<crate::robot_rsi::Follow>,
}

impl TwinRobot {
    /// The flange in the base at the current rail position, as the status
    /// reports it.
    fn pose_in_base(&self) -> Kuka {
        Kuka::from_isometry(&self.robot.nominal.forward(&self.robot.joints_deg()))
    }

    fn rsi_setup(&self) -> Result<crate::robot_rsi::RsiSetup, (u16, String)> {
        self.rsi.ok_or_else(|| {
            (
                RsiFailure::On.code(),
                format!(
                    "{}: robot-sim has no RSI object (start it with --rsi ADDR)",
                    RsiFailure::On.text()
                ),
            )
        })
    }

    /// The twin's robot to `pose` (the flange in the base at the current
    /// rail position) in the nearest configuration, as the controller's axes
    /// follow the corrections.
    fn follow_to(&mut self, pose: &Kuka) -> Result<(), (u16, String)> {
        let e1 = self.robot.e1_mm();
        let target = self.robot.nominal_world_from_base_at(e1) * pose.to_isometry();
        self.robot
            .move_ptp(&target, Some(e1), None)
            .map(|_| ())
            .map_err(|e| (1, format!("the followed pose: {e}")))
    }

    /// Starts a follow or a correction (motion by the answers alone) in
    /// `context`.
    fn start_by_corrections(
        &mut self,
        context: crate::robot_rsi::Context,
        f: &FollowCommand,
    ) -> Result<(), (u16, String)> {
        let setup = self.rsi_setup()?;
        let follow = crate::robot_rsi::Follow::start(
            &setup,
            context,
            self.pose_in_base(),
            self.robot.joints_deg(),
            self.robot.e1_mm(),
            f.start_at_us,
        )
        .map_err(|e| {
            (
                RsiFailure::On.code(),
                format!("{}: {e}", RsiFailure::On.text()),
            )
        })?;
        self.follow = Some(follow);
        Ok(())
    }

    /// A finished follow's end: the robot is where the corrections brought
    /// it.
    fn settle_follow(&mut self, follow: crate::robot_rsi::Follow) -> Result<(), (u16, String)> {
        let end = follow.end().map_err(|e| {
            (
                RsiFailure::Off.code(),
                format!("{}: {e}", RsiFailure::Off.text()),
            )
        })?;
        eprintln!(
            "robot-sim: corrected motion ended ({})",
            crate::robot_rsi::describe(&end.end)
        );
        self.follow_to(&end.pose)?;
        match end.end {
            // The controller ended it, not the cell PC: the KRL finds the
            // PC's end flag unset after RSI_MOVECORR.
            rsi::sim_link::LinkEnd::Stopped(stop @ rsi::SimStop::LateLimit { .. }) => Err((
                RsiFailure::Ended.code(),
                format!("{}: {stop}", RsiFailure::Ended.text()),
            )),
            _ => Ok(()),
        }
    }
}

/// A KUKA operating mode's name (`--mode`).
fn parse_mode(name: &str) -> Result<proto::msg::OperatingMode, String> {
    proto::msg::OperatingMode::from_kuka(name)
        .ok_or_else(|| format!("`{name}` is not a KUKA operating mode: T1, T2, AUT or EXT"))
}

impl Robot for TwinRobot {
    fn start_move(&mut self, m: &MoveCommand) -> Result<Duration, (u16, String)> {
        let target_in_base = m.target.to_isometry();
        let target = self.robot.nominal_world_from_base_at(m.e1_mm) * target_in_base;
        let speed = m.speed.clamp(0.01, 1.0);
        let moved = match m.motion {
            MotionType::Ptp => self.robot.move_ptp(&target, Some(m.e1_mm), m.config),
            MotionType::Lin => self.robot.move_lin(&target, Some(m.e1_mm), m.config),
        };
        match moved {
            Ok(_) if self.instant => Ok(Duration::ZERO),
            Ok(t) => Ok(Duration::from_secs_f64((t / speed).max(0.0))),
            Err(e) => Err((1, e.to_string())),
        }
    }

    fn status(&mut self) -> Status {
        Status {
            joints_deg: self.robot.joints_deg(),
            pose: Kuka::from_isometry(&self.robot.nominal.forward(&self.robot.joints_deg())),
            e1_mm: self.robot.e1_mm(),
            state: RobotState::Idle,
            error_code: 0,
            mode: Some(self.mode),
        }
    }

    fn stop(&mut self) {
        if let Some(lead) = self.lead.take() {
            lead.stop();
        }
        if let Some(follow) = self.follow.take() {
            let _ = self.settle_follow(follow);
        }
    }

    fn start_lead_lin(&mut self, m: &MoveCommand) -> Result<Duration, (u16, String)> {
        let setup = self.rsi_setup()?;
        if let Some(lead) = self.lead.take() {
            // The last lead's documents end before this one's begin.
            lead.stop();
        }
        let from = self.pose_in_base();
        let from_axes = self.robot.joints_deg();
        let duration = self.start_move(&MoveCommand {
            motion: MotionType::Lin,
            ..*m
        })?;
        let to = self.pose_in_base();
        let lead = crate::robot_rsi::Lead::start(
            &setup,
            from,
            to,
            from_axes,
            self.robot.joints_deg(),
            m.e1_mm,
            m.start_at_us,
            duration,
        )
        .map_err(|e| {
            (
                RsiFailure::On.code(),
                format!("{}: {e}", RsiFailure::On.text()),
            )
        })?;
        self.lead = Some(lead);
        Ok(duration)
    }

    fn start_follow(&mut self, f: &FollowCommand) -> Result<(), (u16, String)> {
        self.start_by_corrections(crate::robot_rsi::Context::Follow, f)
    }

    fn start_correct(&mut self, f: &FollowCommand) -> Result<(), (u16, String)> {
        self.start_by_corrections(crate::robot_rsi::Context::Correct, f)
    }

    fn lead_failed(&mut self) -> Option<(u16, String)> {
        if !self
            .lead
            .as_ref()
            .is_some_and(crate::robot_rsi::Lead::is_finished)
        {
            return None;
        }
        let end = self.lead.take()?.join().ok()?;
        match end.end {
            // The controller stops the LIN where it is when RSI's late
            // limit ends corrected motion.
            rsi::sim_link::LinkEnd::Stopped(stop @ rsi::SimStop::LateLimit { .. }) => {
                let _ = self.follow_to(&end.pose);
                eprintln!("robot-sim: lead LIN stopped ({stop})");
                Some((
                    RsiFailure::Ended.code(),
                    format!("{}: {stop}", RsiFailure::Ended.text()),
                ))
            }
            other => {
                eprintln!(
                    "robot-sim: lead LIN's RSI ended ({})",
                    crate::robot_rsi::describe(&other)
                );
                None
            }
        }
    }

    fn end_follow(&mut self) {
        if let Some(follow) = &self.follow {
            // The thread ends at its next cycle; follow_ended reports it.
            follow.request_end();
        }
    }

    fn follow_ended(&mut self) -> Option<Result<(), (u16, String)>> {
        if self
            .lead
            .as_ref()
            .is_some_and(crate::robot_rsi::Lead::is_finished)
            && let Some(lead) = self.lead.take()
            && let Ok(end) = lead.join()
        {
            eprintln!(
                "robot-sim: lead LIN's RSI ended ({})",
                crate::robot_rsi::describe(&end.end)
            );
        }
        match self.follow.take() {
            Some(f) if f.is_finished() => Some(self.settle_follow(f)),
            Some(f) => {
                // Still following: the twin's robot goes where the
                // corrections have brought it, so that its status reports
                // that pose and its axes (a pose without a solution is
                // left for the end to report).
                let _ = self.follow_to(&f.pose_now());
                self.follow = Some(f);
                None
            }
            None => Some(Err((
                RsiFailure::On.code(),
                format!("{}: no follow is running", RsiFailure::On.text()),
            ))),
        }
    }
}

fn read_key(path: &Path) -> Result<Psk, Failure> {
    comm::keyfile::read_key_file(path).map_err(Failure::input)
}

/// Runs `tandem robot-sim`: connects, serves, and reconnects after a lost link.
pub fn robot_sim(args: RobotSimArgs) -> Result<(), Failure> {
    if let (Some(target), None) = (args.rsi.rsi, args.server) {
        return crate::rsi_cmd::robot_sim(&args.rsi, target);
    }
    if args.rsi.rsi.is_some() && (args.rsi.count.is_some() || args.rsi.json) {
        return Err(Failure::input(
            "--count and --json are for a robot-sim speaking RSI alone (--rsi without --server)",
        ));
    }
    if args.rsi.rsi.is_some() && args.rsi.rsi_mode != "relative" {
        return Err(Failure::input(
            "--rsi-mode is for a robot-sim speaking RSI alone: a cell robot's mode is its command's (LeadLin relative, Follow absolute)",
        ));
    }
    let (Some(server), Some(address)) = (args.server, args.address) else {
        return Err(Failure::input(
            "--server and --address are needed (or --rsi ADDR)",
        ));
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    if args.echo {
        return rt.block_on(echo(server));
    }
    comm::clock::set_offset_us((args.clock_offset_ms * 1000.0) as i64);
    let (instant, factor) = match args.speed.as_str() {
        "instant" => (true, 1.0),
        s => match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => (false, f),
            _ => {
                return Err(Failure::input(format!(
                    "--speed: \"{s}\" is neither a positive number nor \"instant\""
                )));
            }
        },
    };
    let key = match (&args.key, args.encoding) {
        (Some(p), _) => Some(read_key(p)?),
        (None, EncodingArg::Binary) => {
            return Err(Failure::input("--key is needed with the binary encoding"));
        }
        (None, EncodingArg::Eki) => None,
    };
    let model = RobotModel::kr500_r2830().map_err(Failure::other)?;
    let mut robot = SimRobot::new(
        model,
        nalgebra::Isometry3::identity(),
        &ErrorModel::default(),
        args.seed,
    );
    robot.speed_factor = factor;
    let rsi = match args.rsi.rsi {
        Some(target) => Some(crate::robot_rsi::RsiSetup {
            target,
            cycle: crate::rsi_cmd::cycle(args.rsi.cycle_ms)?,
            delay_cycles: args.rsi.delay_cycles,
            late_limit: args.rsi.late_limit,
        }),
        None => None,
    };
    if let Some(setup) = &rsi {
        setup.check().map_err(Failure::input)?;
    }
    let mut twin = TwinRobot {
        robot,
        instant,
        mode: args.mode,
        rsi,
        lead: None,
        follow: None,
    };
    let config = ClientConfig {
        server,
        address,
        key,
        encoding: args.encoding.into(),
        status_every: 5,
    };
    rt.block_on(async move {
        let mut failures = 0u32;
        loop {
            match client::run(&config, &mut twin).await {
                Ok(()) => failures = 0,
                Err(comm::server::CommError::Handshake(reason)) => {
                    return Err(Failure::input(format!(
                        "robot {}: {reason}",
                        config.address
                    )));
                }
                Err(e) => {
                    failures += 1;
                    if failures > 50 {
                        return Err(Failure::other(format!("robot {}: {e}", config.address)));
                    }
                }
            }
            // The server went away or is not up yet: try again shortly.
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
}

async fn echo(server: SocketAddr) -> Result<(), Failure> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(server)
        .await
        .map_err(Failure::other)?;
    let _ = s.set_nodelay(true);
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = s.read(&mut buf).await.map_err(Failure::other)?;
        if n == 0 {
            return Ok(());
        }
        s.write_all(&buf[..n]).await.map_err(Failure::other)?;
    }
}

/// `tandem ping`.
#[derive(Debug, Args)]
pub struct PingArgs {
    /// Wait for the robots of a real cell on this address (HOST:PORT).
    #[arg(long, conflicts_with = "sim", required_unless_present = "sim")]
    listen: Option<SocketAddr>,
    /// Start this many simulated robots (robot-sim processes) on loopback.
    #[arg(long, conflicts_with = "rsi")]
    sim: Option<u16>,
    /// Folder of `robotN.key` files (with --listen).
    #[arg(long)]
    keys: Option<PathBuf>,
    /// Also accept KUKA EKI controllers on this address (with --listen).
    #[arg(long = "eki-listen")]
    eki_listen: Option<SocketAddr>,
    /// EKI allowlist entries IP=ADDRESS (with --eki-listen).
    #[arg(long = "eki-allow")]
    eki_allow: Vec<String>,
    /// Robots to wait for (with --listen): comma-separated address codes.
    #[arg(long, value_delimiter = ',')]
    robots: Vec<Address>,
    /// Encoding of the simulated robots.
    #[arg(long, value_enum, default_value_t = EncodingArg::Binary)]
    encoding: EncodingArg,
    /// Clock offsets of the simulated robots (ms, comma-separated, one per
    /// robot): exercises the clock synchronisation.
    #[arg(
        long = "clock-offsets-ms",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    clock_offsets_ms: Vec<f64>,
    /// Rounds (default 200; with --rsi: answers, default until the robot
    /// is silent for 1 s).
    #[arg(long)]
    count: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Draw the round trips per round into this PNG.
    #[arg(long, conflicts_with = "rsi")]
    plot: Option<PathBuf>,
    /// KUKA RSI instead of the cell protocol.
    #[command(flatten)]
    rsi: crate::rsi_cmd::RsiPingArgs,
}

/// Measured link figures.
pub struct PingResult {
    /// Per robot round trips (ms).
    pub per_robot: Vec<(Address, Vec<f64>)>,
    /// Broadcast completion times (ms).
    pub broadcast: Vec<f64>,
    /// Start skews (ms).
    pub skew: Vec<f64>,
    /// Encoded size of one broadcast frame (bytes).
    pub frame_bytes: usize,
    /// Estimated clock offset per robot (robot minus server, ms).
    pub offsets_ms: HashMap<Address, f64>,
}

/// Measures round trips, broadcast completion and start skew on a running cell.
pub async fn measure(cell: &Cell, robots: &[Address], count: usize) -> Result<PingResult, Failure> {
    let ping: Vec<Section> = robots
        .iter()
        .map(|a| Section {
            address: *a,
            command: Command::Ping,
        })
        .collect();
    // Warm up the connections and the clock estimates.
    for _ in 0..20.min(count) {
        cell.broadcast(ping.clone(), Duration::from_secs(2))
            .await
            .map_err(Failure::other)?;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let mut per: HashMap<Address, Vec<f64>> = HashMap::new();
    let mut broadcast = Vec::with_capacity(count);
    for _ in 0..count {
        let r = cell
            .broadcast(ping.clone(), Duration::from_secs(2))
            .await
            .map_err(Failure::other)?;
        if !r.missing.is_empty() {
            return Err(Failure::other(format!(
                "robots {:?} did not acknowledge",
                r.missing
            )));
        }
        for (a, d) in &r.acks {
            per.entry(*a).or_default().push(d.as_secs_f64() * 1000.0);
        }
        if let Some(c) = r.completed {
            broadcast.push(c.as_secs_f64() * 1000.0);
        }
    }
    // Synchronised starts: zero-length moves at "now + 5 ms" on the server's clock.
    let rounds = (count / 10).clamp(5, 100);
    let mut events = cell.events();
    let mut skew = Vec::with_capacity(rounds);
    for k in 0..rounds {
        let start = comm::clock::now_us() + 5_000;
        let move_id = 1_000_000 + k as u32;
        let sections: Vec<Section> = robots
            .iter()
            .map(|a| Section {
                address: *a,
                command: Command::Move(MoveCommand {
                    move_id,
                    target: home_pose(),
                    config: None,
                    e1_mm: 0.0,
                    motion: MotionType::Ptp,
                    speed: 1.0,
                    start_at_us: start,
                }),
            })
            .collect();
        cell.broadcast(sections, Duration::from_secs(2))
            .await
            .map_err(Failure::other)?;
        let mut starts: HashMap<Address, i64> = HashMap::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        while starts.len() < robots.len() {
            match tokio::time::timeout_at(deadline, events.recv()).await {
                Ok(Ok(CellEvent::Done {
                    address,
                    move_id: id,
                    started_server_us,
                    ..
                })) if id == move_id => {
                    starts.insert(address, started_server_us);
                }
                Ok(Ok(_)) => {}
                Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
                _ => {
                    return Err(Failure::other(
                        "robots did not report their synchronised starts",
                    ));
                }
            }
        }
        let max = starts.values().max().copied().unwrap_or(0);
        let min = starts.values().min().copied().unwrap_or(0);
        skew.push((max - min) as f64 / 1000.0);
    }
    let mut per_robot: Vec<(Address, Vec<f64>)> = per.into_iter().collect();
    per_robot.sort_by_key(|(a, _)| *a);
    let mut probe = Vec::new();
    let frame = proto::msg::Frame {
        version: proto::msg::VERSION,
        seq: 1,
        sender: 0,
        timestamp_us: 0,
        message: proto::msg::Message::Broadcast { sections: ping },
    };
    let _ = proto::binary::encode(&frame, Some(&[0u8; 32]), &mut probe);
    let offsets_ms = robots
        .iter()
        .filter_map(|a| cell.clock_offset_us(*a).map(|o| (*a, o as f64 / 1000.0)))
        .collect();
    Ok(PingResult {
        per_robot,
        broadcast,
        skew,
        frame_bytes: probe.len(),
        offsets_ms,
    })
}

/// KUKA's home pose of the KR 500 flange, in the base.
fn home_pose() -> Kuka {
    Kuka {
        x: 1815.0,
        y: 0.0,
        z: 2290.0,
        a: 0.0,
        b: 0.0,
        c: 0.0,
    }
}

fn summary_json(s: &Summary) -> serde_json::Value {
    json!({"count": s.count, "mean_ms": s.mean, "min_ms": s.min, "max_ms": s.max, "p50_ms": s.p50, "p99_ms": s.p99})
}

/// The `tandem ping` JSON document.
pub fn ping_json(r: &PingResult) -> serde_json::Value {
    let robots: Vec<_> = r
        .per_robot
        .iter()
        .map(|(a, v)| {
            let mut j = summary_json(&summarize(v));
            j["address"] = json!(a);
            j["clock_offset_ms"] = json!(r.offsets_ms.get(a));
            j
        })
        .collect();
    let b = summarize(&r.broadcast);
    let k = summarize(&r.skew);
    json!({
        "robots": robots,
        "broadcast": {"mean_ms": b.mean, "p50_ms": b.p50, "p99_ms": b.p99, "max_ms": b.max, "count": b.count},
        "skew_ms": {"p50": k.p50, "p99": k.p99, "max": k.max, "count": k.count},
        "frame_bytes": r.frame_bytes,
    })
}

fn print_ping(r: &PingResult) {
    outln!("Response times (command to acknowledge), as the paper's Fig. 4 measures them");
    outln!(
        "  {:<10} {:>6} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "robot",
        "count",
        "mean ms",
        "min ms",
        "max ms",
        "p50 ms",
        "p99 ms"
    );
    for (a, v) in &r.per_robot {
        let s = summarize(v);
        outln!(
            "  {:<10} {:>6} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
            format!("robot {a}"),
            s.count,
            s.mean,
            s.min,
            s.max,
            s.p50,
            s.p99
        );
    }
    let b = summarize(&r.broadcast);
    outln!(
        "  {:<10} {:>6} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
        "broadcast",
        b.count,
        b.mean,
        b.min,
        b.max,
        b.p50,
        b.p99
    );
    let k = summarize(&r.skew);
    outln!(
        "  start skew of synchronised moves: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} moves)",
        k.p50,
        k.p99,
        k.max,
        k.count
    );
    outln!(
        "  the paper: robot 1 mean 48.14 ms (45-62), robot 2 mean 60.76 ms (46-78), one robot alone 16.6 ms"
    );
}

/// Runs `tandem ping`.
pub fn ping(args: PingArgs) -> Result<(), Failure> {
    if args.rsi.rsi {
        let listen = args
            .listen
            .ok_or_else(|| Failure::input("--rsi needs --listen ADDR"))?;
        return crate::rsi_cmd::ping(&args.rsi, listen, args.count, args.json);
    }
    let count = args.count.unwrap_or(200);
    if count == 0 {
        return Err(Failure::input("--count must be at least 1"));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(Failure::other)?;
    let result = rt.block_on(async {
        if let Some(n) = args.sim {
            if n == 0 {
                return Err(Failure::input("--sim must be at least 1"));
            }
            if !args.clock_offsets_ms.is_empty() && args.clock_offsets_ms.len() != usize::from(n) {
                return Err(Failure::input(format!(
                    "--clock-offsets-ms: {} values for {n} robots",
                    args.clock_offsets_ms.len()
                )));
            }
            let sim = crate::sim_robots::start(
                n,
                args.encoding.into(),
                &["--speed", "instant"],
                &[],
                &args.clock_offsets_ms,
                Duration::from_millis(100),
            )
            .await?;
            let robots: Vec<Address> = (1..=n).collect();
            sim.supervise(measure(sim.cell(), &robots, count)).await
        } else {
            let listen = args
                .listen
                .ok_or_else(|| Failure::input("--listen or --sim is needed"))?;
            let config = listen_config(&args)?;
            if args.robots.is_empty() {
                return Err(Failure::input(
                    "--robots: which address codes to wait for (e.g. --robots 1,2)",
                ));
            }
            let listener = tokio::net::TcpListener::bind(listen)
                .await
                .map_err(|e| Failure::input(format!("{listen}: {e}")))?;
            let eki = match args.eki_listen {
                Some(a) => Some(
                    tokio::net::TcpListener::bind(a)
                        .await
                        .map_err(|e| Failure::input(format!("{a}: {e}")))?,
                ),
                None => None,
            };
            let cell = Cell::start(listener, eki, config).map_err(Failure::other)?;
            let mut events = cell.events();
            tokio::spawn(async move {
                while let Ok(e) = events.recv().await {
                    if let CellEvent::Refused { peer, reason } = e {
                        eprintln!("refused {peer}: {reason}");
                    }
                }
            });
            eprintln!("waiting for robots {:?} on {listen}", args.robots);
            cell.wait_for_robots(&args.robots, Duration::from_secs(600))
                .await
                .map_err(Failure::other)?;
            measure(&cell, &args.robots, count).await
        }
    })?;
    if let Some(path) = &args.plot {
        let series: Vec<(String, Vec<(f64, f64)>)> = result
            .per_robot
            .iter()
            .map(|(a, v)| {
                (
                    format!("robot {a}"),
                    v.iter()
                        .enumerate()
                        .map(|(i, x)| (i as f64 + 1.0, *x))
                        .collect(),
                )
            })
            .collect();
        let lines: Vec<plot::LineSeries<'_>> = series
            .iter()
            .map(|(l, p)| plot::LineSeries {
                label: l,
                points: p,
            })
            .collect();
        plot::line_chart(
            path,
            "Response time per round (command to acknowledge)",
            "round",
            "response time (ms)",
            &lines,
            &[],
        )
        .map_err(|e| Failure::other(format!("{}: {e}", path.display())))?;
    }
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&ping_json(&result)).unwrap_or_default()
        );
    } else {
        print_ping(&result);
    }
    Ok(())
}

fn listen_config(args: &PingArgs) -> Result<ServerConfig, Failure> {
    let mut config = ServerConfig::default();
    if let Some(dir) = &args.keys {
        let entries = std::fs::read_dir(dir)
            .map_err(|e| Failure::input(format!("{}: {e}", dir.display())))?;
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(n) = name
                .strip_prefix("robot")
                .and_then(|r| r.strip_suffix(".key"))
            {
                let a: Address = n.parse().map_err(|_| {
                    Failure::input(format!(
                        "{}: \"{n}\" is not an address code",
                        e.path().display()
                    ))
                })?;
                config.keys.insert(a, read_key(&e.path())?);
            }
        }
    }
    for entry in &args.eki_allow {
        let (ip, a) = entry
            .split_once('=')
            .ok_or_else(|| Failure::input(format!("--eki-allow {entry}: expected IP=ADDRESS")))?;
        let ip: IpAddr = ip
            .parse()
            .map_err(|_| Failure::input(format!("--eki-allow {entry}: bad IP")))?;
        let a: Address = a
            .parse()
            .map_err(|_| Failure::input(format!("--eki-allow {entry}: bad address code")))?;
        config.eki_allow.insert(ip, a);
    }
    if config.keys.is_empty() && config.eki_allow.is_empty() {
        return Err(Failure::input(
            "no robot can join: give --keys DIR and/or --eki-allow IP=ADDRESS",
        ));
    }
    Ok(config)
}
