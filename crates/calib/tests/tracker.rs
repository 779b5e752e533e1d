//! Tests of the laser-tracker point file reader, `calib::tracker`.

use std::io::Write;

use calib::tracker::{
    LineProblem, MAX_FILE_BYTES, TrackerError, TrackerPoint, parse_tracker, read_tracker_file,
    require_unique,
};
use proptest::prelude::*;

// ---------------------------------------------------------------- helpers

fn parse_ok(text: &str) -> Vec<TrackerPoint> {
    match parse_tracker("t.csv", text.as_bytes()) {
        Ok(points) => points,
        Err(e) => panic!("expected {text:?} to parse, got: {e}"),
    }
}

fn parse_err(bytes: &[u8]) -> TrackerError {
    match parse_tracker("t.csv", bytes) {
        Ok(points) => panic!("expected {bytes:?} to fail, got {points:?}"),
        Err(e) => e,
    }
}

/// The line number and problem of a `TrackerError::Line`.
fn line_problem(bytes: &[u8]) -> (usize, LineProblem) {
    match parse_err(bytes) {
        TrackerError::Line {
            file,
            line,
            problem,
        } => {
            assert_eq!(file, "t.csv");
            (line, problem)
        }
        other => panic!("expected a line error for {bytes:?}, got {other:?}"),
    }
}

fn summary(points: &[TrackerPoint]) -> Vec<(&str, [f64; 3], usize)> {
    points
        .iter()
        .map(|p| {
            (
                p.name.as_str(),
                [p.position.x, p.position.y, p.position.z],
                p.line,
            )
        })
        .collect()
}

fn bad_number(column: &'static str, text: &str) -> LineProblem {
    LineProblem::BadNumber {
        column,
        text: text.to_owned(),
    }
}

fn not_finite(column: &'static str, text: &str) -> LineProblem {
    LineProblem::NotFinite {
        column,
        text: text.to_owned(),
    }
}

// ------------------------------------------------------- accepted variants

#[test]
fn comma_delimited() {
    let points = parse_ok("P1,1,2,3\nP2, -4.5 ,0.25,  6\n");
    assert_eq!(
        summary(&points),
        vec![("P1", [1.0, 2.0, 3.0], 1), ("P2", [-4.5, 0.25, 6.0], 2)]
    );
}

#[test]
fn semicolon_delimited_wins_over_comma() {
    // A ';' line is split on ';' even if it also has commas; "1,5" is then not a number.
    let points = parse_ok("P1;1;2;3\nP2 ; 4 ; 5 ; 6\n");
    assert_eq!(
        summary(&points),
        vec![("P1", [1.0, 2.0, 3.0], 1), ("P2", [4.0, 5.0, 6.0], 2)]
    );
    assert_eq!(line_problem(b"P1;1,5;2;3\n"), (1, bad_number("x", "1,5")));
}

#[test]
fn tab_delimited() {
    let points = parse_ok("P1\t1\t2\t3\nLeft Nest\t 4 \t5\t6\t\n");
    assert_eq!(
        summary(&points),
        vec![
            ("P1", [1.0, 2.0, 3.0], 1),
            ("Left Nest", [4.0, 5.0, 6.0], 2)
        ]
    );
}

#[test]
fn space_delimited_runs() {
    let points = parse_ok("P1 1 2 3\n   P2    4  5      6   \n");
    assert_eq!(
        summary(&points),
        vec![("P1", [1.0, 2.0, 3.0], 1), ("P2", [4.0, 5.0, 6.0], 2)]
    );
}

#[test]
fn delimiter_is_chosen_per_line() {
    let points = parse_ok("A,1,2,3\nB;4;5;6\nC\t7\t8\t9\nD 10 11 12\n");
    assert_eq!(
        summary(&points),
        vec![
            ("A", [1.0, 2.0, 3.0], 1),
            ("B", [4.0, 5.0, 6.0], 2),
            ("C", [7.0, 8.0, 9.0], 3),
            ("D", [10.0, 11.0, 12.0], 4),
        ]
    );
}

#[test]
fn headers_are_skipped() {
    for header in [
        "name,x,y,z",
        "Point X Y Z",
        "Name;X [mm];Y [mm];Z [mm]",
        "Point\tX\tY\tZ",
        "Points",
        "Collection, Group, Target, X, Y, Z, Date",
    ] {
        let points = parse_ok(&format!("{header}\nP1,1,2,3\n"));
        assert_eq!(
            summary(&points),
            vec![("P1", [1.0, 2.0, 3.0], 2)],
            "{header}"
        );
    }
}

#[test]
fn header_after_comments_and_blank_lines() {
    let points = parse_ok("# exported by SA\n\n  \nname,x,y,z\nP1,1,2,3\n");
    assert_eq!(summary(&points), vec![("P1", [1.0, 2.0, 3.0], 5)]);
}

#[test]
fn first_line_with_any_number_is_data() {
    // One numeric field is enough to make the first line data, not a header.
    assert_eq!(line_problem(b"P1,x,y,1\n"), (1, bad_number("x", "x")));
}

#[test]
fn full_line_comments() {
    let text = "# hash comment\n// slash comment\n   # indented\n\t// tab-indented\nP1,1,2,3\n#P2,4,5,6\n//P3,7,8,9\n";
    assert_eq!(summary(&parse_ok(text)), vec![("P1", [1.0, 2.0, 3.0], 5)]);
}

#[test]
fn trailing_comments() {
    let text = "P1,1,2,3 # note\n\
                P2 4 5 6 // note\n\
                P3;7;8;9\t# note; with, delimiters\n\
                P4,10,11,12,# after a delimiter\n\
                P5;13;14;15;// after a delimiter\n\
                P6 16 17 18 #\n";
    assert_eq!(
        summary(&parse_ok(text)),
        vec![
            ("P1", [1.0, 2.0, 3.0], 1),
            ("P2", [4.0, 5.0, 6.0], 2),
            ("P3", [7.0, 8.0, 9.0], 3),
            ("P4", [10.0, 11.0, 12.0], 4),
            ("P5", [13.0, 14.0, 15.0], 5),
            ("P6", [16.0, 17.0, 18.0], 6),
        ]
    );
}

#[test]
fn comment_comma_does_not_change_the_delimiter() {
    let points = parse_ok("P1 1 2 3 # re-shot, after warm-up; twice\n");
    assert_eq!(summary(&points), vec![("P1", [1.0, 2.0, 3.0], 1)]);
}

#[test]
fn marker_inside_a_name_is_kept() {
    let points = parse_ok("Hole#12,1,2,3\nRail//A,4,5,6\n");
    assert_eq!(points[0].name, "Hole#12");
    assert_eq!(points[1].name, "Rail//A");
}

#[test]
fn marker_glued_to_a_number_is_not_a_comment() {
    assert_eq!(line_problem(b"P1,1,2,3#x\n"), (1, bad_number("z", "3#x")));
    assert_eq!(line_problem(b"P1 1 2 3//x\n"), (1, bad_number("z", "3//x")));
}

#[test]
fn blank_lines_count_for_line_numbers() {
    let points = parse_ok("\n\nP1,1,2,3\n   \n\t\nP2,4,5,6");
    assert_eq!(
        summary(&points),
        vec![("P1", [1.0, 2.0, 3.0], 3), ("P2", [4.0, 5.0, 6.0], 6)]
    );
}

#[test]
fn crlf_and_mixed_line_endings() {
    let points = parse_ok("name,x,y,z\r\nP1,1,2,3\r\nP2 4 5 6 # c\r\nP3\t7\t8\t9\nP4;1;1;1\r\n");
    assert_eq!(
        summary(&points),
        vec![
            ("P1", [1.0, 2.0, 3.0], 2),
            ("P2", [4.0, 5.0, 6.0], 3),
            ("P3", [7.0, 8.0, 9.0], 4),
            ("P4", [1.0, 1.0, 1.0], 5),
        ]
    );
}

#[test]
fn bom_is_stripped() {
    let points = parse_ok("\u{feff}P1,1,2,3\n");
    assert_eq!(summary(&points), vec![("P1", [1.0, 2.0, 3.0], 1)]);
    let points = parse_ok("\u{feff}name,x,y,z\r\nP1,1,2,3\r\n");
    assert_eq!(summary(&points), vec![("P1", [1.0, 2.0, 3.0], 2)]);
}

#[test]
fn spatial_analyzer_names_and_targets() {
    let points =
        parse_ok("Base1::Nest::P1,1,2,3\nP2,4,5,6\nGroup::T 3,7,8,9\nA::,1,1,1\nA:::B,2,2,2\n");
    let got: Vec<(&str, &str)> = points
        .iter()
        .map(|p| (p.name.as_str(), p.target.as_str()))
        .collect();
    assert_eq!(
        got,
        vec![
            ("Base1::Nest::P1", "P1"),
            ("P2", "P2"),
            ("Group::T 3", "T 3"),
            ("A::", "A::"),
            ("A:::B", "B"),
        ]
    );
}

#[test]
fn names_are_trimmed() {
    let points = parse_ok("  P1  ,1,2,3\n\t P2 \t;4;5;6\n");
    assert_eq!(points[0].name, "P1");
    assert_eq!(points[0].target, "P1");
    assert_eq!(points[1].name, "P2");
}

#[test]
fn number_syntax() {
    let points = parse_ok("P1,+1e3,-2.5E-2,.5\nP2,1.,-0,+0.0\nP3,1e5,-1e-320,123456.123456789\n");
    let p = &points[0].position;
    assert_eq!([p.x, p.y, p.z], [1000.0, -0.025, 0.5]);
    let p = &points[1].position;
    assert_eq!([p.x, p.y, p.z], [1.0, 0.0, 0.0]);
    assert!(p.y.is_sign_negative());
    let p = &points[2].position;
    assert_eq!([p.x, p.y, p.z], [1e5, -1e-320, 123_456.123_456_789]);
}

#[test]
fn duplicates_are_accepted_by_the_parser() {
    let points = parse_ok("P1,1,2,3\nP1,1.01,2,3\n");
    assert_eq!(points.len(), 2);
}

#[test]
fn require_unique_accepts_unique_names() {
    let points = parse_ok("A::P1,1,2,3\nB::P1,1,2,3\np1,1,2,3\n");
    require_unique("t.csv", &points).unwrap();
    require_unique("t.csv", &[]).unwrap();
}

#[test]
fn read_tracker_file_reads_from_disk() {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(b"\xEF\xBB\xBFname;x;y;z\r\nP1;1;2;3\r\n")
        .unwrap();
    file.flush().unwrap();
    let points = read_tracker_file(file.path()).unwrap();
    assert_eq!(summary(&points), vec![("P1", [1.0, 2.0, 3.0], 2)]);
}

#[test]
fn read_tracker_file_names_the_path_in_errors() {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(b"P1,1,2,3\nP2,1,2\n").unwrap();
    file.flush().unwrap();
    let err = read_tracker_file(file.path()).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}:2: expected 4 fields (name, x, y, z), found 3",
            file.path().display()
        )
    );
}

// ------------------------------------------------------- bad-input paths

#[test]
fn not_utf8_names_the_line() {
    let (line, problem) = line_problem(b"P1,1,2,3\nP\xff2,1,2,3\n");
    assert_eq!((line, problem), (2, LineProblem::NotUtf8));
    // Even in a comment: the line is still not text.
    assert_eq!(
        line_problem(b"# caf\xe9\nP1,1,2,3\n"),
        (1, LineProblem::NotUtf8)
    );
    // A UTF-16 file is reported, not misread.
    assert_eq!(
        line_problem(b"\xff\xfeP\x001\x00"),
        (1, LineProblem::NotUtf8)
    );
    let err = parse_tracker("a.csv", b"\n\n\xc3\n").unwrap_err();
    assert_eq!(err.to_string(), "a.csv:3: line is not valid UTF-8");
}

#[test]
fn field_count() {
    assert_eq!(
        line_problem(b"P1,1,2,3\nP2,1,2\n"),
        (2, LineProblem::FieldCount { found: 3 })
    );
    assert_eq!(
        line_problem(b"P1 1 2 3\nP2 1 2 3 4\n"),
        (2, LineProblem::FieldCount { found: 5 })
    );
    assert_eq!(
        line_problem(b"P1,1,2,3,\n"),
        (1, LineProblem::FieldCount { found: 5 })
    );
    assert_eq!(
        line_problem(b"P1,1,2,3\n12\n"),
        (2, LineProblem::FieldCount { found: 1 })
    );
    let err = parse_tracker("base1.csv", b"name,x,y,z\nP1,1,2,3\nP2,1,2,3,4\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        "base1.csv:3: expected 4 fields (name, x, y, z), found 5"
    );
    assert_eq!(err.line(), Some(3));
}

#[test]
fn empty_name() {
    assert_eq!(line_problem(b",1,2,3\n"), (1, LineProblem::EmptyName));
    assert_eq!(
        line_problem(b"P1;1;2;3\n  ;4;5;6\n"),
        (2, LineProblem::EmptyName)
    );
    assert_eq!(line_problem(b"\t1\t2\t3\n"), (1, LineProblem::EmptyName));
    let err = parse_tracker("a.csv", b" ,1,2,3").unwrap_err();
    assert_eq!(err.to_string(), "a.csv:1: point name is empty");
}

#[test]
fn bad_numbers() {
    let text = b"name,x,y,z\n# c\nP1,1,2,3\n\nP2,4,5,6\n\nP3,1,12.3.4,3\n";
    assert_eq!(line_problem(text), (7, bad_number("y", "12.3.4")));
    let err = parse_tracker("base1.csv", text).unwrap_err();
    assert_eq!(
        err.to_string(),
        r#"base1.csv:7: y is not a number: "12.3.4""#
    );
    assert_eq!(err.line(), Some(7));

    assert_eq!(line_problem(b"P1,abc,2,3\n"), (1, bad_number("x", "abc")));
    assert_eq!(line_problem(b"P1,1,2,\n"), (1, bad_number("z", "")));
    assert_eq!(line_problem(b"P1,,2,3\n"), (1, bad_number("x", "")));
    assert_eq!(line_problem(b"P1;1,5;2;3\n"), (1, bad_number("x", "1,5")));
    assert_eq!(line_problem(b"P1,0x10,2,3\n"), (1, bad_number("x", "0x10")));
    assert_eq!(
        line_problem(b"P1,1_000,2,3\n"),
        (1, bad_number("x", "1_000"))
    );
    assert_eq!(line_problem(b"P1,1,2,3mm\n"), (1, bad_number("z", "3mm")));
}

#[test]
fn bad_number_text_is_escaped_onto_one_line() {
    let err = parse_tracker("a.csv", b"P1,1,2\r3,4\n").unwrap_err();
    assert_eq!(err.to_string(), r#"a.csv:1: y is not a number: "2\r3""#);
}

#[test]
fn header_in_the_middle_is_an_error() {
    assert_eq!(
        line_problem(b"P1,1,2,3\nname,x,y,z\nP2,4,5,6\n"),
        (2, bad_number("x", "x"))
    );
    assert_eq!(
        line_problem(b"name,x,y,z\nP1,1,2,3\nname,x,y,z\n"),
        (3, bad_number("x", "x"))
    );
    // A second header right after the first is not a header either.
    assert_eq!(
        line_problem(b"name,x,y,z\nPoint X Y Z\nP1,1,2,3\n"),
        (2, bad_number("x", "X"))
    );
}

#[test]
fn nan_and_infinity_are_errors() {
    for (text, column, field) in [
        ("P1,NaN,2,3", "x", "NaN"),
        ("P1,1,nan,3", "y", "nan"),
        ("P1,1,2,inf", "z", "inf"),
        ("P1,-inf,2,3", "x", "-inf"),
        ("P1,1,+Infinity,3", "y", "+Infinity"),
        ("P1,1,2,1e400", "z", "1e400"),
        ("P1,1,-1e309,3", "y", "-1e309"),
    ] {
        assert_eq!(
            line_problem(text.as_bytes()),
            (1, not_finite(column, field)),
            "{text}"
        );
    }
    let err = parse_tracker("a.csv", b"P1,1,2,3\nP2,1,NaN,3\n").unwrap_err();
    assert_eq!(err.to_string(), r#"a.csv:2: y is not finite: "NaN""#);
}

#[test]
fn coordinates_beyond_any_trackers_reach_are_errors() {
    let err = parse_tracker("a.csv", b"P1,1,2,3\nP2,1e308,2,3\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        r#"a.csv:2: x = "1e308" mm is beyond +-1000000 mm (no tracker reaches that far)"#
    );
    // A point 100 m out is still read.
    assert!(parse_tracker("a.csv", b"P1,100000,2,3\n").is_ok());
}

#[test]
fn no_points_is_an_error() {
    for text in [
        "",
        "\n\n",
        "\r\n  \r\n",
        "# only a comment\n// and another\n",
        "name,x,y,z\n",
        "\u{feff}",
        "\u{feff}name,x,y,z\r\n# nothing measured\r\n",
        ", # a stray delimiter before a comment\n",
    ] {
        let err = parse_tracker("base2.csv", text.as_bytes()).unwrap_err();
        assert!(
            matches!(&err, TrackerError::Empty { file } if file == "base2.csv"),
            "{text:?}: {err:?}"
        );
        assert_eq!(err.to_string(), "base2.csv: no points found");
        assert_eq!(err.line(), None);
    }
}

#[test]
fn too_large_in_memory() {
    let len = usize::try_from(MAX_FILE_BYTES).unwrap() + 1;
    // Would otherwise be one valid point followed by blanks.
    let mut bytes = vec![b' '; len];
    bytes[..9].copy_from_slice(b"P1,1,2,3\n");
    let err = parse_tracker("big.csv", &bytes).unwrap_err();
    assert!(
        matches!(&err, TrackerError::TooLarge { file, bytes } if file == "big.csv" && *bytes == MAX_FILE_BYTES + 1),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "big.csv: file is {} bytes, larger than the 64 MiB limit",
            MAX_FILE_BYTES + 1
        )
    );
    assert_eq!(err.line(), None);

    // Exactly at the limit is parsed.
    bytes.truncate(len - 1);
    assert_eq!(parse_tracker("big.csv", &bytes).unwrap().len(), 1);
}

#[test]
fn too_large_file_is_refused_before_reading() {
    let file = tempfile::NamedTempFile::new().unwrap();
    file.as_file().set_len(MAX_FILE_BYTES + 1).unwrap();
    let err = read_tracker_file(file.path()).unwrap_err();
    assert!(
        matches!(&err, TrackerError::Read(e) if matches!(e.problem, fileio::ReadProblem::TooLarge { .. })),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "{}: larger than {MAX_FILE_BYTES} bytes, the most a tracker file may have",
            file.path().display()
        )
    );
}

#[cfg(unix)]
#[test]
fn an_endless_file_is_refused_at_the_limit() {
    let started = std::time::Instant::now();
    let err = read_tracker_file(std::path::Path::new("/dev/zero")).unwrap_err();
    assert!(matches!(&err, TrackerError::Read(_)), "{err:?}");
    assert!(started.elapsed() < std::time::Duration::from_secs(20));
}

#[test]
fn missing_file_is_an_io_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing.csv");
    let err = read_tracker_file(&path).unwrap_err();
    assert!(matches!(&err, TrackerError::Read(_)), "{err:?}");
    assert!(
        err.to_string()
            .starts_with(&format!("{}: cannot read: ", path.display())),
        "{err}"
    );
    assert!(std::error::Error::source(&err).is_some());
    assert_eq!(err.line(), None);
}

#[test]
fn duplicate_names() {
    let text = "name,x,y,z\nP1,0,0,0\nP2,0,0,0\nP3,1,2,3\n# c\nP4,0,0,0\n\nP5,0,0,0\nP3,1,2,3.01\nP1,0,0,0\n";
    let points = parse_ok(text);
    let err = require_unique("a.csv", &points).unwrap_err();
    match &err {
        TrackerError::Duplicate {
            file,
            name,
            first_line,
            line,
        } => {
            assert_eq!(
                (file.as_str(), name.as_str(), *first_line, *line),
                ("a.csv", "P3", 4, 9)
            );
        }
        other => panic!("expected a duplicate, got {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        r#"a.csv:9: duplicate point name "P3" (first on line 4)"#
    );
    assert_eq!(err.line(), Some(9));
}

#[test]
fn duplicates_compare_full_names() {
    // Same target in different groups is not a duplicate; the same full name is.
    let points = parse_ok("G1::P1,0,0,0\nG2::P1,0,0,0\nG1::P1,0,0,0\n");
    let err = require_unique("a.csv", &points).unwrap_err();
    assert_eq!(
        err.to_string(),
        r#"a.csv:3: duplicate point name "G1::P1" (first on line 1)"#
    );
}

// ------------------------------------------------------- property tests

/// Byte soup made of pieces that matter to the parser.
fn tricky_bytes() -> impl Strategy<Value = Vec<u8>> {
    let pieces: Vec<&'static [u8]> = vec![
        b"P1",
        b"name",
        b"x",
        b",",
        b";",
        b"\t",
        b" ",
        b"  ",
        b"#",
        b"//",
        b"/",
        b"\n",
        b"\r\n",
        b"\r",
        b"\xEF\xBB\xBF",
        b"1",
        b"-2.5",
        b"+1e3",
        b"1e400",
        b"nan",
        b"inf",
        b"::",
        b"\xff",
        b"\xc3",
        b"\xc3\xa9",
        b"\0",
        b"\xe2\x80\xa8",
    ];
    prop::collection::vec(prop::sample::select(pieces), 0..64).prop_map(|v| v.concat())
}

fn assert_one_line(err: &TrackerError, file: &str) {
    let shown = err.to_string();
    assert!(!shown.contains(['\n', '\r']), "{shown:?}");
    assert!(shown.starts_with(&format!("{file}:")), "{shown:?}");
    match err.line() {
        Some(line) => assert!(shown.starts_with(&format!("{file}:{line}: ")), "{shown:?}"),
        None => assert!(shown.starts_with(&format!("{file}: ")), "{shown:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic(
        bytes in prop_oneof![prop::collection::vec(any::<u8>(), 0..512), tricky_bytes()]
    ) {
        let lines = bytes.split(|&b| b == b'\n').count();
        match parse_tracker("f.csv", &bytes) {
            Ok(points) => {
                prop_assert!(!points.is_empty());
                let mut previous = 0;
                for p in &points {
                    prop_assert!(!p.name.is_empty());
                    prop_assert_eq!(p.name.trim(), p.name.as_str());
                    prop_assert!(p.name.ends_with(p.target.as_str()));
                    prop_assert!(p.position.coords.iter().all(|c| c.is_finite()));
                    prop_assert!(p.line > previous && p.line <= lines);
                    previous = p.line;
                }
                if let Err(err) = require_unique("f.csv", &points) {
                    assert_one_line(&err, "f.csv");
                }
            }
            Err(err) => {
                assert_one_line(&err, "f.csv");
                if let Some(line) = err.line() {
                    prop_assert!(line >= 1 && line <= lines);
                }
            }
        }
    }
}

/// How a point line is written, besides its content.
#[derive(Debug, Clone)]
struct Row {
    name: String,
    coords: [f64; 3],
    /// Per coordinate: format (0 `{}`, 1 `{:?}`, 2 `{:e}`, 3 `{:E}`) and whether
    /// to put a '+' in front of a non-negative value.
    formats: [(u8, bool); 3],
    /// Blanks before each of the four fields and after each (separator width in
    /// space mode).
    pads: [usize; 8],
    /// 0: none, 1: " # text", 2: " // text", 3: "\t# text", 4: delimiter then "# text".
    comment: (u8, String),
    /// Lines before this row: 0 blank, 1 blanks, 2 `#` comment, 3 `//` comment.
    fillers: Vec<(u8, String)>,
}

/// A whole file to write.
#[derive(Debug, Clone)]
struct Layout {
    /// 0 ',', 1 ';', 2 tab, 3 spaces.
    delimiter: u8,
    /// None, or the header's style.
    header: Option<u8>,
    bom: bool,
    crlf: bool,
    final_newline: bool,
    leading: Vec<(u8, String)>,
    rows: Vec<Row>,
    trailing: Vec<(u8, String)>,
}

fn coordinate() -> impl Strategy<Value = f64> {
    use prop::num::f64 as pf;
    prop_oneof![
        -5000.0..5000.0f64,
        (-100_000i64..100_000).prop_map(|i| i as f64 / 1000.0),
        // Any bit pattern's digits, within the largest coordinate.
        (pf::NORMAL | pf::SUBNORMAL | pf::ZERO).prop_map(|v| v % calib::tracker::MAX_COORDINATE_MM),
        Just(-0.0),
    ]
}

fn text() -> impl Strategy<Value = String> {
    "[ -~]{0,20}"
}

fn filler() -> impl Strategy<Value = (u8, String)> {
    (0u8..4, text())
}

fn row() -> impl Strategy<Value = Row> {
    (
        "[A-Za-z0-9_:]{1,16}"
            .prop_filter("not all digits", |s| !s.chars().all(|c| c.is_ascii_digit())),
        prop::array::uniform3(coordinate()),
        prop::array::uniform3((0u8..4, any::<bool>())),
        prop::array::uniform8(0usize..3),
        (0u8..5, text()),
        prop::collection::vec(filler(), 0..3),
    )
        .prop_map(|(name, coords, formats, pads, comment, fillers)| Row {
            name,
            coords,
            formats,
            pads,
            comment,
            fillers,
        })
}

fn layout() -> impl Strategy<Value = Layout> {
    (
        0u8..4,
        prop::option::of(0u8..4),
        any::<bool>(),
        any::<bool>(),
        any::<bool>(),
        prop::collection::vec(filler(), 0..3),
        prop::collection::vec(row(), 1..20),
        prop::collection::vec(filler(), 0..3),
    )
        .prop_map(
            |(delimiter, header, bom, crlf, final_newline, leading, rows, trailing)| Layout {
                delimiter,
                header,
                bom,
                crlf,
                final_newline,
                leading,
                rows,
                trailing,
            },
        )
}

fn format_coordinate(value: f64, (style, plus): (u8, bool)) -> String {
    let body = match style {
        0 => format!("{value}"),
        1 => format!("{value:?}"),
        2 => format!("{value:e}"),
        _ => format!("{value:E}"),
    };
    if plus && !value.is_sign_negative() {
        format!("+{body}")
    } else {
        body
    }
}

fn filler_line((kind, text): &(u8, String)) -> String {
    match kind {
        0 => String::new(),
        1 => " \t ".to_owned(),
        2 => format!("  # {text}"),
        _ => format!("//{text}"),
    }
}

/// Writes the file; returns it with the 1-based line of each row.
fn write_layout(layout: &Layout) -> (Vec<u8>, Vec<usize>) {
    let delimiter = match layout.delimiter {
        0 => ",",
        1 => ";",
        2 => "\t",
        _ => " ",
    };
    let mut lines: Vec<String> = Vec::new();
    lines.extend(layout.leading.iter().map(filler_line));
    if let Some(style) = layout.header {
        lines.push(match style {
            0 => ["name", "x", "y", "z"].join(delimiter),
            1 => "Point X Y Z".to_owned(),
            2 => "Name;X [mm];Y [mm];Z [mm] # units".to_owned(),
            _ => "Tracker export".to_owned(),
        });
    }
    let mut row_lines = Vec::new();
    for row in &layout.rows {
        lines.extend(row.fillers.iter().map(filler_line));
        let mut fields = vec![row.name.clone()];
        for (value, format) in row.coords.iter().zip(row.formats) {
            fields.push(format_coordinate(*value, format));
        }
        let mut line = String::new();
        for (i, field) in fields.iter().enumerate() {
            if layout.delimiter == 3 {
                // Runs of spaces: leading blanks, then 1..=3 spaces between fields.
                let run = if i == 0 { row.pads[0] } else { row.pads[i] + 1 };
                line.push_str(&" ".repeat(run));
                line.push_str(field);
            } else {
                if i > 0 {
                    line.push_str(delimiter);
                }
                line.push_str(&" ".repeat(row.pads[2 * i]));
                line.push_str(field);
                line.push_str(&" ".repeat(row.pads[2 * i + 1]));
            }
        }
        let (kind, text) = &row.comment;
        match kind {
            0 => {}
            1 => line.push_str(&format!(" # {text}")),
            2 => line.push_str(&format!(" // {text}")),
            3 => line.push_str(&format!("\t# {text}")),
            _ if layout.delimiter == 3 => line.push_str(&format!(" #{text}")),
            _ => line.push_str(&format!("{delimiter}# {text}")),
        }
        lines.push(line);
        row_lines.push(lines.len());
    }
    lines.extend(layout.trailing.iter().map(filler_line));

    let ending = if layout.crlf { "\r\n" } else { "\n" };
    let mut text = String::new();
    if layout.bom {
        text.push('\u{feff}');
    }
    text.push_str(&lines.join(ending));
    if layout.final_newline {
        text.push_str(ending);
    }
    (text.into_bytes(), row_lines)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn written_points_parse_back_exactly(layout in layout()) {
        let (bytes, row_lines) = write_layout(&layout);
        let points = match parse_tracker("rt.csv", &bytes) {
            Ok(points) => points,
            Err(e) => {
                return Err(TestCaseError::fail(format!(
                    "{e}\nin {:?}", String::from_utf8_lossy(&bytes)
                )));
            }
        };
        prop_assert_eq!(points.len(), layout.rows.len());
        for ((point, row), line) in points.iter().zip(&layout.rows).zip(&row_lines) {
            prop_assert_eq!(&point.name, &row.name);
            let target = row.name.rsplit("::").next().filter(|t| !t.is_empty()).unwrap_or(&row.name);
            prop_assert_eq!(point.target.as_str(), target);
            let got = [point.position.x, point.position.y, point.position.z].map(f64::to_bits);
            prop_assert_eq!(got, row.coords.map(f64::to_bits));
            prop_assert_eq!(point.line, *line);
        }
    }
}
