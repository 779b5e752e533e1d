//! Runs the checker on every KRL module shipped in `robot/kuka/` (each
//! `.src` with its `.dat` of the same name; a `.dat` without a `.src` alone)
//! and fails with the checker's findings.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

mod common;

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robot/kuka");

/// The `.src` and `.dat` files of `dir`, by module name (lower case).
fn modules(dir: &Path) -> BTreeMap<String, (Option<PathBuf>, Option<PathBuf>)> {
    let mut out: BTreeMap<String, (Option<PathBuf>, Option<PathBuf>)> = BTreeMap::new();
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("a directory entry").path();
        let (Some(stem), Some(ext)) = (path.file_stem(), path.extension()) else {
            continue;
        };
        let stem = stem.to_string_lossy().to_lowercase();
        match ext.to_string_lossy().to_lowercase().as_str() {
            "src" => out.entry(stem).or_default().0 = Some(path),
            "dat" => out.entry(stem).or_default().1 = Some(path),
            _ => {}
        }
    }
    out
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn name(path: &Path) -> String {
    format!(
        "robot/kuka/{}",
        path.file_name().unwrap_or_default().to_string_lossy()
    )
}

#[test]
fn every_shipped_krl_module_passes_the_checker() {
    let modules = modules(Path::new(DIR));
    assert!(
        modules.contains_key("tandem_cell"),
        "robot/kuka/tandem_cell.src is the program the cell ships"
    );
    let mut findings = Vec::new();
    for (stem, (src, dat)) in &modules {
        let dat_text = dat.as_ref().map(|p| (name(p), read(p)));
        let dat_ref = dat_text.as_ref().map(|(n, t)| (n.as_str(), t.as_str()));
        match src {
            Some(src) => {
                findings.extend(krl::check_program(&name(src), &read(src), dat_ref));
            }
            None => {
                // A data module alone: only its syntax and declarations.
                let (n, t) = dat_ref.unwrap_or_else(|| panic!("{stem}: neither .src nor .dat"));
                if let Err(e) = krl::parse_dat(t) {
                    findings.push(krl::Diagnostic {
                        file: n.to_string(),
                        span: e.span,
                        rule: krl::Rule::Syntax,
                        message: format!("expected {}, found {}", e.expected, e.found),
                    });
                }
            }
        }
    }
    let text: Vec<String> = findings.iter().map(ToString::to_string).collect();
    assert!(
        findings.is_empty(),
        "the KRL checker finds {} problem(s):\n{}",
        findings.len(),
        text.join("\n")
    );
}

#[test]
fn the_shipped_program_prints_back_to_the_same_tree() {
    for (src, dat) in modules(Path::new(DIR)).into_values() {
        if let Some(src) = src {
            let parsed = krl::parse_src(&read(&src)).expect("the program parses");
            let printed = krl::print::module(&parsed.module);
            let again = krl::parse_src(&printed).expect("the printed program parses");
            assert_eq!(
                common::without_spans(&format!("{:?}", again.module)),
                common::without_spans(&format!("{:?}", parsed.module)),
                "{}",
                src.display()
            );
        }
        if let Some(dat) = dat {
            let parsed = krl::parse_dat(&read(&dat)).expect("the data file parses");
            let printed = krl::print::data_file(&parsed);
            let again = krl::parse_dat(&printed).expect("the printed data file parses");
            assert_eq!(
                common::without_spans(&format!("{again:?}")),
                common::without_spans(&format!("{parsed:?}")),
                "{}",
                dat.display()
            );
        }
    }
}

/// The checker sees faults in the shipped program: a function result dropped,
/// a declaration removed, an OUT argument that is not a variable.
#[test]
fn faults_put_into_the_shipped_program_are_found() {
    let src_path = Path::new(DIR).join("tandem_cell.src");
    let dat_path = Path::new(DIR).join("tandem_cell.dat");
    let src = read(&src_path);
    let dat = read(&dat_path);
    let line_of = |needle: &str| {
        src.lines()
            .position(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("tandem_cell.src has no {needle}"))
            + 1
    };
    let cases = [
        (
            "B_OK=StrClear(KIND[])",
            "StrClear(KIND[])",
            krl::Rule::ResultUnused,
        ),
        ("DECL FRAME POSE", ";", krl::Rule::Undeclared),
        ("DECL BOOL PC_END", ";", krl::Rule::Undeclared),
        (
            "RET=RSI_CREATE(\"TandemRsi\",RSI_CONT,TRUE)",
            "RET=RSI_CREATE(\"TandemRsi\",1,TRUE)",
            krl::Rule::OutArgNotVariable,
        ),
        (
            "INTERRUPT ON 21",
            "INTERRUPT ON 22",
            krl::Rule::InterruptUndeclared,
        ),
    ];
    for (from, to, rule) in cases {
        let line = line_of(from);
        let broken = src.replacen(from, to, 1);
        let found = krl::check_program("tandem_cell.src", &broken, Some(("tandem_cell.dat", &dat)));
        assert!(
            found
                .iter()
                .any(|d| d.rule == rule && (rule == krl::Rule::Undeclared || d.span.line == line)),
            "{from} -> {to}: expected [{rule}] at line {line}, found {found:#?}"
        );
    }
    // And in the data file: a global removed.
    let broken = dat.replacen("DECL BOOL RAIL_COUPLED=FALSE", "", 1);
    let found = krl::check_program("tandem_cell.src", &src, Some(("tandem_cell.dat", &broken)));
    assert!(
        found
            .iter()
            .any(|d| d.rule == krl::Rule::Undeclared && d.message.contains("RAIL_COUPLED")),
        "{found:#?}"
    );
}
