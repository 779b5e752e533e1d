//! The cell config against the example file, every kind of mistake (each
//! error must name the file, the line and the key), the files it names, and
//! random text.
#![allow(clippy::unwrap_used)]

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use calib::calfile::{self, CalibrationFile, InstrumentRecord};
use cellconfig::{CellConfig, ConfigError, DeviceBackend, ROBOTS};
use comm::link::Encoding;
use proptest::prelude::*;

const KEY1: &str = "# twin test key, robot 1\n00112233445566778899aabbccddeeff\n0f1e2d3c4b5a69788796a5b4c3d2e1f0\n";
const KEY2: &str = "a0a1a2a3a4a5a6a7a8a9aaabacadaeafb0b1b2b3b4b5b6b7b8b9babbbcbdbebf\n";

fn example_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/cell/twin.toml")
}

fn example() -> String {
    std::fs::read_to_string(example_path()).unwrap()
}

/// The example with `old` replaced by `new` (which must be there).
fn edit(text: &str, old: &str, new: &str) -> String {
    assert!(text.contains(old), "the example has no {old:?}");
    text.replacen(old, new, 1)
}

/// 1-based line of the first line of `text` containing `needle`.
fn line_with(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .map(|i| i + 1)
        .unwrap_or_else(|| panic!("no line with {needle:?}"))
}

fn users_text() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        let hash = control::users::hash_password("twin-operator-pw").unwrap();
        format!("[[user]]\nname = \"operator\"\nrole = \"operator\"\npassword = \"{hash}\"\n")
    })
}

fn calibration() -> CalibrationFile {
    let identity = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    CalibrationFile {
        format: calfile::FORMAT.into(),
        version: calfile::VERSION,
        created: "2025-01-01T00:00:00Z".into(),
        instrument: InstrumentRecord {
            name: "twin tracker".into(),
            point_sigma_mm: 0.015,
        },
        base1_from_base2: identity,
        pair: None,
        robots: Vec::new(),
    }
}

/// A folder with the example config and every file it names.
fn cell_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    std::fs::write(p.join("cell.toml"), example()).unwrap();
    std::fs::create_dir(p.join("keys")).unwrap();
    std::fs::write(p.join("keys/robot1.key"), KEY1).unwrap();
    std::fs::write(p.join("keys/robot2.key"), KEY2).unwrap();
    std::fs::write(p.join("users.toml"), users_text()).unwrap();
    calibration().write(&p.join("calibration.json")).unwrap();
    dir
}

// ----------------------------------------------------------- the example

#[test]
fn the_example_parses() {
    let path = example_path();
    let c = CellConfig::parse(&example(), &path).unwrap();
    assert_eq!(c.cell.name, "twin cell");
    assert_eq!(c.layout.station_e1_mm, 15000.0);
    assert_eq!(c.layout.end_effector.tool_length_mm, 600.0);
    assert_eq!(c.layout.end_effector.approach_standoff_mm, 10.0);
    assert_eq!(c.layout.world_from_panel.translation.vector.y, 15000.0);
    assert!((c.layout.world_from_rail[1].translation.vector.x - 3983.59).abs() < 1e-9);
    assert_eq!(c.layout.base1_from_base2, None);
    assert!(c.dir.is_absolute());
    assert!(c.cell.journal.is_absolute() && c.cell.journal.ends_with("journal.sqlite"));
    assert!(c.cell.pki.ends_with("pki"));
    assert_eq!(c.cell.hmi, Some("127.0.0.1:8080".parse().unwrap()));
    assert_eq!(c.cell.opcua, Some("127.0.0.1:4840".parse().unwrap()));
    assert_eq!(
        c.server.listen,
        "127.0.0.1:7700".parse::<SocketAddr>().unwrap()
    );
    assert_eq!(c.server.eki_listen, None);
    assert_eq!(c.server.heartbeat, Duration::from_millis(100));
    assert_eq!(c.server.lost_after_beats, 3);
    let addresses: Vec<u16> = c.robots.iter().map(|r| r.address).collect();
    assert_eq!(addresses, ROBOTS);
    for r in &c.robots {
        assert_eq!(r.encoding, Encoding::Binary);
        assert!(
            r.key_file
                .as_ref()
                .unwrap()
                .ends_with(format!("keys/robot{}.key", r.address))
        );
        assert_eq!(r.controller, Some(IpAddr::from([127, 0, 0, 1])));
    }
    let DeviceBackend::Modbus(m) = &c.devices else {
        panic!("the example uses the Modbus backend");
    };
    assert_eq!(m.address, "127.0.0.1:1502".parse::<SocketAddr>().unwrap());
    assert_eq!(m.timeout, Duration::from_millis(100));
    assert_eq!(c.tolerances.clamp_force_n, 1000.0);
    assert_eq!(c.tolerances.clamp_band_n, (900.0, 1100.0));
    assert_eq!(c.tolerances.normal_limit_deg, 0.5);
    assert_eq!(c.tolerances.best_fit_limit_mm, 1.0);
    assert_eq!(
        c.line_of("server.listen"),
        line_with(&example(), "listen =")
    );
    assert_eq!(
        c.line_of("robot[1].nothing"),
        line_with(&example(), "address = 2") - 1
    );
}

#[test]
fn the_example_loads_with_its_files() {
    let dir = cell_dir();
    let loaded = CellConfig::load(&dir.path().join("cell.toml")).unwrap();
    let server = &loaded.server;
    assert_eq!(server.keys.len(), 2);
    assert_eq!(
        server.keys.get(&1),
        Some(&proto::auth::Psk::parse_key_file(KEY1).unwrap())
    );
    assert_eq!(
        server.keys.get(&2),
        Some(&proto::auth::Psk::parse_key_file(KEY2).unwrap())
    );
    assert!(server.eki_allow.is_empty());
    assert_eq!(server.heartbeat, Duration::from_millis(100));
    assert_eq!(server.lost_after_beats, 3);
    assert_eq!(server.handshake_timeout, Duration::from_secs(2));
    assert_eq!(
        loaded.users.verify("operator", "twin-operator-pw"),
        Some(control::Role::Operator)
    );
    assert_eq!(loaded.calibration, calibration());
    assert_eq!(loaded.modbus().unwrap().address.port(), 1502);
    assert_eq!(loaded.tolerances().clamp_band_n, (900.0, 1100.0));
    let canon = dir.path().canonicalize().unwrap();
    assert_eq!(loaded.config.dir.canonicalize().unwrap(), canon);
    assert_eq!(
        loaded.config.cell.users.canonicalize().unwrap(),
        canon.join("users.toml")
    );
}

#[test]
fn a_relative_config_path_resolves_to_absolute_paths() {
    let c = CellConfig::parse(&example(), Path::new("cell.toml")).unwrap();
    assert!(c.dir.is_absolute());
    assert_eq!(c.cell.calibration, c.dir.join("calibration.json"));
}

#[test]
fn an_eki_robot_goes_to_the_allowlist() {
    let text = edit(
        &example(),
        "# eki_listen = \"127.0.0.1:54600\"",
        "eki_listen = \"127.0.0.1:54600\"",
    );
    let text = edit(
        &text,
        "address = 2\nencoding = \"binary\"\nkey_file = \"keys/robot2.key\"\ncontroller = \"127.0.0.1\"",
        "address = 2\nencoding = \"eki\"\ncontroller = \"10.0.0.12\"",
    );
    let dir = cell_dir();
    let path = dir.path().join("cell.toml");
    std::fs::write(&path, &text).unwrap();
    let loaded = CellConfig::load(&path).unwrap();
    assert_eq!(loaded.config.robot(2).unwrap().encoding, Encoding::Eki);
    assert_eq!(loaded.config.robot(2).unwrap().key_file, None);
    assert_eq!(loaded.server.keys.len(), 1);
    assert_eq!(
        loaded.server.eki_allow.get(&IpAddr::from([10, 0, 0, 12])),
        Some(&2)
    );
}

#[test]
fn the_other_backends_parse() {
    let sim = edit(&example(), "backend = \"modbus\"", "backend = \"sim\"");
    let c = CellConfig::parse(&sim, Path::new("/c/cell.toml")).unwrap();
    assert_eq!(c.devices.name(), "sim");
    assert!(matches!(c.devices, DeviceBackend::Sim(s) if s.seed == 1 && !s.instant));

    let sim = format!("{sim}\n[devices.sim]\nseed = 9\ninstant = true\n");
    let c = CellConfig::parse(&sim, Path::new("/c/cell.toml")).unwrap();
    assert!(matches!(c.devices, DeviceBackend::Sim(s) if s.seed == 9 && s.instant));

    let ecat = edit(&example(), "backend = \"modbus\"", "backend = \"ethercat\"");
    let ecat = format!("{ecat}\n[devices.ethercat]\ninterface = \"eth1\"\ncycle_us = 1000\n");
    let c = CellConfig::parse(&ecat, Path::new("/c/cell.toml")).unwrap();
    let DeviceBackend::Ethercat(t) = &c.devices else {
        panic!("ethercat expected");
    };
    assert_eq!(t.get("interface").and_then(|v| v.as_str()), Some("eth1"));
    assert_eq!(t.get("cycle_us").and_then(|v| v.as_integer()), Some(1000));
}

#[test]
fn the_slave_placement_is_read() {
    use cell::process::SlavePlacement;
    let text = edit(
        &example(),
        "slave_placement = \"referenced\"",
        "slave_placement = \"calibration\"",
    );
    let c = CellConfig::parse(&text, Path::new("/c/cell.toml")).unwrap();
    assert_eq!(c.slave_placement, SlavePlacement::Calibration);
    let c = CellConfig::parse(&example(), Path::new("/c/cell.toml")).unwrap();
    assert_eq!(c.slave_placement, SlavePlacement::Referenced);
}

#[test]
fn each_robots_rsi_object_is_read() {
    let c = CellConfig::parse(&example(), Path::new("/c/cell.toml")).unwrap();
    for r in &c.robots {
        let rsi = r.rsi.unwrap();
        assert_eq!(
            (rsi.listen.to_string(), rsi.cycle_ms),
            ("127.0.0.1:0".into(), 4)
        );
    }
    // The cycle defaults to 4 ms; a robot without the key has no RSI.
    let text = edit(
        &example(),
        "rsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }",
        "rsi = { listen = \"0.0.0.0:59152\" }",
    );
    let text = edit(
        &text,
        "rsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }\n",
        "",
    );
    let c = CellConfig::parse(&text, Path::new("/c/cell.toml")).unwrap();
    let rsi = c.robots[0].rsi.unwrap();
    assert_eq!((rsi.listen.port(), rsi.cycle_ms), (59152, 4));
    assert_eq!(c.robots[1].rsi, None);
    // Two robots' documents on one fixed port are refused, naming the
    // second robot's key and the first robot.
    let path = Path::new("/plant/cell.toml");
    let fixed = "rsi = { listen = \"0.0.0.0:59152\", cycle_ms = 12 }";
    let text = example().replace("rsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }", fixed);
    let err = CellConfig::parse(&text, path).unwrap_err();
    assert_eq!(err.key(), Some("robot[1].rsi.listen"));
    let second = text.match_indices(fixed).nth(1).unwrap().0;
    assert_eq!(err.line(), Some(text[..second].matches('\n').count() + 1));
    assert!(
        err.to_string()
            .contains("0.0.0.0:59152 is already robot 1's RSI address"),
        "{err}"
    );
}

#[test]
fn optional_keys_take_their_defaults() {
    let text = example()
        .replace("hmi = \"127.0.0.1:8080\"\n", "")
        .replace("opcua = \"127.0.0.1:4840\"\n", "")
        .replace("pki = \"pki\"\n", "")
        .replace("approach_standoff_mm = 10.0\n", "")
        .replace("min_clearance_mm = 50.0\n", "")
        .replace("scanner_x = [0.0, 1.0, 0.0]\n", "")
        .replace("heartbeat_ms = 100\n", "")
        .replace("lost_after_beats = 3\n", "")
        .replace("encoding = \"binary\"\n", "")
        .replace("controller = \"127.0.0.1\"\n", "")
        .replace("slave_placement = \"referenced\"\n", "");
    let c = CellConfig::parse(&text, Path::new("/c/cell.toml")).unwrap();
    assert_eq!(c.slave_placement, cell::process::SlavePlacement::Referenced);
    assert_eq!((c.cell.hmi, c.cell.opcua), (None, None));
    assert_eq!(c.cell.pki, Path::new("/c/pki"));
    assert_eq!(c.server.heartbeat, Duration::from_millis(100));
    assert_eq!(c.server.lost_after_beats, 3);
    assert!(
        c.robots
            .iter()
            .all(|r| r.encoding == Encoding::Binary && r.controller.is_none())
    );
}

// ------------------------------------------------------ errors in the text

/// One mistake: the edit, the key the error must name, a needle on the line
/// it must name, and a fragment of its message.
struct Case {
    old: &'static str,
    new: &'static str,
    key: &'static str,
    line_needle: &'static str,
    says: &'static str,
}

const CASES: &[Case] = &[
    Case {
        old: "name = \"twin cell\"",
        new: "name = \"twin cell",
        key: "cell.name",
        line_needle: "name = \"twin cell",
        says: "",
    },
    Case {
        old: "\n[server]\n",
        new: "\n[server]\nthis is not toml\n",
        key: "server",
        line_needle: "this is not toml",
        says: "",
    },
    Case {
        old: "\n[server]",
        new: "\n[server",
        key: "server",
        line_needle: "[server\nlisten",
        says: "",
    },
    Case {
        old: "heartbeat_ms = 100",
        new: "heartbeat_ms = 100\nheartbeat_ms = 200",
        key: "server.heartbeat_ms",
        line_needle: "heartbeat_ms = 200",
        says: "",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = 3\nbogus = 1",
        key: "server.bogus",
        line_needle: "bogus",
        says: "unknown field `bogus`",
    },
    Case {
        old: "\n[devices]\n",
        new: "\n[extra]\nx = 1\n\n[devices]\n",
        key: "extra",
        line_needle: "[extra]",
        says: "unknown field `extra`",
    },
    Case {
        old: "listen = \"127.0.0.1:7700\"",
        new: "",
        key: "server.listen",
        line_needle: "[server]",
        says: "missing field `listen`",
    },
    Case {
        old: "clamp_force_n = 1000.0",
        new: "",
        key: "tolerances.clamp_force_n",
        line_needle: "[tolerances]",
        says: "missing field `clamp_force_n`",
    },
    Case {
        old: "heartbeat_ms = 100",
        new: "heartbeat_ms = \"fast\"",
        key: "server.heartbeat_ms",
        line_needle: "heartbeat_ms",
        says: "",
    },
    Case {
        old: "listen = \"127.0.0.1:7700\"",
        new: "listen = \"localhost:seven\"",
        key: "server.listen",
        line_needle: "listen =",
        says: "",
    },
    Case {
        old: "hmi = \"127.0.0.1:8080\"",
        new: "hmi = \"127.0.0.1\"",
        key: "cell.hmi",
        line_needle: "hmi =",
        says: "",
    },
    Case {
        old: "controller = \"127.0.0.1\"",
        new: "controller = \"127.0.0.300\"",
        key: "robot[0].controller",
        line_needle: "127.0.0.300",
        says: "",
    },
    Case {
        old: "heartbeat_ms = 100",
        new: "heartbeat_ms = 0",
        key: "server.heartbeat_ms",
        line_needle: "heartbeat_ms",
        says: "0 ms is outside 5..=10000 ms",
    },
    Case {
        // Shorter than the robot's own clamp: it could never keep up.
        old: "heartbeat_ms = 100",
        new: "heartbeat_ms = 1",
        key: "server.heartbeat_ms",
        line_needle: "heartbeat_ms",
        says: "1 ms is outside 5..=10000 ms",
    },
    Case {
        old: "heartbeat_ms = 100",
        new: "heartbeat_ms = 9223372036854775807",
        key: "server.heartbeat_ms",
        line_needle: "heartbeat_ms",
        says: "9223372036854775807 ms is outside 5..=10000 ms",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = 0",
        key: "server.lost_after_beats",
        line_needle: "lost_after_beats",
        says: "0 is outside 1..=100",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = 4294967295",
        key: "server.lost_after_beats",
        line_needle: "lost_after_beats",
        says: "4294967295 is outside 1..=100",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = 3\nhandshake_timeout_ms = 18446744073709551615",
        key: "server.handshake_timeout_ms",
        line_needle: "handshake_timeout_ms",
        says: "18446744073709551615 ms is outside 100..=60000 ms",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = 3\nhandshake_timeout_ms = 10",
        key: "server.handshake_timeout_ms",
        line_needle: "handshake_timeout_ms",
        says: "10 ms is outside 100..=60000 ms",
    },
    Case {
        old: "timeout = 100",
        new: "timeout = 18446744073709551615",
        key: "devices.modbus.timeout",
        line_needle: "timeout = 1844",
        says: "18446744073709551615 ms is outside 10..=10000 ms",
    },
    Case {
        old: "stale_after = 500",
        new: "stale_after = 1",
        key: "devices.modbus.stale_after",
        line_needle: "stale_after",
        says: "1 ms is outside 10..=10000 ms",
    },
    Case {
        old: "reconnect_every = 250",
        new: "reconnect_every = 0",
        key: "devices.modbus.reconnect_every",
        line_needle: "reconnect_every",
        says: "0 ms is outside 10..=60000 ms",
    },
    Case {
        old: "lost_after_beats = 3",
        new: "lost_after_beats = -3",
        key: "server.lost_after_beats",
        line_needle: "lost_after_beats",
        says: "",
    },
    Case {
        old: "address = 2",
        new: "address = 3",
        key: "robot[1].address",
        line_needle: "address = 3",
        says: "robots 1 and 2 only",
    },
    Case {
        old: "address = 2",
        new: "address = 1 # again",
        key: "robot[1].address",
        line_needle: "# again",
        says: "robot 1 appears twice",
    },
    Case {
        old: "[[robot]]\naddress = 2\nencoding = \"binary\"\nkey_file = \"keys/robot2.key\"\ncontroller = \"127.0.0.1\"\nrsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }\n",
        new: "",
        key: "robot",
        line_needle: "[[robot]]",
        says: "robot 2 is missing",
    },
    Case {
        old: "address = 2\nencoding = \"binary\"\nkey_file = \"keys/robot2.key\"",
        new: "address = 2\nencoding = \"binary\"",
        key: "robot[1].key_file",
        line_needle: "[[robot]]\naddress = 2",
        says: "needs its pre-shared key file",
    },
    Case {
        old: "address = 2\nencoding = \"binary\"",
        new: "address = 2\nencoding = \"eki\"",
        key: "robot[1].key_file",
        line_needle: "key_file = \"keys/robot2.key\"",
        says: "not allowed",
    },
    Case {
        old: "address = 2\nencoding = \"binary\"\nkey_file = \"keys/robot2.key\"\ncontroller = \"127.0.0.1\"",
        new: "address = 2\nencoding = \"eki\"",
        key: "robot[1].controller",
        line_needle: "[[robot]]\naddress = 2",
        says: "controller's IP",
    },
    Case {
        old: "address = 2\nencoding = \"binary\"\nkey_file = \"keys/robot2.key\"",
        new: "address = 2\nencoding = \"eki\"",
        key: "robot[1].encoding",
        line_needle: "encoding = \"eki\"",
        says: "no eki_listen",
    },
    Case {
        old: "address = 2\nencoding = \"binary\"",
        new: "address = 2\nencoding = \"serial\"",
        key: "robot[1].encoding",
        line_needle: "serial",
        says: "unknown variant `serial`",
    },
    Case {
        old: "address = 1\nencoding = \"binary\"",
        new: "address = 1\nencoding = \"binary\"\nport = 7",
        key: "robot[0].port",
        line_needle: "port = 7",
        says: "unknown field `port`",
    },
    Case {
        old: "clamp_band_n = [900.0, 1100.0]",
        new: "clamp_band_n = [1000.0, 1100.0]",
        key: "tolerances.clamp_band_n",
        line_needle: "clamp_band_n",
        says: "lower < clamp_force_n",
    },
    Case {
        old: "clamp_band_n = [900.0, 1100.0]",
        new: "clamp_band_n = [900.0, 950.0]",
        key: "tolerances.clamp_band_n",
        line_needle: "clamp_band_n",
        says: "< upper",
    },
    Case {
        old: "clamp_band_n = [900.0, 1100.0]",
        new: "clamp_band_n = [\n  900.0,\n  -1100.0,\n]",
        key: "tolerances.clamp_band_n[1]",
        line_needle: "-1100.0",
        says: "positive finite",
    },
    Case {
        old: "clamp_band_n = [900.0, 1100.0]",
        new: "clamp_band_n = [900.0, 1000.0, 1100.0]",
        key: "tolerances.clamp_band_n",
        line_needle: "clamp_band_n",
        says: "2 numbers, not 3",
    },
    Case {
        old: "clamp_force_n = 1000.0",
        new: "clamp_force_n = 1e300",
        key: "tolerances.clamp_force_n",
        line_needle: "clamp_force_n",
        says: "1e300 N is out of range",
    },
    Case {
        old: "normal_limit_deg = 0.5",
        new: "normal_limit_deg = nan",
        key: "tolerances.normal_limit_deg",
        line_needle: "normal_limit_deg",
        says: "positive finite",
    },
    Case {
        old: "normal_limit_deg = 0.5",
        new: "normal_limit_deg = 90",
        key: "tolerances.normal_limit_deg",
        line_needle: "normal_limit_deg",
        says: "below 90",
    },
    Case {
        old: "best_fit_limit_mm = 1.0",
        new: "best_fit_limit_mm = 0.0",
        key: "tolerances.best_fit_limit_mm",
        line_needle: "best_fit_limit_mm",
        says: "positive finite",
    },
    Case {
        old: "tool_length_mm = 600.0",
        new: "tool_length_mm = inf",
        key: "end_effector.tool_length_mm",
        line_needle: "tool_length_mm",
        says: "positive and finite",
    },
    Case {
        old: "calibration_e1_mm = 15000.0",
        new: "calibration_e1_mm = 40000.0",
        key: "layout.calibration_e1_mm",
        line_needle: "calibration_e1_mm",
        says: "outside the rail's travel",
    },
    Case {
        old: "world_from_rail = [\n",
        new: "world_from_rail = [\n  { x = 0.0, y = 0.0, z = 0.0, a = 0.0, b = 0.0, c = 0.0 },\n",
        key: "layout.world_from_rail",
        line_needle: "world_from_rail =",
        says: "must list 2 frames",
    },
    Case {
        old: "z = 1500.0, a = 180.0",
        new: "z = 1500.0, a = nan",
        key: "layout.world_from_panel",
        line_needle: "world_from_panel =",
        says: "must be finite",
    },
    Case {
        old: "z = 1500.0, a = 180.0, b = 0.0, c = 0.0 }",
        new: "z = 1500.0, a = 180.0, b = 0.0, c = 0.0, d = 1.0 }",
        key: "layout.world_from_panel.d",
        line_needle: "world_from_panel =",
        says: "unknown field `d`",
    },
    Case {
        old: "[-30.0, 0.0, 40.0], [-30.0, -40.0, 0.0], [-30.0, 0.0, -40.0]]",
        new: "[-30.0, 20.0, 0.0], [-30.0, -40.0, 0.0], [-30.0, 0.0, 0.0]]",
        key: "end_effector.lasers",
        line_needle: "lasers =",
        says: "collinear",
    },
    Case {
        old: "lasers = [[-30.0, 40.0, 0.0], ",
        new: "lasers = [",
        key: "end_effector.lasers",
        line_needle: "lasers =",
        says: "must list 4 sensor positions",
    },
    Case {
        old: "scanner_y = [0.0, 0.0, 1.0]",
        new: "scanner_y = [0.0, 1.0, 0.0]",
        key: "end_effector.scanner_axes",
        line_needle: "[end_effector]",
        says: "perpendicular",
    },
    Case {
        old: "radius_mm = 2000.0",
        new: "radius_mm = -2000.0",
        key: "layout.panel.radius_mm",
        line_needle: "radius_mm = -2000.0",
        says: "positive and finite",
    },
    Case {
        old: "backend = \"modbus\"",
        new: "backend = \"profibus\"",
        key: "devices.backend",
        line_needle: "backend",
        says: "unknown variant `profibus`",
    },
    Case {
        old: "backend = \"modbus\"",
        new: "backend = \"ethercat\"",
        key: "devices.backend",
        line_needle: "backend",
        says: "needs a [devices.ethercat] table",
    },
    Case {
        old: "timeout = 100",
        new: "timeout_ms = 100",
        key: "devices.modbus.timeout_ms",
        line_needle: "timeout_ms",
        says: "unknown field `timeout_ms`",
    },
    Case {
        old: "timeout = 100",
        new: "timeout = 0",
        key: "devices.modbus.timeout",
        line_needle: "timeout = 0",
        says: "0 ms is outside 10..=10000 ms",
    },
    Case {
        old: "address = \"127.0.0.1:1502\"",
        new: "address = \"127.0.0.1:99999\"",
        key: "devices.modbus.address",
        line_needle: "99999",
        says: "",
    },
    Case {
        old: "input_start = 0",
        new: "input_start = 65500",
        key: "devices.modbus",
        line_needle: "[devices.modbus]",
        says: "past register 65535",
    },
    Case {
        old: "unit = 1",
        new: "unit = 256",
        key: "devices.modbus.unit",
        line_needle: "unit = 256",
        says: "",
    },
    Case {
        old: "opcua = \"127.0.0.1:4840\"",
        new: "opcua = \"127.0.0.1:7700\"",
        key: "cell.opcua",
        line_needle: "opcua =",
        says: "already used by server.listen",
    },
    Case {
        old: "journal = \"journal.sqlite\"",
        new: "journal = \"\"",
        key: "cell.journal",
        line_needle: "journal =",
        says: "empty path",
    },
    Case {
        old: "name = \"twin cell\"",
        new: "name = \"  \"",
        key: "cell.name",
        line_needle: "name =",
        says: "empty name",
    },
    Case {
        old: "pki = \"pki\"",
        new: "pki = \"pki\"\nlayout = \"twin\"",
        key: "cell.layout",
        line_needle: "layout =",
        says: "unknown field `layout`",
    },
    Case {
        old: "slave_placement = \"referenced\"",
        new: "slave_placement = \"master\"",
        key: "process.slave_placement",
        line_needle: "slave_placement =",
        says: "not a placement (calibration or referenced)",
    },
    Case {
        old: "rsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }",
        new: "rsi = { listen = \"127.0.0.1:0\", cycle_ms = 5 }",
        key: "robot[0].rsi.cycle_ms",
        line_needle: "cycle_ms = 5",
        says: "5 ms: an RSI cycle is 4 ms, or 12 ms on older controllers",
    },
    Case {
        old: "rsi = { listen = \"127.0.0.1:0\", cycle_ms = 4 }",
        new: "rsi = { listen = \"the cell PC\", cycle_ms = 4 }",
        key: "robot[0].rsi.listen",
        line_needle: "the cell PC",
        says: "",
    },
    Case {
        old: "\n[cell]\n",
        new: "\n[cell]\n[cell] # again\n",
        key: "cell",
        line_needle: "# again",
        says: "",
    },
];

fn check_case(case: &Case) {
    let path = Path::new("/plant/cell.toml");
    let text = edit(&example(), case.old, case.new);
    let err = CellConfig::parse(&text, path).expect_err(case.new);
    // A needle spanning lines names its first line.
    let first = case.line_needle.split('\n').next().unwrap();
    let line = if case.line_needle.contains('\n') {
        let at = text.find(case.line_needle).unwrap();
        text[..at].matches('\n').count() + 1
    } else {
        line_with(&text, first)
    };
    let shown = err.to_string();
    let head = format!("/plant/cell.toml:{line}: key {}: ", case.key);
    assert!(
        shown.starts_with(&head),
        "edit {:?} -> {:?}\n  got  {shown}\n  want {head}...",
        case.old,
        case.new
    );
    assert!(
        shown.contains(case.says),
        "{shown} does not say {:?}",
        case.says
    );
    assert!(!shown.contains('\n'), "one line: {shown:?}");
    assert_eq!(err.path(), path);
    assert_eq!(err.line(), Some(line));
    assert_eq!(err.key(), Some(case.key));
}

#[test]
fn every_mistake_names_file_line_and_key() {
    for case in CASES {
        check_case(case);
    }
}

#[test]
fn a_missing_section_names_it() {
    let path = Path::new("/plant/cell.toml");
    let start = example().find("[tolerances]").unwrap();
    let text = &example()[..start];
    let err = CellConfig::parse(text, path).unwrap_err();
    assert_eq!(err.key(), Some("tolerances"));
    assert_eq!(err.line(), Some(1));
    assert!(
        err.to_string()
            .starts_with("/plant/cell.toml:1: key tolerances: missing field")
    );

    let ex = example();
    let no_robots = format!(
        "{}{}",
        &ex[..ex.find("[[robot]]").unwrap()],
        &ex[ex.find("[devices]").unwrap()..]
    );
    let err = CellConfig::parse(&no_robots, path).unwrap_err();
    assert_eq!(err.key(), Some("robot"));
    assert!(err.to_string().contains("no [[robot]] tables"), "{err}");
}

#[test]
fn the_lead_can_report_on_keys_of_a_parsed_config() {
    let c = CellConfig::parse(&example(), Path::new("/plant/cell.toml")).unwrap();
    let e = c.error("server.listen", "cannot bind: address in use");
    assert_eq!(
        e.to_string(),
        format!(
            "/plant/cell.toml:{}: key server.listen: cannot bind: address in use",
            line_with(&example(), "listen =")
        )
    );
}

// --------------------------------------------------- errors in named files

fn load_err(dir: &Path) -> ConfigError {
    CellConfig::load(&dir.join("cell.toml")).unwrap_err()
}

/// The error names the config, the key's line, the key and the file.
fn assert_referenced(
    err: &ConfigError,
    dir: &Path,
    key: &str,
    needle: &str,
    file: &str,
    says: &str,
) {
    let text = example();
    let shown = err.to_string();
    let config = dir.join("cell.toml");
    let head = format!(
        "{}:{}: key {key}: ",
        config.display(),
        line_with(&text, needle)
    );
    assert!(shown.starts_with(&head), "got {shown}\nwant {head}...");
    let ConfigError::Referenced { file: named, .. } = err else {
        panic!("a referenced-file error expected, got {err:?}");
    };
    assert!(named.ends_with(file), "{named:?}");
    assert!(shown.contains(&format!("{}: ", named.display())), "{shown}");
    assert!(shown.contains(says), "{shown} does not say {says:?}");
}

#[test]
fn a_missing_key_file_is_named() {
    let dir = cell_dir();
    std::fs::remove_file(dir.path().join("keys/robot2.key")).unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "robot[1].key_file",
        "key_file = \"keys/robot2.key\"",
        "keys/robot2.key",
        "cannot read",
    );
}

/// Every file the config names, pointed at a device that never ends: each
/// is refused at its limit, naming the key and the file, in bounded time.
#[cfg(unix)]
#[test]
fn named_files_without_end_are_refused_at_their_limits() {
    let cases = [
        (
            "key_file = \"keys/robot2.key\"",
            "robot[1].key_file",
            4096,
            "key file",
        ),
        (
            "users = \"users.toml\"",
            "cell.users",
            1024 * 1024,
            "users file",
        ),
        (
            "calibration = \"calibration.json\"",
            "cell.calibration",
            calib::calfile::MAX_FILE_BYTES,
            "calibration file",
        ),
    ];
    for (needle, key, limit, kind) in cases {
        let dir = cell_dir();
        let (name, _) = needle.split_once(" = ").unwrap();
        let text = example().replace(needle, &format!("{name} = \"/dev/zero\""));
        std::fs::write(dir.path().join("cell.toml"), &text).unwrap();
        let started = std::time::Instant::now();
        let err = load_err(dir.path());
        assert!(started.elapsed() < Duration::from_secs(20), "{key}");
        assert_eq!(err.key(), Some(key));
        assert!(
            err.to_string().ends_with(&format!(
                "/dev/zero: larger than {limit} bytes, the most a {kind} may have"
            )),
            "{err}"
        );
    }
    // The robot model, which the example does not name.
    let dir = cell_dir();
    let text = example().replace(
        "key_file = \"keys/robot1.key\"",
        "key_file = \"keys/robot1.key\"\nidentified_model = \"/dev/zero\"",
    );
    std::fs::write(dir.path().join("cell.toml"), &text).unwrap();
    let err = load_err(dir.path());
    assert_eq!(err.key(), Some("robot[0].identified_model"));
    assert!(
        err.to_string().contains("the most a robot model may have"),
        "{err}"
    );
    // And the config itself.
    let err = CellConfig::load(Path::new("/dev/zero")).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "/dev/zero: larger than {} bytes, the most a cell config may have",
            cellconfig::MAX_FILE_BYTES
        )
    );
}

#[test]
fn a_bad_key_file_is_named_with_its_own_line() {
    let dir = cell_dir();
    std::fs::write(dir.path().join("keys/robot1.key"), "# key\n0011zz\n").unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "robot[0].key_file",
        "key_file = \"keys/robot1.key\"",
        "keys/robot1.key",
        "key file line 2, column 5: not a hex digit",
    );
    std::fs::write(dir.path().join("keys/robot1.key"), "00112233\n").unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "robot[0].key_file",
        "key_file = \"keys/robot1.key\"",
        "keys/robot1.key",
        "too short",
    );
}

#[test]
fn two_robots_may_not_share_a_key() {
    let dir = cell_dir();
    std::fs::write(dir.path().join("keys/robot2.key"), KEY1).unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "robot[1].key_file",
        "key_file = \"keys/robot2.key\"",
        "keys/robot2.key",
        "same key as robot 1",
    );
}

#[test]
fn a_bad_users_file_is_named() {
    let dir = cell_dir();
    std::fs::write(
        dir.path().join("users.toml"),
        "[[user]]\nname = \"ana\"\nrole = \"admin\"\npassword = \"x\"\n",
    )
    .unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "cell.users",
        "users =",
        "users.toml",
        "line 3",
    );

    std::fs::write(dir.path().join("users.toml"), "").unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "cell.users",
        "users =",
        "users.toml",
        "no users",
    );

    std::fs::remove_file(dir.path().join("users.toml")).unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "cell.users",
        "users =",
        "users.toml",
        "cannot read",
    );
}

#[test]
fn a_bad_calibration_is_named() {
    let dir = cell_dir();
    std::fs::write(
        dir.path().join("calibration.json"),
        "{\"format\": \"other\"}",
    )
    .unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "cell.calibration",
        "calibration =",
        "calibration.json",
        "format is \"other\"",
    );
    std::fs::remove_file(dir.path().join("calibration.json")).unwrap();
    let err = load_err(dir.path());
    assert_referenced(
        &err,
        dir.path(),
        "cell.calibration",
        "calibration =",
        "calibration.json",
        "cannot read",
    );
}

#[test]
fn the_journal_folder_must_exist() {
    let dir = cell_dir();
    let text = edit(
        &example(),
        "journal = \"journal.sqlite\"",
        "journal = \"nowhere/journal.sqlite\"",
    );
    std::fs::write(dir.path().join("cell.toml"), &text).unwrap();
    let err = load_err(dir.path());
    let shown = err.to_string();
    assert!(
        shown.contains(&format!(
            ":{}: key cell.journal: ",
            line_with(&text, "journal =")
        )),
        "{shown}"
    );
    assert!(shown.contains("does not exist"), "{shown}");
}

#[test]
fn an_unreadable_config_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absent.toml");
    let err = CellConfig::load(&path).unwrap_err();
    assert!(matches!(err, ConfigError::Read { .. }));
    assert!(
        err.to_string()
            .starts_with(&format!("{}: cannot read: ", path.display()))
    );
}

// ------------------------------------------------------------ random text

#[test]
fn deep_nesting_is_an_error_not_a_crash() {
    for open in ["[", "{a="] {
        let text = format!("[cell]\nname = {}", open.repeat(100_000));
        let err = CellConfig::parse(&text, Path::new("deep.toml")).unwrap_err();
        assert!(
            err.to_string().starts_with("deep.toml:2: key cell.name: "),
            "{err}"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn parse_never_panics_on_random_text(text in "\\PC{0,400}") {
        if let Err(e) = CellConfig::parse(&text, Path::new("r.toml")) {
            let line = e.line().unwrap();
            prop_assert!(line >= 1 && line <= text.lines().count().max(1) + 1);
            let head = format!("r.toml:{line}: key ");
            prop_assert!(e.to_string().starts_with(&head));
        }
    }

    #[test]
    fn parse_never_panics_on_damaged_examples(
        cuts in proptest::collection::vec((any::<prop::sample::Index>(), 0usize..40, "[\\[\\]=\"\n#.a-z0-9 ]{0,6}"), 1..4)
    ) {
        let mut text = example();
        for (at, len, insert) in cuts {
            let mut start = at.index(text.len() + 1);
            while !text.is_char_boundary(start) {
                start -= 1;
            }
            let mut end = (start + len).min(text.len());
            while !text.is_char_boundary(end) {
                end -= 1;
            }
            text.replace_range(start..end, &insert);
        }
        if let Err(e) = CellConfig::parse(&text, Path::new("d.toml")) {
            let line = e.line().unwrap();
            prop_assert!(line >= 1 && line <= text.lines().count().max(1) + 1);
            prop_assert!(!e.key().unwrap().is_empty());
        }
    }
}

/// The example with its block starts removed and a `[devices.modbus.map]`
/// giving every signal of the cell a place ([`devices_modbus::map::packed`]),
/// the first foot's setpoint as `i16` tenths of a newton.
fn example_with_map() -> String {
    let layout = devices::cell_layout().unwrap();
    let mut text = edit(
        &edit(&example(), "output_start = 0\n", ""),
        "input_start = 0\n",
        "",
    );
    let mut map = devices_modbus::map::packed(&layout);
    let force = map.get_mut("foot1.force_set_n").unwrap();
    force.raw = Some(devices_modbus::map::RawType::I16);
    force.scale = 0.1;
    force.unit = Some("N".to_owned());
    text.push('\n');
    text.push_str(&devices_modbus::map::toml(&map));
    text
}

#[test]
fn a_per_signal_modbus_map_parses_and_its_mistakes_are_placed() {
    use devices_modbus::RegisterTable;
    use devices_modbus::map::RawType;

    let path = Path::new("/plant/cell.toml");
    let text = example_with_map();
    let config = CellConfig::parse(&text, path).unwrap();
    let DeviceBackend::Modbus(modbus) = &config.devices else {
        panic!("the example's backend is modbus");
    };
    let force = &modbus.map["foot1.force_set_n"];
    assert_eq!(force.table, RegisterTable::Holding);
    assert_eq!((force.raw, force.scale), (Some(RawType::I16), 0.1));
    assert_eq!(force.unit.as_deref(), Some("N"));
    assert_eq!(modbus.map["foot1.clamp"].table, RegisterTable::Coil);

    let placed = |text: &str, key: &str, needle: &str, says: &str| {
        let err = CellConfig::parse(text, path).unwrap_err();
        let shown = err.to_string();
        // The line that starts with the needle (comments may mention it).
        let line = text
            .lines()
            .position(|l| l.starts_with(needle))
            .map(|i| i + 1)
            .unwrap_or_else(|| panic!("no line starts with {needle:?}"));
        let head = format!("/plant/cell.toml:{line}: key {key}: ");
        assert!(shown.starts_with(&head), "got  {shown}\nwant {head}...");
        assert!(shown.contains(says), "{shown} does not say {says:?}");
    };
    // A numeric signal on a coil: placed at its own entry.
    let coil = edit(
        &text,
        "\"foot1.force_set_n\" = { table = \"holding\"",
        "\"foot1.force_set_n\" = { table = \"coil\"",
    );
    placed(
        &coil,
        "devices.modbus.map.\"foot1.force_set_n\"",
        "\"foot1.force_set_n\" =",
        "holds single bits",
    );
    // A signal left out: placed at the map's header.
    let line = text
        .lines()
        .find(|l| l.starts_with("\"feeder.remaining\""))
        .unwrap()
        .to_owned();
    let missing = edit(&text, &format!("{line}\n"), "");
    placed(
        &missing,
        "devices.modbus.map",
        "[devices.modbus.map]",
        "not mapped: feeder.remaining",
    );
    // An unknown key of an entry.
    let typo = edit(&text, "scale = 0.1", "scael = 0.1");
    placed(
        &typo,
        "devices.modbus.map.\"foot1.force_set_n\".scael",
        "\"foot1.force_set_n\"",
        "unknown field `scael`",
    );
    // A start beside a map would go unused.
    let start = edit(
        &text,
        "[devices.modbus]\n",
        "[devices.modbus]\noutput_start = 10\n",
    );
    placed(
        &start,
        "devices.modbus.output_start",
        "output_start = 10",
        "not used with a [devices.modbus.map]",
    );
}

// ------------------------------------------------ identified robot models

/// The example with robot 2's identified model named, and that model file.
fn identified_dir(model: &str) -> tempfile::TempDir {
    let dir = cell_dir();
    let text = edit(
        &example(),
        "key_file = \"keys/robot2.key\"\n",
        "key_file = \"keys/robot2.key\"\nidentified_model = \"robot2.json\"\n",
    );
    std::fs::write(dir.path().join("cell.toml"), text).unwrap();
    std::fs::write(dir.path().join("robot2.json"), model).unwrap();
    dir
}

fn perturbed_chain() -> kin::chain::ChainModel {
    let mut c = kin::chain::ChainModel::from_nominal(&kin::RobotModel::kr500_r2830().unwrap());
    c.joints[2].zero_deg += 0.02;
    c.joints[1].frame.rotation_deg[0] += 0.01;
    c
}

#[test]
fn an_identified_model_is_read_into_the_geometry() {
    let chain = perturbed_chain();
    let dir = identified_dir(&chain.to_json());
    let loaded = CellConfig::load(&dir.path().join("cell.toml")).unwrap();
    assert_eq!(loaded.geometry.identified_models[0], None);
    assert_eq!(loaded.geometry.identified_models[1], Some(chain));
    assert!(
        loaded.config.robots[1]
            .identified_model
            .as_ref()
            .is_some_and(|p| p.ends_with("robot2.json"))
    );
}

#[test]
fn a_bad_identified_model_is_named_with_its_key_and_field() {
    let chain = perturbed_chain();
    let mut v: serde_json::Value = serde_json::from_str(&chain.to_json()).unwrap();
    v["joints"][2]["zero_deg"] = serde_json::json!("zero");
    let dir = identified_dir(&v.to_string());
    let shown = load_err(dir.path()).to_string();
    assert!(shown.contains("key robot[1].identified_model: "), "{shown}");
    assert!(shown.contains("robot2.json: "), "{shown}");

    let mut v: serde_json::Value = serde_json::from_str(&chain.to_json()).unwrap();
    v["joints"][2]["zero_deg"] = serde_json::json!(1000.0);
    let dir = identified_dir(&v.to_string());
    let shown = load_err(dir.path()).to_string();
    assert!(shown.contains("key robot[1].identified_model: "), "{shown}");
    assert!(shown.contains("joints[2].zero_deg: must be"), "{shown}");

    // Identified for another robot.
    let mut other = chain.clone();
    other.nominal.opw_mm.c2 += 100.0;
    other.nominal.name = "a longer arm".into();
    let dir = identified_dir(&other.to_json());
    let shown = load_err(dir.path()).to_string();
    assert!(shown.contains("key robot[1].identified_model: "), "{shown}");
    assert!(
        shown.contains("(a longer arm) is not the cell's"),
        "{shown}"
    );

    let dir = identified_dir("");
    std::fs::remove_file(dir.path().join("robot2.json")).unwrap();
    let shown = load_err(dir.path()).to_string();
    assert!(
        shown.contains("key robot[1].identified_model: ") && shown.contains("cannot read"),
        "{shown}"
    );
}

#[test]
fn tracker_guidance_is_read_and_off_by_default() {
    let c = CellConfig::parse(&example(), Path::new("/c/cell.toml")).unwrap();
    assert!(!c.tracker_guided);
    let text = edit(
        &example(),
        "slave_placement = \"referenced\"",
        "slave_placement = \"referenced\"\ntracker_guided = true",
    );
    let c = CellConfig::parse(&text, Path::new("/c/cell.toml")).unwrap();
    assert!(c.tracker_guided);
    let text = edit(
        &example(),
        "slave_placement = \"referenced\"",
        "slave_placement = \"referenced\"\ntracker_guided = \"yes\"",
    );
    let err = CellConfig::parse(&text, Path::new("/c/cell.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("tracker_guided"), "{err}");
}

#[test]
fn hmi_host_names_are_read_and_bad_ones_named() {
    let c = CellConfig::parse(&example(), Path::new("/c/cell.toml")).unwrap();
    assert!(c.cell.hmi_hosts.is_empty());
    let text = edit(
        &example(),
        "pki = \"pki\"",
        "pki = \"pki\"\nhmi_hosts = [\"cell7.plant.example\", \"cell7:8443\"]",
    );
    let c = CellConfig::parse(&text, Path::new("/c/cell.toml")).unwrap();
    assert_eq!(c.cell.hmi_hosts, ["cell7.plant.example", "cell7:8443"]);
    let text = edit(
        &example(),
        "pki = \"pki\"",
        "pki = \"pki\"\nhmi_hosts = [\"evil.example/x\"]",
    );
    let err = CellConfig::parse(&text, Path::new("/c/cell.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("hmi_hosts") && err.contains("evil.example/x"),
        "{err}"
    );
}
