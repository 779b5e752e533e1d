//! Tests of `proto::binary`: round trips of every message kind (directly and
//! through a `Session`), incomplete input, altered input, arbitrary input,
//! limits and field validation. The handshake and session refusals are in
//! `tests/auth.rs`.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use proto::auth::{Role, Session, SessionKeys};
use proto::binary::{
    self, DecodeError, Decoded, EncodeError, HEADER_LEN, MAX_PAYLOAD, MAX_SECTIONS, MAX_STRING,
    TAG_LEN,
};
use proto::msg::{OperatingMode, SERVER, VERSION};
use proto::{
    ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand, RobotState,
    Section, Status,
};

const KEY: [u8; 32] = [0x42; 32];

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |v| v.is_finite()),
        -5000.0f64..5000.0,
        Just(0.0),
        Just(-0.0),
        Just(f64::MAX),
        Just(f64::MIN_POSITIVE),
    ]
}

fn speed() -> impl Strategy<Value = f64> {
    prop_oneof![
        (1u32..=1_000_000).prop_map(|n| f64::from(n) / 1e6),
        Just(1.0),
        Just(f64::MIN_POSITIVE)
    ]
}

fn text() -> impl Strategy<Value = String> {
    // At most 256 chars of at most 4 bytes each: within MAX_STRING.
    proptest::collection::vec(any::<char>(), 0..=256).prop_map(String::from_iter)
}

fn pose() -> impl Strategy<Value = Kuka> {
    proptest::array::uniform6(finite()).prop_map(|[x, y, z, a, b, c]| Kuka { x, y, z, a, b, c })
}

fn config() -> impl Strategy<Value = Option<ArmConfig>> {
    proptest::option::of(
        (0u8..=ArmConfig::STATUS_MASK, 0u8..=ArmConfig::TURN_MASK)
            .prop_map(|(s, t)| ArmConfig::new(s, t).unwrap()),
    )
}

fn moves() -> impl Strategy<Value = Command> {
    (
        any::<u32>(),
        pose(),
        config(),
        finite(),
        any::<bool>(),
        speed(),
        any::<u64>(),
    )
        .prop_map(
            |(move_id, target, config, e1_mm, lin, speed, start_at_us)| {
                Command::Move(MoveCommand {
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
                })
            },
        )
}

fn command() -> impl Strategy<Value = Command> {
    let mv = moves();
    let lead = moves().prop_map(|c| match c {
        Command::Move(m) => Command::LeadLin(MoveCommand {
            motion: MotionType::Lin,
            ..m
        }),
        other => other,
    });
    let follow = (any::<u32>(), any::<u64>()).prop_map(|(move_id, start_at_us)| {
        Command::Follow(FollowCommand {
            move_id,
            start_at_us,
        })
    });
    let correct = (any::<u32>(), any::<u64>()).prop_map(|(move_id, start_at_us)| {
        Command::Correct(FollowCommand {
            move_id,
            start_at_us,
        })
    });
    prop_oneof![
        4 => mv,
        2 => lead,
        2 => follow,
        2 => correct,
        1 => Just(Command::Stop),
        1 => Just(Command::Hold),
        1 => Just(Command::Resume),
        1 => Just(Command::Ping),
        1 => Just(Command::EndFollow),
    ]
}

fn sections(max: usize) -> impl Strategy<Value = Vec<Section>> {
    proptest::collection::vec(
        (1u16..=65534, command()).prop_map(|(address, command)| Section { address, command }),
        0..=max,
    )
}

fn status() -> impl Strategy<Value = Status> {
    (
        proptest::array::uniform6(finite()),
        pose(),
        finite(),
        0u8..4,
        any::<u16>(),
        proptest::option::of(proptest::sample::select(OperatingMode::ALL.to_vec())),
    )
        .prop_map(|(joints_deg, pose, e1_mm, s, error_code, mode)| Status {
            joints_deg,
            pose,
            e1_mm,
            state: [
                RobotState::Idle,
                RobotState::Moving,
                RobotState::Held,
                RobotState::Fault,
            ][usize::from(s)],
            error_code,
            mode,
        })
}

fn handshake_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        any::<[u8; 16]>().prop_map(|nonce| Message::Hello { nonce }),
        any::<[u8; 16]>().prop_map(|nonce| Message::Challenge { nonce }),
        any::<[u8; 32]>().prop_map(|mac| Message::Auth { mac }),
        (any::<[u8; 32]>(), any::<u32>())
            .prop_map(|(mac, heartbeat_ms)| Message::Welcome { mac, heartbeat_ms }),
        text().prop_map(|reason| Message::Refused { reason }),
    ]
}

fn session_message(max_sections: usize) -> impl Strategy<Value = Message> {
    prop_oneof![
        Just(Message::Heartbeat),
        sections(max_sections).prop_map(|sections| Message::Broadcast { sections }),
        (any::<u64>(), any::<u32>()).prop_map(|(seq, move_id)| Message::Ack { seq, move_id }),
        (any::<u32>(), any::<u64>(), any::<u64>()).prop_map(
            |(move_id, started_us, duration_us)| Message::Done {
                move_id,
                started_us,
                duration_us
            }
        ),
        status().prop_map(Message::Status),
        (any::<u32>(), any::<u16>(), text()).prop_map(|(move_id, code, text)| Message::Error {
            move_id,
            code,
            text
        }),
        any::<u64>().prop_map(|t0_us| Message::TimeRequest { t0_us }),
        (any::<u64>(), any::<u64>(), any::<u64>()).prop_map(|(t0_us, t1_us, t2_us)| {
            Message::TimeReply {
                t0_us,
                t1_us,
                t2_us,
            }
        }),
    ]
}

fn any_message(max_sections: usize) -> impl Strategy<Value = Message> {
    prop_oneof![handshake_message(), session_message(max_sections)]
}

fn frame_of(message: Message) -> impl Strategy<Value = Frame> {
    (any::<u64>(), any::<u16>(), any::<u64>()).prop_map(move |(seq, sender, timestamp_us)| Frame {
        version: VERSION,
        seq,
        sender,
        timestamp_us,
        message: message.clone(),
    })
}

fn key_for(message: &Message) -> Option<&'static [u8; 32]> {
    if message.is_handshake() {
        None
    } else {
        Some(&KEY)
    }
}

fn enc(frame: &Frame) -> Vec<u8> {
    let mut out = Vec::new();
    binary::encode(frame, key_for(&frame.message), &mut out).unwrap();
    out
}

fn frame(message: Message) -> Frame {
    Frame {
        version: VERSION,
        seq: 7,
        sender: 3,
        timestamp_us: 1_000_000,
        message,
    }
}

fn a_move(speed: f64) -> Message {
    Message::Broadcast {
        sections: vec![Section {
            address: 1,
            command: Command::Move(MoveCommand {
                move_id: 9,
                target: Kuka {
                    x: 1.0,
                    y: 2.0,
                    z: 3.0,
                    a: 4.0,
                    b: 5.0,
                    c: 6.0,
                },
                config: Some(ArmConfig::new(2, 10).unwrap()),
                e1_mm: 7.0,
                motion: MotionType::Lin,
                speed,
                start_at_us: 0,
            }),
        }],
    }
}

/// Offsets in the payload of [`a_move`]: count u16, address u16, command tag
/// u8, move_id u32, x..c, then the configuration (tag, S, T), E1, motion, speed.
const MOVE_CONFIG: usize = 2 + 2 + 1 + 4 + 6 * 8;
const MOVE_MOTION: usize = MOVE_CONFIG + 3 + 8;
const MOVE_SPEED: usize = MOVE_MOTION + 1;

/// Rewrites a frame's payload-length field and re-tags it, so that only the payload is wrong.
fn retag(bytes: &mut [u8]) {
    let body_len = bytes.len() - TAG_LEN;
    let len = u32::try_from(body_len - HEADER_LEN).unwrap();
    bytes[4..8].copy_from_slice(&len.to_be_bytes());
    let t = binary::tag(&KEY, &bytes[..body_len]);
    bytes[body_len..].copy_from_slice(&t);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn every_message_round_trips(f in any_message(MAX_SECTIONS).prop_flat_map(frame_of)) {
        let bytes = enc(&f);
        let tag = if f.message.is_handshake() { 0 } else { TAG_LEN };
        let header = binary::peek_header(&bytes).unwrap().unwrap();
        prop_assert_eq!(header.type_code, f.message.type_code());
        prop_assert_eq!(header.frame_len(), bytes.len());
        prop_assert_eq!(usize::try_from(header.payload_len).unwrap() + HEADER_LEN + tag, bytes.len());
        // Garbage after the frame is the next frame's business.
        let mut longer = bytes.clone();
        longer.extend_from_slice(b"TD\x01next");
        match binary::decode(&longer, key_for(&f.message)).unwrap() {
            Decoded::Frame { frame, len } => {
                prop_assert_eq!(len, bytes.len());
                prop_assert_eq!(frame, f);
            }
            other => prop_assert!(false, "{other:?}"),
        }
    }

    #[test]
    fn every_prefix_needs_more(f in any_message(8).prop_flat_map(frame_of)) {
        let bytes = enc(&f);
        for n in 0..bytes.len() {
            match binary::decode(&bytes[..n], key_for(&f.message)) {
                Ok(Decoded::NeedMore { at_least }) => prop_assert!(at_least > n && at_least <= bytes.len()),
                other => prop_assert!(false, "prefix {n}/{}: {other:?}", bytes.len()),
            }
        }
    }

    #[test]
    fn altered_tagged_frames_are_refused(
        f in session_message(4).prop_flat_map(frame_of),
        at in any::<prop::sample::Index>(),
        flip in 1u8..=255,
    ) {
        let mut bytes = enc(&f);
        let i = at.index(bytes.len());
        bytes[i] ^= flip;
        match binary::decode(&bytes, Some(&KEY)) {
            Ok(Decoded::Frame { frame, .. }) => prop_assert!(false, "byte {i} ^ {flip:#x} accepted: {frame:?}"),
            // A larger length field waits for bytes that never come; the MAC stops it once they do.
            Ok(Decoded::NeedMore { at_least }) => prop_assert!((4..8).contains(&i) && at_least > bytes.len()),
            Err(_) => {}
        }
    }

    #[test]
    fn every_single_byte_flip_is_refused(f in session_message(2).prop_flat_map(frame_of)) {
        let good = enc(&f);
        for i in 0..good.len() {
            let mut bytes = good.clone();
            bytes[i] ^= 0x01;
            prop_assert!(!matches!(binary::decode(&bytes, Some(&KEY)), Ok(Decoded::Frame { .. })), "byte {i}");
        }
    }

    #[test]
    fn wrong_key_is_bad_tag(f in session_message(4).prop_flat_map(frame_of), other in any::<[u8; 32]>()) {
        prop_assume!(other != KEY);
        let bytes = enc(&f);
        prop_assert_eq!(binary::decode(&bytes, Some(&other)), Err(DecodeError::BadTag));
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = binary::decode(&bytes, None);
        let _ = binary::decode(&bytes, Some(&KEY));
        let _ = binary::peek_header(&bytes);
    }

    #[test]
    fn arbitrary_payloads_behind_a_valid_header_never_panic(
        code in 0u8..=20,
        payload in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        // Valid header and tag, random payload: exercises the payload parser itself.
        let mut bytes = b"TD".to_vec();
        bytes.push(VERSION);
        bytes.push(code);
        bytes.extend_from_slice(&u32::try_from(payload.len()).unwrap().to_be_bytes());
        bytes.extend_from_slice(&[0u8; 18]);
        bytes.extend_from_slice(&payload);
        let untagged = bytes.clone();
        let t = binary::tag(&KEY, &bytes);
        bytes.extend_from_slice(&t);
        let _ = binary::decode(&untagged, None);
        let _ = binary::decode(&bytes, Some(&KEY));
    }

    #[test]
    fn session_seal_open_round_trips(messages in proptest::collection::vec(session_message(16), 1..8), ts in any::<u64>()) {
        let keys = SessionKeys { client_to_server: [1; 32], server_to_client: [2; 32] };
        let mut server = Session::new(Role::Server, &keys, SERVER, 12);
        let mut robot = Session::new(Role::Client, &keys, 12, SERVER);
        let mut wire = Vec::new();
        for (i, m) in messages.iter().enumerate() {
            let seq = server.seal(ts, m, &mut wire).unwrap();
            prop_assert_eq!(seq, i as u64 + 1);
        }
        let mut at = 0;
        for (i, m) in messages.iter().enumerate() {
            let (f, len) = robot.open(&wire[at..]).unwrap().unwrap();
            prop_assert_eq!(&f.message, m);
            prop_assert_eq!(f.seq, i as u64 + 1);
            prop_assert_eq!(f.sender, SERVER);
            prop_assert_eq!(f.timestamp_us, ts);
            at += len;
        }
        prop_assert_eq!(at, wire.len());
        // And back.
        let mut wire = Vec::new();
        for m in &messages {
            robot.seal(ts, m, &mut wire).unwrap();
        }
        let mut at = 0;
        for m in &messages {
            let (f, len) = server.open(&wire[at..]).unwrap().unwrap();
            prop_assert_eq!(&f.message, m);
            prop_assert_eq!(f.sender, 12);
            at += len;
        }
    }
}

#[test]
fn layout_is_as_specified() {
    let f = Frame {
        version: VERSION,
        seq: 0x0102_0304_0506_0708,
        sender: 0x0A0B,
        timestamp_us: 0x1112_1314_1516_1718,
        message: Message::TimeRequest {
            t0_us: 0x2122_2324_2526_2728,
        },
    };
    let bytes = enc(&f);
    assert_eq!(bytes.len(), HEADER_LEN + 8 + TAG_LEN);
    assert_eq!(&bytes[..2], b"TD");
    assert_eq!(bytes[2], VERSION);
    assert_eq!(bytes[3], 12);
    assert_eq!(&bytes[4..8], &[0, 0, 0, 8]);
    assert_eq!(&bytes[8..16], &[1, 2, 3, 4, 5, 6, 7, 8]);
    assert_eq!(&bytes[16..18], &[0x0A, 0x0B]);
    assert_eq!(
        &bytes[18..26],
        &[0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18]
    );
    assert_eq!(
        &bytes[26..34],
        &[0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28]
    );
    assert_eq!(&bytes[34..], &binary::tag(&KEY, &bytes[..34]));
    // Handshake frames have no tag.
    let hello = enc(&frame(Message::Hello { nonce: [5; 16] }));
    assert_eq!(hello.len(), HEADER_LEN + 16);
}

#[test]
fn encode_appends_and_leaves_out_untouched_on_error() {
    let mut out = b"before".to_vec();
    binary::encode(&frame(Message::Heartbeat), Some(&KEY), &mut out).unwrap();
    assert_eq!(&out[..6], b"before");
    assert_eq!(out.len(), 6 + HEADER_LEN + TAG_LEN);
    let snapshot = out.clone();
    assert!(binary::encode(&frame(a_move(f64::NAN)), Some(&KEY), &mut out).is_err());
    assert_eq!(out, snapshot);
}

#[test]
fn tagged_frames_need_a_key_both_ways() {
    let mut out = Vec::new();
    assert_eq!(
        binary::encode(&frame(Message::Heartbeat), None, &mut out),
        Err(EncodeError::MissingKey { type_code: 6 })
    );
    assert!(out.is_empty());
    let bytes = enc(&frame(Message::Heartbeat));
    assert_eq!(
        binary::decode(&bytes, None),
        Err(DecodeError::MissingKey { type_code: 6 })
    );
    // A handshake frame inside a session is refused: a flipped type code cannot strip the tag.
    let hello = enc(&frame(Message::Hello { nonce: [1; 16] }));
    assert_eq!(
        binary::decode(&hello, Some(&KEY)),
        Err(DecodeError::UnexpectedHandshake { type_code: 1 })
    );
}

#[test]
fn bad_magic_version_type() {
    let good = enc(&frame(Message::Heartbeat));
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(binary::decode(&b, Some(&KEY)), Err(DecodeError::BadMagic));
    // Refused as soon as the first byte is wrong.
    assert_eq!(binary::decode(b"X", Some(&KEY)), Err(DecodeError::BadMagic));
    assert_eq!(
        binary::decode(b"GET / HTTP/1.1\r\n", None),
        Err(DecodeError::BadMagic)
    );
    // Version 1 (moves without a configuration), 2 (statuses without the
    // operating mode), 3 (no commands of corrected motion) and 4 (no fine
    // correction) are refused, as is any other.
    for version in [1u8, 2, 3, 4, 6] {
        let mut b = good.clone();
        b[2] = version;
        assert_eq!(
            binary::decode(&b, Some(&KEY)),
            Err(DecodeError::BadVersion { found: version })
        );
        assert_eq!(
            binary::decode(&b[..3], Some(&KEY)),
            Err(DecodeError::BadVersion { found: version })
        );
    }
    for code in [0u8, 14, 255] {
        let mut b = good.clone();
        b[3] = code;
        assert_eq!(
            binary::decode(&b, Some(&KEY)),
            Err(DecodeError::UnknownType { code })
        );
    }
    let mut f = frame(Message::Heartbeat);
    f.version = 9;
    assert_eq!(
        binary::encode(&f, Some(&KEY), &mut Vec::new()),
        Err(EncodeError::BadVersion { found: 9 })
    );
}

#[test]
fn oversized_length_is_refused_from_the_header_alone() {
    let mut b = enc(&frame(Message::Heartbeat));
    let big = u32::try_from(MAX_PAYLOAD + 1).unwrap();
    b[4..8].copy_from_slice(&big.to_be_bytes());
    let want = Err(DecodeError::TooLarge {
        len: MAX_PAYLOAD + 1,
        max: MAX_PAYLOAD,
    });
    // Only the first 8 bytes are there: refused before any payload is waited for.
    assert_eq!(binary::decode(&b[..8], Some(&KEY)), want);
    assert_eq!(
        binary::peek_header(&b[..8]),
        Err(DecodeError::TooLarge {
            len: MAX_PAYLOAD + 1,
            max: MAX_PAYLOAD,
        })
    );
    b[4..8].copy_from_slice(&u32::MAX.to_be_bytes());
    assert!(matches!(
        binary::decode(&b, None),
        Err(DecodeError::TooLarge { .. })
    ));
    // The limit itself waits.
    b[4..8].copy_from_slice(&u32::try_from(MAX_PAYLOAD).unwrap().to_be_bytes());
    assert_eq!(
        binary::decode(&b, Some(&KEY)),
        Ok(Decoded::NeedMore {
            at_least: HEADER_LEN + MAX_PAYLOAD + TAG_LEN
        })
    );
}

#[test]
fn non_finite_values_are_refused_on_encode() {
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut m = a_move(0.5);
        if let Message::Broadcast { sections } = &mut m
            && let Command::Move(mv) = &mut sections[0].command
        {
            mv.target.y = v;
        }
        let err = binary::encode(&frame(m), Some(&KEY), &mut Vec::new()).unwrap_err();
        assert!(
            matches!(
                err,
                EncodeError::NonFinite {
                    field: "move.y",
                    ..
                }
            ),
            "{err:?}"
        );
    }
    let mut s = Status {
        joints_deg: [0.0; 6],
        pose: Kuka::default(),
        e1_mm: 0.0,
        state: RobotState::Idle,
        error_code: 0,
        mode: None,
    };
    s.joints_deg[4] = f64::NAN;
    let err = binary::encode(&frame(Message::Status(s)), Some(&KEY), &mut Vec::new()).unwrap_err();
    assert!(
        matches!(
            err,
            EncodeError::NonFinite {
                field: "status.joints_deg[4]",
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("status.joints_deg[4]"));
}

#[test]
fn non_finite_values_are_refused_on_decode_even_with_a_good_tag() {
    let mut bytes = enc(&frame(a_move(0.5)));
    // Payload: count u16, address u16, tag u8, move_id u32, then x: y starts at 2+2+1+4+8.
    let y = HEADER_LEN + 2 + 2 + 1 + 4 + 8;
    bytes[y..y + 8].copy_from_slice(&f64::NAN.to_bits().to_be_bytes());
    retag(&mut bytes);
    let err = binary::decode(&bytes, Some(&KEY)).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::NonFinite {
                field: "move.y",
                ..
            }
        ),
        "{err:?}"
    );

    let s = Status {
        joints_deg: [0.0; 6],
        pose: Kuka::default(),
        e1_mm: 0.0,
        state: RobotState::Idle,
        error_code: 0,
        mode: None,
    };
    let mut bytes = enc(&frame(Message::Status(s)));
    let e1 = HEADER_LEN + 12 * 8;
    bytes[e1..e1 + 8].copy_from_slice(&f64::NEG_INFINITY.to_bits().to_be_bytes());
    retag(&mut bytes);
    let err = binary::decode(&bytes, Some(&KEY)).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::NonFinite {
                field: "status.e1_mm",
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn speed_outside_unit_interval_is_refused_both_ways() {
    for s in [0.0, -0.1, 1.0000001, 2.0] {
        let err = binary::encode(&frame(a_move(s)), Some(&KEY), &mut Vec::new()).unwrap_err();
        assert!(
            matches!(
                err,
                EncodeError::BadField {
                    field: "move.speed",
                    ..
                }
            ),
            "{s}: {err:?}"
        );
    }
    let mut bytes = enc(&frame(a_move(0.5)));
    let speed = HEADER_LEN + MOVE_SPEED;
    bytes[speed..speed + 8].copy_from_slice(&1.5f64.to_bits().to_be_bytes());
    retag(&mut bytes);
    let err = binary::decode(&bytes, Some(&KEY)).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::BadField {
                field: "move.speed",
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn trailing_payload_bytes_are_refused() {
    let mut bytes = enc(&frame(Message::Ack { seq: 1, move_id: 2 }));
    let body = bytes.len() - TAG_LEN;
    bytes.splice(body..body, [0xEE, 0xEE, 0xEE]);
    retag(&mut bytes);
    assert_eq!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::Trailing { extra: 3 })
    );
    // Untagged too.
    let mut bytes = enc(&frame(Message::Challenge { nonce: [0; 16] }));
    bytes.push(0);
    bytes[7] += 1;
    assert_eq!(
        binary::decode(&bytes, None),
        Err(DecodeError::Trailing { extra: 1 })
    );
}

#[test]
fn short_payloads_are_truncated() {
    let mut bytes = enc(&frame(Message::Done {
        move_id: 1,
        started_us: 2,
        duration_us: 3,
    }));
    let body = bytes.len() - TAG_LEN;
    bytes.drain(body - 3..body);
    retag(&mut bytes);
    assert_eq!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::Truncated {
            field: "done.duration_us"
        })
    );
    // A section count larger than the sections present.
    let mut bytes = enc(&frame(a_move(0.5)));
    bytes[HEADER_LEN + 1] = 2;
    retag(&mut bytes);
    assert!(matches!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::Truncated {
            field: "section.address"
        })
    ));
}

#[test]
fn field_domains_are_checked() {
    // Too many sections.
    let many = Message::Broadcast {
        sections: vec![
            Section {
                address: 1,
                command: Command::Ping
            };
            MAX_SECTIONS + 1
        ],
    };
    assert!(matches!(
        binary::encode(&frame(many), Some(&KEY), &mut Vec::new()),
        Err(EncodeError::BadField {
            field: "broadcast.sections",
            ..
        })
    ));
    // Section for the server's address.
    let to_server = Message::Broadcast {
        sections: vec![Section {
            address: SERVER,
            command: Command::Stop,
        }],
    };
    assert!(matches!(
        binary::encode(&frame(to_server), Some(&KEY), &mut Vec::new()),
        Err(EncodeError::BadField {
            field: "section.address",
            ..
        })
    ));
    // String too long.
    let long = Message::Error {
        move_id: 0,
        code: 1,
        text: "x".repeat(MAX_STRING + 1),
    };
    assert!(matches!(
        binary::encode(&frame(long), Some(&KEY), &mut Vec::new()),
        Err(EncodeError::BadField {
            field: "error.text",
            ..
        })
    ));
    let max = Message::Refused {
        reason: "é".repeat(MAX_STRING / 2),
    };
    assert!(binary::encode(&frame(max), None, &mut Vec::new()).is_ok());
    // Unknown enum codes and bad UTF-8 on decode.
    let cases: [(usize, u8, &str); 5] = [
        (HEADER_LEN + 2 + 2, 10, "section.command"),
        (HEADER_LEN + MOVE_MOTION, 3, "move.motion"),
        (HEADER_LEN + MOVE_CONFIG, 2, "move.config"),
        (HEADER_LEN + MOVE_CONFIG + 1, 8, "move.config"),
        (HEADER_LEN + MOVE_CONFIG + 2, 64, "move.config"),
    ];
    for (at, value, field) in cases {
        let mut bytes = enc(&frame(a_move(0.5)));
        bytes[at] = value;
        retag(&mut bytes);
        let err = binary::decode(&bytes, Some(&KEY)).unwrap_err();
        assert!(
            matches!(err, DecodeError::BadField { field: f, .. } if f == field),
            "{err:?}"
        );
    }
    let mut bytes = enc(&frame(Message::Error {
        move_id: 0,
        code: 0,
        text: "ab".into(),
    }));
    bytes[HEADER_LEN + 4 + 2 + 2] = 0xFF;
    retag(&mut bytes);
    assert!(matches!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::BadField {
            field: "error.text",
            ..
        })
    ));
    let s = Status {
        joints_deg: [0.0; 6],
        pose: Kuka::default(),
        e1_mm: 0.0,
        state: RobotState::Idle,
        error_code: 0,
        mode: None,
    };
    let mut bytes = enc(&frame(Message::Status(s)));
    bytes[HEADER_LEN + 13 * 8] = 4;
    retag(&mut bytes);
    assert!(matches!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::BadField {
            field: "status.state",
            ..
        })
    ));
}

#[test]
fn a_move_is_laid_out_as_documented() {
    let bytes = enc(&frame(a_move(0.5)));
    let p = &bytes[HEADER_LEN..bytes.len() - TAG_LEN];
    // Count, address, command tag, then the move: 80 bytes with a configuration.
    assert_eq!(p.len(), 2 + 2 + 1 + 80);
    assert_eq!(&p[..5], &[0, 1, 0, 1, 1]);
    assert_eq!(&p[5..9], &9u32.to_be_bytes());
    assert_eq!(&p[9..17], &1.0f64.to_bits().to_be_bytes());
    assert_eq!(&p[MOVE_CONFIG..MOVE_CONFIG + 3], &[1, 2, 10]);
    assert_eq!(
        &p[MOVE_CONFIG + 3..MOVE_MOTION],
        &7.0f64.to_bits().to_be_bytes()
    );
    assert_eq!(p[MOVE_MOTION], 2);
    assert_eq!(
        &p[MOVE_SPEED..MOVE_SPEED + 8],
        &0.5f64.to_bits().to_be_bytes()
    );
    assert_eq!(&p[MOVE_SPEED + 8..], &0u64.to_be_bytes());
    // Without a configuration: one byte 0 in its place, 78 bytes.
    let mut m = a_move(0.5);
    if let Message::Broadcast { sections } = &mut m
        && let Command::Move(mv) = &mut sections[0].command
    {
        mv.config = None;
    }
    let bytes = enc(&frame(m.clone()));
    let p = &bytes[HEADER_LEN..bytes.len() - TAG_LEN];
    assert_eq!(p.len(), 2 + 2 + 1 + 78);
    assert_eq!(p[MOVE_CONFIG], 0);
    assert_eq!(
        &p[MOVE_CONFIG + 1..MOVE_CONFIG + 9],
        &7.0f64.to_bits().to_be_bytes()
    );
    assert_eq!(
        binary::decode(&bytes, Some(&KEY)),
        Ok(Decoded::Frame {
            frame: frame(m),
            len: bytes.len()
        })
    );
}

#[test]
fn largest_broadcast_fits() {
    let mv = Command::Move(MoveCommand {
        move_id: 1,
        target: Kuka::default(),
        config: Some(ArmConfig::new(7, 63).unwrap()),
        e1_mm: 0.0,
        motion: MotionType::Ptp,
        speed: 1.0,
        start_at_us: 0,
    });
    let m = Message::Broadcast {
        sections: (1..=MAX_SECTIONS as u16)
            .map(|address| Section {
                address,
                command: mv,
            })
            .collect(),
    };
    let f = frame(m);
    let bytes = enc(&f);
    assert!(bytes.len() < HEADER_LEN + MAX_PAYLOAD);
    assert_eq!(
        binary::decode(&bytes, Some(&KEY)),
        Ok(Decoded::Frame {
            frame: f,
            len: bytes.len()
        })
    );
}

fn lead(motion: MotionType) -> Message {
    // [`a_move`]'s target, as a lead LIN without a configuration.
    let Message::Broadcast { mut sections } = a_move(0.5) else {
        unreachable!("a_move is a broadcast")
    };
    if let Command::Move(m) = sections[0].command {
        sections[0].command = Command::LeadLin(MoveCommand {
            move_id: 4,
            config: None,
            e1_mm: 0.0,
            motion,
            ..m
        });
    }
    Message::Broadcast { sections }
}

#[test]
fn corrected_motion_commands_are_laid_out_as_specified() {
    let f = frame(Message::Broadcast {
        sections: vec![Section {
            address: 0x0102,
            command: Command::Follow(FollowCommand {
                move_id: 0x0A0B_0C0D,
                start_at_us: 0x1112_1314_1516_1718,
            }),
        }],
    });
    let bytes = enc(&f);
    // Count, address, tag 7, move id, start.
    assert_eq!(&bytes[4..8], &[0, 0, 0, 2 + 2 + 1 + 12]);
    assert_eq!(
        &bytes[HEADER_LEN..HEADER_LEN + 17],
        &[
            0, 1, 1, 2, 7, 0x0A, 0x0B, 0x0C, 0x0D, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18
        ]
    );
    let end = enc(&frame(Message::Broadcast {
        sections: vec![Section {
            address: 3,
            command: Command::EndFollow,
        }],
    }));
    assert_eq!(&end[HEADER_LEN..HEADER_LEN + 5], &[0, 1, 0, 3, 8]);
    // A fine correction is a follow's payload under tag 9.
    let correct = enc(&frame(Message::Broadcast {
        sections: vec![Section {
            address: 4,
            command: Command::Correct(FollowCommand {
                move_id: 7,
                start_at_us: 0,
            }),
        }],
    }));
    assert_eq!(
        &correct[HEADER_LEN..HEADER_LEN + 17],
        &[0, 1, 0, 4, 9, 0, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0, 0]
    );
    // A lead LIN is a move's payload under tag 6.
    let lin = enc(&frame(lead(MotionType::Lin)));
    assert_eq!(lin[HEADER_LEN + 4], 6);
    assert_eq!(lin.len(), HEADER_LEN + 5 + 78 + TAG_LEN);
    match binary::decode(&lin, Some(&KEY)).unwrap() {
        Decoded::Frame { frame: got, .. } => assert_eq!(got, frame(lead(MotionType::Lin))),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_lead_ptp_is_refused_both_ways() {
    let mut out = Vec::new();
    assert!(matches!(
        binary::encode(&frame(lead(MotionType::Ptp)), Some(&KEY), &mut out),
        Err(EncodeError::BadField {
            field: "lead.motion",
            ..
        })
    ));
    assert!(out.is_empty());
    // A lead LIN's bytes with its motion byte set to PTP and the tag redone.
    let mut bytes = enc(&frame(lead(MotionType::Lin)));
    let motion_at = HEADER_LEN + 5 + 4 + 48 + 1 + 8;
    assert_eq!(bytes[motion_at], 2);
    bytes[motion_at] = 1;
    let body = bytes.len() - TAG_LEN;
    let t = binary::tag(&KEY, &bytes[..body]);
    bytes[body..].copy_from_slice(&t);
    assert!(matches!(
        binary::decode(&bytes, Some(&KEY)),
        Err(DecodeError::BadField {
            field: "lead.motion",
            ..
        })
    ));
}
