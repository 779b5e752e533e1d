//! The fuzz targets as tests: for each target, every file of its corpus
//! (`crates/fuzz/corpus/TARGET/`) as it is, then bolero's inputs, each
//! checked as a mutation of the corpus and as raw bytes.
//!
//! Under `cargo test` bolero runs a bounded number of random inputs
//! (`TANDEM_FUZZ_ITERATIONS`, default [`ITERATIONS`]; a failure prints the
//! seed to replay it with); under `cargo bolero test fuzz::TARGET` the same
//! targets run coverage-guided with libFuzzer. `write_corpus` (ignored)
//! writes the corpus's generated files again.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use fuzz::mutate::mutate;
use fuzz::targets::{self, ALL, Target};

/// Random inputs per target in the test suite.
const ITERATIONS: usize = 2000;

/// The largest input bolero generates: a corpus seed is picked by the input,
/// so the input itself only needs room for the edits.
const MAX_INPUT: usize = 4096;

fn corpus_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(name)
}

/// The target's corpus files, sorted by name (so that an input picks the
/// same seed on every machine).
fn corpus(name: &str) -> Vec<Vec<u8>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(corpus_dir(name))
        .unwrap_or_else(|e| panic!("corpus/{name}: {e}"))
        .map(|e| e.unwrap().path())
        .collect();
    paths.sort();
    let files: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(!files.is_empty(), "corpus/{name} is empty");
    files
}

fn target(name: &str) -> &'static Target {
    ALL.iter().find(|t| t.name == name).unwrap()
}

fn iterations() -> usize {
    std::env::var("TANDEM_FUZZ_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(ITERATIONS)
}

macro_rules! fuzz_target {
    ($name:ident) => {
        #[test]
        fn $name() {
            let t = target(stringify!($name));
            let seeds = corpus(t.name);
            for seed in &seeds {
                (t.check)(seed);
            }
            bolero::check!()
                .with_iterations(iterations())
                .with_max_len(MAX_INPUT)
                .for_each(|input: &[u8]| {
                    (t.check)(&mutate(&seeds, input));
                    (t.check)(input);
                });
        }
    };
}

fuzz_target!(binary_frame);
fuzz_target!(eki_to_robot);
fuzz_target!(eki_from_robot);
fuzz_target!(ethercat_frame);
fuzz_target!(rsi_robot);
fuzz_target!(rsi_answer);
fuzz_target!(program_csv);
fuzz_target!(program_catia);
fuzz_target!(program_json);
fuzz_target!(tracker_file);
fuzz_target!(pose_file);
fuzz_target!(calibration_file);
fuzz_target!(cell_config);
fuzz_target!(users_file);
fuzz_target!(robot_model);
fuzz_target!(chain_model);
fuzz_target!(key_file);

#[test]
fn every_target_has_a_test_and_a_corpus() {
    let this = include_str!("fuzz.rs");
    for t in ALL {
        assert!(
            this.contains(&format!("fuzz_target!({});", t.name)),
            "{} has no test here",
            t.name
        );
        assert!(!corpus(t.name).is_empty());
    }
}

/// A corpus file written by [`write_corpus`]: generated, or copied from the
/// repository's data.
fn write(name: &str, file: &str, bytes: &[u8]) {
    let dir = corpus_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(file), bytes).unwrap();
}

fn copy(name: &str, from: &str) {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let bytes = std::fs::read(repo.join(from)).unwrap();
    write(
        name,
        Path::new(from).file_name().unwrap().to_str().unwrap(),
        &bytes,
    );
}

/// Writes the corpus's generated and copied files again (the hand-written
/// ones, such as the EKI messages, are kept): `cargo test -p fuzz --test
/// fuzz -- --ignored write_corpus`.
#[test]
#[ignore = "writes the committed corpus"]
fn write_corpus() {
    use proto::msg::{Command, Frame, Message, Section, VERSION};
    let frame = |seq, sender, message| Frame {
        version: VERSION,
        seq,
        sender,
        timestamp_us: 81_234_500,
        message,
    };
    let binary = |file: &str, f: Frame, key: Option<&[u8; 32]>| {
        let mut out = Vec::new();
        proto::binary::encode(&f, key, &mut out).unwrap();
        write("binary_frame", file, &out);
    };
    binary(
        "hello.bin",
        frame(0, 1, Message::Hello { nonce: [7; 16] }),
        None,
    );
    binary(
        "refused.bin",
        frame(
            0,
            0,
            Message::Refused {
                reason: "refused".into(),
            },
        ),
        None,
    );
    binary(
        "heartbeat.bin",
        frame(3, 1, Message::Heartbeat),
        Some(&targets::KEY),
    );
    binary(
        "ack.bin",
        frame(4, 2, Message::Ack { seq: 3, move_id: 9 }),
        Some(&targets::KEY),
    );
    binary(
        "status.bin",
        frame(
            6,
            2,
            Message::Status(proto::msg::Status {
                joints_deg: [1.5, -90.0, 90.0, 0.0, 45.0, 0.0],
                pose: proto::msg::Kuka {
                    x: 1200.0,
                    y: -35.5,
                    z: 1650.25,
                    a: 180.0,
                    b: 0.0,
                    c: 90.0,
                },
                e1_mm: 4500.0,
                state: proto::msg::RobotState::Moving,
                error_code: 0,
                mode: Some(proto::msg::OperatingMode::AutomaticExternal),
            }),
        ),
        Some(&targets::KEY),
    );
    binary(
        "broadcast.bin",
        frame(
            5,
            0,
            Message::Broadcast {
                sections: vec![
                    Section {
                        address: 1,
                        command: Command::Ping,
                    },
                    Section {
                        address: 2,
                        command: Command::Hold,
                    },
                ],
            },
        ),
        Some(&targets::KEY),
    );
    // The commands of corrected motion: a coordinated move's start and end.
    binary(
        "coordinated.bin",
        frame(
            7,
            0,
            Message::Broadcast {
                sections: vec![
                    Section {
                        address: 1,
                        command: Command::LeadLin(proto::msg::MoveCommand {
                            move_id: 11,
                            target: proto::msg::Kuka {
                                x: 1815.0,
                                y: 250.0,
                                z: 2290.0,
                                a: 0.0,
                                b: 90.0,
                                c: 0.0,
                            },
                            config: proto::msg::ArmConfig::new(2, 10).ok(),
                            e1_mm: 3000.0,
                            motion: proto::msg::MotionType::Lin,
                            speed: 0.2,
                            start_at_us: 90_000_000,
                        }),
                    },
                    Section {
                        address: 2,
                        command: Command::Follow(proto::msg::FollowCommand {
                            move_id: 12,
                            start_at_us: 89_900_000,
                        }),
                    },
                ],
            },
        ),
        Some(&targets::KEY),
    );
    binary(
        "correct.bin",
        frame(
            9,
            0,
            Message::Broadcast {
                sections: vec![Section {
                    address: 1,
                    command: Command::Correct(proto::msg::FollowCommand {
                        move_id: 13,
                        start_at_us: 0,
                    }),
                }],
            },
        ),
        Some(&targets::KEY),
    );
    binary(
        "end_follow.bin",
        frame(
            8,
            0,
            Message::Broadcast {
                sections: vec![Section {
                    address: 2,
                    command: Command::EndFollow,
                }],
            },
        ),
        Some(&targets::KEY),
    );

    use devices_ethercat::frame::{Command as Ecat, Datagram, Frame as EcatFrame, encode};
    let ecat = |file: &str, datagrams: Vec<Datagram>| {
        let mut out = Vec::new();
        let f = EcatFrame {
            destination: [0xff; 6],
            source: [0x02, 0, 0, 0, 0, 1],
            datagrams,
        };
        encode(&f, &mut out).unwrap();
        write("ethercat_frame", file, &out);
    };
    ecat(
        "brd.bin",
        vec![Datagram::new(Ecat::Brd, 0, 0x0130_0000, vec![0; 2])],
    );
    ecat(
        "lrw_and_fprd.bin",
        vec![
            Datagram::new(Ecat::Lrw, 1, 0x0001_0000, vec![1, 2, 3, 4, 5, 6, 7, 8]),
            Datagram::new(Ecat::Fprd, 2, 0x0130_1001, vec![0; 2]),
        ],
    );

    // The RSI exchange of the rsi crate's tests, one datagram per file.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let exchange =
        std::fs::read_to_string(repo.join("crates/rsi/tests/data/exchange-4ms.txt")).unwrap();
    let mut datagrams: Vec<(&str, String)> = Vec::new();
    for line in exchange.lines() {
        if line.starts_with('#') {
            continue;
        }
        if let Some(rest) = line.strip_prefix("robot: ") {
            datagrams.push(("rsi_robot", rest.to_string()));
        } else if let Some(rest) = line.strip_prefix("answer: ") {
            datagrams.push(("rsi_answer", rest.to_string()));
        } else if let Some(last) = datagrams.last_mut() {
            last.1.push('\n');
            last.1.push_str(line);
        }
    }
    for (i, (target, text)) in datagrams.iter().enumerate() {
        write(target, &format!("exchange-{i:02}.xml"), text.as_bytes());
    }
    copy("program_csv", "data/programs/sample.csv");
    copy("program_catia", "data/programs/sample.catia.txt");
    copy("program_json", "data/programs/sample.json");
    for f in ["common1.csv", "robot1_plane.csv", "robot2_circle.csv"] {
        copy("tracker_file", &format!("data/sample/{f}"));
    }
    copy("tracker_file", "data/paper/table1_base1.csv");
    copy("cell_config", "data/cell/twin.toml");
    copy("robot_model", "crates/kin/models/kr500_r2830.json");

    let mut users = control::Users::default();
    users
        .set("ana", control::Role::Operator, "correct horse")
        .unwrap();
    users
        .set("ben", control::Role::Viewer, "battery staple")
        .unwrap();
    write("users_file", "users.toml", users.to_toml().as_bytes());

    let model = kin::RobotModel::kr500_r2830().unwrap();
    write(
        "chain_model",
        "kr500.chain.json",
        kin::chain::ChainModel::from_nominal(&model)
            .to_json()
            .as_bytes(),
    );
    write(
        "key_file",
        "robot1.key",
        b"# robot 1\n00112233445566778899aabbccddeeff\n0123456789ABCDEF0123456789abcdef\n",
    );
}
