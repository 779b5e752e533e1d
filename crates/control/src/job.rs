//! The job: which program the cell drills on which panel, chosen by an
//! operator at Idle ([`JobRequest`], checked by [`PanelSerial`]), what the
//! cell shows while it runs ([`Progress`]: remaining time and ETA) and when
//! it ends ([`RunSummary`]).
//!
//! The hub carries a request to whoever offered the jobs
//! ([`crate::Hub::offer_jobs`]), which loads it (reads the program, plans
//! it, opens the panel's journal) and answers with the job's description or
//! why it cannot: the operator hears the answer, and the audit trail keeps
//! it.

use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot};

use crate::users::Role;

/// Longest panel serial.
pub const MAX_SERIAL: usize = 64;

/// Most programs offered at once (a folder holding more is cut at this
/// many, in name order).
pub const MAX_PROGRAMS: usize = 1000;

/// A panel's serial number: the name of its journal, so limited to what is
/// safe as a file name on every system: 1 to [`MAX_SERIAL`] ASCII letters,
/// digits, `-`, `_` and `.`, beginning with a letter or a digit.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct PanelSerial(String);

/// Why a panel serial was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
pub enum SerialError {
    /// Empty, or only blanks.
    #[error("panel serial: empty: give the serial on the panel's label")]
    Empty,
    /// Longer than [`MAX_SERIAL`].
    #[error("panel serial: {0} characters, at most {MAX_SERIAL}")]
    TooLong(usize),
    /// A character outside the allowed set, at a 1-based position.
    #[error(
        "panel serial: character {position} ({found:?}) is not allowed: use letters, digits, '-', '_' and '.', beginning with a letter or digit"
    )]
    BadCharacter {
        /// Where (1-based, in characters).
        position: usize,
        /// The character.
        found: char,
    },
}

impl PanelSerial {
    /// Checks a serial as typed; blanks around it are dropped.
    ///
    /// # Errors
    /// [`SerialError`] naming the first fault.
    pub fn parse(text: &str) -> Result<PanelSerial, SerialError> {
        let t = text.trim();
        if t.is_empty() {
            return Err(SerialError::Empty);
        }
        let n = t.chars().count();
        if n > MAX_SERIAL {
            return Err(SerialError::TooLong(n));
        }
        for (i, c) in t.chars().enumerate() {
            let ok = c.is_ascii_alphanumeric() || (i > 0 && matches!(c, '-' | '_' | '.'));
            if !ok {
                return Err(SerialError::BadCharacter {
                    position: i + 1,
                    found: c,
                });
            }
        }
        Ok(PanelSerial(t.to_string()))
    }

    /// The serial.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The name of the panel's journal file, `<serial>.sqlite`.
    pub fn journal_file_name(&self) -> String {
        format!("{}.sqlite", self.0)
    }
}

impl std::fmt::Display for PanelSerial {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for PanelSerial {
    type Error = SerialError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        PanelSerial::parse(&s)
    }
}

impl From<PanelSerial> for String {
    fn from(s: PanelSerial) -> String {
        s.0
    }
}

/// An operator's choice of job: a program from those offered, for a panel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobRequest {
    /// The program's name, as offered ([`crate::Snapshot::programs_offered`]).
    pub program: String,
    /// The panel's serial.
    pub panel_serial: PanelSerial,
}

/// A request on its way to the job loader, with the channel its answer goes
/// back on: `Ok` with a line describing the loaded job, or why it was not
/// loaded.
#[derive(Debug)]
pub struct JobTicket {
    /// What was asked for.
    pub request: JobRequest,
    /// The answer.
    pub reply: oneshot::Sender<Result<String, String>>,
}

/// The receiving end of the operator's job requests
/// ([`crate::Hub::offer_jobs`]).
pub type JobRequests = mpsc::Receiver<JobTicket>;

/// Why a job request was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
pub enum JobRefusal {
    /// The user lacks the operator role.
    #[error("job refused: user \"{user}\" does not have the operator role")]
    NotOperator {
        /// The user.
        user: String,
    },
    /// This cell takes no job choices (it was started with one program).
    #[error("job refused: this cell was started with one program and takes no other")]
    NotOffered,
    /// A job is loaded or running: it must end first (Abort ends a loaded
    /// one before its Start).
    #[error(
        "job refused: the cell is {state} with a job loaded: it ends first (Abort ends one not started)"
    )]
    NotNow {
        /// The state's name.
        state: String,
    },
    /// Another operator's request is with the loader.
    #[error("job refused: another job is being loaded: wait for its answer")]
    Busy,
    /// The program is not among those offered.
    #[error("job refused: program \"{program}\" is not offered: choose one of the list")]
    UnknownProgram {
        /// The name asked for.
        program: String,
    },
    /// The loader could not load it (the program does not plan, the
    /// panel's journal holds another program, every hole is done, ...).
    #[error("job refused: {why}")]
    NotLoaded {
        /// The loader's reason.
        why: String,
    },
}

impl JobRefusal {
    /// Refused for `who`'s role, when it is not an operator's.
    pub(crate) fn role(user: &str, role: Role) -> Option<JobRefusal> {
        (role != Role::Operator).then(|| JobRefusal::NotOperator {
            user: user.to_string(),
        })
    }
}

/// How far the job is and when it will end, as the runner estimates it
/// after each hole.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Holes still to work (planned, not yet begun).
    pub remaining_holes: u32,
    /// Time still needed for them (s): `remaining_holes` times the mean
    /// cycle time of the holes worked so far in this run, or the plan's
    /// estimate before the first one.
    pub remaining_s: f64,
    /// When the job would end at that rate (microseconds since the Unix
    /// epoch), holds not counted.
    pub eta_us: u64,
    /// Whether `remaining_s` comes from measured cycle times (`true`) or the
    /// plan's estimate (`false`).
    pub measured: bool,
}

impl Progress {
    /// The estimate at `now_us` for `remaining_holes`, from the cycle times
    /// measured in this run (`worked` holes in `worked_s`), else from the
    /// plan's `planned_s_per_hole`.
    pub fn estimate(
        remaining_holes: u32,
        worked: u32,
        worked_s: f64,
        planned_s_per_hole: f64,
        now_us: u64,
    ) -> Progress {
        let measured = worked > 0 && worked_s.is_finite() && worked_s >= 0.0;
        let per_hole = if measured {
            worked_s / f64::from(worked)
        } else if planned_s_per_hole.is_finite() && planned_s_per_hole >= 0.0 {
            planned_s_per_hole
        } else {
            0.0
        };
        let remaining_s = per_hole * f64::from(remaining_holes);
        Progress {
            remaining_holes,
            remaining_s,
            eta_us: now_us.saturating_add((remaining_s * 1e6) as u64),
            measured,
        }
    }
}

/// A figure's mean and largest value (geom's, the cell's one type for it).
pub use geom::summary::MeanMax;

/// What a run did, published when it ends and shown until the next job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// How it ended ("finished", "aborted", "faulted", "held ...").
    pub outcome: String,
    /// The hole counts at the end.
    pub counts: crate::state::Counts,
    /// Holes worked in this run (done or failed at drilling).
    pub holes_worked: u32,
    /// Wall time of the run's hole loop (s), waits for Start included.
    pub wall_s: f64,
    /// Cycle time per hole worked in this run (s).
    pub cycle_s: Option<MeanMax>,
    /// Robot link response time (ms): mean and largest.
    pub response_ms: Option<MeanMax>,
    /// Position error of the master's (drilling) tool at the holes (mm),
    /// where the cell can tell it: on the twin, against its ground truth
    /// (`accuracy_source`).
    pub master_position_mm: Option<MeanMax>,
    /// The same for the slave's tool on the far side (mm).
    pub slave_position_mm: Option<MeanMax>,
    /// Coaxiality of the two tools at the holes (mm): the slave's axis
    /// from the master's tool point, where known.
    pub coaxiality_mm: Option<MeanMax>,
    /// Where the position and coaxiality figures come from ("the twin's
    /// ground truth", with what the twin leaves out), or why they are
    /// absent ("not known to the cell: measured at inspection").
    pub accuracy_source: String,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn serials_are_file_names_and_faults_are_named() {
        let s = PanelSerial::parse("  WS-1024_b.3 ").unwrap();
        assert_eq!(s.as_str(), "WS-1024_b.3");
        assert_eq!(s.journal_file_name(), "WS-1024_b.3.sqlite");
        assert_eq!(PanelSerial::parse(" "), Err(SerialError::Empty));
        for (bad, position, found) in [
            ("../etc", 1, '.'),
            ("a/b", 2, '/'),
            ("-x", 1, '-'),
            ("ab c", 3, ' '),
            ("Ü1", 1, 'Ü'),
            ("a\\b", 2, '\\'),
        ] {
            assert_eq!(
                PanelSerial::parse(bad),
                Err(SerialError::BadCharacter { position, found }),
                "{bad}"
            );
        }
        let long = "a".repeat(MAX_SERIAL + 1);
        assert_eq!(
            PanelSerial::parse(&long),
            Err(SerialError::TooLong(MAX_SERIAL + 1))
        );
        assert!(PanelSerial::parse(&"a".repeat(MAX_SERIAL)).is_ok());
        let e = PanelSerial::parse("a/b").unwrap_err().to_string();
        assert!(e.contains("character 2 ('/')"), "{e}");
        // Its JSON form is checked too.
        assert!(serde_json::from_str::<PanelSerial>("\"../x\"").is_err());
        let back: PanelSerial = serde_json::from_str("\"P-7\"").unwrap();
        assert_eq!(back.as_str(), "P-7");
    }

    proptest::proptest! {
        #[test]
        fn an_accepted_serial_is_a_plain_file_name(text in ".{0,80}") {
            if let Ok(s) = PanelSerial::parse(&text) {
                let name = s.journal_file_name();
                let p = std::path::Path::new(&name);
                proptest::prop_assert_eq!(p.components().count(), 1);
                proptest::prop_assert!(!name.starts_with('.'));
                proptest::prop_assert!(s.as_str().len() <= MAX_SERIAL);
            }
        }
    }

    #[test]
    fn the_estimate_uses_measured_cycles_once_there_are_some() {
        let p = Progress::estimate(10, 0, 0.0, 30.0, 1_000_000);
        assert!(!p.measured);
        assert_eq!(p.remaining_s, 300.0);
        assert_eq!(p.eta_us, 301_000_000);
        let p = Progress::estimate(10, 4, 100.0, 30.0, 0);
        assert!(p.measured);
        assert_eq!(p.remaining_s, 250.0);
        let p = Progress::estimate(0, 4, 100.0, 30.0, 5);
        assert_eq!((p.remaining_s, p.eta_us), (0.0, 5));
        let p = Progress::estimate(3, 0, 0.0, f64::NAN, 5);
        assert_eq!(p.remaining_s, 0.0, "no estimate is no time, not NaN");
    }

    #[test]
    fn mean_and_max_skip_non_finite_values() {
        assert_eq!(MeanMax::of([]), None);
        assert_eq!(MeanMax::of([f64::NAN]), None);
        let m = MeanMax::of([1.0, f64::NAN, 3.0]).unwrap();
        assert_eq!((m.mean, m.max), (2.0, 3.0));
    }
}
