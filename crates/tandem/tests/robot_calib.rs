//! End to end: `tandem sim robot-session` writes a small robot session on
//! the twin, `tandem calib robot` identifies the robot from it, prints the
//! documented JSON keys, writes the model file, and refuses bad input with
//! one-line errors and exit code 2.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert_eq!(
        o.status.code(),
        Some(0),
        "tandem {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn input_error(args: &[&str], needle: &str) {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "tandem {args:?}: {err}");
    assert!(o.stdout.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains(needle), "{err:?} should contain {needle:?}");
}

fn p(dir: &Path, name: &str) -> String {
    dir.join(name).to_str().unwrap().to_owned()
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"))
}

#[test]
fn robot_session_then_identification_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = ok(&[
        "sim",
        "robot-session",
        "--robot",
        "2",
        "--poses",
        "60",
        "--check-poses",
        "40",
        "--seed",
        "5",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(
        out.contains("60 identification poses, 40 check poses"),
        "{out}"
    );
    for f in ["robot2_poses.csv", "robot2_check.csv", "robot2_truth.json"] {
        assert!(d.join(f).is_file(), "{f}");
    }
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("robot2_truth.json")).unwrap())
            .unwrap();
    assert_eq!(truth["robot"], 2);
    assert!(truth["truth_model"]["opw_mm"]["c2"].is_number());

    let model = p(d, "robot2.json");
    let text = ok(&[
        "calib",
        "robot",
        "--poses",
        &p(d, "robot2_poses.csv"),
        "--check",
        &p(d, "robot2_check.csv"),
        "--out",
        &model,
        "--json",
    ]);
    let v: Value = serde_json::from_str(&text).unwrap();
    let params = v["parameters"].as_array().unwrap();
    assert!(params.len() >= 20);
    for p in params {
        for k in ["name", "nominal", "identified", "sigma"] {
            assert!(!p[k].is_null(), "{k} in {p}");
        }
    }
    assert!(v["unidentifiable"].is_array());
    assert!(num(&v["observability"], "o1") > 0.0);
    assert!(num(&v["observability"], "condition_number") >= 1.0);
    let (before, after) = (num(&v, "rms_before_mm"), num(&v, "rms_after_mm"));
    // A geometric model takes out the kinematic part; the full twin's
    // compliance and lost motion stay (README).
    assert!(after < before / 3.0, "rms {before} -> {after}");
    let (val, nom) = (&v["validation"], &v["validation_nominal"]);
    assert_eq!(val["points"], 40);
    assert_eq!(nom["points"], 40);
    // On this small set (60 poses) the full twin leaves about a third.
    assert!(
        num(val, "mean_mm") < num(nom, "mean_mm") / 2.0,
        "{val} vs {nom}"
    );
    assert!(num(val, "max_mm") >= num(val, "mean_mm"));
    let written: Value = serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(written["format"], "tandem-chain-model");

    // A known target: not identified, and the flange's offset along A6 is.
    let v: Value = serde_json::from_str(&ok(&[
        "calib",
        "robot",
        "--poses",
        &p(d, "robot2_poses.csv"),
        "--target",
        "60,150,0",
        "--json",
    ]))
    .unwrap();
    let names: Vec<&str> = v["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"flange z") && !names.contains(&"target x"),
        "{names:?}"
    );

    // The readable report.
    let text = ok(&["calib", "robot", "--poses", &p(d, "robot2_poses.csv")]);
    assert!(
        text.contains("RMS residual:") && text.contains("Observability: O1"),
        "{text}"
    );
}

#[test]
fn bad_input_is_one_line_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bad = p(d, "bad.csv");
    std::fs::write(
        &bad,
        "name,a1,a2,a3,a4,a5,a6,x,y,z\nP1,0,-90,90,0,0,0,1,2,3\nP2,0,minus,90,0,0,0,1,2,3\n",
    )
    .unwrap();
    input_error(
        &["calib", "robot", "--poses", &bad],
        "bad.csv:3: a2 is not a number",
    );
    let few = p(d, "few.csv");
    std::fs::write(
        &few,
        "name,a1,a2,a3,a4,a5,a6,x,y,z\nP1,0,-90,90,0,0,0,1,2,3\n",
    )
    .unwrap();
    input_error(
        &["calib", "robot", "--poses", &few],
        "few.csv: 1 poses give 3 equations",
    );
    input_error(
        &[
            "sim",
            "robot-session",
            "--robot",
            "3",
            "--out",
            d.to_str().unwrap(),
        ],
        "--robot: 3 is not 1 or 2",
    );
    input_error(
        &[
            "calib",
            "robot",
            "--poses",
            &few,
            "--model",
            &p(d, "missing.json"),
        ],
        "missing.json: cannot read",
    );
}
