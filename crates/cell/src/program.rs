//! Importing hole programs: CSV, CATIA Fastening neutral text and JSON, with
//! validation that names the file, the line and the problem.
//!
//! This module owns reading a hole list from a file into a [`Program`]
//! ([`read`], [`parse`], [`detect`]), checking every hole against the
//! fastener catalogue ([`FASTENERS`]), and writing a program back as CSV
//! ([`to_csv`]) or JSON ([`to_json`]). It does not own the hole types
//! ([`crate::hole`]) and does not judge whether a robot can reach a hole or
//! in which order holes are drilled: that is the planner's ([`crate::plan`]).
//!
//! # Errors
//!
//! Parsing does not stop at the first problem: every problem of the file is
//! collected (up to [`MAX_PROBLEMS`], then the rest are counted) and returned
//! as one [`ProgramError::Invalid`], whose message has one line per problem,
//! `FILE:LINE: problem` (`FILE: problem` for a problem of the whole file, such
//! as "no holes"). A program is returned only if the file has no problem at
//! all.
//!
//! # Checks (all formats)
//!
//! - the file is at most [`MAX_FILE_BYTES`] (32 MiB) of UTF-8 text;
//! - it has at least one hole;
//! - every id is non-empty, at most 64 characters, has no whitespace, control
//!   characters, commas or quotes, does not start with `#`, `*` or `!`, and is
//!   unique (a duplicate names both lines);
//! - every number is finite (no NaN, no infinity);
//! - the normal is a non-zero vector whose length is within `[0.99, 1.01]`;
//!   it is normalised (a vector within 1e-12 of unit length is kept as
//!   written, so that a written program reads back exactly);
//! - the fastener is a part number of [`FASTENERS`]; the diameter is within
//!   its hole range and the stack within its grip range (bounds inclusive);
//! - the side is 1 or 2.
//!
//! Fewer than three reference holes is not an error of the file (a program
//! may be referenced some other way); [`require_references`] makes it one.
//!
//! # CSV
//!
//! ```text
//! # Tandem hole program: a comment line
//! id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference
//! R1,0,-1100,150,1,0,0,4.1,NAS1097AD5,4,1,true
//! A01,-2.4996,-1000,99.9583,0.99875,0,0.049979,4.1,NAS1097AD5,4,1,false
//! ```
//!
//! - Lines end with `\n` or `\r\n`; a UTF-8 byte-order mark is skipped.
//! - Blank lines, and lines whose first non-blank character is `#`, are
//!   ignored anywhere in the file.
//! - The first other line is the header. It names the twelve columns
//!   `id, x, y, z, nx, ny, nz, diameter_mm, fastener, stack_mm, side,
//!   reference` (case-insensitive), each exactly once, in any order. A
//!   missing, repeated or unknown column is an error.
//! - Every following line is one hole with as many fields as the header.
//!   Fields are separated by commas and trimmed of surrounding blanks; there
//!   is no quoting.
//! - `x y z` (mm) is the hole position on the drilling side's skin surface,
//!   in the panel frame. `nx ny nz` is the surface normal pointing out of the
//!   drilling side, panel frame (see the normal check above).
//! - `diameter_mm` and `stack_mm` are the hole diameter and the stack
//!   thickness (mm); `fastener` is the part number.
//! - `side` is the robot whose side drills: `1` or `2`.
//! - `reference` is `true`/`false`, `yes`/`no` or `1`/`0` (case-insensitive):
//!   a reference (datum) hole is measured to reference the panel, not
//!   drilled.
//!
//! # CATIA Fastening neutral text
//!
//! This is our reading of the text table a CATIA V5 Fastening (FAS) export
//! writes; it follows the field names of that export, but no sample file was
//! available, so treat it as an assumption to be checked against a real
//! export:
//!
//! ```text
//! * CATIA Fastening export: a comment line
//! ID   DIAMETER LOCX     LOCY  LOCZ    WX       WY WZ       MATERIAL   PROCESS     STACK_THICKNESS SIDE REFERENCE
//! R1   4.1      0        -1100 150     1        0  0        NAS1097AD5 REFERENCE   4               1    TRUE
//! A01  4.1      -2.4996  -1000 99.9583 0.99875  0  0.049979 NAS1097AD5 DRILL_RIVET 4               1    FALSE
//! ```
//!
//! - Fields are separated by runs of spaces and/or tabs (so no field may
//!   contain a blank). Blank lines, and lines whose first non-blank character
//!   is `*` or `!`, are comments.
//! - The first other line is the header; column names are case-insensitive
//!   and may come in any order, each at most once:
//!   - `ID` (required): the hole id;
//!   - `DIAMETER` (required): hole diameter, mm;
//!   - `LOCX LOCY LOCZ` (required): position, mm, panel frame;
//!   - `WX WY WZ` (required): the fastener axis, read as the surface normal
//!     out of the drilling side, panel frame;
//!   - `MATERIAL` or `FASTENER` (exactly one of them, required): the fastener
//!     part number;
//!   - `STACK_THICKNESS` (required): stack thickness, mm;
//!   - `PROCESS` (optional): the process name; read and not stored (a
//!     [`Hole`] has no field for it);
//!   - `SIDE` (optional, default 1): the drilling robot, 1 or 2;
//!   - `REFERENCE` (optional, default false): as the CSV `reference`.
//!
//!   Any other column is an error (nothing is dropped silently).
//! - Lengths are taken as millimetres; the export's unit is not read.
//!
//! # JSON
//!
//! ```text
//! {"holes": [
//!   {"id": "R1", "x": 0, "y": -1100, "z": 150, "nx": 1, "ny": 0, "nz": 0,
//!    "diameter_mm": 4.1, "fastener": "NAS1097AD5", "stack_mm": 4,
//!    "side": 1, "reference": true}
//! ]}
//! ```
//!
//! One object with the single key `holes`, an array of hole objects with
//! exactly the twelve CSV fields (all required, no others); `side` is an
//! integer and `reference` a boolean. Syntax and type errors are reported
//! at their line (and column); the checks above at the line where the hole's
//! object starts.
//!
//! # Example
//!
//! ```
//! use cell::program::{parse, to_csv, Format};
//!
//! let text = "id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference\n\
//!             H1,0,0,0,1,0,0,4.1,NAS1097AD5,4,1,no\n";
//! let program = parse("holes.csv", text, Format::Csv)?;
//! assert_eq!(program.holes.len(), 1);
//! assert_eq!(parse("again.csv", &to_csv(&program), Format::Csv)?.holes, program.holes);
//! # Ok::<(), cell::program::ProgramError>(())
//! ```

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use geom::{Point3, Vector3};
use nalgebra::Unit;
use serde::{Deserialize, Serialize};

use crate::hole::{FASTENERS, Hole, Program, RobotId, fastener};

/// The largest program file accepted (32 MiB).
pub const MAX_FILE_BYTES: usize = 32 * 1024 * 1024;

/// The most problems an [`ProgramError::Invalid`] lists; further ones are
/// only counted.
pub const MAX_PROBLEMS: usize = 50;

/// The longest hole id accepted (characters).
pub const MAX_ID_CHARS: usize = 64;

/// A hole program file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// Comma-separated values with a header line (see the module doc).
    Csv,
    /// CATIA Fastening neutral text export (see the module doc).
    Catia,
    /// JSON `{"holes": [...]}` (see the module doc).
    Json,
}

/// One problem of a program file, displayed `FILE:LINE: message`.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub struct Problem {
    /// The file (as given to [`parse`] or the path given to [`read`]).
    pub file: String,
    /// The 1-based line, or `None` for a problem of the whole file.
    pub line: Option<usize>,
    /// What is wrong (one line).
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}: {}", self.file, line, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

/// Why a program could not be imported.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProgramError {
    /// The file could not be read, or has more than [`MAX_FILE_BYTES`]
    /// (at most that many bytes and one more are read).
    #[error(transparent)]
    Read(#[from] fileio::ReadError),
    /// The text given to [`parse`] is larger than [`MAX_FILE_BYTES`].
    #[error("{file}: file too large ({bytes} bytes, the limit is {MAX_FILE_BYTES} bytes = 32 MiB)")]
    TooLarge {
        /// The file.
        file: String,
        /// Its size in bytes.
        bytes: u64,
    },
    /// The file has problems; every one found is listed (one per line).
    #[error("{}", list_problems(problems, *more, file))]
    Invalid {
        /// The file.
        file: String,
        /// The problems, in file order (at most [`MAX_PROBLEMS`]).
        problems: Vec<Problem>,
        /// How many further problems were found and not listed.
        more: usize,
    },
    /// The program has fewer reference holes than required
    /// ([`require_references`]).
    #[error("{file}: {found} reference hole(s), at least {required} required")]
    TooFewReferences {
        /// The program's source.
        file: String,
        /// Reference holes in the program.
        found: usize,
        /// Reference holes required.
        required: usize,
    },
}

fn list_problems(problems: &[Problem], more: usize, file: &str) -> String {
    let mut lines: Vec<String> = problems.iter().map(ToString::to_string).collect();
    if more > 0 {
        lines.push(format!("{file}: {more} more problem(s) not listed"));
    }
    if lines.is_empty() {
        lines.push(format!("{file}: invalid program"));
    }
    lines.join("\n")
}

/// Guesses the format of a file: by extension (`.csv`, `.json`, `.catia`,
/// `.catia.txt`, case-insensitive), else by content: the first line that is
/// neither blank nor a comment (`#`, `*`, `!`) starting with `{` or `[` is
/// JSON, containing a comma is CSV, anything else CATIA text.
pub fn detect(path: &Path, text: &str) -> Format {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if name.ends_with(".csv") {
        return Format::Csv;
    }
    if name.ends_with(".json") {
        return Format::Json;
    }
    if name.ends_with(".catia") || name.ends_with(".catia.txt") {
        return Format::Catia;
    }
    let first = strip_bom(text)
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with(['#', '*', '!']));
    match first {
        Some(l) if l.starts_with(['{', '[']) => Format::Json,
        Some(l) if l.contains(',') => Format::Csv,
        _ => Format::Catia,
    }
}

/// The largest coordinate a hole may have (mm): a kilometre-scale value is
/// a unit or export error, not a panel.
pub const MAX_COORDINATE_MM: f64 = 100_000.0;

/// Reads and parses a program file, detecting its format ([`detect`]).
/// `source` of the program is the path as displayed.
pub fn read(path: &Path) -> Result<Program, ProgramError> {
    let file = path.display().to_string();
    let limit = fileio::Limit::new("hole program", MAX_FILE_BYTES as u64);
    let text = match fileio::read_text(path, limit) {
        Ok(text) => text,
        Err(fileio::ReadError {
            problem: fileio::ReadProblem::NotUtf8 { line, byte },
            ..
        }) => {
            let mut c = Collector::new(&file);
            c.push(Some(line), format!("not UTF-8 text (byte {byte})"));
            return Err(c.into_error());
        }
        Err(e) => return Err(e.into()),
    };
    let format = detect(path, &text);
    parse(&file, &text, format)
}

/// Parses the text of a program file in the given format and checks every
/// hole (see the module doc). `file` names the file in messages and becomes
/// the program's `source`.
pub fn parse(file: &str, text: &str, format: Format) -> Result<Program, ProgramError> {
    if text.len() > MAX_FILE_BYTES {
        return Err(ProgramError::TooLarge {
            file: file.to_string(),
            bytes: text.len() as u64,
        });
    }
    let text = strip_bom(text);
    // Classic Mac line endings (CR alone): read as lines, not as one.
    let cr_only;
    let text = if text.contains('\r') && !text.contains('\n') {
        cr_only = text.replace('\r', "\n");
        cr_only.as_str()
    } else {
        text
    };
    let mut b = Builder {
        c: Collector::new(file),
        seen: HashMap::new(),
        holes: Vec::new(),
        rows: 0,
    };
    match format {
        Format::Csv => parse_table(text, &CSV, &mut b),
        Format::Catia => parse_table(text, &CATIA, &mut b),
        Format::Json => parse_json(text, &mut b),
    }
    if b.rows == 0 && b.c.is_empty() {
        b.c.push(None, "no holes");
    }
    if !b.c.is_empty() {
        return Err(b.c.into_error());
    }
    Ok(Program {
        source: file.to_string(),
        holes: b.holes,
    })
}

/// Collects the holes of a file in order, and its problems.
struct Builder {
    c: Collector,
    /// Id -> line of its first hole.
    seen: HashMap<String, usize>,
    holes: Vec<Hole>,
    /// Hole rows met, good or bad.
    rows: usize,
}

impl Builder {
    /// Checks a hole as read and keeps it if it has no problem.
    fn add(&mut self, raw: Raw) {
        if raw.id.is_empty() {
            // Reported by the checks; an empty id duplicates nothing.
        } else if let Some(&first) = self.seen.get(&raw.id) {
            self.c.push(
                Some(raw.line),
                format!("duplicate id {:?} (first on line {first})", raw.id),
            );
        } else {
            self.seen.insert(raw.id.clone(), raw.line);
        }
        if let Some(h) = check(&raw, &mut self.c) {
            self.holes.push(h);
        }
    }
}

/// Fails unless the program has at least `n` reference holes.
pub fn require_references(program: &Program, n: usize) -> Result<(), ProgramError> {
    let found = program.reference_holes().count();
    if found < n {
        return Err(ProgramError::TooFewReferences {
            file: program.source.clone(),
            found,
            required: n,
        });
    }
    Ok(())
}

/// Writes a program as CSV (header, then one line per hole, floats printed
/// shortest-exact with `{}`), so that [`parse`] of the result gives back the
/// same holes, bit for bit, for any program [`parse`] accepts.
pub fn to_csv(program: &Program) -> String {
    let mut out = String::from("id,x,y,z,nx,ny,nz,diameter_mm,fastener,stack_mm,side,reference\n");
    for h in &program.holes {
        let (p, n) = (&h.position, h.normal.as_ref());
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            h.id,
            p.x,
            p.y,
            p.z,
            n.x,
            n.y,
            n.z,
            h.diameter_mm,
            h.fastener,
            h.stack_mm,
            h.side.number(),
            h.reference
        ));
    }
    out
}

/// Writes a program as JSON in the format [`parse`] reads (pretty-printed,
/// floats exact), so that it reads back to the same holes.
pub fn to_json(program: &Program) -> String {
    let doc = JsonProgram {
        holes: program
            .holes
            .iter()
            .map(|h| JsonHole {
                id: h.id.clone(),
                x: h.position.x,
                y: h.position.y,
                z: h.position.z,
                nx: h.normal.x,
                ny: h.normal.y,
                nz: h.normal.z,
                diameter_mm: h.diameter_mm,
                fastener: h.fastener.clone(),
                stack_mm: h.stack_mm,
                side: i64::from(h.side.number()),
                reference: h.reference,
            })
            .collect(),
    };
    // Serialising plain structs of strings, numbers and booleans cannot fail
    // (a non-finite float becomes `null`); fall back to an empty document.
    let mut s =
        serde_json::to_string_pretty(&doc).unwrap_or_else(|_| String::from("{\"holes\": []}"));
    s.push('\n');
    s
}

// ---------------------------------------------------------------------------
// Collection of problems

struct Collector {
    file: String,
    problems: Vec<Problem>,
    more: usize,
}

impl Collector {
    fn new(file: &str) -> Self {
        Collector {
            file: file.to_string(),
            problems: Vec::new(),
            more: 0,
        }
    }

    fn push(&mut self, line: Option<usize>, message: impl Into<String>) {
        if self.problems.len() >= MAX_PROBLEMS {
            self.more += 1;
            return;
        }
        let message: String = message.into();
        // One line per problem, whatever the input held.
        let message = message.replace(['\n', '\r'], " ");
        self.problems.push(Problem {
            file: self.file.clone(),
            line,
            message,
        });
    }

    fn is_empty(&self) -> bool {
        self.problems.is_empty() && self.more == 0
    }

    fn into_error(self) -> ProgramError {
        ProgramError::Invalid {
            file: self.file,
            problems: self.problems,
            more: self.more,
        }
    }
}

fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

// ---------------------------------------------------------------------------
// The common hole record and its checks

/// A hole as read, before the checks.
struct Raw {
    line: usize,
    id: String,
    p: [f64; 3],
    n: [f64; 3],
    diameter_mm: f64,
    fastener: String,
    stack_mm: f64,
    side: i64,
    reference: bool,
}

fn id_problem(id: &str) -> Option<String> {
    if id.is_empty() {
        return Some("empty id".into());
    }
    if id.chars().count() > MAX_ID_CHARS {
        return Some(format!("id longer than {MAX_ID_CHARS} characters"));
    }
    if let Some(ch) = id
        .chars()
        .find(|ch| ch.is_whitespace() || ch.is_control() || matches!(ch, ',' | '"' | '\''))
    {
        return Some(format!("id {id:?} contains {ch:?}"));
    }
    if id.starts_with(['#', '*', '!']) {
        return Some(format!("id {id:?} starts with a comment character"));
    }
    None
}

fn check(raw: &Raw, c: &mut Collector) -> Option<Hole> {
    let line = Some(raw.line);
    let mut ok = true;
    if let Some(p) = id_problem(&raw.id) {
        c.push(line, p);
        ok = false;
    }
    let numbers = [
        ("x", raw.p[0]),
        ("y", raw.p[1]),
        ("z", raw.p[2]),
        ("nx", raw.n[0]),
        ("ny", raw.n[1]),
        ("nz", raw.n[2]),
        ("diameter", raw.diameter_mm),
        ("stack", raw.stack_mm),
    ];
    for (name, v) in numbers {
        if !v.is_finite() {
            c.push(line, format!("{name} is not finite ({v})"));
            ok = false;
        }
    }
    for (name, v) in numbers.iter().take(3) {
        if v.is_finite() && v.abs() > MAX_COORDINATE_MM {
            c.push(
                line,
                format!(
                    "{name} = {v:e} mm is outside +-{MAX_COORDINATE_MM} mm (no panel is that large)"
                ),
            );
            ok = false;
        }
    }
    let n = Vector3::new(raw.n[0], raw.n[1], raw.n[2]);
    let mut normal = None;
    if n.iter().all(|v| v.is_finite()) {
        let len = n.norm();
        if len == 0.0 {
            c.push(line, "zero normal");
            ok = false;
        } else if !(0.99..=1.01).contains(&len) {
            c.push(
                line,
                format!("non-unit normal (length {len}, must be within 0.99..1.01)"),
            );
            ok = false;
        } else if (len - 1.0).abs() <= 1e-12 {
            normal = Some(Unit::new_unchecked(n));
        } else {
            normal = Some(Unit::new_normalize(n));
        }
    }
    match fastener(&raw.fastener) {
        None => {
            let known: Vec<&str> = FASTENERS.iter().map(|f| f.part).collect();
            c.push(
                line,
                format!(
                    "unknown fastener {:?} (known: {})",
                    raw.fastener,
                    known.join(", ")
                ),
            );
            ok = false;
        }
        Some(f) => {
            let d = raw.diameter_mm;
            if d.is_finite() && !(f.hole_min_mm..=f.hole_max_mm).contains(&d) {
                c.push(
                    line,
                    format!(
                        "diameter {d} mm outside the {} hole range {}..{} mm",
                        f.part, f.hole_min_mm, f.hole_max_mm
                    ),
                );
                ok = false;
            }
            let s = raw.stack_mm;
            if s.is_finite() && !(f.grip_min_mm..=f.grip_max_mm).contains(&s) {
                c.push(
                    line,
                    format!(
                        "stack {s} mm outside the {} grip range {}..{} mm",
                        f.part, f.grip_min_mm, f.grip_max_mm
                    ),
                );
                ok = false;
            }
        }
    }
    let side = u8::try_from(raw.side).ok().and_then(RobotId::from_number);
    if side.is_none() {
        c.push(line, format!("side {} is not 1 or 2", raw.side));
        ok = false;
    }
    let normal = normal?;
    let side = side?;
    if !ok {
        return None;
    }
    Some(Hole {
        id: raw.id.clone(),
        position: Point3::new(raw.p[0], raw.p[1], raw.p[2]),
        normal,
        diameter_mm: raw.diameter_mm,
        fastener: raw.fastener.clone(),
        stack_mm: raw.stack_mm,
        side,
        reference: raw.reference,
    })
}

// ---------------------------------------------------------------------------
// CSV and CATIA text: tables with a header line

/// What a table column holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Field {
    Id,
    X,
    Y,
    Z,
    Nx,
    Ny,
    Nz,
    Diameter,
    Fastener,
    Stack,
    Side,
    Reference,
    /// Read and not stored.
    Ignored,
}

/// How one table format is spelt.
struct Dialect {
    /// Comment line prefixes (after leading blanks).
    comments: &'static [char],
    /// Comma-separated (else blank-separated).
    commas: bool,
    /// Column names (upper case) and what they hold; several names may map to
    /// the same field (aliases).
    columns: &'static [(&'static str, Field)],
    /// Fields that must be present.
    required: &'static [Field],
}

const CSV: Dialect = Dialect {
    comments: &['#'],
    commas: true,
    columns: &[
        ("ID", Field::Id),
        ("X", Field::X),
        ("Y", Field::Y),
        ("Z", Field::Z),
        ("NX", Field::Nx),
        ("NY", Field::Ny),
        ("NZ", Field::Nz),
        ("DIAMETER_MM", Field::Diameter),
        ("FASTENER", Field::Fastener),
        ("STACK_MM", Field::Stack),
        ("SIDE", Field::Side),
        ("REFERENCE", Field::Reference),
    ],
    required: &[
        Field::Id,
        Field::X,
        Field::Y,
        Field::Z,
        Field::Nx,
        Field::Ny,
        Field::Nz,
        Field::Diameter,
        Field::Fastener,
        Field::Stack,
        Field::Side,
        Field::Reference,
    ],
};

const CATIA: Dialect = Dialect {
    comments: &['*', '!'],
    commas: false,
    columns: &[
        ("ID", Field::Id),
        ("DIAMETER", Field::Diameter),
        ("LOCX", Field::X),
        ("LOCY", Field::Y),
        ("LOCZ", Field::Z),
        ("WX", Field::Nx),
        ("WY", Field::Ny),
        ("WZ", Field::Nz),
        ("MATERIAL", Field::Fastener),
        ("FASTENER", Field::Fastener),
        ("PROCESS", Field::Ignored),
        ("STACK_THICKNESS", Field::Stack),
        ("SIDE", Field::Side),
        ("REFERENCE", Field::Reference),
    ],
    required: &[
        Field::Id,
        Field::X,
        Field::Y,
        Field::Z,
        Field::Nx,
        Field::Ny,
        Field::Nz,
        Field::Diameter,
        Field::Fastener,
        Field::Stack,
    ],
};

impl Dialect {
    fn split<'a>(&self, line: &'a str) -> Vec<&'a str> {
        if self.commas {
            line.split(',').map(str::trim).collect()
        } else {
            line.split_whitespace().collect()
        }
    }

    fn names_of(&self, field: Field) -> String {
        let names: Vec<String> = self
            .columns
            .iter()
            .filter(|(_, f)| *f == field)
            .map(|(n, _)| {
                if self.commas {
                    n.to_ascii_lowercase()
                } else {
                    (*n).to_string()
                }
            })
            .collect();
        names.join(" or ")
    }
}

/// Parses a header-and-rows table; problems go to `c`, rows with a problem
/// of their own fields are left out.
fn parse_table(text: &str, d: &Dialect, b: &mut Builder) {
    let c = &mut b.c;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| {
            let t = l.trim();
            !t.is_empty() && !t.starts_with(d.comments)
        });
    let Some((header_line, header)) = lines.next() else {
        c.push(None, "no header line and no holes");
        return;
    };
    // Column index -> (name as written, field).
    let mut cols: Vec<(String, Field)> = Vec::new();
    let mut header_ok = true;
    let mut present: HashMap<Field, String> = HashMap::new();
    for name in d.split(header) {
        let upper = name.to_ascii_uppercase();
        match d.columns.iter().find(|(n, _)| *n == upper) {
            None => {
                c.push(Some(header_line), format!("unknown column {name:?}"));
                header_ok = false;
            }
            Some(&(_, field)) => {
                if let Some(prev) = present.get(&field) {
                    c.push(
                        Some(header_line),
                        format!("column {name:?} repeats {prev:?}"),
                    );
                    header_ok = false;
                } else if field != Field::Ignored {
                    present.insert(field, name.to_string());
                }
                cols.push((name.to_string(), field));
            }
        }
    }
    for &field in d.required {
        if !present.contains_key(&field) {
            c.push(
                Some(header_line),
                format!("missing column {}", d.names_of(field)),
            );
            header_ok = false;
        }
    }
    if !header_ok {
        return;
    }
    for (line, text) in lines {
        b.rows += 1;
        let values = d.split(text);
        if values.len() != cols.len() {
            b.c.push(
                Some(line),
                format!(
                    "{} fields, the header (line {header_line}) has {}",
                    values.len(),
                    cols.len()
                ),
            );
            continue;
        }
        if let Some(raw) = raw_from_row(line, &cols, &values, &mut b.c) {
            b.add(raw);
        }
    }
}

fn raw_from_row(
    line: usize,
    cols: &[(String, Field)],
    values: &[&str],
    c: &mut Collector,
) -> Option<Raw> {
    let mut raw = Raw {
        line,
        id: String::new(),
        p: [0.0; 3],
        n: [0.0; 3],
        diameter_mm: 0.0,
        fastener: String::new(),
        stack_mm: 0.0,
        side: 1,
        reference: false,
    };
    let mut ok = true;
    for ((name, field), &value) in cols.iter().zip(values) {
        let mut number = |slot: &mut f64| match value.parse::<f64>() {
            Ok(v) => *slot = v,
            Err(_) => {
                c.push(Some(line), format!("{name}: {value:?} is not a number"));
                ok = false;
            }
        };
        match field {
            Field::Id => raw.id = value.to_string(),
            Field::X => number(&mut raw.p[0]),
            Field::Y => number(&mut raw.p[1]),
            Field::Z => number(&mut raw.p[2]),
            Field::Nx => number(&mut raw.n[0]),
            Field::Ny => number(&mut raw.n[1]),
            Field::Nz => number(&mut raw.n[2]),
            Field::Diameter => number(&mut raw.diameter_mm),
            Field::Stack => number(&mut raw.stack_mm),
            Field::Fastener => raw.fastener = value.to_string(),
            Field::Side => match value.parse::<i64>() {
                Ok(s) => raw.side = s,
                Err(_) => {
                    c.push(Some(line), format!("{name}: {value:?} is not 1 or 2"));
                    ok = false;
                }
            },
            Field::Reference => match value.to_ascii_lowercase().as_str() {
                "true" | "yes" | "1" => raw.reference = true,
                "false" | "no" | "0" => raw.reference = false,
                _ => {
                    c.push(
                        Some(line),
                        format!("{name}: {value:?} is not true/false/yes/no/1/0"),
                    );
                    ok = false;
                }
            },
            Field::Ignored => {}
        }
    }
    ok.then_some(raw)
}

// ---------------------------------------------------------------------------
// JSON

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonProgram {
    holes: Vec<JsonHole>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonHole {
    id: String,
    x: f64,
    y: f64,
    z: f64,
    nx: f64,
    ny: f64,
    nz: f64,
    diameter_mm: f64,
    fastener: String,
    stack_mm: f64,
    side: i64,
    reference: bool,
}

fn parse_json(text: &str, b: &mut Builder) {
    let doc: JsonProgram = match serde_json::from_str(text) {
        Ok(doc) => doc,
        Err(e) => {
            let (line, column) = (e.line(), e.column());
            let full = e.to_string();
            let suffix = format!(" at line {line} column {column}");
            let msg = full.strip_suffix(&suffix).unwrap_or(&full);
            b.c.push(Some(line.max(1)), format!("{msg} (column {column})"));
            b.rows += 1;
            return;
        }
    };
    let starts = json_hole_lines(text);
    // serde also reads a struct from an array of its fields; the format is
    // objects with named fields only.
    if !text.trim_start().starts_with('{') || starts.len() != doc.holes.len() {
        b.c.push(
            Some(1),
            "expected {\"holes\": [...]} with every hole an object of named fields",
        );
        b.rows += 1;
        return;
    }
    for (i, h) in doc.holes.into_iter().enumerate() {
        b.rows += 1;
        b.add(Raw {
            line: starts.get(i).copied().unwrap_or(1),
            id: h.id,
            p: [h.x, h.y, h.z],
            n: [h.nx, h.ny, h.nz],
            diameter_mm: h.diameter_mm,
            fastener: h.fastener,
            stack_mm: h.stack_mm,
            side: h.side,
            reference: h.reference,
        });
    }
}

/// The 1-based lines where the objects of the top-level `holes` array start,
/// in order. The text is known to be valid JSON (serde has read it).
fn json_hole_lines(text: &str) -> Vec<usize> {
    let mut starts = Vec::new();
    let mut line = 1;
    let mut stack: Vec<u8> = Vec::new();
    let mut in_string = false;
    let mut escaped = false;
    let mut string_start = 0;
    let mut last_string: &str = "";
    let mut key: &str = "";
    let mut in_holes = false;
    for (i, b) in text.bytes().enumerate() {
        if b == b'\n' {
            line += 1;
        }
        if in_string {
            if escaped {
                escaped = false;
            } else if b == b'\\' {
                escaped = true;
            } else if b == b'"' {
                in_string = false;
                last_string = text.get(string_start..i).unwrap_or("");
            }
            continue;
        }
        match b {
            b'"' => {
                in_string = true;
                string_start = i + 1;
            }
            b':' if stack.len() == 1 => key = last_string,
            b'[' => {
                if stack.len() == 1 && key == "holes" {
                    in_holes = true;
                }
                stack.push(b);
            }
            b'{' => {
                if in_holes && stack.len() == 2 {
                    starts.push(line);
                }
                stack.push(b);
            }
            b']' | b'}' => {
                stack.pop();
                if stack.len() == 1 {
                    in_holes = false;
                }
            }
            _ => {}
        }
    }
    starts
}
