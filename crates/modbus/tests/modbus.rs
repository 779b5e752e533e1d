//! The Modbus TCP backend against a third-party peer (`tests/modbus_peer.py`,
//! a pymodbus server that mirrors holding registers into input registers),
//! against in-test servers that answer garbage, and against nobody.
//!
//! The peer needs python3 with pymodbus: `./test` at the repository root
//! sets it up, at the pinned version; without it the tests that need it
//! fail saying so, unless `TANDEM_SKIP_MODBUS=1` skips them.
#![allow(clippy::unwrap_used)]

#[path = "../../tandem/tests/support/python.rs"]
mod python;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use devices::{
    Backend, ByteOrder, DeviceError, Devices, Direction, Layout, ProcessImage, RobotId, Signal,
    SignalKind, cell_layout,
};
use devices_modbus::{
    ModbusBackend, ModbusConfig, ModbusError, Operation, register_map, register_map_markdown,
};

// ------------------------------------------------------------------ the peer

/// A running `modbus_peer.py`; killed (and reaped) on drop.
struct Peer {
    child: Child,
    port: u16,
}

/// Whether python3 with pymodbus is here; fails the test naming it and
/// `./test` unless TANDEM_SKIP_MODBUS=1 says to skip.
fn pymodbus_ready() -> bool {
    python::ready("pymodbus", "TANDEM_SKIP_MODBUS")
}

impl Peer {
    /// Starts the peer on `port` (0: any free port) and waits for `ready`.
    fn start(port: u16) -> Peer {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/modbus_peer.py");
        let mut child = Command::new("python3")
            .arg(script)
            .arg(port.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("python3 must be on PATH (with pymodbus: see ./test)");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if let Some(p) = line.strip_prefix("ready ") {
                    let _ = tx.send(p.trim().parse::<u16>().ok());
                }
            }
        });
        // Own the child before anything can fail, so it is killed on panic.
        let mut peer = Peer { child, port: 0 };
        let got = rx.recv_timeout(Duration::from_secs(8));
        peer.port = got
            .ok()
            .flatten()
            .expect("modbus_peer.py did not get ready");
        assert!(port == 0 || peer.port == port);
        peer
    }

    fn addr(&self) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], self.port))
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.kill();
    }
}

fn config(addr: SocketAddr) -> ModbusConfig {
    ModbusConfig {
        timeout: Duration::from_millis(100),
        stale_after: Duration::from_millis(300),
        reconnect_every: Duration::from_millis(50),
        ..ModbusConfig::new(addr)
    }
}

/// Exchanges until `done(inputs)` holds, at most `limit`; panics with the last
/// error otherwise.
fn exchange_until(
    bus: &mut ModbusBackend,
    outputs: &[u8],
    inputs: &mut [u8],
    limit: Duration,
    done: impl Fn(&[u8]) -> bool,
) {
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < limit {
        match bus.exchange(outputs, inputs) {
            Ok(()) if done(inputs) => return,
            Ok(()) => {}
            Err(e) => last = Some(e),
        }
        thread::sleep(Duration::from_millis(3));
    }
    panic!("condition not reached within {limit:?}; last error {last:?}");
}

/// Sets the `o.*` outputs of [`mirrored_layout`] (both flags, `word`,
/// `count` -123456789 and `value`), exchanges until the peer's mirror has
/// them back as the `i.*` inputs and checks each; returns the output and
/// input areas.
fn mirror_round_trip(
    bus: &mut ModbusBackend,
    layout: &Layout,
    word: u16,
    value: f32,
) -> (Vec<u8>, Vec<u8>) {
    let mut img = ProcessImage::new(layout);
    img.set("o.flag", true).unwrap();
    img.set("o.flag_b", true).unwrap();
    img.set("o.word", word).unwrap();
    img.set("o.count", -123_456_789_i32).unwrap();
    img.set("o.value", value).unwrap();
    let outputs = img.outputs().to_vec();
    let mut inputs = vec![0u8; layout.input_bytes()];
    exchange_until(bus, &outputs, &mut inputs, Duration::from_secs(2), |i| {
        i == &outputs[..]
    });
    img.inputs_mut().copy_from_slice(&inputs);
    assert!(img.get::<bool>("i.flag").unwrap());
    assert!(img.get::<bool>("i.flag_b").unwrap());
    assert_eq!(img.get::<u16>("i.word").unwrap(), word);
    assert_eq!(img.get::<i32>("i.count").unwrap(), -123_456_789);
    assert_eq!(img.get::<f32>("i.value").unwrap(), value);
    (outputs, inputs)
}

/// Same names and offsets in both areas: what the peer's mirror preserves.
fn mirrored_layout() -> Layout {
    let mut signals = Vec::new();
    for (dir, p) in [(Direction::Output, "o"), (Direction::Input, "i")] {
        signals.extend([
            Signal::new(format!("{p}.flag"), SignalKind::Bool, dir, 0, 0),
            Signal::new(format!("{p}.flag_b"), SignalKind::Bool, dir, 1, 6),
            Signal::new(format!("{p}.word"), SignalKind::U16, dir, 2, 0),
            Signal::new(format!("{p}.count"), SignalKind::I32, dir, 4, 0),
            Signal::new(format!("{p}.value"), SignalKind::F32, dir, 8, 0),
        ]);
    }
    Layout::new(13, 13, signals)
        .unwrap()
        .with_byte_order(ByteOrder::Big)
}

// ---------------------------------------------------------------- round trip

#[test]
fn round_trip_of_every_type_through_real_registers() {
    if !pymodbus_ready() {
        return;
    }
    let peer = Peer::start(0);
    let layout = mirrored_layout();
    let mut bus = ModbusBackend::new(&layout, config(peer.addr())).unwrap();
    mirror_round_trip(&mut bus, &layout, 0xBEEF, -1234.5);
    // Register layout as a third party sees it: f32 high word first, the bool
    // at byte 1 bit 6 in the register's low byte.
    let map = register_map(&layout, bus.config());
    let value = map.iter().find(|e| e.signal == "o.value").unwrap();
    assert_eq!((value.register, value.words, value.bit), (4, 2, None));
    let flag_b = map.iter().find(|e| e.signal == "o.flag_b").unwrap();
    assert_eq!((flag_b.register, flag_b.bit), (0, Some(6)));
    let flag = map.iter().find(|e| e.signal == "o.flag").unwrap();
    assert_eq!(flag.bit, Some(8));
    assert!(bus.last_error().is_none());
    assert!(bus.input_age().unwrap() < Duration::from_millis(300));

    // The scaled channel: the peer doubles the f32 in holding 400..402 into
    // input 400..402; starts other than 0 address it.
    let scaled = Layout::new(
        4,
        4,
        [
            Signal::new("x", SignalKind::F32, Direction::Output, 0, 0),
            Signal::new("x2", SignalKind::F32, Direction::Input, 0, 0),
        ],
    )
    .unwrap()
    .with_byte_order(ByteOrder::Big);
    let cfg = ModbusConfig {
        output_start: 400,
        input_start: 400,
        ..config(peer.addr())
    };
    let mut bus = ModbusBackend::new(&scaled, cfg).unwrap();
    let mut img = ProcessImage::new(&scaled);
    img.set("x", 21.25_f32).unwrap();
    let outputs = img.outputs().to_vec();
    let mut inputs = vec![0u8; 4];
    exchange_until(
        &mut bus,
        &outputs,
        &mut inputs,
        Duration::from_secs(2),
        |i| f32::from_be_bytes([i[0], i[1], i[2], i[3]]) == 42.5,
    );

    // An area past the peer's 600 registers: exception 2 (illegal data
    // address), typed; the connection stays up.
    let cfg = ModbusConfig {
        input_start: 597,
        ..config(peer.addr())
    };
    let mut bus = ModbusBackend::new(&layout, cfg).unwrap();
    let mut inputs = vec![0xAA; layout.input_bytes()];
    let err = bus.exchange(&outputs_of(&layout), &mut inputs).unwrap_err();
    assert!(matches!(err, DeviceError::Bus { .. }), "{err}");
    // The bus error's source is the typed Modbus error, and says what it says.
    let source = err.bus_source::<ModbusError>();
    assert_eq!(source, bus.last_error());
    let source = source.unwrap();
    assert!(err.to_string().ends_with(&source.to_string()), "{err}");
    assert!(
        matches!(
            bus.last_error(),
            Some(ModbusError::Exception {
                code: 2,
                operation: Operation::Read { start: 597, .. },
                ..
            })
        ),
        "{:?}",
        bus.last_error()
    );
    assert!(bus.is_connected());
    assert!(
        inputs.iter().all(|&b| b == 0xAA),
        "failed exchange wrote inputs"
    );
}

/// The per-signal map: coils mirrored into discrete inputs, a bit of a
/// holding register into the same bit of an input register, an offset
/// `i16`, an `i32` low word first read back from the peer's echo in holding
/// registers (function 3), and an `f32` signal carried as scaled `u32`.
#[test]
fn per_signal_map_through_every_table_of_real_registers() {
    if !pymodbus_ready() {
        return;
    }
    use devices_modbus::RegisterTable::{Coil, DiscreteInput, Holding, Input};
    use devices_modbus::map::{RawType, SignalMap, WordOrder};

    let peer = Peer::start(0);
    let layout = mirrored_layout().with_byte_order(ByteOrder::Little);
    let at = SignalMap::at;
    let scaled = |table, address, raw, scale, offset| SignalMap {
        raw: Some(raw),
        scale,
        offset,
        ..at(table, address)
    };
    let bit = |table, address, b| SignalMap {
        bit: Some(b),
        ..at(table, address)
    };
    let low_first = |table, address| SignalMap {
        word_order: WordOrder::LowFirst,
        ..at(table, address)
    };
    let map = [
        ("o.flag", at(Coil, 10)),
        ("i.flag", at(DiscreteInput, 10)),
        ("o.flag_b", bit(Holding, 20, 5)),
        ("i.flag_b", bit(Input, 20, 5)),
        ("o.word", scaled(Holding, 30, RawType::I16, 1.0, 1000.0)),
        ("i.word", scaled(Input, 30, RawType::I16, 1.0, 1000.0)),
        ("o.count", low_first(Holding, 2)),
        ("i.count", low_first(Holding, 502)),
        ("o.value", scaled(Holding, 50, RawType::U32, 0.001, 0.0)),
        ("i.value", scaled(Input, 50, RawType::U32, 0.001, 0.0)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let cfg = ModbusConfig {
        map,
        ..config(peer.addr())
    };
    // A little-endian layout is fine: values cross signal by signal.
    let mut bus = ModbusBackend::new(&layout, cfg.clone()).unwrap();
    let (outputs, mut inputs) = mirror_round_trip(&mut bus, &layout, 500, 12.345);

    // As a third party reads the registers.
    let mut ctx = tokio_modbus::client::sync::tcp::connect_slave_with_timeout(
        peer.addr(),
        tokio_modbus::Slave(1),
        Some(Duration::from_secs(2)),
    )
    .unwrap();
    use tokio_modbus::client::sync::Reader as _;
    let raw_word = (500i16 - 1000) as u16;
    assert_eq!(
        ctx.read_holding_registers(30, 1).unwrap(),
        Ok(vec![raw_word])
    );
    assert_eq!(ctx.read_holding_registers(20, 1).unwrap(), Ok(vec![1 << 5]));
    let count = (-123_456_789_i32) as u32;
    assert_eq!(
        ctx.read_holding_registers(2, 2).unwrap(),
        Ok(vec![count as u16, (count >> 16) as u16])
    );
    assert_eq!(
        ctx.read_holding_registers(50, 2).unwrap(),
        Ok(vec![0, 12_345])
    );
    assert_eq!(ctx.read_coils(10, 1).unwrap(), Ok(vec![true]));
    assert!(bus.last_error().is_none());

    // A raw value the signal cannot hold is a device error, never a
    // default: with `o.word` moved off holding 30, a third party writes raw
    // -2000 there, which the peer mirrors into input 30: -1000 for a u16.
    drop(bus);
    let mut moved = cfg;
    moved.map.insert(
        "o.word".to_owned(),
        scaled(Holding, 31, RawType::I16, 1.0, 1000.0),
    );
    let mut bus = ModbusBackend::new(&layout, moved).unwrap();
    {
        use tokio_modbus::client::sync::Writer as _;
        ctx.write_single_register(30, (-2000i16) as u16)
            .unwrap()
            .unwrap();
    }
    let t0 = Instant::now();
    let e = loop {
        assert!(t0.elapsed() < Duration::from_secs(2), "no exchange failed");
        if let Err(e) = bus.exchange(&outputs, &mut inputs) {
            break e;
        }
    };
    assert!(e.to_string().contains("i.word"), "{e}");
    assert!(matches!(bus.last_error(), Some(ModbusError::Map(_))));
    // The failed poll left the inputs as the last good one had them.
    let mut again = inputs.clone();
    assert!(bus.exchange(&outputs, &mut again).is_err());
    assert_eq!(again, inputs);
}

fn outputs_of(layout: &Layout) -> Vec<u8> {
    vec![0; layout.output_bytes()]
}

#[test]
fn areas_larger_than_one_request_are_split() {
    if !pymodbus_ready() {
        return;
    }
    let peer = Peer::start(0);
    // 300 registers each way: writes of 123 + 123 + 54, reads of 125 + 125 + 50.
    let layout = Layout::new(600, 599, [])
        .unwrap()
        .with_byte_order(ByteOrder::Big);
    let mut bus = ModbusBackend::new(&layout, config(peer.addr())).unwrap();
    let outputs: Vec<u8> = (0..599u32).map(|i| (i * 7 + 3) as u8).collect();
    let mut inputs = vec![0u8; 600];
    exchange_until(
        &mut bus,
        &outputs,
        &mut inputs,
        Duration::from_secs(2),
        |i| i[..599] == outputs[..] && i[599] == 0,
    );
    // The table generator covers both areas.
    let md = register_map_markdown(&layout, bus.config());
    assert!(md.starts_with("Outputs: 300 holding registers from 0; inputs: 300 input registers"));
}

// ------------------------------------------------------- loss and recovery

#[test]
fn peer_loss_fails_fast_stays_failed_and_recovers() {
    if !pymodbus_ready() {
        return;
    }
    let mut peer = Peer::start(0);
    let port = peer.port;
    let layout = mirrored_layout();
    let cfg = config(peer.addr());
    let mut bus = ModbusBackend::new(&layout, cfg.clone()).unwrap();
    let mut img = ProcessImage::new(&layout);
    img.set("o.word", 7_u16).unwrap();
    let outputs = img.outputs().to_vec();
    let mut inputs = vec![0u8; layout.input_bytes()];
    exchange_until(
        &mut bus,
        &outputs,
        &mut inputs,
        Duration::from_secs(2),
        |i| i == &outputs[..],
    );

    peer.kill();
    let t0 = Instant::now();
    let err = bus.exchange(&outputs, &mut inputs).unwrap_err();
    assert!(t0.elapsed() < cfg.timeout + Duration::from_millis(150));
    assert!(err.to_string().contains(&port.to_string()), "{err}");
    assert!(!bus.is_connected());

    // Every exchange fails while the peer is gone; past stale_after they say
    // so (between reconnect attempts).
    let mut saw_stale = false;
    let t1 = Instant::now();
    while t1.elapsed() < cfg.stale_after + Duration::from_millis(150) {
        let e = bus.exchange(&outputs, &mut inputs);
        assert!(e.is_err());
        if let Some(ModbusError::Stale { age, limit, .. }) = bus.last_error() {
            assert!(age.is_some_and(|a| a > *limit));
            saw_stale = true;
        }
        thread::sleep(Duration::from_millis(5));
    }
    assert!(saw_stale);

    // Back on the same port, with fresh (zeroed) registers: recovers and
    // delivers the peer's new state, not the old one.
    let _peer = Peer::start(port);
    exchange_until(
        &mut bus,
        &outputs,
        &mut inputs,
        Duration::from_secs(3),
        |i| i == &outputs[..],
    );
    assert!(bus.is_connected());
    assert!(bus.last_error().is_none());
}

// ------------------------------------------------------- garbage and nobody

#[derive(Clone, Copy)]
enum Reply {
    RandomBytes,
    WrongTransactionId,
    Exception,
    ShortRead,
}

/// A server answering every request with `reply`; runs until the test ends.
fn garbage_server(reply: Reply) -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    thread::spawn(move || {
        let mut seed = 0x9E37_79B9_7F4A_7C15_u64;
        for stream in listener.incoming() {
            let Ok(mut s) = stream else { continue };
            let mut req = [0u8; 300];
            while let Ok(n) = s.read(&mut req) {
                if n < 8 {
                    break;
                }
                let (tid, unit, func) = ([req[0], req[1]], req[6], req[7]);
                let pdu: Vec<u8> = match reply {
                    Reply::RandomBytes => {
                        let bytes: Vec<u8> = (0..40)
                            .map(|_| {
                                seed ^= seed << 13;
                                seed ^= seed >> 7;
                                seed ^= seed << 17;
                                seed as u8
                            })
                            .collect();
                        let _ = s.write_all(&bytes);
                        continue;
                    }
                    Reply::Exception => vec![func | 0x80, 0x04],
                    Reply::WrongTransactionId | Reply::ShortRead if func == 0x10 => {
                        req[7..12].to_vec()
                    }
                    Reply::WrongTransactionId => {
                        let count = usize::from(req[11]);
                        let mut p = vec![0x04, (count * 2) as u8];
                        p.resize(2 + count * 2, 0);
                        p
                    }
                    // One register fewer than asked for.
                    Reply::ShortRead => {
                        let count = usize::from(req[11]).saturating_sub(1);
                        let mut p = vec![0x04, (count * 2) as u8];
                        p.resize(2 + count * 2, 0);
                        p
                    }
                };
                let tid = match reply {
                    Reply::WrongTransactionId => {
                        u16::from_be_bytes(tid).wrapping_add(1).to_be_bytes()
                    }
                    _ => tid,
                };
                let len = (pdu.len() + 1) as u16;
                let mut adu = vec![tid[0], tid[1], 0, 0];
                adu.extend(len.to_be_bytes());
                adu.push(unit);
                adu.extend(pdu);
                let _ = s.write_all(&adu);
            }
        }
    });
    addr
}

#[test]
fn garbage_replies_are_typed_errors() {
    let layout = mirrored_layout();
    let outputs = outputs_of(&layout);
    for (reply, what) in [
        (Reply::RandomBytes, "random bytes"),
        (Reply::WrongTransactionId, "wrong transaction id"),
        (Reply::Exception, "exception"),
        (Reply::ShortRead, "short read"),
    ] {
        let addr = garbage_server(reply);
        let mut bus = ModbusBackend::new(&layout, config(addr)).unwrap();
        let mut inputs = vec![0x55u8; layout.input_bytes()];
        for _ in 0..3 {
            let t0 = Instant::now();
            let err = bus.exchange(&outputs, &mut inputs).unwrap_err();
            assert!(t0.elapsed() < Duration::from_millis(400), "{what}");
            assert!(matches!(err, DeviceError::Bus { .. }), "{what}: {err}");
            assert!(inputs.iter().all(|&b| b == 0x55), "{what}: inputs written");
            let e = bus.last_error().unwrap().clone();
            match reply {
                Reply::RandomBytes => assert!(
                    matches!(
                        e,
                        ModbusError::Malformed { .. }
                            | ModbusError::Timeout { .. }
                            | ModbusError::Io { .. }
                            | ModbusError::Stale { .. }
                            | ModbusError::Disconnected { .. }
                    ),
                    "{what}: {e}"
                ),
                Reply::WrongTransactionId => assert!(
                    matches!(
                        e,
                        ModbusError::Malformed { .. }
                            | ModbusError::Stale { .. }
                            | ModbusError::Disconnected { .. }
                    ),
                    "{what}: {e}"
                ),
                Reply::Exception => assert!(
                    matches!(
                        e,
                        ModbusError::Exception {
                            code: 4,
                            operation: Operation::Write {
                                start: 0,
                                count: 7,
                                ..
                            },
                            ..
                        }
                    ),
                    "{what}: {e}"
                ),
                Reply::ShortRead => assert!(
                    matches!(
                        e,
                        ModbusError::Malformed {
                            operation: Operation::Read { .. },
                            ..
                        } | ModbusError::Stale { .. }
                            | ModbusError::Disconnected { .. }
                    ),
                    "{what}: {e}"
                ),
            }
        }
    }
}

#[test]
fn connection_refused_names_the_address() {
    // 127.0.0.2: no other test listens there, so the freed port stays free.
    let addr = {
        let l = TcpListener::bind("127.0.0.2:0").unwrap();
        l.local_addr().unwrap()
    };
    let layout = mirrored_layout();
    let mut bus = ModbusBackend::new(&layout, config(addr)).unwrap();
    let mut inputs = vec![0u8; layout.input_bytes()];
    let err = bus.exchange(&outputs_of(&layout), &mut inputs).unwrap_err();
    assert!(err.to_string().contains(&addr.to_string()), "{err}");
    assert!(
        matches!(
            bus.last_error(),
            // Refused at connect; under parallel load this sandbox's loopback
            // has also been seen to accept and then reset on the first write.
            Some(ModbusError::Io { address, .. }) if *address == addr
        ),
        "{:?}",
        bus.last_error()
    );
    // Straight after: no new attempt, and no inputs ever read.
    bus.exchange(&outputs_of(&layout), &mut inputs).unwrap_err();
    assert!(matches!(
        bus.last_error(),
        Some(ModbusError::Stale { age: None, .. })
    ));
    // Wrong area sizes are refused before any I/O.
    assert!(matches!(
        bus.exchange(&[0; 3], &mut inputs),
        Err(DeviceError::AreaSize { .. })
    ));
}

#[test]
fn little_endian_and_misaligned_layouts_are_refused() {
    let addr = SocketAddr::from(([127, 0, 0, 1], 502));
    let little = cell_layout().unwrap();
    assert_eq!(
        ModbusBackend::new(&little, ModbusConfig::new(addr)).unwrap_err(),
        ModbusError::LittleEndian
    );
    let odd = Layout::new(
        0,
        4,
        [Signal::new("w", SignalKind::U16, Direction::Output, 1, 0)],
    )
    .unwrap()
    .with_byte_order(ByteOrder::Big);
    assert!(matches!(
        ModbusBackend::new(&odd, ModbusConfig::new(addr)),
        Err(ModbusError::Misaligned { .. })
    ));
    let big = little.with_byte_order(ByteOrder::Big);
    let cfg = ModbusConfig {
        output_start: 65_500,
        ..ModbusConfig::new(addr)
    };
    assert!(matches!(
        ModbusBackend::new(&big, cfg),
        Err(ModbusError::RegisterOverflow {
            direction: Direction::Output,
            ..
        })
    ));
}

// ------------------------------------------------------------- the devices

#[test]
fn devices_work_unchanged_over_modbus() {
    if !pymodbus_ready() {
        return;
    }
    let peer = Peer::start(0);
    let layout = cell_layout().unwrap().with_byte_order(ByteOrder::Big);
    let bus = ModbusBackend::new(&layout, config(peer.addr())).unwrap();
    let mut d = Devices::new(&layout, bus).unwrap();
    let r1 = RobotId::One.index();
    // The peer mirrors the output area onto the input area byte for byte, so
    // foot1's `clamp` comes back as `clamped` and `force_set_n` as `force_n`.
    d.foot[r1].clamp(&mut d.image, 1000.0).unwrap();
    let cycles = d
        .cycle_until(500, "clamp mirrored", |d| {
            d.foot[r1].clamped_within(&d.image, 999.0, 1001.0)
        })
        .unwrap();
    assert!(cycles >= 1);
    assert_eq!(d.foot[r1].status(&d.image).unwrap().force_n, 1000.0);
    assert!(d.backend().name().contains(&peer.addr().to_string()));

    // The register table of the cell, as the docs would show it.
    let md = register_map_markdown(&layout, d.backend().config());
    assert!(md.contains("| `foot1.force_set_n` | f32 | holding (fn 16) | 2 | 40003 |  | 2 |"));
    assert!(md.contains("| `foot1.clamp` | bool | holding (fn 16) | 0 | 40001 | 8 | 1 |"));
    assert!(md.contains("| `feeder.remaining` | u16 | input (fn 4) | 74 | 30075 |  | 1 |"));
}
