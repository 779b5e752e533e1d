//! The cell config file, `cell.toml`: everything `tandem run` needs to bring
//! up a cell, in one file, checked as a whole before anything starts.
//!
//! The format is documented key by key in `docs/cell-config.md`; an example
//! for the digital twin on loopback is `data/cell/twin.toml`. In short:
//! `[cell]` (name, journal, calibration, users, HMI and OPC UA addresses),
//! `[server]` (the robot link's listeners and heartbeat), one
//! `[[robot]]` per robot (address code, encoding, key file, controller IP),
//! `[devices]` (the fieldbus backend and its table), `[tolerances]`,
//! `[layout]` (the rails, the panel's placement and shape, the calibration
//! station) and `[end_effector]` (tool, standoff, lasers, scanner): with the
//! calibration file they make the cell's [`CellGeometry`].
//!
//! Two steps:
//!
//! - [`CellConfig::parse`] checks the text alone: TOML syntax, structure
//!   (unknown keys are refused), and values (robots 1 and 2 exactly, a key
//!   file for binary robots only, the clamp band around the clamp force,
//!   positive finite limits, the chosen backend's table present, ...).
//!   Relative paths are resolved against the config file's folder.
//! - [`CellConfig::load`] also reads every file the config names (key files,
//!   users, calibration) and returns a [`LoadedConfig`] with a ready
//!   [`ServerConfig`], so that nothing starts half-configured.
//!
//! Every error is a [`ConfigError`] naming the file, the line and the key,
//! e.g. `cell.toml:14: key server.heartbeat_ms: 1 ms is outside 5..=10000 ms`, or for
//! a named file `cell.toml:22: key robot[0].key_file: /cell/keys/robot1.key:
//! key file holds no key (only blanks and comments)`.
//!
//! This crate owns the format, its checks and the loading of the named files;
//! it does not start anything (no sockets, no bus, no journal).
//!
//! ```
//! use std::path::Path;
//! use cellconfig::{CellConfig, DeviceBackend};
//!
//! let text = r#"
//! [cell]
//! name = "cell 1"
//! journal = "journal.sqlite"
//! calibration = "calibration.json"
//! users = "users.toml"
//!
//! [server]
//! listen = "127.0.0.1:7700"
//!
//! [[robot]]
//! address = 1
//! key_file = "keys/robot1.key"
//!
//! [[robot]]
//! address = 2
//! key_file = "keys/robot2.key"
//!
//! [devices]
//! backend = "sim"
//!
//! [tolerances]
//! clamp_force_n = 1000.0
//! clamp_band_n = [900.0, 1100.0]
//! normal_limit_deg = 0.5
//! best_fit_limit_mm = 0.3
//!
//! [layout]
//! world_from_rail = [
//!   { x = 0.0, y = 0.0, z = 0.0, a = 0.0, b = 0.0, c = 0.0 },
//!   { x = 3983.6, y = 29988.8, z = 4.3, a = 180.0, b = 0.0, c = 0.0 },
//! ]
//! world_from_panel = { x = 1990.0, y = 15000.0, z = 1500.0, a = 180.0, b = 0.0, c = 0.0 }
//! calibration_e1_mm = 15000.0
//!
//! [layout.panel]
//! radius_mm = 2000.0
//! arc_deg = 40.0
//! length_mm = 6000.0
//! thickness_mm = 4.0
//!
//! [end_effector]
//! tool_length_mm = 600.0
//! radius_mm = 200.0
//! lasers = [[-30.0, 40.0, 0.0], [-30.0, 0.0, 40.0], [-30.0, -40.0, 0.0], [-30.0, 0.0, -40.0]]
//! "#;
//! let config = CellConfig::parse(text, Path::new("/cell/cell.toml"))?;
//! assert_eq!(config.robots.len(), 2);
//! assert!(config.robots[0].key_file.as_ref().is_some_and(|p| p.ends_with("keys/robot1.key")));
//! assert!(matches!(config.devices, DeviceBackend::Sim(_)));
//!
//! let bad = text.replace("address = 2", "address = 3");
//! let err = CellConfig::parse(&bad, Path::new("/cell/cell.toml")).unwrap_err();
//! assert!(err.to_string().starts_with("/cell/cell.toml:16: key robot[1].address: "));
//! # Ok::<(), cellconfig::ConfigError>(())
//! ```

mod error;
mod index;

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use calib::CalibError;
use calib::calfile::CalibrationFile;
use cell::layout::{CellGeometry, EndEffectorGeometry, PanelShape, RailDeviation, nominal_rail};
use comm::link::Encoding;
use comm::server::ServerConfig;
use control::{Users, UsersError};
use devices_modbus::{ModbusBackend, ModbusConfig};
use geom::frame::Kuka;
use kin::RobotModel;
use kin::chain::ChainModel;
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use proto::auth::Psk;
use proto::msg::Address;
use serde::Deserialize;
use toml::de::DeTable;

pub use error::ConfigError;
use index::{KeyIndex, join, key_near, line_of};

/// The robots' address codes a cell has: robot 1 and robot 2.
pub const ROBOTS: [Address; 2] = [1, 2];

/// The most bytes a cell config may have: a config is a few kilobytes
/// (the twin's, with comments, under 4 KiB; a per-signal Modbus map adds
/// about 80 bytes a signal).
pub const MAX_FILE_BYTES: u64 = 1024 * 1024;

/// The `[cell]` table, paths resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct CellSettings {
    /// The cell's name, for the HMI, the OPC UA server and the journal.
    pub name: String,
    /// The hole journal (SQLite; created if missing, its folder must exist).
    pub journal: PathBuf,
    /// The calibration file (`tandem calib session --out`).
    pub calibration: PathBuf,
    /// The users file (`control::Users`).
    pub users: PathBuf,
    /// Where the web HMI listens; `None`: no HMI.
    pub hmi: Option<SocketAddr>,
    /// The host names the HMI is reached by besides IP addresses and
    /// `localhost` (`hmi_hosts`, for example a reverse proxy's public name):
    /// requests for any other `Host` are refused (DNS rebinding).
    pub hmi_hosts: Vec<String>,
    /// Serve the HMI over HTTPS with the certificate in [`CellSettings::pki`]
    /// (`hmi_tls`; `hmi::tls` makes a self-signed one on first start).
    pub hmi_tls: bool,
    /// Where the OPC UA server listens; `None`: no OPC UA.
    pub opcua: Option<SocketAddr>,
    /// The certificate folder of OPC UA and of the HMI's TLS.
    pub pki: PathBuf,
}

/// The `[server]` table: the robot link's side of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerSettings {
    /// Where robots on the binary encoding connect.
    pub listen: SocketAddr,
    /// Where robots on the EKI XML encoding connect; `None`: no EKI robots.
    pub eki_listen: Option<SocketAddr>,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// Silent heartbeat periods after which a robot is lost.
    pub lost_after_beats: u32,
    /// Time allowed for a robot's handshake.
    pub handshake_timeout: Duration,
}

/// One `[[robot]]` table, paths resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotSettings {
    /// Its address code (1 or 2).
    pub address: Address,
    /// The encoding it speaks.
    pub encoding: Encoding,
    /// Its pre-shared key file (binary robots; `None` for EKI ones).
    pub key_file: Option<PathBuf>,
    /// The controller's IP. For an EKI robot the allowlist entry (required);
    /// for a binary robot, when given, the only IP it may connect from.
    pub controller: Option<IpAddr>,
    /// Its identified kinematic model file (`tandem calib robot --out`), if
    /// any; [`CellConfig::load_files`] reads it into the geometry.
    pub identified_model: Option<PathBuf>,
    /// Its RSI object (`rsi = { listen, cycle_ms }`): where the cell PC
    /// receives its RSI documents, as its `TandemRsi.xml` names the PC.
    /// With it, the robot's fine corrections at a hole (the normal
    /// correction, the tracker's) are made over RSI (the protocol's
    /// `Correct`), an EKI move when that fails; without it, EKI moves.
    pub rsi: Option<RobotRsi>,
    /// Its table's path in the file, `robot[0]` or `robot[1]`, for messages.
    pub table: String,
}

/// A robot's RSI object, as the cell PC serves it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotRsi {
    /// Where the cell PC listens for the robot's documents (`IP_NUMBER`
    /// and `PORT` of the robot's `TandemRsi.xml`; port 0: any free port,
    /// for simulated robots told the port).
    pub listen: SocketAddr,
    /// The controller's RSI cycle: 4 ms, or 12 ms for older controllers.
    pub cycle_ms: u64,
}

/// The simulated devices' settings (`[devices.sim]`, all optional).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Seed of the simulated devices' noise (default 1).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Complete every device operation in the bus cycle that starts it
    /// (default false: plausible real durations).
    #[serde(default)]
    pub instant: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings {
            seed: default_seed(),
            instant: false,
        }
    }
}

fn default_seed() -> u64 {
    1
}

/// The fieldbus backend chosen by `devices.backend`, with its table.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceBackend {
    /// Modbus TCP (`[devices.modbus]`, a `devices_modbus::ModbusConfig`).
    Modbus(ModbusConfig),
    /// EtherCAT (`[devices.ethercat]`, passed on as is: its type lives behind
    /// the `devices` crate's `ethercat` feature).
    Ethercat(toml::Table),
    /// The simulated devices in process (`[devices.sim]`, optional).
    Sim(SimSettings),
}

impl DeviceBackend {
    /// `modbus`, `ethercat` or `sim`, as in the file.
    pub fn name(&self) -> &'static str {
        match self {
            DeviceBackend::Modbus(_) => "modbus",
            DeviceBackend::Ethercat(_) => "ethercat",
            DeviceBackend::Sim(_) => "sim",
        }
    }
}

/// The `[tolerances]` table: the process limits the cell checks.
pub use cell::tolerances::Tolerances;

/// A parsed and checked cell config (see the crate docs). Paths are
/// absolute, resolved against the config file's folder.
#[derive(Debug, Clone, PartialEq)]
pub struct CellConfig {
    /// The config file, as given.
    pub path: PathBuf,
    /// The absolute folder relative paths were resolved against.
    pub dir: PathBuf,
    /// `[cell]`.
    pub cell: CellSettings,
    /// `[server]`.
    pub server: ServerSettings,
    /// The `[[robot]]` tables, robot 1 first.
    pub robots: Vec<RobotSettings>,
    /// `[devices]`: the chosen backend.
    pub devices: DeviceBackend,
    /// `[tolerances]`.
    pub tolerances: Tolerances,
    /// `[process] slave_placement`: how the slave is placed at a hole
    /// (default `referenced`).
    pub slave_placement: cell::process::SlavePlacement,
    /// `[process] tracker_guided`: whether both tools are brought onto each
    /// hole by a laser tracker on each side before clamping (default
    /// false; needs a cell with trackers).
    pub tracker_guided: bool,
    /// `[layout]` and `[end_effector]`, as a cell geometry without its
    /// calibration ([`CellConfig::geometry`] adds it).
    pub layout: CellGeometry,
    /// Line of every key path in the file.
    lines: HashMap<String, usize>,
}

/// A cell config with every file it names read and checked.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// The config.
    pub config: CellConfig,
    /// The cell server's settings: a key per binary robot, the EKI
    /// allowlist, heartbeat and handshake timing.
    pub server: ServerConfig,
    /// The users.
    pub users: Users,
    /// The calibration.
    pub calibration: CalibrationFile,
    /// The cell geometry: the config's layout with the calibration.
    pub geometry: CellGeometry,
}

impl LoadedConfig {
    /// The Modbus settings, when the backend is Modbus.
    pub fn modbus(&self) -> Option<&ModbusConfig> {
        match &self.config.devices {
            DeviceBackend::Modbus(m) => Some(m),
            _ => None,
        }
    }

    /// The tolerances.
    pub fn tolerances(&self) -> &Tolerances {
        &self.config.tolerances
    }
}

// ------------------------------------------------------------ the raw file

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    cell: RawCell,
    server: RawServer,
    #[serde(default)]
    robot: Vec<RawRobot>,
    devices: RawDevices,
    layout: RawLayout,
    end_effector: RawEndEffector,
    tolerances: RawTolerances,
    #[serde(default)]
    process: RawProcess,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    slave_placement: Option<String>,
    tracker_guided: Option<bool>,
}

/// A KUKA frame as the file writes it: `{ x, y, z, a, b, c }` (mm, degrees).
#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawFrame {
    x: f64,
    y: f64,
    z: f64,
    a: f64,
    b: f64,
    c: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayout {
    world_from_rail: Vec<RawFrame>,
    world_from_panel: RawFrame,
    calibration_e1_mm: f64,
    #[serde(default = "default_min_clearance_mm")]
    min_clearance_mm: f64,
    panel: RawPanel,
}

fn default_min_clearance_mm() -> f64 {
    50.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPanel {
    radius_mm: f64,
    arc_deg: f64,
    length_mm: f64,
    thickness_mm: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEndEffector {
    tool_length_mm: f64,
    radius_mm: f64,
    #[serde(default = "default_standoff_mm")]
    approach_standoff_mm: f64,
    lasers: Vec<[f64; 3]>,
    #[serde(default = "default_scanner_x")]
    scanner_x: [f64; 3],
    #[serde(default = "default_scanner_y")]
    scanner_y: [f64; 3],
}

fn default_standoff_mm() -> f64 {
    10.0
}
fn default_scanner_x() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}
fn default_scanner_y() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCell {
    name: String,
    journal: PathBuf,
    calibration: PathBuf,
    users: PathBuf,
    #[serde(default)]
    hmi: Option<SocketAddr>,
    #[serde(default)]
    hmi_hosts: Vec<String>,
    #[serde(default)]
    hmi_tls: bool,
    #[serde(default)]
    opcua: Option<SocketAddr>,
    #[serde(default = "default_pki")]
    pki: PathBuf,
}

fn default_pki() -> PathBuf {
    PathBuf::from("pki")
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawServer {
    listen: SocketAddr,
    #[serde(default)]
    eki_listen: Option<SocketAddr>,
    #[serde(default = "default_heartbeat_ms")]
    heartbeat_ms: u64,
    #[serde(default = "default_lost_after_beats")]
    lost_after_beats: u32,
    #[serde(default = "default_handshake_timeout_ms")]
    handshake_timeout_ms: u64,
}

fn default_heartbeat_ms() -> u64 {
    100
}
fn default_lost_after_beats() -> u32 {
    3
}
fn default_handshake_timeout_ms() -> u64 {
    2000
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
enum RawEncoding {
    #[default]
    Binary,
    Eki,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    address: Address,
    #[serde(default)]
    encoding: RawEncoding,
    #[serde(default)]
    key_file: Option<PathBuf>,
    #[serde(default)]
    controller: Option<IpAddr>,
    #[serde(default)]
    identified_model: Option<PathBuf>,
    #[serde(default)]
    rsi: Option<RawRsi>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRsi {
    listen: SocketAddr,
    #[serde(default = "default_rsi_cycle_ms")]
    cycle_ms: u64,
}

fn default_rsi_cycle_ms() -> u64 {
    4
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum RawBackend {
    Modbus,
    Ethercat,
    Sim,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDevices {
    backend: RawBackend,
    #[serde(default)]
    modbus: Option<ModbusConfig>,
    #[serde(default)]
    ethercat: Option<toml::Table>,
    #[serde(default)]
    sim: Option<SimSettings>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTolerances {
    clamp_force_n: f64,
    clamp_band_n: Vec<f64>,
    normal_limit_deg: f64,
    best_fit_limit_mm: f64,
    #[serde(default = "default_after_model_limit_mm")]
    best_fit_after_model_mm: f64,
}

fn default_after_model_limit_mm() -> f64 {
    cell::process::ReferencingLimits::default().after_model_max_mm
}

// ---------------------------------------------------------------- checking

/// The text, its key index and the file name: makes the errors.
struct Source<'a> {
    text: &'a str,
    path: &'a Path,
    index: KeyIndex,
}

/// A message on one line (parser messages may span several).
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// The field named in serde's "missing field `x`" message.
fn missing_field(message: &str) -> Option<&str> {
    let rest = message.strip_prefix("missing field `")?;
    rest.split('`').next()
}

impl Source<'_> {
    fn invalid(&self, key: &str, what: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_owned(),
            line: self.index.line(self.text, key),
            key: key.to_owned(),
            what: what.into(),
        }
    }

    /// A parse or deserialisation error, placed by its span.
    fn toml_error(&self, e: &toml::de::Error) -> ConfigError {
        let what = one_line(e.message());
        let Some(span) = e.span() else {
            let key = missing_field(&what).unwrap_or("(top level)").to_owned();
            return ConfigError::Invalid {
                path: self.path.to_owned(),
                line: 1,
                key,
                what,
            };
        };
        let (key, line) = match self.index.at(&span) {
            Some(entry) => {
                let key = match missing_field(&what) {
                    Some(field) => join(&entry.path, field),
                    None => entry.path.clone(),
                };
                let key = if key.is_empty() {
                    "(top level)".to_owned()
                } else {
                    key
                };
                (key, line_of(self.text, span.start))
            }
            None => (
                key_near(self.text, span.start),
                line_of(self.text, span.start),
            ),
        };
        ConfigError::Invalid {
            path: self.path.to_owned(),
            line,
            key,
            what,
        }
    }
}

fn positive_finite(src: &Source<'_>, key: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(src.invalid(key, format!("{v} is not a positive finite number")))
    }
}

/// A force the devices take as `f32`: positive, finite as `f32` too.
fn force(src: &Source<'_>, key: &str, v: f64) -> Result<f64, ConfigError> {
    let v = positive_finite(src, key, v)?;
    if (v as f32).is_finite() {
        Ok(v)
    } else {
        Err(src.invalid(key, format!("{v:e} N is out of range")))
    }
}

/// `p` against `dir`, made absolute; refuses an empty path.
fn resolve(src: &Source<'_>, dir: &Path, key: &str, p: &Path) -> Result<PathBuf, ConfigError> {
    if p.as_os_str().is_empty() {
        return Err(src.invalid(key, "empty path"));
    }
    let joined = dir.join(p);
    Ok(std::path::absolute(&joined).unwrap_or(joined))
}

fn check_cell(src: &Source<'_>, dir: &Path, raw: RawCell) -> Result<CellSettings, ConfigError> {
    if raw.name.trim().is_empty() {
        return Err(src.invalid("cell.name", "empty name"));
    }
    if raw.name.chars().any(char::is_control) {
        return Err(src.invalid("cell.name", "control characters in the name"));
    }
    Ok(CellSettings {
        name: raw.name,
        journal: resolve(src, dir, "cell.journal", &raw.journal)?,
        calibration: resolve(src, dir, "cell.calibration", &raw.calibration)?,
        users: resolve(src, dir, "cell.users", &raw.users)?,
        hmi_hosts: check_hosts(src, raw.hmi_hosts)?,
        hmi: raw.hmi,
        hmi_tls: raw.hmi_tls,
        opcua: raw.opcua,
        pki: resolve(src, dir, "cell.pki", &raw.pki)?,
    })
}

/// `[cell] hmi_hosts`: each a host name (letters, digits, `-` and `.`),
/// optionally with `:port`.
fn check_hosts(src: &Source, hosts: Vec<String>) -> Result<Vec<String>, ConfigError> {
    for h in &hosts {
        let (name, port) = h
            .rsplit_once(':')
            .map_or((h.as_str(), None), |(n, p)| (n, Some(p)));
        let name_ok = !name.is_empty()
            && name.len() <= 253
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.');
        let port_ok = port.is_none_or(|p| p.parse::<u16>().is_ok());
        if !name_ok || !port_ok {
            return Err(src.invalid(
                "cell.hmi_hosts",
                format!("{h:?} is not a host name with an optional :port"),
            ));
        }
    }
    Ok(hosts)
}

/// `value` within `range`, else an error naming `key` and the range.
fn within<T: PartialOrd + std::fmt::Display>(
    src: &Source<'_>,
    key: &str,
    value: T,
    range: &std::ops::RangeInclusive<T>,
    unit: &str,
) -> Result<T, ConfigError> {
    if range.contains(&value) {
        Ok(value)
    } else {
        Err(src.invalid(
            key,
            format!(
                "{value}{unit} is outside {}..={}{unit}",
                range.start(),
                range.end()
            ),
        ))
    }
}

fn check_server(src: &Source<'_>, raw: &RawServer) -> Result<ServerSettings, ConfigError> {
    use comm::server::{HANDSHAKE_TIMEOUT_MS, HEARTBEAT_MS, LOST_AFTER_BEATS};
    within(
        src,
        "server.heartbeat_ms",
        raw.heartbeat_ms,
        &HEARTBEAT_MS,
        " ms",
    )?;
    within(
        src,
        "server.lost_after_beats",
        raw.lost_after_beats,
        &LOST_AFTER_BEATS,
        "",
    )?;
    within(
        src,
        "server.handshake_timeout_ms",
        raw.handshake_timeout_ms,
        &HANDSHAKE_TIMEOUT_MS,
        " ms",
    )?;
    Ok(ServerSettings {
        listen: raw.listen,
        eki_listen: raw.eki_listen,
        heartbeat: Duration::from_millis(raw.heartbeat_ms),
        lost_after_beats: raw.lost_after_beats,
        handshake_timeout: Duration::from_millis(raw.handshake_timeout_ms),
    })
}

/// No two of the cell's listeners on one address (port 0 picks a free
/// port, so it never clashes).
fn check_listeners(
    src: &Source<'_>,
    cell: &CellSettings,
    server: &ServerSettings,
) -> Result<(), ConfigError> {
    let listeners = [
        ("server.listen", Some(server.listen)),
        ("server.eki_listen", server.eki_listen),
        ("cell.hmi", cell.hmi),
        ("cell.opcua", cell.opcua),
    ];
    for (i, (key, addr)) in listeners.iter().enumerate() {
        let Some(addr) = addr else { continue };
        if addr.port() == 0 {
            continue;
        }
        for (other, other_addr) in listeners.iter().skip(i + 1) {
            if *other_addr == Some(*addr) {
                return Err(src.invalid(other, format!("{addr} is already used by {key}")));
            }
        }
    }
    Ok(())
}

fn check_robots(
    src: &Source<'_>,
    dir: &Path,
    server: &ServerSettings,
    raw: Vec<RawRobot>,
) -> Result<Vec<RobotSettings>, ConfigError> {
    if raw.is_empty() {
        return Err(src.invalid(
            "robot",
            "no [[robot]] tables: the cell needs robots 1 and 2",
        ));
    }
    let mut robots: Vec<RobotSettings> = Vec::with_capacity(2);
    for (i, r) in raw.into_iter().enumerate() {
        let table = format!("robot[{i}]");
        let key = |k: &str| format!("{table}.{k}");
        if !ROBOTS.contains(&r.address) {
            return Err(src.invalid(
                &key("address"),
                format!(
                    "robot address {}: the cell has robots 1 and 2 only",
                    r.address
                ),
            ));
        }
        if let Some(first) = robots.iter().find(|o| o.address == r.address) {
            return Err(src.invalid(
                &key("address"),
                format!(
                    "robot {} appears twice (first at line {})",
                    r.address,
                    src.index.line(src.text, &first.table)
                ),
            ));
        }
        let key_file = match (r.encoding, &r.key_file) {
            (RawEncoding::Binary, Some(p)) => Some(resolve(src, dir, &key("key_file"), p)?),
            (RawEncoding::Binary, None) => {
                return Err(src.invalid(
                    &key("key_file"),
                    format!(
                        "missing: robot {} on the binary encoding needs its pre-shared key file",
                        r.address
                    ),
                ));
            }
            (RawEncoding::Eki, Some(_)) => {
                return Err(src.invalid(
                    &key("key_file"),
                    format!(
                        "not allowed: robot {} is on the eki encoding, which has no key; \
                         its controller IP is its credential",
                        r.address
                    ),
                ));
            }
            (RawEncoding::Eki, None) => None,
        };
        let encoding = match r.encoding {
            RawEncoding::Binary => Encoding::Binary,
            RawEncoding::Eki => {
                let Some(ip) = r.controller else {
                    return Err(src.invalid(
                        &key("controller"),
                        format!(
                            "missing: robot {} on the eki encoding is accepted only from its controller's IP",
                            r.address
                        ),
                    ));
                };
                if server.eki_listen.is_none() {
                    return Err(src.invalid(
                        &key("encoding"),
                        format!(
                            "robot {} is on the eki encoding but [server] has no eki_listen",
                            r.address
                        ),
                    ));
                }
                if let Some(other) = robots
                    .iter()
                    .find(|o| o.encoding == Encoding::Eki && o.controller == Some(ip))
                {
                    return Err(src.invalid(
                        &key("controller"),
                        format!(
                            "{ip} is already robot {}'s controller: the EKI allowlist binds one robot per IP",
                            other.address
                        ),
                    ));
                }
                Encoding::Eki
            }
        };
        let identified_model = r
            .identified_model
            .as_ref()
            .map(|p| resolve(src, dir, &key("identified_model"), p))
            .transpose()?;
        let rsi = match r.rsi {
            None => None,
            Some(RawRsi { cycle_ms, .. }) if cycle_ms != 4 && cycle_ms != 12 => {
                return Err(src.invalid(
                    &key("rsi.cycle_ms"),
                    format!("{cycle_ms} ms: an RSI cycle is 4 ms, or 12 ms on older controllers"),
                ));
            }
            Some(RawRsi { listen, cycle_ms }) => {
                if listen.port() != 0
                    && let Some(other) = robots
                        .iter()
                        .find(|o| o.rsi.is_some_and(|x| x.listen == listen))
                {
                    return Err(src.invalid(
                        &key("rsi.listen"),
                        format!(
                            "{listen} is already robot {}'s RSI address: each robot's documents need their own port",
                            other.address
                        ),
                    ));
                }
                Some(RobotRsi { listen, cycle_ms })
            }
        };
        robots.push(RobotSettings {
            address: r.address,
            encoding,
            key_file,
            controller: r.controller,
            identified_model,
            rsi,
            table,
        });
    }
    if let Some(missing) = ROBOTS
        .iter()
        .find(|a| !robots.iter().any(|r| r.address == **a))
    {
        return Err(src.invalid(
            "robot",
            format!("robot {missing} is missing: the cell needs robots 1 and 2"),
        ));
    }
    robots.sort_by_key(|r| r.address);
    Ok(robots)
}

fn check_devices(src: &Source<'_>, raw: RawDevices) -> Result<DeviceBackend, ConfigError> {
    if let Some(m) = &raw.modbus {
        if let Err(devices_modbus::ModbusError::DurationOutOfRange { what, value, range }) =
            m.check_durations()
        {
            let ms = u64::try_from(value.as_millis()).unwrap_or(u64::MAX);
            within(src, &format!("devices.modbus.{what}"), ms, &range, " ms")?;
        }
        // The register map must hold the cell's process image.
        let layout = devices::cell_layout()
            .map_err(|e| src.invalid("devices.modbus", format!("cell layout: {e}")))?
            .with_byte_order(devices::ByteOrder::Big);
        if !m.map.is_empty() {
            // The starts place the block rule's areas; with a map they would
            // be silently unused.
            if let Some(k) = ["output_start", "input_start"]
                .into_iter()
                .find(|k| src.index.get(&format!("devices.modbus.{k}")).is_some())
            {
                return Err(src.invalid(
                    &format!("devices.modbus.{k}"),
                    "not used with a [devices.modbus.map]: each signal names its address",
                ));
            }
        }
        ModbusBackend::new(&layout, m.clone()).map_err(|e| match &e {
            devices_modbus::ModbusError::Map(me) => {
                let key = match me.signal() {
                    Some(signal) => format!("devices.modbus.map.{}", index::key_text(signal)),
                    None => "devices.modbus.map".to_owned(),
                };
                src.invalid(&key, me.to_string())
            }
            _ => src.invalid("devices.modbus", e.to_string()),
        })?;
    }
    let missing = |table: &str| {
        src.invalid(
            "devices.backend",
            format!("backend \"{table}\" needs a [devices.{table}] table"),
        )
    };
    Ok(match raw.backend {
        RawBackend::Modbus => DeviceBackend::Modbus(raw.modbus.ok_or_else(|| missing("modbus"))?),
        RawBackend::Ethercat => {
            DeviceBackend::Ethercat(raw.ethercat.ok_or_else(|| missing("ethercat"))?)
        }
        RawBackend::Sim => DeviceBackend::Sim(raw.sim.unwrap_or_default()),
    })
}

fn check_tolerances(src: &Source<'_>, raw: &RawTolerances) -> Result<Tolerances, ConfigError> {
    let force_n = force(src, "tolerances.clamp_force_n", raw.clamp_force_n)?;
    let &[lo, hi] = raw.clamp_band_n.as_slice() else {
        return Err(src.invalid(
            "tolerances.clamp_band_n",
            format!(
                "must be [lower, upper], 2 numbers, not {}",
                raw.clamp_band_n.len()
            ),
        ));
    };
    let lo = force(src, "tolerances.clamp_band_n[0]", lo)?;
    let hi = force(src, "tolerances.clamp_band_n[1]", hi)?;
    if !(lo < force_n && force_n < hi) {
        return Err(src.invalid(
            "tolerances.clamp_band_n",
            format!("[{lo}, {hi}] must have lower < clamp_force_n ({force_n}) < upper"),
        ));
    }
    let normal = positive_finite(src, "tolerances.normal_limit_deg", raw.normal_limit_deg)?;
    if normal >= 90.0 {
        return Err(src.invalid(
            "tolerances.normal_limit_deg",
            format!("{normal} degrees: must be below 90"),
        ));
    }
    Ok(Tolerances {
        clamp_force_n: force_n,
        clamp_band_n: (lo, hi),
        normal_limit_deg: normal,
        best_fit_limit_mm: positive_finite(
            src,
            "tolerances.best_fit_limit_mm",
            raw.best_fit_limit_mm,
        )?,
        after_model_limit_mm: positive_finite(
            src,
            "tolerances.best_fit_after_model_mm",
            raw.best_fit_after_model_mm,
        )?,
    })
}

fn frame(src: &Source<'_>, key: &str, f: &RawFrame) -> Result<Isometry3<f64>, ConfigError> {
    let k = Kuka {
        x: f.x,
        y: f.y,
        z: f.z,
        a: f.a,
        b: f.b,
        c: f.c,
    };
    if ![k.x, k.y, k.z, k.a, k.b, k.c].iter().all(|v| v.is_finite()) {
        return Err(src.invalid(key, "every one of x, y, z, a, b, c must be finite"));
    }
    Ok(k.to_isometry())
}

fn vector(src: &Source<'_>, key: &str, v: [f64; 3]) -> Result<Vector3<f64>, ConfigError> {
    let v = Vector3::from(v);
    if !v.iter().all(|c| c.is_finite()) {
        return Err(src.invalid(key, "must be finite"));
    }
    Ok(v)
}

/// The config key of a [`GeometryError`]'s field.
fn geometry_key(field: &str) -> String {
    if field.starts_with("end_effector") {
        field.to_owned()
    } else if let Some(rest) = field.strip_prefix("station_e1_mm") {
        format!("layout.calibration_e1_mm{rest}")
    } else {
        format!("layout.{field}")
    }
}

fn check_layout(
    src: &Source<'_>,
    raw: &RawLayout,
    ee: &RawEndEffector,
) -> Result<CellGeometry, ConfigError> {
    let model = RobotModel::kr500_r2830()
        .map_err(|e| src.invalid("layout", format!("the robot model: {e}")))?;
    let [r1, r2] = raw.world_from_rail.as_slice() else {
        return Err(src.invalid(
            "layout.world_from_rail",
            format!(
                "must list 2 frames, robot 1's rail then robot 2's, not {}",
                raw.world_from_rail.len()
            ),
        ));
    };
    let world_from_rail = [
        frame(src, "layout.world_from_rail[0]", r1)?,
        frame(src, "layout.world_from_rail[1]", r2)?,
    ];
    let world_from_panel = frame(src, "layout.world_from_panel", &raw.world_from_panel)?;
    let lasers: [Point3<f64>; 4] = match ee.lasers.as_slice() {
        [a, b, c, d] => [*a, *b, *c, *d].map(|p| Point3::from(Vector3::from(p))),
        other => {
            return Err(src.invalid(
                "end_effector.lasers",
                format!(
                    "must list 4 sensor positions [x, y, z], sensors 1 to 4, not {}",
                    other.len()
                ),
            ));
        }
    };
    let unit = |key: &str, v: [f64; 3]| -> Result<Unit<Vector3<f64>>, ConfigError> {
        let v = vector(src, key, v)?;
        Unit::try_new(v, 1e-9).ok_or_else(|| src.invalid(key, "must not be the zero vector"))
    };
    let rails = [nominal_rail(&model), nominal_rail(&model)];
    let g = CellGeometry {
        world_from_rail,
        rails,
        station_e1_mm: raw.calibration_e1_mm,
        base1_from_base2: None,
        world_from_panel,
        panel: PanelShape {
            radius_mm: raw.panel.radius_mm,
            arc_deg: raw.panel.arc_deg,
            length_mm: raw.panel.length_mm,
            thickness_mm: raw.panel.thickness_mm,
        },
        end_effector: EndEffectorGeometry {
            tool_length_mm: ee.tool_length_mm,
            radius_mm: ee.radius_mm,
            approach_standoff_mm: ee.approach_standoff_mm,
            lasers_in_tool: lasers,
            scanner_axes_in_tool: [
                unit("end_effector.scanner_x", ee.scanner_x)?,
                unit("end_effector.scanner_y", ee.scanner_y)?,
            ],
        },
        min_clearance_mm: raw.min_clearance_mm,
        model,
        identified_models: [None, None],
    };
    g.validate()
        .map_err(|e| src.invalid(&geometry_key(&e.field), e.problem))?;
    Ok(g)
}

impl CellConfig {
    /// The cell geometry of this config with `calibration`: its
    /// `base1_from_base2`, and each robot's measured rail direction (in its
    /// base frame) where the calibration has one.
    ///
    /// # Errors
    /// [`ConfigError::Referenced`] naming `cell.calibration` when the
    /// calibration's frames or rail directions are unusable for this cell.
    pub fn geometry(&self, calibration: &CalibrationFile) -> Result<CellGeometry, ConfigError> {
        self.geometry_from(calibration, &self.cell.calibration)
    }

    /// As [`CellConfig::geometry`], with a calibration read from `file`
    /// (named in the messages) instead of the one `cell.calibration` names.
    ///
    /// # Errors
    /// As [`CellConfig::geometry`].
    pub fn geometry_from(
        &self,
        calibration: &CalibrationFile,
        file: &Path,
    ) -> Result<CellGeometry, ConfigError> {
        let mut g = self.layout.clone();
        let b = calibration.base1_from_base2().map_err(|e| {
            self.referenced("cell.calibration", file, format!("base1_from_base2: {e}"))
        })?;
        g.base1_from_base2 = Some(b);
        for r in &calibration.robots {
            let k = match r.id {
                1 => 0,
                2 => 1,
                _ => continue,
            };
            if let Some(d) = r.rail.as_ref().and_then(|rail| rail.direction_in_base) {
                let v = Vector3::from(d);
                let Some(u) = Unit::try_new(v, 1e-9) else {
                    return Err(self.referenced(
                        "cell.calibration",
                        file,
                        format!("robot {}: the rail direction is the zero vector", r.id),
                    ));
                };
                g.rails[k].direction_in_base = u;
                g.rails[k].measured = true;
            }
            if let Some(rail) = &r.rail {
                g.rails[k].straightness = rail
                    .straightness
                    .iter()
                    .map(|p| RailDeviation {
                        along_mm: p[0],
                        vertical_mm: p[1],
                        lateral_mm: p[2],
                    })
                    .collect();
            }
        }
        g.validate()
            .map_err(|e| self.referenced("cell.calibration", file, e.to_string()))?;
        Ok(g)
    }

    /// Parses and checks a config file's text; `path` is the file (for the
    /// messages, and its folder resolves relative paths). Reads no file.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`]: syntax, an unknown or missing key, a wrong
    /// type or a value the checks refuse.
    pub fn parse(text: &str, path: &Path) -> Result<CellConfig, ConfigError> {
        let (root, errors) = DeTable::parse_recoverable(text);
        let src = Source {
            text,
            path,
            index: KeyIndex::build(&root),
        };
        if let Some(e) = errors.first() {
            // The partial tree of a document that does not parse may place
            // keys oddly: name the key from the text around the error.
            let at = e.span().map_or(0, |s| s.start);
            return Err(ConfigError::Invalid {
                path: path.to_owned(),
                line: line_of(text, at),
                key: key_near(text, at),
                what: one_line(e.message()),
            });
        }
        let raw = RawFile::deserialize(toml::de::Deserializer::from(root))
            .map_err(|e| src.toml_error(&e))?;

        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let dir = std::path::absolute(&parent).unwrap_or(parent);
        let cell = check_cell(&src, &dir, raw.cell)?;
        let server = check_server(&src, &raw.server)?;
        check_listeners(&src, &cell, &server)?;
        let robots = check_robots(&src, &dir, &server, raw.robot)?;
        let devices = check_devices(&src, raw.devices)?;
        let tolerances = check_tolerances(&src, &raw.tolerances)?;
        let slave_placement = match raw.process.slave_placement.as_deref() {
            None => cell::process::SlavePlacement::default(),
            Some(name) => cell::process::SlavePlacement::from_name(name).ok_or_else(|| {
                src.invalid(
                    "process.slave_placement",
                    format!("{name:?} is not a placement (calibration or referenced)"),
                )
            })?,
        };
        let layout = check_layout(&src, &raw.layout, &raw.end_effector)?;
        let lines = src
            .index
            .paths()
            .map(|p| (p.to_owned(), src.index.line(text, p)))
            .collect();
        Ok(CellConfig {
            path: path.to_owned(),
            dir,
            cell,
            server,
            robots,
            devices,
            tolerances,
            slave_placement,
            tracker_guided: raw.process.tracker_guided.unwrap_or(false),
            layout,
            lines,
        })
    }

    /// Reads, parses and checks the config file at `path`, then reads and
    /// checks every file it names ([`CellConfig::load_files`]).
    ///
    /// # Errors
    /// [`ConfigError::Read`] if the file cannot be read, and those of
    /// [`CellConfig::parse`] and [`CellConfig::load_files`].
    pub fn load(path: &Path) -> Result<LoadedConfig, ConfigError> {
        let text = CellConfig::read_text(path)?;
        CellConfig::parse(&text, path)?.load_files()
    }

    /// The text of the config file at `path`, at most [`MAX_FILE_BYTES`]
    /// of UTF-8 ([`fileio::read_text`]).
    ///
    /// # Errors
    /// [`ConfigError::Read`] if it cannot be read, is too large or is not
    /// UTF-8.
    pub fn read_text(path: &Path) -> Result<String, ConfigError> {
        Ok(fileio::read_text(
            path,
            fileio::Limit::new("cell config", MAX_FILE_BYTES),
        )?)
    }

    /// The 1-based line of a key of the file (`server.listen`,
    /// `robot[1].key_file`); for a key the file does not have, the line of
    /// its nearest enclosing table that it has (1 at worst).
    pub fn line_of(&self, key: &str) -> usize {
        let mut k = key;
        loop {
            if let Some(line) = self.lines.get(k) {
                return *line;
            }
            match k.rfind(['.', '[']) {
                Some(i) => k = &k[..i],
                None => return 1,
            }
        }
    }

    /// An error about `key` of this file, for checks made when the config
    /// is put to use (a listener that cannot bind, a backend that is not
    /// built in): `FILE:LINE: key KEY: what`.
    pub fn error(&self, key: &str, what: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.clone(),
            line: self.line_of(key),
            key: key.to_owned(),
            what: what.into(),
        }
    }

    /// The settings of robot `address`, if the cell has it.
    pub fn robot(&self, address: Address) -> Option<&RobotSettings> {
        self.robots.iter().find(|r| r.address == address)
    }

    fn referenced(&self, key: &str, file: &Path, what: impl Into<String>) -> ConfigError {
        ConfigError::Referenced {
            path: self.path.clone(),
            line: self.line_of(key),
            key: key.to_owned(),
            file: file.to_owned(),
            what: what.into(),
        }
    }

    fn read_key(&self, key: &str, file: &Path) -> Result<Psk, ConfigError> {
        comm::keyfile::read_key_file(file).map_err(|e| self.referenced(key, file, e.problem()))
    }

    /// Each robot's identified kinematic model, robot 1 first, read from the
    /// file its `identified_model` key names (`None` without the key).
    ///
    /// # Errors
    /// [`ConfigError::Referenced`] naming `robot[i].identified_model` and
    /// the file when it cannot be read or is not a chain model file.
    pub fn identified_models(&self) -> Result<[Option<ChainModel>; 2], ConfigError> {
        let mut out = [None, None];
        for r in &self.robots {
            let Some(file) = &r.identified_model else {
                continue;
            };
            let key = format!("{}.identified_model", r.table);
            let limit = fileio::Limit::new("robot model", kin::model::MAX_FILE_BYTES);
            let text = fileio::read_text(file, limit)
                .map_err(|e| self.referenced(&key, file, e.problem.to_string()))?;
            let model = ChainModel::parse(&file.display().to_string(), &text).map_err(|e| {
                // The model's own message names the file first; keep the rest.
                let msg = e.to_string();
                let prefix = format!("{}: ", file.display());
                let what = msg.strip_prefix(&prefix).unwrap_or(&msg).to_owned();
                self.referenced(&key, file, what)
            })?;
            let k = if r.address == 1 { 0 } else { 1 };
            // The geometry's own check: identified for the cell's robot model.
            let mut g = self.layout.clone();
            g.identified_models[k] = Some(model.clone());
            g.validate()
                .map_err(|e| self.referenced(&key, file, e.problem))?;
            out[k] = Some(model);
        }
        Ok(out)
    }

    /// Reads and checks every file the config names: each binary robot's
    /// key file (two robots may not share a key), the users file (at least
    /// one user when an HMI or OPC UA server is configured) and the
    /// calibration; checks that the journal's folder exists. Builds the
    /// cell server's settings.
    ///
    /// # Errors
    /// [`ConfigError::Referenced`] naming the key, the file and what is wrong.
    pub fn load_files(self) -> Result<LoadedConfig, ConfigError> {
        let mut server = ServerConfig {
            heartbeat: self.server.heartbeat,
            lost_after_beats: self.server.lost_after_beats,
            handshake_timeout: self.server.handshake_timeout,
            ..ServerConfig::default()
        };
        for r in &self.robots {
            let key = format!("{}.key_file", r.table);
            match (&r.key_file, r.encoding) {
                (Some(file), _) => {
                    let psk = self.read_key(&key, file)?;
                    if let Some((other, _)) = server.keys.iter().find(|(_, k)| **k == psk) {
                        return Err(self.referenced(
                            &key,
                            file,
                            format!("the same key as robot {other}'s: give each robot its own key"),
                        ));
                    }
                    server.keys.insert(r.address, psk);
                    if let Some(ip) = r.controller {
                        server.binary_from.insert(r.address, ip);
                    }
                }
                (None, Encoding::Eki) => {
                    if let Some(ip) = r.controller {
                        server.eki_allow.insert(ip, r.address);
                    }
                }
                (None, Encoding::Binary) => {
                    // `parse` refuses a binary robot without a key file.
                    return Err(self.error(&key, "missing"));
                }
            }
        }

        let users_file = &self.cell.users;
        let users = Users::load(users_file).map_err(|e| {
            let what = match e {
                UsersError::Read(e) => e.problem.to_string(),
                UsersError::Write(e) => e.to_string(),
                UsersError::Invalid { line, what, .. } if line > 0 => {
                    format!("line {line}: {what}")
                }
                UsersError::Invalid { what, .. } => what,
                UsersError::Bad(what) => what,
            };
            self.referenced("cell.users", users_file, what)
        })?;
        if users.users().is_empty() && (self.cell.hmi.is_some() || self.cell.opcua.is_some()) {
            return Err(self.referenced(
                "cell.users",
                users_file,
                "no users, so nobody could log in to the HMI or OPC UA: add one with `tandem user add`",
            ));
        }

        let cal_file = &self.cell.calibration;
        let calibration = CalibrationFile::read(cal_file).map_err(|e| {
            let what = match e {
                CalibError::CalibrationFile { problem, .. } => problem,
                other => other.to_string(),
            };
            self.referenced("cell.calibration", cal_file, what)
        })?;

        let journal = &self.cell.journal;
        if let Some(folder) = journal.parent()
            && !folder.is_dir()
        {
            return Err(self.referenced(
                "cell.journal",
                journal,
                format!("its folder {} does not exist", folder.display()),
            ));
        }

        let mut geometry = self.geometry(&calibration)?;
        geometry.identified_models = self.identified_models()?;
        Ok(LoadedConfig {
            config: self,
            server,
            users,
            calibration,
            geometry,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn missing_field_is_found_in_serde_messages() {
        assert_eq!(missing_field("missing field `listen`"), Some("listen"));
        assert_eq!(missing_field("unknown field `x`"), None);
    }

    #[test]
    fn one_line_joins_parser_messages() {
        assert_eq!(
            one_line("invalid string\n  expected `\"`\n"),
            "invalid string; expected `\"`"
        );
    }
}
