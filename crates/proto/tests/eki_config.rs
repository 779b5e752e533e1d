//! Checks the controller's EthernetKRL configuration `robot/kuka/TandemCell.xml`
//! against `proto::eki`: the RECEIVE and SEND element lists match
//! `RECEIVE_TAGS` (with types) and `SEND_TAGS` both ways, the buffer limits fit
//! `MAX_MESSAGE`, and every attribute the encoders actually write is declared.
//! The codec itself is tested in `eki.rs`. The KRL program, through its
//! syntax tree (`krl`): every EKI call uses the channel, reads a declared
//! RECEIVE tag with the getter of its type or writes a declared SEND tag,
//! every tag is used, each message type's attributes are read exactly (so
//! the per-element FIFOs stay aligned), the target takes S and T from the
//! message, the RSI failures' texts are the codec's, and a Correct or a
//! Follow that the controller ended (the PC's end flag `$OUT[801]` unset) is
//! reported with `RsiFailure::Ended`'s code. The KRL checker's own rules run
//! in `crates/krl`.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};

use proto::eki::{self, EkiType, MAX_MESSAGE, RECEIVE_TAGS, SEND_TAGS};
use proto::msg::{OperatingMode, SERVER, VERSION};
use proto::{
    ArmConfig, Command, FollowCommand, Frame, Kuka, Message, MotionType, MoveCommand, RobotState,
    Section, Status,
};
use quick_xml::Reader;
use quick_xml::events::{BytesStart, Event};

const CONFIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../robot/kuka/TandemCell.xml"
);

/// What the configuration declares.
#[derive(Default)]
struct Config {
    /// RECEIVE elements: tag -> (Type, Set_Flag).
    receive: BTreeMap<String, (Option<String>, Option<String>)>,
    /// SEND elements: tag -> Type.
    send: BTreeMap<String, Option<String>>,
    /// Other elements by path: their attributes.
    settings: BTreeMap<String, BTreeMap<String, String>>,
    /// Text of elements by path.
    texts: BTreeMap<String, String>,
}

fn attrs(e: &BytesStart<'_>) -> BTreeMap<String, String> {
    e.attributes()
        .map(|a| {
            let a = a.unwrap();
            (
                String::from_utf8(a.key.as_ref().to_vec()).unwrap(),
                a.unescape_value().unwrap().into_owned(),
            )
        })
        .collect()
}

fn read_config() -> Config {
    let xml = std::fs::read_to_string(CONFIG).unwrap();
    let mut reader = Reader::from_str(&xml);
    let mut path: Vec<String> = Vec::new();
    let mut config = Config::default();
    let on_element = |path: &[String], e: &BytesStart<'_>, config: &mut Config| {
        let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
        let a = attrs(e);
        let joined = path.join("/");
        if name == "ELEMENT" {
            let tag = a
                .get("Tag")
                .unwrap_or_else(|| panic!("ELEMENT without Tag under {joined}"))
                .clone();
            match joined.as_str() {
                "ETHERNETKRL/RECEIVE/XML" => {
                    let old = config.receive.insert(
                        tag.clone(),
                        (a.get("Type").cloned(), a.get("Set_Flag").cloned()),
                    );
                    assert!(old.is_none(), "RECEIVE declares {tag} twice");
                }
                "ETHERNETKRL/SEND/XML" => {
                    let old = config.send.insert(tag.clone(), a.get("Type").cloned());
                    assert!(old.is_none(), "SEND declares {tag} twice");
                }
                other => panic!("ELEMENT {tag} in an unexpected place: {other}"),
            }
        } else {
            config.settings.insert(format!("{joined}/{name}"), a);
        }
    };
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) => {
                on_element(&path, &e, &mut config);
                path.push(String::from_utf8(e.name().as_ref().to_vec()).unwrap());
            }
            Event::Empty(e) => on_element(&path, &e, &mut config),
            Event::End(_) => {
                path.pop();
            }
            Event::Text(t) => {
                let text = t.decode().unwrap().trim().to_string();
                if !text.is_empty() {
                    config.texts.insert(path.join("/"), text);
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    assert!(path.is_empty(), "unbalanced configuration");
    config
}

fn setting(config: &Config, path: &str, attr: &str) -> String {
    config
        .settings
        .get(path)
        .and_then(|a| a.get(attr))
        .unwrap_or_else(|| panic!("{path} @{attr} missing"))
        .clone()
}

#[test]
fn receive_elements_match_receive_tags() {
    let config = read_config();
    let root = config
        .receive
        .get(eki::TO_ROBOT_ROOT)
        .expect("root flag element");
    assert_eq!(
        root.1.as_deref(),
        Some("998"),
        "the root carries Set_Flag 998"
    );
    assert_eq!(root.0, None, "the root flag element has no Type");
    for (tag, ty) in RECEIVE_TAGS {
        let declared = config
            .receive
            .get(*tag)
            .unwrap_or_else(|| panic!("{tag} not declared under RECEIVE"));
        assert_eq!(
            declared.0.as_deref(),
            Some(ty.config_name()),
            "Type of {tag}"
        );
        assert_eq!(declared.1, None, "{tag} has no Set_Flag");
    }
    let known: BTreeSet<&str> = RECEIVE_TAGS.iter().map(|(t, _)| *t).collect();
    for tag in config.receive.keys() {
        assert!(
            tag == eki::TO_ROBOT_ROOT || known.contains(tag.as_str()),
            "RECEIVE declares {tag}, which RECEIVE_TAGS does not list"
        );
    }
}

#[test]
fn send_elements_match_send_tags() {
    let config = read_config();
    for tag in SEND_TAGS {
        assert!(
            config.send.contains_key(*tag),
            "{tag} not declared under SEND"
        );
    }
    let known: BTreeSet<&str> = SEND_TAGS.iter().copied().collect();
    for (tag, ty) in &config.send {
        assert!(
            known.contains(tag.as_str()),
            "SEND declares {tag}, which SEND_TAGS does not list"
        );
        assert_eq!(*ty, None, "SEND element {tag} needs no Type");
    }
}

#[test]
fn limits_fit_the_codec() {
    let config = read_config();
    let internal = "ETHERNETKRL/CONFIGURATION/INTERNAL";
    let buffsize: usize = setting(&config, &format!("{internal}/BUFFSIZE"), "Limit")
        .parse()
        .unwrap();
    assert!(
        buffsize >= MAX_MESSAGE,
        "BUFFSIZE {buffsize} < MAX_MESSAGE {MAX_MESSAGE}"
    );
    assert!(buffsize <= 65534, "BUFFSIZE above the EKI maximum");
    let buffering: usize = setting(&config, &format!("{internal}/BUFFERING"), "Limit")
        .parse()
        .unwrap();
    assert!((1..=512).contains(&buffering));
    assert_eq!(
        setting(&config, &format!("{internal}/BUFFERING"), "Mode"),
        "FIFO"
    );
    assert_eq!(
        setting(&config, &format!("{internal}/ALIVE"), "Set_Out"),
        "666"
    );
    assert_eq!(
        config
            .texts
            .get(&format!("{internal}/ENVIRONMENT"))
            .map(String::as_str),
        Some("Program")
    );
    assert_eq!(
        config
            .texts
            .get(&format!("{internal}/PROTOCOL"))
            .map(String::as_str),
        Some("TCP")
    );
    let external = "ETHERNETKRL/CONFIGURATION/EXTERNAL";
    assert_eq!(
        config
            .texts
            .get(&format!("{external}/TYPE"))
            .map(String::as_str),
        Some("Server")
    );
    let port: u16 = config.texts[&format!("{external}/PORT")].parse().unwrap();
    assert!(port > 0);
    assert!(config.texts.contains_key(&format!("{external}/IP")));
}

/// Every `Root/Child/@attr` in a stream of encoded messages.
fn written_tags(stream: &[u8]) -> BTreeSet<String> {
    let mut reader = Reader::from_reader(stream);
    let mut path: Vec<String> = Vec::new();
    let mut tags = BTreeSet::new();
    let collect = |path: &[String], e: &BytesStart<'_>, tags: &mut BTreeSet<String>| {
        let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
        for key in attrs(e).keys() {
            let mut full = path.to_vec();
            full.push(name.clone());
            tags.insert(format!("{}/@{key}", full.join("/")));
        }
    };
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) => {
                collect(&path, &e, &mut tags);
                path.push(String::from_utf8(e.name().as_ref().to_vec()).unwrap());
            }
            Event::Empty(e) => collect(&path, &e, &mut tags),
            Event::End(_) => {
                path.pop();
            }
            Event::Eof => break,
            _ => {}
        }
    }
    tags
}

fn mv(motion: MotionType) -> Command {
    Command::Move(MoveCommand {
        move_id: 3,
        target: Kuka {
            x: 1.0,
            y: 2.0,
            z: 3.0,
            a: 4.0,
            b: 5.0,
            c: 6.0,
        },
        config: ArmConfig::new(2, 10).ok(),
        e1_mm: 7.0,
        motion,
        speed: 0.25,
        start_at_us: 1_000,
    })
}

/// One message of every kind the server sends a robot (a Move of each
/// motion type, the commands of corrected motion, the fine correction).
fn to_robot_messages() -> Vec<Message> {
    vec![
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: mv(MotionType::Ptp),
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: mv(MotionType::Lin),
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Stop,
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Hold,
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Resume,
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Ping,
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: match mv(MotionType::Lin) {
                    Command::Move(m) => Command::LeadLin(m),
                    other => other,
                },
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Follow(FollowCommand {
                    move_id: 4,
                    start_at_us: 2_000,
                }),
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::EndFollow,
            }],
        },
        Message::Broadcast {
            sections: vec![Section {
                address: 1,
                command: Command::Correct(FollowCommand {
                    move_id: 5,
                    start_at_us: 3_000,
                }),
            }],
        },
        Message::Heartbeat,
        Message::TimeRequest { t0_us: 5 },
        Message::Welcome {
            mac: [0; 32],
            heartbeat_ms: 200,
        },
        Message::Refused {
            reason: "no".into(),
        },
    ]
}

#[test]
fn every_attribute_the_encoders_write_is_declared() {
    let to_robot = to_robot_messages();
    let mut down = Vec::new();
    for message in to_robot {
        let frame = Frame {
            version: VERSION,
            seq: 1,
            sender: SERVER,
            timestamp_us: 2,
            message,
        };
        eki::encode_to_robot(&frame, 1, &mut down).unwrap();
    }
    let receive: BTreeSet<String> = RECEIVE_TAGS.iter().map(|(t, _)| t.to_string()).collect();
    let written = written_tags(&down);
    for tag in &written {
        assert!(
            receive.contains(tag),
            "encode_to_robot writes {tag}, not in RECEIVE_TAGS"
        );
    }
    assert_eq!(
        written, receive,
        "every RECEIVE tag is used by some message"
    );

    let from_robot = [
        Message::Hello { nonce: [0; 16] },
        Message::Heartbeat,
        Message::Ack { seq: 1, move_id: 3 },
        Message::Done {
            move_id: 3,
            started_us: 10,
            duration_us: 20,
        },
        Message::Status(Status {
            joints_deg: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            pose: Kuka::default(),
            e1_mm: 0.0,
            state: RobotState::Held,
            error_code: 0,
            mode: Some(OperatingMode::AutomaticExternal),
        }),
        Message::Error {
            move_id: 3,
            code: 2,
            text: "x".into(),
        },
        Message::TimeReply {
            t0_us: 1,
            t1_us: 2,
            t2_us: 3,
        },
    ];
    let mut up = Vec::new();
    for message in from_robot {
        let frame = Frame {
            version: VERSION,
            seq: 1,
            sender: 1,
            timestamp_us: 2,
            message,
        };
        eki::encode_from_robot(&frame, &mut up).unwrap();
    }
    let send: BTreeSet<String> = SEND_TAGS.iter().map(|t| t.to_string()).collect();
    let written = written_tags(&up);
    for tag in &written {
        assert!(
            send.contains(tag),
            "encode_from_robot writes {tag}, not in SEND_TAGS"
        );
    }
    assert_eq!(written, send, "every SEND tag is used by some message");
}

#[test]
fn types_are_the_config_names() {
    assert_eq!(EkiType::Real.config_name(), "REAL");
    assert_eq!(EkiType::Int.config_name(), "INT");
    assert_eq!(EkiType::Bool.config_name(), "BOOL");
    assert_eq!(EkiType::String.config_name(), "STRING");
}

/// The target's configuration comes from the message, not from `$POS_ACT`
/// alone. (Syntax, declarations, calls and function results are checked by
/// the KRL checker, `crates/krl`, in its `robot_kuka` test.)
#[test]
fn the_krl_target_takes_s_and_t_from_the_message() {
    let src = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../robot/kuka/tandem_cell.src"
    ))
    .unwrap();
    for needle in [
        "TGT.S=MV_S",
        "TGT.T=MV_T",
        "\"Tandem/Cmd/@S\",V_S",
        "\"Tandem/Cmd/@T\",V_T",
    ] {
        assert!(src.contains(needle), "tandem_cell.src lacks {needle}");
    }
}

fn krl_module() -> krl::ast::Module {
    let src = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../robot/kuka/tandem_cell.src"
    ))
    .unwrap();
    krl::parse_src(&src)
        .unwrap_or_else(|e| panic!("tandem_cell.src: {e}"))
        .module
}

fn routine<'m>(module: &'m krl::ast::Module, name: &str) -> &'m krl::ast::Routine {
    module
        .routines
        .iter()
        .find(|r| r.name.key() == name)
        .unwrap_or_else(|| panic!("tandem_cell.src has no {name}"))
}

/// The string literal passed as argument `k`, if it is one.
fn str_arg(c: &krl::ast::Call, k: usize) -> Option<&str> {
    match c.args.get(k) {
        Some(krl::ast::Expr::Str(s, _)) => Some(s),
        _ => None,
    }
}

/// The type a getter reads, for `EKI_Get*`.
fn getter_type(name: &str) -> Option<EkiType> {
    match name.to_ascii_uppercase().as_str() {
        "EKI_GETINT" => Some(EkiType::Int),
        "EKI_GETREAL" => Some(EkiType::Real),
        "EKI_GETBOOL" => Some(EkiType::Bool),
        "EKI_GETSTRING" => Some(EkiType::String),
        _ => None,
    }
}

/// The tags the `EKI_Get*` calls among `calls` read, once per call.
fn tags_read(calls: &[&krl::ast::Call]) -> Vec<String> {
    calls
        .iter()
        .filter(|c| getter_type(&c.name.text).is_some())
        .filter_map(|c| str_arg(c, 1).map(str::to_string))
        .collect()
}

#[test]
fn the_krl_program_uses_declared_tags_with_their_types() {
    let module = krl_module();
    let receive: BTreeMap<&str, EkiType> = RECEIVE_TAGS.iter().copied().collect();
    let send: BTreeSet<&str> = SEND_TAGS.iter().copied().collect();
    let mut read = BTreeSet::new();
    let mut written = BTreeSet::new();
    for r in &module.routines {
        for c in krl::ast::calls(&r.body) {
            let name = c.name.text.to_ascii_uppercase();
            if !name.starts_with("EKI_") {
                continue;
            }
            let at = format!("tandem_cell.src:{}: {}", c.name.span, c.name.text);
            assert_eq!(str_arg(c, 0), Some("TandemCell"), "{at}: the channel");
            if let Some(ty) = getter_type(&name) {
                let tag = str_arg(c, 1).unwrap_or_else(|| panic!("{at}: a literal tag"));
                assert_eq!(receive.get(tag), Some(&ty), "{at} reads {tag}");
                read.insert(tag);
            } else if name.starts_with("EKI_SET") {
                let tag = str_arg(c, 1).unwrap_or_else(|| panic!("{at}: a literal tag"));
                assert!(send.contains(tag), "{at} writes {tag}, not a SEND tag");
                written.insert(tag);
            } else if name == "EKI_SEND" {
                assert_eq!(str_arg(c, 1), Some(eki::FROM_ROBOT_ROOT), "{at}");
            } else if name == "EKI_CHECKBUFFER" {
                let tag = str_arg(c, 1).unwrap_or_else(|| panic!("{at}: a literal tag"));
                assert!(receive.contains_key(tag), "{at} checks {tag}");
            }
        }
    }
    assert_eq!(
        read,
        receive.keys().copied().collect(),
        "every RECEIVE tag is read"
    );
    assert_eq!(written, send, "every SEND tag is written");
}

/// EKI keeps one FIFO per element: reading an attribute a message does not
/// carry, or not reading one it does, misaligns the next messages. So
/// READ_ONE must read, for each `Type`, exactly what the encoder writes.
#[test]
fn the_krl_program_reads_exactly_each_message_types_attributes() {
    use krl::ast::{Expr, Stmt};
    let module = krl_module();
    // KIND_OF: `IF StrComp(KIND[],"Move",#CASE_SENS) THEN RETURN 1`.
    let mut type_of_case = BTreeMap::new();
    for s in &routine(&module, "KIND_OF").body {
        if let Stmt::If {
            cond: Expr::Call(c),
            then,
            ..
        } = s
            && let [
                Stmt::Return {
                    value: Some(Expr::Int(n, _)),
                    ..
                },
            ] = then.as_slice()
        {
            let name = str_arg(c, 1).expect("StrComp with a literal type name");
            type_of_case.insert(*n, name.to_string());
        }
    }
    // READ_ONE: the tags read before its SWITCH, and per CASE.
    let read_one = &routine(&module, "READ_ONE").body;
    let at = read_one
        .iter()
        .position(|s| matches!(s, Stmt::Switch { .. }))
        .expect("READ_ONE switches on the type");
    let common = tags_read(&krl::ast::calls(&read_one[..at]));
    let Stmt::Switch { cases, .. } = &read_one[at] else {
        unreachable!("found above")
    };
    let mut krl_reads: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (values, body) in cases {
        let [Expr::Int(n, _)] = values.as_slice() else {
            panic!("CASE {values:?}: one number")
        };
        let name = type_of_case
            .get(n)
            .unwrap_or_else(|| panic!("CASE {n} is no KIND_OF result"));
        let mut tags = common.clone();
        tags.extend(tags_read(&krl::ast::calls(body)));
        tags.sort();
        krl_reads.insert(name.clone(), tags);
    }
    let mut seen = BTreeSet::new();
    for message in to_robot_messages() {
        let frame = Frame {
            version: VERSION,
            seq: 1,
            sender: SERVER,
            timestamp_us: 2,
            message,
        };
        let mut out = Vec::new();
        eki::encode_to_robot(&frame, 1, &mut out).unwrap();
        let text = String::from_utf8(out.clone()).unwrap();
        let ty = text
            .split("Type=\"")
            .nth(1)
            .and_then(|rest| rest.split('"').next())
            .expect("a Type attribute")
            .to_string();
        let reads = krl_reads
            .get(&ty)
            .unwrap_or_else(|| panic!("READ_ONE has no CASE for {ty}"));
        // Each attribute read once: a second read would take the next
        // message's value.
        let written: Vec<String> = written_tags(&out).into_iter().collect();
        assert_eq!(reads, &written, "READ_ONE's reads for {ty}");
        seen.insert(ty);
    }
    let cased: BTreeSet<String> = krl_reads.keys().cloned().collect();
    assert_eq!(cased, seen, "READ_ONE handles exactly the codec's types");
}

/// The KRL's texts of the RSI failures' error codes are the codec's
/// (`proto::msg::RsiFailure`): SEND_ERROR's `CASE 11` .. `CASE 16`.
#[test]
fn the_krl_program_names_rsi_failures_as_the_protocol_does() {
    let src = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../robot/kuka/tandem_cell.src"
    ))
    .unwrap();
    for f in proto::RsiFailure::ALL {
        let case = format!(
            "CASE {}\n  RET=EKI_SetString(\"TandemCell\",\"Robot/Msg/@Text\",\"{}\")",
            f.code(),
            f.text()
        );
        assert!(src.contains(&case), "SEND_ERROR lacks {case}");
        assert_eq!(proto::RsiFailure::from_code(f.code()), Some(f));
    }
    assert_eq!(proto::RsiFailure::from_code(7), None);
}

/// The assignments and calls of `body`, printed (`X=value`, `NAME(args)`),
/// in the order they are written, those in IF and SWITCH branches included.
fn statements(body: &[krl::ast::Stmt]) -> Vec<String> {
    use krl::ast::Stmt;
    let mut out = Vec::new();
    for s in body {
        match s {
            Stmt::Assign { target, value } => out.push(format!(
                "{}={}",
                krl::print::expr(target),
                krl::print::expr(value)
            )),
            Stmt::Call(c) => {
                let args: Vec<String> = c.args.iter().map(krl::print::expr).collect();
                out.push(format!("{}({})", c.name.text, args.join(",")));
            }
            Stmt::If { then, other, .. } => {
                out.extend(statements(then));
                out.extend(statements(other));
            }
            Stmt::Switch { cases, default, .. } => {
                for (_, b) in cases {
                    out.extend(statements(b));
                }
                if let Some(b) = default {
                    out.extend(statements(b));
                }
            }
            _ => {}
        }
    }
    out
}

/// A Correct is the motion by corrections alone of a Follow in the context
/// TandemRsi: KIND_OF's code for "Correct" dispatches to EXEC_CORRECT,
/// which runs RSI_MOVE; both RSI_MOVE and RSI_FOLLOW run RSI_BY_CORR, which
/// clears the PC's end flag `$OUT[801]` (DiO bit 0) before
/// `RSI_ON(#ABSOLUTE)`, reads it after `RSI_MOVECORR()` and, when it is
/// still FALSE, sets `RSI_FAIL` to the number whose Error code
/// (10 + `RSI_FAIL`) is `RsiFailure::Ended`'s.
#[test]
fn the_krl_program_reports_the_controllers_end_of_rsi_as_ended() {
    use krl::ast::{Expr, Stmt};
    let module = krl_module();
    let of = |name: &str| statements(&routine(&module, name).body);
    let at = |body: &[String], line: &str| {
        body.iter()
            .position(|l| l == line)
            .unwrap_or_else(|| panic!("no {line} in {body:#?}"))
    };
    // The dispatch: KIND_OF("Correct") is the main loop's CASE of EXEC_CORRECT.
    let code = routine(&module, "KIND_OF")
        .body
        .iter()
        .find_map(|s| match s {
            Stmt::If {
                cond: Expr::Call(c),
                then,
                ..
            } if str_arg(c, 1) == Some("Correct") => match then.as_slice() {
                [
                    Stmt::Return {
                        value: Some(Expr::Int(n, _)),
                        ..
                    },
                ] => Some(*n),
                _ => None,
            },
            _ => None,
        })
        .expect("KIND_OF returns a code for Correct");
    fn find_case(body: &[Stmt], code: i64) -> Option<Vec<String>> {
        body.iter().find_map(|s| match s {
            Stmt::Switch { cases, .. } => cases
                .iter()
                .find(|(v, _)| matches!(v.as_slice(), [Expr::Int(n, _)] if *n == code))
                .map(|(_, b)| statements(b)),
            Stmt::If { then, other, .. } => {
                find_case(then, code).or_else(|| find_case(other, code))
            }
            Stmt::Loop { body, .. } => find_case(body, code),
            _ => None,
        })
    }
    let main = &module.routines[0].body;
    assert_eq!(
        find_case(main, code),
        Some(vec!["EXEC_CORRECT()".to_string()]),
        "the main loop's CASE {code}"
    );
    let exec = of("EXEC_CORRECT");
    assert!(at(&exec, "RSI_MOVE()") < at(&exec, "SEND_CORR_END(ID)"));
    let exec = of("EXEC_FOLLOW");
    assert!(at(&exec, "RSI_FOLLOW()") < at(&exec, "SEND_CORR_END(ID)"));
    for name in ["RSI_MOVE", "RSI_FOLLOW"] {
        at(&of(name), "RSI_BY_CORR()");
    }
    assert!(
        at(
            &of("RSI_MOVE"),
            "RET=RSI_CREATE(\"TandemRsi\",RSI_CONT,TRUE)"
        ) < at(&of("RSI_MOVE"), "RSI_BY_CORR()")
    );
    // The flag around the corrected motion.
    let body = of("RSI_BY_CORR");
    let clear = at(&body, "$OUT[801]=FALSE");
    let on = at(&body, "RET=RSI_ON(#ABSOLUTE)");
    let moved = at(&body, "RSI_MOVECORR()");
    let read = at(&body, "PC_END=$OUT[801]");
    assert!(clear < on && on < moved && moved < read, "{body:#?}");
    let ended = body
        .iter()
        .skip(read)
        .find_map(|l| l.strip_prefix("RSI_FAIL="))
        .and_then(|n| n.parse::<u16>().ok())
        .expect("RSI_FAIL set after the flag is read");
    assert_eq!(
        proto::RsiFailure::from_code(10 + ended),
        Some(proto::RsiFailure::Ended)
    );
    // And the report: 10 + RSI_FAIL, or Done.
    let report = of("SEND_CORR_END");
    at(&report, "SEND_ERROR(ID,10 + RSI_FAIL)");
}
