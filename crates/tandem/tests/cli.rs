//! End-to-end tests of the `tandem` command line: the calibration workflows on
//! the shipped sample and paper data, the JSON keys scripts rely on, the
//! calibration file, the plots, the exit codes and one-line errors for bad
//! input, and that `--out` never leaves a partial or clobbered file.

#![allow(clippy::unwrap_used)]

use std::fmt::Write as _;
use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_tandem");
const SAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/sample");
const PAPER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/paper");
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

type Mat4 = [[f64; 4]; 4];

// ---------------------------------------------------------------- helpers

fn sample(name: &str) -> String {
    format!("{SAMPLE}/{name}")
}

fn paper(name: &str) -> String {
    format!("{PAPER}/{name}")
}

fn path_str(p: &Path) -> String {
    p.to_str().unwrap().to_owned()
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs a command that must succeed and returns its stdout.
fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert_eq!(
        o.status.code(),
        Some(0),
        "tandem {args:?} failed:\n{}",
        stderr(&o)
    );
    stdout(&o)
}

/// Runs a command that must succeed and print one JSON document.
fn ok_json(args: &[&str]) -> Value {
    let out = ok(args);
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("tandem {args:?}: not JSON: {e}\n{out}"))
}

/// Runs a command that must fail as bad input: exit code 2, nothing on
/// stdout, exactly one line on stderr that contains every `needles` string.
/// Returns that line.
fn input_error(args: &[&str], needles: &[&str]) -> String {
    let o = run(args);
    let err = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "tandem {args:?}: expected exit code 2, stderr:\n{err}"
    );
    assert!(
        o.stdout.is_empty(),
        "tandem {args:?}: stdout should be empty, got:\n{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert_eq!(
        err.lines().count(),
        1,
        "tandem {args:?}: stderr should be one line, got:\n{err}"
    );
    assert!(
        err.ends_with('\n'),
        "stderr should end in a newline: {err:?}"
    );
    for n in needles {
        assert!(
            err.contains(n),
            "tandem {args:?}: stderr should mention {n:?}, got:\n{err}"
        );
    }
    err
}

fn num(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

fn key<'a>(v: &'a Value, k: &str) -> &'a Value {
    v.get(k)
        .unwrap_or_else(|| panic!("missing key {k:?} in {v}"))
}

fn arr<'a>(v: &'a Value, k: &str) -> &'a Vec<Value> {
    key(v, k)
        .as_array()
        .unwrap_or_else(|| panic!("{k:?} is not an array: {v}"))
}

fn vec3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    assert_eq!(a.len(), 3, "expected 3 numbers: {v}");
    [num(&a[0]), num(&a[1]), num(&a[2])]
}

/// A 4x4 matrix given as nested row arrays; checks the shape and the last row.
fn mat4(v: &Value) -> Mat4 {
    let rows = v
        .as_array()
        .unwrap_or_else(|| panic!("not an array of rows: {v}"));
    assert_eq!(rows.len(), 4, "expected 4 rows: {v}");
    let mut m = [[0.0; 4]; 4];
    for (i, r) in rows.iter().enumerate() {
        let r = r
            .as_array()
            .unwrap_or_else(|| panic!("row {i} is not an array: {v}"));
        assert_eq!(r.len(), 4, "row {i} should have 4 numbers: {v}");
        for (j, x) in r.iter().enumerate() {
            m[i][j] = num(x);
        }
    }
    assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0], "last row must be [0, 0, 0, 1]");
    m
}

fn max_diff(a: &Mat4, b: &Mat4) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            d = d.max((a[i][j] - b[i][j]).abs());
        }
    }
    d
}

fn max_rotation_diff(a: &Mat4, b: &Mat4) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            d = d.max((a[i][j] - b[i][j]).abs());
        }
    }
    d
}

fn truth() -> Value {
    serde_json::from_str(&std::fs::read_to_string(sample("truth.json")).unwrap()).unwrap()
}

fn mul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// The KUKA frame {x, y, z, a, b, c} (degrees) as Rz(a) Ry(b) Rx(c) plus translation.
fn kuka_matrix(k: &Value) -> Mat4 {
    let [a, b, c] = ["a", "b", "c"].map(|n| num(key(k, n)).to_radians());
    let rz = [
        [a.cos(), -a.sin(), 0.0],
        [a.sin(), a.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    let ry = [
        [b.cos(), 0.0, b.sin()],
        [0.0, 1.0, 0.0],
        [-b.sin(), 0.0, b.cos()],
    ];
    let rx = [
        [1.0, 0.0, 0.0],
        [0.0, c.cos(), -c.sin()],
        [0.0, c.sin(), c.cos()],
    ];
    let r = mul3(&mul3(&rz, &ry), &rx);
    let t = ["x", "y", "z"].map(|n| num(key(k, n)));
    let mut m = [[0.0; 4]; 4];
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
        m[i][3] = t[i];
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    m
}

fn assert_png(path: &Path) {
    let bytes =
        std::fs::read(path).unwrap_or_else(|e| panic!("{}: not written: {e}", path.display()));
    assert!(
        bytes.len() > PNG_SIGNATURE.len() && bytes[..8] == PNG_SIGNATURE,
        "{} is not a PNG",
        path.display()
    );
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    path_str(&p)
}

/// The sample common points with a line-by-line edit.
fn edited_sample(
    dir: &Path,
    src: &str,
    name: &str,
    edit: impl Fn(&str) -> Option<String>,
) -> String {
    let text = std::fs::read_to_string(sample(src)).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        if let Some(l) = edit(line) {
            out.push_str(&l);
            out.push('\n');
        }
    }
    write(dir, name, out.as_bytes())
}

/// A calibration file with the sample's estimated base frames (from `calib
/// session`), made once per test run.
fn bases() -> &'static str {
    static BASES: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    BASES.get_or_init(|| {
        let path = format!(
            "{}/cli-sample-bases-{}.json",
            env!("CARGO_TARGET_TMPDIR"),
            std::process::id()
        );
        ok(&["calib", "session", SAMPLE, "--out", &path]);
        path
    })
}

/// `calib pair` on common points already in the base frames.
fn base_pair_args<'a>(b1: &'a str, b2: &'a str) -> Vec<&'a str> {
    vec!["calib", "pair", "--base1", b1, "--base2", b2]
}

/// `calib pair` on common points in each tracker's frame, mapped through the
/// sample's estimated base frames.
fn pair_args<'a>(t1: &'a str, t2: &'a str) -> Vec<&'a str> {
    vec![
        "calib",
        "pair",
        "--tracker1",
        t1,
        "--tracker2",
        t2,
        "--bases",
        bases(),
    ]
}

/// Writes a calibration file from the sample pair and returns its path.
fn sample_calibration(dir: &Path) -> String {
    let cal = path_str(&dir.join("cal.json"));
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));
    let mut args = pair_args(&b1, &b2);
    args.extend(["--out", &cal]);
    ok(&args);
    cal
}

fn validate_args(cal: &str) -> Vec<String> {
    [
        "calib",
        "validate",
        "--tracker1",
        &sample("validate1.csv"),
        "--tracker2",
        &sample("validate2.csv"),
        "--calibration",
        cal,
    ]
    .map(String::from)
    .to_vec()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

// ---------------------------------------------------------------- calib pair

#[test]
fn pair_json_has_the_documented_keys_and_matches_the_truth() {
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));
    let mut args = pair_args(&b1, &b2);
    args.push("--json");
    let v = ok_json(&args);

    let m = mat4(key(&v, "base1_from_base2"));
    let t = mat4(key(&truth(), "base1_from_base2"));
    // Through the estimated bases the transform carries their error too
    // (its translation sigma is about 0.1 mm on the sample).
    let d = max_diff(&m, &t);
    assert!(d < 0.5, "base1_from_base2 is {d} from the truth (elements)");
    let dr = max_rotation_diff(&m, &t);
    assert!(dr < 1e-4, "rotation is {dr} from the truth (elements)");

    let q: Vec<f64> = arr(&v, "quaternion").iter().map(num).collect();
    assert_eq!(q.len(), 4);
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-9, "quaternion norm {norm}");

    let k = key(&v, "kuka");
    for n in ["x", "y", "z", "a", "b", "c"] {
        num(key(k, n));
    }
    let km = kuka_matrix(k);
    let dk = max_diff(&km, &m);
    assert!(
        dk < 1e-6,
        "KUKA frame rebuilt differs by {dk}:\n{km:?}\n{m:?}"
    );

    let res = arr(&v, "residuals");
    assert_eq!(res.len(), 12);
    for r in res {
        assert!(key(r, "name").as_str().unwrap().starts_with('N'));
        let e = num(key(r, "error_mm"));
        assert!((0.0..0.2).contains(&e), "residual {e} mm");
    }
    assert_eq!(key(&res[0], "name"), "N01");
    let rms = num(key(&v, "rms_mm"));
    let max = num(key(&v, "max_mm"));
    assert!(rms > 0.0 && rms <= max && max < 0.2, "rms {rms} max {max}");
    let max_res = res
        .iter()
        .map(|r| num(key(r, "error_mm")))
        .fold(0.0, f64::max);
    assert!((max - max_res).abs() < 1e-12);

    let p = key(&v, "predicted_error_mm");
    let centroid = num(key(p, "centroid"));
    let worst = num(key(p, "workspace_worst"));
    assert!(0.0 < centroid && centroid < worst, "{p}");

    for w in arr(&v, "warnings") {
        assert!(w.is_string(), "warning {w} is not a string");
    }
    assert!(arr(&v, "outliers").is_empty());
}

#[test]
fn pair_text_prints_the_matrix_and_rms() {
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));
    let out = ok(&pair_args(&b1, &b2));
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| l.trim_start().starts_with('['))
        .collect();
    assert_eq!(rows.len(), 4, "expected 4 matrix rows in:\n{out}");
    // The first row matches the truth's to the printed digits.
    let t = mat4(key(&truth(), "base1_from_base2"));
    let first: Vec<f64> = rows[0]
        .trim()
        .trim_matches(|c| c == '[' || c == ']')
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    for (k, v) in first.iter().enumerate() {
        let tol = if k == 3 { 0.5 } else { 1e-4 };
        assert!(
            (v - t[0][k]).abs() < tol,
            "row 0 element {k}: {v} vs {}\n{out}",
            t[0][k]
        );
    }
    let last: Vec<f64> = rows[3]
        .trim()
        .trim_matches(|c| c == '[' || c == ']')
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    assert_eq!(last, [0.0, 0.0, 0.0, 1.0]);
    assert!(out.contains("RMS"), "{out}");
    assert!(out.contains("N12"), "{out}");
}

#[test]
fn pair_robust_names_a_moved_point() {
    let dir = tempfile::tempdir().unwrap();
    // N05 moved by 5 mm along X in BASE2.
    let b2 = edited_sample(dir.path(), "common2.csv", "common2.csv", |l| {
        if let Some(rest) = l.strip_prefix("Cell::Common::N05,") {
            let mut f: Vec<String> = rest.split(',').map(str::to_string).collect();
            let x: f64 = f[0].parse().unwrap();
            f[0] = format!("{:.4}", x + 5.0);
            Some(format!("Cell::Common::N05,{}", f.join(",")))
        } else {
            Some(l.to_string())
        }
    });
    let original = std::fs::read_to_string(sample("common2.csv")).unwrap();
    assert_ne!(std::fs::read_to_string(&b2).unwrap(), original);
    let b1 = sample("common1.csv");

    let mut args = pair_args(&b1, &b2);
    args.extend(["--robust", "--json"]);
    let o = run(&args);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let outliers: Vec<&str> = arr(&v, "outliers")
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(outliers, ["N05"]);
    assert!(
        num(key(&v, "rms_mm")) < 0.1,
        "the refit should be clean: {v}"
    );

    // Without --robust nothing is rejected and the fit is spoiled.
    let mut args = pair_args(&b1, &b2);
    args.push("--json");
    let v = ok_json(&args);
    assert!(arr(&v, "outliers").is_empty());
    assert!(num(key(&v, "rms_mm")) > 0.5);
}

#[test]
fn pair_workspace_option() {
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));
    let worst = |extra: &[&str]| {
        let mut args = pair_args(&b1, &b2);
        args.extend(extra);
        args.push("--json");
        let v = ok_json(&args);
        num(key(key(&v, "predicted_error_mm"), "workspace_worst"))
    };
    let default = worst(&[]);
    let small = worst(&["--workspace", "0,0,0,1000,1000,1000"]);
    assert!(
        small < default,
        "small box {small} mm should beat the default {default} mm"
    );

    for bad in ["1,2,3", "0,0,0,1000,1000,x", "10,0,0,0,1000,1000"] {
        let mut args = pair_args(&b1, &b2);
        args.extend(["--workspace", bad, "--json"]);
        let o = run(&args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "--workspace {bad}: {}",
            stderr(&o)
        );
        assert!(o.stdout.is_empty());
        assert!(stderr(&o).contains("--workspace"), "{}", stderr(&o));
    }
}

#[test]
fn pair_workspace_takes_negative_numbers_and_defaults_to_both_ways_along_the_rail() {
    let (t1, t2) = (sample("common1.csv"), sample("common2.csv"));
    let workspace = |extra: &[&str]| {
        let mut args = pair_args(&t1, &t2);
        args.extend(extra);
        args.push("--json");
        ok_json(&args)["workspace"].clone()
    };
    let default = workspace(&[]);
    assert_eq!(default["min"], serde_json::json!([-1000.0, -15000.0, 0.0]));
    assert_eq!(default["max"], serde_json::json!([5000.0, 15000.0, 3000.0]));
    // A leading minus is a value, with or without "=".
    for args in [
        &["--workspace", "-1000,-15000,0,5000,15000,3000"][..],
        &["--workspace=-1000,-15000,0,5000,15000,3000"][..],
    ] {
        assert_eq!(workspace(args), default, "{args:?}");
    }
    let other = workspace(&["--workspace", "-2000,-500,-10,100,200,300"]);
    assert_eq!(other["min"], serde_json::json!([-2000.0, -500.0, -10.0]));
}

#[test]
fn pair_through_the_bases_includes_their_covariance() {
    let (t1, t2) = (sample("common1.csv"), sample("common2.csv"));
    let mut args = pair_args(&t1, &t2);
    args.push("--json");
    let v = ok_json(&args);
    let p = key(&v, "predicted_error_mm");
    assert_eq!(key(p, "bases_included"), &serde_json::json!([true, true]));
    let from_bases: Vec<f64> = arr(p, "from_bases").iter().map(num).collect();
    assert!(from_bases[1] > 0.0 && from_bases[1] < num(key(p, "workspace_worst")));
    let why = key(key(&v, "point_sigma_mm"), "why").as_str().unwrap();
    assert!(why.contains("chi-squared"), "{why}");
    // The same as the session's pair.
    let s = ok_json(&["calib", "session", SAMPLE, "--json"]);
    let sp = key(key(&s, "pair"), "predicted_error_mm");
    assert!((num(key(sp, "workspace_worst")) - num(key(p, "workspace_worst"))).abs() < 1e-12);
    // Tracker-frame points need the bases: a usage error that names it.
    let o = run(&["calib", "pair", "--tracker1", &t1, "--base2", &t2]);
    assert_eq!(o.status.code(), Some(2));
    assert!(o.stdout.is_empty());
    assert!(stderr(&o).contains("--bases"), "{}", stderr(&o));
}

// ---------------------------------------------------------------- calib validate

#[test]
fn pair_out_then_validate() {
    let dir = tempfile::tempdir().unwrap();
    let cal = sample_calibration(dir.path());
    let file: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(key(&file, "format"), "tandem-calibration");
    assert_eq!(key(&file, "version"), 1);
    mat4(key(&file, "base1_from_base2"));

    let mut args = validate_args(&cal);
    args.push("--json".into());
    let v = ok_json(&strs(&args));
    let points = arr(&v, "points");
    assert_eq!(points.len(), 38, "30 poses, V01 and V30 in 5 cycles");
    for p in points {
        key(p, "name").as_str().unwrap();
        let [dx, dy, dz] = ["dx_mm", "dy_mm", "dz_mm"].map(|k| num(key(p, k)));
        let sum = num(key(p, "sum_abs_mm"));
        let dist = num(key(p, "distance_mm"));
        assert!(
            (sum - (dx.abs() + dy.abs() + dz.abs())).abs() < 1e-9,
            "sum_abs_mm wrong in {p}"
        );
        assert!((dist - (dx * dx + dy * dy + dz * dz).sqrt()).abs() < 1e-9);
        // The sample's coincidence points come from the generator's single
        // direct correction, on which the full twin's joints change flank
        // (lost motion): up to 0.91 mm (`tandem experiment coincidence`
        // corrects from home instead, README).
        assert!(sum < 1.2, "{p}");
    }
    let sums: Vec<f64> = points.iter().map(|p| num(key(p, "sum_abs_mm"))).collect();
    let max_sum = num(key(&v, "max_sum_abs_mm"));
    let mean_sum = num(key(&v, "mean_sum_abs_mm"));
    assert!((max_sum - sums.iter().copied().fold(0.0, f64::max)).abs() < 1e-12);
    assert!((mean_sum - sums.iter().sum::<f64>() / sums.len() as f64).abs() < 1e-12);
    let max_dist = num(key(&v, "max_distance_mm"));
    let mean_dist = num(key(&v, "mean_distance_mm"));
    assert!(0.0 < mean_dist && mean_dist <= max_dist && max_dist <= max_sum);

    let iso = arr(&v, "iso9283");
    let names: Vec<&str> = iso
        .iter()
        .map(|i| key(i, "name").as_str().unwrap())
        .collect();
    assert_eq!(names, ["V01", "V30"]);
    for i in iso {
        assert_eq!(key(i, "cycles"), 5);
    }
}

// ---------------------------------------------------------------- calib base, rail

#[test]
fn base_json_matches_the_truth() {
    let args = [
        "calib",
        "base",
        "--plane",
        &sample("robot1_plane.csv"),
        "--circle",
        &sample("robot1_circle.csv"),
        "--x-point",
        &sample("robot1_xpoint.csv"),
        "--json",
    ];
    let v = ok_json(&args);
    let m = mat4(key(&v, "tracker_from_base"));
    let t = mat4(key(&truth(), "tracker_from_base1"));
    let origin = ((0..3).map(|i| (m[i][3] - t[i][3]).powi(2)).sum::<f64>()).sqrt();
    assert!(origin < 0.3, "base origin {origin} mm from the truth");
    let dr = max_rotation_diff(&m, &t);
    assert!(dr < 1e-3, "base rotation {dr} from the truth");
    let dk = max_diff(&kuka_matrix(key(&v, "kuka")), &m);
    assert!(dk < 1e-6, "KUKA frame differs by {dk}");
    for k in ["plane_rms_mm", "circle_rms_mm"] {
        let x = num(key(&v, k));
        assert!((0.0..0.1).contains(&x), "{k} = {x}");
    }
    // The radius equals the circle points' mean distance from the true A1 axis.
    let circle_text = std::fs::read_to_string(sample("robot1_circle.csv")).unwrap();
    let mut dist = Vec::new();
    for l in circle_text
        .lines()
        .filter(|l| l.starts_with("Robot1::A1::"))
    {
        let f: Vec<f64> = l
            .split(',')
            .skip(1)
            .map(|t| t.trim().parse().unwrap())
            .collect();
        // p_in_base = R^T (p - t)
        let d: Vec<f64> = (0..3).map(|i| f[i] - t[i][3]).collect();
        let x = (0..3).map(|i| t[i][0] * d[i]).sum::<f64>();
        let y = (0..3).map(|i| t[i][1] * d[i]).sum::<f64>();
        dist.push(x.hypot(y));
    }
    let expected = dist.iter().sum::<f64>() / dist.len() as f64;
    let radius = num(key(&v, "circle_radius_mm"));
    assert!(
        (radius - expected).abs() < 0.5,
        "radius {radius} vs {expected}"
    );
    let arc = num(key(&v, "arc_deg"));
    assert!((arc - 120.0).abs() < 1.0, "arc {arc} deg");
}

#[test]
fn rail_json() {
    let v = ok_json(&[
        "calib",
        "rail",
        "--points",
        &sample("robot1_rail.csv"),
        "--json",
    ]);
    let d = vec3(key(&v, "direction"));
    let n = d.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((n - 1.0).abs() < 1e-9, "direction length {n}");
    // The truth gives the direction in BASE1: into the tracker frame.
    let t = truth();
    let r = mat4(key(&t, "tracker_from_base1"));
    let db = vec3(key(&t, "rail1_direction_in_base1"));
    let dt: Vec<f64> = (0..3)
        .map(|i| (0..3).map(|j| r[i][j] * db[j]).sum())
        .collect();
    let cos = (0..3).map(|i| d[i] * dt[i]).sum::<f64>();
    assert!(
        cos > (1e-4f64).cos(),
        "rail direction off by {} rad",
        cos.acos()
    );
    let len = num(key(&v, "length_mm"));
    assert!((len - 30000.0).abs() < 1.0, "length {len} mm");
}

// ---------------------------------------------------------------- calib session

#[test]
fn session_writes_the_calibration_file() {
    let dir = tempfile::tempdir().unwrap();
    let cal = path_str(&dir.path().join("CAL.json"));
    let v = ok_json(&["calib", "session", SAMPLE, "--out", &cal, "--json"]);
    for k in ["pair", "bases", "rails", "validation", "calibration"] {
        key(&v, k);
    }
    let f: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(key(&f, "format"), "tandem-calibration");
    assert_eq!(key(&f, "version"), 1);
    mat4(key(&f, "base1_from_base2"));
    let robots = arr(&f, "robots");
    assert_eq!(robots.len(), 2);
    for (i, r) in robots.iter().enumerate() {
        assert_eq!(key(r, "id"), i as u64 + 1);
        mat4(key(r, "tracker_from_base"));
        let rail = key(r, "rail");
        assert!(rail.is_object(), "robot {} has no rail: {r}", i + 1);
        vec3(key(rail, "direction_in_tracker"));
    }
    // The file is one the cell can read back.
    let mut args = validate_args(&cal);
    args.push("--json".into());
    ok_json(&strs(&args));
}

#[test]
fn session_ends_with_a_verdict_and_a_validation_just_over_the_budget_is_outside() {
    let text = ok(&["calib", "session", SAMPLE]);
    let last = text.lines().last().unwrap();
    assert!(
        last.starts_with("Verdict: OUTSIDE the 0.25 mm budget: ")
            && last.contains("validation (coincidence test) 0.735 mm"),
        "{last}"
    );
    // The same points on both sides (an identity pair); robot 2 misses one
    // validation point by 0.2504 mm, which prints as 0.250 at three decimals.
    let dir = tempfile::tempdir().unwrap();
    let folder = path_str(dir.path());
    let common = std::fs::read(sample("common1.csv")).unwrap();
    write(dir.path(), "base1.csv", &common);
    write(dir.path(), "base2.csv", &common);
    let validation_files = |robot2_v1_x: &str| {
        write(
            dir.path(),
            "validate_base1.csv",
            b"V1,1000,0,0\nV2,0,1000,0\nV3,0,0,1000\n",
        );
        let robot2 = format!("V1,{robot2_v1_x},0,0\nV2,0,1000,0\nV3,0,0,1000\n");
        write(dir.path(), "validate_base2.csv", robot2.as_bytes());
    };
    let session = ["calib", "session", &folder, "--workspace", "0,0,0,1,1,1"];
    validation_files("1000.2504");
    let text = ok(&session);
    let validation = text.split("=== Validation ===").nth(1).unwrap();
    assert!(!validation.contains("Warnings: none"), "{validation}");
    assert!(
        validation.contains("the largest coincidence distance, 0.2504 mm at V1"),
        "{validation}"
    );
    let last = text.lines().last().unwrap();
    assert_eq!(
        last,
        "Verdict: OUTSIDE the 0.25 mm budget: validation (coincidence test) 0.2504 mm at its largest",
        "{text}"
    );
    let v = ok_json(&[&session[..], &["--json"]].concat());
    assert_eq!(v["verdict"]["within_budget"], false);
    assert_eq!(arr(&v["validation"], "warnings").len(), 1);
    // Within: robot 2 meets every point within the budget.
    validation_files("1000.2");
    let text = ok(&session);
    assert_eq!(
        text.lines().last().unwrap(),
        "Verdict: within the 0.25 mm budget",
        "{text}"
    );
}

#[test]
fn session_plot_dir() {
    let dir = tempfile::tempdir().unwrap();
    let plots = dir.path().join("plots");
    let out = ok(&["calib", "session", SAMPLE, "--plot-dir", &path_str(&plots)]);
    assert!(out.contains("RMS"), "{out}");
    for name in [
        "pair_residuals.png",
        "coincidence.png",
        "robot1_rail.png",
        "robot2_rail.png",
    ] {
        assert_png(&plots.join(name));
    }
}

// ---------------------------------------------------------------- --plot

#[test]
fn plot_option_writes_pngs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let png = |n: &str| path_str(&d.join(n));
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));

    let pair_png = png("pair.png");
    let mut args = pair_args(&b1, &b2);
    args.extend(["--plot", &pair_png]);
    ok(&args);
    assert_png(Path::new(&pair_png));

    let cal = sample_calibration(d);
    let validate_png = png("validate.png");
    let mut args = validate_args(&cal);
    args.extend(["--plot".into(), validate_png.clone()]);
    ok(&strs(&args));
    assert_png(Path::new(&validate_png));

    let rail_png = png("rail.png");
    ok(&[
        "calib",
        "rail",
        "--points",
        &sample("robot2_rail.csv"),
        "--plot",
        &rail_png,
    ]);
    assert_png(Path::new(&rail_png));

    let base_png = png("base.png");
    ok(&[
        "calib",
        "base",
        "--plane",
        &sample("robot2_plane.csv"),
        "--circle",
        &sample("robot2_circle.csv"),
        "--x-point",
        &sample("robot2_xpoint.csv"),
        "--plot",
        &base_png,
    ]);
    assert_png(Path::new(&base_png));
}

// ---------------------------------------------------------------- paper data

#[test]
fn paper_table1_as_printed() {
    let (b1, b2) = (paper("table1_base1.csv"), paper("table1_base2.csv"));
    let mut args = base_pair_args(&b1, &b2);
    args.push("--json");
    let v = ok_json(&args);
    let errors: Vec<f64> = arr(&v, "residuals")
        .iter()
        .map(|r| num(key(r, "error_mm")))
        .collect();
    assert_eq!(errors.len(), 3);
    for (e, want) in errors.iter().zip([0.070, 0.076, 0.146]) {
        assert!((e - want).abs() < 0.002, "residuals {errors:?}");
    }
    let warnings: Vec<&str> = arr(&v, "warnings")
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    for needle in ["only 3 common points", "coplanar"] {
        assert!(
            warnings.iter().any(|w| w.contains(needle)),
            "no warning mentions {needle:?}: {warnings:?}"
        );
    }
}

#[test]
fn paper_table1_signs_restored_is_a_half_turn_about_z() {
    let (b1, b2) = (
        paper("table1_base1.csv"),
        paper("table1_base2_signs_restored.csv"),
    );
    let mut args = base_pair_args(&b1, &b2);
    args.push("--json");
    let v = ok_json(&args);
    let k = key(&v, "kuka");
    let [a, b, c] = ["a", "b", "c"].map(|n| num(key(k, n)));
    assert!((a.abs() - 180.0).abs() < 0.5, "A = {a}");
    assert!(b.abs() < 0.5, "B = {b}");
    assert!(c.abs() < 0.5, "C = {c}");
}

// ---------------------------------------------------------------- bad input

#[test]
fn bad_tracker_files_are_one_line_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let b2 = sample("common2.csv");

    let missing = path_str(&d.join("missing.csv"));
    input_error(&pair_args(&missing, &b2), &[&missing]);

    let bad_number = write(
        d,
        "bad_number.csv",
        b"name,x,y,z\nA,1,2,3\nB,1,2.5.1,3\nC,0,0,1\n",
    );
    input_error(
        &pair_args(&bad_number, &b2),
        &[&format!("{bad_number}:3"), "2.5.1"],
    );

    let three = write(d, "three.csv", b"name,x,y,z\nA,1,2\n");
    input_error(&pair_args(&three, &b2), &[&format!("{three}:2"), "found 3"]);

    let empty = write(d, "empty.csv", b"");
    input_error(&pair_args(&empty, &b2), &[&empty]);

    let not_utf8 = write(d, "latin1.csv", b"A,1,2,3\nB\xe9,1,2,3\n");
    input_error(
        &pair_args(&not_utf8, &b2),
        &[&format!("{not_utf8}:2"), "UTF-8"],
    );

    // The bad file may be either one.
    let b1 = sample("common1.csv");
    input_error(&pair_args(&b1, &bad_number), &[&format!("{bad_number}:3")]);
}

#[test]
fn pair_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));

    // N12 twice: the sample's line 14, repeated as line 15.
    let dup = edited_sample(d, "common1.csv", "dup.csv", |l| {
        if l.starts_with("Cell::Common::N12") {
            Some(format!("{l}\n{l}"))
        } else {
            Some(l.to_owned())
        }
    });
    input_error(
        &pair_args(&dup, &b2),
        &[&format!("{dup}:15"), "N12", "duplicate"],
    );

    // N01 renamed X01 and N12 dropped: X01 in BASE1 only, N01 and N12 in BASE2 only.
    let unmatched = edited_sample(d, "common1.csv", "unmatched.csv", |l| {
        if l.starts_with("Cell::Common::N12") {
            None
        } else {
            Some(l.replace("Cell::Common::N01", "Cell::Common::X01"))
        }
    });
    input_error(
        &pair_args(&unmatched, &b2),
        &[&unmatched, &b2, "X01", "N01", "N12"],
    );
    input_error(
        &pair_args(&b1, &unmatched),
        &[&unmatched, &b1, "X01", "N01"],
    );

    let line = "A,0,0,0\nB,1000,0,0\nC,2000,0,0\nD,3000,0,0\n";
    let c1 = write(d, "collinear1.csv", line.as_bytes());
    let c2 = write(d, "collinear2.csv", line.as_bytes());
    input_error(&pair_args(&c1, &c2), &[&c1, "collinear"]);
}

#[test]
fn bad_calibration_files_are_one_line_input_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = sample_calibration(d);
    let text = std::fs::read_to_string(&good).unwrap();
    let check = |cal: &str, needles: &[&str]| {
        let mut n = vec![cal];
        n.extend(needles);
        input_error(&strs(&validate_args(cal)), &n)
    };

    let not_json = write(d, "not_json.json", b"this is not JSON\n");
    check(&not_json, &["JSON"]);

    let wrong_format = write(
        d,
        "wrong_format.json",
        text.replace("\"tandem-calibration\"", "\"other-calibration\"")
            .as_bytes(),
    );
    check(&wrong_format, &["other-calibration"]);

    // Scale the first row of base1_from_base2 by 1 %: not a rotation any more.
    let mut v: Value = serde_json::from_str(&text).unwrap();
    for j in 0..3 {
        let x = num(&v["base1_from_base2"][0][j]);
        v["base1_from_base2"][0][j] = Value::from(x * 1.01);
    }
    let non_rigid = write(
        d,
        "non_rigid.json",
        serde_json::to_string_pretty(&v).unwrap().as_bytes(),
    );
    check(&non_rigid, &["base1_from_base2"]);

    let missing = path_str(&d.join("missing.json"));
    check(&missing, &[]);

    // The untouched file still works.
    ok(&strs(&validate_args(&good)));
}

// ---------------------------------------------------------------- --out safety

#[test]
fn out_to_a_missing_directory_fails_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (b1, b2) = (sample("common1.csv"), sample("common2.csv"));
    let target = dir.path().join("no_such_dir").join("cal.json");
    let target_s = path_str(&target);
    let mut args = pair_args(&b1, &b2);
    args.extend(["--out", &target_s]);
    let o = run(&args);
    assert_ne!(
        o.status.code(),
        Some(0),
        "writing into a missing directory must fail"
    );
    assert!(o.status.code().is_some(), "killed by a signal: {o:?}");
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains(&target_s), "{err}");
    assert!(!target.exists());
    assert!(
        dir_entries(dir.path()).is_empty(),
        "{:?}",
        dir_entries(dir.path())
    );

    // Onto a path that is a directory: the rename fails, no temporary file stays.
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let sub_s = path_str(&sub);
    let mut args = pair_args(&b1, &b2);
    args.extend(["--out", &sub_s]);
    let o = run(&args);
    assert_ne!(o.status.code(), Some(0));
    assert_eq!(dir_entries(dir.path()), ["sub"]);
    assert!(dir_entries(&sub).is_empty());
}

#[test]
fn out_is_untouched_when_the_command_fails() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let previous = b"{\"previous\": \"calibration\"}\n";
    let cal = write(d, "cal.json", previous);
    let b2 = sample("common2.csv");

    // A bad input file.
    let bad = write(d, "bad.csv", b"name,x,y,z\nA,1,2,3\nB,1,nope,3\n");
    let mut args = pair_args(&bad, &b2);
    args.extend(["--out", &cal]);
    input_error(&args, &[&format!("{bad}:3")]);
    assert_eq!(std::fs::read(&cal).unwrap(), previous);

    // Files that read but cannot be fitted.
    let line = b"A,0,0,0\nB,1000,0,0\nC,2000,0,0\n";
    let c1 = write(d, "c1.csv", line);
    let c2 = write(d, "c2.csv", line);
    let mut args = pair_args(&c1, &c2);
    args.extend(["--out", &cal]);
    input_error(&args, &["collinear"]);
    assert_eq!(std::fs::read(&cal).unwrap(), previous);

    // A session over a folder of common points without the base measurements.
    let session_dir = d.join("session");
    std::fs::create_dir(&session_dir).unwrap();
    std::fs::copy(sample("common1.csv"), session_dir.join("common1.csv")).unwrap();
    input_error(
        &["calib", "session", &path_str(&session_dir), "--out", &cal],
        &["common1.csv", "robot 1's base measurement"],
    );
    assert_eq!(std::fs::read(&cal).unwrap(), previous);

    let mut names = dir_entries(d);
    names.retain(|n| n.starts_with('.'));
    assert!(names.is_empty(), "temporary files left: {names:?}");

    // And a successful run does replace it.
    let b1 = sample("common1.csv");
    let mut args = pair_args(&b1, &b2);
    args.extend(["--out", &cal]);
    ok(&args);
    let f: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(key(&f, "format"), "tandem-calibration");
}

// ---------------------------------------------------------------- bench, help

#[test]
fn bench_calib_smoke() {
    let out = ok(&[
        "bench",
        "calib",
        "--trials",
        "200",
        "--pairs",
        "1000",
        "--repetitions",
        "1",
    ]);
    for needle in ["ratio", "Horn", "SVD"] {
        assert!(out.contains(needle), "no {needle:?} in:\n{out}");
    }
}

#[test]
fn bench_calib_rejects_empty_runs() {
    for (flag, trials, pairs, repetitions) in [
        ("--trials", "0", "100", "1"),
        ("--pairs", "10", "2", "1"),
        ("--repetitions", "10", "100", "0"),
    ] {
        let args = [
            "bench",
            "calib",
            "--trials",
            trials,
            "--pairs",
            pairs,
            "--repetitions",
            repetitions,
        ];
        input_error(&args, &[flag]);
    }
}

#[test]
fn bench_accuracy_scores_both_tools_for_each_placement() {
    let out = ok(&[
        "bench", "accuracy", "--seeds", "1", "--holes", "3", "--json",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    let methods = v["methods"].as_array().unwrap();
    let placements: Vec<&str> = methods
        .iter()
        .map(|m| m["slave_placement"].as_str().unwrap())
        .collect();
    assert_eq!(
        placements,
        [
            "calibration",
            "calibration",
            "referenced",
            "referenced",
            "referenced"
        ]
    );
    let guided: Vec<bool> = methods
        .iter()
        .map(|m| m["tracker_guided"].as_bool().unwrap())
        .collect();
    assert_eq!(guided, [false, false, false, false, true]);
    for m in methods {
        assert_eq!(m["holes"], 3, "{m}");
        for k in [
            "position_error_mm",
            "slave_position_error_mm",
            "coaxiality_mm",
        ] {
            let (mean, max) = (
                m[k]["mean"].as_f64().unwrap(),
                m[k]["max"].as_f64().unwrap(),
            );
            assert!(mean > 0.0 && mean <= max, "{k}: {m}");
        }
    }
    input_error(&["bench", "accuracy", "--seeds", "0"], &["--seeds"]);
    // One method, on a twin without its mounting errors; unknown names are
    // refused before anything runs, naming what is known.
    let out = ok(&[
        "bench",
        "accuracy",
        "--seeds",
        "1",
        "--holes",
        "2",
        "--method",
        "referenced",
        "--without",
        "mounting",
        "--json",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["methods"].as_array().unwrap().len(), 1);
    assert_eq!(v["without"][0], "mounting");
    input_error(
        &["bench", "accuracy", "--method", "best"],
        &["--method", "kin+referenced"],
    );
    input_error(
        &["bench", "accuracy", "--without", "gravity"],
        &["--without", "skin-shape"],
    );
}

#[test]
fn help() {
    let out = ok(&["--help"]);
    assert!(out.contains("calib") && out.contains("bench"), "{out}");
    let out = ok(&["calib", "--help"]);
    for sub in ["base", "pair", "rail", "validate", "session"] {
        assert!(out.contains(sub), "no {sub:?} in:\n{out}");
    }
}

#[test]
fn kin_fk_at_home_and_on_the_rail() {
    let v = ok_json(&["kin", "fk", "--joints", "0,-90,90,0,0,0", "--json"]);
    let p = key(&v, "pose");
    assert!((num(key(p, "x")) - 1815.0).abs() < 1e-9);
    assert!(num(key(p, "y")).abs() < 1e-9);
    assert!((num(key(p, "z")) - 2290.0).abs() < 1e-9);
    for k in ["a", "b", "c"] {
        assert!(num(key(p, k)).abs() < 1e-9, "{k}");
    }
    assert_eq!(key(&v, "frame"), "base");
    // KUKA's home: S 'B010' (A3 >= 0), T 'B000010' (A2 < 0).
    assert_eq!(
        (key(&v, "status").as_u64(), key(&v, "turn").as_u64()),
        (Some(2), Some(2))
    );
    let v = ok_json(&[
        "kin",
        "fk",
        "--joints",
        "0,-90,90,0,0,0",
        "--e1",
        "1000",
        "--json",
    ]);
    assert!((num(key(key(&v, "pose"), "y")) - 1000.0).abs() < 1e-9);
    assert_eq!(key(&v, "frame"), "rail");
}

#[test]
fn kin_ik_contains_the_joints_that_made_the_pose() {
    let q = [12.0, -75.0, 100.0, -30.0, 40.0, 25.0];
    let joints = q.map(|v| v.to_string()).join(",");
    let fk = ok_json(&["kin", "fk", "--joints", &joints, "--json"]);
    let p = key(&fk, "pose");
    let pose = ["x", "y", "z", "a", "b", "c"]
        .map(|k| num(key(p, k)).to_string())
        .join(",");
    let v = ok_json(&["kin", "ik", "--pose", &pose, "--json"]);
    let sols = arr(&v, "solutions");
    assert!(!sols.is_empty());
    let found = sols.iter().any(|s| {
        let j = arr(s, "joints");
        j.len() == 6 && j.iter().zip(&q).all(|(a, b)| (num(a) - b).abs() < 1e-6)
    });
    assert!(found, "{v}");
    assert!(sols.iter().all(|s| key(s, "within_limits").is_boolean()));
    // Each solution has its own Status and Turn; q's are fk's.
    let configs: std::collections::BTreeSet<(u64, u64)> = sols
        .iter()
        .map(|s| {
            (
                key(s, "status").as_u64().unwrap(),
                key(s, "turn").as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(configs.len(), sols.len(), "{v}");
    let of_q = (
        key(&fk, "status").as_u64().unwrap(),
        key(&fk, "turn").as_u64().unwrap(),
    );
    assert_eq!(of_q, (2, 0b00_1010), "S 2 (A3 > 0), T: A2 and A4 < 0");
    assert!(configs.contains(&of_q));
}

#[test]
fn kin_ik_without_a_solution_exits_1_with_one_line() {
    for json in [false, true] {
        let mut args = vec!["kin", "ik", "--pose", "99999,0,0,0,0,0"];
        if json {
            args.push("--json");
        }
        let o = run(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert_eq!(
            err,
            "error: no solution: the pose 99999,0,0,0,0,0 in the base is out of reach\n"
        );
        if json {
            // The (empty) document is still printed, for scripts.
            let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
            assert!(arr(&v, "solutions").is_empty());
        } else {
            assert!(o.stdout.is_empty(), "{}", stdout(&o));
        }
    }
}

#[test]
fn kin_place_reaches_the_pose() {
    let v = ok_json(&["kin", "place", "--pose", "2200,15000,1400,0,0,0", "--json"]);
    let e1 = num(key(&v, "e1_mm"));
    assert!((0.0..=30000.0).contains(&e1));
    let joints: Vec<String> = arr(&v, "joints")
        .iter()
        .map(|j| num(j).to_string())
        .collect();
    let fk = ok_json(&[
        "kin",
        "fk",
        "--joints",
        &joints.join(","),
        "--e1",
        &e1.to_string(),
        "--json",
    ]);
    let p = key(&fk, "pose");
    assert!((num(key(p, "x")) - 2200.0).abs() < 1e-4);
    assert!((num(key(p, "y")) - 15000.0).abs() < 1e-4);
    assert!((num(key(p, "z")) - 1400.0).abs() < 1e-4);
}

#[test]
fn kin_bad_input_is_a_usage_or_input_error() {
    for args in [
        vec!["kin", "fk", "--joints", "0,-90,90,0,0"],
        vec!["kin", "fk", "--joints", "0,-90,90,0,0,x"],
        vec!["kin", "ik", "--pose", "1,2,3"],
    ] {
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
    input_error(
        &["kin", "fk", "--joints", "0,-90,90,0,0,0", "--e1", "40000"],
        &["--e1", "outside"],
    );
    input_error(
        &["kin", "place", "--pose", "9000,50000,1000,0,0,0"],
        &["no rail position"],
    );
    let dir = tempfile::tempdir().unwrap();
    let bad = write(dir.path(), "model.json", b"{\"format\": 1}");
    input_error(
        &["kin", "fk", "--joints", "0,-90,90,0,0,0", "--model", &bad],
        &["model.json"],
    );
}

#[test]
fn sim_tracker_session_is_calibratable_and_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    for d in [&a, &b] {
        ok(&[
            "sim",
            "tracker-session",
            "--out",
            &path_str(d),
            "--seed",
            "3",
        ]);
    }
    for f in [
        "common1.csv",
        "robot2_circle.csv",
        "validate2.csv",
        "truth.json",
    ] {
        let x = std::fs::read(a.join(f)).unwrap();
        assert_eq!(
            x,
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between runs"
        );
    }
    let cal = dir.path().join("cal.json");
    ok(&["calib", "session", &path_str(&a), "--out", &path_str(&cal)]);
    let v: Value = serde_json::from_slice(&std::fs::read(&cal).unwrap()).unwrap();
    let est = mat4(key(&v, "base1_from_base2"));
    let t: Value = serde_json::from_slice(&std::fs::read(a.join("truth.json")).unwrap()).unwrap();
    // Through the estimated bases: their error is in the transform.
    assert!(max_diff(&est, &mat4(key(&t, "base1_from_base2"))) < 0.5);
}

const PROGRAMS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/programs");

#[test]
fn plan_the_sample_program() {
    for f in ["sample.csv", "sample.catia.txt", "sample.json"] {
        let v = ok_json(&["plan", "--program", &format!("{PROGRAMS}/{f}"), "--json"]);
        let holes = arr(&v, "holes");
        assert_eq!(holes.len(), 42, "{f}");
        assert_eq!(key(&v, "role_switches"), 1);
        let tour = num(key(&v, "tour_length_mm"));
        assert!(tour <= num(key(&v, "nn_tour_length_mm")) + 1e-6);
        assert!(tour >= num(key(&v, "lower_bound_mm")) - 1e-6);
        assert!(num(key(&v, "estimated_cycle_s")) > 0.0);
        let mut orders: Vec<u64> = holes
            .iter()
            .map(|h| key(h, "order").as_u64().unwrap())
            .collect();
        orders.sort_unstable();
        assert_eq!(orders, (0..42).collect::<Vec<u64>>());
    }
    let text = ok(&["plan", "--program", &format!("{PROGRAMS}/sample.csv")]);
    assert!(text.contains("role switch"), "{text}");
    // The sample's four datum holes R1-R4 are not in the sequence, and the
    // plan says so.
    assert!(
        text.contains("datum holes: 4 left out of the sequence"),
        "{text}"
    );
    let v = ok_json(&[
        "plan",
        "--program",
        &format!("{PROGRAMS}/sample.csv"),
        "--json",
    ]);
    assert_eq!(key(&v, "datum_holes_left_out"), 4);
}

#[test]
fn plan_refuses_bad_programs_by_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(format!("{PROGRAMS}/sample.csv")).unwrap();
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    let n = lines.iter().position(|l| l.starts_with("A05,")).unwrap();
    lines[n] = lines[n].replace("NAS1097AD5", "NOSUCHRIVET");
    let bad = write(dir.path(), "bad.csv", (lines.join("\n") + "\n").as_bytes());
    let o = run(&["plan", "--program", &bad]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains(&format!("bad.csv:{}", n + 1)) && err.contains("NOSUCHRIVET"),
        "{err}"
    );
}

/// A CSV program of `n` holes on the twin's panel (a grid 100 mm along by
/// 50 mm around, alternating sides by column).
fn grid_program(n: usize) -> String {
    let mut s = String::from("id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference\n");
    for k in 0..n {
        let (col, row) = (k / 20, k % 20);
        let y = -2500.0 + 10.0 * (col % 500) as f64;
        let arc = -475.0 + 50.0 * row as f64;
        let side = 1 + col % 2;
        let phi = arc / 2000.0;
        let (r, sign) = if side == 1 {
            (2000.0, 1.0)
        } else {
            (1996.0, -1.0)
        };
        let _ = writeln!(
            s,
            "G{k},{:.4},{y},{:.4},{:.9},0,{:.9},4.1,NAS1097AD5,4,{side},false",
            -2000.0 + r * phi.cos(),
            r * phi.sin(),
            sign * phi.cos(),
            sign * phi.sin()
        );
    }
    s
}

#[test]
fn plan_reports_progress_on_large_programs_and_takes_a_time_budget() {
    let dir = tempfile::tempdir().unwrap();
    let big = write(dir.path(), "big.csv", grid_program(2_000).as_bytes());
    let o = run(&["plan", "--program", &big, "--json", "--time-budget", "0.5"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("plan: 2000 holes"), "{err}");
    assert!(err.contains("candidate 1 of"), "{err}");
    assert!(err.contains("plan: done in"), "{err}");
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(arr(&v, "holes").len(), 2_000);
    assert!(num(key(&v, "tour_length_mm")) >= num(key(&v, "lower_bound_mm")));
    // A small program is quiet.
    let o = run(&["plan", "--program", &format!("{PROGRAMS}/sample.csv")]);
    assert_eq!(o.status.code(), Some(0));
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
    for bad in ["-1", "3601", "NaN"] {
        let o = run(&[
            "plan",
            "--program",
            &format!("{PROGRAMS}/sample.csv"),
            &format!("--time-budget={bad}"),
        ]);
        assert_eq!(o.status.code(), Some(2), "{bad}");
        assert!(
            stderr(&o).contains("--time-budget"),
            "{bad}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn plan_refuses_a_program_above_the_hole_limit() {
    let dir = tempfile::tempdir().unwrap();
    let limit = cell::plan::MAX_HOLES;
    let big = write(dir.path(), "huge.csv", grid_program(limit + 1).as_bytes());
    let o = run(&["plan", "--program", &big]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains("huge.csv")
            && err.contains(&format!("{} production holes", limit + 1))
            && err.contains(&format!("limit of {limit}")),
        "{err}"
    );
    assert!(stdout(&o).is_empty());
}

/// A new journal at `db` with holes H1 and H2 planned.
fn journal_of_two_holes(db: &Path) -> journal::Journal {
    let mut j = journal::Journal::open(db).unwrap();
    let rows: Vec<journal::PlannedRow> = ["H1", "H2"]
        .iter()
        .enumerate()
        .map(|(i, id)| journal::PlannedRow {
            id: id.to_string(),
            seq: i as i64,
            master: journal::RobotId::One,
            e1_mm: [1000.123456, 2000.0],
            fastener: "NAS1097AD5".into(),
            stack_mm: 4.0,
        })
        .collect();
    j.plan_holes(&rows).unwrap();
    j
}

#[test]
fn journal_prints_json_and_csv() {
    use journal::{Measurements, Step};
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("journal.sqlite");
    {
        let mut j = journal_of_two_holes(&db);
        j.begin_step("H1", Step::Drill, &Value::Null).unwrap();
        j.finish_step("H1", Step::Drill, &Measurements::default())
            .unwrap();
    }
    let v = ok_json(&["journal", "--db", &path_str(&db), "--json"]);
    let holes = v.as_array().unwrap();
    assert_eq!(holes.len(), 2);
    assert_eq!(key(&holes[0], "id"), "H1");
    assert_eq!(key(&holes[0], "state"), "in_progress");
    assert_eq!(key(&holes[0], "drill_count"), 1);
    assert_eq!(key(&holes[1], "state"), "planned");
    let csv = ok(&["journal", "--db", &path_str(&db), "--csv"]);
    assert!(csv.lines().next().unwrap().starts_with("id,"), "{csv}");
    assert_eq!(csv.lines().count(), 3);
    input_error(
        &[
            "journal",
            "--db",
            &path_str(&dir.path().join("none.sqlite")),
        ],
        &["none.sqlite"],
    );
}

/// A journal with a measured step, a failed one and an operator command.
fn journal_with_a_failure(dir: &Path) -> String {
    use journal::{Measurements, Step};
    let db = dir.join("journal.sqlite");
    let mut j = journal_of_two_holes(&db);
    j.begin_step("H1", Step::Clamp, &serde_json::json!({"force_n": 1000.0}))
        .unwrap();
    j.finish_step(
        "H1",
        Step::Clamp,
        &Measurements {
            clamp_force_robot1_n: Some(1001.23456),
            normal_deviation_deg: Some(0.0123456),
            ..Measurements::default()
        },
    )
    .unwrap();
    j.begin_step("H1", Step::Drill, &Value::Null).unwrap();
    j.fail_step("H1", Step::Drill, "spindle 1 jammed at 3.2 mm")
        .unwrap();
    j.log_event(
        "command",
        r#"{"at_us":1,"channel":"hmi","user":"ana","role":"viewer","command":"hold","accepted":false,"outcome":"a viewer may not command the cell"}"#,
    )
    .unwrap();
    path_str(&db)
}

#[test]
fn journal_steps_keep_a_failures_cause_and_the_measurements() {
    let dir = tempfile::tempdir().unwrap();
    let db = journal_with_a_failure(dir.path());
    let text = ok(&["journal", "--db", &db, "--steps"]);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines[0].split('\t').collect::<Vec<_>>(),
        ["hole", "step", "start", "end", "result", "measurements"],
        "{text}"
    );
    let clamp = lines.iter().find(|l| l.contains("\tclamp\t")).unwrap();
    assert!(
        clamp.contains("\tdone\t")
            && clamp.contains("clamp_force_robot1_n=1001.2")
            && clamp.contains("normal_deviation_deg=0.012")
            && clamp.contains("force_n=1000"),
        "{text}"
    );
    let drill = lines.iter().find(|l| l.contains("\tdrill\t")).unwrap();
    assert!(
        drill.contains("failed: spindle 1 jammed at 3.2 mm"),
        "{text}"
    );
    assert_eq!(
        drill.split('\t').filter(|c| c.starts_with("20")).count(),
        2,
        "{drill}"
    );
    assert!(text.ends_with("2 steps, 1 failed\n"), "{text}");
    let v = ok_json(&["journal", "--db", &db, "--steps", "--json"]);
    let steps = v.as_array().unwrap();
    assert_eq!(steps.len(), 2);
    assert_eq!(key(&steps[1], "result"), "failed");
    assert_eq!(key(&steps[1], "error"), "spindle 1 jammed at 3.2 mm");
    let csv = ok(&["journal", "--db", &db, "--steps", "--csv"]);
    assert!(
        csv.starts_with("hole,step,start,end,result,measurements\r\n"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 3, "{csv}");
}

#[test]
fn journal_shows_a_scrapped_hole_and_its_disposition() {
    use journal::{Disposition, Step};
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("journal.sqlite");
    {
        let mut j = journal_of_two_holes(&db);
        j.begin_step("H1", Step::Drill, &Value::Null).unwrap();
        j.fail_step("H1", Step::Drill, "spindle stalled").unwrap();
        j.dispose(
            "H1",
            Disposition::Scrap,
            "burr through the skin",
            "ana (operator, hmi)",
        )
        .unwrap();
    }
    let db = path_str(&db);
    let text = ok(&["journal", "--db", &db]);
    let header: Vec<&str> = text.lines().next().unwrap().split('\t').collect();
    let h1: Vec<&str> = text.lines().nth(1).unwrap().split('\t').collect();
    let cell = |name: &str| h1[header.iter().position(|c| *c == name).unwrap()];
    assert_eq!(cell("state"), "scrapped");
    assert_eq!(cell("disposition"), "scrap");
    assert_eq!(cell("disposition_by"), "ana (operator, hmi)");
    assert_eq!(
        cell("result"),
        "scrapped at inspection: burr through the skin"
    );
    let events = ok(&["journal", "--db", &db, "--events"]);
    assert!(
        events.contains(
            "ana (operator, hmi)  disposition  hole H1 scrap: needs_inspection -> scrapped \
             (reason: burr through the skin)"
        ),
        "{events}"
    );
    let v = ok_json(&["journal", "--db", &db, "--json"]);
    assert_eq!(key(&v[0], "disposition_reason"), "burr through the skin");
}

#[test]
fn journal_text_shows_the_documented_columns_and_csv_rounds_to_the_units() {
    let dir = tempfile::tempdir().unwrap();
    let db = journal_with_a_failure(dir.path());
    let text = ok(&["journal", "--db", &db]);
    let header: Vec<&str> = text.lines().next().unwrap().split('\t').collect();
    // The README names these columns for the text table.
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let documented = readme
        .split("The text table's columns: ")
        .nth(1)
        .and_then(|s| s.split('.').next())
        .unwrap()
        .replace(['`', '\n'], " ");
    let documented: Vec<&str> = documented
        .split([',', ' '])
        .filter(|w| !w.is_empty() && *w != "and")
        .collect();
    assert_eq!(header, documented);
    let h1 = text.lines().nth(1).unwrap();
    assert!(
        h1.contains("\t1000.123\t") && h1.contains("\t1001.2\t"),
        "{h1}"
    );
    let csv = ok(&["journal", "--db", &db, "--csv"]);
    let line = csv.lines().nth(1).unwrap();
    assert!(
        line.contains(",1000.123,") && line.contains(",1001.2,"),
        "{line}"
    );
    assert!(
        line.contains(",0.012,") && !line.contains("1000.123456"),
        "{line}"
    );
    let events = ok(&["journal", "--db", &db, "--events"]);
    assert_eq!(events.lines().count(), 1, "{events}");
    let e = events.lines().next().unwrap();
    assert!(
        e.contains("ana (viewer, hmi)")
            && e.contains("hold")
            && e.contains("refused: a viewer may not command the cell")
            && !e.contains('{'),
        "{e}"
    );
    let v = ok_json(&["journal", "--db", &db, "--events", "--json"]);
    let events = v.as_array().unwrap();
    assert_eq!(events.len(), 1);
    assert_eq!(key(&events[0], "kind"), "command");
    assert_eq!(events[0]["detail"]["user"], "ana");
}

/// A busy HMI or OPC UA port is bad input, found before anything is
/// written: no passwords printed, no users file, no journal, the `--out`
/// folder never made (so it can be used again).
#[test]
fn a_busy_operator_port_refuses_the_demo_with_nothing_written() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    for flag in ["--hmi", "--opcua"] {
        let o = run(&[
            "demo",
            flag,
            &addr,
            "--out",
            &path_str(&out),
            "--holes",
            "2",
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{flag}: {err}");
        assert!(err.contains(&addr) && err.contains(flag), "{err}");
        assert!(!err.contains("password"), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(!out.exists(), "{flag}: {:?}", dir_entries(&out));
    }
}

/// Every kind of input file pointed at a device that never ends: each
/// command is refused as bad input with one line naming the file and its
/// limit, at once, instead of growing without bound.
#[cfg(unix)]
#[test]
fn files_without_end_are_refused_at_their_limits_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = path_str(&dir.path().join("demo"));
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            [
                "robot-sim",
                "--server",
                "127.0.0.1:9",
                "--address",
                "1",
                "--key",
                "/dev/zero",
            ]
            .map(String::from)
            .to_vec(),
            "larger than 4096 bytes, the most a key file may have",
        ),
        (
            ["user", "list", "--users", "/dev/zero"]
                .map(String::from)
                .to_vec(),
            "the most a users file may have",
        ),
        (
            [
                "kin",
                "fk",
                "--joints",
                "0,-90,90,0,0,0",
                "--model",
                "/dev/zero",
            ]
            .map(String::from)
            .to_vec(),
            "the most a robot model may have",
        ),
        (
            validate_args("/dev/zero"),
            "the most a calibration file may have",
        ),
        (
            ["run", "--check", "--config", "/dev/zero"]
                .map(String::from)
                .to_vec(),
            "the most a cell config may have",
        ),
        (
            ["demo", "--config", "/dev/zero", "--out", &out]
                .map(String::from)
                .to_vec(),
            "the most a cell config may have",
        ),
        (
            ["plan", "--program", "/dev/zero"]
                .map(String::from)
                .to_vec(),
            "the most a hole program may have",
        ),
        (
            [
                "calib",
                "base",
                "--plane",
                "/dev/zero",
                "--circle",
                &sample("robot1_circle.csv"),
                "--x-point",
                &sample("robot1_xpoint.csv"),
            ]
            .map(String::from)
            .to_vec(),
            "the most a tracker file may have",
        ),
    ];
    for (args, says) in &cases {
        let started = std::time::Instant::now();
        let line = input_error(&strs(args), &["/dev/zero: larger than ", says]);
        assert!(
            started.elapsed() < std::time::Duration::from_secs(30),
            "tandem {args:?} took {:?}: {line}",
            started.elapsed()
        );
    }
    assert!(
        !dir.path().join("demo").join("journal.sqlite").exists(),
        "a refused demo starts no journal"
    );
}

/// Runs `tandem ARGS` on a terminal (util-linux `script` gives it a pty),
/// typing each of `lines` once the transcript shows the next prompt
/// (`prompts[i]`); returns the transcript and the exit status. `None` when
/// `script` is not installed.
fn on_a_terminal(args: &[&str], prompts: &[&str], lines: &[&str]) -> Option<(String, i32)> {
    use std::io::{Read, Write};
    use std::sync::{Arc, Mutex};
    if Command::new("script").arg("--version").output().is_err() {
        eprintln!("SKIPPED: util-linux `script` is not installed");
        return None;
    }
    let command = std::iter::once(BIN)
        .chain(args.iter().copied())
        .map(|a| format!("'{a}'"))
        .collect::<Vec<_>>()
        .join(" ");
    let mut child = Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .env_remove("TANDEM_PASSWORD")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let transcript = Arc::new(Mutex::new(Vec::new()));
    let mut out = child.stdout.take().unwrap();
    let sink = transcript.clone();
    let reader = std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        while let Ok(n) = out.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock().unwrap().extend_from_slice(&buf[..n]);
        }
    });
    let mut stdin = child.stdin.take().unwrap();
    let seen = |text: &str| {
        String::from_utf8_lossy(&transcript.lock().unwrap())
            .matches(text)
            .count()
    };
    for (i, line) in lines.iter().enumerate() {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        // Prompts may repeat: wait for the i-th showing of this one.
        let wanted = prompts[..=i].iter().filter(|p| **p == prompts[i]).count();
        while seen(prompts[i]) < wanted {
            assert!(
                std::time::Instant::now() < deadline,
                "no prompt {:?}",
                prompts[i]
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        stdin.write_all(format!("{line}\r").as_bytes()).unwrap();
        stdin.flush().unwrap();
    }
    let status = child.wait().unwrap();
    drop(stdin);
    reader.join().unwrap();
    let text = String::from_utf8_lossy(&transcript.lock().unwrap()).into_owned();
    Some((text, status.code().unwrap_or(-1)))
}

#[test]
fn user_add_on_a_terminal_asks_twice_without_echo() {
    let dir = tempfile::tempdir().unwrap();
    let users = path_str(&dir.path().join("users.toml"));
    let add = [
        "user", "add", "--users", &users, "--name", "ana", "--role", "operator",
    ];
    let prompts = ["Password for ana: ", "The same again: "];
    let Some((text, code)) = on_a_terminal(&add, &prompts, &["tiger lily 42", "tiger lily 42"])
    else {
        return;
    };
    assert_eq!(code, 0, "{text}");
    assert!(
        !text.contains("tiger lily"),
        "the password was echoed: {text}"
    );
    assert!(ok(&["user", "list", "--users", &users]).contains("ana\toperator"));
    // Two different passwords: refused, nothing written.
    let other = path_str(&dir.path().join("other.toml"));
    let add = [
        "user", "add", "--users", &other, "--name", "ana", "--role", "operator",
    ];
    let (text, code) = on_a_terminal(&add, &prompts, &["one", "two"]).unwrap();
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("the two passwords differ"), "{text}");
    assert!(!dir.path().join("other.toml").exists());
}

#[test]
fn user_list_and_the_twins_generators_print_json() {
    let dir = tempfile::tempdir().unwrap();
    let users = path_str(&dir.path().join("users.toml"));
    let o = Command::new(BIN)
        .args([
            "user", "add", "--users", &users, "--name", "ana", "--role", "operator",
        ])
        .env("TANDEM_PASSWORD", "correct horse")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let list = ok_json(&["user", "list", "--users", &users, "--json"]);
    assert_eq!(
        list,
        serde_json::json!([{"name": "ana", "role": "operator"}])
    );

    let session = path_str(&dir.path().join("session"));
    let v = ok_json(&["sim", "tracker-session", "--out", &session, "--json"]);
    let files = arr(&v, "files");
    assert!(!files.is_empty());
    for f in files {
        assert!(
            dir.path()
                .join("session")
                .join(f.as_str().unwrap())
                .exists(),
            "{f}"
        );
    }
    assert!(num(&v["absolute_accuracy_mm_rms"]["robot1"]) > 0.0);

    let robot = path_str(&dir.path().join("robot"));
    let v = ok_json(&[
        "sim",
        "robot-session",
        "--robot",
        "2",
        "--poses",
        "12",
        "--check-poses",
        "4",
        "--out",
        &robot,
        "--json",
    ]);
    assert_eq!(v["identification_poses"], 12);
    assert_eq!(v["check_poses"], 4);
    assert_eq!(arr(&v, "files").len(), 3);
}

#[test]
fn the_journal_calibration_and_twin_benches_print_json() {
    let v = ok_json(&["bench", "journal", "--holes", "20", "--done", "2", "--json"]);
    assert_eq!(v["commits_per_hole"], 21);
    assert_eq!(v["integrity_check"], serde_json::json!(["ok"]));
    assert!(num(&v["per_hole_ms"]["mean"]) > 0.0);
    let v = ok_json(&[
        "bench",
        "calib",
        "--trials",
        "20",
        "--pairs",
        "100",
        "--repetitions",
        "1",
        "--json",
    ]);
    assert!(!arr(&v, "accuracy").is_empty());
    assert!(!arr(&v, "timing").is_empty());
    let v = ok_json(&["bench", "twin", "--sessions", "1", "--json"]);
    assert_eq!(arr(&v, "sessions").len(), 1);
    assert!(num(&v["rms"]["centroid_mm"]) > 0.0);
}
