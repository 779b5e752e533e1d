//! The robot-sim processes of a loopback cell (`tandem demo`, `tandem ping
//! --sim`, `tandem bench comm`): their keys, their start, and their
//! supervision.
//!
//! Each robot gets a fresh random key, written to `robotN.key` in a private
//! folder `tandem-keys-PID-RANDOM` under the temporary folder: the folder is
//! for its owner only (0700) and so is each key file (0600, from the moment
//! it exists), so another user of the machine cannot read a key off the
//! robot processes' command lines and join as one of the robots. The
//! folders that killed runs left behind are removed when a new one is made
//! (`fileio::PrivateDir`), and so are those of earlier versions
//! (`tandem-PID-RANDOM`, world-readable).
//!
//! While the job runs, the cell's own robot processes are watched
//! ([`SimCell::supervise`]): if one exits (it was refused because its
//! address was taken, it crashed, it was killed), the job is stopped with an
//! error naming the robot, its exit status and its last message, rather
//! than carrying on with whoever holds the address. A process the job ends
//! on purpose ([`SimCell::killer`], the demo's robot-lost fault) is not an
//! error. The robot processes run in their own process group, so that an
//! interrupt at the terminal reaches this process only (the demo holds the
//! cell on it) and not its robots; they are killed when the cell is dropped.

use std::future::Future;
use std::net::IpAddr;
use std::process::Stdio;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use comm::link::Encoding;
use comm::server::{Cell, CellEvent, ServerConfig};
use proto::auth::Psk;
use proto::msg::Address;
use tokio::io::AsyncBufReadExt;
use tokio::task::JoinHandle;

use crate::Failure;

/// The prefix of the private key folders.
const KEY_FOLDER_PREFIX: &str = "tandem-keys";

/// How often the robot processes are looked at while a job runs.
const WATCH_EVERY: Duration = Duration::from_millis(20);

/// How long an exited robot's last message is waited for.
const LAST_WORDS: Duration = Duration::from_millis(500);

/// How long a job that failed, or saw a robot lost, waits for a robot
/// process to show its exit: a killed robot's socket closes (and the cell
/// loses it) a moment before the process can be waited for.
const EXIT_GRACE: Duration = Duration::from_millis(500);

/// One robot process.
struct Robot {
    address: Address,
    child: tokio::process::Child,
    /// Its standard error, read to the end: yields its last line.
    stderr: Option<JoinHandle<String>>,
    /// Ended on purpose by the job ([`SimCell::killer`]).
    killed: bool,
}

/// A loopback cell and its robot-sim processes.
pub struct SimCell {
    cell: Cell,
    robots: Arc<Mutex<Vec<Robot>>>,
    /// The key folder, removed when the cell is dropped (after the robots).
    _keys: fileio::PrivateDir,
}

fn lock(robots: &Mutex<Vec<Robot>>) -> MutexGuard<'_, Vec<Robot>> {
    robots
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Random hex key text.
fn new_key_text() -> Result<String, Failure> {
    let a = proto::auth::nonce().map_err(Failure::other)?;
    let b = proto::auth::nonce().map_err(Failure::other)?;
    Ok(a.iter()
        .chain(b.iter())
        .map(|x| format!("{x:02x}"))
        .collect::<String>()
        + "\n")
}

/// The last line of a robot process's standard error (without the
/// `error: ` every failure of `tandem` starts with).
async fn last_line(stderr: tokio::process::ChildStderr) -> String {
    let mut lines = tokio::io::BufReader::new(stderr).lines();
    let mut last = String::new();
    while let Ok(Some(line)) = lines.next_line().await {
        if !line.trim().is_empty() {
            last = line;
        }
    }
    last.strip_prefix("error: ").unwrap_or(&last).to_owned()
}

/// Whether the cell reported a robot lost among the `events` received so
/// far (or missed some), reading them all.
fn lost_any(events: &mut tokio::sync::broadcast::Receiver<CellEvent>) -> bool {
    use tokio::sync::broadcast::error::TryRecvError;
    let mut lost = false;
    loop {
        match events.try_recv() {
            Ok(CellEvent::Lost { .. }) | Err(TryRecvError::Lagged(_)) => lost = true,
            Ok(_) => {}
            Err(TryRecvError::Empty | TryRecvError::Closed) => return lost,
        }
    }
}

/// Starts a cell server on loopback and `n` robot-sim processes (addresses
/// 1 to `n`) with `extra` arguments, each robot's own arguments
/// `per_robot` (robot 1's first; none for the missing ones) and the clock
/// offsets `offsets_ms` (ms, one per robot, 0 for the missing ones), and
/// waits for them to join.
///
/// # Errors
/// A [`Failure`] if the keys, the server or a process cannot be made, if a
/// robot process exits before all have joined, or if they do not join in
/// 20 s.
pub async fn start(
    n: u16,
    encoding: Encoding,
    extra: &[&str],
    per_robot: &[Vec<String>],
    offsets_ms: &[f64],
    heartbeat: Duration,
) -> Result<SimCell, Failure> {
    if encoding == Encoding::Eki && n > 1 {
        return Err(Failure::input(
            "the EKI allowlist binds one address per controller IP: simulate one EKI robot at a time on loopback",
        ));
    }
    let keys = fileio::PrivateDir::new(KEY_FOLDER_PREFIX).map_err(Failure::other)?;
    // Earlier versions named their (world-readable) key folders `tandem-PID-RANDOM`.
    keys.remove_stale_beside("tandem");
    let key_file = |a: Address| keys.path().join(format!("robot{a}.key"));
    let exe = std::env::current_exe().map_err(Failure::other)?;
    let mut config = ServerConfig {
        heartbeat,
        ..ServerConfig::default()
    };
    for a in 1..=n {
        let text = new_key_text()?;
        fileio::write_private(&key_file(a), text.as_bytes()).map_err(Failure::other)?;
        config
            .keys
            .insert(a, Psk::parse_key_file(&text).map_err(Failure::other)?);
    }
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(Failure::other)?;
    let eki = match encoding {
        Encoding::Binary => None,
        Encoding::Eki => {
            config.eki_allow.insert(IpAddr::from([127, 0, 0, 1]), 1);
            Some(
                tokio::net::TcpListener::bind("127.0.0.1:0")
                    .await
                    .map_err(Failure::other)?,
            )
        }
    };
    let cell = Cell::start(listener, eki, config).map_err(Failure::other)?;
    let target = match encoding {
        Encoding::Binary => cell.local_addr(),
        Encoding::Eki => cell.local_eki_addr().unwrap_or(cell.local_addr()),
    };
    let mut robots = Vec::new();
    for a in 1..=n {
        let mut cmd = tokio::process::Command::new(&exe);
        cmd.arg("robot-sim")
            .arg("--server")
            .arg(target.to_string())
            .arg("--address")
            .arg(a.to_string())
            .arg("--encoding")
            .arg(encoding.to_string())
            .arg("--seed")
            .arg(a.to_string())
            .args(extra)
            .args(per_robot.get(usize::from(a) - 1).into_iter().flatten())
            .arg(format!(
                "--clock-offset-ms={}",
                offsets_ms.get(usize::from(a) - 1).copied().unwrap_or(0.0)
            ))
            .kill_on_drop(true)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if encoding == Encoding::Binary {
            cmd.arg("--key").arg(key_file(a));
        }
        // Its own process group: an interrupt at the terminal (Ctrl-C) is
        // for this process, which holds the cell and ends its robots.
        #[cfg(unix)]
        cmd.process_group(0);
        let mut child = cmd
            .spawn()
            .map_err(|e| Failure::other(format!("robot {a}: cannot start robot-sim: {e}")))?;
        let stderr = child.stderr.take().map(|s| tokio::spawn(last_line(s)));
        robots.push(Robot {
            address: a,
            child,
            stderr,
            killed: false,
        });
    }
    let sim = SimCell {
        cell,
        robots: Arc::new(Mutex::new(robots)),
        _keys: keys,
    };
    let addrs: Vec<Address> = (1..=n).collect();
    sim.supervise(async {
        sim.cell
            .wait_for_robots(&addrs, Duration::from_secs(20))
            .await
            .map_err(Failure::other)
    })
    .await?;
    Ok(sim)
}

impl SimCell {
    /// The cell server.
    pub fn cell(&self) -> &Cell {
        &self.cell
    }

    /// Ends robot `address`'s process on purpose when called (as a
    /// controller crash would end it); that exit stops no job.
    pub fn killer(&self, address: Address) -> Box<dyn FnMut() + Send> {
        let robots = self.robots.clone();
        Box::new(move || {
            if let Some(r) = lock(&robots).iter_mut().find(|r| r.address == address) {
                r.killed = true;
                let _ = r.child.start_kill();
            }
        })
    }

    /// Runs `job` while watching the robot processes: its result, unless
    /// one of them exited (other than on purpose) before it ended or by
    /// the time it did.
    ///
    /// # Errors
    /// The job's own, or a [`Failure`] naming the robot whose process
    /// exited, its exit status and its last message (the job is stopped).
    pub async fn supervise<T>(
        &self,
        job: impl Future<Output = Result<T, Failure>>,
    ) -> Result<T, Failure> {
        let mut events = self.cell.events();
        let mut lost = false;
        let mut job = std::pin::pin!(job);
        let mut watch = tokio::time::interval(WATCH_EVERY);
        loop {
            tokio::select! {
                biased;
                result = &mut job => {
                    // A robot that died while the job ran is the cause of
                    // whatever the job saw, even when it completed; a job
                    // that failed or lost a robot gives it a moment to be seen.
                    let grace = if result.is_err() || lost || lost_any(&mut events) {
                        EXIT_GRACE
                    } else {
                        Duration::ZERO
                    };
                    return match self.exited_within(grace).await {
                        Some(f) => Err(f),
                        None => result,
                    };
                }
                _ = watch.tick() => {
                    lost |= lost_any(&mut events);
                    if let Some(f) = self.exited().await {
                        return Err(f);
                    }
                }
            }
        }
    }

    /// As [`SimCell::exited`], looking again until `grace` has passed.
    async fn exited_within(&self, grace: Duration) -> Option<Failure> {
        let deadline = tokio::time::Instant::now() + grace;
        loop {
            if let Some(f) = self.exited().await {
                return Some(f);
            }
            if tokio::time::Instant::now() >= deadline {
                return None;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// The first robot process that has exited (not on purpose), as the
    /// failure it is.
    async fn exited(&self) -> Option<Failure> {
        let (address, status, stderr) = {
            let mut robots = lock(&self.robots);
            let mut found = None;
            for r in robots.iter_mut().filter(|r| !r.killed) {
                let status = match r.child.try_wait() {
                    Ok(Some(status)) => status.to_string(),
                    Ok(None) => continue,
                    Err(e) => format!("cannot be waited for ({e})"),
                };
                r.killed = true;
                found = Some((r.address, status, r.stderr.take()));
                break;
            }
            found?
        };
        let said = match stderr {
            Some(h) => tokio::time::timeout(LAST_WORDS, h)
                .await
                .ok()
                .and_then(Result::ok)
                .unwrap_or_default(),
            None => String::new(),
        };
        let said = if said.is_empty() {
            String::new()
        } else {
            format!(": {said}")
        };
        Some(Failure::other(format!(
            "robot {address}: its robot-sim process exited ({status}){said}; the job was stopped"
        )))
    }
}
