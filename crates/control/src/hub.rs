//! The hub between the runner and the operator interfaces: the published
//! snapshot, the operator commands with their role and state checks, and the
//! audit trail.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::job::{JobRefusal, JobRequest, JobRequests, JobTicket, MAX_PROGRAMS};
use crate::state::{Alarm, AlarmState, CellState, HoleStatus, OperatingMode, Snapshot};
use crate::users::Role;

/// An operator command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Command {
    /// Begin the program (from Idle).
    Start,
    /// Stop after the hole in progress, in the safe state.
    Hold,
    /// Continue after a Hold.
    Resume,
    /// End the run in the safe state (the journal stays resumable).
    Abort,
}

impl Command {
    /// Every command.
    pub const ALL: [Command; 4] = [
        Command::Start,
        Command::Hold,
        Command::Resume,
        Command::Abort,
    ];

    /// The command's name ("start", "hold", "resume", "abort").
    pub fn as_str(self) -> &'static str {
        match self {
            Command::Start => "start",
            Command::Hold => "hold",
            Command::Resume => "resume",
            Command::Abort => "abort",
        }
    }

    /// Parses a name, any case.
    pub fn parse(name: &str) -> Option<Command> {
        Command::ALL
            .into_iter()
            .find(|c| c.as_str().eq_ignore_ascii_case(name))
    }

    /// The state this command leads to from `from`, or `None` when it is not
    /// allowed there.
    pub fn transition(self, from: CellState) -> Option<CellState> {
        use CellState::*;
        match (self, from) {
            (Command::Start, Idle) => Some(Running),
            (Command::Hold, Running) => Some(Holding),
            (Command::Resume, Held | Holding) => Some(Running),
            (Command::Abort, Idle | Running | Holding | Held) => Some(Aborting),
            _ => None,
        }
    }
}

/// Who sends a command, and through what.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Identity {
    /// User name ("" for anonymous).
    pub user: String,
    /// The role the user logged in with.
    pub role: Role,
    /// The interface: "hmi", "opcua" or "local" (the controller's own console).
    pub channel: String,
}

impl Identity {
    /// The controller's own console (an interrupt on the terminal): operator rights.
    pub fn local() -> Identity {
        Identity {
            user: "console".to_string(),
            role: Role::Operator,
            channel: "local".to_string(),
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
pub enum Refusal {
    /// The user lacks the operator role.
    #[error("{command} refused: user \"{user}\" does not have the operator role")]
    NotOperator {
        /// The command's name.
        command: String,
        /// The user.
        user: String,
    },
    /// The command does not apply in the cell's state.
    #[error("{command} refused: the cell is {state}")]
    NotNow {
        /// The command's name.
        command: String,
        /// The state's name.
        state: String,
    },
    /// Start or Abort while no job is loaded (jobs are chosen at Idle:
    /// [`Hub::offer_jobs`]).
    #[error("{command} refused: no job is loaded: choose a program and the panel serial first")]
    NoJob {
        /// The command's name.
        command: String,
    },
    /// Start or Resume while the cell may not move: an E-stop pressed, a
    /// guard open, a robot in a manual mode ([`Snapshot::not_ready`]).
    #[error("{command} refused: {why}")]
    NotReady {
        /// The command's name.
        command: String,
        /// What stands in the way and what to do about it.
        why: String,
    },
}

/// Why an alarm's acknowledgement was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
#[non_exhaustive]
pub enum AckRefusal {
    /// The user lacks the operator role.
    #[error("acknowledge refused: user \"{user}\" does not have the operator role")]
    NotOperator {
        /// The user.
        user: String,
    },
    /// No such alarm (or it has left the list).
    #[error("acknowledge refused: there is no alarm {id}")]
    Unknown {
        /// The alarm asked for.
        id: u64,
    },
    /// Acknowledged before.
    #[error("acknowledge refused: alarm {id} was acknowledged by {by}")]
    Already {
        /// The alarm.
        id: u64,
        /// Who acknowledged it.
        by: String,
    },
}

/// Why an operator's disposition of a hole was refused ([`Hub::dispose`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
#[non_exhaustive]
pub enum DisposeRefusal {
    /// The user lacks the operator role.
    #[error("disposition of hole {hole} refused: user \"{user}\" does not have the operator role")]
    NotOperator {
        /// The hole.
        hole: String,
        /// The user.
        user: String,
    },
    /// The reason is missing, too long or holds control characters.
    #[error("disposition of hole {hole} refused: {why}")]
    BadReason {
        /// The hole.
        hole: String,
        /// What is wrong with it.
        why: String,
    },
    /// The cell has no journal to record it in (yet).
    #[error("disposition of hole {hole} refused: {why}")]
    NoJournal {
        /// The hole.
        hole: String,
        /// Why there is none.
        why: String,
    },
    /// The hole is not in the journal's plan.
    #[error("disposition of hole {hole} refused: there is no hole {hole} in the plan")]
    UnknownHole {
        /// The hole.
        hole: String,
    },
    /// The hole does not need inspection (only such a hole is disposed of).
    #[error("disposition of hole {hole} refused: {why}")]
    NotNeedsInspection {
        /// The hole.
        hole: String,
        /// Its state, said in words.
        why: String,
    },
    /// The journal could not be read or written.
    #[error("disposition of hole {hole} refused: the journal: {why}")]
    Journal {
        /// The hole.
        hole: String,
        /// What the journal said.
        why: String,
    },
}

/// Why an alarm's reset was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
#[non_exhaustive]
pub enum ResetRefusal {
    /// The user lacks the operator role.
    #[error("reset refused: user \"{user}\" does not have the operator role")]
    NotOperator {
        /// The user.
        user: String,
    },
    /// No such alarm (or it has left the list).
    #[error("reset refused: there is no alarm {id}")]
    Unknown {
        /// The alarm asked for.
        id: u64,
    },
    /// Reset before.
    #[error("reset refused: alarm {id} was reset by {by}")]
    Already {
        /// The alarm.
        id: u64,
        /// Who reset it.
        by: String,
    },
    /// Its cause is still there, or (an event) it is not acknowledged yet.
    #[error("reset refused: alarm {id} {why}")]
    NotYet {
        /// The alarm.
        id: u64,
        /// What is missing.
        why: String,
    },
}

/// One command in the audit trail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEntry {
    /// When (microseconds since the Unix epoch).
    pub at_us: u64,
    /// Interface.
    pub channel: String,
    /// User.
    pub user: String,
    /// Role held.
    pub role: Role,
    /// Command name.
    pub command: String,
    /// Accepted or refused.
    pub accepted: bool,
    /// The refusal, or the state entered.
    pub outcome: String,
}

/// What the runner is to do at a checkpoint between holes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checkpoint {
    /// Go on with the next hole.
    Continue,
    /// Stop: the operator aborted.
    Abort,
}

/// How many audit entries the hub keeps for display.
pub const AUDIT_WINDOW: usize = 200;

#[derive(Debug, Default)]
struct Audit {
    recent: Vec<AuditEntry>,
    unjournaled: Vec<AuditEntry>,
    /// Entries dropped from `unjournaled` since it was last taken.
    dropped: u64,
}

/// Most entries kept for the journal while no runner takes them (after a
/// job, between jobs): beyond, the oldest go, and the next take says how
/// many (a client refused over and over cannot grow the cell's memory).
pub const UNJOURNALED_LIMIT: usize = 10_000;

impl Audit {
    /// Adds an entry: kept among the recent ones and queued for the journal.
    fn push(&mut self, entry: AuditEntry) {
        self.recent.push(entry.clone());
        let n = self.recent.len();
        if n > AUDIT_WINDOW {
            self.recent.drain(..n - AUDIT_WINDOW);
        }
        self.unjournaled.push(entry);
        if self.unjournaled.len() > UNJOURNALED_LIMIT {
            let over = self.unjournaled.len() - UNJOURNALED_LIMIT;
            self.unjournaled.drain(..over);
            self.dropped += over as u64;
        }
    }
}

/// The hub: cheap to clone, shared by the runner, the HMI and the OPC UA server.
#[derive(Debug, Clone)]
pub struct Hub {
    tx: Arc<watch::Sender<Arc<Snapshot>>>,
    audit: Arc<Mutex<Audit>>,
    jobs: Arc<Mutex<Jobs>>,
    journal: Arc<Mutex<Option<PathBuf>>>,
}

/// The job loader's end, when jobs are offered.
#[derive(Debug, Default)]
struct Jobs {
    loader: Option<tokio::sync::mpsc::Sender<JobTicket>>,
    /// A request is with the loader: a second one waits for its answer.
    pending: bool,
}

/// A job request with the loader: cleared when dropped.
struct PendingJob<'a>(&'a Hub);

impl Drop for PendingJob<'_> {
    fn drop(&mut self) {
        self.0.jobs().pending = false;
    }
}

/// How long an operator's job request waits for the loader's answer.
pub const JOB_ANSWER_TIMEOUT: Duration = Duration::from_secs(30);

/// Microseconds since the Unix epoch.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

impl Hub {
    /// A hub publishing `initial`.
    pub fn new(initial: Snapshot) -> Hub {
        let (tx, _) = watch::channel(Arc::new(initial));
        Hub {
            tx: Arc::new(tx),
            audit: Arc::new(Mutex::new(Audit::default())),
            jobs: Arc::new(Mutex::new(Jobs::default())),
            journal: Arc::new(Mutex::new(None)),
        }
    }

    /// The journal of the job loaded now, which the operator interfaces
    /// read (the hole map's details, the journal view, dispositions).
    pub fn journal(&self) -> Option<PathBuf> {
        self.journal
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Names the journal of the job loaded now.
    pub fn set_journal(&self, path: Option<PathBuf>) {
        *self.journal.lock().unwrap_or_else(|p| p.into_inner()) = path;
    }

    fn jobs(&self) -> MutexGuard<'_, Jobs> {
        // Two plain fields, each set in one statement.
        self.jobs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Offers operators a choice of job among `programs` (names; sorted,
    /// at most [`MAX_PROGRAMS`]): published in
    /// [`Snapshot::programs_offered`]; the requests come on the returned
    /// receiver, each with the channel for its answer. Called again, it
    /// replaces the list and the receiver.
    pub fn offer_jobs(&self, programs: Vec<String>) -> JobRequests {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        self.jobs().loader = Some(tx);
        self.set_programs_offered(programs);
        rx
    }

    /// Replaces the list of programs offered (a folder read again).
    pub fn set_programs_offered(&self, mut programs: Vec<String>) {
        programs.sort();
        programs.dedup();
        programs.truncate(MAX_PROGRAMS);
        self.publish(|s| s.programs_offered = programs);
    }

    /// An operator's choice of job from `who`: checked for the role, for a
    /// cell with no job loaded (Idle before any, or the last one ended) and
    /// for a program on offer, then handed to the loader, whose answer is
    /// returned (a line describing the job loaded). Audited as the command
    /// `job` either way. The loader publishes the job
    /// ([`Hub::load_job`]) before it answers.
    ///
    /// # Errors
    /// [`JobRefusal`] naming why.
    pub async fn request_job(
        &self,
        request: JobRequest,
        who: &Identity,
    ) -> Result<String, JobRefusal> {
        let result = self.try_request_job(&request, who).await;
        let entry = AuditEntry {
            at_us: now_us(),
            channel: who.channel.clone(),
            user: who.user.clone(),
            role: who.role,
            command: "job".to_string(),
            accepted: result.is_ok(),
            outcome: match &result {
                Ok(line) => line.clone(),
                Err(r) => format!(
                    "{r} (program \"{}\", panel {})",
                    request.program, request.panel_serial
                ),
            },
        };
        self.audit().push(entry);
        result
    }

    async fn try_request_job(
        &self,
        request: &JobRequest,
        who: &Identity,
    ) -> Result<String, JobRefusal> {
        if let Some(r) = JobRefusal::role(&who.user, who.role) {
            return Err(r);
        }
        let loader = {
            let mut jobs = self.jobs();
            let Some(loader) = jobs.loader.clone() else {
                return Err(JobRefusal::NotOffered);
            };
            let s = self.snapshot();
            let free = s.state.is_final() || (s.state == CellState::Idle && !s.program_loaded);
            if jobs.pending {
                return Err(JobRefusal::Busy);
            }
            if !free {
                return Err(JobRefusal::NotNow {
                    state: s.state.as_str().to_string(),
                });
            }
            if !s.programs_offered.contains(&request.program) {
                return Err(JobRefusal::UnknownProgram {
                    program: request.program.clone(),
                });
            }
            jobs.pending = true;
            loader
        };
        // Cleared however this ends, also when the caller gives up waiting
        // (an HTTP client that goes away drops this future).
        let _pending = PendingJob(self);
        let (reply, answer) = tokio::sync::oneshot::channel();
        let ticket = JobTicket {
            request: request.clone(),
            reply,
        };
        let stopped = || JobRefusal::NotLoaded {
            why: "the cell's job loader has stopped".to_string(),
        };
        match tokio::time::timeout(JOB_ANSWER_TIMEOUT, async {
            loader.send(ticket).await.map_err(|_| stopped())?;
            answer.await.map_err(|_| stopped())
        })
        .await
        {
            Ok(Ok(Ok(line))) => Ok(line),
            Ok(Ok(Err(why))) => Err(JobRefusal::NotLoaded { why }),
            Ok(Err(r)) => Err(r),
            Err(_) => Err(JobRefusal::NotLoaded {
                why: format!(
                    "the cell did not answer within {} s",
                    JOB_ANSWER_TIMEOUT.as_secs()
                ),
            }),
        }
    }

    /// The loader publishes a newly loaded job: `job`'s program, holes,
    /// rails, panel outline and serial replace the current ones, the cell
    /// goes to Idle with nothing running, the last run's summary and
    /// progress go; the robots, alarms, safety states, response times,
    /// calibration and programs on offer stay.
    pub fn load_job(&self, job: &Snapshot) {
        self.publish(|s| s.take_job(job));
    }

    /// The current snapshot.
    pub fn snapshot(&self) -> Arc<Snapshot> {
        self.tx.borrow().clone()
    }

    /// A receiver that wakes on every publication.
    pub fn subscribe(&self) -> watch::Receiver<Arc<Snapshot>> {
        self.tx.subscribe()
    }

    /// The runner publishes a change: `f` edits the snapshot; its `seq`
    /// rises and it is stamped with the time.
    pub fn publish(&self, f: impl FnOnce(&mut Snapshot)) {
        self.tx.send_modify(|s| {
            let s = Arc::make_mut(s);
            f(s);
            stamp(s);
        });
    }

    fn audit(&self) -> MutexGuard<'_, Audit> {
        // A poisoned lock only means a panic elsewhere while pushing: the
        // entries are still whole.
        self.audit.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An operator command from `who`: checked for the operator role, then
    /// against the state machine, then applied; recorded in the audit trail
    /// either way. Returns the state entered.
    pub fn command(&self, command: Command, who: &Identity) -> Result<CellState, Refusal> {
        // The audit trail is locked before the state changes and until the
        // entry is in: a runner that sees the new state and takes the
        // unjournaled entries always finds this one.
        let mut audit = self.audit();
        let offered = self.jobs().loader.is_some();
        let result = if who.role != Role::Operator {
            Err(Refusal::NotOperator {
                command: command.as_str().to_string(),
                user: who.user.clone(),
            })
        } else {
            let mut result = Err(Refusal::NotNow {
                command: command.as_str().to_string(),
                state: String::new(),
            });
            self.tx.send_if_modified(|s| {
                let why = s.not_ready();
                // With jobs on offer, Idle may have none loaded: nothing to
                // start or abort yet.
                if offered && !s.program_loaded && !s.state.is_final() {
                    result = Err(Refusal::NoJob {
                        command: command.as_str().to_string(),
                    });
                    return false;
                }
                match command.transition(s.state) {
                    Some(CellState::Running) if why.is_some() => {
                        result = Err(Refusal::NotReady {
                            command: command.as_str().to_string(),
                            why: why.unwrap_or_default(),
                        });
                        false
                    }
                    Some(next) => {
                        let s = Arc::make_mut(s);
                        s.state = next;
                        s.message = match next {
                            CellState::Holding => {
                                format!("hold by {} ({})", who.user, who.channel)
                            }
                            CellState::Aborting => {
                                format!("abort by {} ({})", who.user, who.channel)
                            }
                            _ => String::new(),
                        };
                        stamp(s);
                        result = Ok(next);
                        true
                    }
                    None => {
                        result = Err(Refusal::NotNow {
                            command: command.as_str().to_string(),
                            state: s.state.as_str().to_string(),
                        });
                        false
                    }
                }
            });
            result
        };
        let entry = AuditEntry {
            at_us: now_us(),
            channel: who.channel.clone(),
            user: who.user.clone(),
            role: who.role,
            command: command.as_str().to_string(),
            accepted: result.is_ok(),
            outcome: match &result {
                Ok(s) => s.as_str().to_string(),
                Err(r) => r.to_string(),
            },
        };
        audit.push(entry);
        result
    }

    /// Raises an alarm from `source` (published in the snapshot); returns
    /// its id.
    pub fn raise_alarm(&self, source: &str, text: &str) -> u64 {
        let mut id = 0;
        self.publish(|s| id = s.raise_alarm(source, text, now_us()));
        id
    }

    /// An operator acknowledges alarm `id`: checked for the operator role
    /// and that the alarm is active, then marked; recorded in the audit
    /// trail either way (command `acknowledge`).
    pub fn acknowledge(&self, id: u64, who: &Identity) -> Result<(), AckRefusal> {
        self.alarm_action(
            id,
            who,
            ("acknowledge", "acknowledged"),
            |user| AckRefusal::NotOperator { user },
            || AckRefusal::Unknown { id },
            |a, by| match &a.acknowledged_by {
                Some(earlier) => Err(AckRefusal::Already {
                    id,
                    by: earlier.clone(),
                }),
                None => {
                    a.state = AlarmState::Acknowledged;
                    a.acknowledged_by = Some(by);
                    a.acknowledged_at_us = Some(now_us());
                    Ok(())
                }
            },
        )
    }

    /// An operator resets alarm `id`: checked for the operator role and
    /// against the reset rule ([`Alarm::resettable`]: its cause has cleared,
    /// or an event alarm has been acknowledged), then marked reset;
    /// recorded in the audit trail either way (command `reset`).
    pub fn reset(&self, id: u64, who: &Identity) -> Result<(), ResetRefusal> {
        self.alarm_action(
            id,
            who,
            ("reset", "reset"),
            |user| ResetRefusal::NotOperator { user },
            || ResetRefusal::Unknown { id },
            |a, by| {
                if let Some(earlier) = &a.reset_by {
                    return Err(ResetRefusal::Already {
                        id,
                        by: earlier.clone(),
                    });
                }
                if !a.resettable() {
                    let why = match &a.cause {
                        Some(_) => format!("cannot be reset while its cause lasts: {}", a.text),
                        None => "must be acknowledged first".to_string(),
                    };
                    return Err(ResetRefusal::NotYet { id, why });
                }
                a.state = AlarmState::Reset;
                a.reset_by = Some(by);
                a.reset_at_us = Some(now_us());
                Ok(())
            },
        )
    }

    /// An operator's action on alarm `id`: the role check, the lookup, `act`
    /// on the alarm (with "user (channel)"), published on success; audited
    /// as `command` (its name, and the word for it done) either way.
    fn alarm_action<E: std::fmt::Display>(
        &self,
        id: u64,
        who: &Identity,
        (command, done): (&str, &str),
        not_operator: impl FnOnce(String) -> E,
        unknown: impl FnOnce() -> E,
        act: impl FnOnce(&mut Alarm, String) -> Result<(), E>,
    ) -> Result<(), E> {
        let mut audit = self.audit();
        let mut result = Ok(());
        if who.role != Role::Operator {
            result = Err(not_operator(who.user.clone()));
        } else {
            self.tx.send_if_modified(|s| {
                let Some(i) = s.alarms.iter().position(|a| a.id == id) else {
                    result = Err(unknown());
                    return false;
                };
                let mut alarm = s.alarms[i].clone();
                result = act(&mut alarm, format!("{} ({})", who.user, who.channel));
                if result.is_err() {
                    return false;
                }
                let s = Arc::make_mut(s);
                s.alarms[i] = alarm;
                stamp(s);
                true
            });
        }
        audit.push(AuditEntry {
            at_us: now_us(),
            channel: who.channel.clone(),
            user: who.user.clone(),
            role: who.role,
            command: command.into(),
            accepted: result.is_ok(),
            outcome: match &result {
                Ok(()) => format!("alarm {id} {done}"),
                Err(r) => r.to_string(),
            },
        });
        result
    }

    /// An operator's `disposition` of hole `hole` that needs inspection,
    /// with a `reason`: checked for the operator role and the reason
    /// ([`journal::check_reason`]) before `open` opens the journal for
    /// writing, then recorded there ([`journal::Journal::dispose`]: the
    /// hole's state, who, when, why, and an event of kind `disposition`)
    /// and the hole's state published; in the audit trail either way
    /// (command `disposition`). Returns the hole's new state.
    pub fn dispose(
        &self,
        who: &Identity,
        hole: &str,
        disposition: journal::Disposition,
        reason: &str,
        open: impl FnOnce() -> Result<journal::Journal, DisposeRefusal>,
    ) -> Result<journal::HoleState, DisposeRefusal> {
        // The checks, then the journal's record.
        let record = || -> Result<journal::HoleState, DisposeRefusal> {
            use journal::JournalError;
            if who.role != Role::Operator {
                return Err(DisposeRefusal::NotOperator {
                    hole: hole.into(),
                    user: who.user.clone(),
                });
            }
            let bad_reason = |e: JournalError| DisposeRefusal::BadReason {
                hole: hole.into(),
                why: match e {
                    JournalError::InvalidValue(why) => why,
                    e => e.to_string(),
                },
            };
            journal::check_reason(reason).map_err(bad_reason)?;
            let mut journal = open()?;
            let by = format!("{} ({}, {})", who.user, who.role.as_str(), who.channel);
            journal
                .dispose(hole, disposition, reason, &by)
                .map_err(|e| match e {
                    JournalError::UnknownHole(_) => {
                        DisposeRefusal::UnknownHole { hole: hole.into() }
                    }
                    JournalError::IllegalTransition { why, .. } => {
                        DisposeRefusal::NotNeedsInspection {
                            hole: hole.into(),
                            why,
                        }
                    }
                    e @ JournalError::InvalidValue(_) => bad_reason(e),
                    e => DisposeRefusal::Journal {
                        hole: hole.into(),
                        why: e.to_string(),
                    },
                })
        };
        let result = record();
        if let Ok(state) = result {
            self.publish(|s| {
                let status = HoleStatus::from(state);
                s.set_hole(hole, status);
                s.counts.needs_inspection = s.counts.needs_inspection.saturating_sub(1);
                match status {
                    HoleStatus::Done => s.counts.done += 1,
                    HoleStatus::Scrapped => s.counts.scrapped += 1,
                    _ => {}
                }
            });
        }
        self.audit().push(AuditEntry {
            at_us: now_us(),
            channel: who.channel.clone(),
            user: who.user.clone(),
            role: who.role,
            command: "disposition".into(),
            accepted: result.is_ok(),
            outcome: match &result {
                Ok(state) => format!("hole {hole} {disposition}: {state} (reason: {reason})"),
                Err(r) => r.to_string(),
            },
        });
        result
    }

    /// Raises an alarm for the lasting condition `cause` unless one is
    /// still uncleared ([`Snapshot::raise_condition`]); returns its id.
    pub fn raise_condition(&self, source: &str, cause: &str, text: &str) -> u64 {
        let mut id = 0;
        self.tx.send_if_modified(|s| {
            if let Some(a) = s
                .alarms
                .iter()
                .find(|a| a.cause.as_deref() == Some(cause) && a.cleared_at_us.is_none())
            {
                id = a.id;
                return false;
            }
            let s = Arc::make_mut(s);
            id = s.raise_condition(source, cause, text, now_us());
            stamp(s);
            true
        });
        id
    }

    /// The condition `cause` has ended: its alarm is marked cleared (and
    /// may be reset).
    pub fn clear_condition(&self, cause: &str) {
        self.tx.send_if_modified(|s| {
            if !s
                .alarms
                .iter()
                .any(|a| a.cause.as_deref() == Some(cause) && a.cleared_at_us.is_none())
            {
                return false;
            }
            let s = Arc::make_mut(s);
            s.clear_condition(cause, now_us());
            stamp(s);
            true
        });
    }

    /// The safety PLC's state as the runner read it: published when it
    /// changed, with an alarm raised for an E-stop pressed or a guard
    /// opened and cleared when released or closed.
    pub fn set_safety(&self, emergency_stop: bool, guard_open: bool) {
        self.tx.send_if_modified(|s| {
            if s.emergency_stop == Some(emergency_stop) && s.guard_open == Some(guard_open) {
                return false;
            }
            let s = Arc::make_mut(s);
            let now = now_us();
            for (on, cause, text) in [
                (
                    emergency_stop,
                    "emergency_stop",
                    "emergency stop pressed: the safety circuit stopped the robots",
                ),
                (
                    guard_open,
                    "guard",
                    "guard open (safety door or light curtain): the safety circuit stopped the robots",
                ),
            ] {
                if on {
                    s.raise_condition("safety", cause, text, now);
                } else {
                    s.clear_condition(cause, now);
                }
            }
            s.emergency_stop = Some(emergency_stop);
            s.guard_open = Some(guard_open);
            stamp(s);
            true
        });
    }

    /// Robot `address` reported its operating mode (or none): published
    /// when it changed.
    pub fn set_mode(&self, address: u16, mode: Option<OperatingMode>) {
        self.tx.send_if_modified(|s| {
            if s.robots
                .iter()
                .find(|r| r.address == address)
                .is_none_or(|r| r.mode == mode)
            {
                return false;
            }
            let s = Arc::make_mut(s);
            s.set_mode(address, mode);
            stamp(s);
            true
        });
    }

    /// The runner holds the cell in its safe state by itself (the safety
    /// circuit opened during the job): Running or Holding becomes Held
    /// with `message` (what happened and how to resume). Returns whether
    /// it did (an Abort under way is left to go on).
    pub fn hold_in_safe_state(&self, message: &str) -> bool {
        self.tx.send_if_modified(|s| {
            if !matches!(s.state, CellState::Running | CellState::Holding) {
                return false;
            }
            let s = Arc::make_mut(s);
            s.state = CellState::Held;
            s.message = message.to_string();
            s.current_step = None;
            s.phase.clear();
            stamp(s);
            true
        })
    }

    /// Records an event that is not a command (a refused login, a lockout)
    /// in the audit trail, journaled with the commands.
    pub fn record(&self, entry: AuditEntry) {
        self.audit().push(entry);
    }

    /// The last [`AUDIT_WINDOW`] commands, oldest first.
    pub fn audit_log(&self) -> Vec<AuditEntry> {
        self.audit().recent.clone()
    }

    /// The commands not yet written to the journal (the runner takes them),
    /// oldest first; when more than [`UNJOURNALED_LIMIT`] waited, the first
    /// entry says how many of the oldest were dropped (command `audit`).
    pub fn take_unjournaled(&self) -> Vec<AuditEntry> {
        let mut audit = self.audit();
        let mut out = Vec::with_capacity(audit.unjournaled.len() + 1);
        if audit.dropped > 0 {
            out.push(AuditEntry {
                at_us: now_us(),
                channel: "cell".to_string(),
                user: String::new(),
                role: Role::Viewer,
                command: "audit".to_string(),
                accepted: false,
                outcome: format!(
                    "{} older audit entries were dropped unjournaled: more than {UNJOURNALED_LIMIT} waited with no job running",
                    audit.dropped
                ),
            });
            audit.dropped = 0;
        }
        out.append(&mut audit.unjournaled);
        out
    }

    /// The runner waits for Start (or Abort) while the cell is Idle.
    pub async fn wait_for_start(&self) -> Checkpoint {
        let mut rx = self.subscribe();
        let state = match rx.wait_for(|s| s.state != CellState::Idle).await {
            Ok(s) => s.state,
            // The sender lives in `self`: it cannot be gone while we wait.
            Err(_) => CellState::Aborting,
        };
        if state == CellState::Aborting {
            Checkpoint::Abort
        } else {
            Checkpoint::Continue
        }
    }

    /// The runner's checkpoint between holes. Running goes on; a Hold
    /// requested meanwhile becomes Held here (the cell is between holes, in
    /// its safe state) and waits for Resume or Abort; Abort stops.
    pub async fn checkpoint(&self) -> Checkpoint {
        let mut rx = self.subscribe();
        self.tx.send_if_modified(|s| {
            if s.state == CellState::Holding {
                let s = Arc::make_mut(s);
                s.state = CellState::Held;
                s.current_step = None;
                s.phase.clear();
                stamp(s);
                true
            } else {
                false
            }
        });
        let state = match rx
            .wait_for(|s| {
                matches!(s.state, CellState::Running | CellState::Aborting) || s.state.is_final()
            })
            .await
        {
            Ok(s) => s.state,
            Err(_) => CellState::Aborting,
        };
        if state == CellState::Running {
            Checkpoint::Continue
        } else {
            Checkpoint::Abort
        }
    }

    /// The runner ends the run in `state` (Finished, Aborted or Faulted) with
    /// a message. Only a fault lights the protective stop, and raises an
    /// alarm (source `cell`) with the message.
    pub fn finish(&self, state: CellState, message: &str) {
        self.publish(|s| {
            s.state = state;
            s.message = message.to_string();
            s.current_step = None;
            s.phase.clear();
            s.protective_stop = state == CellState::Faulted;
            if state == CellState::Faulted {
                s.raise_alarm("cell", message, now_us());
            }
        });
    }
}

fn stamp(s: &mut Snapshot) {
    s.seq += 1;
    s.changed_at_us = now_us();
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn operator() -> Identity {
        Identity {
            user: "ana".into(),
            role: Role::Operator,
            channel: "hmi".into(),
        }
    }

    fn viewer() -> Identity {
        Identity {
            user: "vic".into(),
            role: Role::Viewer,
            channel: "opcua".into(),
        }
    }

    #[test]
    fn a_viewer_is_refused_and_audited() {
        let hub = Hub::new(Snapshot::new());
        hub.command(Command::Start, &operator()).unwrap();
        let seq = hub.snapshot().seq;
        let r = hub.command(Command::Hold, &viewer());
        assert!(matches!(r, Err(Refusal::NotOperator { .. })), "{r:?}");
        assert_eq!(hub.snapshot().state, CellState::Running);
        assert_eq!(hub.snapshot().seq, seq, "a refusal publishes nothing");
        let log = hub.audit_log();
        assert_eq!(log.len(), 2);
        assert!(log[0].accepted);
        assert!(!log[1].accepted);
        assert_eq!(log[1].user, "vic");
        assert!(
            log[1].outcome.contains("operator role"),
            "{}",
            log[1].outcome
        );
        assert_eq!(hub.take_unjournaled().len(), 2);
        assert!(hub.take_unjournaled().is_empty());
    }

    #[test]
    fn the_state_machine_refuses_what_does_not_apply() {
        let hub = Hub::new(Snapshot::new());
        let op = operator();
        assert!(matches!(
            hub.command(Command::Resume, &op),
            Err(Refusal::NotNow { .. })
        ));
        assert!(hub.command(Command::Hold, &op).is_err());
        assert_eq!(hub.command(Command::Start, &op), Ok(CellState::Running));
        assert!(hub.command(Command::Start, &op).is_err());
        assert_eq!(hub.command(Command::Hold, &op), Ok(CellState::Holding));
        assert_eq!(hub.command(Command::Resume, &op), Ok(CellState::Running));
        assert_eq!(hub.command(Command::Abort, &op), Ok(CellState::Aborting));
        hub.finish(CellState::Aborted, "aborted");
        for c in Command::ALL {
            assert!(hub.command(c, &op).is_err(), "{c:?} after the end");
        }
    }

    #[test]
    fn every_transition_is_listed() {
        use CellState::*;
        let states = [
            Idle, Running, Holding, Held, Aborting, Aborted, Finished, Faulted,
        ];
        for s in states {
            for c in Command::ALL {
                if let Some(next) = c.transition(s) {
                    assert!(!s.is_final(), "{c:?} from the final {s:?}");
                    assert!(!next.is_final());
                }
            }
        }
        assert_eq!(Command::parse("HOLD"), Some(Command::Hold));
        assert_eq!(Command::parse("halt"), None);
    }

    #[test]
    fn a_runner_that_sees_a_command_finds_it_in_the_audit_trail() {
        // The runner wakes on the state change and takes the unjournaled
        // entries at once, on another thread: the command is always there.
        for _ in 0..200 {
            let hub = Hub::new(Snapshot::new());
            hub.command(Command::Start, &operator()).unwrap();
            let _ = hub.take_unjournaled();
            let runner = hub.clone();
            let seen = std::thread::spawn(move || {
                let rx = runner.subscribe();
                while rx.borrow().state != CellState::Aborting {
                    std::thread::yield_now();
                }
                runner.take_unjournaled()
            });
            hub.command(Command::Abort, &operator()).unwrap();
            let taken = seen.join().unwrap();
            assert_eq!(taken.len(), 1, "{taken:?}");
            assert_eq!(taken[0].command, "abort");
        }
    }

    #[tokio::test]
    async fn hold_becomes_held_at_the_checkpoint_and_resume_releases_it() {
        let hub = Hub::new(Snapshot::new());
        let op = operator();
        let runner = hub.clone();
        let waiting = tokio::spawn(async move { runner.wait_for_start().await });
        hub.command(Command::Start, &op).unwrap();
        assert_eq!(waiting.await.unwrap(), Checkpoint::Continue);
        assert_eq!(hub.checkpoint().await, Checkpoint::Continue);
        hub.command(Command::Hold, &op).unwrap();
        let runner = hub.clone();
        let at_checkpoint = tokio::spawn(async move { runner.checkpoint().await });
        let mut rx = hub.subscribe();
        rx.wait_for(|s| s.state == CellState::Held).await.unwrap();
        assert!(
            !hub.snapshot().protective_stop,
            "an operator's Hold is not a protective stop"
        );
        assert!(!at_checkpoint.is_finished());
        hub.command(Command::Resume, &op).unwrap();
        assert_eq!(at_checkpoint.await.unwrap(), Checkpoint::Continue);
        hub.command(Command::Hold, &op).unwrap();
        let runner = hub.clone();
        let at_checkpoint = tokio::spawn(async move { runner.checkpoint().await });
        rx.wait_for(|s| s.state == CellState::Held).await.unwrap();
        hub.command(Command::Abort, &op).unwrap();
        assert_eq!(at_checkpoint.await.unwrap(), Checkpoint::Abort);
    }

    #[test]
    fn only_a_fault_lights_the_protective_stop() {
        for (end, lit) in [
            (CellState::Finished, false),
            (CellState::Aborted, false),
            (CellState::Faulted, true),
        ] {
            let hub = Hub::new(Snapshot::new());
            hub.command(Command::Start, &operator()).unwrap();
            hub.finish(end, "the end");
            assert_eq!(hub.snapshot().protective_stop, lit, "{end:?}");
        }
    }

    #[tokio::test]
    async fn held_and_the_end_clear_the_phase() {
        let hub = Hub::new(Snapshot::new());
        hub.command(Command::Start, &operator()).unwrap();
        hub.publish(|s| s.phase = "rail travel".into());
        hub.command(Command::Hold, &operator()).unwrap();
        let runner = hub.clone();
        let at = tokio::spawn(async move { runner.checkpoint().await });
        let mut rx = hub.subscribe();
        rx.wait_for(|s| s.state == CellState::Held).await.unwrap();
        assert_eq!(hub.snapshot().phase, "");
        hub.command(Command::Resume, &operator()).unwrap();
        at.await.unwrap();
        hub.publish(|s| s.phase = "rail travel".into());
        hub.finish(CellState::Finished, "");
        assert_eq!(hub.snapshot().phase, "");
    }

    #[test]
    fn a_fault_raises_an_alarm_an_operator_acknowledges_audited() {
        let hub = Hub::new(Snapshot::new());
        hub.command(Command::Start, &operator()).unwrap();
        hub.publish(|s| s.current_hole = Some("H05".into()));
        hub.finish(CellState::Faulted, "held at hole H05: robot 2 lost");
        let alarms = hub.snapshot().alarms.clone();
        assert_eq!(alarms.len(), 1);
        assert_eq!(alarms[0].hole.as_deref(), Some("H05"), "the faulted hole");
        assert_eq!(
            (
                alarms[0].id,
                alarms[0].source.as_str(),
                alarms[0].text.as_str()
            ),
            (1, "cell", "held at hole H05: robot 2 lost")
        );
        assert_eq!(alarms[0].state, AlarmState::Active);
        let _ = hub.take_unjournaled();

        let seq = hub.snapshot().seq;
        assert_eq!(
            hub.acknowledge(1, &viewer()),
            Err(AckRefusal::NotOperator { user: "vic".into() })
        );
        assert_eq!(
            hub.acknowledge(7, &operator()),
            Err(AckRefusal::Unknown { id: 7 })
        );
        assert_eq!(hub.snapshot().seq, seq, "a refusal publishes nothing");
        hub.acknowledge(1, &operator()).unwrap();
        let a = hub.snapshot().alarms[0].clone();
        assert_eq!(a.state, AlarmState::Acknowledged);
        assert_eq!(a.acknowledged_by.as_deref(), Some("ana (hmi)"));
        assert!(a.acknowledged_at_us.is_some());
        assert!(matches!(
            hub.acknowledge(1, &operator()),
            Err(AckRefusal::Already { id: 1, .. })
        ));
        let audited = hub.take_unjournaled();
        assert_eq!(audited.len(), 4, "{audited:?}");
        assert!(audited.iter().all(|e| e.command == "acknowledge"));
        assert_eq!(
            audited.iter().map(|e| e.accepted).collect::<Vec<_>>(),
            [false, false, true, false]
        );
        assert_eq!(audited[2].outcome, "alarm 1 acknowledged");

        let hub = Hub::new(Snapshot::new());
        hub.finish(CellState::Finished, "every hole worked");
        assert!(hub.snapshot().alarms.is_empty(), "a normal end raises none");
        assert_eq!(hub.raise_alarm("robot 2", "lost"), 1);
    }

    #[test]
    fn start_and_resume_are_refused_while_the_cell_may_not_move() {
        let hub = Hub::new(Snapshot::new());
        hub.set_safety(true, false);
        let r = hub.command(Command::Start, &operator());
        let Err(Refusal::NotReady { why, .. }) = &r else {
            panic!("{r:?}");
        };
        assert!(
            why.contains("emergency stop is pressed: release it"),
            "{why}"
        );
        assert_eq!(hub.snapshot().state, CellState::Idle);
        hub.set_safety(false, false);
        hub.set_mode(2, Some(OperatingMode::ManualReducedSpeed));
        let r = hub.command(Command::Start, &operator()).unwrap_err();
        assert_eq!(
            r.to_string(),
            "start refused: robot 2 is in MANUAL_REDUCED_SPEED (T1): switch it to AUTOMATIC \
             (AUT) or AUTOMATIC_EXTERNAL (EXT)"
        );
        hub.set_mode(2, Some(OperatingMode::AutomaticExternal));
        hub.command(Command::Start, &operator()).unwrap();
        // A safety hold, then Resume refused until the guard closes.
        hub.set_safety(false, true);
        assert!(hub.hold_in_safe_state("held at hole H1: guard open"));
        assert_eq!(hub.snapshot().state, CellState::Held);
        assert!(!hub.snapshot().protective_stop, "not a fault");
        assert!(matches!(
            hub.command(Command::Resume, &operator()),
            Err(Refusal::NotReady { .. })
        ));
        assert!(hub.command(Command::Abort, &viewer()).is_err());
        hub.set_safety(false, false);
        assert_eq!(
            hub.command(Command::Resume, &operator()),
            Ok(CellState::Running)
        );
        let refused: Vec<AuditEntry> = hub
            .take_unjournaled()
            .into_iter()
            .filter(|e| !e.accepted)
            .collect();
        assert_eq!(refused.len(), 4, "{refused:?}");
    }

    #[test]
    fn the_safety_inputs_raise_and_clear_their_alarms_and_reset_follows_the_rule() {
        let hub = Hub::new(Snapshot::new());
        hub.set_safety(false, false);
        assert!(hub.snapshot().alarms.is_empty());
        let seq = hub.snapshot().seq;
        hub.set_safety(false, false);
        assert_eq!(hub.snapshot().seq, seq, "no change, no publication");
        hub.set_safety(true, false);
        hub.set_safety(true, false);
        let s = hub.snapshot();
        assert_eq!(s.emergency_stop, Some(true));
        assert_eq!(s.alarms.len(), 1);
        let estop = s.alarms[0].id;
        assert_eq!(s.alarms[0].cause.as_deref(), Some("emergency_stop"));
        let _ = hub.take_unjournaled();

        let r = hub.reset(estop, &operator());
        assert!(matches!(r, Err(ResetRefusal::NotYet { .. })), "{r:?}");
        assert!(r.unwrap_err().to_string().contains("while its cause lasts"));
        assert_eq!(
            hub.reset(estop, &viewer()),
            Err(ResetRefusal::NotOperator { user: "vic".into() })
        );
        assert_eq!(
            hub.reset(99, &operator()),
            Err(ResetRefusal::Unknown { id: 99 })
        );
        hub.set_safety(false, false);
        assert!(hub.snapshot().alarms[0].cleared_at_us.is_some());
        hub.reset(estop, &operator()).unwrap();
        let a = hub.snapshot().alarms[0].clone();
        assert_eq!(a.state, AlarmState::Reset);
        assert_eq!(a.reset_by.as_deref(), Some("ana (hmi)"));
        assert!(matches!(
            hub.reset(estop, &operator()),
            Err(ResetRefusal::Already { .. })
        ));

        // An event alarm: acknowledged first, then reset.
        let lost = hub.raise_alarm("spindle of robot 1", "jammed");
        assert!(matches!(
            hub.reset(lost, &operator()),
            Err(ResetRefusal::NotYet { .. })
        ));
        hub.acknowledge(lost, &operator()).unwrap();
        hub.reset(lost, &operator()).unwrap();
        let audited = hub.take_unjournaled();
        assert_eq!(
            audited
                .iter()
                .map(|e| (e.command.as_str(), e.accepted))
                .collect::<Vec<_>>(),
            [
                ("reset", false),
                ("reset", false),
                ("reset", false),
                ("reset", true),
                ("reset", false),
                ("reset", false),
                ("acknowledge", true),
                ("reset", true),
            ]
        );
        assert_eq!(audited[3].outcome, format!("alarm {estop} reset"));

        // A condition raised and cleared through the hub.
        let id = hub.raise_condition("robot 2", "robot 2 lost", "robot 2 lost: silent");
        assert_eq!(hub.raise_condition("robot 2", "robot 2 lost", "again"), id);
        hub.clear_condition("robot 2 lost");
        hub.reset(id, &operator()).unwrap();
    }

    #[test]
    fn publications_count_up() {
        let hub = Hub::new(Snapshot::new());
        let rx = hub.subscribe();
        hub.publish(|s| s.current_hole = Some("H1".into()));
        hub.publish(|s| s.current_step = Some(journal::Step::Drill));
        let s = rx.borrow().clone();
        assert_eq!(s.seq, 2);
        assert!(s.changed_at_us > 0);
        assert_eq!(s.current_hole.as_deref(), Some("H1"));
    }

    /// A journal of holes H1 (needs inspection) and H2 (planned), and a
    /// hub showing them.
    fn inspected(dir: &std::path::Path) -> (Hub, std::path::PathBuf) {
        use journal::{Journal, PlannedRow, RobotId, Step};
        let path = dir.join("journal.sqlite");
        let mut j = Journal::open(&path).unwrap();
        let row = |id: &str, seq| PlannedRow {
            id: id.into(),
            seq,
            master: RobotId::One,
            e1_mm: [0.0, 0.0],
            fastener: String::new(),
            stack_mm: 3.0,
        };
        j.plan_holes(&[row("H1", 0), row("H2", 1)]).unwrap();
        j.begin_step("H1", Step::Drill, &serde_json::json!({}))
            .unwrap();
        j.fail_step("H1", Step::Drill, "stall").unwrap();
        let mut s = Snapshot::new();
        let hole = |id: &str| crate::state::HoleGeometry {
            id: id.into(),
            position_mm: [0.0; 3],
            side: 1,
            reference: false,
        };
        s.load_holes(vec![hole("H1"), hole("H2")]);
        s.set_hole("H1", HoleStatus::NeedsInspection);
        s.counts.needs_inspection = 1;
        (Hub::new(s), path)
    }

    #[test]
    fn an_operator_disposes_of_a_hole_a_viewer_cannot_and_both_are_audited() {
        use journal::{Disposition, HoleState, Journal};
        let dir = tempfile::tempdir().unwrap();
        let (hub, path) = inspected(dir.path());
        let open = || {
            Journal::open(&path).map_err(|e| DisposeRefusal::Journal {
                hole: "H1".into(),
                why: e.to_string(),
            })
        };
        let never = || -> Result<Journal, DisposeRefusal> { panic!("the journal was opened") };
        let seq = hub.snapshot().seq;
        assert_eq!(
            hub.dispose(&viewer(), "H1", Disposition::Scrap, "burr", never),
            Err(DisposeRefusal::NotOperator {
                hole: "H1".into(),
                user: "vic".into()
            })
        );
        let r = hub.dispose(&operator(), "H1", Disposition::Scrap, " ", never);
        assert!(matches!(r, Err(DisposeRefusal::BadReason { .. })), "{r:?}");
        let r = hub.dispose(&operator(), "H2", Disposition::Accept, "looks fine", open);
        assert!(
            matches!(&r, Err(DisposeRefusal::NotNeedsInspection { why, .. })
                if why.contains("the hole is planned")),
            "{r:?}"
        );
        let r = hub.dispose(&operator(), "H9", Disposition::Accept, "looks fine", open);
        assert!(
            matches!(r, Err(DisposeRefusal::UnknownHole { .. })),
            "{r:?}"
        );
        assert_eq!(hub.snapshot().seq, seq, "a refusal publishes nothing");

        assert_eq!(
            hub.dispose(
                &operator(),
                "H1",
                Disposition::Scrap,
                "burr on the far side",
                open
            ),
            Ok(HoleState::Scrapped)
        );
        let s = hub.snapshot();
        assert_eq!(s.hole_status[0], HoleStatus::Scrapped);
        assert_eq!((s.counts.needs_inspection, s.counts.scrapped), (0, 1));
        let h = open().unwrap().hole("H1").unwrap();
        assert_eq!(h.disposition_by.as_deref(), Some("ana (operator, hmi)"));
        assert_eq!(
            h.disposition_reason.as_deref(),
            Some("burr on the far side")
        );

        let audited = hub.take_unjournaled();
        assert_eq!(audited.len(), 5, "{audited:?}");
        assert!(audited.iter().all(|e| e.command == "disposition"));
        assert_eq!(
            audited.iter().map(|e| e.accepted).collect::<Vec<_>>(),
            [false, false, false, false, true]
        );
        assert!(
            audited[0].outcome.contains("operator role"),
            "{}",
            audited[0].outcome
        );
        assert_eq!(
            audited[4].outcome,
            "hole H1 scrap: scrapped (reason: burr on the far side)"
        );
    }

    fn job(program: &str, serial: &str) -> JobRequest {
        JobRequest {
            program: program.into(),
            panel_serial: crate::PanelSerial::parse(serial).unwrap(),
        }
    }

    #[tokio::test]
    async fn a_job_is_chosen_at_idle_from_the_offer_and_the_loader_answers() {
        let hub = Hub::new(Snapshot::new());
        let r = hub.request_job(job("wing.csv", "P1"), &operator()).await;
        assert_eq!(r, Err(JobRefusal::NotOffered));
        let mut requests = hub.offer_jobs(vec![
            "wing.csv".into(),
            "flap.csv".into(),
            "wing.csv".into(),
        ]);
        assert_eq!(hub.snapshot().programs_offered, ["flap.csv", "wing.csv"]);
        let r = hub.command(Command::Start, &operator());
        assert!(matches!(r, Err(Refusal::NoJob { .. })), "{r:?}");
        let r = hub.command(Command::Abort, &operator());
        assert!(matches!(r, Err(Refusal::NoJob { .. })), "{r:?}");
        let r = hub.request_job(job("wing.csv", "P1"), &viewer()).await;
        assert!(matches!(r, Err(JobRefusal::NotOperator { .. })), "{r:?}");
        let r = hub.request_job(job("../etc.csv", "P1"), &operator()).await;
        assert!(matches!(r, Err(JobRefusal::UnknownProgram { .. })), "{r:?}");

        // The loader: refuses P0, loads anything else and publishes it.
        let loader = {
            let hub = hub.clone();
            tokio::spawn(async move {
                while let Some(t) = requests.recv().await {
                    if t.request.panel_serial.as_str() == "P0" {
                        let _ = t
                            .reply
                            .send(Err("panel P0's journal holds another program".into()));
                        continue;
                    }
                    let mut s = Snapshot::new();
                    s.program = t.request.program.clone();
                    s.program_loaded = true;
                    s.panel_serial = Some(t.request.panel_serial.to_string());
                    hub.load_job(&s);
                    let _ = t.reply.send(Ok(format!("loaded {}", t.request.program)));
                }
            })
        };
        let r = hub.request_job(job("wing.csv", "P0"), &operator()).await;
        assert_eq!(
            r,
            Err(JobRefusal::NotLoaded {
                why: "panel P0's journal holds another program".into()
            })
        );
        let r = hub.request_job(job("wing.csv", "P1"), &operator()).await;
        assert_eq!(r.as_deref(), Ok("loaded wing.csv"));
        let s = hub.snapshot();
        assert_eq!((s.state, s.program_loaded), (CellState::Idle, true));
        assert_eq!(s.panel_serial.as_deref(), Some("P1"));
        assert_eq!(s.programs_offered.len(), 2, "the offer stays");

        // A loaded job must end before another is chosen.
        let r = hub.request_job(job("flap.csv", "P2"), &operator()).await;
        assert!(matches!(r, Err(JobRefusal::NotNow { .. })), "{r:?}");
        hub.command(Command::Start, &operator()).unwrap();
        hub.finish(CellState::Finished, "done");
        let r = hub.request_job(job("flap.csv", "P2"), &operator()).await;
        assert_eq!(r.as_deref(), Ok("loaded flap.csv"));
        assert_eq!(hub.snapshot().state, CellState::Idle);

        let audited = hub.take_unjournaled();
        let jobs: Vec<_> = audited.iter().filter(|e| e.command == "job").collect();
        assert_eq!(
            jobs.iter().map(|e| e.accepted).collect::<Vec<_>>(),
            [false, false, false, false, true, false, true]
        );
        assert!(jobs[4].outcome.contains("loaded wing.csv"), "{jobs:?}");
        assert!(jobs[3].outcome.contains("panel P0"), "{jobs:?}");

        // A loader that has gone answers nothing: the operator hears so.
        loader.abort();
        let _ = loader.await;
        hub.finish(CellState::Aborted, "aborted");
        let r = hub.request_job(job("flap.csv", "P3"), &operator()).await;
        assert!(
            matches!(&r, Err(JobRefusal::NotLoaded { why }) if why.contains("stopped")),
            "{r:?}"
        );
    }

    #[tokio::test]
    async fn a_request_given_up_before_its_answer_leaves_nothing_pending() {
        let hub = Hub::new(Snapshot::new());
        // A loader that takes the request and never answers.
        let _requests = hub.offer_jobs(vec!["wing.csv".into()]);
        let h = hub.clone();
        let waiting =
            tokio::spawn(async move { h.request_job(job("wing.csv", "P1"), &operator()).await });
        while !hub.jobs().pending {
            tokio::task::yield_now().await;
        }
        let r = hub.request_job(job("wing.csv", "P2"), &operator()).await;
        assert_eq!(r, Err(JobRefusal::Busy));
        // Its client goes away: the future is dropped.
        waiting.abort();
        let _ = waiting.await;
        assert!(!hub.jobs().pending, "the abandoned request is not pending");
    }

    #[test]
    fn the_audit_backlog_is_bounded_and_says_what_it_dropped() {
        let hub = Hub::new(Snapshot::new());
        for _ in 0..UNJOURNALED_LIMIT + 5 {
            let _ = hub.command(Command::Hold, &viewer());
        }
        let taken = hub.take_unjournaled();
        assert_eq!(taken.len(), UNJOURNALED_LIMIT + 1);
        assert_eq!(taken[0].command, "audit");
        assert!(
            taken[0].outcome.starts_with("5 older audit entries"),
            "{}",
            taken[0].outcome
        );
        assert!(taken[1..].iter().all(|e| e.command == "hold"));
        let _ = hub.command(Command::Hold, &viewer());
        let again = hub.take_unjournaled();
        assert_eq!(again.len(), 1, "the count is said once");
        assert_eq!(
            hub.audit_log().len(),
            AUDIT_WINDOW,
            "the recent view is bounded too"
        );
    }

    #[test]
    fn the_journal_read_is_the_one_named() {
        let hub = Hub::new(Snapshot::new());
        assert_eq!(hub.journal(), None);
        hub.clone().set_journal(Some("jobs/P1.sqlite".into()));
        assert_eq!(hub.journal(), Some(PathBuf::from("jobs/P1.sqlite")));
    }
}
