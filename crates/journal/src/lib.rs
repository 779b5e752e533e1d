//! The hole journal: a sequential, durable record of each hole's production
//! (AS9100-style traceability), kept in SQLite.
//!
//! # Protocol
//!
//! Every step is recorded *before* it is commanded: the caller calls
//! [`Journal::begin_step`], and only when that returns `Ok` commands the
//! robots; then it calls [`Journal::finish_step`] (with what was measured) or
//! [`Journal::fail_step`]. After a crash, [`Journal::recover`] therefore knows
//! every step that may have been under way: a hole whose drill step had begun
//! is never drilled again automatically, it becomes `needs_inspection`.
//!
//! # Durability
//!
//! The database is in WAL mode with `synchronous=FULL`. With WAL,
//! `synchronous=NORMAL` keeps the file consistent but may lose the last
//! committed transactions on a power cut (the WAL is only synced at
//! checkpoints). A lost `begin_step` of the drill step would let the cell
//! drill the same hole twice after restart, so every commit must be on stable
//! storage before `begin_step` returns: `FULL` syncs the WAL on every commit.
//! Every mutation is one `BEGIN IMMEDIATE` transaction, so nothing is ever
//! half written.
//!
//! # Schema (version [`SCHEMA_VERSION`], in `PRAGMA user_version`)
//!
//! - `holes`: one row per planned hole, its state (`planned`, `in_progress`,
//!   `done`, `needs_inspection`, `skipped`, `scrapped`), its plan (seq,
//!   master, rail positions, fastener, stack), the last measured value of
//!   each quantity and the operator's last disposition;
//! - `steps`: the sequential log, one row per step phase (`begun`, `done`,
//!   `failed`) with a UTC timestamp and a JSON detail;
//! - `meta`: key/value text (program source, plan, calibration file hash,
//!   seed, ...). Keys starting with `journal.` are the journal's own;
//! - `events` (version 2): the cell's event log, one row per operator
//!   command (accepted or refused) with a UTC timestamp and a JSON detail.
//!
//! Version 3 adds the pressure-foot change as a step (`foot_change`, on the
//! hole it comes before, as referencing is) and the holes' `truth_*`
//! columns: where the twin's truth says both tools were while the master
//! drilled (position and axis of each tool on its side, and the two tools'
//! coaxiality). A real cell leaves them empty.
//!
//! Version 4 seals the journal: every commit is recorded in a side file,
//! `journal.sqlite.seal`, and opening refuses a journal whose history is
//! incomplete (a copy without its `-wal` file, a WAL cut short or damaged),
//! altered or damaged, naming the file (the [`seal`] module, and
//! [`JournalError::Incomplete`], [`JournalError::Tampered`],
//! [`JournalError::Unsealed`], [`JournalError::Damaged`]). A refused journal
//! is left as it was found. Readers check the seal too.
//!
//! Version 5 adds the operator's disposition of a `needs_inspection` hole
//! ([`Journal::dispose`]: accept, redo or scrap, with who, when and why, in
//! the hole's `disposition*` columns and as an event of kind
//! `disposition`), the state `scrapped`, and `redo_after_step`, where a
//! redone hole's new attempt starts in its step log.
//!
//! A journal written by a newer schema version is refused; an empty file is
//! initialised (unless a seal of a journal with history lies next to it);
//! a version 1 to 4 journal is upgraded in place, in one transaction
//! (version 2 adds `events`; version 3 adds the `truth_*` columns and
//! rebuilds `steps` with the new step allowed; version 4 seals it, taking
//! its rows as they are: an older journal has nothing to check them
//! against; version 5 rebuilds `holes` with its rows, a version 4 journal
//! checked against its seal first and sealed again after). A reader reads
//! an older journal as it is (a version 4 one checked against its seal, the
//! ones before unverified).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

pub use cellid::RobotId;
use rusqlite::types::{Value as SqlValue, ValueRef};
use rusqlite::{
    Connection, OpenFlags, OptionalExtension, Row, Transaction, TransactionBehavior, params,
};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

pub mod seal;
pub use seal::seal_path;
use seal::{RowKey, SealFile, SealState};

/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: i64 = 5;

/// The first schema version that is sealed (readers check the seal of it
/// and later ones).
const SEALED_SINCE: i64 = 4;

/// The check of the file's structure at every opening of a sealed journal.
const OPEN_CHECK: &str = "PRAGMA integrity_check";

/// The `meta` key under which the journal keeps the plan it was given.
const PLAN_KEY: &str = "journal.plan";
/// Prefix of the `meta` keys reserved for the journal.
const RESERVED_PREFIX: &str = "journal.";

/// SQLite timestamp: ISO 8601 UTC with milliseconds.
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ','now')";

const SCHEMA: &str = "
CREATE TABLE holes (
    id TEXT PRIMARY KEY NOT NULL,
    seq INTEGER NOT NULL UNIQUE,
    state TEXT NOT NULL DEFAULT 'planned'
        CHECK (state IN ('planned','in_progress','done','needs_inspection','skipped')),
    master INTEGER NOT NULL CHECK (master IN (1, 2)),
    e1_robot1_mm REAL,
    e1_robot2_mm REAL,
    corrected_x REAL,
    corrected_y REAL,
    corrected_z REAL,
    normal_x REAL,
    normal_y REAL,
    normal_z REAL,
    normal_deviation_deg REAL,
    clamp_force_robot1_n REAL,
    clamp_force_robot2_n REAL,
    stack_mm REAL,
    drill_depth_mm REAL,
    countersink_depth_mm REAL,
    fastener TEXT,
    rivet_energy_j REAL,
    result TEXT,
    drill_count INTEGER NOT NULL DEFAULT 0 CHECK (drill_count >= 0),
    started_at TEXT,
    finished_at TEXT,
    tool_serial TEXT,
    head_serial TEXT
);
CREATE TABLE steps (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    hole_id TEXT NOT NULL REFERENCES holes(id),
    step TEXT NOT NULL CHECK (step IN
        ('approach','reference','normal','clamp','drill','countersink','insert','rivet','unclamp')),
    phase TEXT NOT NULL CHECK (phase IN ('begun','done','failed')),
    at TEXT NOT NULL,
    detail TEXT CHECK (detail IS NULL OR json_valid(detail))
);
CREATE INDEX steps_hole ON steps(hole_id, id);
CREATE TABLE meta (
    key TEXT PRIMARY KEY NOT NULL,
    value TEXT NOT NULL
);
";

/// Version 2: the cell's event log (operator commands, accepted and refused).
const SCHEMA_V2: &str = "
CREATE TABLE events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT CHECK (detail IS NULL OR json_valid(detail))
);
";

/// Version 3: the twin's truth per hole, and the foot change as a step
/// (SQLite cannot change a CHECK, so `steps` is rebuilt with its rows).
const SCHEMA_V3: &str = "
ALTER TABLE holes ADD COLUMN slave_normal_deviation_deg REAL;
ALTER TABLE holes ADD COLUMN truth_position_mm REAL;
ALTER TABLE holes ADD COLUMN truth_normal_deg REAL;
ALTER TABLE holes ADD COLUMN truth_slave_position_mm REAL;
ALTER TABLE holes ADD COLUMN truth_slave_normal_deg REAL;
ALTER TABLE holes ADD COLUMN truth_coaxiality_mm REAL;
ALTER TABLE holes ADD COLUMN truth_coaxiality_deg REAL;
CREATE TABLE steps_v3 (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    hole_id TEXT NOT NULL REFERENCES holes(id),
    step TEXT NOT NULL CHECK (step IN
        ('approach','reference','foot_change','normal','clamp','drill','countersink','insert',
         'rivet','unclamp')),
    phase TEXT NOT NULL CHECK (phase IN ('begun','done','failed')),
    at TEXT NOT NULL,
    detail TEXT CHECK (detail IS NULL OR json_valid(detail))
);
INSERT INTO steps_v3 (id, hole_id, step, phase, at, detail)
    SELECT id, hole_id, step, phase, at, detail FROM steps ORDER BY id;
DROP TABLE steps;
ALTER TABLE steps_v3 RENAME TO steps;
CREATE INDEX steps_hole ON steps(hole_id, id);
";

/// The columns of `holes` version 3 added.
const V3_COLUMNS: [&str; 7] = [
    "slave_normal_deviation_deg",
    "truth_position_mm",
    "truth_normal_deg",
    "truth_slave_position_mm",
    "truth_slave_normal_deg",
    "truth_coaxiality_mm",
    "truth_coaxiality_deg",
];

/// Version 5: the operator's disposition of a hole that needs inspection,
/// and `scrapped` a new state. SQLite cannot change a CHECK, so `holes` is
/// rebuilt with its rows ([`upgrade_to_v5`]) from the table as the journal
/// created it, the state's CHECK widened and these columns added last.
const V4_STATES: &str =
    "CHECK (state IN ('planned','in_progress','done','needs_inspection','skipped'))";
/// The state's CHECK from version 5.
const V5_STATES: &str =
    "CHECK (state IN ('planned','in_progress','done','needs_inspection','skipped','scrapped'))";
/// The definitions of the columns version 5 adds (the names of [`V5_COLUMNS`]).
const V5_DEFINITIONS: &str = "disposition TEXT \
    CHECK (disposition IS NULL OR disposition IN ('accept','redo','scrap')), \
    disposition_by TEXT, disposition_at TEXT, disposition_reason TEXT, redo_after_step INTEGER";

/// The columns of `holes` version 5 added.
const V5_COLUMNS: [&str; 5] = [
    "disposition",
    "disposition_by",
    "disposition_at",
    "disposition_reason",
    "redo_after_step",
];

/// The most characters a disposition's reason may have.
pub const REASON_MAX_CHARS: usize = 500;

/// Every column of `holes`, in table order: the fields of [`HoleRecord`]
/// (by name and in this order), the CSV header, the keys of the JSON form.
pub const HOLE_COLUMNS: [&str; 38] = [
    "id",
    "seq",
    "state",
    "master",
    "e1_robot1_mm",
    "e1_robot2_mm",
    "corrected_x",
    "corrected_y",
    "corrected_z",
    "normal_x",
    "normal_y",
    "normal_z",
    "normal_deviation_deg",
    "clamp_force_robot1_n",
    "clamp_force_robot2_n",
    "stack_mm",
    "drill_depth_mm",
    "countersink_depth_mm",
    "fastener",
    "rivet_energy_j",
    "result",
    "drill_count",
    "started_at",
    "finished_at",
    "tool_serial",
    "head_serial",
    "slave_normal_deviation_deg",
    "truth_position_mm",
    "truth_normal_deg",
    "truth_slave_position_mm",
    "truth_slave_normal_deg",
    "truth_coaxiality_mm",
    "truth_coaxiality_deg",
    "disposition",
    "disposition_by",
    "disposition_at",
    "disposition_reason",
    "redo_after_step",
];

/// Errors of the journal. None of them leaves a partial write behind.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JournalError {
    /// The file could not be opened or read as an SQLite database (missing
    /// directory, permissions, not a database, corrupt).
    #[error("cannot open the hole journal {path}: {source}")]
    Open {
        /// The journal file.
        path: PathBuf,
        /// What SQLite said.
        #[source]
        source: rusqlite::Error,
    },
    /// The journal was written by a newer Tandem (schema version too high).
    #[error(
        "the hole journal {path} has schema version {found}, newer than the {supported} this build supports; refusing to open it (use a newer Tandem)"
    )]
    NewerSchema {
        /// The journal file.
        path: PathBuf,
        /// The version in the file.
        found: i64,
        /// The newest version this build knows.
        supported: i64,
    },
    /// The file is an SQLite database but not a hole journal.
    #[error("{path} is not a Tandem hole journal: {why}")]
    NotAJournal {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A database error after opening.
    #[error("hole journal database error: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The hole is not in the journal's plan.
    #[error("hole {0:?} is not in the plan")]
    UnknownHole(String),
    /// The requested transition is not allowed in the hole's current state.
    #[error("hole {id:?}: cannot {action}: {why}")]
    IllegalTransition {
        /// The hole.
        id: String,
        /// What was asked (e.g. "begin drill").
        action: String,
        /// Why it is refused.
        why: String,
    },
    /// The plan differs from the one already in the journal.
    #[error("the plan differs from the one already in the journal: {0}")]
    PlanMismatch(String),
    /// The plan given is itself invalid.
    #[error("invalid plan: {0}")]
    InvalidPlan(String),
    /// A measurement or argument is invalid (e.g. not finite).
    #[error("invalid value: {0}")]
    InvalidValue(String),
    /// The database content does not make sense (edited by hand, damaged).
    #[error("the hole journal content is inconsistent: {0}")]
    Corrupt(String),
    /// The journal holds fewer commits than its seal: history was lost (a
    /// copy without its `-wal` file, a WAL cut short or damaged, the file
    /// replaced by an older one).
    #[error(
        "the hole journal {path} is incomplete: its seal {seal} records {expected} commits, the database holds {found}; the rest of its history is lost (a copy without its -wal file, or a damaged one); refusing to open it"
    )]
    Incomplete {
        /// The journal file.
        path: PathBuf,
        /// Its seal file.
        seal: PathBuf,
        /// Commits the seal records.
        expected: u64,
        /// Commits the database holds.
        found: u64,
    },
    /// The journal's rows do not match the state it recorded, or that state
    /// is not the one its seal holds (damaged or edited rows, a seal of
    /// another journal).
    #[error("the hole journal {path} does not match its seal {seal}: {why}; refusing to open it")]
    Tampered {
        /// The journal file.
        path: PathBuf,
        /// Its seal file.
        seal: PathBuf,
        /// What does not match.
        why: String,
    },
    /// A sealed journal (version 4 or later) without its seal file: its history
    /// cannot be verified.
    #[error(
        "the hole journal {path} has no seal ({seal} is missing): its history cannot be verified; refusing to open it (copy a journal with its .seal file, and its -wal file if it has one)"
    )]
    Unsealed {
        /// The journal file.
        path: PathBuf,
        /// The seal file that is missing.
        seal: PathBuf,
    },
    /// SQLite finds the file damaged (`PRAGMA integrity_check`, or a read of
    /// every row failing: "database disk image is malformed").
    #[error("the hole journal {path} is damaged: {why}; refusing to open it")]
    Damaged {
        /// The journal file.
        path: PathBuf,
        /// What SQLite said.
        why: String,
    },
    /// The seal file could not be written (the commit it was for is then
    /// refused, or, if it was already made, not reported as made).
    #[error("cannot seal the hole journal {path}: {source}")]
    Seal {
        /// The journal file.
        path: PathBuf,
        /// The write that failed.
        #[source]
        source: fileio::WriteError,
    },
    /// A `meta` key reserved for the journal itself.
    #[error("meta key {0:?} is reserved for the journal itself (prefix \"journal.\")")]
    ReservedKey(String),
}

/// A step of a hole's production, in process order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Step {
    /// Move both robots to the hole.
    Approach,
    /// Reference the hole position (vision / datum).
    Reference,
    /// Change the pressure feet for a new drilling side (journaled on the
    /// hole it comes before).
    FootChange,
    /// Measure and correct the surface normal.
    Normal,
    /// Clamp the stack between the two end effectors.
    Clamp,
    /// Drill (irreversible).
    Drill,
    /// Countersink (irreversible).
    Countersink,
    /// Insert the fastener.
    Insert,
    /// Rivet / swage the fastener (irreversible).
    Rivet,
    /// Release the clamp.
    Unclamp,
}

impl Step {
    /// All steps, in process order.
    pub const ALL: [Step; 10] = [
        Step::Approach,
        Step::Reference,
        Step::FootChange,
        Step::Normal,
        Step::Clamp,
        Step::Drill,
        Step::Countersink,
        Step::Insert,
        Step::Rivet,
        Step::Unclamp,
    ];

    /// The name stored in the journal.
    pub fn as_str(self) -> &'static str {
        match self {
            Step::Approach => "approach",
            Step::Reference => "reference",
            Step::FootChange => "foot_change",
            Step::Normal => "normal",
            Step::Clamp => "clamp",
            Step::Drill => "drill",
            Step::Countersink => "countersink",
            Step::Insert => "insert",
            Step::Rivet => "rivet",
            Step::Unclamp => "unclamp",
        }
    }

    /// Steps from the drill to the rivet change the part irreversibly.
    pub fn is_irreversible(self) -> bool {
        matches!(
            self,
            Step::Drill | Step::Countersink | Step::Insert | Step::Rivet
        )
    }
}

impl fmt::Display for Step {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Step {
    type Err = JournalError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Step::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| JournalError::Corrupt(format!("unknown step {s:?}")))
    }
}

/// The phase of a step record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Recorded before the step was commanded.
    Begun,
    /// The step finished.
    Done,
    /// The step failed (or was interrupted, found by [`Journal::recover`]).
    Failed,
}

impl Phase {
    /// The name stored in the journal.
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Begun => "begun",
            Phase::Done => "done",
            Phase::Failed => "failed",
        }
    }
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Phase {
    type Err = JournalError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [Phase::Begun, Phase::Done, Phase::Failed]
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| JournalError::Corrupt(format!("unknown step phase {s:?}")))
    }
}

/// The state of a hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoleState {
    /// Not started (or returned to the queue before any drilling).
    Planned,
    /// Steps under way.
    InProgress,
    /// Riveted and completed.
    Done,
    /// Drilling began but the hole was not completed: a person must look at
    /// it; it is never drilled again automatically.
    NeedsInspection,
    /// Skipped before drilling.
    Skipped,
    /// Inspected and scrapped by an operator: never drilled again.
    Scrapped,
}

impl HoleState {
    /// Every state.
    pub const ALL: [HoleState; 6] = [
        HoleState::Planned,
        HoleState::InProgress,
        HoleState::Done,
        HoleState::NeedsInspection,
        HoleState::Skipped,
        HoleState::Scrapped,
    ];

    /// The name stored in the journal.
    pub fn as_str(self) -> &'static str {
        match self {
            HoleState::Planned => "planned",
            HoleState::InProgress => "in_progress",
            HoleState::Done => "done",
            HoleState::NeedsInspection => "needs_inspection",
            HoleState::Skipped => "skipped",
            HoleState::Scrapped => "scrapped",
        }
    }
}

impl fmt::Display for HoleState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for HoleState {
    type Err = JournalError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        HoleState::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| JournalError::Corrupt(format!("unknown hole state {s:?}")))
    }
}

/// An operator's decision on a hole that needs inspection
/// ([`Journal::dispose`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Disposition {
    /// The hole is good as it is: it becomes `done`.
    Accept,
    /// The hole is worked again: it becomes `planned`, and the next run or
    /// resume drills it from its first step.
    Redo,
    /// The hole is given up: it becomes `scrapped`, never drilled again.
    Scrap,
}

impl Disposition {
    /// Every disposition.
    pub const ALL: [Disposition; 3] = [Disposition::Accept, Disposition::Redo, Disposition::Scrap];

    /// The name stored in the journal (`accept`, `redo`, `scrap`).
    pub fn as_str(self) -> &'static str {
        match self {
            Disposition::Accept => "accept",
            Disposition::Redo => "redo",
            Disposition::Scrap => "scrap",
        }
    }

    /// The state the hole is in afterwards.
    pub fn state(self) -> HoleState {
        match self {
            Disposition::Accept => HoleState::Done,
            Disposition::Redo => HoleState::Planned,
            Disposition::Scrap => HoleState::Scrapped,
        }
    }

    /// Parses a name (any case).
    pub fn parse(name: &str) -> Option<Disposition> {
        Disposition::ALL
            .into_iter()
            .find(|d| d.as_str().eq_ignore_ascii_case(name))
    }
}

impl fmt::Display for Disposition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Checks a disposition's reason: text with something besides white space,
/// at most [`REASON_MAX_CHARS`] characters, no control characters but line
/// breaks and tabs. The error names what is wrong.
pub fn check_reason(reason: &str) -> Result<(), JournalError> {
    let bad = |why: String| Err(JournalError::InvalidValue(format!("the reason {why}")));
    if reason.trim().is_empty() {
        return bad("is empty: say why the hole is accepted, redone or scrapped".into());
    }
    let n = reason.chars().count();
    if n > REASON_MAX_CHARS {
        return bad(format!(
            "has {n} characters, more than the {REASON_MAX_CHARS} allowed"
        ));
    }
    if let Some(c) = reason
        .chars()
        .find(|c| c.is_control() && !matches!(c, '\n' | '\r' | '\t'))
    {
        return bad(format!("holds the control character {:?}", c));
    }
    Ok(())
}

/// One hole of the plan, as given to [`Journal::plan_holes`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedRow {
    /// The hole id (unique, non-empty).
    pub id: String,
    /// Its position in the sequence (unique).
    pub seq: i64,
    /// The drilling (master) robot (the number 1 or 2 in its serde form and
    /// in the `master` column).
    pub master: RobotId,
    /// Planned rail (E1) positions of robot 1 and robot 2 (mm).
    pub e1_mm: [f64; 2],
    /// Fastener part number.
    pub fastener: String,
    /// Nominal stack thickness (mm).
    pub stack_mm: f64,
}

/// Values measured during a step; each `Some` overwrites the hole's column,
/// each `None` leaves it as it was.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Measurements {
    /// Actual rail position of robot 1 (mm).
    pub e1_robot1_mm: Option<f64>,
    /// Actual rail position of robot 2 (mm).
    pub e1_robot2_mm: Option<f64>,
    /// Corrected hole position (x, y, z), mm.
    pub corrected: Option<[f64; 3]>,
    /// Measured surface normal (x, y, z).
    pub normal: Option<[f64; 3]>,
    /// Deviation of the measured normal from the nominal (degrees).
    pub normal_deviation_deg: Option<f64>,
    /// Clamp force of robot 1 (N).
    pub clamp_force_robot1_n: Option<f64>,
    /// Clamp force of robot 2 (N).
    pub clamp_force_robot2_n: Option<f64>,
    /// Measured stack thickness (mm).
    pub stack_mm: Option<f64>,
    /// Drilled depth (mm).
    pub drill_depth_mm: Option<f64>,
    /// Countersink depth (mm).
    pub countersink_depth_mm: Option<f64>,
    /// Fastener actually inserted (part number).
    pub fastener: Option<String>,
    /// Rivet energy (J).
    pub rivet_energy_j: Option<f64>,
    /// Serial of the cutting tool.
    pub tool_serial: Option<String>,
    /// Serial of the end effector head.
    pub head_serial: Option<String>,
    /// Deviation of the slave's measured normal from its tool axis after its
    /// own alignment (degrees), when the slave aligns itself.
    pub slave_normal_deviation_deg: Option<f64>,
    /// The twin's truth: the master tool point's distance from the true hole (mm).
    pub truth_position_mm: Option<f64>,
    /// The twin's truth: the master tool axis's angle from the true hole axis (degrees).
    pub truth_normal_deg: Option<f64>,
    /// The twin's truth: the slave tool point's distance from the true hole
    /// on the far side (mm).
    pub truth_slave_position_mm: Option<f64>,
    /// The twin's truth: the slave tool axis's angle from the true hole axis
    /// on the far side (degrees).
    pub truth_slave_normal_deg: Option<f64>,
    /// The twin's truth: lateral offset of the slave's tool axis from the
    /// master's tool point (mm).
    pub truth_coaxiality_mm: Option<f64>,
    /// The twin's truth: angle between the two tool axes (degrees).
    pub truth_coaxiality_deg: Option<f64>,
}

/// One measured value, borrowed from [`Measurements`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Measured<'a> {
    /// A number: the hole's column of the field's name.
    Number(Option<f64>),
    /// A vector: the hole's columns `NAME_x`, `NAME_y`, `NAME_z`.
    Vector(Option<[f64; 3]>),
    /// Text: the hole's column of the field's name.
    Text(Option<&'a str>),
}

impl Measured<'_> {
    /// Whether the value is absent or finite (text always is).
    fn is_finite(self) -> bool {
        match self {
            Measured::Number(v) => v.is_none_or(f64::is_finite),
            Measured::Vector(v) => v.is_none_or(|v| v.iter().all(|c| c.is_finite())),
            Measured::Text(_) => true,
        }
    }

    /// The value as JSON, `None` when it was not measured.
    fn to_json(self) -> Option<Value> {
        match self {
            Measured::Number(v) => v.map(|v| json!(v)),
            Measured::Vector(v) => v.map(|v| json!(v)),
            Measured::Text(v) => v.map(|v| json!(v)),
        }
    }

    /// The hole's columns field `name` writes, with their values; nothing
    /// when it was not measured.
    fn columns(self, name: &str) -> Vec<(String, SqlValue)> {
        match self {
            Measured::Number(Some(v)) => vec![(name.to_owned(), SqlValue::Real(v))],
            Measured::Vector(Some(v)) => ["x", "y", "z"]
                .iter()
                .zip(v)
                .map(|(axis, c)| (format!("{name}_{axis}"), SqlValue::Real(c)))
                .collect(),
            Measured::Text(Some(v)) => vec![(name.to_owned(), SqlValue::Text(v.to_owned()))],
            Measured::Number(None) | Measured::Vector(None) | Measured::Text(None) => Vec::new(),
        }
    }
}

impl Measurements {
    /// Every field with its name (the serde name, and the hole's column or
    /// column prefix), in declaration order: the one list of the measured
    /// quantities, which the validation, the step detail and the update of
    /// the hole's columns all go through. A field added to the struct and
    /// not here does not compile (the pattern names every field).
    fn fields(&self) -> [(&'static str, Measured<'_>); 21] {
        use Measured::{Number, Text, Vector};
        let Measurements {
            e1_robot1_mm,
            e1_robot2_mm,
            corrected,
            normal,
            normal_deviation_deg,
            clamp_force_robot1_n,
            clamp_force_robot2_n,
            stack_mm,
            drill_depth_mm,
            countersink_depth_mm,
            fastener,
            rivet_energy_j,
            tool_serial,
            head_serial,
            slave_normal_deviation_deg,
            truth_position_mm,
            truth_normal_deg,
            truth_slave_position_mm,
            truth_slave_normal_deg,
            truth_coaxiality_mm,
            truth_coaxiality_deg,
        } = self;
        [
            ("e1_robot1_mm", Number(*e1_robot1_mm)),
            ("e1_robot2_mm", Number(*e1_robot2_mm)),
            ("corrected", Vector(*corrected)),
            ("normal", Vector(*normal)),
            ("normal_deviation_deg", Number(*normal_deviation_deg)),
            ("clamp_force_robot1_n", Number(*clamp_force_robot1_n)),
            ("clamp_force_robot2_n", Number(*clamp_force_robot2_n)),
            ("stack_mm", Number(*stack_mm)),
            ("drill_depth_mm", Number(*drill_depth_mm)),
            ("countersink_depth_mm", Number(*countersink_depth_mm)),
            ("fastener", Text(fastener.as_deref())),
            ("rivet_energy_j", Number(*rivet_energy_j)),
            ("tool_serial", Text(tool_serial.as_deref())),
            ("head_serial", Text(head_serial.as_deref())),
            (
                "slave_normal_deviation_deg",
                Number(*slave_normal_deviation_deg),
            ),
            ("truth_position_mm", Number(*truth_position_mm)),
            ("truth_normal_deg", Number(*truth_normal_deg)),
            ("truth_slave_position_mm", Number(*truth_slave_position_mm)),
            ("truth_slave_normal_deg", Number(*truth_slave_normal_deg)),
            ("truth_coaxiality_mm", Number(*truth_coaxiality_mm)),
            ("truth_coaxiality_deg", Number(*truth_coaxiality_deg)),
        ]
    }

    fn validate(&self) -> Result<(), JournalError> {
        match self.fields().into_iter().find(|(_, v)| !v.is_finite()) {
            Some((name, Measured::Vector(Some(v)))) => Err(JournalError::InvalidValue(format!(
                "{name} is {v:?}, not finite"
            ))),
            Some((name, Measured::Number(Some(v)))) => Err(JournalError::InvalidValue(format!(
                "{name} is {v}, not a finite number"
            ))),
            _ => Ok(()),
        }
    }

    /// The measurements as a JSON object holding only the `Some` fields.
    fn to_detail(&self) -> Value {
        Value::Object(
            self.fields()
                .into_iter()
                .filter_map(|(name, v)| Some((name.to_owned(), v.to_json()?)))
                .collect(),
        )
    }

    /// The hole's columns the measurements overwrite (the `Some` fields
    /// only), with their values.
    fn columns(&self) -> Vec<(String, SqlValue)> {
        self.fields()
            .into_iter()
            .flat_map(|(name, v)| v.columns(name))
            .collect()
    }
}

/// One row of `holes`, every column: its fields are [`HOLE_COLUMNS`], by
/// name and in that order, and its serde form is the journal's JSON form
/// (one object per hole, the keys in table order), as `tandem journal
/// --json` and the HMI serve it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoleRecord {
    /// Hole id.
    pub id: String,
    /// Sequence position.
    pub seq: i64,
    /// State.
    pub state: HoleState,
    /// Drilling (master) robot (the number 1 or 2 in the column and in the
    /// serde form).
    pub master: RobotId,
    /// Rail position of robot 1 (mm): planned, then measured.
    pub e1_robot1_mm: Option<f64>,
    /// Rail position of robot 2 (mm): planned, then measured.
    pub e1_robot2_mm: Option<f64>,
    /// Corrected position x (mm).
    pub corrected_x: Option<f64>,
    /// Corrected position y (mm).
    pub corrected_y: Option<f64>,
    /// Corrected position z (mm).
    pub corrected_z: Option<f64>,
    /// Measured normal x.
    pub normal_x: Option<f64>,
    /// Measured normal y.
    pub normal_y: Option<f64>,
    /// Measured normal z.
    pub normal_z: Option<f64>,
    /// Normal deviation (degrees).
    pub normal_deviation_deg: Option<f64>,
    /// Clamp force of robot 1 (N).
    pub clamp_force_robot1_n: Option<f64>,
    /// Clamp force of robot 2 (N).
    pub clamp_force_robot2_n: Option<f64>,
    /// Stack thickness (mm): planned, then measured.
    pub stack_mm: Option<f64>,
    /// Drilled depth (mm).
    pub drill_depth_mm: Option<f64>,
    /// Countersink depth (mm).
    pub countersink_depth_mm: Option<f64>,
    /// Fastener part number: planned, then inserted.
    pub fastener: Option<String>,
    /// Rivet energy (J).
    pub rivet_energy_j: Option<f64>,
    /// Result text (from [`Journal::complete_hole`] or the skip reason).
    pub result: Option<String>,
    /// How many times the drill step has begun in the hole's current attempt
    /// (never more than 1; a redo starts a new attempt at 0, the earlier
    /// drills stay in the step log).
    pub drill_count: u32,
    /// When the first step began (UTC, ISO 8601).
    pub started_at: Option<String>,
    /// When the hole was completed or skipped (UTC, ISO 8601).
    pub finished_at: Option<String>,
    /// Cutting tool serial.
    pub tool_serial: Option<String>,
    /// End effector head serial.
    pub head_serial: Option<String>,
    /// The slave's normal deviation after its own alignment (degrees).
    pub slave_normal_deviation_deg: Option<f64>,
    /// The twin's truth: master tool position error (mm).
    pub truth_position_mm: Option<f64>,
    /// The twin's truth: master tool axis error (degrees).
    pub truth_normal_deg: Option<f64>,
    /// The twin's truth: slave tool position error on the far side (mm).
    pub truth_slave_position_mm: Option<f64>,
    /// The twin's truth: slave tool axis error on the far side (degrees).
    pub truth_slave_normal_deg: Option<f64>,
    /// The twin's truth: coaxiality offset of the two tools (mm).
    pub truth_coaxiality_mm: Option<f64>,
    /// The twin's truth: angle between the two tool axes (degrees).
    pub truth_coaxiality_deg: Option<f64>,
    /// The operator's last disposition of the hole after inspection.
    pub disposition: Option<Disposition>,
    /// Who made it: user, role and interface ("ana (operator, hmi)").
    pub disposition_by: Option<String>,
    /// When (UTC, ISO 8601).
    pub disposition_at: Option<String>,
    /// Why, in the operator's words.
    pub disposition_reason: Option<String>,
    /// The last step (its `seq`) of the hole's attempts before its last
    /// redo: the step rules look only at the steps after it.
    pub redo_after_step: Option<i64>,
}

impl HoleRecord {
    /// A row selected as [`HOLE_COLUMNS`], in that order. The record is
    /// read through its serde form (its fields are the columns, by name), so
    /// that the columns are not listed again here.
    fn from_row(row: &Row<'_>) -> Result<HoleRecord, JournalError> {
        let mut object = serde_json::Map::new();
        for (i, name) in HOLE_COLUMNS.iter().enumerate() {
            let value = match row.get_ref(i)? {
                ValueRef::Null => Value::Null,
                ValueRef::Integer(n) => json!(n),
                ValueRef::Real(x) => serde_json::Number::from_f64(x)
                    .map(Value::Number)
                    .ok_or_else(|| {
                        JournalError::Corrupt(format!(
                            "column {name} holds {x}, not a finite number"
                        ))
                    })?,
                ValueRef::Text(t) => Value::String(
                    std::str::from_utf8(t)
                        .map_err(|e| {
                            JournalError::Corrupt(format!("column {name} is not UTF-8 text: {e}"))
                        })?
                        .to_owned(),
                ),
                ValueRef::Blob(_) => {
                    return Err(JournalError::Corrupt(format!("column {name} holds a blob")));
                }
            };
            object.insert((*name).to_owned(), value);
        }
        let id = object.get("id").cloned().unwrap_or(Value::Null);
        serde_json::from_value(Value::Object(object)).map_err(|e| {
            JournalError::Corrupt(format!("the row of hole {id} does not read as a hole: {e}"))
        })
    }
}

/// One row of `steps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Position in the journal's sequential log (strictly increasing).
    pub seq: i64,
    /// The hole.
    pub hole_id: String,
    /// The step.
    pub step: Step,
    /// The phase.
    pub phase: Phase,
    /// When it was recorded (UTC, ISO 8601).
    pub at: String,
    /// The detail: the `begin_step` detail, the measurements, or the reason.
    pub detail: Value,
}

/// What [`Journal::recover`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Recovery {
    /// Holes whose drilling had begun and which were not completed: now
    /// `needs_inspection`, never drilled again automatically.
    pub needs_inspection: Vec<String>,
    /// Holes in progress that had not begun drilling: back to `planned`.
    pub replanned: Vec<String>,
    /// Steps found begun but neither done nor failed (the crash happened
    /// while they were commanded); each is now recorded as failed.
    pub interrupted: Vec<(String, Step)>,
}

/// The hole journal, an SQLite database (see the [crate docs](crate)).
#[derive(Debug)]
pub struct Journal {
    conn: Connection,
    path: PathBuf,
    /// The schema version of the file (older ones are read as they are by
    /// [`Journal::open_for_reading`]; [`Journal::open`] upgrades them).
    version: i64,
}

/// Writers in one process take turns for a whole commit, seal file
/// included: SQLite's write lock ends at the commit, before the seal is
/// confirmed (step 4 of the [`seal`] protocol), and two connections (the
/// runner's and the HMI's for a disposition) must not confirm out of order.
static WRITERS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This process's turn to write a journal.
fn writers_turn() -> std::sync::MutexGuard<'static, ()> {
    // A poisoned lock only means a panic in another writer: nothing it
    // guards is left half done (SQLite rolled the transaction back).
    WRITERS.lock().unwrap_or_else(|p| p.into_inner())
}

fn illegal(id: &str, action: impl Into<String>, why: impl Into<String>) -> JournalError {
    JournalError::IllegalTransition {
        id: id.to_owned(),
        action: action.into(),
        why: why.into(),
    }
}

/// The schema version of the journal `conn` has open at `path`: refused if
/// newer than this build's or below `lowest` (0: a new, empty file is
/// accepted).
fn schema_version(conn: &Connection, path: &Path, lowest: i64) -> Result<i64, JournalError> {
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(|source| JournalError::Open {
            path: path.to_owned(),
            source,
        })?;
    if version > SCHEMA_VERSION {
        return Err(JournalError::NewerSchema {
            path: path.to_owned(),
            found: version,
            supported: SCHEMA_VERSION,
        });
    }
    if version < lowest {
        return Err(JournalError::NotAJournal {
            path: path.to_owned(),
            why: format!("schema version {version}"),
        });
    }
    Ok(version)
}

impl Journal {
    /// Opens the journal at `path`, creating it (and its schema) if the file
    /// is missing or empty. Sets WAL mode and `synchronous=FULL`, checks the
    /// schema version (a newer one is refused).
    pub fn open(path: &Path) -> Result<Journal, JournalError> {
        let open_err = |source| JournalError::Open {
            path: path.to_owned(),
            source,
        };
        let conn = Connection::open(path).map_err(open_err)?;
        conn.busy_timeout(Duration::from_secs(5))
            .map_err(open_err)?;
        // The first statement reads the header: a file of random bytes fails here.
        let version = schema_version(&conn, path, 0)?;
        if version == 0 {
            let objects: i64 = conn
                .query_row("SELECT count(*) FROM sqlite_schema", [], |r| r.get(0))
                .map_err(open_err)?;
            if objects != 0 {
                return Err(JournalError::NotAJournal {
                    path: path.to_owned(),
                    why: format!("it has {objects} schema objects but no schema version"),
                });
            }
        }
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(open_err)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(JournalError::NotAJournal {
                path: path.to_owned(),
                why: format!("cannot use WAL mode (SQLite gave journal_mode {mode:?})"),
            });
        }
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(open_err)?;
        // Off while the schema is brought up to date (this SQLite build
        // enforces them by default); on from then on.
        conn.pragma_update(None, "foreign_keys", "OFF")
            .map_err(open_err)?;
        let mut journal = Journal {
            conn,
            path: path.to_owned(),
            version: SCHEMA_VERSION,
        };
        // Foreign keys are enforced once the schema is current: the upgrade
        // to version 5 rebuilds `holes`, which `steps` refers to (and checks
        // the references itself, `PRAGMA foreign_key_check`).
        if let Err(e) = journal.init_schema(version) {
            keep_as_found(&journal.conn);
            return Err(e);
        }
        journal
            .conn
            .pragma_update(None, "foreign_keys", "ON")
            .map_err(open_err)?;
        Ok(journal)
    }

    /// Opens an existing journal for reading only (the HMI, reports): the
    /// file is never created, the schema never touched, no write lock taken,
    /// and the connection refuses writes (`PRAGMA query_only`). A file that
    /// is not a journal, or one of a newer schema, is refused.
    pub fn open_for_reading(path: &Path) -> Result<Journal, JournalError> {
        let open_err = |source| JournalError::Open {
            path: path.to_owned(),
            source,
        };
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(open_err)?;
        conn.busy_timeout(Duration::from_secs(5))
            .map_err(open_err)?;
        let version = schema_version(&conn, path, 1)?;
        conn.pragma_update(None, "query_only", true)
            .map_err(open_err)?;
        if version >= SEALED_SINCE
            && let Err(e) = check_for_reading(&conn, path)
        {
            keep_as_found(&conn);
            return Err(e);
        }
        Ok(Journal {
            conn,
            path: path.to_owned(),
            version,
        })
    }

    fn init_schema(&mut self, version: i64) -> Result<(), JournalError> {
        let _turn = writers_turn();
        let path = self.path.clone();
        let seal_file = seal::seal_path(&path);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        // Re-read under the write lock: another process may have initialised it.
        let version_now: i64 = tx.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        if version_now != version && version_now > SCHEMA_VERSION {
            return Err(JournalError::NewerSchema {
                path,
                found: version_now,
                supported: SCHEMA_VERSION,
            });
        }
        if version_now == SCHEMA_VERSION {
            // A sealed journal: refused unless its history is whole.
            let file = read_seal(&path)?;
            return check_sealed(&tx, &path, file.as_ref());
        }
        let existing = read_seal(&path)?;
        if version_now == 0 {
            let objects: i64 =
                tx.query_row("SELECT count(*) FROM sqlite_schema", [], |r| r.get(0))?;
            if objects != 0 {
                return Err(JournalError::NotAJournal {
                    path,
                    why: format!("it has {objects} schema objects but no schema version"),
                });
            }
            // An empty file next to a seal of a journal with history is that
            // journal with every page lost, not a new one.
            if let Some(found) = existing.as_ref().filter(|f| f.sealed_commits() > 0) {
                return Err(JournalError::Incomplete {
                    path,
                    seal: seal_file,
                    expected: found.sealed_commits(),
                    found: 0,
                });
            }
            tx.execute_batch(SCHEMA)?;
            tx.execute_batch(SCHEMA_V2)?;
            tx.execute_batch(SCHEMA_V3)?;
        } else if version_now == 4 {
            // A sealed journal: its history must be whole before it is
            // rebuilt, and the rebuilt one is sealed as its next commit.
            check_sealed(&tx, &path, existing.as_ref())?;
            let before = seal::recorded(&tx)
                .map_err(|why| JournalError::Tampered {
                    path: path.clone(),
                    seal: seal_file.clone(),
                    why,
                })?
                .ok_or_else(|| JournalError::Tampered {
                    path: path.clone(),
                    seal: seal_file.clone(),
                    why: "the database records no seal state".into(),
                })?;
            upgrade_to_v5(&tx)?;
            tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
            let after = SealState {
                commits: before.commits + 1,
                content: seal::compute(&tx)?,
            };
            seal::record(&tx, &after)?;
            return seal_then_commit(tx, &path, Some(&before), &after);
        } else if existing.is_some_and(|f| f.sealed.is_some()) {
            return Err(JournalError::Tampered {
                path,
                seal: seal_file,
                why: format!(
                    "the database is an unsealed version {version_now} journal, yet a seal of a sealed one is next to it"
                ),
            });
        }
        // Upgrades in place, in the same transaction: all or nothing.
        if version_now == 1 {
            // Version 2 only adds the event log.
            tx.execute_batch(SCHEMA_V2)?;
        }
        if (1..=2).contains(&version_now) {
            tx.execute_batch(SCHEMA_V3)?;
        }
        upgrade_to_v5(&tx)?;
        tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
        for table in ["holes", "steps", "meta", "events"] {
            let found: i64 = tx.query_row(
                "SELECT count(*) FROM sqlite_schema WHERE type = 'table' AND name = ?1",
                [table],
                |r| r.get(0),
            )?;
            if found != 1 {
                return Err(JournalError::NotAJournal {
                    path,
                    why: format!("table {table:?} is missing"),
                });
            }
        }
        // Version 4 seals the journal: its history from here on (an older
        // journal's rows are taken as they are, with nothing to check them
        // against).
        let first = SealState {
            commits: 1,
            content: seal::compute(&tx)?,
        };
        seal::record(&tx, &first)?;
        seal_then_commit(tx, &path, None, &first)
    }

    /// Runs the mutation `f` in one `BEGIN IMMEDIATE` transaction, sealed
    /// (the protocol of the [`seal`] module): `keys` names the rows of
    /// `holes` and `meta` that `f` may change (the rows it appends to
    /// `steps` and `events` are found by their ids).
    fn write<T>(
        &mut self,
        keys: impl FnOnce(&Transaction<'_>) -> Result<Vec<RowKey>, JournalError>,
        f: impl FnOnce(&Transaction<'_>) -> Result<T, JournalError>,
    ) -> Result<T, JournalError> {
        let _turn = writers_turn();
        let path = self.path.clone();
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let before = seal::recorded(&tx)
            .map_err(|why| JournalError::Tampered {
                path: path.clone(),
                seal: seal::seal_path(&path),
                why,
            })?
            .ok_or_else(|| JournalError::Tampered {
                path: path.clone(),
                seal: seal::seal_path(&path),
                why: "the database records no seal state".into(),
            })?;
        let keys = keys(&tx)?;
        let update = seal::Update::start(&tx, before, keys)?;
        let out = f(&tx)?;
        let (before, after) = update.finish(&tx)?;
        seal::record(&tx, &after)?;
        seal_then_commit(tx, &path, Some(&before), &after)?;
        Ok(out)
    }

    /// The journal file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records the plan: every hole as `planned`, in one transaction.
    ///
    /// If the journal already holds a plan, the same plan is accepted (a
    /// restart) and nothing is written; a different one is refused with the
    /// first difference named.
    pub fn plan_holes(&mut self, holes: &[PlannedRow]) -> Result<(), JournalError> {
        validate_plan(holes)?;
        self.write(|_| Ok(plan_keys(holes)), |tx| {
        let existing: i64 = tx.query_row("SELECT count(*) FROM holes", [], |r| r.get(0))?;
        if existing > 0 {
            let stored: Option<String> = tx
                .query_row("SELECT value FROM meta WHERE key = ?1", [PLAN_KEY], |r| {
                    r.get(0)
                })
                .optional()?;
            let Some(stored) = stored else {
                return Err(JournalError::PlanMismatch(format!(
                    "the journal has {existing} holes but no recorded plan"
                )));
            };
            let stored: Vec<PlannedRow> = serde_json::from_str(&stored).map_err(|e| {
                JournalError::Corrupt(format!("the recorded plan is not readable: {e}"))
            })?;
            return match plan_difference(&stored, holes) {
                None => Ok(()),
                Some(diff) => Err(JournalError::PlanMismatch(diff)),
            };
        }
        {
            let mut insert = tx.prepare(
                "INSERT INTO holes (id, seq, state, master, e1_robot1_mm, e1_robot2_mm, fastener, stack_mm)
                 VALUES (?1, ?2, 'planned', ?3, ?4, ?5, ?6, ?7)",
            )?;
            for h in holes {
                insert.execute(params![
                    h.id,
                    h.seq,
                    h.master.number(),
                    h.e1_mm[0],
                    h.e1_mm[1],
                    h.fastener,
                    h.stack_mm
                ])?;
            }
        }
        let plan = serde_json::to_string(holes)
            .map_err(|e| JournalError::InvalidPlan(format!("cannot serialise the plan: {e}")))?;
        tx.execute(
            "INSERT OR REPLACE INTO meta (key, value) VALUES (?1, ?2)",
            params![PLAN_KEY, plan],
        )?;
        Ok(())
        })
    }

    /// Records that `step` of hole `id` begins, durably, before the caller
    /// commands it. [`Step::Drill`] increments `drill_count`; any step puts
    /// the hole `in_progress`.
    ///
    /// Refused: a hole not in the plan; a hole `done`, `needs_inspection`,
    /// `skipped` or `scrapped`; a step while another is still open; a second
    /// drill; a step before the drill once drilling began; countersink or
    /// insert before the drill is done; rivet before the insert is done; an
    /// irreversible step twice or out of order; any step after the unclamp
    /// of a drilled hole. The rules look at the hole's current attempt: the
    /// steps after its last redo ([`Journal::dispose`]).
    pub fn begin_step(&mut self, id: &str, step: Step, detail: &Value) -> Result<(), JournalError> {
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let action = format!("begin {step}");
                let (state, drill_count) = hole_state(tx, id)?;
                match state {
                    HoleState::Planned | HoleState::InProgress => {}
                    other => return Err(illegal(id, action, format!("the hole is {other}"))),
                }
                let log = step_log(tx, id)?;
                if let Err(why) = check_begin(step, drill_count, &log) {
                    return Err(illegal(id, action, why));
                }
                insert_step(tx, id, step, Phase::Begun, &detail.to_string())?;
                tx.execute(
                    &format!(
                "UPDATE holes SET state = 'in_progress', started_at = COALESCE(started_at, {NOW}),
                 drill_count = drill_count + ?2 WHERE id = ?1"
            ),
                    params![id, i64::from(step == Step::Drill)],
                )?;
                Ok(())
            },
        )
    }

    /// Records that the open `step` of hole `id` finished, with what was
    /// measured (stored in the step's detail and in the hole's columns).
    pub fn finish_step(
        &mut self,
        id: &str,
        step: Step,
        measurements: &Measurements,
    ) -> Result<(), JournalError> {
        measurements.validate()?;
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let action = format!("finish {step}");
                check_open(tx, id, step, &action)?;
                insert_step(
                    tx,
                    id,
                    step,
                    Phase::Done,
                    &measurements.to_detail().to_string(),
                )?;
                let columns = measurements.columns();
                if !columns.is_empty() {
                    let set: Vec<String> = columns
                        .iter()
                        .enumerate()
                        .map(|(i, (column, _))| format!("{column} = ?{}", i + 2))
                        .collect();
                    let values = std::iter::once(SqlValue::Text(id.to_owned()))
                        .chain(columns.into_iter().map(|(_, v)| v));
                    tx.execute(
                        &format!("UPDATE holes SET {} WHERE id = ?1", set.join(", ")),
                        rusqlite::params_from_iter(values),
                    )?;
                }
                Ok(())
            },
        )
    }

    /// Records that the open `step` of hole `id` failed. A hole whose drill
    /// step had begun becomes `needs_inspection`; one not yet drilled returns
    /// to `planned` (the caller may retry it or [skip](Self::skip_hole) it).
    pub fn fail_step(&mut self, id: &str, step: Step, reason: &str) -> Result<(), JournalError> {
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let action = format!("fail {step}");
                let drill_count = check_open(tx, id, step, &action)?;
                insert_step(
                    tx,
                    id,
                    step,
                    Phase::Failed,
                    &json!({ "reason": reason }).to_string(),
                )?;
                let state = if drill_count > 0 {
                    HoleState::NeedsInspection
                } else {
                    HoleState::Planned
                };
                tx.execute(
                    "UPDATE holes SET state = ?2 WHERE id = ?1",
                    params![id, state.as_str()],
                )?;
                Ok(())
            },
        )
    }

    /// Marks hole `id` done with its `result`: only when it is in progress,
    /// its rivet step is done and no step is open.
    pub fn complete_hole(&mut self, id: &str, result: &str) -> Result<(), JournalError> {
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let action = "complete the hole";
                let (state, _) = hole_state(tx, id)?;
                if state != HoleState::InProgress {
                    return Err(illegal(
                        id,
                        action,
                        format!("the hole is {state}, not in_progress"),
                    ));
                }
                let log = step_log(tx, id)?;
                if let Some((open, Phase::Begun)) = log.last() {
                    return Err(illegal(id, action, format!("step {open} is still open")));
                }
                if !log
                    .iter()
                    .any(|&(s, p)| s == Step::Rivet && p == Phase::Done)
                {
                    return Err(illegal(id, action, "the rivet step is not done"));
                }
                tx.execute(
            &format!(
                "UPDATE holes SET state = 'done', result = ?2, finished_at = {NOW} WHERE id = ?1"
            ),
            params![id, result],
        )?;
                Ok(())
            },
        )
    }

    /// Skips hole `id` (the reason goes in `result`): only before its drill
    /// step has begun and while no step is open.
    pub fn skip_hole(&mut self, id: &str, reason: &str) -> Result<(), JournalError> {
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let action = "skip the hole";
                let (state, drill_count) = hole_state(tx, id)?;
                match state {
                    HoleState::Planned | HoleState::InProgress => {}
                    other => return Err(illegal(id, action, format!("the hole is {other}"))),
                }
                if drill_count > 0 {
                    return Err(illegal(
                        id,
                        action,
                        "drilling has begun on it; it must be inspected",
                    ));
                }
                if let Some((open, Phase::Begun)) = step_log(tx, id)?.last() {
                    return Err(illegal(id, action, format!("step {open} is still open")));
                }
                tx.execute(
            &format!(
                "UPDATE holes SET state = 'skipped', result = ?2, finished_at = {NOW} WHERE id = ?1"
            ),
            params![id, reason],
        )?;
                Ok(())
            },
        )
    }

    /// An operator's `disposition` of hole `id`, which must be
    /// `needs_inspection`, with the `reason` ([`check_reason`]) and who made
    /// it (`by`, e.g. "ana (operator, hmi)"). In one transaction: the hole's
    /// state ([`Disposition::state`]) and its `disposition*` columns, and an
    /// event of kind `disposition` (hole, disposition, states, who, reason).
    /// Accept and scrap set `result` and `finished_at`; redo clears them and
    /// the drill count and starts a new attempt: the step rules look only at
    /// the steps after this (the earlier ones stay in the log). Returns the
    /// new state.
    ///
    /// Refused: an invalid reason or an empty `by`; a hole not in the plan;
    /// a hole in any other state.
    pub fn dispose(
        &mut self,
        id: &str,
        disposition: Disposition,
        reason: &str,
        by: &str,
    ) -> Result<HoleState, JournalError> {
        check_reason(reason)?;
        if by.trim().is_empty() {
            return Err(JournalError::InvalidValue(
                "a disposition needs the name of who made it".into(),
            ));
        }
        self.write(
            |_| Ok(vec![RowKey::Hole(id.to_owned())]),
            |tx| {
                let (state, _) = hole_state(tx, id)?;
                if state != HoleState::NeedsInspection {
                    return Err(illegal(
                        id,
                        format!("{disposition} the hole"),
                        format!("the hole is {state}, not needs_inspection"),
                    ));
                }
                let to = disposition.state();
                let result = match disposition {
                    Disposition::Accept => Some(format!("accepted at inspection: {reason}")),
                    Disposition::Scrap => Some(format!("scrapped at inspection: {reason}")),
                    Disposition::Redo => None,
                };
                let finished = if disposition == Disposition::Redo {
                    "NULL".to_owned()
                } else {
                    NOW.to_owned()
                };
                tx.execute(
                    &format!(
                        "UPDATE holes SET state = ?2, result = ?3, finished_at = {finished},
                         disposition = ?4, disposition_by = ?5, disposition_at = {NOW},
                         disposition_reason = ?6,
                         drill_count = CASE WHEN ?4 = 'redo' THEN 0 ELSE drill_count END,
                         redo_after_step = CASE WHEN ?4 = 'redo'
                             THEN (SELECT coalesce(max(id), 0) FROM steps WHERE hole_id = ?1)
                             ELSE redo_after_step END
                         WHERE id = ?1"
                    ),
                    params![id, to.as_str(), result, disposition.as_str(), by, reason],
                )?;
                let detail = json!({
                    "hole": id,
                    "disposition": disposition,
                    "from": state,
                    "to": to,
                    "by": by,
                    "reason": reason,
                });
                tx.execute(
                    &format!(
                        "INSERT INTO events (at, kind, detail) VALUES ({NOW}, 'disposition', ?1)"
                    ),
                    params![detail.to_string()],
                )?;
                Ok(to)
            },
        )
    }

    /// Resumes after a crash, in one transaction: every open step is recorded
    /// as failed (interrupted); every `in_progress` hole whose drill step had
    /// begun becomes `needs_inspection` (even if riveted: it was not
    /// completed, so a person decides); every other `in_progress` hole goes
    /// back to `planned`. Idempotent.
    pub fn recover(&mut self) -> Result<Recovery, JournalError> {
        self.write(in_progress_keys, |tx| {
        let mut rec = Recovery::default();
        let in_progress: Vec<(String, u32)> = {
            let mut stmt = tx.prepare(
                "SELECT id, drill_count FROM holes WHERE state = 'in_progress' ORDER BY seq",
            )?;
            stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
                .collect::<Result<_, _>>()?
        };
        for (id, drill_count) in in_progress {
            if let Some(&(step, Phase::Begun)) = step_log(tx, &id)?.last() {
                let detail = json!({ "reason": "interrupted: the controller stopped while this step was commanded (found by recovery)" });
                insert_step(tx, &id, step, Phase::Failed, &detail.to_string())?;
                rec.interrupted.push((id.clone(), step));
            }
            let state = if drill_count > 0 {
                HoleState::NeedsInspection
            } else {
                HoleState::Planned
            };
            tx.execute(
                "UPDATE holes SET state = ?2 WHERE id = ?1",
                params![id, state.as_str()],
            )?;
            if drill_count > 0 {
                rec.needs_inspection.push(id);
            } else {
                rec.replanned.push(id);
            }
        }
        Ok(rec)
        })
    }

    /// The `planned` hole with the lowest seq, if any.
    pub fn next_hole(&self) -> Result<Option<String>, JournalError> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM holes WHERE state = 'planned' ORDER BY seq LIMIT 1",
                [],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// The select list of [`HOLE_COLUMNS`]: a journal older than version 3
    /// or 5 (read, not upgraded) has none of the columns that version added,
    /// and reads them as NULL.
    fn hole_select(&self) -> String {
        HOLE_COLUMNS
            .iter()
            .map(|c| {
                if (self.version < 3 && V3_COLUMNS.contains(c))
                    || (self.version < 5 && V5_COLUMNS.contains(c))
                {
                    format!("NULL AS {c}")
                } else {
                    (*c).to_owned()
                }
            })
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Every hole, every column, in seq order.
    pub fn holes(&self) -> Result<Vec<HoleRecord>, JournalError> {
        let mut stmt = self.conn.prepare(&format!(
            "SELECT {} FROM holes ORDER BY seq",
            self.hole_select()
        ))?;
        let mut rows = stmt.query([])?;
        let mut out = Vec::new();
        while let Some(row) = rows.next()? {
            out.push(HoleRecord::from_row(row)?);
        }
        Ok(out)
    }

    /// One hole, every column.
    pub fn hole(&self, id: &str) -> Result<HoleRecord, JournalError> {
        let mut stmt = self.conn.prepare(&format!(
            "SELECT {} FROM holes WHERE id = ?1",
            self.hole_select()
        ))?;
        let mut rows = stmt.query([id])?;
        match rows.next()? {
            Some(row) => HoleRecord::from_row(row),
            None => Err(JournalError::UnknownHole(id.to_owned())),
        }
    }

    /// The step log of hole `id`, oldest first.
    pub fn steps(&self, id: &str) -> Result<Vec<StepRecord>, JournalError> {
        let mut stmt = self.conn.prepare(
            "SELECT id, hole_id, step, phase, at, detail FROM steps WHERE hole_id = ?1 ORDER BY id",
        )?;
        let mut rows = stmt.query([id])?;
        let mut out = Vec::new();
        while let Some(row) = rows.next()? {
            let step: String = row.get(2)?;
            let phase: String = row.get(3)?;
            let detail: Option<String> = row.get(5)?;
            let detail = match detail {
                None => Value::Null,
                Some(d) => serde_json::from_str(&d)
                    .map_err(|e| JournalError::Corrupt(format!("step detail is not JSON: {e}")))?,
            };
            out.push(StepRecord {
                seq: row.get(0)?,
                hole_id: row.get(1)?,
                step: step.parse()?,
                phase: phase.parse()?,
                at: row.get(4)?,
                detail,
            });
        }
        Ok(out)
    }

    /// Sets a `meta` value (program source, plan, calibration hash, seed...).
    /// Keys starting with `journal.` are refused.
    pub fn set_meta(&mut self, key: &str, value: &str) -> Result<(), JournalError> {
        if key.starts_with(RESERVED_PREFIX) {
            return Err(JournalError::ReservedKey(key.to_owned()));
        }
        self.write(
            |_| Ok(vec![RowKey::Meta(key.to_owned())]),
            |tx| {
                tx.execute(
                    "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                    params![key, value],
                )?;
                Ok(())
            },
        )
    }

    /// Appends an event to the cell's log (`kind` e.g. "command"; `detail`
    /// must be JSON text).
    pub fn log_event(&mut self, kind: &str, detail: &str) -> Result<(), JournalError> {
        self.write(
            |_| Ok(Vec::new()),
            |tx| {
                tx.execute(
                    &format!("INSERT INTO events (at, kind, detail) VALUES ({NOW}, ?1, ?2)"),
                    params![kind, detail],
                )?;
                Ok(())
            },
        )
    }

    /// The event log, oldest first: (time, kind, detail).
    pub fn events(&self) -> Result<Vec<(String, String, String)>, JournalError> {
        let mut stmt = self
            .conn
            .prepare("SELECT at, kind, coalesce(detail, '') FROM events ORDER BY id")?;
        let rows = stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// A `meta` value, if set.
    pub fn get_meta(&self, key: &str) -> Result<Option<String>, JournalError> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()?)
    }

    /// Runs `PRAGMA integrity_check`: `Ok(vec!["ok"])` for a sound file,
    /// otherwise SQLite's list of problems.
    pub fn integrity_check(&self) -> Result<Vec<String>, JournalError> {
        let mut stmt = self.conn.prepare("PRAGMA integrity_check")?;
        let rows = stmt.query_map([], |r| r.get(0))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

/// Leaves a refused journal as it was found: without this, closing the last
/// connection would checkpoint what SQLite could read of a damaged or cut
/// WAL into the main file and delete the WAL, destroying the evidence.
fn keep_as_found(conn: &Connection) {
    // A failure leaves SQLite's default (checkpoint on close): nothing
    // better can be done on a connection that is being given up.
    let _ = conn.set_db_config(
        rusqlite::config::DbConfig::SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE,
        true,
    );
}

/// [`check_sealed`] for a reader, which holds no lock: the seal is read
/// before the database's snapshot, and a writer may commit in between, so a
/// mismatch is checked again while the seal file keeps changing.
fn check_for_reading(conn: &Connection, path: &Path) -> Result<(), JournalError> {
    let mut attempts = 0;
    loop {
        let file = read_seal(path)?;
        let result = {
            let tx = conn.unchecked_transaction()?;
            check_sealed(&tx, path, file.as_ref())
        };
        attempts += 1;
        match result {
            Err(e) if attempts < 5 && read_seal(path)? != file => drop(e),
            other => return other,
        }
    }
}

/// The seal file of the journal at `path`, read: `Ok(None)` when missing.
fn read_seal(path: &Path) -> Result<Option<SealFile>, JournalError> {
    let file = seal::seal_path(path);
    seal::read(&file).map_err(|why| JournalError::Tampered {
        path: path.to_owned(),
        seal: file,
        why,
    })
}

/// The checks of a sealed journal at opening (the [`seal`] module): its
/// structure, its rows against the state it recorded, and that state
/// against its seal `file`.
fn check_sealed(
    conn: &Connection,
    path: &Path,
    file: Option<&SealFile>,
) -> Result<(), JournalError> {
    let seal_file = seal::seal_path(path);
    let damaged = |why: String| JournalError::Damaged {
        path: path.to_owned(),
        why,
    };
    let tampered = |why: String| JournalError::Tampered {
        path: path.to_owned(),
        seal: seal_file.clone(),
        why,
    };
    let problems: Vec<String> = conn
        .prepare(OPEN_CHECK)
        .and_then(|mut stmt| stmt.query_map([], |r| r.get(0))?.collect::<Result<_, _>>())
        .map_err(|e| damaged(e.to_string()))?;
    if problems != ["ok"] {
        let shown: Vec<&str> = problems.iter().take(3).map(String::as_str).collect();
        return Err(damaged(format!("SQLite finds: {}", shown.join("; "))));
    }
    let recorded = seal::recorded(conn)
        .map_err(tampered)?
        .ok_or_else(|| tampered("the database records no seal state".into()))?;
    let found = seal::compute(conn).map_err(|e| damaged(e.to_string()))?;
    if found != recorded.content {
        return Err(tampered(content_difference(&recorded.content, &found)));
    }
    let Some(file) = file else {
        return Err(JournalError::Unsealed {
            path: path.to_owned(),
            seal: seal_file,
        });
    };
    if file.accepts(&recorded) {
        return Ok(());
    }
    let sealed = file.sealed_commits();
    if recorded.commits < sealed {
        return Err(JournalError::Incomplete {
            path: path.to_owned(),
            seal: seal_file,
            expected: sealed,
            found: recorded.commits,
        });
    }
    Err(tampered(format!(
        "the database is at commit {}, its seal at commit {sealed}{}",
        recorded.commits,
        if recorded.commits == sealed {
            " with other rows"
        } else {
            " (a seal older than the journal: not its own)"
        }
    )))
}

/// What differs between the content a journal recorded and its rows.
fn content_difference(recorded: &seal::Content, found: &seal::Content) -> String {
    let counts = [
        ("holes", recorded.holes, found.holes),
        ("steps", recorded.steps, found.steps),
        ("events", recorded.events, found.events),
        ("meta", recorded.meta, found.meta),
    ];
    let differ: Vec<String> = counts
        .iter()
        .filter(|(_, r, f)| r != f)
        .map(|(t, r, f)| format!("{f} rows of {t} where it recorded {r}"))
        .collect();
    if differ.is_empty() {
        "its rows differ from what it recorded (altered rows)".into()
    } else {
        format!("it holds {}", differ.join(", "))
    }
}

/// Rebuilds a version 3 or 4 `holes` as version 5 ([`V5_STATES`],
/// [`V5_DEFINITIONS`]), every row and column kept, in the caller's
/// transaction; foreign keys must be off (they are while a journal is
/// opened), and are checked after.
fn upgrade_to_v5(tx: &Transaction<'_>) -> Result<(), JournalError> {
    const HEAD: &str = "CREATE TABLE holes (";
    // The table as this journal created it (SQLite keeps the statement,
    // version 3's columns appended to it).
    let sql: String = tx.query_row(
        "SELECT sql FROM sqlite_schema WHERE type = 'table' AND name = 'holes'",
        [],
        |r| r.get(0),
    )?;
    let columns = sql
        .strip_prefix(HEAD)
        .and_then(|c| c.strip_suffix(')'))
        .filter(|c| c.matches(V4_STATES).count() == 1)
        .ok_or_else(|| {
            JournalError::Corrupt(format!(
                "the holes table is not one a Tandem journal made: {sql}"
            ))
        })?;
    let columns = columns.replacen(V4_STATES, V5_STATES, 1);
    let kept: Vec<&str> = HOLE_COLUMNS
        .iter()
        .copied()
        .filter(|c| !V5_COLUMNS.contains(c))
        .collect();
    let kept = kept.join(", ");
    tx.execute_batch(&format!(
        "CREATE TABLE holes_v5 ({columns}, {V5_DEFINITIONS});"
    ))?;
    tx.execute_batch(&format!(
        "INSERT INTO holes_v5 ({kept}) SELECT {kept} FROM holes ORDER BY seq;
         DROP TABLE holes;
         ALTER TABLE holes_v5 RENAME TO holes;"
    ))?;
    // A cached `SELECT * FROM holes` knows the old table's columns until
    // it is prepared again (the seal's digest reads every column).
    tx.flush_prepared_statement_cache();
    let dangling: i64 = tx.query_row("SELECT count(*) FROM pragma_foreign_key_check", [], |r| {
        r.get(0)
    })?;
    if dangling != 0 {
        return Err(JournalError::Corrupt(format!(
            "{dangling} rows refer to holes that are not in the journal"
        )));
    }
    Ok(())
}

/// Seals a commit (the protocol of the [`seal`] module): the seal accepts
/// `after` (and `before`), the transaction commits, the seal is `after`.
fn seal_then_commit(
    tx: Transaction<'_>,
    path: &Path,
    before: Option<&SealState>,
    after: &SealState,
) -> Result<(), JournalError> {
    let file = seal::seal_path(path);
    let failed = |source| JournalError::Seal {
        path: path.to_owned(),
        source,
    };
    seal::write(&file, before, Some(after)).map_err(failed)?;
    tx.commit()?;
    seal::write(&file, Some(after), None).map_err(failed)
}

/// The rows [`Journal::plan_holes`] may change.
fn plan_keys(holes: &[PlannedRow]) -> Vec<RowKey> {
    holes
        .iter()
        .map(|h| RowKey::Hole(h.id.clone()))
        .chain(std::iter::once(RowKey::Meta(PLAN_KEY.to_owned())))
        .collect()
}

/// The rows [`Journal::recover`] may change: the holes in progress.
fn in_progress_keys(tx: &Transaction<'_>) -> Result<Vec<RowKey>, JournalError> {
    let mut stmt = tx.prepare("SELECT id FROM holes WHERE state = 'in_progress'")?;
    let ids = stmt.query_map([], |r| r.get(0))?;
    Ok(ids
        .map(|id| id.map(RowKey::Hole))
        .collect::<Result<_, _>>()?)
}

fn validate_plan(holes: &[PlannedRow]) -> Result<(), JournalError> {
    let mut ids = std::collections::HashSet::new();
    let mut seqs = std::collections::HashSet::new();
    for h in holes {
        if h.id.is_empty() {
            return Err(JournalError::InvalidPlan(format!(
                "a hole (seq {}) has an empty id",
                h.seq
            )));
        }
        if !ids.insert(h.id.as_str()) {
            return Err(JournalError::InvalidPlan(format!(
                "hole {:?} appears twice",
                h.id
            )));
        }
        if !seqs.insert(h.seq) {
            return Err(JournalError::InvalidPlan(format!(
                "seq {} is used twice (hole {:?})",
                h.seq, h.id
            )));
        }
        if !h.e1_mm.iter().all(|v| v.is_finite()) || !h.stack_mm.is_finite() {
            return Err(JournalError::InvalidPlan(format!(
                "hole {:?}: a rail position or the stack is not finite",
                h.id
            )));
        }
    }
    Ok(())
}

/// The first difference between the recorded plan and a new one, if any.
fn plan_difference(stored: &[PlannedRow], new: &[PlannedRow]) -> Option<String> {
    for s in stored {
        match new.iter().find(|n| n.id == s.id) {
            None => {
                return Some(format!(
                    "hole {:?} is in the journal but not in the new plan",
                    s.id
                ));
            }
            Some(n) if n != s => {
                let what = if n.seq != s.seq {
                    format!("seq {} in the journal, {} in the new plan", s.seq, n.seq)
                } else if n.master != s.master {
                    format!(
                        "master robot {} in the journal, {} in the new plan",
                        s.master.number(),
                        n.master.number()
                    )
                } else if n.e1_mm != s.e1_mm {
                    format!(
                        "rail positions {:?} mm in the journal, {:?} mm in the new plan",
                        s.e1_mm, n.e1_mm
                    )
                } else if n.fastener != s.fastener {
                    format!(
                        "fastener {:?} in the journal, {:?} in the new plan",
                        s.fastener, n.fastener
                    )
                } else {
                    format!(
                        "stack {} mm in the journal, {} mm in the new plan",
                        s.stack_mm, n.stack_mm
                    )
                };
                return Some(format!("hole {:?}: {what}", s.id));
            }
            Some(_) => {}
        }
    }
    new.iter()
        .find(|n| !stored.iter().any(|s| s.id == n.id))
        .map(|n| format!("hole {:?} is in the new plan but not in the journal", n.id))
}

fn hole_state(tx: &Transaction<'_>, id: &str) -> Result<(HoleState, u32), JournalError> {
    let row: Option<(String, u32)> = tx
        .query_row(
            "SELECT state, drill_count FROM holes WHERE id = ?1",
            [id],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .optional()?;
    let (state, drill_count) = row.ok_or_else(|| JournalError::UnknownHole(id.to_owned()))?;
    Ok((state.parse()?, drill_count))
}

/// The steps of hole `id`'s current attempt (after its last redo), oldest
/// first: what the step rules look at.
fn step_log(tx: &Transaction<'_>, id: &str) -> Result<Vec<(Step, Phase)>, JournalError> {
    let mut stmt = tx.prepare_cached(
        "SELECT step, phase FROM steps WHERE hole_id = ?1 AND id > \
         (SELECT coalesce(redo_after_step, 0) FROM holes WHERE id = ?1) ORDER BY id",
    )?;
    let mut rows = stmt.query([id])?;
    let mut out = Vec::new();
    while let Some(row) = rows.next()? {
        let step: String = row.get(0)?;
        let phase: String = row.get(1)?;
        out.push((step.parse()?, phase.parse()?));
    }
    Ok(out)
}

fn insert_step(
    tx: &Transaction<'_>,
    id: &str,
    step: Step,
    phase: Phase,
    detail: &str,
) -> Result<(), JournalError> {
    tx.execute(
        &format!(
            "INSERT INTO steps (hole_id, step, phase, at, detail) VALUES (?1, ?2, ?3, {NOW}, ?4)"
        ),
        params![id, step.as_str(), phase.as_str(), detail],
    )?;
    Ok(())
}

/// Checks that `step` is the open step of an in-progress hole; returns its
/// drill count.
fn check_open(
    tx: &Transaction<'_>,
    id: &str,
    step: Step,
    action: &str,
) -> Result<u32, JournalError> {
    let (state, drill_count) = hole_state(tx, id)?;
    if state != HoleState::InProgress {
        return Err(illegal(
            id,
            action,
            format!("the hole is {state}, not in_progress"),
        ));
    }
    match step_log(tx, id)?.last() {
        Some(&(s, Phase::Begun)) if s == step => Ok(drill_count),
        Some(&(s, Phase::Begun)) => Err(illegal(
            id,
            action,
            format!("the open step is {s}, not {step}"),
        )),
        _ => Err(illegal(
            id,
            action,
            format!("step {step} has not begun (no step is open)"),
        )),
    }
}

/// The step-order rules of [`Journal::begin_step`]; `Err` says why not.
fn check_begin(step: Step, drill_count: u32, log: &[(Step, Phase)]) -> Result<(), String> {
    if let Some((open, Phase::Begun)) = log.last() {
        return Err(format!(
            "step {open} is still open (begun, neither finished nor failed)"
        ));
    }
    let has = |s: Step, p: Phase| log.iter().any(|&(x, y)| x == s && y == p);
    let drilled = drill_count > 0;
    if drilled && has(Step::Unclamp, Phase::Done) {
        return Err("the hole was unclamped after drilling; only complete_hole may follow".into());
    }
    match step {
        Step::Approach | Step::Reference | Step::FootChange | Step::Normal | Step::Clamp
            if drilled =>
        {
            Err(format!(
                "drilling has begun on this hole; {step} may not follow it"
            ))
        }
        Step::Drill if drilled => Err(format!(
            "the hole has already been drilled (drill_count {drill_count}); a hole is never drilled twice"
        )),
        Step::Countersink | Step::Insert | Step::Rivet => {
            if !has(Step::Drill, Phase::Done) {
                return Err("the drill step is not done".into());
            }
            if let Some(&(later, _)) = log.iter().find(|&&(x, _)| x.is_irreversible() && x >= step)
            {
                return Err(format!(
                    "{later} has already begun on this hole; {step} may not follow it"
                ));
            }
            if step == Step::Rivet && !has(Step::Insert, Phase::Done) {
                return Err("the insert step is not done".into());
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// The records as CSV (RFC 4180): a header of every column
/// ([`HOLE_COLUMNS`]), one line per hole; empty fields for NULL. (The JSON
/// form is the records' serde form: one object per hole, its keys the
/// columns in table order.)
pub fn to_csv(records: &[HoleRecord]) -> String {
    let mut out = HOLE_COLUMNS.join(",");
    out.push_str("\r\n");
    for r in records {
        // A HoleRecord always serialises to an object (no maps, no custom
        // Serialize); its keys are the columns.
        let object = match serde_json::to_value(r) {
            Ok(Value::Object(o)) => o,
            _ => serde_json::Map::new(),
        };
        let fields: Vec<String> = HOLE_COLUMNS
            .iter()
            .map(|c| match object.get(*c) {
                None | Some(Value::Null) => String::new(),
                Some(Value::String(s)) => csv_field(s),
                Some(other) => csv_field(&other.to_string()),
            })
            .collect();
        out.push_str(&fields.join(","));
        out.push_str("\r\n");
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Every field measured, none with the value of another.
    fn every_measurement() -> Measurements {
        Measurements {
            e1_robot1_mm: Some(1.5),
            e1_robot2_mm: Some(2.5),
            corrected: Some([3.0, 4.0, 5.0]),
            normal: Some([0.0, 0.6, 0.8]),
            normal_deviation_deg: Some(0.25),
            clamp_force_robot1_n: Some(1001.0),
            clamp_force_robot2_n: Some(999.0),
            stack_mm: Some(3.25),
            drill_depth_mm: Some(3.5),
            countersink_depth_mm: Some(0.75),
            fastener: Some("NAS1097AD5".into()),
            rivet_energy_j: Some(12.5),
            tool_serial: Some("DRL-1".into()),
            head_serial: Some("HEAD-2".into()),
            slave_normal_deviation_deg: Some(0.015625),
            truth_position_mm: Some(0.125),
            truth_normal_deg: Some(0.0625),
            truth_slave_position_mm: Some(0.375),
            truth_slave_normal_deg: Some(0.03125),
            truth_coaxiality_mm: Some(0.0875),
            truth_coaxiality_deg: Some(0.046875),
        }
    }

    #[test]
    fn the_column_list_agrees_with_the_table_the_record_and_the_measurements() {
        let dir = tempfile::tempdir().unwrap();
        let j = Journal::open(&dir.path().join("journal.sqlite")).unwrap();
        let table: Vec<String> = {
            let mut stmt = j
                .conn
                .prepare("SELECT name FROM pragma_table_info('holes') ORDER BY cid")
                .unwrap();
            stmt.query_map([], |r| r.get(0))
                .unwrap()
                .collect::<Result<_, _>>()
                .unwrap()
        };
        assert_eq!(table, HOLE_COLUMNS);

        // The record's serde form has exactly the columns, in table order.
        let record = HoleRecord {
            id: "H1".into(),
            seq: 0,
            state: HoleState::Planned,
            master: RobotId::One,
            e1_robot1_mm: None,
            e1_robot2_mm: None,
            corrected_x: None,
            corrected_y: None,
            corrected_z: None,
            normal_x: None,
            normal_y: None,
            normal_z: None,
            normal_deviation_deg: None,
            clamp_force_robot1_n: None,
            clamp_force_robot2_n: None,
            stack_mm: None,
            drill_depth_mm: None,
            countersink_depth_mm: None,
            fastener: None,
            rivet_energy_j: None,
            result: None,
            drill_count: 0,
            started_at: None,
            finished_at: None,
            tool_serial: None,
            head_serial: None,
            slave_normal_deviation_deg: None,
            truth_position_mm: None,
            truth_normal_deg: None,
            truth_slave_position_mm: None,
            truth_slave_normal_deg: None,
            truth_coaxiality_mm: None,
            truth_coaxiality_deg: None,
            disposition: None,
            disposition_by: None,
            disposition_at: None,
            disposition_reason: None,
            redo_after_step: None,
        };
        let text = serde_json::to_string(&record).unwrap();
        let at: Vec<usize> = HOLE_COLUMNS
            .iter()
            .map(|c| {
                text.find(&format!("\"{c}\":"))
                    .unwrap_or_else(|| panic!("{c} missing in {text}"))
            })
            .collect();
        assert!(
            at.windows(2).all(|w| w[0] < w[1]),
            "not in table order: {text}"
        );
        let object = serde_json::to_value(&record).unwrap();
        assert_eq!(object.as_object().unwrap().len(), HOLE_COLUMNS.len());

        // The measured fields are the serde fields, and each writes columns of the table.
        let m = every_measurement();
        let names: Vec<&str> = m.fields().iter().map(|(n, _)| *n).collect();
        let serde_names: Vec<String> = serde_json::to_value(&m)
            .unwrap()
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, serde_names);
        let columns = m.columns();
        assert_eq!(columns.len(), 25);
        for (c, _) in &columns {
            assert!(
                HOLE_COLUMNS.contains(&c.as_str()),
                "{c} is not a column of holes"
            );
        }
        assert!(Measurements::default().columns().is_empty());
        assert_eq!(Measurements::default().to_detail(), json!({}));
    }

    #[test]
    fn the_detail_and_the_columns_carry_what_was_measured() {
        let m = every_measurement();
        let detail = m.to_detail();
        assert_eq!(detail, serde_json::to_value(&m).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::open(&dir.path().join("journal.sqlite")).unwrap();
        j.plan_holes(&[PlannedRow {
            id: "H1".into(),
            seq: 0,
            master: RobotId::Two,
            e1_mm: [1.0, 2.0],
            fastener: "NAS1097AD4".into(),
            stack_mm: 4.0,
        }])
        .unwrap();
        j.begin_step("H1", Step::Clamp, &json!({})).unwrap();
        j.finish_step("H1", Step::Clamp, &m).unwrap();
        let h = j.hole("H1").unwrap();
        let record = serde_json::to_value(&h).unwrap();
        for (name, value) in m.fields() {
            match value {
                Measured::Vector(Some(v)) => {
                    for (axis, c) in ["x", "y", "z"].iter().zip(v) {
                        assert_eq!(record[format!("{name}_{axis}")], json!(c), "{name}_{axis}");
                    }
                }
                other => assert_eq!(Some(record[name].clone()), other.to_json(), "{name}"),
            }
        }
        // A later step that measures nothing leaves every column as it was.
        j.begin_step("H1", Step::Drill, &json!({})).unwrap();
        j.finish_step("H1", Step::Drill, &Measurements::default())
            .unwrap();
        let h = HoleRecord {
            drill_count: 1,
            ..h
        };
        assert_eq!(j.hole("H1").unwrap(), h);
        // One non-finite value refuses the whole step, naming the field.
        j.begin_step("H1", Step::Countersink, &json!({})).unwrap();
        let bad = Measurements {
            normal: Some([0.0, f64::NAN, 1.0]),
            ..m.clone()
        };
        let e = j.finish_step("H1", Step::Countersink, &bad).unwrap_err();
        assert!(e.to_string().contains("normal is [0.0, NaN, 1.0]"), "{e}");
        let bad = Measurements {
            stack_mm: Some(f64::INFINITY),
            ..Measurements::default()
        };
        let e = j.finish_step("H1", Step::Countersink, &bad).unwrap_err();
        assert!(e.to_string().contains("stack_mm is inf"), "{e}");
        assert_eq!(j.hole("H1").unwrap(), h);
    }

    #[test]
    fn a_state_reads_and_writes_as_its_name() {
        for s in HoleState::ALL {
            assert_eq!(serde_json::to_value(s).unwrap(), json!(s.as_str()));
            assert_eq!(s.as_str().parse::<HoleState>().unwrap(), s);
        }
    }

    #[test]
    fn a_row_that_does_not_read_as_a_hole_is_named_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        let mut j = Journal::open(&path).unwrap();
        j.plan_holes(&[PlannedRow {
            id: "H1".into(),
            seq: 0,
            master: RobotId::One,
            e1_mm: [1.0, 2.0],
            fastener: "NAS1097AD5".into(),
            stack_mm: 4.0,
        }])
        .unwrap();
        j.conn
            .execute("UPDATE holes SET stack_mm = 'thick' WHERE id = 'H1'", [])
            .unwrap();
        let e = j.holes().unwrap_err();
        assert!(matches!(e, JournalError::Corrupt(_)), "{e:?}");
        assert!(e.to_string().contains("\"H1\""), "{e}");
        j.conn
            .execute("UPDATE holes SET stack_mm = 9e999 WHERE id = 'H1'", [])
            .unwrap();
        let e = j.hole("H1").unwrap_err();
        assert!(e.to_string().contains("column stack_mm holds inf"), "{e}");
    }

    #[test]
    fn reading_never_creates_or_writes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        assert!(Journal::open_for_reading(&path).is_err());
        assert!(!path.exists(), "a reader created the file");
        std::fs::write(&path, b"").unwrap();
        assert!(matches!(
            Journal::open_for_reading(&path),
            Err(JournalError::NotAJournal { .. })
        ));
        std::fs::remove_file(&path).unwrap();
        let mut w = Journal::open(&path).unwrap();
        w.plan_holes(&[PlannedRow {
            id: "H1".into(),
            seq: 0,
            master: RobotId::One,
            e1_mm: [1.0, 2.0],
            fastener: "NAS1097AD5".into(),
            stack_mm: 4.0,
        }])
        .unwrap();
        let mut r = Journal::open_for_reading(&path).unwrap();
        assert_eq!(r.holes().unwrap().len(), 1);
        assert!(r.set_meta("x", "y").is_err(), "a reader wrote");
        // The writer goes on while the reader is open.
        w.set_meta("x", "y").unwrap();
        assert_eq!(r.get_meta("x").unwrap().as_deref(), Some("y"));
    }

    #[test]
    fn a_version_1_journal_is_upgraded_and_keeps_its_holes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        {
            // A version 1 journal as an older build wrote it.
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(SCHEMA).unwrap();
            conn.pragma_update(None, "user_version", 1).unwrap();
            conn.execute(
                "INSERT INTO holes (id, seq, master) VALUES ('H1', 0, 1)",
                [],
            )
            .unwrap();
        }
        let mut j = Journal::open(&path).unwrap();
        assert_eq!(j.holes().unwrap().len(), 1);
        j.log_event("command", r#"{"command":"hold"}"#).unwrap();
        let events = j.events().unwrap();
        assert_eq!(events.len(), 1);
        assert_eq!(events[0].1, "command");
        assert!(j.log_event("command", "not json").is_err());
        drop(j);
        let j = Journal::open(&path).unwrap();
        assert_eq!(j.events().unwrap().len(), 1);
        let v: i64 = j
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, SCHEMA_VERSION);
    }

    #[test]
    fn a_version_2_journal_is_read_as_it_is_and_upgraded_with_its_steps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        {
            // A version 2 journal as an older build wrote it, one step logged.
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(SCHEMA).unwrap();
            conn.execute_batch(SCHEMA_V2).unwrap();
            conn.pragma_update(None, "user_version", 2).unwrap();
            conn.execute(
                "INSERT INTO holes (id, seq, master, state) VALUES ('H1', 0, 1, 'in_progress')",
                [],
            )
            .unwrap();
            conn.execute(
                "INSERT INTO steps (hole_id, step, phase, at, detail) \
                 VALUES ('H1', 'approach', 'begun', '2026-01-01T00:00:00.000Z', '{}')",
                [],
            )
            .unwrap();
            // The old CHECK refuses the new step.
            assert!(
                conn.execute(
                    "INSERT INTO steps (hole_id, step, phase, at) \
                     VALUES ('H1', 'foot_change', 'begun', 'x')",
                    [],
                )
                .is_err()
            );
        }
        // A reader neither upgrades it nor fails on the missing truth columns.
        let r = Journal::open_for_reading(&path).unwrap();
        let h = r.hole("H1").unwrap();
        assert_eq!(h.truth_coaxiality_mm, None);
        drop(r);
        let v: i64 = Connection::open(&path)
            .unwrap()
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, 2, "a reader upgraded the journal");

        assert!(!seal_path(&path).exists());
        let mut j = Journal::open(&path).unwrap();
        // The upgrade seals it, and it opens sealed from then on.
        assert!(seal_path(&path).exists());
        let steps = j.steps("H1").unwrap();
        assert_eq!(steps.len(), 1);
        assert_eq!(steps[0].step, Step::Approach);
        j.finish_step("H1", Step::Approach, &Measurements::default())
            .unwrap();
        j.begin_step("H1", Step::FootChange, &json!({})).unwrap();
        j.finish_step(
            "H1",
            Step::FootChange,
            &Measurements {
                truth_coaxiality_mm: Some(0.05),
                ..Measurements::default()
            },
        )
        .unwrap();
        assert_eq!(j.hole("H1").unwrap().truth_coaxiality_mm, Some(0.05));
        let steps = j.steps("H1").unwrap();
        assert_eq!(steps.len(), 4);
        assert!(steps.windows(2).all(|w| w[0].seq < w[1].seq));
    }

    /// A version 4 journal as the build before version 5 wrote it: sealed,
    /// one hole done, one needing inspection, one planned, their steps, an
    /// event and a meta value.
    fn version_4_journal(path: &Path) {
        let mut conn = Connection::open(path).unwrap();
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        let tx = conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .unwrap();
        tx.execute_batch(SCHEMA).unwrap();
        tx.execute_batch(SCHEMA_V2).unwrap();
        tx.execute_batch(SCHEMA_V3).unwrap();
        tx.execute_batch(
            "INSERT INTO holes (id, seq, master, state, drill_count, result, truth_position_mm)
                 VALUES ('H1', 0, 1, 'done', 1, 'ok', 0.125),
                        ('H2', 1, 2, 'needs_inspection', 1, NULL, NULL),
                        ('H3', 2, 1, 'planned', 0, NULL, NULL);
             INSERT INTO steps (hole_id, step, phase, at, detail) VALUES
                 ('H1', 'drill', 'begun', '2026-01-01T00:00:00.000Z', '{}'),
                 ('H1', 'drill', 'done', '2026-01-01T00:00:01.000Z', '{\"truth_position_mm\":0.125}'),
                 ('H2', 'drill', 'begun', '2026-01-01T00:00:02.000Z', '{}'),
                 ('H2', 'drill', 'failed', '2026-01-01T00:00:03.000Z', '{\"reason\":\"stall\"}');
             INSERT INTO events (at, kind, detail) VALUES
                 ('2026-01-01T00:00:04.000Z', 'command', '{\"command\":\"hold\"}');
             INSERT INTO meta (key, value) VALUES ('program', 'panel.csv');",
        )
        .unwrap();
        tx.pragma_update(None, "user_version", 4).unwrap();
        let first = SealState {
            commits: 1,
            content: seal::compute(&tx).unwrap(),
        };
        seal::record(&tx, &first).unwrap();
        seal_then_commit(tx, path, None, &first).unwrap();
    }

    #[test]
    fn a_version_4_journal_is_checked_upgraded_and_keeps_every_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        version_4_journal(&path);
        // A reader checks its seal and reads it as it is.
        let r = Journal::open_for_reading(&path).unwrap();
        assert_eq!(r.version, 4);
        let old_holes = r.holes().unwrap();
        let old_steps: Vec<StepRecord> = ["H1", "H2", "H3"]
            .iter()
            .flat_map(|id| r.steps(id).unwrap())
            .collect();
        let old_events = r.events().unwrap();
        assert_eq!(old_holes.len(), 3);
        assert_eq!(old_holes[0].truth_position_mm, Some(0.125));
        assert_eq!(old_holes[1].disposition, None);
        drop(r);

        let mut j = Journal::open(&path).unwrap();
        let v: i64 = j
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, SCHEMA_VERSION);
        assert_eq!(j.holes().unwrap(), old_holes, "every hole, every column");
        let steps: Vec<StepRecord> = ["H1", "H2", "H3"]
            .iter()
            .flat_map(|id| j.steps(id).unwrap())
            .collect();
        assert_eq!(steps, old_steps);
        assert_eq!(j.events().unwrap(), old_events);
        assert_eq!(j.get_meta("program").unwrap().as_deref(), Some("panel.csv"));
        let fk: i64 = j
            .conn
            .query_row("PRAGMA foreign_keys", [], |r| r.get(0))
            .unwrap();
        assert_eq!(fk, 1, "foreign keys enforced again after the upgrade");
        // The new state and columns work on the upgraded journal.
        j.dispose(
            "H2",
            Disposition::Scrap,
            "cracked at the edge",
            "ana (operator, hmi)",
        )
        .unwrap();
        assert_eq!(j.hole("H2").unwrap().state, HoleState::Scrapped);
        drop(j);
        // Sealed again: it opens, for writing and for reading.
        let j = Journal::open(&path).unwrap();
        assert_eq!(j.hole("H2").unwrap().disposition, Some(Disposition::Scrap));
        drop(j);
        assert_eq!(
            Journal::open_for_reading(&path)
                .unwrap()
                .holes()
                .unwrap()
                .len(),
            3
        );
    }

    #[test]
    fn a_version_4_journal_that_does_not_match_its_seal_is_not_upgraded() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.sqlite");
        version_4_journal(&path);
        Connection::open(&path)
            .unwrap()
            .execute("UPDATE holes SET state = 'done' WHERE id = 'H2'", [])
            .unwrap();
        let e = Journal::open(&path).unwrap_err();
        assert!(matches!(e, JournalError::Tampered { .. }), "{e}");
        let v: i64 = Connection::open(&path)
            .unwrap()
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, 4, "a refused journal is left as it was");
    }

    #[test]
    fn reasons_are_checked_and_dispositions_parse_by_name() {
        assert!(check_reason("ok").is_ok());
        assert!(check_reason("two\nlines\twith a tab").is_ok());
        for bad in ["", " \t\n", "a\u{0}b", "\u{1b}[31m"] {
            assert!(check_reason(bad).is_err(), "{bad:?}");
        }
        for d in Disposition::ALL {
            assert_eq!(Disposition::parse(&d.as_str().to_uppercase()), Some(d));
            assert_eq!(serde_json::to_value(d).unwrap(), json!(d.as_str()));
        }
        assert_eq!(Disposition::parse("keep"), None);
    }
}
