//! The device layer's own integration tests: layouts (checks, files),
//! signal access by type and direction, byte orders, and the device handles'
//! binding. The devices' behaviour against simulated devices is tested in
//! `devices-sim`.
#![allow(clippy::unwrap_used)]

use devices::process_image::MAX_AREA_BYTES;
use devices::{
    Backend, ByteOrder, DeviceError, Devices, Direction, ImageError, Layout, LayoutError,
    ProcessImage, Signal, SignalKind, Value, cell_layout,
};
use proptest::prelude::*;

/// A bus on which no device answers.
struct Silent;

impl Backend for Silent {
    fn exchange(&mut self, _outputs: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
        inputs.fill(0);
        Ok(())
    }
    fn name(&self) -> &str {
        "silent"
    }
}

fn sig(name: &str, kind: SignalKind, direction: Direction, offset: usize, bit: u8) -> Signal {
    Signal::new(name, kind, direction, offset, bit)
}

// ------------------------------------------------------------------- layouts

#[test]
fn layout_rejects_overlapping_words() {
    let err = Layout::new(
        0,
        8,
        [
            sig("a", SignalKind::F32, Direction::Output, 0, 0),
            sig("b", SignalKind::U16, Direction::Output, 2, 0),
        ],
    )
    .unwrap_err();
    assert_eq!(
        err,
        LayoutError::Overlap {
            first: "a".into(),
            second: "b".into(),
            direction: Direction::Output,
            byte: 2
        }
    );
}

#[test]
fn layout_rejects_bool_inside_a_word_and_a_shared_bit() {
    let word_then_bool = Layout::new(
        4,
        0,
        [
            sig("w", SignalKind::I32, Direction::Input, 0, 0),
            sig("b", SignalKind::Bool, Direction::Input, 3, 5),
        ],
    );
    assert!(matches!(
        word_then_bool,
        Err(LayoutError::Overlap { byte: 3, .. })
    ));
    let same_bit = Layout::new(
        1,
        0,
        [
            sig("x", SignalKind::Bool, Direction::Input, 0, 4),
            sig("y", SignalKind::Bool, Direction::Input, 0, 4),
        ],
    );
    assert!(matches!(same_bit, Err(LayoutError::Overlap { .. })));
}

#[test]
fn layout_accepts_bools_sharing_a_byte_and_same_offsets_in_both_areas() {
    let layout = Layout::new(
        4,
        4,
        [
            sig("x", SignalKind::Bool, Direction::Input, 0, 0),
            sig("y", SignalKind::Bool, Direction::Input, 0, 7),
            sig("o", SignalKind::F32, Direction::Output, 0, 0),
            sig("w", SignalKind::U16, Direction::Input, 2, 0),
        ],
    )
    .unwrap();
    assert_eq!(layout.signals().len(), 4);
}

#[test]
fn layout_rejects_signals_past_their_area() {
    let err = Layout::new(6, 0, [sig("f", SignalKind::F32, Direction::Input, 4, 0)]).unwrap_err();
    assert!(matches!(
        err,
        LayoutError::OutOfBounds { ref signal, area_len: 6, .. } if signal == "f"
    ));
    // An offset near usize::MAX must not overflow.
    let err = Layout::new(
        0,
        4,
        [sig("g", SignalKind::U16, Direction::Output, usize::MAX, 0)],
    )
    .unwrap_err();
    assert!(matches!(err, LayoutError::OutOfBounds { .. }));
    // Zero-length area.
    let err = Layout::new(0, 0, [sig("h", SignalKind::Bool, Direction::Output, 0, 0)]);
    assert!(matches!(err, Err(LayoutError::OutOfBounds { .. })));
}

#[test]
fn layout_rejects_bad_bits_names_and_sizes() {
    let bit9 = Layout::new(1, 0, [sig("b", SignalKind::Bool, Direction::Input, 0, 9)]);
    assert_eq!(
        bit9.unwrap_err(),
        LayoutError::BitOutOfRange {
            signal: "b".into(),
            bit: 9
        }
    );
    let word_bit = Layout::new(2, 0, [sig("w", SignalKind::U16, Direction::Input, 0, 1)]);
    assert!(matches!(word_bit, Err(LayoutError::BitOnWord { .. })));
    let dup = Layout::new(
        0,
        2,
        [
            sig("d", SignalKind::Bool, Direction::Output, 0, 0),
            sig("d", SignalKind::Bool, Direction::Output, 1, 0),
        ],
    );
    assert_eq!(
        dup.unwrap_err(),
        LayoutError::DuplicateName { name: "d".into() }
    );
    let empty = Layout::new(0, 2, [sig("", SignalKind::Bool, Direction::Output, 0, 0)]);
    assert!(matches!(empty, Err(LayoutError::EmptyName { .. })));
    let huge = Layout::new(MAX_AREA_BYTES + 1, 0, Vec::new());
    assert!(matches!(huge, Err(LayoutError::AreaTooLarge { .. })));
}

#[test]
fn layout_files_go_through_the_same_checks() {
    let layout = cell_layout().unwrap().with_byte_order(ByteOrder::Big);
    let json = serde_json::to_string(&layout).unwrap();
    let back: Layout = serde_json::from_str(&json).unwrap();
    assert_eq!(back, layout);
    let overlapping = r#"{"input_bytes": 4, "output_bytes": 0, "signals": [
        {"name": "a", "kind": "f32", "direction": "input", "offset_bytes": 0},
        {"name": "b", "kind": "bool", "direction": "input", "offset_bytes": 1, "bit": 2}]}"#;
    let err = serde_json::from_str::<Layout>(overlapping).unwrap_err();
    assert!(err.to_string().contains("overlap"), "{err}");
}

#[test]
fn cell_layout_matches_the_documented_block_bases() {
    let layout = cell_layout().unwrap();
    assert_eq!((layout.output_bytes(), layout.input_bytes()), (92, 156));
    let at = |name: &str| layout.signal(name).unwrap().offset_bytes;
    let expected = [
        ("foot1.clamp", 0),
        ("foot2.clamp", 8),
        ("spindle1.drill", 16),
        ("spindle2.drill", 36),
        ("scanner1.trigger", 56),
        ("scanner2.trigger", 60),
        ("emr1.fire", 64),
        ("emr2.fire", 72),
        ("magazine.change", 80),
        ("feeder.feed", 84),
        ("foot1.clamped", 0),
        ("foot2.clamped", 12),
        ("spindle1.busy", 24),
        ("spindle2.busy", 40),
        ("lasers1.valid1", 56),
        ("lasers2.valid1", 76),
        ("scanner1.valid", 96),
        ("scanner2.valid", 108),
        ("emr1.ready", 120),
        ("emr2.ready", 128),
        ("magazine.busy", 136),
        ("feeder.fed", 144),
        ("feeder.remaining", 148),
        ("safety.estop_ok", 152),
        ("safety.guard_ok", 152),
    ];
    for (name, offset) in expected {
        assert_eq!(at(name), offset, "{name}");
    }
}

#[test]
fn the_safety_inputs_read_open_until_the_plc_says_closed_and_stop_a_wait() {
    use devices::{Backend, DeviceError, Devices, SafetyStatus};
    /// A bus whose only device is the safety PLC, with these two bits.
    struct Plc {
        estop_ok: bool,
        guard_ok: bool,
    }
    impl Backend for Plc {
        fn exchange(&mut self, _out: &[u8], inputs: &mut [u8]) -> Result<(), DeviceError> {
            inputs.fill(0);
            inputs[152] = u8::from(self.estop_ok) | (u8::from(self.guard_ok) << 1);
            Ok(())
        }
        fn name(&self) -> &str {
            "plc"
        }
    }
    let layout = cell_layout().unwrap();
    let plc = Plc {
        estop_ok: true,
        guard_ok: true,
    };
    let mut d = Devices::new(&layout, plc).unwrap();
    // A zeroed image (nothing exchanged yet) is an open circuit.
    let before = d.safety.status(&d.image).unwrap();
    assert_eq!(
        before,
        SafetyStatus {
            emergency_stop: true,
            guard_open: true
        }
    );
    d.cycle().unwrap();
    assert!(d.safety.status(&d.image).unwrap().is_closed());
    assert_eq!(d.safety.check(&d.image), Ok(()));
    // A wait on a device ends at once when the circuit opens.
    d.backend_mut().guard_ok = false;
    let r = d.cycle_while_safe(50, "nothing", |_| Ok(false));
    assert_eq!(
        r,
        Err(DeviceError::SafetyStop {
            emergency_stop: false,
            guard_open: true
        })
    );
    assert_eq!(d.cycles(), 2, "stopped on the first cycle that saw it");
    let e = r.unwrap_err().to_string();
    assert!(
        e.contains("guard open (safety door or light curtain)"),
        "{e}"
    );
    d.backend_mut().guard_ok = true;
    d.backend_mut().estop_ok = false;
    let e = d.cycle_while_safe(5, "nothing", |_| Ok(false)).unwrap_err();
    assert_eq!(e.to_string(), "safety circuit open: emergency stop pressed");
    d.backend_mut().estop_ok = true;
    assert!(matches!(
        d.cycle_while_safe(5, "nothing", |_| Ok(false)),
        Err(DeviceError::Timeout { cycles: 5, .. })
    ));
}

// ------------------------------------------------------------ signal access

#[test]
fn type_mismatches_and_wrong_directions_name_the_signal() {
    let layout = cell_layout().unwrap();
    let mut img = ProcessImage::new(&layout);
    assert_eq!(
        img.get::<u16>("foot1.clamp").unwrap_err(),
        ImageError::TypeMismatch {
            signal: "foot1.clamp".into(),
            declared: SignalKind::Bool,
            requested: SignalKind::U16
        }
    );
    assert!(matches!(
        img.set("spindle1.depth_set_mm", 3_i32),
        Err(ImageError::TypeMismatch { ref signal, declared: SignalKind::F32, requested: SignalKind::I32 })
            if signal == "spindle1.depth_set_mm"
    ));
    assert_eq!(
        img.set("foot1.force_n", 1.0_f32).unwrap_err(),
        ImageError::WrongDirection {
            signal: "foot1.force_n".into(),
            declared: Direction::Input,
            required: Direction::Output
        }
    );
    assert!(matches!(
        img.set_input("foot1.force_set_n", 1.0_f32),
        Err(ImageError::WrongDirection { .. })
    ));
    assert!(matches!(
        img.set_value("feeder.type_code", Value::F32(1.0)),
        Err(ImageError::TypeMismatch { .. })
    ));
    assert_eq!(
        img.get::<bool>("nope").unwrap_err(),
        ImageError::UnknownSignal {
            name: "nope".into()
        }
    );
    let msg = img.get::<f32>("emr2.fire").unwrap_err().to_string();
    assert!(msg.contains("emr2.fire") && msg.contains("bool"), "{msg}");
}

#[test]
fn devices_refuse_a_layout_missing_or_mistyping_a_signal() {
    let full = cell_layout().unwrap();
    let without: Vec<Signal> = full
        .signals()
        .iter()
        .filter(|s| s.name != "feeder.remaining")
        .cloned()
        .collect();
    let layout = Layout::new(full.input_bytes(), full.output_bytes(), without).unwrap();
    assert!(Devices::new(&full, Silent).is_ok());
    assert!(matches!(
        Devices::new(&layout, Silent),
        Err(DeviceError::Image(ImageError::UnknownSignal { ref name })) if name == "feeder.remaining"
    ));
    let retyped: Vec<Signal> = full
        .signals()
        .iter()
        .map(|s| {
            let mut s = s.clone();
            if s.name == "foot2.force_n" {
                s.kind = SignalKind::I32;
            }
            s
        })
        .collect();
    let layout = Layout::new(full.input_bytes(), full.output_bytes(), retyped).unwrap();
    assert!(matches!(
        Devices::new(&layout, Silent),
        Err(DeviceError::Image(ImageError::TypeMismatch { .. }))
    ));
}

/// A distinct value of `kind` for the `i`-th signal.
fn value_for(kind: SignalKind, i: usize) -> Value {
    match kind {
        SignalKind::Bool => Value::Bool(!i.is_multiple_of(3)),
        SignalKind::U16 => Value::U16(0xA500 + i as u16),
        SignalKind::I32 => Value::I32(-1_000_000 - i as i32),
        SignalKind::F32 => Value::F32(1.25 + i as f32 * 1000.5),
    }
}

fn set_any(img: &mut ProcessImage, s: &Signal, v: Value) {
    match (s.direction, v) {
        (Direction::Output, v) => img.set_value(&s.name, v).unwrap(),
        (Direction::Input, Value::Bool(b)) => img.set_input(&s.name, b).unwrap(),
        (Direction::Input, Value::U16(x)) => img.set_input(&s.name, x).unwrap(),
        (Direction::Input, Value::I32(x)) => img.set_input(&s.name, x).unwrap(),
        (Direction::Input, Value::F32(x)) => img.set_input(&s.name, x).unwrap(),
    }
}

#[test]
fn every_signal_of_the_cell_layout_round_trips_without_touching_the_others() {
    for order in [ByteOrder::Little, ByteOrder::Big] {
        let layout = cell_layout().unwrap().with_byte_order(order);
        let mut img = ProcessImage::new(&layout);
        for (i, s) in layout.signals().iter().enumerate() {
            set_any(&mut img, s, value_for(s.kind, i));
        }
        for (i, s) in layout.signals().iter().enumerate() {
            assert_eq!(
                img.value(&s.name).unwrap(),
                value_for(s.kind, i),
                "{}",
                s.name
            );
        }
        // Clearing bools one by one leaves every other signal as it was.
        for (i, s) in layout.signals().iter().enumerate() {
            if s.kind == SignalKind::Bool {
                set_any(&mut img, s, Value::Bool(false));
                for (j, t) in layout.signals().iter().enumerate() {
                    let expected = if t.kind == SignalKind::Bool && j <= i {
                        Value::Bool(false)
                    } else {
                        value_for(t.kind, j)
                    };
                    assert_eq!(img.value(&t.name).unwrap(), expected, "{}", t.name);
                }
            }
        }
    }
}

#[test]
fn byte_order_decides_the_wire_bytes() {
    let signals = [
        sig("w", SignalKind::U16, Direction::Output, 0, 0),
        sig("i", SignalKind::I32, Direction::Output, 2, 0),
    ];
    let little = Layout::new(0, 6, signals.clone()).unwrap();
    let big = little.clone().with_byte_order(ByteOrder::Big);
    let mut l = ProcessImage::new(&little);
    let mut b = ProcessImage::new(&big);
    for img in [&mut l, &mut b] {
        img.set("w", 0x1234_u16).unwrap();
        img.set("i", 0x0102_0304_i32).unwrap();
    }
    assert_eq!(l.outputs(), &[0x34, 0x12, 0x04, 0x03, 0x02, 0x01]);
    assert_eq!(b.outputs(), &[0x12, 0x34, 0x01, 0x02, 0x03, 0x04]);
}

proptest! {
    #[test]
    fn typed_values_round_trip(u in any::<u16>(), i in any::<i32>(), f in any::<f32>(), b in any::<bool>(), big in any::<bool>()) {
        let order = if big { ByteOrder::Big } else { ByteOrder::Little };
        let layout = Layout::new(11, 0, [
            sig("u", SignalKind::U16, Direction::Input, 0, 0),
            sig("i", SignalKind::I32, Direction::Input, 2, 0),
            sig("f", SignalKind::F32, Direction::Input, 6, 0),
            sig("b", SignalKind::Bool, Direction::Input, 10, 6),
        ]).unwrap().with_byte_order(order);
        let mut img = ProcessImage::new(&layout);
        img.set_input("u", u).unwrap();
        img.set_input("i", i).unwrap();
        img.set_input("f", f).unwrap();
        img.set_input("b", b).unwrap();
        prop_assert_eq!(img.get::<u16>("u").unwrap(), u);
        prop_assert_eq!(img.get::<i32>("i").unwrap(), i);
        prop_assert_eq!(img.get::<f32>("f").unwrap().to_bits(), f.to_bits());
        prop_assert_eq!(img.get::<bool>("b").unwrap(), b);
    }

    #[test]
    fn arbitrary_signal_lists_never_panic(
        raw in proptest::collection::vec((0usize..4, any::<bool>(), 0usize..24, 0u8..10), 0..12),
        in_len in 0usize..20,
        out_len in 0usize..20,
    ) {
        let kinds = [SignalKind::Bool, SignalKind::U16, SignalKind::I32, SignalKind::F32];
        let signals: Vec<Signal> = raw.iter().enumerate().map(|(n, &(k, input, off, bit))| {
            let dir = if input { Direction::Input } else { Direction::Output };
            sig(&format!("s{n}"), kinds[k], dir, off, bit)
        }).collect();
        if let Ok(layout) = Layout::new(in_len, out_len, signals) {
            let mut img = ProcessImage::new(&layout);
            for (n, s) in layout.signals().iter().enumerate() {
                set_any(&mut img, s, value_for(s.kind, n));
                prop_assert_eq!(img.value(&s.name).unwrap(), value_for(s.kind, n));
            }
        }
    }
}
