//! What the cell shows: its state machine's state, the program and the holes,
//! the robots, the link response times, the calibration report, the alarms
//! and the safety states.

use std::sync::Arc;

pub use cellid::OperatingMode;
use serde::{Deserialize, Serialize};

/// The cell's state, as the operator sees it.
///
/// ```text
/// Idle --Start--> Running --Hold--> Holding --(hole finished)--> Held
/// Held --Resume--> Running          any but Finished/Aborted/Faulted --Abort--> Aborting --> Aborted
/// Running --(last hole)--> Finished  Running/Holding --(fault)--> Faulted
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CellState {
    /// Connected and planned, waiting for Start.
    Idle,
    /// Drilling the program.
    Running,
    /// Hold requested: the hole in progress is being finished.
    Holding,
    /// Held between holes: robots stopped, device outputs off.
    Held,
    /// Abort requested: the cell is going to its safe state.
    Aborting,
    /// Aborted: stopped in the safe state; the journal can be resumed later.
    Aborted,
    /// Every hole of the program has been worked.
    Finished,
    /// Stopped by a fault (lost robot, device fault) in the safe state.
    Faulted,
}

impl CellState {
    /// The name used on the HMI, in OPC UA and in the journal.
    pub fn as_str(self) -> &'static str {
        match self {
            CellState::Idle => "idle",
            CellState::Running => "running",
            CellState::Holding => "holding",
            CellState::Held => "held",
            CellState::Aborting => "aborting",
            CellState::Aborted => "aborted",
            CellState::Finished => "finished",
            CellState::Faulted => "faulted",
        }
    }

    /// Whether the run is over (no command changes it any more).
    pub fn is_final(self) -> bool {
        matches!(
            self,
            CellState::Aborted | CellState::Finished | CellState::Faulted
        )
    }
}

/// Where a hole is, for the hole map (set once per program).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoleGeometry {
    /// Hole id.
    pub id: String,
    /// Nominal position in the panel frame (mm).
    pub position_mm: [f64; 3],
    /// Drilling side (1 or 2).
    pub side: u8,
    /// Whether it is a datum (reference) hole.
    pub reference: bool,
}

/// A hole's state on the map, the journal's names plus `active`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoleStatus {
    /// Planned, not begun.
    Planned,
    /// Being worked now.
    Active,
    /// Drilled and riveted.
    Done,
    /// Drilling began and did not finish: to be inspected.
    NeedsInspection,
    /// Skipped (out of tolerance before drilling).
    Skipped,
    /// Inspected and scrapped by an operator: never drilled again.
    Scrapped,
    /// A datum hole (measured, never drilled).
    Reference,
}

impl From<journal::HoleState> for HoleStatus {
    /// A journal state on the map: `in_progress` shows as planned (the
    /// runner marks the hole it works [`HoleStatus::Active`] itself).
    fn from(state: journal::HoleState) -> HoleStatus {
        use journal::HoleState;
        match state {
            HoleState::Planned | HoleState::InProgress => HoleStatus::Planned,
            HoleState::Done => HoleStatus::Done,
            HoleState::NeedsInspection => HoleStatus::NeedsInspection,
            HoleState::Skipped => HoleStatus::Skipped,
            HoleState::Scrapped => HoleStatus::Scrapped,
        }
    }
}

/// Counters of the program.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Production holes in the program.
    pub total: u32,
    /// Done.
    pub done: u32,
    /// Needing inspection.
    pub needs_inspection: u32,
    /// Skipped.
    pub skipped: u32,
    /// Scrapped at inspection.
    #[serde(default)]
    pub scrapped: u32,
}

/// What a robot does in the current batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotRole {
    /// It drills (and finds the hole and the normal).
    Master,
    /// It clamps from the other side, placed from the master's pose.
    Slave,
}

impl RobotRole {
    /// `master` or `slave`.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotRole::Master => "master",
            RobotRole::Slave => "slave",
        }
    }
}

/// One robot as the cell sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotView {
    /// Address code (1 or 2).
    pub address: u16,
    /// Connected and authenticated.
    pub connected: bool,
    /// Its role in the current batch; `None` before the first hole.
    pub role: Option<RobotRole>,
    /// Rail position (mm); NaN until the first position is known (JSON
    /// `null`, shown as "-").
    #[serde(deserialize_with = "nan_if_null")]
    pub e1_mm: f64,
    /// Axis angles A1..A6 (degrees); NaN until the first position is known
    /// (JSON `null`, shown as "-").
    #[serde(deserialize_with = "nan_if_null_6")]
    pub joints_deg: [f64; 6],
    /// Moving now.
    pub moving: bool,
    /// Last status or error text from the controller.
    pub status: String,
    /// Program speed override (0..1).
    pub speed_override: f64,
    /// Its operating mode as its last status reported it; `None` until
    /// one does (or from a robot program that does not send it).
    #[serde(default)]
    pub mode: Option<OperatingMode>,
}

impl RobotView {
    /// A robot not yet connected, its position unknown (NaN).
    pub fn new(address: u16) -> RobotView {
        RobotView {
            address,
            connected: false,
            role: None,
            e1_mm: f64::NAN,
            joints_deg: [f64::NAN; 6],
            moving: false,
            status: String::new(),
            speed_override: 1.0,
            mode: None,
        }
    }
}

/// An alarm's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmState {
    /// Raised, not yet acknowledged by an operator.
    Active,
    /// Acknowledged by an operator (kept in the list).
    Acknowledged,
    /// Reset by an operator: dealt with (kept in the list, the first to
    /// leave it).
    Reset,
}

/// Something that stopped the job or needs an operator's attention, kept
/// until acknowledged and reset (and after, in the list).
///
/// An alarm with a `cause` stands for a lasting condition (an E-stop
/// pressed, a guard open, a robot lost): raised when it begins, cleared
/// (`cleared_at_us`) when it ends; the same condition raises no second
/// alarm while its alarm is not cleared. One without is an event (the
/// cell's fault, a device fault). The reset rule ([`Alarm::resettable`]):
/// an operator resets an alarm whose cause has cleared, or an event alarm
/// once acknowledged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    /// Number, rising from 1 in the order raised.
    pub id: u64,
    /// When it was raised (microseconds since the Unix epoch).
    pub at_us: u64,
    /// What raised it ("cell", "robot 2", ...).
    pub source: String,
    /// The whole message.
    pub text: String,
    /// The hole being worked when it was raised, if any (marked on the map).
    pub hole: Option<String>,
    /// Active or acknowledged.
    pub state: AlarmState,
    /// Who acknowledged it, and through what ("ana (hmi)").
    pub acknowledged_by: Option<String>,
    /// When it was acknowledged (microseconds since the Unix epoch).
    pub acknowledged_at_us: Option<u64>,
    /// The lasting condition it stands for (`emergency_stop`, `guard`,
    /// `robot 2 lost`), `None` for an event.
    #[serde(default)]
    pub cause: Option<String>,
    /// When its cause cleared (microseconds since the Unix epoch).
    #[serde(default)]
    pub cleared_at_us: Option<u64>,
    /// Who reset it, and through what ("ana (hmi)").
    #[serde(default)]
    pub reset_by: Option<String>,
    /// When it was reset (microseconds since the Unix epoch).
    #[serde(default)]
    pub reset_at_us: Option<u64>,
}

impl Alarm {
    /// Whether its cause, if it has one, is still there.
    pub fn cause_present(&self) -> bool {
        self.cause.is_some() && self.cleared_at_us.is_none()
    }

    /// Whether an operator may reset it now: not reset yet, and its cause
    /// has cleared, or (an event, with no cause) it has been acknowledged.
    pub fn resettable(&self) -> bool {
        self.state != AlarmState::Reset
            && match self.cause {
                Some(_) => self.cleared_at_us.is_some(),
                None => self.state == AlarmState::Acknowledged,
            }
    }
}

/// How many alarms a snapshot keeps (the oldest reset ones go first, then
/// the oldest acknowledged ones).
pub const ALARM_WINDOW: usize = 100;

/// A rail seen from above, world frame (mm), for the cell view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RailView {
    /// World x, y of the rail's zero.
    pub origin_mm: [f64; 2],
    /// Unit direction of +E1 in world x, y.
    pub direction: [f64; 2],
    /// Travel (mm).
    pub length_mm: f64,
}

/// Everything the HMI and the OPC UA server show, published by the runner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Publication counter: rises by one on every change.
    pub seq: u64,
    /// When this change was published (microseconds since the Unix epoch).
    pub changed_at_us: u64,
    /// The state machine's state.
    pub state: CellState,
    /// Why the cell is held, faulted or aborted; empty otherwise.
    pub message: String,
    /// The program's name.
    pub program: String,
    /// Whether a program is loaded (planned into the journal).
    pub program_loaded: bool,
    /// The hole being worked.
    pub current_hole: Option<String>,
    /// The journal step running at that hole (referencing and pressure-foot
    /// changes included: they are journaled on the hole they come before).
    pub current_step: Option<journal::Step>,
    /// What the cell is doing when no journal step says it (rail travel
    /// between batches, registering the panel with the trackers, ...), as
    /// text for the operator; empty when `current_step` says it all. Set by
    /// the runner; the HMI shows it instead of the step.
    pub phase: String,
    /// Counters.
    pub counts: Counts,
    /// The holes' positions (shared between snapshots; set once).
    pub holes: Arc<Vec<HoleGeometry>>,
    /// Each hole's state, in the order of `holes`.
    pub hole_status: Vec<HoleStatus>,
    /// Robot 1 and robot 2.
    pub robots: Vec<RobotView>,
    /// The rails, robot 1 then robot 2.
    pub rails: Vec<RailView>,
    /// World position of the panel frame's origin, x y (mm), for the cell view.
    pub panel_origin_mm: [f64; 2],
    /// The panel's outline seen from above, world x y (mm), for the cell
    /// view at its true size; empty when not published (the view then
    /// shows the extent of the holes, and says so).
    pub panel_outline_mm: Vec<[f64; 2]>,
    /// Robot link response times, last ones, per robot: (address, ms).
    pub response_ms: Vec<(u16, f64)>,
    /// The base-frame calibration, when known.
    pub calibration: Option<CalibrationView>,
    /// The alarms, oldest first (at most [`ALARM_WINDOW`]).
    pub alarms: Vec<Alarm>,
    /// Safety: emergency stop pressed, as the safety PLC reports it through
    /// the process image (`devices::SafetyCircuit`); `None` until the
    /// runner has read it.
    pub emergency_stop: Option<bool>,
    /// Safety: a safety door open or a light curtain interrupted, from the
    /// same inputs; `None` until read.
    pub guard_open: Option<bool>,
    /// Safety: the cell stopped itself on a fault, in its safe state
    /// (state Faulted); an operator's Hold or Abort is not one.
    pub protective_stop: bool,
    /// Operational mode, as the OPC UA Robotics specification names them
    /// ("AUTOMATIC", "MANUAL_REDUCED_SPEED", ...): both robots' when they
    /// report the same, else each robot's ("robots differ: robot 1
    /// AUTOMATIC, robot 2 MANUAL_REDUCED_SPEED"); `None` while neither has
    /// reported one ([`Snapshot::set_mode`]).
    pub operational_mode: Option<String>,
    /// The programs an operator may choose from at Idle, by name (empty when
    /// the cell was started with one program: [`crate::Hub::offer_jobs`]).
    #[serde(default)]
    pub programs_offered: Vec<String>,
    /// The panel the loaded job works on, when the job was chosen with one.
    #[serde(default)]
    pub panel_serial: Option<String>,
    /// Remaining time and ETA, from the runner after each hole; `None`
    /// before the run starts and after it ends.
    #[serde(default)]
    pub progress: Option<crate::job::Progress>,
    /// The last run's summary, from when it ends until the next job loads.
    #[serde(default)]
    pub summary: Option<crate::job::RunSummary>,
}

/// The text of [`Snapshot::operational_mode`] for these robots.
pub fn mode_summary(robots: &[RobotView]) -> Option<String> {
    let modes: Vec<Option<OperatingMode>> = robots.iter().map(|r| r.mode).collect();
    if modes.iter().all(Option::is_none) {
        return None;
    }
    if let Some(first) = modes[0]
        && modes.iter().all(|m| *m == Some(first))
    {
        return Some(first.opcua_name().to_string());
    }
    let each: Vec<String> = robots
        .iter()
        .map(|r| {
            let name = r.mode.map_or("unknown", OperatingMode::opcua_name);
            format!("robot {} {name}", r.address)
        })
        .collect();
    Some(format!("robots differ: {}", each.join(", ")))
}

/// Reads a number that JSON carries as `null` when it is NaN (serde_json
/// writes a NaN `f64` as `null`).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`nan_if_null`] for each of six axes.
fn nan_if_null_6<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 6], D::Error> {
    let axes = <[Option<f64>; 6]>::deserialize(d)?;
    Ok(axes.map(|a| a.unwrap_or(f64::NAN)))
}

/// The base-frame calibration as the operator interfaces show it: the
/// figures of the calibration file's pair record, and the per-point
/// residuals when the full `calib pair` report is at hand. Its serde form
/// reads either of the two (unknown keys are ignored).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CalibrationView {
    /// Common points used, when the report does not list them.
    #[serde(default)]
    pub points: Option<usize>,
    /// RMS residual (mm).
    pub rms_mm: f64,
    /// Largest residual (mm).
    pub max_mm: f64,
    /// The predicted error.
    pub predicted_error_mm: PredictedErrorView,
    /// The per-axis point noise the prediction used, when reported.
    #[serde(default)]
    pub point_sigma_mm: Option<PointNoiseView>,
    /// Each common point's residual, when the full report is at hand.
    #[serde(default)]
    pub residuals: Vec<ResidualView>,
    /// Points left out as outliers.
    #[serde(default)]
    pub outliers: Vec<String>,
    /// Warnings given at calibration.
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// The predicted RMS error of a mapped point (mm).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PredictedErrorView {
    /// At the common points' centroid.
    pub centroid: f64,
    /// At the worst corner of the workspace.
    pub workspace_worst: f64,
}

/// The point noise a calibration's prediction used (mm, per axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PointNoiseView {
    /// The noise used.
    pub used: f64,
}

/// One common point's residual after the fit.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ResidualView {
    /// The point's name.
    pub name: String,
    /// Its residual (mm).
    pub error_mm: f64,
    /// Components (mm).
    pub dx_mm: f64,
    /// Components (mm).
    pub dy_mm: f64,
    /// Components (mm).
    pub dz_mm: f64,
    /// Whether it was left out of the fit.
    #[serde(default)]
    pub outlier: bool,
}

/// How many response times a snapshot keeps.
pub const RESPONSE_WINDOW: usize = 600;

impl Snapshot {
    /// An idle cell with two robots and no program.
    pub fn new() -> Snapshot {
        Snapshot {
            seq: 0,
            changed_at_us: 0,
            state: CellState::Idle,
            message: String::new(),
            program: String::new(),
            program_loaded: false,
            current_hole: None,
            current_step: None,
            phase: String::new(),
            counts: Counts::default(),
            holes: Arc::new(Vec::new()),
            hole_status: Vec::new(),
            robots: vec![RobotView::new(1), RobotView::new(2)],
            rails: Vec::new(),
            panel_origin_mm: [0.0, 0.0],
            panel_outline_mm: Vec::new(),
            response_ms: Vec::new(),
            calibration: None,
            alarms: Vec::new(),
            emergency_stop: None,
            guard_open: None,
            protective_stop: false,
            operational_mode: None,
            programs_offered: Vec::new(),
            panel_serial: None,
            progress: None,
            summary: None,
        }
    }

    /// Roles as one text: "robot 1 master, robot 2 slave", or "" before the first hole.
    pub fn roles(&self) -> String {
        let parts: Vec<String> = self
            .robots
            .iter()
            .filter_map(|r| {
                r.role
                    .map(|role| format!("robot {} {}", r.address, role.as_str()))
            })
            .collect();
        parts.join(", ")
    }

    /// Loads a program's holes: datum holes as
    /// [`HoleStatus::Reference`], the others [`HoleStatus::Planned`], and
    /// the total counted over the production holes.
    pub fn load_holes(&mut self, holes: Vec<HoleGeometry>) {
        self.hole_status = holes
            .iter()
            .map(|h| {
                if h.reference {
                    HoleStatus::Reference
                } else {
                    HoleStatus::Planned
                }
            })
            .collect();
        self.counts.total = holes.iter().filter(|h| !h.reference).count() as u32;
        self.holes = Arc::new(holes);
    }

    /// Takes `job`'s program, holes, rails, panel and serial, and returns
    /// to Idle with nothing running and no summary or progress; what the
    /// cell is (robots, alarms, safety, response times, calibration,
    /// programs on offer) stays ([`crate::Hub::load_job`]).
    pub fn take_job(&mut self, job: &Snapshot) {
        self.state = CellState::Idle;
        self.message.clear();
        self.program = job.program.clone();
        self.program_loaded = job.program_loaded;
        self.current_hole = None;
        self.current_step = None;
        self.phase.clear();
        self.counts = job.counts;
        self.holes = job.holes.clone();
        self.hole_status = job.hole_status.clone();
        self.rails = job.rails.clone();
        self.panel_origin_mm = job.panel_origin_mm;
        self.panel_outline_mm = job.panel_outline_mm.clone();
        self.protective_stop = false;
        self.panel_serial = job.panel_serial.clone();
        self.progress = None;
        self.summary = None;
    }

    /// Sets a hole's status by id (no-op for an unknown id).
    pub fn set_hole(&mut self, id: &str, status: HoleStatus) {
        if let Some(i) = self.holes.iter().position(|h| h.id == id)
            && let Some(s) = self.hole_status.get_mut(i)
        {
            *s = status;
        }
    }

    /// Raises an event alarm from `source` at the current hole; returns
    /// its id. Beyond [`ALARM_WINDOW`] the oldest reset alarm goes, else
    /// the oldest acknowledged one, else the oldest.
    pub fn raise_alarm(&mut self, source: &str, text: &str, at_us: u64) -> u64 {
        self.push_alarm(source, None, text, at_us)
    }

    /// Raises an alarm for the lasting condition `cause` (see [`Alarm`])
    /// unless one for it is still uncleared; returns the id of the alarm
    /// that stands for it.
    pub fn raise_condition(&mut self, source: &str, cause: &str, text: &str, at_us: u64) -> u64 {
        match self
            .alarms
            .iter()
            .find(|a| a.cause.as_deref() == Some(cause) && a.cleared_at_us.is_none())
        {
            Some(a) => a.id,
            None => self.push_alarm(source, Some(cause), text, at_us),
        }
    }

    /// The condition `cause` has ended: its uncleared alarms are marked
    /// cleared. Returns whether there was one.
    pub fn clear_condition(&mut self, cause: &str, at_us: u64) -> bool {
        let mut any = false;
        for a in self
            .alarms
            .iter_mut()
            .filter(|a| a.cause.as_deref() == Some(cause) && a.cleared_at_us.is_none())
        {
            a.cleared_at_us = Some(at_us);
            any = true;
        }
        any
    }

    fn push_alarm(&mut self, source: &str, cause: Option<&str>, text: &str, at_us: u64) -> u64 {
        let id = self.alarms.iter().map(|a| a.id).max().unwrap_or(0) + 1;
        self.alarms.push(Alarm {
            id,
            at_us,
            source: source.to_string(),
            text: text.to_string(),
            hole: self.current_hole.clone(),
            state: AlarmState::Active,
            acknowledged_by: None,
            acknowledged_at_us: None,
            cause: cause.map(str::to_string),
            cleared_at_us: None,
            reset_by: None,
            reset_at_us: None,
        });
        if self.alarms.len() > ALARM_WINDOW {
            let first = |state| self.alarms.iter().position(|a| a.state == state);
            let drop = first(AlarmState::Reset)
                .or_else(|| first(AlarmState::Acknowledged))
                .unwrap_or(0);
            self.alarms.remove(drop);
        }
        id
    }

    /// Robot `address` reported `mode` (or none): kept on the robot, and
    /// [`Snapshot::operational_mode`] made again.
    pub fn set_mode(&mut self, address: u16, mode: Option<OperatingMode>) {
        if let Some(r) = self.robots.iter_mut().find(|r| r.address == address) {
            r.mode = mode;
        }
        self.operational_mode = mode_summary(&self.robots);
    }

    /// Why the cell may not start or resume now, in words, when it may not:
    /// an E-stop pressed, a guard open, a robot reporting a manual mode. A
    /// state not yet known does not refuse (the runner checks the safety
    /// inputs itself before every hole).
    pub fn not_ready(&self) -> Option<String> {
        let mut why = Vec::new();
        if self.emergency_stop == Some(true) {
            why.push(
                "the emergency stop is pressed: release it and reset the safety circuit".into(),
            );
        }
        if self.guard_open == Some(true) {
            why.push(
                "a guard is open (safety door or light curtain): close it and reset the safety \
                 circuit"
                    .into(),
            );
        }
        for r in &self.robots {
            if let Some(m) = r.mode
                && !m.is_automatic()
            {
                why.push(format!(
                    "robot {} is in {m}: switch it to AUTOMATIC (AUT) or AUTOMATIC_EXTERNAL (EXT)",
                    r.address
                ));
            }
        }
        if why.is_empty() {
            None
        } else {
            Some(why.join("; "))
        }
    }

    /// Appends response times, keeping the last [`RESPONSE_WINDOW`].
    pub fn push_responses(&mut self, samples: impl IntoIterator<Item = (u16, f64)>) {
        self.response_ms.extend(samples);
        let n = self.response_ms.len();
        if n > RESPONSE_WINDOW {
            self.response_ms.drain(..n - RESPONSE_WINDOW);
        }
    }
}

impl Default for Snapshot {
    fn default() -> Self {
        Snapshot::new()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn loaded_holes_are_planned_and_datums_are_not_counted() {
        let hole = |id: &str, reference| HoleGeometry {
            id: id.into(),
            position_mm: [0.0, 0.0, 0.0],
            side: 1,
            reference,
        };
        let mut s = Snapshot::new();
        s.load_holes(vec![hole("D1", true), hole("H1", false), hole("H2", false)]);
        assert_eq!(
            s.hole_status,
            [
                HoleStatus::Reference,
                HoleStatus::Planned,
                HoleStatus::Planned
            ]
        );
        assert_eq!(s.counts.total, 2);
        s.set_hole("H2", HoleStatus::Done);
        assert_eq!(s.hole_status[2], HoleStatus::Done);
    }

    #[test]
    fn alarms_number_up_and_the_window_drops_acknowledged_ones_first() {
        let mut s = Snapshot::new();
        assert_eq!(s.raise_alarm("cell", "first", 1), 1);
        s.alarms[0].state = AlarmState::Acknowledged;
        for i in 0..ALARM_WINDOW as u64 {
            s.raise_alarm("robot 2", "lost", 2 + i);
        }
        assert_eq!(s.alarms.len(), ALARM_WINDOW);
        assert_eq!(s.alarms[0].id, 2, "the acknowledged one went first");
        s.raise_alarm("cell", "more", 999);
        assert_eq!(s.alarms.len(), ALARM_WINDOW);
        assert_eq!(s.alarms[0].id, 3, "then the oldest");
        assert_eq!(s.alarms.last().unwrap().id, ALARM_WINDOW as u64 + 2);
    }

    #[test]
    fn a_condition_raises_one_alarm_until_cleared_and_the_reset_rule_holds() {
        let mut s = Snapshot::new();
        let a = s.raise_condition("safety", "emergency_stop", "E-stop pressed", 1);
        assert_eq!(s.raise_condition("safety", "emergency_stop", "again", 2), a);
        assert_eq!(s.alarms.len(), 1, "one alarm while the cause lasts");
        assert!(s.alarms[0].cause_present() && !s.alarms[0].resettable());
        s.alarms[0].state = AlarmState::Acknowledged;
        assert!(!s.alarms[0].resettable(), "acknowledged, cause still there");
        assert!(s.clear_condition("emergency_stop", 3));
        assert!(!s.clear_condition("emergency_stop", 4), "cleared once");
        assert_eq!(s.alarms[0].cleared_at_us, Some(3));
        assert!(s.alarms[0].resettable());
        let b = s.raise_condition("safety", "emergency_stop", "pressed again", 5);
        assert_ne!(a, b, "a new occurrence is a new alarm");
        let e = s.raise_alarm("cell", "faulted", 6);
        let ev = s.alarms.iter().find(|x| x.id == e).unwrap();
        assert!(!ev.resettable(), "an event needs its acknowledgement first");
        assert!(!ev.cause_present());
        s.alarms
            .iter_mut()
            .for_each(|x| x.state = AlarmState::Reset);
        assert!(s.alarms.iter().all(|x| !x.resettable()), "reset once");
    }

    #[test]
    fn the_window_drops_reset_alarms_first() {
        let mut s = Snapshot::new();
        s.raise_alarm("cell", "acknowledged", 1);
        s.alarms[0].state = AlarmState::Acknowledged;
        s.raise_alarm("cell", "reset", 2);
        s.alarms[1].state = AlarmState::Reset;
        for i in 0..ALARM_WINDOW as u64 - 1 {
            s.raise_alarm("robot 1", "lost", 3 + i);
        }
        assert_eq!(s.alarms.len(), ALARM_WINDOW);
        assert_eq!(s.alarms[1].id, 3, "the reset one went first");
        assert_eq!(s.alarms[0].id, 1);
    }

    #[test]
    fn modes_are_summed_up_and_a_manual_one_or_an_open_circuit_is_not_ready() {
        let mut s = Snapshot::new();
        assert_eq!(s.operational_mode, None);
        assert_eq!(s.not_ready(), None, "unknown states do not refuse");
        s.set_mode(1, Some(OperatingMode::AutomaticExternal));
        assert_eq!(
            s.operational_mode.as_deref(),
            Some("robots differ: robot 1 AUTOMATIC_EXTERNAL, robot 2 unknown")
        );
        s.set_mode(2, Some(OperatingMode::AutomaticExternal));
        assert_eq!(s.operational_mode.as_deref(), Some("AUTOMATIC_EXTERNAL"));
        assert_eq!(s.not_ready(), None);
        s.set_mode(2, Some(OperatingMode::ManualReducedSpeed));
        assert_eq!(
            s.operational_mode.as_deref(),
            Some("robots differ: robot 1 AUTOMATIC_EXTERNAL, robot 2 MANUAL_REDUCED_SPEED")
        );
        let why = s.not_ready().unwrap();
        assert!(
            why.contains("robot 2 is in MANUAL_REDUCED_SPEED (T1)"),
            "{why}"
        );
        s.set_mode(2, Some(OperatingMode::Automatic));
        s.emergency_stop = Some(true);
        s.guard_open = Some(true);
        let why = s.not_ready().unwrap();
        assert!(
            why.contains("emergency stop is pressed") && why.contains("guard is open"),
            "{why}"
        );
        s.emergency_stop = Some(false);
        s.guard_open = Some(false);
        assert_eq!(s.not_ready(), None);
    }

    #[test]
    fn safety_states_and_positions_start_unknown_and_survive_json() {
        let s = Snapshot::new();
        assert_eq!(s.emergency_stop, None, "not read yet");
        assert_eq!(s.guard_open, None);
        assert_eq!(s.operational_mode, None);
        assert!(!s.protective_stop);
        let v = serde_json::to_value(&s).unwrap();
        assert!(v["emergency_stop"].is_null() && v["operational_mode"].is_null());
        assert!(v["robots"][0]["e1_mm"].is_null(), "{v}");
        assert!(v["robots"][0]["joints_deg"][5].is_null(), "{v}");
        let back: Snapshot = serde_json::from_value(v).unwrap();
        assert!(back.robots[0].e1_mm.is_nan());
        assert!(back.robots[1].joints_deg.iter().all(|a| a.is_nan()));
        let mut r = RobotView::new(1);
        r.e1_mm = 1200.5;
        r.joints_deg = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let back: RobotView = serde_json::from_value(serde_json::to_value(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }
}
