//! Tests of the EKI XML dialect (`proto::eki`): round trips of every message
//! both ways (property tests), framing (prefixes, concatenation, size limit),
//! malformed input naming the attribute, and arbitrary bytes never panicking.
//! The configuration file is checked in `eki_config.rs`, not here.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use proto::eki::{
    self, EkiDecoded, EkiError, MAX_MESSAGE, SEQ_MODULUS, decode_from_robot, decode_to_robot,
    encode_from_robot, encode_to_robot,
};
use proto::msg::{OperatingMode, SERVER, VERSION};
use proto::{
    Address, ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand,
    RobotState, Section, Status,
};

// ------------------------------------------------------------ strategies

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |v| v.is_finite()),
        -5000.0..5000.0f64,
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(f64::MAX),
        Just(f64::MIN),
    ]
}

fn robot_address() -> impl Strategy<Value = Address> {
    1..=65534u16
}

fn krl_int() -> impl Strategy<Value = u32> {
    0..=i32::MAX as u32
}

fn text() -> impl Strategy<Value = String> {
    prop_oneof![
        "[a-zA-Z0-9 <>&\"'=/;#\t\r\n\u{e9}\u{4e2d}\u{1F600}-]{0,60}",
        Just("<Robot><Msg/></Robot>&amp;&#10;]]>-->".to_string()),
        Just(String::new()),
    ]
}

fn pose() -> impl Strategy<Value = Kuka> {
    (finite(), finite(), finite(), finite(), finite(), finite())
        .prop_map(|(x, y, z, a, b, c)| Kuka { x, y, z, a, b, c })
}

fn config() -> impl Strategy<Value = Option<ArmConfig>> {
    proptest::option::of(
        (0u8..=ArmConfig::STATUS_MASK, 0u8..=ArmConfig::TURN_MASK)
            .prop_map(|(s, t)| ArmConfig::new(s, t).unwrap()),
    )
}

fn command() -> impl Strategy<Value = Command> {
    prop_oneof![
        (
            krl_int(),
            pose(),
            config(),
            finite(),
            any::<bool>(),
            finite(),
            any::<u64>()
        )
            .prop_map(
                |(move_id, target, config, e1_mm, lin, speed, start_at_us)| Command::Move(
                    MoveCommand {
                        move_id,
                        target,
                        config,
                        e1_mm,
                        motion: if lin {
                            MotionType::Lin
                        } else {
                            MotionType::Ptp
                        },
                        speed,
                        start_at_us,
                    }
                )
            )
            .boxed(),
        (
            krl_int(),
            pose(),
            config(),
            finite(),
            finite(),
            any::<u64>()
        )
            .prop_map(|(move_id, target, config, e1_mm, speed, start_at_us)| {
                Command::LeadLin(MoveCommand {
                    move_id,
                    target,
                    config,
                    e1_mm,
                    motion: MotionType::Lin,
                    speed,
                    start_at_us,
                })
            }),
        (krl_int(), any::<u64>())
            .prop_map(|(move_id, start_at_us)| Command::Follow(FollowCommand {
                move_id,
                start_at_us
            }))
            .boxed(),
        (krl_int(), any::<u64>())
            .prop_map(|(move_id, start_at_us)| Command::Correct(FollowCommand {
                move_id,
                start_at_us
            }))
            .boxed(),
        Just(Command::Stop),
        Just(Command::Hold),
        Just(Command::Resume),
        Just(Command::Ping),
        Just(Command::EndFollow),
    ]
}

/// A server -> robot message, and the address it is encoded for.
fn to_robot_message() -> impl Strategy<Value = (Message, Address)> {
    prop_oneof![
        (robot_address(), command()).prop_map(|(address, command)| (
            Message::Broadcast {
                sections: vec![Section { address, command }]
            },
            address
        )),
        // Several sections: only ours is sent.
        (robot_address(), command(), command()).prop_map(|(address, mine, other)| {
            let other_address = if address == 1 { 2 } else { address - 1 };
            (
                Message::Broadcast {
                    sections: vec![
                        Section {
                            address: other_address,
                            command: other,
                        },
                        Section {
                            address,
                            command: mine,
                        },
                    ],
                },
                address,
            )
        }),
        robot_address().prop_map(|a| (Message::Heartbeat, a)),
        (robot_address(), any::<u64>()).prop_map(|(a, t0_us)| (Message::TimeRequest { t0_us }, a)),
        (robot_address(), krl_int()).prop_map(|(a, heartbeat_ms)| (
            Message::Welcome {
                mac: [7; 32],
                heartbeat_ms
            },
            a
        )),
        (robot_address(), text()).prop_map(|(a, reason)| (Message::Refused { reason }, a)),
    ]
}

fn state() -> impl Strategy<Value = RobotState> {
    prop_oneof![
        Just(RobotState::Idle),
        Just(RobotState::Moving),
        Just(RobotState::Held),
        Just(RobotState::Fault),
    ]
}

fn from_robot_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        any::<[u8; 16]>().prop_map(|nonce| Message::Hello { nonce }),
        Just(Message::Heartbeat),
        (any::<u64>(), krl_int()).prop_map(|(seq, move_id)| Message::Ack { seq, move_id }),
        (krl_int(), any::<u64>(), any::<u64>()).prop_map(|(move_id, started_us, duration_us)| {
            Message::Done {
                move_id,
                started_us,
                duration_us,
            }
        }),
        (
            prop::array::uniform6(finite()),
            pose(),
            finite(),
            state(),
            any::<u16>(),
            prop::option::of(prop::sample::select(OperatingMode::ALL.to_vec()))
        )
            .prop_map(
                |(joints_deg, pose, e1_mm, state, error_code, mode)| Message::Status(Status {
                    joints_deg,
                    pose,
                    e1_mm,
                    state,
                    error_code,
                    mode,
                })
            ),
        (krl_int(), any::<u16>(), text()).prop_map(|(move_id, code, text)| Message::Error {
            move_id,
            code,
            text
        }),
        (any::<u64>(), any::<u64>(), any::<u64>()).prop_map(|(t0_us, t1_us, t2_us)| {
            Message::TimeReply {
                t0_us,
                t1_us,
                t2_us,
            }
        }),
    ]
}

/// What the robot side decodes from a server frame sent to `address`.
fn expected_to_robot(frame: &Frame, address: Address) -> Frame {
    let message = match &frame.message {
        Message::Broadcast { sections } => Message::Broadcast {
            sections: sections
                .iter()
                .filter(|s| s.address == address)
                .copied()
                .collect(),
        },
        Message::Welcome { heartbeat_ms, .. } => Message::Welcome {
            mac: [0; 32],
            heartbeat_ms: *heartbeat_ms,
        },
        other => other.clone(),
    };
    Frame {
        version: VERSION,
        seq: frame.seq % SEQ_MODULUS,
        sender: SERVER,
        timestamp_us: frame.timestamp_us,
        message,
    }
}

/// What the server decodes from a robot frame.
fn expected_from_robot(frame: &Frame) -> Frame {
    let message = match &frame.message {
        Message::Hello { .. } => Message::Hello { nonce: [0; 16] },
        Message::Ack { seq, move_id } => Message::Ack {
            seq: seq % SEQ_MODULUS,
            move_id: *move_id,
        },
        other => other.clone(),
    };
    Frame {
        version: VERSION,
        seq: frame.seq % SEQ_MODULUS,
        message,
        ..frame.clone()
    }
}

fn server_frame(seq: u64, timestamp_us: u64, message: Message) -> Frame {
    Frame {
        version: VERSION,
        seq,
        sender: SERVER,
        timestamp_us,
        message,
    }
}

fn decoded(result: Result<EkiDecoded, EkiError>) -> (Frame, usize) {
    match result.unwrap() {
        EkiDecoded::Frame { frame, len } => (frame, len),
        EkiDecoded::NeedMore => panic!("NeedMore on a whole message"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn to_robot_round_trip(
        (message, address) in to_robot_message(),
        seq in any::<u64>(),
        ts in any::<u64>(),
    ) {
        let frame = server_frame(seq, ts, message);
        let mut out = b"  \r\n".to_vec();
        encode_to_robot(&frame, address, &mut out).unwrap();
        let (back, len) = decoded(decode_to_robot(&out));
        prop_assert_eq!(len, out.len());
        prop_assert_eq!(back, expected_to_robot(&frame, address));
    }

    #[test]
    fn from_robot_round_trip(
        message in from_robot_message(),
        sender in robot_address(),
        seq in any::<u64>(),
        ts in any::<u64>(),
    ) {
        let frame = Frame { version: VERSION, seq, sender, timestamp_us: ts, message };
        let mut out = Vec::new();
        encode_from_robot(&frame, &mut out).unwrap();
        let (back, len) = decoded(decode_from_robot(&out));
        prop_assert_eq!(len, out.len());
        prop_assert_eq!(back, expected_from_robot(&frame));
    }

    #[test]
    fn every_prefix_needs_more(
        (message, address) in to_robot_message(),
        robot in from_robot_message(),
    ) {
        let mut down = Vec::new();
        encode_to_robot(&server_frame(5, 6, message), address, &mut down).unwrap();
        for n in 0..down.len() {
            prop_assert_eq!(decode_to_robot(&down[..n]), Ok(EkiDecoded::NeedMore), "prefix {}", n);
        }
        let mut up = Vec::new();
        let frame = Frame { version: VERSION, seq: 1, sender: 3, timestamp_us: 2, message: robot };
        encode_from_robot(&frame, &mut up).unwrap();
        for n in 0..up.len() {
            prop_assert_eq!(decode_from_robot(&up[..n]), Ok(EkiDecoded::NeedMore), "prefix {}", n);
        }
    }

    #[test]
    fn concatenated_messages_decode_one_by_one(
        messages in prop::collection::vec(from_robot_message(), 1..6),
        gaps in prop::collection::vec("[ \t\r\n]{0,3}", 6),
    ) {
        let mut stream = Vec::new();
        let mut frames = Vec::new();
        for (i, (m, gap)) in messages.into_iter().zip(&gaps).enumerate() {
            stream.extend_from_slice(gap.as_bytes());
            let frame = Frame { version: VERSION, seq: i as u64, sender: 9, timestamp_us: 1000 * i as u64, message: m };
            encode_from_robot(&frame, &mut stream).unwrap();
            frames.push(expected_from_robot(&frame));
        }
        stream.extend_from_slice(b"\r\n");
        let mut buf = &stream[..];
        for want in frames {
            let (got, len) = decoded(decode_from_robot(buf));
            prop_assert_eq!(got, want);
            buf = &buf[len..];
        }
        prop_assert_eq!(decode_from_robot(buf), Ok(EkiDecoded::NeedMore));
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let _ = decode_to_robot(&bytes);
        let _ = decode_from_robot(&bytes);
    }

    #[test]
    fn mutated_messages_never_panic(
        message in from_robot_message(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let frame = Frame { version: VERSION, seq: 1, sender: 3, timestamp_us: 2, message };
        let mut out = Vec::new();
        encode_from_robot(&frame, &mut out).unwrap();
        for (at, byte) in edits {
            let i = at.index(out.len());
            out[i] = byte;
        }
        let _ = decode_from_robot(&out);
        let _ = decode_to_robot(&out);
    }

    #[test]
    fn xml_like_garbage_never_panics(s in "[<>/=\"' a-zA-Z!?\\[\\]&;#-]{0,80}") {
        let _ = decode_to_robot(s.as_bytes());
        let _ = decode_from_robot(s.as_bytes());
    }
}

// ------------------------------------------------------------ fixed cases

fn move_frame() -> Frame {
    server_frame(
        (1 << 31) + 12,
        81_234_500,
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Move(MoveCommand {
                    move_id: 7,
                    target: Kuka {
                        x: 1500.25,
                        y: 0.0,
                        z: 900.0,
                        a: 0.0,
                        b: 90.0,
                        c: 0.0,
                    },
                    config: Some(ArmConfig::new(2, 10).unwrap()),
                    e1_mm: 3000.0,
                    motion: MotionType::Lin,
                    speed: 0.5,
                    start_at_us: 40_000_000,
                }),
            }],
        },
    )
}

#[test]
fn move_is_written_as_documented() {
    let mut out = Vec::new();
    encode_to_robot(&move_frame(), 1, &mut out).unwrap();
    assert_eq!(
        std::str::from_utf8(&out).unwrap(),
        "<Tandem><Cmd Type=\"Move\" Seq=\"12\" Time=\"81234.5\" Addr=\"1\" Id=\"7\" X=\"1500.25\" Y=\"0\" \
         Z=\"900\" A=\"0\" B=\"90\" C=\"0\" S=\"2\" T=\"10\" E1=\"3000\" Motion=\"LIN\" Speed=\"0.5\" \
         StartAt=\"40000\"/></Tandem>"
    );
    // Without a configuration S and T are -1 (the KRL program reads them in every Move).
    let mut frame = move_frame();
    if let Message::Broadcast { sections } = &mut frame.message
        && let Command::Move(m) = &mut sections[0].command
    {
        m.config = None;
    }
    out.clear();
    encode_to_robot(&frame, 1, &mut out).unwrap();
    let text = std::str::from_utf8(&out).unwrap();
    assert!(
        text.contains(" C=\"0\" S=\"-1\" T=\"-1\" E1=\"3000\""),
        "{text}"
    );
    assert_eq!(
        decoded(decode_to_robot(&out)).0,
        expected_to_robot(&frame, 1)
    );
}

/// The Move of [`move_is_written_as_documented`] with `S` and `T` replaced.
fn move_with(s: &str, t: &str) -> Vec<u8> {
    format!(
        "<Tandem><Cmd Type=\"Move\" Seq=\"12\" Time=\"1\" Addr=\"1\" Id=\"7\" X=\"1\" Y=\"0\" \
         Z=\"900\" A=\"0\" B=\"90\" C=\"0\" S=\"{s}\" T=\"{t}\" E1=\"3000\" Motion=\"LIN\" Speed=\"0.5\" \
         StartAt=\"40000\"/></Tandem>"
    )
    .into_bytes()
}

#[test]
fn arm_configurations_are_read_and_checked() {
    let config_of = |xml: &[u8]| match decoded(decode_to_robot(xml)).0.message {
        Message::Broadcast { sections } => match sections[0].command {
            Command::Move(m) => m.config,
            other => panic!("{other:?}"),
        },
        other => panic!("{other:?}"),
    };
    assert_eq!(config_of(&move_with("-1", "-1")), None);
    assert_eq!(config_of(&move_with(" -1.0 ", "-1")), None);
    assert_eq!(
        config_of(&move_with("6", "50")),
        Some(ArmConfig::new(6, 50).unwrap())
    );
    assert_eq!(
        config_of(&move_with("7", "63")),
        Some(ArmConfig::new(7, 63).unwrap())
    );
    for (s, t, tag) in [
        ("8", "0", "Tandem/Cmd/@S"),
        ("16", "0", "Tandem/Cmd/@S"),
        ("-2", "0", "Tandem/Cmd/@S"),
        ("1.5", "0", "Tandem/Cmd/@S"),
        ("0", "64", "Tandem/Cmd/@T"),
        ("0", "-3", "Tandem/Cmd/@T"),
        // Both or neither.
        ("2", "-1", "Tandem/Cmd/@T"),
        ("-1", "2", "Tandem/Cmd/@T"),
    ] {
        match decode_to_robot(&move_with(s, t)) {
            Err(EkiError::OutOfRange { tag: got, .. }) => assert_eq!(got, tag, "S={s} T={t}"),
            other => panic!("S={s} T={t}: {other:?}"),
        }
    }
    assert!(matches!(
        decode_to_robot(&move_with("two", "0")),
        Err(EkiError::BadNumber {
            tag: "Tandem/Cmd/@S",
            ..
        })
    ));
}

#[test]
fn robot_style_numbers_are_read() {
    // What a KRL program may write: integers, padded values, exponents.
    let xml = b"<Robot>\r\n  <Msg Type=\"Done\" Addr=\" 2 \" Seq=\"3.0\" Time=\"1.5E3\" Id=\"+7\" \
                Started=\"12.3456\" Duration=\"0.0004\" A1=\"\" State=\"\" Extra=\"x\"/>\r\n</Robot>";
    let (frame, len) = decoded(decode_from_robot(xml));
    assert_eq!(len, xml.len());
    assert_eq!(frame.sender, 2);
    assert_eq!(frame.seq, 3);
    assert_eq!(frame.timestamp_us, 1_500_000);
    assert_eq!(
        frame.message,
        Message::Done {
            move_id: 7,
            started_us: 12_346,
            duration_us: 0
        }
    );
}

#[test]
fn prolog_and_comments_are_accepted() {
    let xml = b"<?xml version=\"1.0\"?><!-- hi --><Robot><!-- c --><Msg Type=\"Heartbeat\" Addr=\"4\" Seq=\"0\" Time=\"0\"></Msg></Robot>";
    let (frame, _) = decoded(decode_from_robot(xml));
    assert_eq!(frame.message, Message::Heartbeat);
    assert_eq!(frame.sender, 4);
}

#[test]
fn broadcast_without_our_section_or_with_two_is_refused() {
    let frame = move_frame();
    assert_eq!(
        encode_to_robot(&frame, 2, &mut Vec::new()),
        Err(EkiError::NoSection { address: 2 })
    );
    let mut twice = frame.clone();
    if let Message::Broadcast { sections } = &mut twice.message {
        let s = sections[0];
        sections.push(s);
    }
    assert_eq!(
        encode_to_robot(&twice, 1, &mut Vec::new()),
        Err(EkiError::DuplicateSection {
            address: 1,
            count: 2
        })
    );
}

#[test]
fn kinds_of_the_other_direction_are_refused() {
    let mut out = Vec::new();
    let ack = Frame {
        version: VERSION,
        seq: 1,
        sender: 1,
        timestamp_us: 0,
        message: Message::Ack { seq: 1, move_id: 0 },
    };
    assert_eq!(
        encode_to_robot(&ack, 1, &mut out),
        Err(EkiError::NotToRobot { message: "Ack" })
    );
    let challenge = server_frame(1, 0, Message::Challenge { nonce: [0; 16] });
    assert_eq!(
        encode_to_robot(&challenge, 1, &mut out),
        Err(EkiError::NotToRobot {
            message: "Challenge"
        })
    );
    assert_eq!(
        encode_from_robot(&challenge, &mut out),
        Err(EkiError::NotFromRobot {
            message: "Challenge"
        })
    );
    let req = server_frame(1, 0, Message::TimeRequest { t0_us: 0 });
    assert_eq!(
        encode_from_robot(&Frame { sender: 1, ..req }, &mut out),
        Err(EkiError::NotFromRobot {
            message: "TimeRequest"
        })
    );
    assert!(out.is_empty());
}

#[test]
fn unrepresentable_values_are_refused_when_encoding() {
    let mut out = Vec::new();
    let mut frame = move_frame();
    if let Message::Broadcast { sections } = &mut frame.message
        && let Command::Move(m) = &mut sections[0].command
    {
        m.target.y = f64::NAN;
    }
    assert!(matches!(
        encode_to_robot(&frame, 1, &mut out),
        Err(EkiError::NotFinite {
            tag: "Tandem/Cmd/@Y",
            ..
        })
    ));
    let mut frame = move_frame();
    if let Message::Broadcast { sections } = &mut frame.message
        && let Command::Move(m) = &mut sections[0].command
    {
        m.move_id = 1 << 31;
    }
    assert!(matches!(
        encode_to_robot(&frame, 1, &mut out),
        Err(EkiError::OutOfRange {
            tag: "Tandem/Cmd/@Id",
            ..
        })
    ));
    let welcome = server_frame(
        1,
        0,
        Message::Welcome {
            mac: [0; 32],
            heartbeat_ms: u32::MAX,
        },
    );
    assert!(matches!(
        encode_to_robot(&welcome, 1, &mut out),
        Err(EkiError::OutOfRange {
            tag: "Tandem/Cmd/@HeartbeatMs",
            ..
        })
    ));
    assert!(matches!(
        encode_to_robot(&server_frame(1, 0, Message::Heartbeat), SERVER, &mut out),
        Err(EkiError::OutOfRange {
            tag: "Tandem/Cmd/@Addr",
            ..
        })
    ));
    let refused = server_frame(
        1,
        0,
        Message::Refused {
            reason: "bell\u{7}".into(),
        },
    );
    assert!(matches!(
        encode_to_robot(&refused, 1, &mut out),
        Err(EkiError::BadText {
            tag: "Tandem/Cmd/@Text",
            ..
        })
    ));
    let status = Frame {
        version: VERSION,
        seq: 1,
        sender: 1,
        timestamp_us: 0,
        message: Message::Status(Status {
            joints_deg: [0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0],
            pose: Kuka::default(),
            e1_mm: 0.0,
            state: RobotState::Idle,
            error_code: 0,
            mode: None,
        }),
    };
    assert!(matches!(
        encode_from_robot(&status, &mut out),
        Err(EkiError::NotFinite {
            tag: "Robot/Msg/@A3",
            ..
        })
    ));
    let hello = Frame {
        version: VERSION,
        seq: 1,
        sender: SERVER,
        timestamp_us: 0,
        message: Message::Hello { nonce: [0; 16] },
    };
    assert!(matches!(
        encode_from_robot(&hello, &mut out),
        Err(EkiError::OutOfRange {
            tag: "Robot/Msg/@Addr",
            ..
        })
    ));
    let long = server_frame(
        1,
        0,
        Message::Refused {
            reason: "x".repeat(MAX_MESSAGE),
        },
    );
    assert!(matches!(
        encode_to_robot(&long, 1, &mut out),
        Err(EkiError::MessageTooLong {
            limit: MAX_MESSAGE,
            ..
        })
    ));
    assert!(out.is_empty(), "nothing is appended on error");
}

/// A valid Status message with one attribute replaced (or removed when `value` is None).
fn status_with(name: &str, value: Option<&str>) -> Vec<u8> {
    let mut attrs = vec![
        ("Type", "Status"),
        ("Addr", "2"),
        ("Seq", "5"),
        ("Time", "100"),
        ("A1", "1"),
        ("A2", "2"),
        ("A3", "3"),
        ("A4", "4"),
        ("A5", "5"),
        ("A6", "6"),
        ("X", "10"),
        ("Y", "20"),
        ("Z", "30"),
        ("A", "40"),
        ("B", "50"),
        ("C", "60"),
        ("E1", "70"),
        ("State", "Moving"),
        ("Err", "0"),
        ("Mode", "EXT"),
    ];
    attrs.retain(|(n, _)| *n != name);
    if let Some(v) = value {
        attrs.push((name, v));
    }
    let body: String = attrs.iter().map(|(n, v)| format!(" {n}=\"{v}\"")).collect();
    format!("<Robot><Msg{body}/></Robot>").into_bytes()
}

#[test]
fn the_status_helper_is_valid() {
    let (frame, _) = decoded(decode_from_robot(&status_with("", None)));
    assert!(
        matches!(frame.message, Message::Status(s) if s.state == RobotState::Moving && s.joints_deg[5] == 6.0)
    );
}

#[test]
fn the_status_carries_the_kuka_operating_mode() {
    for (kuka, mode) in [
        ("T1", Some(OperatingMode::ManualReducedSpeed)),
        ("T2", Some(OperatingMode::ManualHighSpeed)),
        ("AUT", Some(OperatingMode::Automatic)),
        ("EXT", Some(OperatingMode::AutomaticExternal)),
        ("INVALID", None),
    ] {
        let (frame, _) = decoded(decode_from_robot(&status_with("Mode", Some(kuka))));
        let Message::Status(s) = frame.message else {
            panic!("{kuka}: not a status");
        };
        assert_eq!(s.mode, mode, "{kuka}");
    }
    assert!(matches!(
        decode_from_robot(&status_with("Mode", Some("AUTOMATIC"))),
        Err(EkiError::UnknownValue {
            tag: "Robot/Msg/@Mode",
            ..
        })
    ));
}

#[test]
fn missing_attributes_are_named() {
    for name in [
        "Type", "Addr", "Seq", "Time", "A1", "A6", "X", "C", "E1", "State", "Err", "Mode",
    ] {
        let tag = format!("Robot/Msg/@{name}");
        match decode_from_robot(&status_with(name, None)) {
            Err(EkiError::MissingAttribute { tag: t }) => assert_eq!(t, tag),
            other => panic!("{name}: {other:?}"),
        }
    }
    let xml = b"<Tandem><Cmd Type=\"Move\" Seq=\"1\" Time=\"0\" Addr=\"1\" Id=\"1\" X=\"0\" Y=\"0\" Z=\"0\" A=\"0\" B=\"0\" C=\"0\" S=\"-1\" T=\"-1\" E1=\"0\" Motion=\"PTP\" Speed=\"1\"/></Tandem>";
    assert_eq!(
        decode_to_robot(xml),
        Err(EkiError::MissingAttribute {
            tag: "Tandem/Cmd/@StartAt"
        })
    );
    let xml = b"<Tandem><Cmd Type=\"TimeRequest\" Seq=\"1\" Time=\"0\" Addr=\"1\"/></Tandem>";
    assert_eq!(
        decode_to_robot(xml),
        Err(EkiError::MissingAttribute {
            tag: "Tandem/Cmd/@T0"
        })
    );
}

#[test]
fn bad_numbers_are_named() {
    for (name, value) in [
        ("A2", "abc"),
        ("X", "1,5"),
        ("X", ""),
        ("Seq", "0x10"),
        ("Time", "12ms"),
        ("Err", "--1"),
    ] {
        match decode_from_robot(&status_with(name, Some(value))) {
            Err(EkiError::BadNumber { tag, value: v }) => {
                assert_eq!(tag, format!("Robot/Msg/@{name}"));
                assert_eq!(v, value.trim());
            }
            other => panic!("{name}={value}: {other:?}"),
        }
    }
}

#[test]
fn non_finite_numbers_are_named() {
    for (name, value) in [
        ("A4", "NaN"),
        ("Y", "inf"),
        ("E1", "-Infinity"),
        ("B", "1e400"),
        ("Time", "nan"),
    ] {
        match decode_from_robot(&status_with(name, Some(value))) {
            Err(EkiError::NotFinite { tag, .. }) => assert_eq!(tag, format!("Robot/Msg/@{name}")),
            other => panic!("{name}={value}: {other:?}"),
        }
    }
}

#[test]
fn out_of_range_numbers_are_named() {
    for (name, value) in [
        ("Addr", "0"),
        ("Addr", "65535"),
        ("Addr", "1.5"),
        ("Seq", "2147483648"),
        ("Seq", "-1"),
        ("Err", "65536"),
        ("Time", "-5"),
        ("Time", "1e30"),
    ] {
        match decode_from_robot(&status_with(name, Some(value))) {
            Err(EkiError::OutOfRange { tag, .. }) => assert_eq!(tag, format!("Robot/Msg/@{name}")),
            other => panic!("{name}={value}: {other:?}"),
        }
    }
}

#[test]
fn unknown_enumerations_are_named() {
    match decode_from_robot(&status_with("Type", Some("Reboot"))) {
        Err(EkiError::UnknownValue { tag, value }) => {
            assert_eq!(tag, "Robot/Msg/@Type");
            assert_eq!(value, "Reboot");
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        decode_from_robot(&status_with("State", Some("Dancing"))),
        Err(EkiError::UnknownValue {
            tag: "Robot/Msg/@State",
            ..
        })
    ));
    let xml = b"<Tandem><Cmd Type=\"Jump\" Seq=\"1\" Time=\"0\" Addr=\"1\"/></Tandem>";
    assert!(matches!(
        decode_to_robot(xml),
        Err(EkiError::UnknownValue {
            tag: "Tandem/Cmd/@Type",
            ..
        })
    ));
    let mut out = Vec::new();
    encode_to_robot(&move_frame(), 1, &mut out).unwrap();
    let xml = String::from_utf8(out).unwrap().replace("LIN", "CIRC");
    assert!(matches!(
        decode_to_robot(xml.as_bytes()),
        Err(EkiError::UnknownValue {
            tag: "Tandem/Cmd/@Motion",
            ..
        })
    ));
}

#[test]
fn wrong_structure_is_refused() {
    let mut robot = Vec::new();
    encode_from_robot(
        &Frame {
            version: VERSION,
            seq: 1,
            sender: 1,
            timestamp_us: 0,
            message: Message::Heartbeat,
        },
        &mut robot,
    )
    .unwrap();
    // A robot message where a server message is expected, and the other way.
    assert_eq!(
        decode_to_robot(&robot),
        Err(EkiError::WrongRoot {
            expected: "Tandem",
            found: "Robot".into()
        })
    );
    let mut server = Vec::new();
    encode_to_robot(&server_frame(1, 0, Message::Heartbeat), 1, &mut server).unwrap();
    assert_eq!(
        decode_from_robot(&server),
        Err(EkiError::WrongRoot {
            expected: "Robot",
            found: "Tandem".into()
        })
    );
    assert_eq!(
        decode_from_robot(b"<Robot/>"),
        Err(EkiError::MissingElement {
            root: "Robot",
            child: "Msg"
        })
    );
    assert_eq!(
        decode_from_robot(b"<Robot></Robot>"),
        Err(EkiError::MissingElement {
            root: "Robot",
            child: "Msg"
        })
    );
    assert!(matches!(
        decode_from_robot(b"<Robot><Cmd Type=\"Heartbeat\"/></Robot>"),
        Err(EkiError::UnexpectedElement { found, .. }) if found == "Cmd"
    ));
    let two = b"<Robot><Msg Type=\"Heartbeat\" Addr=\"1\" Seq=\"1\" Time=\"0\"/><Msg Type=\"Heartbeat\" Addr=\"1\" Seq=\"1\" Time=\"0\"/></Robot>";
    assert!(matches!(
        decode_from_robot(two),
        Err(EkiError::UnexpectedElement { found, .. }) if found == "Msg"
    ));
    for bad in [
        &b"<Robot><Msg Type=\"Heartbeat\" Addr=\"1\" Seq=\"1\" Time=\"0\"/></Tandem>"[..],
        b"<Robot><Msg Type=\"Heartbeat\" Addr=\"1\" Addr=\"2\" Seq=\"1\" Time=\"0\"/></Robot>",
        b"<Robot><Msg Type=Heartbeat/></Robot>",
        b"<Robot>hello<Msg Type=\"Heartbeat\" Addr=\"1\" Seq=\"1\" Time=\"0\"/></Robot>",
        b"junk<Robot/>",
        b"</Robot>",
        b"<!DOCTYPE x [<!ENTITY a \"b\">]><Robot/>",
        b"<Robot><Msg Type=\"Heart<beat\"/></Robot>",
    ] {
        assert!(
            matches!(decode_from_robot(bad), Err(EkiError::Malformed { .. })),
            "{}: {:?}",
            String::from_utf8_lossy(bad),
            decode_from_robot(bad)
        );
    }
}

#[test]
fn bad_text_is_named() {
    let xml = b"<Robot><Msg Type=\"Error\" Addr=\"1\" Seq=\"1\" Time=\"0\" Id=\"0\" Code=\"3\" Text=\"a &bogus; b\"/></Robot>";
    assert!(matches!(
        decode_from_robot(xml),
        Err(EkiError::BadText {
            tag: "Robot/Msg/@Text",
            ..
        })
    ));
    let xml = b"<Robot><Msg Type=\"Error\" Addr=\"1\" Seq=\"1\" Time=\"0\" Id=\"0\" Code=\"3\" Text=\"\xff\xfe\"/></Robot>";
    assert!(matches!(
        decode_from_robot(xml),
        Err(EkiError::BadText {
            tag: "Robot/Msg/@Text",
            ..
        })
    ));
}

#[test]
fn unclosed_and_too_large() {
    let open = b"<Robot><Msg Type=\"Heartbeat\" Addr=\"1\" Seq=\"1\" Time=\"0\"/>";
    assert_eq!(decode_from_robot(open), Ok(EkiDecoded::NeedMore));
    let mut big = open.to_vec();
    while big.len() < MAX_MESSAGE {
        big.extend_from_slice(b"<!-- padding padding padding -->");
    }
    assert_eq!(
        decode_from_robot(&big),
        Err(EkiError::TooLarge { limit: MAX_MESSAGE })
    );
    // An endless start tag and endless whitespace are refused too.
    let mut tag = b"<Robot a=\"".to_vec();
    tag.resize(MAX_MESSAGE + 1, b'x');
    assert_eq!(
        decode_from_robot(&tag),
        Err(EkiError::TooLarge { limit: MAX_MESSAGE })
    );
    let spaces = vec![b' '; MAX_MESSAGE + 1];
    assert_eq!(
        decode_from_robot(&spaces),
        Err(EkiError::TooLarge { limit: MAX_MESSAGE })
    );
    // A message just under the limit is fine, even after leading whitespace.
    let head =
        b"<Robot><Msg Type=\"Error\" Addr=\"1\" Seq=\"1\" Time=\"0\" Id=\"0\" Code=\"3\" Text=\"";
    let tail = b"\"/></Robot>";
    let mut fits = b"\n\n".to_vec();
    fits.extend_from_slice(head);
    fits.resize(2 + MAX_MESSAGE - tail.len(), b'y');
    fits.extend_from_slice(tail);
    let (frame, len) = decoded(decode_from_robot(&fits));
    assert_eq!(len, fits.len());
    assert!(matches!(frame.message, Message::Error { code: 3, .. }));
}

#[test]
fn errors_name_the_attribute_in_their_text() {
    let err = decode_from_robot(&status_with("A5", Some("NaN"))).unwrap_err();
    assert!(err.to_string().contains("Robot/Msg/@A5"), "{err}");
    let err = decode_from_robot(&status_with("Z", None)).unwrap_err();
    assert!(err.to_string().contains("Robot/Msg/@Z"), "{err}");
}

#[test]
fn tag_lists_have_no_duplicates() {
    let mut r: Vec<_> = eki::RECEIVE_TAGS.iter().map(|(t, _)| *t).collect();
    r.sort_unstable();
    r.dedup();
    assert_eq!(r.len(), eki::RECEIVE_TAGS.len());
    let mut s = eki::SEND_TAGS.to_vec();
    s.sort_unstable();
    s.dedup();
    assert_eq!(s.len(), eki::SEND_TAGS.len());
}

/// The move of [`move_frame`] as the leading robot's LIN of a coordinated move.
fn lead_frame(motion: MotionType) -> Frame {
    let mut frame = move_frame();
    if let Message::Broadcast { sections } = &mut frame.message
        && let Command::Move(m) = sections[0].command
    {
        sections[0].command = Command::LeadLin(MoveCommand { motion, ..m });
    }
    frame
}

#[test]
fn corrected_motion_commands_are_written_as_documented() {
    let mut out = Vec::new();
    encode_to_robot(&lead_frame(MotionType::Lin), 1, &mut out).unwrap();
    assert_eq!(
        std::str::from_utf8(&out).unwrap(),
        "<Tandem><Cmd Type=\"LeadLin\" Seq=\"12\" Time=\"81234.5\" Addr=\"1\" Id=\"7\" X=\"1500.25\" Y=\"0\" \
         Z=\"900\" A=\"0\" B=\"90\" C=\"0\" S=\"2\" T=\"10\" E1=\"3000\" Speed=\"0.5\" \
         StartAt=\"40000\"/></Tandem>"
    );
    assert_eq!(
        decoded(decode_to_robot(&out)).0,
        expected_to_robot(&lead_frame(MotionType::Lin), 1)
    );
    let follow = server_frame(
        5,
        1_000,
        Message::Broadcast {
            sections: vec![Section {
                address: 2,
                command: Command::Follow(FollowCommand {
                    move_id: 9,
                    start_at_us: 2_500_500,
                }),
            }],
        },
    );
    out.clear();
    encode_to_robot(&follow, 2, &mut out).unwrap();
    assert_eq!(
        std::str::from_utf8(&out).unwrap(),
        "<Tandem><Cmd Type=\"Follow\" Seq=\"5\" Time=\"1\" Addr=\"2\" Id=\"9\" StartAt=\"2500.5\"/></Tandem>"
    );
    assert_eq!(
        decoded(decode_to_robot(&out)).0,
        expected_to_robot(&follow, 2)
    );
    let end = server_frame(
        6,
        2_000,
        Message::Broadcast {
            sections: vec![Section {
                address: 2,
                command: Command::EndFollow,
            }],
        },
    );
    out.clear();
    encode_to_robot(&end, 2, &mut out).unwrap();
    assert_eq!(
        std::str::from_utf8(&out).unwrap(),
        "<Tandem><Cmd Type=\"EndFollow\" Seq=\"6\" Time=\"2\" Addr=\"2\"/></Tandem>"
    );
    assert_eq!(decoded(decode_to_robot(&out)).0, expected_to_robot(&end, 2));
    let correct = server_frame(
        7,
        3_000,
        Message::Broadcast {
            sections: vec![Section {
                address: 2,
                command: Command::Correct(FollowCommand {
                    move_id: 10,
                    start_at_us: 0,
                }),
            }],
        },
    );
    out.clear();
    encode_to_robot(&correct, 2, &mut out).unwrap();
    assert_eq!(
        std::str::from_utf8(&out).unwrap(),
        "<Tandem><Cmd Type=\"Correct\" Seq=\"7\" Time=\"3\" Addr=\"2\" Id=\"10\" StartAt=\"0\"/></Tandem>"
    );
    assert_eq!(
        decoded(decode_to_robot(&out)).0,
        expected_to_robot(&correct, 2)
    );
}

#[test]
fn a_lead_ptp_and_a_follow_without_its_start_are_refused() {
    let mut out = b"kept".to_vec();
    assert!(matches!(
        encode_to_robot(&lead_frame(MotionType::Ptp), 1, &mut out),
        Err(EkiError::OutOfRange {
            tag: "Tandem/Cmd/@Motion",
            ..
        })
    ));
    assert_eq!(out, b"kept");
    let xml = b"<Tandem><Cmd Type=\"Follow\" Seq=\"1\" Time=\"0\" Addr=\"1\" Id=\"4\"/></Tandem>";
    assert_eq!(
        decode_to_robot(xml),
        Err(EkiError::MissingAttribute {
            tag: "Tandem/Cmd/@StartAt"
        })
    );
    let xml = b"<Tandem><Cmd Type=\"LeadLin\" Seq=\"1\" Time=\"0\" Addr=\"1\" X=\"0\" Y=\"0\" Z=\"0\" A=\"0\" B=\"0\" C=\"0\" S=\"-1\" T=\"-1\" E1=\"0\" Speed=\"1\" StartAt=\"0\"/></Tandem>";
    assert_eq!(
        decode_to_robot(xml),
        Err(EkiError::MissingAttribute {
            tag: "Tandem/Cmd/@Id"
        })
    );
}
