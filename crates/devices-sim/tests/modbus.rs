//! The devices' digital twin over Modbus TCP (`devices_sim::modbus`), driven
//! through the real Modbus backend on loopback: the same device calls as on
//! the in-process simulator, exceptions for requests outside the map, and a
//! server that keeps serving after them.
#![allow(clippy::unwrap_used)]

use std::net::SocketAddr;
use std::time::Duration;

use devices::{Backend, ByteOrder, Devices, DrillParams, Layout, RobotId, cell_layout, fault_code};
use devices_modbus::map::{RawType, SignalMap, packed};
use devices_modbus::{ModbusBackend, ModbusConfig, ModbusError, RegisterTable};
use devices_sim::modbus::{ModbusSim, SimClock};
use devices_sim::{Fault, SimBus, SimConfig};
use tokio_modbus::client::sync::Reader as _;
use tokio_modbus::{ExceptionCode, Slave};

const R1: usize = 0;
const R2: usize = 1;

/// A twin served on a loopback port by a runtime whose worker threads run
/// it; the test's own thread stays outside any runtime, as the blocking
/// backend requires. Dropping it shuts the server down.
struct Twin {
    sim: ModbusSim,
    addr: SocketAddr,
    _rt: tokio::runtime::Runtime,
}

fn layout() -> Layout {
    cell_layout().unwrap().with_byte_order(ByteOrder::Big)
}

impl Twin {
    fn start(config: SimConfig, output_start: u16, input_start: u16) -> Twin {
        let map = ModbusConfig {
            output_start,
            input_start,
            ..ModbusConfig::new("127.0.0.1:502".parse().unwrap())
        };
        Twin::start_with(config, &map)
    }

    /// A twin serving the register map of `map` (its address is not used).
    fn start_with(config: SimConfig, map: &ModbusConfig) -> Twin {
        let layout = layout();
        let bus = SimBus::new(&layout, config, 11).unwrap();
        let sim = ModbusSim::new(&layout, bus, map, SimClock::PerPoll).unwrap();
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let listener = rt
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .unwrap();
        let addr = listener.local_addr().unwrap();
        let serving = sim.clone();
        rt.spawn(async move { serving.serve(listener).await });
        Twin { sim, addr, _rt: rt }
    }

    /// Backend settings for this twin: generous bounds, so a loaded machine
    /// does not fail the test; they only bound it in time.
    fn config(&self, output_start: u16, input_start: u16) -> ModbusConfig {
        ModbusConfig {
            output_start,
            input_start,
            timeout: Duration::from_secs(2),
            stale_after: Duration::from_secs(5),
            reconnect_every: Duration::from_millis(20),
            ..ModbusConfig::new(self.addr)
        }
    }

    fn devices(&self, output_start: u16, input_start: u16) -> Devices<ModbusBackend> {
        let layout = layout();
        let backend = ModbusBackend::new(&layout, self.config(output_start, input_start)).unwrap();
        Devices::new(&layout, backend).unwrap()
    }
}

#[test]
fn clamp_and_drill_through_the_registers() {
    let twin = Twin::start(SimConfig::instant(), 0, 0);
    let mut d = twin.devices(0, 0);

    d.foot[R1].clamp(&mut d.image, 1000.0).unwrap();
    d.foot[R2].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle_until(20, "clamp", |d| {
        Ok(d.foot[R1].clamped_within(&d.image, 900.0, 1100.0)?
            && d.foot[R2].clamped_within(&d.image, 900.0, 1100.0)?)
    })
    .unwrap();
    for r in [R1, R2] {
        let s = d.foot[r].status(&d.image).unwrap();
        assert!(s.clamped && !s.fault);
        assert!((900.0..=1100.0).contains(&s.force_n), "force {}", s.force_n);
        // The stack thickness came through the registers as an f32.
        assert!((s.stack_mm - 6.35).abs() < 0.1, "stack {}", s.stack_mm);
    }

    let params = DrillParams {
        diameter_mm: 4.8,
        depth_mm: 6.35,
        feed_mm_min: 300.0,
    };
    d.spindle[R1].start_drill(&mut d.image, params).unwrap();
    d.cycle_until(20, "drill", |d| d.spindle[R1].is_done(&d.image))
        .unwrap();
    let depth = d.spindle[R1].status(&d.image).unwrap().depth_mm;
    assert!((depth - 6.35).abs() < 0.1, "depth {depth}");
    assert!(!d.spindle[R2].is_done(&d.image).unwrap());

    // One simulator cycle per poll, and the outputs as the controller wrote them.
    assert_eq!(twin.sim.polls(), d.cycles());
    assert_eq!(twin.sim.outputs(), d.image.outputs());
}

#[test]
fn the_simulator_advances_once_per_poll() {
    // Real dynamics: the clamp force lags the setpoint (tau 0.15 s at 4 ms a
    // cycle), so it takes many polls and rises on the way.
    let twin = Twin::start(SimConfig::default(), 0, 0);
    let mut d = twin.devices(0, 0);
    d.foot[R1].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle().unwrap();
    let first = d.foot[R1].status(&d.image).unwrap().force_n;
    let polls = d
        .cycle_until(1000, "clamp", |d| {
            d.foot[R1].clamped_within(&d.image, 950.0, 1050.0)
        })
        .unwrap();
    let last = d.foot[R1].status(&d.image).unwrap().force_n;
    assert!(polls > 10, "clamped after {polls} polls");
    assert!(first < 500.0 && last > 950.0, "{first} -> {last}");
    assert_eq!(twin.sim.with_bus(|b| b.exchanges()), d.cycles());
}

#[test]
fn injected_faults_show_through_the_registers() {
    let twin = Twin::start(SimConfig::instant(), 0, 0);
    let mut d = twin.devices(0, 0);
    d.foot[R2].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle_until(20, "clamp", |d| {
        d.foot[R2].clamped_within(&d.image, 900.0, 1100.0)
    })
    .unwrap();
    twin.sim
        .with_bus(|b| b.inject(Fault::ClampLost(RobotId::Two)));
    d.cycle().unwrap();
    let s = d.foot[R2].status(&d.image).unwrap();
    assert!(!s.clamped && s.fault);
    assert_eq!(s.fault_code, fault_code::CLAMP_LOST);
}

#[test]
fn requests_outside_the_map_get_exceptions_and_the_server_keeps_serving() {
    let twin = Twin::start(SimConfig::instant(), 0, 0);
    let layout = layout();
    let mut outputs = vec![0u8; layout.output_bytes()];
    let mut inputs = vec![0u8; layout.input_bytes()];

    // Inputs expected further up than the server has them.
    let mut wrong_in = ModbusBackend::new(&layout, twin.config(0, 100)).unwrap();
    assert!(wrong_in.exchange(&outputs, &mut inputs).is_err());
    assert!(
        matches!(
            wrong_in.last_error(),
            Some(ModbusError::Exception { code: 2, .. })
        ),
        "{:?}",
        wrong_in.last_error()
    );
    // An exception keeps the connection.
    assert!(wrong_in.is_connected());

    // Outputs shifted past the end of the holding registers.
    let mut wrong_out = ModbusBackend::new(&layout, twin.config(7, 0)).unwrap();
    assert!(wrong_out.exchange(&outputs, &mut inputs).is_err());
    assert!(matches!(
        wrong_out.last_error(),
        Some(ModbusError::Exception { code: 2, .. })
    ));
    assert_eq!(twin.sim.polls(), 0);

    // Raw requests: a count of 0, too many registers, a function not served.
    let mut ctx = tokio_modbus::client::sync::tcp::connect_slave_with_timeout(
        twin.addr,
        Slave(1),
        Some(Duration::from_secs(2)),
    )
    .unwrap();
    let regs = twin.sim.input_registers();
    assert_eq!(
        ctx.read_input_registers(0, 0).unwrap(),
        Err(ExceptionCode::IllegalDataValue)
    );
    assert_eq!(
        ctx.read_input_registers(regs, 1).unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    assert_eq!(
        ctx.read_holding_registers(0, twin.sim.output_registers() + 1)
            .unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    assert_eq!(
        ctx.read_coils(0, 8).unwrap(),
        Err(ExceptionCode::IllegalFunction)
    );
    // ... and the same connection still reads the inputs.
    let words = ctx.read_input_registers(0, regs).unwrap().unwrap();
    assert_eq!(words.len(), usize::from(regs));
    assert_eq!(twin.sim.polls(), 1);

    // A correctly configured backend works on the same server.
    outputs.fill(0);
    let mut right = ModbusBackend::new(&layout, twin.config(0, 0)).unwrap();
    right.exchange(&outputs, &mut inputs).unwrap();
    assert_eq!(twin.sim.polls(), 2);
}

#[test]
fn the_starts_of_the_config_place_the_areas() {
    let twin = Twin::start(SimConfig::instant(), 200, 1000);
    let mut d = twin.devices(200, 1000);
    d.spindle[R2]
        .start_drill(
            &mut d.image,
            DrillParams {
                diameter_mm: 4.8,
                depth_mm: 3.0,
                feed_mm_min: 300.0,
            },
        )
        .unwrap();
    d.cycle_until(20, "drill", |d| d.spindle[R2].is_done(&d.image))
        .unwrap();
    let depth = d.spindle[R2].status(&d.image).unwrap().depth_mm;
    assert!((depth - 3.0).abs() < 0.1, "depth {depth}");
    // The unshifted map is outside the server's.
    let mut at_zero = twin.devices(0, 0);
    assert!(at_zero.cycle().is_err());
}

/// A PLC-style map of the cell: [`packed`] with both feet's forces as
/// tenths of a newton in `i16` registers (the setpoint at 1000 + foot,
/// the measured force at 1100 + foot, an input held in a holding register),
/// the stack thickness in hundredths of a millimetre (`u16`), and the clamp
/// and reset commands as bits 0 and 1 of holding register 1200 + foot.
fn plc_map(layout: &Layout) -> std::collections::BTreeMap<String, SignalMap> {
    let mut map = packed(layout);
    for foot in [1u16, 2] {
        let scaled = |table, address, raw, scale: f64, unit: &str| SignalMap {
            raw: Some(raw),
            scale,
            unit: Some(unit.to_owned()),
            ..SignalMap::at(table, address)
        };
        map.insert(
            format!("foot{foot}.force_set_n"),
            scaled(RegisterTable::Holding, 1000 + foot, RawType::I16, 0.1, "N"),
        );
        map.insert(
            format!("foot{foot}.force_n"),
            scaled(RegisterTable::Holding, 1100 + foot, RawType::I16, 0.1, "N"),
        );
        map.insert(
            format!("foot{foot}.stack_mm"),
            scaled(RegisterTable::Input, 1000 + foot, RawType::U16, 0.01, "mm"),
        );
        for (bit, name) in [(0, "clamp"), (1, "reset")] {
            map.insert(
                format!("foot{foot}.{name}"),
                SignalMap {
                    bit: Some(bit),
                    ..SignalMap::at(RegisterTable::Holding, 1200 + foot)
                },
            );
        }
    }
    map
}

#[test]
fn a_per_signal_map_with_scaling_carries_the_same_device_calls() {
    let layout = layout();
    let map = plc_map(&layout);
    let config = ModbusConfig {
        map: map.clone(),
        ..ModbusConfig::new("127.0.0.1:502".parse().unwrap())
    };
    let twin = Twin::start_with(SimConfig::instant(), &config);
    let backend = ModbusBackend::new(
        &layout,
        ModbusConfig {
            map,
            ..twin.config(0, 0)
        },
    )
    .unwrap();
    let mut d = Devices::new(&layout, backend).unwrap();

    d.foot[R1].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle_until(20, "clamp", |d| {
        d.foot[R1].clamped_within(&d.image, 900.0, 1100.0)
    })
    .unwrap();
    let s = d.foot[R1].status(&d.image).unwrap();
    assert!(s.clamped && !s.fault);
    // Through i16 tenths and u16 hundredths: quantised, not lost.
    assert!((900.0..=1100.0).contains(&s.force_n), "force {}", s.force_n);
    assert!((s.force_n * 10.0 - (s.force_n * 10.0).round()).abs() < 1e-3);
    assert!((s.stack_mm - 6.35).abs() < 0.1, "stack {}", s.stack_mm);
    assert_eq!(twin.sim.outputs(), d.image.outputs());

    // On the wire the registers hold what the PLC expects: raw tenths and
    // the clamp command as bit 0.
    let mut ctx = tokio_modbus::client::sync::tcp::connect_slave_with_timeout(
        twin.addr,
        Slave(1),
        Some(Duration::from_secs(2)),
    )
    .unwrap();
    assert_eq!(
        ctx.read_holding_registers(1001, 1).unwrap(),
        Ok(vec![10_000])
    );
    assert_eq!(ctx.read_holding_registers(1201, 2).unwrap(), Ok(vec![1, 0]));
    // An address the map does not name is not served.
    assert_eq!(
        ctx.read_holding_registers(1003, 1).unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );

    // A setpoint past i16's tenths (3276.7 N; the device call itself stops
    // at 1500 N, so set the image directly) fails the poll; it is not
    // clamped into range.
    d.image.set("foot1.force_set_n", 4000.0f32).unwrap();
    let e = d.cycle().unwrap_err();
    assert!(e.to_string().contains("foot1.force_set_n"), "{e}");
    assert!(
        matches!(d.backend().last_error(), Some(ModbusError::Map(_))),
        "{:?}",
        d.backend().last_error()
    );
}
