//! Tests of `proto::auth`: the handshake MACs, key derivation, key files, and
//! the session's refusal of replayed, reordered, misaddressed, altered and
//! wrongly keyed frames (with later genuine frames still accepted). Message
//! round trips through a session are in `tests/binary.rs`.
#![allow(clippy::unwrap_used)]

use proto::auth::{
    AuthError, MIN_PSK_LEN, Psk, Role, Session, SessionError, SessionKeys, client_mac, nonce,
    server_mac, verify,
};
use proto::binary::{self, DecodeError, TAG_LEN};
use proto::msg::{SERVER, VERSION};
use proto::{Frame, Message};

const ROBOT: u16 = 17;
const SN: [u8; 16] = [0xA1; 16];
const CN: [u8; 16] = [0xC3; 16];

fn psk(byte: u8) -> Psk {
    Psk::new(&[byte; 32]).unwrap()
}

fn pair(p: &Psk) -> (Session, Session) {
    let keys = SessionKeys::derive(p, ROBOT, &SN, &CN);
    (
        Session::new(Role::Server, &keys, SERVER, ROBOT),
        Session::new(Role::Client, &keys, ROBOT, SERVER),
    )
}

fn seal(s: &mut Session, m: &Message) -> Vec<u8> {
    let mut out = Vec::new();
    s.seal(5, m, &mut out).unwrap();
    out
}

fn ack(n: u64) -> Message {
    Message::Ack { seq: n, move_id: 0 }
}

#[test]
fn handshake_macs_verify_only_with_everything_right() {
    let p = psk(1);
    let c = client_mac(&p, ROBOT, &SN, &CN);
    assert!(verify(&client_mac(&p, ROBOT, &SN, &CN), &c));
    assert!(
        !verify(&client_mac(&psk(2), ROBOT, &SN, &CN), &c),
        "wrong key"
    );
    assert!(
        !verify(&client_mac(&p, ROBOT + 1, &SN, &CN), &c),
        "wrong address"
    );
    assert!(
        !verify(&client_mac(&p, ROBOT, &CN, &SN), &c),
        "swapped nonces"
    );
    assert!(
        !verify(&client_mac(&p, ROBOT, &[0; 16], &CN), &c),
        "other server nonce"
    );
    let s = server_mac(&p, ROBOT, &SN, &CN);
    assert!(verify(&server_mac(&p, ROBOT, &SN, &CN), &s));
    assert!(!verify(&server_mac(&psk(2), ROBOT, &SN, &CN), &s));
    assert!(!verify(&server_mac(&p, ROBOT - 1, &SN, &CN), &s));
    assert!(!verify(&server_mac(&p, ROBOT, &CN, &SN), &s));
    // The two directions' proofs differ, so a robot's proof cannot be reflected as the server's.
    assert!(!verify(&c, &s));
    let mut one_bit = c;
    one_bit[31] ^= 1;
    assert!(!verify(&c, &one_bit));
}

#[test]
fn macs_follow_the_documented_construction() {
    use hmac::{Hmac, Mac};
    let p_bytes = [7u8; 20];
    let p = Psk::new(&p_bytes).unwrap();
    let mut m = <Hmac<sha2::Sha256> as Mac>::new_from_slice(&p_bytes).unwrap();
    m.update(b"tandem-auth-client");
    m.update(&ROBOT.to_be_bytes());
    m.update(&SN);
    m.update(&CN);
    let want: [u8; 32] = m.finalize().into_bytes().into();
    assert_eq!(client_mac(&p, ROBOT, &SN, &CN), want);
    let mut m = <Hmac<sha2::Sha256> as Mac>::new_from_slice(&p_bytes).unwrap();
    m.update(b"tandem-auth-server");
    m.update(&ROBOT.to_be_bytes());
    m.update(&CN);
    m.update(&SN);
    let want: [u8; 32] = m.finalize().into_bytes().into();
    assert_eq!(server_mac(&p, ROBOT, &SN, &CN), want);
    let mut m = <Hmac<sha2::Sha256> as Mac>::new_from_slice(&p_bytes).unwrap();
    m.update(b"tandem-c2s");
    m.update(&ROBOT.to_be_bytes());
    m.update(&SN);
    m.update(&CN);
    let want: [u8; 32] = m.finalize().into_bytes().into();
    assert_eq!(
        SessionKeys::derive(&p, ROBOT, &SN, &CN).client_to_server,
        want
    );
}

#[test]
fn session_keys_differ_per_direction_nonce_and_address() {
    let p = psk(1);
    let k = SessionKeys::derive(&p, ROBOT, &SN, &CN);
    assert_ne!(k.client_to_server, k.server_to_client);
    assert_ne!(k, SessionKeys::derive(&p, ROBOT, &CN, &SN));
    assert_ne!(k, SessionKeys::derive(&p, ROBOT + 1, &SN, &CN));
    assert_ne!(k, SessionKeys::derive(&psk(2), ROBOT, &SN, &CN));
    assert_eq!(k, SessionKeys::derive(&p, ROBOT, &SN, &CN));
    assert_eq!(format!("{k:?}"), "SessionKeys(<redacted>)");
}

#[test]
fn nonces_come_from_the_os() {
    let a = nonce().unwrap();
    let b = nonce().unwrap();
    assert_ne!(a, b);
}

#[test]
fn key_files_parse() {
    let text = "# Tandem cell key, robot 17\n\n  00112233 44556677\n8899AABBccddeeff  # trailing comment\n\t0f0f\r\n";
    let p = Psk::parse_key_file(text).unwrap();
    assert_eq!(p.len(), 18);
    let same = Psk::new(&[
        0x00, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, 0x99, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE,
        0xFF, 0x0F, 0x0F,
    ])
    .unwrap();
    assert_eq!(client_mac(&p, 1, &SN, &CN), client_mac(&same, 1, &SN, &CN));
}

#[test]
fn key_file_errors_say_what_is_wrong() {
    assert_eq!(Psk::parse_key_file(""), Err(AuthError::KeyFileEmpty));
    assert_eq!(
        Psk::parse_key_file("# only\n  \n# comments\n"),
        Err(AuthError::KeyFileEmpty)
    );
    assert_eq!(
        Psk::parse_key_file("0011\n22g3\n"),
        Err(AuthError::KeyFileBadChar { line: 2, column: 3 })
    );
    assert_eq!(
        Psk::parse_key_file("0x00112233445566778899aabbccddeeff"),
        Err(AuthError::KeyFileBadChar { line: 1, column: 2 })
    );
    assert_eq!(
        Psk::parse_key_file(&"a".repeat(33)),
        Err(AuthError::KeyFileOddDigits { digits: 33 })
    );
    assert_eq!(
        Psk::parse_key_file("00112233"),
        Err(AuthError::KeyTooShort {
            len: 4,
            min: MIN_PSK_LEN
        })
    );
    let msg = Psk::parse_key_file("0011\n22g3\n").unwrap_err().to_string();
    assert!(msg.contains("line 2") && msg.contains("column 3"), "{msg}");
    assert_eq!(
        Psk::new(&[0; 15]).unwrap_err(),
        AuthError::KeyTooShort { len: 15, min: 16 }
    );
    assert!(Psk::new(&[0; 16]).is_ok());
}

#[test]
fn psk_debug_does_not_leak() {
    let p = Psk::parse_key_file("deadbeefcafebabe0123456789abcdef").unwrap();
    let d = format!("{p:?} {p:#?}");
    assert!(!d.to_lowercase().contains("dead"), "{d}");
    assert!(
        !d.contains("222") && !d.contains("173"),
        "decimal bytes leaked: {d}"
    );
    let (server, _) = pair(&p);
    let d = format!("{server:?}");
    assert!(d.contains("peer") && !d.contains("key:"), "{d}");
}

#[test]
fn first_frame_is_seq_one_and_seqs_increase() {
    let (mut server, mut robot) = pair(&psk(1));
    assert_eq!(server.next_seq(), 1);
    let mut out = Vec::new();
    assert_eq!(server.seal(0, &Message::Heartbeat, &mut out).unwrap(), 1);
    assert_eq!(server.seal(0, &Message::Heartbeat, &mut out).unwrap(), 2);
    let (f, len) = robot.open(&out).unwrap().unwrap();
    assert_eq!((f.seq, f.sender, f.version), (1, SERVER, VERSION));
    assert_eq!(robot.last_received(), 1);
    let (f, _) = robot.open(&out[len..]).unwrap().unwrap();
    assert_eq!(f.seq, 2);
    assert_eq!(robot.open(&[]).unwrap(), None);
    assert_eq!(robot.open(&out[..10]).unwrap(), None);
}

#[test]
fn replay_and_duplicate_are_refused_and_fresh_frames_still_pass() {
    let (mut server, mut robot) = pair(&psk(1));
    let f1 = seal(&mut robot, &ack(1));
    let f2 = seal(&mut robot, &ack(2));
    let f3 = seal(&mut robot, &ack(3));
    assert!(server.open(&f1).unwrap().is_some());
    // Duplicate.
    assert_eq!(
        server.open(&f1),
        Err(SessionError::Replay { seq: 1, last: 1 })
    );
    assert!(server.open(&f2).unwrap().is_some());
    // Replay of an older frame.
    assert_eq!(
        server.open(&f1),
        Err(SessionError::Replay { seq: 1, last: 2 })
    );
    assert_eq!(server.last_received(), 2);
    let (f, _) = server.open(&f3).unwrap().unwrap();
    assert_eq!(f.message, ack(3));
}

#[test]
fn reordered_frames_are_refused() {
    let (mut server, mut robot) = pair(&psk(1));
    let f1 = seal(&mut robot, &ack(1));
    let f2 = seal(&mut robot, &ack(2));
    let f3 = seal(&mut robot, &ack(3));
    assert!(server.open(&f2).unwrap().is_some());
    assert_eq!(
        server.open(&f1),
        Err(SessionError::Replay { seq: 1, last: 2 })
    );
    assert!(server.open(&f3).unwrap().is_some());
}

#[test]
fn wrong_sender_is_refused_and_fresh_frames_still_pass() {
    let p = psk(1);
    let keys = SessionKeys::derive(&p, ROBOT, &SN, &CN);
    let mut server = Session::new(Role::Server, &keys, SERVER, ROBOT);
    // A robot with the right keys claiming another address (tag is genuine).
    let mut impostor = Session::new(Role::Client, &keys, ROBOT + 1, SERVER);
    let bad = seal(&mut impostor, &ack(1));
    assert_eq!(
        server.open(&bad),
        Err(SessionError::WrongSender {
            expected: ROBOT,
            found: ROBOT + 1
        })
    );
    // The client side insists on the server's address.
    let mut robot = Session::new(Role::Client, &keys, ROBOT, SERVER);
    let mut fake_server = Session::new(Role::Server, &keys, 99, ROBOT);
    let bad = seal(&mut fake_server, &Message::Heartbeat);
    assert_eq!(
        robot.open(&bad),
        Err(SessionError::WrongSender {
            expected: SERVER,
            found: 99
        })
    );
    // Crafted frame with a good tag but wrong sender via binary::encode.
    let mut crafted = Vec::new();
    let frame = Frame {
        version: VERSION,
        seq: 50,
        sender: 3,
        timestamp_us: 0,
        message: Message::Heartbeat,
    };
    binary::encode(&frame, Some(&keys.client_to_server), &mut crafted).unwrap();
    assert!(matches!(
        server.open(&crafted),
        Err(SessionError::WrongSender { .. })
    ));
    // Nothing was consumed by the refusals.
    let mut genuine = Session::new(Role::Client, &keys, ROBOT, SERVER);
    assert!(server.open(&seal(&mut genuine, &ack(1))).unwrap().is_some());
    let mut real_server = Session::new(Role::Server, &keys, SERVER, ROBOT);
    assert!(
        robot
            .open(&seal(&mut real_server, &Message::Heartbeat))
            .unwrap()
            .is_some()
    );
}

#[test]
fn wrong_key_and_wrong_direction_are_bad_tags() {
    let (mut server, mut robot) = pair(&psk(1));
    let (_, mut other_robot) = pair(&psk(2));
    let bad = seal(&mut other_robot, &ack(1));
    assert_eq!(
        server.open(&bad),
        Err(SessionError::Decode(DecodeError::BadTag))
    );
    // The server's own frame reflected back to it: other direction's key.
    let mut server2 = pair(&psk(1)).0;
    let reflected = seal(&mut server2, &Message::Heartbeat);
    assert_eq!(
        server.open(&reflected),
        Err(SessionError::Decode(DecodeError::BadTag))
    );
    // Session from other nonces (same PSK): a frame from an earlier connection.
    let old_keys = SessionKeys::derive(&psk(1), ROBOT, &[9; 16], &CN);
    let mut old_robot = Session::new(Role::Client, &old_keys, ROBOT, SERVER);
    let old = seal(&mut old_robot, &ack(1));
    assert_eq!(
        server.open(&old),
        Err(SessionError::Decode(DecodeError::BadTag))
    );
    assert_eq!(server.last_received(), 0);
    assert!(server.open(&seal(&mut robot, &ack(1))).unwrap().is_some());
}

#[test]
fn altered_frames_are_bad_tags_and_fresh_frames_still_pass() {
    let (mut server, mut robot) = pair(&psk(1));
    let good = seal(&mut robot, &ack(77));
    for i in 8..good.len() {
        let mut bytes = good.clone();
        bytes[i] ^= 0x80;
        match server.open(&bytes) {
            Err(SessionError::Decode(DecodeError::BadTag)) => {}
            Ok(None) if (4..8).contains(&i) => {}
            other => panic!("byte {i}: {other:?}"),
        }
    }
    // The sequence number is under the tag: raising it to skip ahead fails.
    let mut bumped = good.clone();
    bumped[15] = bumped[15].wrapping_add(1);
    assert_eq!(
        server.open(&bumped),
        Err(SessionError::Decode(DecodeError::BadTag))
    );
    // Truncated tag waits; a zeroed tag fails.
    assert_eq!(server.open(&good[..good.len() - 1]), Ok(None));
    let mut zeroed = good.clone();
    let n = zeroed.len();
    zeroed[n - TAG_LEN..].fill(0);
    assert_eq!(
        server.open(&zeroed),
        Err(SessionError::Decode(DecodeError::BadTag))
    );
    let (f, len) = server.open(&good).unwrap().unwrap();
    assert_eq!((f.message, len), (ack(77), good.len()));
}

#[test]
fn handshake_frames_do_not_travel_in_a_session() {
    let (mut server, mut robot) = pair(&psk(1));
    let hello = Message::Hello { nonce: CN };
    assert_eq!(
        robot.seal(0, &hello, &mut Vec::new()),
        Err(SessionError::Handshake { type_code: 1 })
    );
    assert_eq!(robot.next_seq(), 1);
    let mut raw = Vec::new();
    let frame = Frame {
        version: VERSION,
        seq: 1,
        sender: ROBOT,
        timestamp_us: 0,
        message: Message::Refused { reason: "x".into() },
    };
    binary::encode(&frame, None, &mut raw).unwrap();
    assert_eq!(
        server.open(&raw),
        Err(SessionError::Decode(DecodeError::UnexpectedHandshake {
            type_code: 5
        }))
    );
}

#[test]
fn a_full_handshake_works_end_to_end() {
    let p = Psk::parse_key_file("000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f")
        .unwrap();
    let enc = |m: Message, sender: u16| {
        let mut out = Vec::new();
        let frame = Frame {
            version: VERSION,
            seq: 0,
            sender,
            timestamp_us: 0,
            message: m,
        };
        binary::encode(&frame, None, &mut out).unwrap();
        out
    };
    let dec = |b: &[u8]| match binary::decode(b, None).unwrap() {
        binary::Decoded::Frame { frame, .. } => frame,
        other => panic!("{other:?}"),
    };
    let cn = nonce().unwrap();
    let hello = dec(&enc(Message::Hello { nonce: cn }, ROBOT));
    let Message::Hello { nonce: got_cn } = hello.message else {
        panic!()
    };
    let sn = nonce().unwrap();
    let ch = dec(&enc(Message::Challenge { nonce: sn }, SERVER));
    let Message::Challenge { nonce: got_sn } = ch.message else {
        panic!()
    };
    let auth = dec(&enc(
        Message::Auth {
            mac: client_mac(&p, ROBOT, &got_sn, &cn),
        },
        ROBOT,
    ));
    let Message::Auth { mac } = auth.message else {
        panic!()
    };
    assert!(verify(&client_mac(&p, hello.sender, &sn, &got_cn), &mac));
    let welcome = dec(&enc(
        Message::Welcome {
            mac: server_mac(&p, hello.sender, &sn, &got_cn),
            heartbeat_ms: 500,
        },
        SERVER,
    ));
    let Message::Welcome { mac, .. } = welcome.message else {
        panic!()
    };
    assert!(verify(&server_mac(&p, ROBOT, &got_sn, &cn), &mac));
    let mut server = Session::new(
        Role::Server,
        &SessionKeys::derive(&p, hello.sender, &sn, &got_cn),
        SERVER,
        hello.sender,
    );
    let mut robot = Session::new(
        Role::Client,
        &SessionKeys::derive(&p, ROBOT, &got_sn, &cn),
        ROBOT,
        SERVER,
    );
    let (f, _) = server
        .open(&seal(&mut robot, &Message::Heartbeat))
        .unwrap()
        .unwrap();
    assert_eq!(f.message, Message::Heartbeat);
    let (f, _) = robot.open(&seal(&mut server, &ack(1))).unwrap().unwrap();
    assert_eq!(f.message, ack(1));
}

proptest::proptest! {
    /// The key-file decoder never panics, and every error is one line.
    #[test]
    fn key_file_parser_never_panics(text in "(?s).{0,200}") {
        if let Err(e) = proto::auth::Psk::parse_key_file(&text) {
            proptest::prop_assert!(!e.to_string().contains('\n'));
        }
    }
}

/// HMAC-SHA256 over the parts, written from the module's documentation
/// with the `hmac` crate alone.
fn documented(key: &[u8], parts: &[&[u8]]) -> [u8; 32] {
    use hmac::Mac;
    let mut m = hmac::Hmac::<sha2::Sha256>::new_from_slice(key).unwrap();
    for p in parts {
        m.update(p);
    }
    m.finalize().into_bytes().into()
}

#[test]
fn both_proofs_are_the_documented_byte_strings() {
    let p = psk(9);
    let addr = ROBOT.to_be_bytes();
    assert_eq!(
        client_mac(&p, ROBOT, &SN, &CN),
        documented(&[9; 32], &[b"tandem-auth-client", &addr, &SN, &CN])
    );
    assert_eq!(
        server_mac(&p, ROBOT, &SN, &CN),
        documented(&[9; 32], &[b"tandem-auth-server", &addr, &CN, &SN])
    );
}
