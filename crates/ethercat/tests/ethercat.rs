//! The EtherCAT backend against the simulated segment: the frame codec
//! (property-tested), the simulated SubDevices answering hand-built frames,
//! ethercrab's bring-up to OP, cyclic exchange, working-counter faults, a
//! SubDevice dropping out, lost frames, stale inputs, config checks, and the
//! cell's `Devices` driven over the backend.
//!
//! Every wait here is bounded by a number of exchanges, and every exchange
//! by `stale_cycles × cycle` of its config; no test asserts on wall time.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use devices::{
    Backend, ByteOrder, DeviceError, Devices, Direction, Layout, ProcessImage, RobotId, Signal,
    SignalKind, cell_layout,
};
use devices_ethercat::frame::{self, Command, Datagram, Frame, FrameError};
use devices_ethercat::sim::{SimError, SimSegment, SimSubDevice};
use devices_ethercat::{
    AlState, EthercatBackend, EthercatConfig, EthercatError, ExchangeError, PdiRange, SubDeviceMap,
};
use proptest::prelude::*;

const VENDOR: u32 = 0x0000_0E5A;
const MAIN_MAC: [u8; 6] = [0x10; 6];

// ------------------------------------------------------------------ fixtures

/// Outputs 16 bytes, inputs 16 bytes, one u16 signal per two bytes.
fn small_layout() -> Layout {
    let mut signals = Vec::new();
    for k in 0..8 {
        signals.push(Signal::new(
            format!("o{k}"),
            SignalKind::U16,
            Direction::Output,
            2 * k,
            0,
        ));
        signals.push(Signal::new(
            format!("i{k}"),
            SignalKind::U16,
            Direction::Input,
            2 * k,
            0,
        ));
    }
    Layout::new(16, 16, signals).unwrap()
}

/// A coupler without process data, an IO module (8 out, 6 in) and an
/// auxiliary module (4 out, 4 in).
fn small_segment() -> SimSegment {
    SimSegment::new([
        SimSubDevice::new("TANDEM-CPL", VENDOR, 0x10, 0, 0),
        SimSubDevice::new("TANDEM-IO", VENDOR, 0x20, 8, 6),
        SimSubDevice::new("TANDEM-AUX", VENDOR, 0x30, 4, 4),
    ])
    .unwrap()
}

fn range(pdi_offset: usize, image_offset: usize, len: usize) -> PdiRange {
    PdiRange {
        pdi_offset,
        image_offset,
        len,
    }
}

/// The IO module's outputs in two pieces (image 0..4 and 8..12), its inputs
/// at image 2..8; the auxiliary module's outputs at 4..8, inputs at 12..16.
fn small_config() -> EthercatConfig {
    EthercatConfig {
        // Generous: a loaded CI machine may pause the bus thread for a while,
        // and these tests are about faults on the bus, not about the host.
        stale_cycles: 2000,
        state_timeout: Duration::from_millis(500),
        subdevices: vec![
            SubDeviceMap::new(0, "TANDEM-CPL", VENDOR, 0x10),
            SubDeviceMap {
                outputs: vec![range(0, 0, 4), range(4, 8, 4)],
                inputs: vec![range(0, 2, 6)],
                ..SubDeviceMap::new(1, "TANDEM-IO", VENDOR, 0x20)
            },
            SubDeviceMap {
                outputs: vec![range(0, 4, 4)],
                inputs: vec![range(0, 12, 4)],
                ..SubDeviceMap::new(2, "TANDEM-AUX", VENDOR, 0x30)
            },
        ],
        ..EthercatConfig::new("sim0")
    }
}

fn small_bus() -> (EthercatBackend, SimSegment) {
    let segment = small_segment();
    let bus = EthercatBackend::simulated(&small_layout(), small_config(), segment.clone()).unwrap();
    (bus, segment)
}

fn exchange(bus: &mut EthercatBackend, outputs: &[u8]) -> Result<Vec<u8>, DeviceError> {
    let mut inputs = vec![0u8; 16];
    bus.exchange(outputs, &mut inputs).map(|()| inputs)
}

fn bring_up_error(segment: SimSegment, config: EthercatConfig) -> EthercatError {
    EthercatBackend::simulated(&small_layout(), config, segment).unwrap_err()
}

// ---------------------------------------------------------------- frame codec

fn arb_datagram() -> impl Strategy<Value = Datagram> {
    (
        any::<u8>(),
        any::<u8>(),
        any::<u32>(),
        any::<bool>(),
        any::<u16>(),
        proptest::collection::vec(any::<u8>(), 0..64),
        any::<u16>(),
    )
        .prop_map(
            |(code, index, address, circulated, irq, data, wkc)| Datagram {
                command: Command::from_code(code),
                index,
                address,
                circulated,
                irq,
                data,
                wkc,
            },
        )
}

fn arb_frame() -> impl Strategy<Value = Frame> {
    (
        any::<[u8; 6]>(),
        any::<[u8; 6]>(),
        proptest::collection::vec(arb_datagram(), 1..8),
    )
        .prop_map(|(destination, source, datagrams)| Frame {
            destination,
            source,
            datagrams,
        })
}

proptest! {
    #[test]
    fn decode_never_panics_on_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..1600)) {
        let _ = frame::decode(&bytes);
    }

    #[test]
    fn decode_never_panics_on_an_ethercat_header_with_garbage(
        header in any::<u16>(),
        rest in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut bytes = vec![0u8; 12];
        bytes.extend_from_slice(&frame::ETHERTYPE.to_be_bytes());
        bytes.extend_from_slice(&header.to_le_bytes());
        bytes.extend_from_slice(&rest);
        let _ = frame::decode(&bytes);
    }

    #[test]
    fn decode_inverts_encode(f in arb_frame()) {
        let mut bytes = Vec::new();
        let n = frame::encode(&f, &mut bytes).unwrap();
        prop_assert_eq!(n, bytes.len());
        prop_assert_eq!(frame::decode(&bytes).unwrap(), f.clone());
        // Ethernet padding after the EtherCAT length is ignored.
        bytes.extend_from_slice(&[0u8; 40]);
        prop_assert_eq!(frame::decode(&bytes).unwrap(), f);
    }

    #[test]
    fn every_cut_of_a_frame_is_an_error(f in arb_frame(), cut in any::<prop::sample::Index>()) {
        let mut bytes = Vec::new();
        frame::encode(&f, &mut bytes).unwrap();
        let at = cut.index(bytes.len());
        prop_assert!(frame::decode(&bytes[..at]).is_err());
    }

    #[test]
    fn a_corrupted_frame_never_panics_the_segment(
        f in arb_frame(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let segment = small_segment();
        let mut bytes = Vec::new();
        frame::encode(&f, &mut bytes).unwrap();
        for (at, v) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= v;
        }
        let _ = segment.process(&bytes);
    }
}

#[test]
fn decode_reports_what_is_wrong() {
    assert!(matches!(
        frame::decode(&[0u8; 10]),
        Err(FrameError::Truncated { part: "header", .. })
    ));
    let mut ip = vec![0u8; 12];
    ip.extend_from_slice(&0x0800u16.to_be_bytes());
    ip.extend_from_slice(&[0, 0]);
    assert_eq!(
        frame::decode(&ip),
        Err(FrameError::NotEthercat { ethertype: 0x0800 })
    );
    let f = Frame {
        destination: [0xff; 6],
        source: MAIN_MAC,
        datagrams: vec![Datagram::new(Command::Fprd, 1, 0, vec![0; 4])],
    };
    let mut bytes = Vec::new();
    frame::encode(&f, &mut bytes).unwrap();
    // Claim one more datagram follows than there is.
    bytes[16 + 7] |= 0x80;
    assert!(matches!(
        frame::decode(&bytes),
        Err(FrameError::Truncated {
            part: "datagram header",
            ..
        })
    ));
    let too_long = Frame {
        datagrams: vec![Datagram::new(
            Command::Lrw,
            0,
            0,
            vec![0; frame::MAX_LEN + 1],
        )],
        ..f
    };
    assert!(matches!(
        frame::encode(&too_long, &mut bytes),
        Err(FrameError::DatagramTooLong { index: 0, .. })
    ));
}

// ------------------------------------------------------- the simulated wire

fn one_frame(datagrams: Vec<Datagram>) -> Vec<u8> {
    let f = Frame {
        destination: [0xff; 6],
        source: MAIN_MAC,
        datagrams,
    };
    let mut bytes = Vec::new();
    frame::encode(&f, &mut bytes).unwrap();
    bytes
}

fn round_trip(segment: &SimSegment, datagrams: Vec<Datagram>) -> Frame {
    let reply = segment.process(&one_frame(datagrams)).unwrap().unwrap();
    frame::decode(&reply).unwrap()
}

/// Position address `position` as the MainDevice writes it (0 - position).
fn ap(position: u16, register: u16) -> u32 {
    (u32::from(register) << 16) | u32::from(0u16.wrapping_sub(position))
}

fn fp(station: u16, register: u16) -> u32 {
    (u32::from(register) << 16) | u32::from(station)
}

#[test]
fn sim_answers_position_station_and_broadcast_addressing() {
    let segment = small_segment();
    // A broadcast read counts every SubDevice and the source gets marked.
    let reply = round_trip(&segment, vec![Datagram::new(Command::Brd, 0, 0, vec![0])]);
    assert_eq!(reply.datagrams[0].wkc, 3);
    assert_eq!(reply.datagrams[0].data, vec![0x11], "ESC type register");
    assert_eq!(reply.source[0], 0x12);
    // Station addresses by position, then a read by station address.
    let reply = round_trip(
        &segment,
        vec![
            Datagram::new(
                Command::Apwr,
                1,
                ap(0, 0x0010),
                0x1000u16.to_le_bytes().to_vec(),
            ),
            Datagram::new(
                Command::Apwr,
                2,
                ap(2, 0x0010),
                0x1002u16.to_le_bytes().to_vec(),
            ),
            Datagram::new(Command::Fprd, 3, fp(0x1002, 0x0010), vec![0, 0]),
            Datagram::new(Command::Fprd, 4, fp(0x7777, 0x0010), vec![0, 0]),
        ],
    );
    let wkcs: Vec<u16> = reply.datagrams.iter().map(|d| d.wkc).collect();
    assert_eq!(wkcs, [1, 1, 1, 0]);
    // Each SubDevice counts the position address up.
    assert_eq!(reply.datagrams[0].adp(), 3);
    assert_eq!(reply.datagrams[2].data, 0x1002u16.to_le_bytes());
    // A logical read with no FMMU configured reaches nobody.
    let reply = round_trip(
        &segment,
        vec![Datagram::new(Command::Lrw, 5, 0, vec![0; 8])],
    );
    assert_eq!(reply.datagrams[0].wkc, 0);
}

#[test]
fn sim_reads_its_eeprom_through_the_sii_registers() {
    let segment = small_segment();
    // Word address 8 (vendor id), read command, then the data register.
    let reply = round_trip(
        &segment,
        vec![
            Datagram::new(Command::Apwr, 0, ap(1, 0x0504), vec![0x08, 0, 0, 0]),
            Datagram::new(Command::Apwr, 1, ap(1, 0x0502), vec![0x00, 0x01]),
            Datagram::new(Command::Aprd, 2, ap(1, 0x0508), vec![0; 8]),
        ],
    );
    let data = &reply.datagrams[2].data;
    assert_eq!(&data[0..4], &VENDOR.to_le_bytes());
    assert_eq!(&data[4..8], &0x20u32.to_le_bytes());
}

#[test]
fn sim_state_machine_refuses_a_skipped_state() {
    let segment = small_segment();
    let reply = round_trip(
        &segment,
        vec![
            Datagram::new(Command::Bwr, 0, 0x0120 << 16, vec![AlState::Op.bits(), 0]),
            Datagram::new(Command::Brd, 1, 0x0130 << 16, vec![0, 0]),
        ],
    );
    assert_eq!(reply.datagrams[1].data[0], 0x11, "INIT with the error bit");
    assert_eq!(segment.state(2).unwrap(), (AlState::Init, 0x0011));
}

#[test]
fn sim_rejects_bad_devices_and_positions() {
    assert_eq!(SimSegment::new([]).unwrap_err(), SimError::Empty);
    assert!(matches!(
        SimSegment::new([SimSubDevice::new("", 1, 1, 0, 0)]),
        Err(SimError::BadName { position: 0, .. })
    ));
    assert!(matches!(
        SimSegment::new([SimSubDevice::new("BIG", 1, 1, 4096, 0)]),
        Err(SimError::TooLarge { position: 0, .. })
    ));
    let segment = small_segment();
    assert_eq!(
        segment.outputs(3).unwrap_err(),
        SimError::NoSuchSubDevice {
            position: 3,
            count: 3
        }
    );
    assert_eq!(
        segment.set_inputs(1, &[0; 5]).unwrap_err(),
        SimError::InputLength {
            position: 1,
            expected: 6,
            actual: 5
        }
    );
    assert!(segment.process(&[1, 2, 3]).is_err());
    assert_eq!(segment.stats().malformed, 1);
}

// ---------------------------------------------------------------- bring-up

#[test]
fn bring_up_reaches_op_and_reports_each_subdevice() {
    let (bus, segment) = small_bus();
    let found: Vec<_> = bus
        .subdevices()
        .iter()
        .map(|s| {
            (
                s.position,
                s.name.as_str(),
                s.product_id,
                s.output_bytes,
                s.input_bytes,
                s.state,
            )
        })
        .collect();
    assert_eq!(
        found,
        [
            (0, "TANDEM-CPL", 0x10, 0, 0, AlState::Op),
            (1, "TANDEM-IO", 0x20, 8, 6, AlState::Op),
            (2, "TANDEM-AUX", 0x30, 4, 4, AlState::Op),
        ]
    );
    let stations: Vec<u16> = bus.subdevices().iter().map(|s| s.station_address).collect();
    assert_eq!(stations, [0x1000, 0x1001, 0x1002]);
    for position in 0..3 {
        assert_eq!(segment.state(position).unwrap(), (AlState::Op, 0));
    }
    assert_eq!(bus.stats().expected_wkc, 6);
    assert_eq!(bus.name(), "ethercat sim sim0");
}

#[test]
fn dropping_the_backend_takes_the_segment_to_init() {
    let (bus, segment) = small_bus();
    drop(bus);
    for position in 0..3 {
        assert_eq!(segment.state(position).unwrap().0, AlState::Init);
    }
}

#[test]
fn a_wrong_product_at_a_position_fails_bring_up() {
    let mut config = small_config();
    config.subdevices[2].product_id = 0x31;
    let e = bring_up_error(small_segment(), config);
    assert_eq!(
        e,
        EthercatError::IdentityMismatch {
            position: 2,
            expected_name: "TANDEM-AUX".to_owned(),
            expected_vendor: VENDOR,
            expected_product: 0x31,
            found_name: "TANDEM-AUX".to_owned(),
            found_vendor: VENDOR,
            found_product: 0x30,
        }
    );
}

#[test]
fn a_missing_subdevice_fails_bring_up() {
    let segment = SimSegment::new([
        SimSubDevice::new("TANDEM-CPL", VENDOR, 0x10, 0, 0),
        SimSubDevice::new("TANDEM-IO", VENDOR, 0x20, 8, 6),
    ])
    .unwrap();
    let e = bring_up_error(segment, small_config());
    assert_eq!(
        e,
        EthercatError::CountMismatch {
            found: 2,
            expected: 3,
            names: "TANDEM-CPL, TANDEM-IO".to_owned()
        }
    );
}

#[test]
fn a_mapping_past_the_subdevice_pdi_fails_bring_up() {
    let mut config = small_config();
    config.subdevices[2].inputs = vec![range(2, 12, 4)];
    let e = bring_up_error(small_segment(), config);
    assert_eq!(
        e,
        EthercatError::PdiTooShort {
            position: 2,
            name: "TANDEM-AUX".to_owned(),
            direction: Direction::Input,
            available: 4,
            needed: 6,
        }
    );
}

#[test]
fn a_subdevice_refusing_safe_op_is_named_with_its_state_and_code() {
    let segment = small_segment();
    segment
        .refuse_state(1, Some((AlState::SafeOp, 0x001D)))
        .unwrap();
    let e = bring_up_error(segment, small_config());
    match e {
        EthercatError::StateTransition {
            position,
            name,
            target,
            state,
            code,
        } => {
            assert_eq!((position, name.as_str()), (1, "TANDEM-IO"));
            assert_eq!((target, state), (AlState::SafeOp, AlState::PreOp));
            let code = code.unwrap();
            assert!(code.starts_with("0x001d"), "{code}");
        }
        other => panic!("expected a state transition error, got {other}"),
    }
}

#[test]
fn a_subdevice_refusing_pre_op_or_op_is_named() {
    for (position, refused, stuck_in) in [
        (2, AlState::PreOp, AlState::Init),
        (0, AlState::Op, AlState::SafeOp),
    ] {
        let segment = small_segment();
        segment
            .refuse_state(position, Some((refused, 0x0011)))
            .unwrap();
        let e = bring_up_error(segment, small_config());
        assert!(
            matches!(
                e,
                EthercatError::StateTransition { position: p, target, state, .. }
                    if p == position as u16 && target == refused && state == stuck_in
            ),
            "refusing {refused}: {e}"
        );
    }
}

#[test]
fn a_segment_that_never_answers_is_no_response() {
    let segment = small_segment();
    segment.drop_frames(u64::MAX);
    let config = EthercatConfig {
        pdu_timeout: Duration::from_millis(20),
        ..small_config()
    };
    assert_eq!(
        bring_up_error(segment, config),
        EthercatError::NoResponse {
            interface: "sim0".to_owned(),
            timeout: Duration::from_millis(20)
        }
    );
}

#[test]
fn bring_up_is_bounded_even_when_a_state_change_would_wait_longer() {
    let segment = small_segment();
    segment
        .refuse_state(1, Some((AlState::PreOp, 0x0011)))
        .unwrap();
    let config = EthercatConfig {
        state_timeout: Duration::from_secs(60),
        bring_up_timeout: Duration::from_millis(50),
        ..small_config()
    };
    assert_eq!(
        bring_up_error(segment, config),
        EthercatError::BringUpTimeout {
            after: Duration::from_millis(50)
        }
    );
}

#[test]
fn an_interface_that_does_not_exist_is_a_clear_error() {
    let config = EthercatConfig {
        interface: "tandem-none0".to_owned(),
        ..small_config()
    };
    let e = EthercatBackend::open(&small_layout(), config).unwrap_err();
    // As root the socket opens and binding the interface fails; without
    // CAP_NET_RAW the socket itself is refused.
    assert!(
        matches!(
            &e,
            EthercatError::Interface { interface, .. } | EthercatError::Permission { interface, .. }
                if interface == "tandem-none0"
        ),
        "{e}"
    );
}

// ------------------------------------------------------------------ the cycle

#[test]
fn outputs_reach_the_subdevices_and_inputs_come_back() {
    let (mut bus, segment) = small_bus();
    let outputs: Vec<u8> = (1..=16).collect();
    segment
        .set_inputs(1, &[0xA0, 0xA1, 0xA2, 0xA3, 0xA4, 0xA5])
        .unwrap();
    segment.set_inputs(2, &[0xB0, 0xB1, 0xB2, 0xB3]).unwrap();
    let inputs = exchange(&mut bus, &outputs).unwrap();
    // Image 0..4 and 8..12 to the IO module, 4..8 to the auxiliary one.
    assert_eq!(segment.outputs(1).unwrap(), [1, 2, 3, 4, 9, 10, 11, 12]);
    assert_eq!(segment.outputs(2).unwrap(), [5, 6, 7, 8]);
    assert_eq!(
        inputs,
        [
            0, 0, 0xA0, 0xA1, 0xA2, 0xA3, 0xA4, 0xA5, 0, 0, 0, 0, 0xB0, 0xB1, 0xB2, 0xB3
        ]
    );
    // New values come through on the next exchange.
    segment.set_inputs(2, &[1, 2, 3, 4]).unwrap();
    let inputs = exchange(&mut bus, &[0u8; 16]).unwrap();
    assert_eq!(&inputs[12..16], &[1, 2, 3, 4]);
    assert_eq!(segment.outputs(1).unwrap(), [0u8; 8]);
    let stats = bus.stats();
    assert!(stats.cycles >= 2 && stats.faulty_cycles == 0, "{stats:?}");
    assert!(bus.timing().round_trip.samples >= 2);
}

#[test]
fn areas_of_the_wrong_size_are_refused() {
    let (mut bus, _segment) = small_bus();
    let mut inputs = vec![0u8; 16];
    assert!(matches!(
        bus.exchange(&[0u8; 15], &mut inputs),
        Err(DeviceError::AreaSize {
            direction: Direction::Output,
            expected: 16,
            actual: 15,
            ..
        })
    ));
}

#[test]
fn a_missing_working_counter_increment_is_reported_with_the_cycle() {
    let (mut bus, segment) = small_bus();
    exchange(&mut bus, &[0u8; 16]).unwrap();
    segment.skip_wkc(2, 1).unwrap();
    let e = exchange(&mut bus, &[0u8; 16]).unwrap_err();
    let Some(ExchangeError { first, .. }) = e.bus_source::<ExchangeError>() else {
        panic!("expected a bus error, got {e}");
    };
    assert!(
        matches!(
            first,
            EthercatError::WorkingCounter {
                expected: 6,
                actual: 3,
                ..
            }
        ),
        "{first}"
    );
    assert!(
        e.to_string().contains("working counter 3, expected 6"),
        "{e}"
    );
    match bus.last_error() {
        Some(EthercatError::WorkingCounter {
            cycle,
            expected: 6,
            actual: 3,
        }) => assert!(*cycle >= 1),
        other => panic!("expected a working counter error, got {other:?}"),
    }
    // One bad cycle only: the next exchange is clean again.
    exchange(&mut bus, &[0u8; 16]).unwrap();
    assert!(bus.last_error().is_none());
}

#[test]
fn a_subdevice_that_stops_answering_is_named_on_the_next_exchange() {
    let (mut bus, segment) = small_bus();
    exchange(&mut bus, &[0u8; 16]).unwrap();
    segment.disconnect(1).unwrap();
    // The first exchange after it went silent reports it, and every one
    // after it while it stays silent.
    for _ in 0..3 {
        exchange(&mut bus, &[0u8; 16]).unwrap_err();
        match bus.last_error() {
            Some(EthercatError::NotOperational {
                position: 1,
                name,
                state: AlState::Other(0),
                expected_wkc: 6,
                actual_wkc: 3,
                ..
            }) => assert_eq!(name, "TANDEM-IO"),
            other => panic!("expected subdevice 1 not operational, got {other:?}"),
        }
    }
    segment.reconnect(1).unwrap();
    // Faults of cycles before the reconnect may still be pending once.
    let mut recovered = false;
    for _ in 0..3 {
        if exchange(&mut bus, &[0u8; 16]).is_ok() {
            recovered = true;
            break;
        }
    }
    assert!(recovered, "last error {:?}", bus.last_error());
}

#[test]
fn a_lost_frame_fails_the_cycle_that_sent_it() {
    let segment = small_segment();
    let config = EthercatConfig {
        pdu_timeout: Duration::from_millis(20),
        ..small_config()
    };
    let mut bus = EthercatBackend::simulated(&small_layout(), config, segment.clone()).unwrap();
    exchange(&mut bus, &[0u8; 16]).unwrap();
    segment.drop_frames(1);
    let mut failed = false;
    // The lost frame is the next cycle's; at most two exchanges see it.
    for _ in 0..2 {
        if exchange(&mut bus, &[0u8; 16]).is_err() {
            failed = true;
            break;
        }
    }
    assert!(failed);
    assert!(
        matches!(bus.last_error(), Some(EthercatError::CycleFailed { detail, .. }) if detail.contains("timeout")),
        "{:?}",
        bus.last_error()
    );
    assert_eq!(segment.stats().dropped, 1);
    exchange(&mut bus, &[0u8; 16]).unwrap();
}

#[test]
fn no_completed_cycle_within_the_limit_is_stale_not_old_inputs() {
    let segment = small_segment();
    let config = EthercatConfig {
        stale_cycles: 20,
        pdu_timeout: Duration::from_secs(1),
        ..small_config()
    };
    let mut bus = EthercatBackend::simulated(&small_layout(), config, segment.clone()).unwrap();
    segment.set_inputs(2, &[7, 7, 7, 7]).unwrap();
    // With the short limit a host that stalls the bus thread can make even
    // this exchange stale; the good inputs must arrive within a few tries.
    let good = (0..100)
        .find_map(|_| exchange(&mut bus, &[0u8; 16]).ok())
        .unwrap();
    assert_eq!(&good[12..16], &[7, 7, 7, 7]);
    segment.drop_frames(u64::MAX);
    let mut inputs = vec![0xEEu8; 16];
    let e = bus.exchange(&[0u8; 16], &mut inputs).unwrap_err();
    assert!(matches!(e, DeviceError::Bus { .. }));
    assert!(
        matches!(
            bus.last_error(),
            Some(EthercatError::Stale {
                cycles: 20,
                last_good_cycle: Some(_),
                ..
            })
        ),
        "{:?}",
        bus.last_error()
    );
    assert_eq!(
        inputs,
        vec![0xEEu8; 16],
        "a stale exchange leaves the inputs alone"
    );
    segment.drop_frames(0);
}

// --------------------------------------------------------------- bad config

fn invalid(config: EthercatConfig) -> EthercatError {
    let e = config.validate(&small_layout()).unwrap_err();
    // The constructor runs the same check before touching the bus.
    assert_eq!(
        EthercatBackend::simulated(&small_layout(), config, small_segment()).unwrap_err(),
        e
    );
    e
}

#[test]
fn config_errors_name_the_problem() {
    assert_eq!(
        invalid(EthercatConfig::new("x")),
        EthercatError::NoSubDevices
    );

    let mut c = small_config();
    c.subdevices[2].position = 1;
    assert_eq!(
        invalid(c),
        EthercatError::BadPosition {
            position: 1,
            count: 3,
            problem: "listed twice"
        }
    );

    let mut c = small_config();
    c.subdevices[2].position = 5;
    assert!(matches!(
        invalid(c),
        EthercatError::BadPosition {
            position: 5,
            problem: "out of range",
            ..
        }
    ));

    let mut c = small_config();
    c.subdevices[1].inputs.push(range(6, 0, 0));
    assert_eq!(
        invalid(c),
        EthercatError::EmptyRange {
            position: 1,
            direction: Direction::Input,
            index: 1
        }
    );

    let mut c = small_config();
    c.subdevices[2].outputs = vec![range(0, 14, 4)];
    assert_eq!(
        invalid(c),
        EthercatError::OutOfImage {
            position: 2,
            direction: Direction::Output,
            index: 0,
            image_offset: 14,
            len: 4,
            area_len: 16
        }
    );

    let mut c = small_config();
    c.subdevices[2].outputs = vec![range(0, usize::MAX, 2)];
    assert!(matches!(invalid(c), EthercatError::OutOfImage { .. }));

    let mut c = small_config();
    c.subdevices[2].outputs = vec![range(0, 2, 4)];
    assert_eq!(
        invalid(c),
        EthercatError::ImageOverlap {
            direction: Direction::Output,
            byte: 2,
            first: 1,
            second: 2
        }
    );

    let mut c = small_config();
    c.subdevices[1].outputs = vec![range(0, 0, 4), range(2, 8, 4)];
    assert_eq!(
        invalid(c),
        EthercatError::PdiOverlap {
            position: 1,
            direction: Direction::Output,
            byte: 2
        }
    );

    let mut c = small_config();
    c.subdevices[1].outputs = vec![range(2000, 0, 4)];
    assert!(matches!(
        invalid(c),
        EthercatError::OutOfPdi {
            position: 1,
            end: 2004,
            ..
        }
    ));

    for (c, what) in [
        (
            EthercatConfig {
                cycle: Duration::ZERO,
                ..small_config()
            },
            "cycle",
        ),
        (
            EthercatConfig {
                stale_cycles: 0,
                ..small_config()
            },
            "stale_cycles",
        ),
        (
            EthercatConfig {
                pdu_timeout: Duration::from_secs(3600),
                ..small_config()
            },
            "pdu_timeout",
        ),
    ] {
        assert!(
            matches!(invalid(c), EthercatError::OutOfRange { what: w, .. } if w == what),
            "{what}"
        );
    }

    assert_eq!(
        small_config()
            .validate(&small_layout().with_byte_order(ByteOrder::Big))
            .unwrap_err(),
        EthercatError::BigEndian
    );

    let mut c = small_config();
    c.subdevices = (0..17).map(|p| SubDeviceMap::new(p, "X", 1, 1)).collect();
    assert_eq!(
        invalid(c),
        EthercatError::TooManySubDevices { count: 17, max: 16 }
    );
}

#[test]
fn config_reads_from_toml_with_durations_and_refuses_unknown_fields() {
    let text = r#"
        interface = "enp3s0"
        cycle = "500us"
        pdu_timeout = 20
        [[subdevices]]
        position = 0
        name = "TANDEM-IO"
        vendor_id = 0x0E5A
        product_id = 0x20
        outputs = [{ pdi_offset = 0, image_offset = 0, len = 8 }]
    "#;
    let c: EthercatConfig = toml::from_str(text).unwrap();
    assert_eq!(c.cycle, Duration::from_micros(500));
    assert_eq!(c.pdu_timeout, Duration::from_millis(20));
    assert_eq!(c.state_timeout, Duration::from_secs(5));
    assert_eq!(c.subdevices[0].outputs, [range(0, 0, 8)]);
    // Written back, it reads the same.
    let again: EthercatConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
    assert_eq!(again, c);

    for bad in [
        text.replace("cycle = \"500us\"", "cycle = \"fast\""),
        text.replace("cycle = \"500us\"", "cycle = -1"),
        text.replace("len = 8", "len = 8, bits = 3"),
        text.replace(
            "interface = \"enp3s0\"",
            "interface = \"enp3s0\"\nwatchdog = 1",
        ),
    ] {
        assert!(toml::from_str::<EthercatConfig>(&bad).is_err(), "{bad}");
    }
}

// ----------------------------------------------------------- the cell's devices

#[test]
fn a_pressure_foot_clamp_reaches_the_subdevice_and_its_reply_comes_back() {
    let layout = cell_layout().unwrap();
    let at = |name: &str| layout.signal(name).unwrap().offset_bytes;
    // Robot 1's end effector module carries its foot (8 out, 12 in) and
    // spindle (20 out, 16 in).
    let segment = SimSegment::new([
        SimSubDevice::new("TANDEM-CPL", VENDOR, 0x10, 0, 0),
        SimSubDevice::new("TANDEM-EE1", VENDOR, 0x40, 28, 28),
    ])
    .unwrap();
    let config = EthercatConfig {
        stale_cycles: 2000,
        subdevices: vec![
            SubDeviceMap::new(0, "TANDEM-CPL", VENDOR, 0x10),
            SubDeviceMap {
                outputs: vec![
                    range(0, at("foot1.clamp"), 8),
                    range(8, at("spindle1.drill"), 20),
                ],
                inputs: vec![
                    range(0, at("foot1.clamped"), 12),
                    range(12, at("spindle1.busy"), 16),
                ],
                ..SubDeviceMap::new(1, "TANDEM-EE1", VENDOR, 0x40)
            },
        ],
        ..EthercatConfig::new("sim-cell")
    };
    let bus = EthercatBackend::simulated(&layout, config, segment.clone()).unwrap();
    let mut d = Devices::new(&layout, bus).unwrap();
    let r1 = RobotId::One.index();

    d.foot[r1].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle().unwrap();
    let out = segment.outputs(1).unwrap();
    assert_eq!(out[0] & 0b01, 1, "clamp bit");
    assert_eq!(f32::from_le_bytes(out[4..8].try_into().unwrap()), 1000.0);

    // The foot answers: clamped at 1001 N on a 6.35 mm stack.
    let mut foot = ProcessImage::new(&layout);
    foot.set_input("foot1.clamped", true).unwrap();
    foot.set_input("foot1.force_n", 1001.0_f32).unwrap();
    foot.set_input("foot1.stack_mm", 6.35_f32).unwrap();
    let base = at("foot1.clamped");
    let mut reply = foot.inputs()[base..base + 12].to_vec();
    reply.extend_from_slice(&[0u8; 16]);
    segment.set_inputs(1, &reply).unwrap();
    let n = d
        .cycle_until(10, "clamp", |d| {
            d.foot[r1].clamped_within(&d.image, 950.0, 1050.0)
        })
        .unwrap();
    assert!(n >= 1);
    assert_eq!(d.foot[r1].stack_mm(&d.image).unwrap(), Some(6.35));

    // The SubDevice drops out: the cycle fails with the bus error.
    segment.disconnect(1).unwrap();
    assert!(matches!(d.cycle(), Err(DeviceError::Bus { .. })));
}
