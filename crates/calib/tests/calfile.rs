//! Tests of the calibration file, `calib::calfile`: parsing never panics and
//! errors are one line, generated files round-trip, every check rejects what
//! it should, and writing is atomic.
#![allow(clippy::unwrap_used)]

use std::f64::consts::PI;
use std::path::Path;

use calib::CalibError;
use calib::calfile::{
    BaseRecord, CalibrationFile, FORMAT, InstrumentRecord, MAX_FILE_BYTES, Matrix4Rows, PairRecord,
    PredictedError, RailRecord, RobotRecord, VERSION, from_rows, rows,
};
use nalgebra::{Isometry3, Vector3};
use proptest::prelude::*;
use serde_json::{Value, json};

// ---------------------------------------------------------------- helpers

fn iso(t: [f64; 3], w: [f64; 3]) -> Isometry3<f64> {
    Isometry3::new(Vector3::from(t), Vector3::from(w))
}

fn rail(direction: [f64; 3], in_base: Option<[f64; 3]>) -> RailRecord {
    RailRecord {
        direction_in_tracker: direction,
        origin_in_tracker: [3199.9, -2500.6, -250.1],
        direction_in_base: in_base,
        length_mm: 30000.0,
        straightness_vertical_mm: 0.37,
        straightness_lateral_mm: 0.16,
        straightness: vec![[0.0, 0.01, -0.02], [15000.0, -0.18, 0.07]],
    }
}

/// A complete, valid calibration file.
fn valid() -> CalibrationFile {
    let unit = Vector3::new(-0.5, 0.866, 0.0006).normalize();
    CalibrationFile {
        format: FORMAT.into(),
        version: VERSION,
        created: "2024-05-01T12:00:00Z".into(),
        instrument: InstrumentRecord {
            name: "Leica AT500".into(),
            point_sigma_mm: 0.0187,
        },
        base1_from_base2: rows(&iso([3983.59, -11.24, 4.29], [0.002, -0.001, 3.1377])),
        pair: Some(PairRecord {
            points: 12,
            rms_mm: 0.042,
            max_mm: 0.073,
            predicted_error_mm: PredictedError {
                centroid: 0.0132,
                workspace_worst: 0.2008,
                from_bases: Some([0.011, 0.19]),
            },
            outliers: vec!["N07".into()],
            warnings: vec!["a warning".into()],
        }),
        robots: vec![
            RobotRecord {
                id: 1,
                tracker_from_base: Some(rows(&iso([3200.0, -2500.0, -1450.0], [0.0, 0.0, 0.52]))),
                base: Some(BaseRecord {
                    covariance: Some(diagonal_covariance([
                        0.004, 0.0004, 0.00003, 2e-7, 2e-6, 5e-7,
                    ])),
                    plane_rms_mm: 0.02,
                    plane_flatness_mm: 0.07,
                    circle_radius_mm: 2450.03,
                    circle_rms_mm: 0.023,
                    arc_deg: 120.0,
                    axis_tilt_deg: 0.0017,
                }),
                rail: Some(rail([unit.x, unit.y, unit.z], Some([0.0, 1.0, 0.0]))),
            },
            RobotRecord {
                id: 2,
                tracker_from_base: Some(rows(&iso([-2900.0, 2700.0, -1380.0], [0.0, 0.0, -2.6]))),
                base: None,
                rail: Some(rail([unit.x, unit.y, unit.z], None)),
            },
        ],
    }
}

/// The valid file as JSON, changed by `edit`.
fn edited(edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut v = serde_json::to_value(valid()).unwrap();
    edit(&mut v);
    serde_json::to_vec_pretty(&v).unwrap()
}

/// The problem of a rejected file, checking the error names the file and is one line.
fn rejected(bytes: &[u8]) -> String {
    match CalibrationFile::parse("cal.json", bytes) {
        Err(e) => {
            let text = e.to_string();
            assert!(!text.contains('\n'), "multi-line error: {text:?}");
            match e {
                CalibError::CalibrationFile { file, problem } => {
                    assert_eq!(file, "cal.json");
                    assert_eq!(text, format!("cal.json: {problem}"));
                    problem
                }
                other => panic!("unexpected error {other:?}"),
            }
        }
        Ok(cal) => panic!("expected a rejection, got {cal:?}"),
    }
}

fn assert_rejected(bytes: &[u8], expected: &str) {
    let problem = rejected(bytes);
    assert!(
        problem.contains(expected),
        "expected {expected:?} in {problem:?}"
    );
}

/// Two JSON values are equal, numbers to within a few ulps (see
/// `floats_round_trip_bit_exactly`).
fn assert_same_json(a: &Value, b: &Value, at: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            let ulps = (x.to_bits() as i64)
                .wrapping_sub(y.to_bits() as i64)
                .unsigned_abs();
            let close = x == y
                || (x.signum() == y.signum() && ulps <= 4)
                || (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs());
            assert!(close, "{at}: {x:?} != {y:?}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                assert_same_json(u, v, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}"
            );
            for (k, u) in x {
                assert_same_json(u, &y[k], &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

fn assert_same_file(a: &CalibrationFile, b: &CalibrationFile) {
    // Everything but the floats compares exactly.
    assert_eq!(
        (&a.format, a.version, &a.created, &a.instrument.name),
        (&b.format, b.version, &b.created, &b.instrument.name)
    );
    assert_same_json(
        &serde_json::to_value(a).unwrap(),
        &serde_json::to_value(b).unwrap(),
        "",
    );
}

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

// ---------------------------------------------------------------- strategies

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e4..1e4f64,
        any::<f64>().prop_filter("finite", |v| v.is_finite()),
    ]
}

fn transform() -> impl Strategy<Value = Matrix4Rows> {
    (
        prop::array::uniform3(-1e5..1e5f64),
        prop::array::uniform3(-3.0..3.0f64),
    )
        .prop_map(|(t, w)| rows(&iso(t, w)))
}

fn unit_vector() -> impl Strategy<Value = [f64; 3]> {
    (0.0..PI, -PI..PI).prop_map(|(theta, phi)| {
        [
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        ]
    })
}

fn diagonal_covariance(d: [f64; 6]) -> calib::calfile::Covariance6Rows {
    let mut c = [[0.0; 6]; 6];
    for k in 0..6 {
        c[k][k] = d[k];
    }
    c
}

fn text() -> impl Strategy<Value = String> {
    "(?s).{0,24}"
}

fn base_record() -> impl Strategy<Value = BaseRecord> {
    prop::array::uniform6(finite()).prop_map(|v| BaseRecord {
        covariance: Some(diagonal_covariance(v.map(|x| x.abs()))),
        plane_rms_mm: v[0],
        plane_flatness_mm: v[1],
        circle_radius_mm: v[2],
        circle_rms_mm: v[3],
        arc_deg: v[4],
        axis_tilt_deg: v[5],
    })
}

fn rail_record() -> impl Strategy<Value = RailRecord> {
    (
        unit_vector(),
        prop::array::uniform3(finite()),
        prop::option::of(unit_vector()),
        prop::array::uniform3(finite()),
    )
        .prop_map(|(d, o, b, v)| RailRecord {
            direction_in_tracker: d,
            origin_in_tracker: o,
            direction_in_base: b,
            length_mm: v[0],
            straightness_vertical_mm: v[1],
            straightness_lateral_mm: v[2],
            straightness: vec![[0.0, v[1], v[2]]],
        })
}

fn robot(id: u32) -> impl Strategy<Value = RobotRecord> {
    (
        prop::option::of(transform()),
        prop::option::of(base_record()),
        prop::option::of(rail_record()),
    )
        .prop_map(move |(tracker_from_base, base, rail)| RobotRecord {
            id,
            tracker_from_base,
            base,
            rail,
        })
}

fn pair_record() -> impl Strategy<Value = PairRecord> {
    (
        0usize..1000,
        prop::array::uniform4(finite()),
        prop::collection::vec(text(), 0..3),
        prop::collection::vec(text(), 0..3),
    )
        .prop_map(|(points, v, outliers, warnings)| PairRecord {
            points,
            rms_mm: v[0],
            max_mm: v[1],
            predicted_error_mm: PredictedError {
                centroid: v[2],
                workspace_worst: v[3],
                from_bases: None,
            },
            outliers,
            warnings,
        })
}

fn calibration_file() -> impl Strategy<Value = CalibrationFile> {
    let sigma = prop_oneof![
        Just(0.0),
        0.0..1.0f64,
        any::<f64>().prop_filter("finite, >= 0", |v| v.is_finite() && *v >= 0.0),
    ];
    let robots = prop_oneof![
        Just(Vec::new()),
        robot(1).prop_map(|r| vec![r]),
        robot(2).prop_map(|r| vec![r]),
        (robot(1), robot(2)).prop_map(|(a, b)| vec![a, b]),
    ];
    (
        text(),
        text(),
        sigma,
        transform(),
        prop::option::of(pair_record()),
        robots,
    )
        .prop_map(
            |(created, name, point_sigma_mm, base1_from_base2, pair, robots)| CalibrationFile {
                format: FORMAT.into(),
                version: VERSION,
                created,
                instrument: InstrumentRecord {
                    name,
                    point_sigma_mm,
                },
                base1_from_base2,
                pair,
                robots,
            },
        )
}

// ---------------------------------------------------------------- properties

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic_and_errors_are_one_line(
        bytes in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        if let Err(e) = CalibrationFile::parse("cal.json", &bytes) {
            let text = e.to_string();
            prop_assert!(!text.contains('\n'), "{text:?}");
            prop_assert!(text.starts_with("cal.json: "), "{text:?}");
        }
    }

    #[test]
    fn json_like_text_never_panics_and_errors_are_one_line(
        text in r#"\{("(format|version|robots|id|rail|x\n)":(1|2|"tandem-calibration"|"a\\nb"|null|\[\]|\{\}|-1|1e999),?){0,6}\}?"#,
    ) {
        if let Err(e) = CalibrationFile::parse("cal.json", text.as_bytes()) {
            let msg = e.to_string();
            prop_assert!(!msg.contains('\n'), "{msg:?}");
        }
    }

    #[test]
    fn mutated_valid_files_never_panic_and_errors_are_one_line(
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
    ) {
        let mut bytes = valid().to_json().into_bytes();
        for (at, byte) in edits {
            let i = at.index(bytes.len());
            bytes[i] = byte;
        }
        if let Err(e) = CalibrationFile::parse("cal.json", &bytes) {
            let msg = e.to_string();
            prop_assert!(!msg.contains('\n'), "{msg:?}");
        }
    }

    #[test]
    fn generated_files_round_trip(cal in calibration_file()) {
        let json = cal.to_json();
        prop_assert!(json.ends_with("}\n"), "{json:?}");
        let back = CalibrationFile::parse("cal.json", json.as_bytes());
        prop_assert!(back.is_ok(), "{:?}\n{json}", back.err());
        let back = back.unwrap();
        assert_same_file(&back, &cal);
        // The matrices are usable transforms.
        prop_assert!(back.base1_from_base2().is_ok());
        for r in &back.robots {
            if let Some(m) = &r.tracker_from_base {
                prop_assert!(from_rows(m).is_ok());
            }
        }
    }
}

/// The calibration file reproduces the numbers the cell calibrated with, bit
/// for bit. (serde_json reads some shortest-representation floats one ulp off
/// unless its `float_roundtrip` feature is on; the workspace turns it on.)
#[test]
fn floats_round_trip_bit_exactly() {
    let mut cal = valid();
    // A value taken from the sample session that comes back one ulp off.
    cal.instrument.point_sigma_mm = 0.018_668_712_685_488_878;
    let back = CalibrationFile::parse("cal.json", cal.to_json().as_bytes()).unwrap();
    assert_eq!(back, cal);
}

// ---------------------------------------------------------------- accepted

#[test]
fn valid_file_parses_to_itself() {
    let cal = valid();
    let back = CalibrationFile::parse("cal.json", cal.to_json().as_bytes()).unwrap();
    assert_same_file(&back, &cal);
    assert_eq!(
        back.robots[0].rail.as_ref().unwrap().direction_in_base,
        Some([0.0, 1.0, 0.0])
    );
    assert!(back.robots[1].base.is_none());
}

#[test]
fn optional_parts_may_be_left_out() {
    let bytes = edited(|v| {
        let o = v.as_object_mut().unwrap();
        o.remove("pair");
        o.insert("robots".into(), json!([{"id": 1}]));
    });
    let cal = CalibrationFile::parse("cal.json", &bytes).unwrap();
    assert!(cal.pair.is_none());
    assert_eq!(cal.robots.len(), 1);
    assert!(cal.robots[0].tracker_from_base.is_none() && cal.robots[0].rail.is_none());
}

#[test]
fn rounding_in_a_stored_rotation_is_accepted() {
    let bytes = edited(|v| {
        let x = v["base1_from_base2"][0][0].as_f64().unwrap();
        v["base1_from_base2"][0][0] = json!(x + 1e-9);
    });
    let cal = CalibrationFile::parse("cal.json", &bytes).unwrap();
    let r = cal
        .base1_from_base2()
        .unwrap()
        .rotation
        .to_rotation_matrix();
    let m = r.matrix();
    // Re-orthonormalised on reading.
    assert!(
        (m.transpose() * m - nalgebra::Matrix3::identity())
            .abs()
            .max()
            < 1e-12
    );
}

// ---------------------------------------------------------------- rejected

#[test]
fn rejects_wrong_format() {
    let bytes = edited(|v| v["format"] = json!("tandem-calib"));
    assert_eq!(
        rejected(&bytes),
        r#"format is "tandem-calib", expected "tandem-calibration""#
    );
}

#[test]
fn rejects_missing_format() {
    let bytes = edited(|v| {
        v.as_object_mut().unwrap().remove("format");
    });
    assert_rejected(&bytes, r#"no "format" field"#);
    let bytes = edited(|v| v["format"] = Value::Null);
    assert_rejected(&bytes, r#"no "format" field"#);
}

#[test]
fn format_with_control_characters_gives_a_one_line_error() {
    // `rejected` checks the message is one line.
    let problem = rejected(br#"{"format": "tandem\ncalibration\r\n", "version": 1}"#);
    assert!(problem.starts_with("format is "), "{problem}");
    assert!(problem.contains(r"tandem\ncalibration"), "{problem}");
}

#[test]
fn rejects_newer_version() {
    let bytes = edited(|v| v["version"] = json!(2));
    assert_eq!(rejected(&bytes), "version 2; this build reads version 1");
    // The version is judged before the rest of the structure.
    let bytes = edited(|v| {
        v["version"] = json!(2);
        v["robots"] = json!("not a list");
        v.as_object_mut().unwrap().remove("created");
    });
    assert_eq!(rejected(&bytes), "version 2; this build reads version 1");
}

#[test]
fn rejects_missing_version() {
    let bytes = edited(|v| {
        v.as_object_mut().unwrap().remove("version");
    });
    assert_eq!(rejected(&bytes), r#"no "version" field"#);
}

#[test]
fn rejects_missing_required_field() {
    let bytes = edited(|v| {
        v.as_object_mut().unwrap().remove("created");
    });
    assert_rejected(&bytes, "missing field `created`");
}

fn scale_rotation(m: &mut Value, factor: f64) {
    for i in 0..3 {
        for j in 0..3 {
            let x = m[i][j].as_f64().unwrap();
            m[i][j] = json!(x * factor);
        }
    }
}

#[test]
fn rejects_scaled_rotation() {
    let bytes = edited(|v| scale_rotation(&mut v["base1_from_base2"], 1.01));
    let problem = rejected(&bytes);
    assert!(
        problem.starts_with(
            "base1_from_base2: matrix is not a rigid transform: rotation block is not orthonormal"
        ),
        "{problem}"
    );
    let bytes = edited(|v| scale_rotation(&mut v["robots"][1]["tracker_from_base"], 0.999));
    assert_rejected(
        &bytes,
        "robot 2: tracker_from_base: matrix is not a rigid transform",
    );
}

#[test]
fn rejects_reflection() {
    let flip = |m: &mut Value| {
        for i in 0..3 {
            let x = m[i][2].as_f64().unwrap();
            m[i][2] = json!(-x);
        }
    };
    let bytes = edited(|v| flip(&mut v["base1_from_base2"]));
    assert_rejected(
        &bytes,
        "base1_from_base2: matrix is not a rigid transform: rotation block is a reflection",
    );
    let bytes = edited(|v| flip(&mut v["robots"][0]["tracker_from_base"]));
    assert_rejected(
        &bytes,
        "robot 1: tracker_from_base: matrix is not a rigid transform: rotation block is a reflection",
    );
}

#[test]
fn rejects_wrong_bottom_row() {
    for bottom in [
        json!([0.0, 0.0, 0.0, 2.0]),
        json!([0.0, 0.0, 1.0, 1.0]),
        json!([1e-9, 0.0, 0.0, 1.0]),
    ] {
        let bytes = edited(|v| v["base1_from_base2"][3] = bottom.clone());
        assert_rejected(
            &bytes,
            "base1_from_base2: matrix is not a rigid transform: bottom row",
        );
    }
}

#[test]
fn rejects_wrong_matrix_shape() {
    let bytes = edited(|v| {
        v["base1_from_base2"].as_array_mut().unwrap().pop();
    });
    assert_rejected(&bytes, "invalid length 3");
}

#[test]
fn rejects_duplicate_robot_id() {
    let bytes = edited(|v| v["robots"][1]["id"] = json!(1));
    assert_eq!(rejected(&bytes), "robot 1 appears twice");
}

#[test]
fn rejects_non_unit_rail_direction() {
    let bytes = edited(|v| {
        let d = &mut v["robots"][0]["rail"]["direction_in_tracker"];
        for i in 0..3 {
            let x = d[i].as_f64().unwrap();
            d[i] = json!(x * 1.001);
        }
    });
    assert_rejected(
        &bytes,
        "robot 1: rail direction_in_tracker is not a unit vector",
    );
    let bytes = edited(|v| v["robots"][0]["rail"]["direction_in_base"] = json!([0.0, 0.0, 0.0]));
    assert_rejected(
        &bytes,
        "robot 1: rail direction_in_base is not a unit vector (length 0)",
    );
    let bytes = edited(|v| v["robots"][1]["rail"]["direction_in_base"] = json!([0.0, 2.0, 0.0]));
    assert_rejected(
        &bytes,
        "robot 2: rail direction_in_base is not a unit vector (length 2)",
    );
}

#[test]
fn rejects_negative_sigma() {
    let bytes = edited(|v| v["instrument"]["point_sigma_mm"] = json!(-0.01));
    assert_eq!(
        rejected(&bytes),
        "instrument.point_sigma_mm must be a non-negative number"
    );
}

#[test]
fn rejects_invalid_json() {
    for bytes in [
        &b""[..],
        b"{",
        b"{not json}",
        b"\xff\xfe",
        b"[1, 2]",
        b"null",
    ] {
        let problem = rejected(bytes);
        assert!(problem.starts_with("not valid JSON: "), "{problem}");
    }
    // Trailing garbage after a valid file.
    let mut bytes = valid().to_json().into_bytes();
    bytes.extend_from_slice(b"{}");
    rejected(&bytes);
}

#[test]
fn rejects_every_truncation() {
    let json = valid().to_json();
    let end = json.rfind('}').unwrap();
    for cut in (0..end).step_by(7) {
        rejected(&json.as_bytes()[..cut]);
    }
}

// ---------------------------------------------------------------- reading and writing

#[test]
fn write_then_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calibration.json");
    let cal = valid();
    cal.write(&path).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), cal.to_json());
    assert_same_file(&CalibrationFile::read(&path).unwrap(), &cal);
    assert_eq!(dir_entries(dir.path()), ["calibration.json"]);
}

#[test]
fn write_into_missing_directory_fails_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing").join("calibration.json");
    match valid().write(&path) {
        Err(CalibError::Write { file, .. }) => assert_eq!(file, path.display().to_string()),
        other => panic!("unexpected {other:?}"),
    }
    assert!(dir_entries(dir.path()).is_empty());
}

#[test]
fn failed_rename_removes_the_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    // The target is a directory: the temporary file is written, the rename fails.
    let path = dir.path().join("calibration.json");
    std::fs::create_dir(&path).unwrap();
    std::fs::write(path.join("keep"), b"x").unwrap();
    let err = valid().write(&path).unwrap_err();
    assert!(matches!(err, CalibError::Write { .. }), "{err:?}");
    assert!(!err.to_string().contains('\n'));
    assert_eq!(dir_entries(dir.path()), ["calibration.json"]);
    assert_eq!(dir_entries(&path), ["keep"]);
}

#[test]
fn overwrite_replaces_the_whole_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calibration.json");
    let mut big = valid();
    big.pair.as_mut().unwrap().warnings = vec!["w".repeat(5000); 4];
    big.write(&path).unwrap();
    // A reader holding the old file (here, a second link to it) keeps the
    // complete old file: the new one replaces the name, not the contents.
    let held = dir.path().join("held.json");
    std::fs::hard_link(&path, &held).unwrap();
    let small = CalibrationFile {
        pair: None,
        robots: Vec::new(),
        ..valid()
    };
    small.write(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes, small.to_json().into_bytes());
    let back = CalibrationFile::read(&path).unwrap();
    assert!(back.pair.is_none() && back.robots.is_empty());
    assert_same_file(&back, &small);
    assert_eq!(std::fs::read_to_string(&held).unwrap(), big.to_json());
    assert_eq!(dir_entries(dir.path()), ["calibration.json", "held.json"]);
}

#[test]
fn read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.json");
    match CalibrationFile::read(&missing) {
        Err(CalibError::CalibrationFile { file, problem }) => {
            assert_eq!(file, missing.display().to_string());
            assert!(problem.starts_with("cannot read"), "{problem}");
        }
        other => panic!("unexpected {other:?}"),
    }
    let large = dir.path().join("large.json");
    let f = std::fs::File::create(&large).unwrap();
    f.set_len(MAX_FILE_BYTES + 1).unwrap();
    match CalibrationFile::read(&large) {
        Err(CalibError::CalibrationFile { problem, .. }) => {
            assert_eq!(
                problem,
                format!("larger than {MAX_FILE_BYTES} bytes, the most a calibration file may have")
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, b"{\"format\": \"other\", \"version\": 1}").unwrap();
    let err = CalibrationFile::read(&bad).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: format is \"other\", expected \"tandem-calibration\"",
            bad.display()
        )
    );
}

#[test]
fn rejects_a_base_covariance_that_is_not_one() {
    let bytes = edited(|v| v["robots"][0]["base"]["covariance"][0][3] = 1.0.into());
    assert_rejected(
        &bytes,
        "robot 1: base.covariance: element (0, 3) is 1 and (3, 0) is 0: not symmetric",
    );
    let bytes = edited(|v| v["robots"][0]["base"]["covariance"][4][4] = (-1.0).into());
    assert_rejected(
        &bytes,
        "robot 1: base.covariance: variance 4 is -1, not a non-negative number",
    );
    // Files written before the covariance existed still read.
    let bytes = edited(|v| {
        v["robots"][0]["base"]
            .as_object_mut()
            .unwrap()
            .remove("covariance");
    });
    let cal = CalibrationFile::parse("old.json", &bytes).unwrap();
    assert!(cal.robots[0].base_covariance().is_none());
    assert!(valid().robots[0].base_covariance().is_some());
}

#[test]
fn a_translation_beyond_any_cell_is_refused_naming_the_frame() {
    let bytes = edited(|v| v["base1_from_base2"][0][3] = json!(1e308));
    assert_rejected(
        &bytes,
        "base1_from_base2: a translation of 1.000e308 mm is beyond",
    );
    let bytes = edited(|v| v["robots"][1]["tracker_from_base"][2][3] = json!(-2e6));
    assert_rejected(&bytes, "robot 2: tracker_from_base: a translation of 2.");
}
