//! The operator interfaces of `tandem demo` and `tandem run`: the web HMI
//! (`--hmi`) and the OPC UA server (`--opcua`) on one [`control::Hub`], the
//! users file, the snapshot the cell starts from, the robots' connection
//! state, and the console interrupt.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use cell::hole::Program;
use cell::layout::CellGeometry;
use clap::Args;
use comm::server::{Cell, CellEvent};
use control::{HoleGeometry, Hub, RailView, Snapshot, Users};

use crate::Failure;

/// Flags of the operator interfaces.
#[derive(Debug, Clone, Args)]
pub struct OperatorArgs {
    /// Serve the web HMI at ADDR (`--hmi` alone: 127.0.0.1:8080; port 0
    /// picks a free port). The address is printed on stderr as `HMI: URL`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    pub hmi: Option<SocketAddr>,
    /// A host name the HMI is reached by besides IP addresses and
    /// `localhost` (repeatable; a reverse proxy's public name): requests for
    /// other names are refused, against DNS rebinding.
    #[arg(long = "hmi-host", value_name = "NAME")]
    pub hmi_hosts: Vec<String>,
    /// Serve the HMI over HTTPS, with the certificate and key in the PKI
    /// folder (`hmi/cert.pem`, `private/hmi-key.pem`; made self-signed for
    /// localhost and the `--hmi-host` names on first start when neither
    /// exists).
    #[arg(long, requires = "hmi")]
    pub hmi_tls: bool,
    /// Serve OPC UA at ADDR (`--opcua` alone: 127.0.0.1:4840; port 0 picks a
    /// free port). The endpoint is printed on stderr as `OPC UA: URL`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:4840")]
    pub opcua: Option<SocketAddr>,
    /// The users file (`tandem user add`). Without it, the demo makes one in
    /// its output folder with an `operator` and a `viewer` of random
    /// passwords, printed on stderr.
    #[arg(long, value_name = "FILE")]
    pub users: Option<PathBuf>,
    /// The certificate folder of OPC UA and of the HMI's TLS (default: `pki`
    /// in the output folder).
    #[arg(long, value_name = "DIR")]
    pub pki: Option<PathBuf>,
    /// Trust every OPC UA client certificate (tests on loopback only; a
    /// plant copies its client's certificate into `PKI/trusted/` instead).
    #[arg(long)]
    pub opcua_trust_clients: bool,
    /// After the run ends, keep serving the HMI and OPC UA until interrupted.
    #[arg(long)]
    pub keep_serving: bool,
}

impl OperatorArgs {
    /// Whether any operator interface is asked for.
    pub fn any(&self) -> bool {
        self.hmi.is_some() || self.opcua.is_some()
    }

    /// Binds the HMI's port and checks that the OPC UA port is free, before
    /// the command writes anything: a busy port is bad input, refused with
    /// nothing written (`what` says what was left untouched).
    pub fn reserve(&self, what: &str) -> Result<Reserved, Failure> {
        let busy = |flag: &str, addr: SocketAddr, e: std::io::Error| {
            Failure::input(format!(
                "{flag} {addr}: cannot listen there ({e}); nothing was written to {what}"
            ))
        };
        let hmi = match self.hmi {
            Some(addr) => {
                let l = std::net::TcpListener::bind(addr).map_err(|e| busy("--hmi", addr, e))?;
                l.set_nonblocking(true).map_err(Failure::other)?;
                Some(l)
            }
            None => None,
        };
        if let Some(addr) = self.opcua {
            // The OPC UA server binds the address itself: it is tried here
            // and let go, so that a busy one is refused before anything else.
            drop(std::net::TcpListener::bind(addr).map_err(|e| busy("--opcua", addr, e))?);
        }
        Ok(Reserved { hmi })
    }
}

/// The operator interfaces' ports, taken before anything is written
/// ([`OperatorArgs::reserve`]).
#[derive(Debug, Default)]
pub struct Reserved {
    hmi: Option<std::net::TcpListener>,
}

/// The snapshot a cell starts from with a job: the program's holes, the
/// rails, the panel's outline from above, the robots not yet connected, the
/// calibration.
pub fn initial_snapshot(
    program: &Program,
    layout: &CellGeometry,
    name: &str,
    calibration: Option<control::CalibrationView>,
) -> Snapshot {
    let mut s = cell_snapshot(layout, calibration);
    s.program = name.to_string();
    s.program_loaded = true;
    let holes: Vec<HoleGeometry> = program
        .holes
        .iter()
        .map(|h| HoleGeometry {
            id: h.id.clone(),
            position_mm: [h.position.x, h.position.y, h.position.z],
            side: h.side.number(),
            reference: h.reference,
        })
        .collect();
    s.load_holes(holes);
    s
}

/// The snapshot of a cell with no job loaded: the rails, the panel's
/// outline from above, the robots not yet connected, the calibration.
pub fn cell_snapshot(
    layout: &CellGeometry,
    calibration: Option<control::CalibrationView>,
) -> Snapshot {
    let mut s = Snapshot::new();
    let travel = layout
        .model
        .rail
        .as_ref()
        .map(|r| r.max_mm - r.min_mm)
        .unwrap_or(0.0);
    let axis = layout.model.rail_axis();
    s.rails = layout
        .world_from_rail
        .iter()
        .map(|w| {
            let o = w.translation.vector;
            let d = w.rotation * axis;
            let n = (d.x * d.x + d.y * d.y).sqrt().max(1e-12);
            RailView {
                origin_mm: [o.x, o.y],
                direction: [d.x / n, d.y / n],
                length_mm: travel,
            }
        })
        .collect();
    let p = layout.world_from_panel.translation.vector;
    s.panel_origin_mm = [p.x, p.y];
    s.panel_outline_mm = layout.panel_outline_mm();
    s.calibration = calibration;
    s
}

/// Reads the users file, or makes the demo's one in `out` (an `operator` and
/// a `viewer` with random passwords, printed on stderr).
pub fn users(args: &OperatorArgs, out: &Path) -> Result<Users, Failure> {
    if let Some(p) = &args.users {
        return Users::load(p).map_err(Failure::input);
    }
    let path = out.join("users.toml");
    if path.is_file() {
        return Users::load(&path).map_err(Failure::input);
    }
    let mut users = Users::default();
    for (name, role) in [
        ("operator", control::Role::Operator),
        ("viewer", control::Role::Viewer),
    ] {
        let password = random_password()?;
        users.set(name, role, &password).map_err(Failure::other)?;
        eprintln!(
            "tandem: user {name} ({}) password {password}",
            role.as_str()
        );
    }
    users.write(&path).map_err(Failure::other)?;
    eprintln!("tandem: users written to {}", path.display());
    Ok(users)
}

fn random_password() -> Result<String, Failure> {
    let mut bytes = [0u8; 12];
    getrandom::fill(&mut bytes).map_err(|e| Failure::other(format!("no randomness: {e}")))?;
    const ALPHABET: &[u8] = b"abcdefghjkmnpqrstuvwxyz23456789";
    Ok(bytes
        .iter()
        .map(|b| ALPHABET[usize::from(*b) % ALPHABET.len()] as char)
        .collect())
}

/// The running operator interfaces; dropping it stops them.
#[derive(Default)]
pub struct Servers {
    tasks: Vec<tokio::task::JoinHandle<()>>,
    ua: Option<ua::UaServer>,
}

impl Servers {
    /// After the job: with `keep` (`--keep-serving`), serves on, on `rt`'s
    /// workers, until interrupted; then stops the interfaces.
    pub fn serve_on(self, rt: &tokio::runtime::Runtime, keep: bool) {
        if keep && (!self.tasks.is_empty() || self.ua.is_some()) {
            eprintln!(
                "tandem: the run has ended; serving the operator interfaces until interrupted"
            );
            let _ = rt.block_on(tokio::signal::ctrl_c());
        }
    }
}

impl Drop for Servers {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        if let Some(ua) = self.ua.take() {
            ua.shutdown();
        }
    }
}

/// Starts the HMI and the OPC UA server asked for, on `hub`, with `known`
/// users when the caller has read them already (a cell config), else those
/// of [`users`].
pub async fn start(
    args: &OperatorArgs,
    reserved: Reserved,
    hub: &Hub,
    out: &Path,
    known: Option<Users>,
) -> Result<Servers, Failure> {
    let mut servers = Servers::default();
    if !args.any() {
        return Ok(servers);
    }
    let users = Arc::new(match known {
        Some(u) => u,
        None => users(args, out)?,
    });
    if let Some(addr) = args.hmi {
        let listener = match reserved.hmi {
            Some(l) => tokio::net::TcpListener::from_std(l),
            None => tokio::net::TcpListener::bind(addr).await,
        }
        .map_err(|e| Failure::input(format!("--hmi {addr}: {e}")))?;
        let local = listener.local_addr().map_err(Failure::other)?;
        let tls = if args.hmi_tls {
            let pki = args.pki.clone().unwrap_or_else(|| out.join("pki"));
            let config = hmi::tls::server_config(&pki, &args.hmi_hosts)
                .map_err(|e| Failure::input(format!("--hmi-tls: {e}")))?;
            Some(config)
        } else {
            None
        };
        let scheme = if tls.is_some() { "https" } else { "http" };
        let config = hmi::HmiConfig {
            hub: hub.clone(),
            users: users.clone(),
            hosts: args.hmi_hosts.clone(),
            limits: hmi::ConnectionLimits::default(),
            tls,
        };
        servers
            .tasks
            .push(tokio::spawn(hmi::serve(listener, config)));
        eprintln!("HMI: {scheme}://{local}/");
    }
    if let Some(addr) = args.opcua {
        let mut config = ua::UaConfig::new(
            addr,
            hub.clone(),
            users.clone(),
            args.pki.clone().unwrap_or_else(|| out.join("pki")),
        );
        config.anonymous_read = true;
        config.trust_client_certs = args.opcua_trust_clients;
        let server = ua::start(config)
            .await
            .map_err(|e| Failure::input(format!("--opcua {addr}: {e}")))?;
        eprintln!("OPC UA: {}", server.endpoint_url());
        servers.ua = Some(server);
    }
    Ok(servers)
}

/// Keeps the robots' states in the hub from the cell's events
/// (`runner::watch_robots`: connection, status text, operating mode, an
/// alarm while one is lost), and reports every refused robot connection on
/// standard error and in the hub's audit trail (journaled with the operator
/// commands while a job runs).
pub fn watch_robots(cell: &Cell, hub: &Hub) {
    runner::watch_robots(cell, hub);
    let hub = hub.clone();
    runner::watch::follow_events(cell.events(), move |e| {
        if let CellEvent::Refused { peer, reason } = e {
            // A refused connection is someone at the robot port who is not
            // a configured robot with its key: on standard error and in
            // the journal's events.
            eprintln!("tandem: robot link: refused a connection from {peer}: {reason}");
            hub.record(control::AuditEntry {
                at_us: control::hub::now_us(),
                channel: format!("robot link {peer}"),
                user: String::new(),
                role: control::Role::Viewer,
                command: "connect".into(),
                accepted: false,
                outcome: reason.clone(),
            });
        }
    });
}

/// An interrupt on the console (Ctrl-C) is an operator's Abort: the cell
/// stops after the hole in progress, in its safe state, resumable.
///
/// The handler is in place when this returns (an interrupt that comes
/// right after, for example just after the "waiting for Start" line, is not
/// lost), so call it before telling anyone the cell waits.
pub fn interrupt_aborts(hub: &Hub) {
    use tokio::signal::unix::{SignalKind, signal};
    let hub = hub.clone();
    let registered = signal(SignalKind::interrupt());
    tokio::spawn(async move {
        let interrupted = match registered {
            Ok(mut s) => s.recv().await.is_some(),
            Err(_) => tokio::signal::ctrl_c().await.is_ok(),
        };
        if interrupted {
            let _ = hub.command(control::Command::Abort, &control::Identity::local());
        }
    });
}

/// The calibration as the operator interfaces show it, read from a `calib
/// pair` report or a calibration file's pair record (their JSON forms).
///
/// # Errors
/// A one-line message naming what the document lacks.
pub fn calibration_view(document: serde_json::Value) -> Result<control::CalibrationView, String> {
    serde_json::from_value(document).map_err(|e| format!("the calibration report: {e}"))
}
