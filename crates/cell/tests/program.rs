//! Tests of `cell::program`: the three import formats, every rejected input
//! with its `FILE:LINE:` message, the sample programs of `data/programs/`,
//! round trips through `to_csv`/`to_json`, and property tests (arbitrary text
//! never panics; generated valid programs round-trip exactly).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use cell::hole::{FASTENERS, Hole, Program, RobotId};
use cell::program::{
    Format, MAX_FILE_BYTES, MAX_PROBLEMS, ProgramError, detect, parse, read, require_references,
    to_csv, to_json,
};
use geom::{Point3, Vector3};
use nalgebra::Unit;
use proptest::prelude::*;

const HEADER: &str = "id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference";
const ROW: &str = "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false";

fn samples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/programs")
}

/// The error's message lines; panics (test failure) if parsing succeeded.
fn problems(file: &str, text: &str, format: Format) -> Vec<String> {
    match parse(file, text, format) {
        Ok(p) => panic!("{file} parsed: {p:?}"),
        Err(e) => e.to_string().lines().map(String::from).collect(),
    }
}

/// Asserts exactly one problem, equal to `expected`.
fn one(text: &str, format: Format, expected: &str) {
    let file = match format {
        Format::Csv => "t.csv",
        Format::Catia => "t.txt",
        Format::Json => "t.json",
    };
    let got = problems(file, text, format);
    assert_eq!(got, vec![expected.to_string()], "input:\n{text}");
}

fn csv(rows: &[&str]) -> String {
    let mut s = format!("{HEADER}\n");
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    s
}

// ---------------------------------------------------------------------------
// Samples

fn read_sample(name: &str) -> Program {
    read(&samples().join(name)).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn the_three_samples_are_the_same_program() {
    let c = read_sample("sample.csv");
    let t = read_sample("sample.catia.txt");
    let j = read_sample("sample.json");
    assert_eq!(c.holes, t.holes);
    assert_eq!(c.holes, j.holes);
    assert!(c.source.ends_with("sample.csv"));
    assert_eq!(c.holes.len(), 46);
    assert_eq!(c.reference_holes().count(), 4);
    assert_eq!(
        c.production_holes()
            .filter(|h| h.side.number() == 1)
            .count(),
        21
    );
    assert_eq!(
        c.production_holes()
            .filter(|h| h.side.number() == 2)
            .count(),
        21
    );
    require_references(&c, 3).unwrap();
}

#[test]
fn sample_holes_lie_on_the_twin_panel() {
    let p = read_sample("sample.csv");
    for h in &p.holes {
        // Distance from the cylinder axis through (-2000, *, 0) along Y.
        let r = ((h.position.x + 2000.0).powi(2) + h.position.z.powi(2)).sqrt();
        let radial = Vector3::new(h.position.x + 2000.0, 0.0, h.position.z) / r;
        let (want_r, want_n) = if h.side.number() == 1 {
            (2000.0, radial)
        } else {
            (1996.0, -radial)
        };
        assert!((r - want_r).abs() < 1e-3, "{}: r = {r}", h.id);
        assert!((h.normal.into_inner() - want_n).norm() < 1e-6, "{}", h.id);
        assert!((h.normal.norm() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn samples_round_trip_through_csv_and_json() {
    let p = read_sample("sample.csv");
    let text = to_csv(&p);
    let back = parse("back.csv", &text, Format::Csv).unwrap();
    assert_eq!(back.holes, p.holes);
    assert_eq!(back.source, "back.csv");
    assert_eq!(to_csv(&back), text);
    let json = to_json(&p);
    let back = parse("back.json", &json, Format::Json).unwrap();
    assert_eq!(back.holes, p.holes);
    assert_eq!(to_json(&back), json);
}

#[test]
fn detect_by_extension_then_content() {
    let any = "whatever";
    assert_eq!(detect(Path::new("a.CSV"), any), Format::Csv);
    assert_eq!(detect(Path::new("a.json"), any), Format::Json);
    assert_eq!(detect(Path::new("a.catia"), any), Format::Catia);
    assert_eq!(detect(Path::new("a.catia.txt"), "a,b"), Format::Catia);
    assert_eq!(detect(Path::new("a.txt"), "# c\n\n id,x\n"), Format::Csv);
    assert_eq!(
        detect(Path::new("a.txt"), "\u{feff}\n  {\"holes\": []}"),
        Format::Json
    );
    assert_eq!(
        detect(Path::new("a.txt"), "* c\n! c\nID LOCX\n"),
        Format::Catia
    );
    assert_eq!(detect(Path::new("noext"), ""), Format::Catia);
    for name in ["sample.csv", "sample.catia.txt", "sample.json"] {
        let path = samples().join(name);
        let text = std::fs::read_to_string(&path).unwrap();
        let by_content = detect(Path::new("x"), &text);
        assert_eq!(by_content, detect(&path, &text), "{name}");
    }
}

// ---------------------------------------------------------------------------
// CSV

#[test]
fn csv_accepts_comments_blanks_crlf_bom_any_column_order_and_spellings() {
    let text = "\u{feff}# comment\r\n\r\n  \
                reference,SIDE,stack_mm,fastener,diameter_mm,nz,ny,nx,z,y,x,id\r\n\
                # another\r\n\
                yes , 2, 4, NAS1097AD5, 4.1, 0, 0, -1, 3, 2, 1, A\r\n\
                \r\n\
                NO,1,1,MS20470AD5,4.0,0.6,0.8,0,0,0,0,B\r\n\
                1,1,8,HL10V6,4.9,0,0,1.005,0,0,0,C\r\n\
                0,1,8,HL10V6,4.9,0,0,1.005,0,0,0,D\r\n";
    let p = parse("t.csv", text, Format::Csv).unwrap();
    assert_eq!(p.holes.len(), 4);
    let a = &p.holes[0];
    assert_eq!(a.id, "A");
    assert_eq!(a.position, Point3::new(1.0, 2.0, 3.0));
    assert_eq!(a.normal.into_inner(), Vector3::new(-1.0, 0.0, 0.0));
    assert_eq!(
        (a.side.number(), a.reference, a.fastener.as_str()),
        (2, true, "NAS1097AD5")
    );
    assert!(!p.holes[1].reference && p.holes[2].reference && !p.holes[3].reference);
    // A normal of length 1.005 is normalised.
    assert_eq!(p.holes[2].normal.into_inner(), Vector3::new(1.0, 0.0, 0.0));
    // Bounds are inclusive.
    assert_eq!((p.holes[1].diameter_mm, p.holes[1].stack_mm), (4.0, 1.0));
}

#[test]
fn csv_header_problems() {
    one("", Format::Csv, "t.csv: no header line and no holes");
    one(
        "# only\n\n",
        Format::Csv,
        "t.csv: no header line and no holes",
    );
    one(&csv(&[]), Format::Csv, "t.csv: no holes");
    one(
        &format!("# c\n{HEADER},colour\n{ROW},red\n"),
        Format::Csv,
        "t.csv:2: unknown column \"colour\"",
    );
    one(
        "id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side\nH1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1\n",
        Format::Csv,
        "t.csv:1: missing column reference",
    );
    one(
        &format!("{HEADER},X\n{ROW},1\n"),
        Format::Csv,
        "t.csv:1: column \"X\" repeats \"x\"",
    );
    // CATIA names are not CSV names.
    assert_eq!(
        problems(
            "t.csv",
            "id,locx,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference\n",
            Format::Csv
        ),
        vec![
            "t.csv:1: unknown column \"locx\"",
            "t.csv:1: missing column x"
        ]
    );
}

#[test]
fn csv_row_problems_name_the_line() {
    let cases = [
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1",
            "t.csv:3: 11 fields, the header (line 1) has 12",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false,",
            "t.csv:3: 13 fields, the header (line 1) has 12",
        ),
        (
            "H1,abc,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: x: \"abc\" is not a number",
        ),
        (
            "H1,0,,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: y: \"\" is not a number",
        ),
        (
            "H1,0,0,NaN,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: z is not finite (NaN)",
        ),
        (
            "H1,inf,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: x is not finite (inf)",
        ),
        (
            "H1,0,0,0,1,0,0,-infinity,NAS1097AD5,4,1,false",
            "t.csv:3: diameter is not finite (-inf)",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,NaN,1,false",
            "t.csv:3: stack is not finite (NaN)",
        ),
        (
            "H1,1e308,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: x = 1e308 mm is outside +-100000 mm (no panel is that large)",
        ),
        (
            "H1,0,-1e300,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: y = -1e300 mm is outside +-100000 mm (no panel is that large)",
        ),
        (
            "H1,0,0,0,0,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: zero normal",
        ),
        (
            "H1,0,0,0,1,1,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: non-unit normal (length 1.4142135623730951, must be within 0.99..1.01)",
        ),
        (
            "H1,0,0,0,0.98,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: non-unit normal (length 0.98, must be within 0.99..1.01)",
        ),
        (
            "H1,0,0,0,1,0,NaN,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: nz is not finite (NaN)",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS9999,4,1,false",
            "t.csv:3: unknown fastener \"NAS9999\" (known: NAS1097AD5, NAS1097AD6, MS20470AD5, MS20470AD6, HL10V6)",
        ),
        (
            "H1,0,0,0,1,0,0,4.3,NAS1097AD5,4,1,false",
            "t.csv:3: diameter 4.3 mm outside the NAS1097AD5 hole range 4..4.2 mm",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,0.5,1,false",
            "t.csv:3: stack 0.5 mm outside the NAS1097AD5 grip range 1..8 mm",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,3,false",
            "t.csv:3: side 3 is not 1 or 2",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,0,false",
            "t.csv:3: side 0 is not 1 or 2",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,left,false",
            "t.csv:3: side: \"left\" is not 1 or 2",
        ),
        (
            "H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,maybe",
            "t.csv:3: reference: \"maybe\" is not true/false/yes/no/1/0",
        ),
        (",0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false", "t.csv:3: empty id"),
        (
            "H 1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: id \"H 1\" contains ' '",
        ),
        (
            "H\"1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: id \"H\\\"1\" contains '\"'",
        ),
        (
            "!H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
            "t.csv:3: id \"!H1\" starts with a comment character",
        ),
    ];
    for (row, expected) in cases {
        one(&format!("{HEADER}\n# c\n{row}\n"), Format::Csv, expected);
    }
    let long = "H".repeat(65);
    one(
        &csv(&[&format!("{long},0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false")]),
        Format::Csv,
        "t.csv:2: id longer than 64 characters",
    );
}

#[test]
fn csv_duplicate_ids_name_both_lines() {
    let text = csv(&[ROW, "H2,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false", "", ROW]);
    one(
        &text,
        Format::Csv,
        "t.csv:5: duplicate id \"H1\" (first on line 2)",
    );
}

#[test]
fn csv_collects_every_problem_of_a_row_and_of_the_file() {
    let text = csv(&[
        "H1,x,0,0,1,0,0,4.1,NAS1097AD5,4,1,false",
        "H2,0,0,0,2,0,0,9,NOPE,4,7,false",
        ROW,
        "H4,0,0,0,1,0,0",
    ]);
    let got = problems("t.csv", &text, Format::Csv);
    assert_eq!(
        got,
        vec![
            "t.csv:2: x: \"x\" is not a number",
            "t.csv:3: non-unit normal (length 2, must be within 0.99..1.01)",
            "t.csv:3: unknown fastener \"NOPE\" (known: NAS1097AD5, NAS1097AD6, MS20470AD5, MS20470AD6, HL10V6)",
            "t.csv:3: side 7 is not 1 or 2",
            "t.csv:5: 7 fields, the header (line 1) has 12",
        ]
    );
}

#[test]
fn problems_are_capped_and_counted() {
    let bad = "H,0,0,0,0,0,0,4.1,NAS1097AD5,4,1,false";
    let rows: Vec<String> = (0..80)
        .map(|i| bad.replace("H,", &format!("H{i},")))
        .collect();
    let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
    match parse("t.csv", &csv(&rows), Format::Csv) {
        Err(ProgramError::Invalid {
            file,
            problems,
            more,
        }) => {
            assert_eq!(file, "t.csv");
            assert_eq!(problems.len(), MAX_PROBLEMS);
            assert_eq!(more, 80 - MAX_PROBLEMS);
            assert_eq!(problems[0].line, Some(2));
            assert_eq!(problems[0].to_string(), "t.csv:2: zero normal");
        }
        other => panic!("{other:?}"),
    }
    let msg = parse("t.csv", &csv(&rows), Format::Csv)
        .unwrap_err()
        .to_string();
    assert_eq!(msg.lines().count(), MAX_PROBLEMS + 1);
    assert_eq!(
        msg.lines().last().unwrap(),
        "t.csv: 30 more problem(s) not listed"
    );
}

#[test]
fn too_large_text_and_file() {
    let big = " ".repeat(MAX_FILE_BYTES + 1);
    let e = parse("big.csv", &big, Format::Csv).unwrap_err();
    assert!(
        matches!(e, ProgramError::TooLarge { bytes, .. } if bytes == MAX_FILE_BYTES as u64 + 1)
    );
    assert!(
        e.to_string().starts_with("big.csv: file too large ("),
        "{e}"
    );
    // Exactly the limit is not too large (it just has no header).
    let at_limit = " ".repeat(MAX_FILE_BYTES);
    one(&at_limit, Format::Csv, "t.csv: no header line and no holes");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.csv");
    let f = std::fs::File::create(&path).unwrap();
    f.set_len(MAX_FILE_BYTES as u64 + 10).unwrap();
    let e = read(&path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: larger than {MAX_FILE_BYTES} bytes, the most a hole program may have",
            path.display()
        )
    );
    // A file with no end is refused at the limit too.
    #[cfg(unix)]
    assert!(matches!(
        read(std::path::Path::new("/dev/zero")).unwrap_err(),
        ProgramError::Read(_)
    ));
}

#[test]
fn read_reports_io_and_non_utf8_with_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.csv");
    let e = read(&missing).unwrap_err();
    assert!(matches!(e, ProgramError::Read(_)));
    assert!(
        e.to_string()
            .starts_with(&format!("{}: cannot read: ", missing.display())),
        "{e}"
    );

    let path = dir.path().join("latin1.csv");
    std::fs::write(&path, b"id,x\n# caf\xe9\n").unwrap();
    let e = read(&path).unwrap_err().to_string();
    assert_eq!(e, format!("{}:2: not UTF-8 text (byte 10)", path.display()));

    // read() detects the format by content for other extensions and uses
    // the path as the source.
    let path = dir.path().join("holes.txt");
    std::fs::write(&path, csv(&[ROW])).unwrap();
    let p = read(&path).unwrap();
    assert_eq!(p.source, path.display().to_string());
    assert_eq!(p.holes.len(), 1);
    // Problems of a read file name the path.
    std::fs::write(&path, csv(&[ROW, ROW])).unwrap();
    let e = read(&path).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "{}:3: duplicate id \"H1\" (first on line 2)",
            path.display()
        )
    );
}

#[test]
fn require_references_counts_datum_holes() {
    let text = csv(&[
        "R1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,true",
        "R2,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,yes",
        ROW,
    ]);
    let p = parse("t.csv", &text, Format::Csv).unwrap();
    require_references(&p, 2).unwrap();
    require_references(&p, 0).unwrap();
    let e = require_references(&p, 3).unwrap_err();
    assert!(matches!(
        e,
        ProgramError::TooFewReferences {
            found: 2,
            required: 3,
            ..
        }
    ));
    assert_eq!(
        e.to_string(),
        "t.csv: 2 reference hole(s), at least 3 required"
    );
}

// ---------------------------------------------------------------------------
// CATIA text

const CATIA_HEADER: &str = "ID\tDIAMETER  LOCX LOCY LOCZ WX WY WZ MATERIAL PROCESS STACK_THICKNESS";

#[test]
fn catia_accepts_tabs_comments_aliases_and_defaults() {
    let text = format!(
        "* header comment\n! another\n{CATIA_HEADER}\n\n  * indented comment\nH1\t4.1\t1\t2\t3\t0\t0\t1\tNAS1097AD5\tDRILL\t4\n"
    );
    let p = parse("t.txt", &text, Format::Catia).unwrap();
    let h = &p.holes[0];
    assert_eq!(
        (h.id.as_str(), h.side.number(), h.reference),
        ("H1", 1, false)
    );
    assert_eq!(h.position, Point3::new(1.0, 2.0, 3.0));
    assert_eq!(h.normal.into_inner(), Vector3::new(0.0, 0.0, 1.0));

    let text = "id fastener diameter locx locy locz wx wy wz stack_thickness side reference\n\
                H2 HL10V6 4.85 0 0 0 -1 0 0 12 2 Yes\n";
    let p = parse("t.txt", text, Format::Catia).unwrap();
    let h = &p.holes[0];
    assert_eq!(
        (
            h.fastener.as_str(),
            h.side.number(),
            h.reference,
            h.stack_mm
        ),
        ("HL10V6", 2, true, 12.0)
    );
}

#[test]
fn catia_problems_name_the_line() {
    one(
        "* only comments\n",
        Format::Catia,
        "t.txt: no header line and no holes",
    );
    one(
        &format!("{CATIA_HEADER}\n"),
        Format::Catia,
        "t.txt: no holes",
    );
    one(
        "ID DIAMETER LOCX LOCY LOCZ WX WY WZ PROCESS STACK_THICKNESS\n",
        Format::Catia,
        "t.txt:1: missing column MATERIAL or FASTENER",
    );
    one(
        &format!("{CATIA_HEADER} FASTENER\n"),
        Format::Catia,
        "t.txt:1: column \"FASTENER\" repeats \"MATERIAL\"",
    );
    one(
        &format!("{CATIA_HEADER} COLOUR\n"),
        Format::Catia,
        "t.txt:1: unknown column \"COLOUR\"",
    );
    let row = |r: &str| format!("! c\n{CATIA_HEADER}\n{r}\n");
    let cases = [
        (
            "H1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL",
            "t.txt:3: 10 fields, the header (line 2) has 11",
        ),
        (
            "H1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 4 x",
            "t.txt:3: 12 fields, the header (line 2) has 11",
        ),
        (
            "H1 4,1 1 2 3 0 0 1 NAS1097AD5 DRILL 4",
            "t.txt:3: DIAMETER: \"4,1\" is not a number",
        ),
        (
            "H1 4.1 1 2 3 0 0 0 NAS1097AD5 DRILL 4",
            "t.txt:3: zero normal",
        ),
        (
            "H1 4.1 1 2 NaN 0 0 1 NAS1097AD5 DRILL 4",
            "t.txt:3: z is not finite (NaN)",
        ),
        (
            "H1 4.1 1 2 3 0 0 1 NAS1097AD6 DRILL 4",
            "t.txt:3: diameter 4.1 mm outside the NAS1097AD6 hole range 4.8..5 mm",
        ),
        (
            "H1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 9",
            "t.txt:3: stack 9 mm outside the NAS1097AD5 grip range 1..8 mm",
        ),
        (
            "H1 4.1 1 2 3 0 0 1 aluminium DRILL 4",
            "t.txt:3: unknown fastener \"aluminium\" (known: NAS1097AD5, NAS1097AD6, MS20470AD5, MS20470AD6, HL10V6)",
        ),
    ];
    for (r, expected) in cases {
        one(&row(r), Format::Catia, expected);
    }
    let text =
        format!("{CATIA_HEADER} SIDE REFERENCE\nH1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 4 3 true\n");
    one(&text, Format::Catia, "t.txt:2: side 3 is not 1 or 2");
    let text =
        format!("{CATIA_HEADER} SIDE REFERENCE\nH1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 4 1 T\n");
    one(
        &text,
        Format::Catia,
        "t.txt:2: REFERENCE: \"T\" is not true/false/yes/no/1/0",
    );
    let r = "H1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 4";
    one(
        &format!("{CATIA_HEADER}\n{r}\n* c\n{r}\n"),
        Format::Catia,
        "t.txt:4: duplicate id \"H1\" (first on line 2)",
    );
}

// ---------------------------------------------------------------------------
// JSON

fn json_hole(id: &str, extra: &str) -> String {
    format!(
        "{{\"id\": \"{id}\", \"x\": 0, \"y\": 0, \"z\": 0, \"nx\": 1, \"ny\": 0, \"nz\": 0,\n \
         \"diameter_mm\": 4.1, \"fastener\": \"NAS1097AD5\", \"stack_mm\": 4, \"side\": 1{extra}}}"
    )
}

#[test]
fn json_problems_name_the_line() {
    let ok = json_hole("H1", ", \"reference\": false");
    parse("t.json", &format!("{{\"holes\": [{ok}]}}"), Format::Json).unwrap();

    one("{\"holes\": [\n]}", Format::Json, "t.json: no holes");

    // Syntax and type errors: serde's message, at its line and column.
    let starts = |text: &str, prefix: &str| {
        let got = problems("t.json", text, Format::Json);
        assert_eq!(got.len(), 1, "{got:?}");
        assert!(
            got[0].starts_with(prefix),
            "{got:?} does not start with {prefix:?}"
        );
        assert!(got[0].contains("(column "), "{got:?}");
    };
    starts("", "t.json:1: EOF while parsing");
    starts("{\"holes\": [\n{\"id\": \"H1\",,\n]}", "t.json:2: ");
    starts(
        &format!("{{\"holes\": [\n{ok},\n{}\n]}}", json_hole("H2", "")),
        "t.json:5: missing field `reference`",
    );
    starts(
        &format!(
            "{{\"holes\": [\n{}\n]}}",
            json_hole("H1", ", \"reference\": false, \"colour\": 1")
        ),
        "t.json:3: unknown field `colour`",
    );
    starts(
        &format!(
            "{{\"holes\": [\n{}\n]}}",
            json_hole("H1", ", \"reference\": false, \"x\": 1")
        ),
        "t.json:3: duplicate field `x`",
    );
    starts(
        "{\"holes\": [], \"name\": 1}",
        "t.json:1: unknown field `name`",
    );
    starts(
        "{\"holes\": [{\"id\": 7}]}",
        "t.json:1: invalid type: integer `7`, expected a string",
    );
    starts(
        &format!(
            "{{\"holes\": [\n{}\n]}}",
            json_hole("H1", ", \"reference\": \"yes\"")
        ),
        "t.json:3: invalid type: string \"yes\", expected a boolean",
    );
    starts(
        &format!(
            "{{\"holes\": [\n{}\n]}}",
            json_hole("H1", ".5, \"reference\": true")
        ),
        "t.json:3: invalid type: floating point `1.5`, expected i64",
    );
    starts(
        "{\"holes\": [{\"id\": \"H1\", \"x\": 1e999}]}",
        "t.json:1: number out of range",
    );
    starts(
        "[1, 2]",
        "t.json:1: invalid type: integer `1`, expected a sequence",
    );
    let arrays = "[[[\"H1\", 0, 0, 0, 1, 0, 0, 4.1, \"NAS1097AD5\", 4, 1, false]]]";
    one(
        arrays,
        Format::Json,
        "t.json:1: expected {\"holes\": [...]} with every hole an object of named fields",
    );
    let arrays = "{\"holes\": [\n[\"H1\", 0, 0, 0, 1, 0, 0, 4.1, \"NAS1097AD5\", 4, 1, false]]}";
    one(
        arrays,
        Format::Json,
        "t.json:1: expected {\"holes\": [...]} with every hole an object of named fields",
    );
    starts("{\"holes\": []} trailing", "t.json:1: trailing characters");

    // The checks: at the line where the hole's object starts.
    let holes = |objs: &[String]| {
        format!(
            "{{\n  \"holes\": [\n    {}\n  ]\n}}\n",
            objs.join(",\n    ")
        )
    };
    let r = ", \"reference\": false";
    starts(
        &holes(&[
            ok.clone(),
            json_hole("H2", ", \"reference\": false, \"nested\": {\"a\": [1]}"),
        ]),
        "t.json:6: unknown field `nested`",
    );
    let cases = [
        (json_hole("", r), "t.json:5: empty id"),
        (
            json_hole("H2", r).replace("\"nx\": 1", "\"nx\": 0"),
            "t.json:5: zero normal",
        ),
        (
            json_hole("H2", r).replace("\"nx\": 1", "\"nx\": 1.5"),
            "t.json:5: non-unit normal (length 1.5, must be within 0.99..1.01)",
        ),
        (
            json_hole("H2", r).replace("NAS1097AD5", "NAS1097AD6"),
            "t.json:5: diameter 4.1 mm outside the NAS1097AD6 hole range 4.8..5 mm",
        ),
        (
            json_hole("H2", r).replace("\"stack_mm\": 4", "\"stack_mm\": 40"),
            "t.json:5: stack 40 mm outside the NAS1097AD5 grip range 1..8 mm",
        ),
        (
            json_hole("H2", r).replace("\"side\": 1", "\"side\": -1"),
            "t.json:5: side -1 is not 1 or 2",
        ),
        (
            json_hole("H2", r).replace("NAS1097AD5", "X"),
            "t.json:5: unknown fastener \"X\" (known: NAS1097AD5, NAS1097AD6, MS20470AD5, MS20470AD6, HL10V6)",
        ),
        (
            json_hole("H1", r),
            "t.json:5: duplicate id \"H1\" (first on line 3)",
        ),
        (
            json_hole("a\\nb", r),
            "t.json:5: id \"a\\nb\" contains '\\n'",
        ),
    ];
    for (second, expected) in cases {
        one(&holes(&[ok.clone(), second]), Format::Json, expected);
    }
    // A key named "holes" inside strings or nested values does not confuse
    // the line finder.
    let tricky = format!(
        "{{\"holes\":\n[\n{},\n\n{}]}}",
        json_hole("H1", ", \"reference\": false"),
        json_hole("H2", ", \"reference\": false").replace("NAS1097AD5", "{\\\"holes\\\": [{")
    );
    let got = problems("t.json", &tricky, Format::Json);
    assert_eq!(got.len(), 1);
    assert!(got[0].starts_with("t.json:6: unknown fastener"), "{got:?}");
}

// ---------------------------------------------------------------------------
// Properties

/// Coordinates a valid program may have: any bit pattern's digits, within
/// the largest coordinate (`MAX_COORDINATE_MM`).
fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -5000.0..5000.0f64,
        (prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO)
            .prop_map(|v| v % cell::program::MAX_COORDINATE_MM),
    ]
}

prop_compose! {
    fn hole(i: usize)(
        name in "[A-Za-z0-9_.:/-]{1,12}",
        p in (finite(), finite(), finite()),
        n in (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64).prop_filter("non-degenerate", |(a, b, c)| a * a + b * b + c * c > 1e-6),
        f in 0..FASTENERS.len(),
        (u, v) in (0.0..=1.0f64, 0.0..=1.0f64),
        side in 1..=2u8,
        reference in any::<bool>(),
    ) -> Hole {
        let fast = &FASTENERS[f];
        let id = if name.starts_with(['#', '*', '!']) { format!("H{name}") } else { name };
        Hole {
            id: format!("{id}~{i}"),
            position: Point3::new(p.0, p.1, p.2),
            normal: Unit::new_normalize(Vector3::new(n.0, n.1, n.2)),
            diameter_mm: fast.hole_min_mm + u * (fast.hole_max_mm - fast.hole_min_mm),
            fastener: fast.part.to_string(),
            stack_mm: fast.grip_min_mm + v * (fast.grip_max_mm - fast.grip_min_mm),
            side: RobotId::from_number(side).unwrap(),
            reference,
        }
    }
}

fn program() -> impl Strategy<Value = Program> {
    (1..20usize)
        .prop_flat_map(|n| (0..n).map(hole).collect::<Vec<_>>())
        .prop_map(|holes| Program {
            source: "gen.csv".into(),
            holes,
        })
}

/// Text made of pieces of all three formats, to reach deeper than random
/// bytes do.
fn texty() -> impl Strategy<Value = String> {
    let piece = prop_oneof![
        Just(format!("{HEADER}\n")),
        Just(format!("{CATIA_HEADER}\n")),
        Just(format!("{ROW}\n")),
        Just("H1 4.1 1 2 3 0 0 1 NAS1097AD5 DRILL 4\n".to_string()),
        Just("{\"holes\": [".to_string()),
        Just(json_hole("H1", ", \"reference\": true")),
        Just("]}".to_string()),
        Just(",".to_string()),
        Just("\n".to_string()),
        Just("# c\n".to_string()),
        Just("\u{feff}".to_string()),
        "[ -~\t\n\r\u{80}-\u{10ffff}]{0,20}",
    ];
    prop::collection::vec(piece, 0..12).prop_map(|v| v.concat())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in prop_oneof![any::<String>(), texty()]) {
        for format in [Format::Csv, Format::Catia, Format::Json] {
            match parse("f", &text, format) {
                Ok(p) => prop_assert!(!p.holes.is_empty()),
                Err(e) => {
                    let msg = e.to_string();
                    prop_assert!(!msg.is_empty());
                    for line in msg.lines() {
                        prop_assert!(line.starts_with("f:"), "{}", line);
                    }
                }
            }
        }
        let _ = detect(Path::new("x.txt"), &text);
    }

    #[test]
    fn valid_programs_round_trip(p in program()) {
        let text = to_csv(&p);
        let back = parse("gen.csv", &text, Format::Csv).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(&back, &p);
        prop_assert_eq!(to_csv(&back), text);
        let json = to_json(&p);
        let back = parse("gen.csv", &json, Format::Json).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(&back, &p);
    }
}

#[test]
fn a_file_with_classic_mac_line_endings_reads_as_lines() {
    let text = csv(&[ROW, "H2,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,false"]).replace('\n', "\r");
    let p = parse("t.csv", &text, Format::Csv).unwrap();
    assert_eq!(p.holes.len(), 2);
    // Its problems name the right lines.
    let bad = text.replace("H2,0,", "H2,abc,");
    assert_eq!(
        problems("t.csv", &bad, Format::Csv),
        vec!["t.csv:3: x: \"abc\" is not a number".to_string()]
    );
}
