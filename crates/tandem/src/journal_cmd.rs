//! `tandem journal`: the hole journal on the command line: the holes, the
//! steps of every hole (where a failure's cause is kept) and the event log.
//!
//! Text and CSV show each number to its unit's precision (see [`decimals`]);
//! JSON keeps the values as the journal holds them.

use std::path::PathBuf;

use clap::Args;
use journal::{HoleRecord, Journal, Phase, Step, StepRecord};
use serde::Serialize;
use serde_json::{Map, Value};

use crate::Failure;

/// `tandem journal`.
#[derive(Debug, Args)]
pub struct JournalArgs {
    /// The journal (SQLite file).
    #[arg(long)]
    db: PathBuf,
    /// Print JSON (an array of per-hole objects, or of steps with --steps).
    #[arg(long, conflicts_with = "csv")]
    json: bool,
    /// Print CSV (numbers rounded to their unit's precision).
    #[arg(long)]
    csv: bool,
    /// Print the steps of every hole instead of the holes: hole, step,
    /// start, end, result (with a failure's cause) and what was measured.
    #[arg(long, conflicts_with = "events")]
    steps: bool,
    /// Print the event log (operator commands, accepted and refused, and
    /// dispositions of holes after inspection) instead of the holes, one
    /// line per event: time, who, what, outcome (with --json an array of
    /// {at, kind, detail}).
    #[arg(long, conflicts_with = "csv")]
    events: bool,
}

/// Prints a hole journal.
pub fn journal_cmd(args: JournalArgs) -> Result<(), Failure> {
    if !args.db.is_file() {
        return Err(Failure::input(format!(
            "{}: no such journal",
            args.db.display()
        )));
    }
    let j = Journal::open_for_reading(&args.db).map_err(Failure::input)?;
    let input = |e: journal::JournalError| Failure::input(format!("{}: {e}", args.db.display()));
    if args.events {
        let events = j.events().map_err(input)?;
        if args.json {
            let list: Vec<Value> = events
                .iter()
                .map(|(at, kind, detail)| {
                    let detail = serde_json::from_str(detail)
                        .unwrap_or_else(|_| Value::String(detail.clone()));
                    serde_json::json!({"at": at, "kind": kind, "detail": detail})
                })
                .collect();
            outln!(
                "{}",
                serde_json::to_string_pretty(&list).unwrap_or_default()
            );
        } else {
            for (at, kind, detail) in &events {
                outln!("{}", event_line(at, kind, detail));
            }
        }
        return Ok(());
    }
    let holes = j.holes().map_err(input)?;
    if args.steps {
        let mut rows = Vec::new();
        for h in &holes {
            rows.extend(step_rows(&h.id, &j.steps(&h.id).map_err(input)?));
        }
        if args.json {
            outln!(
                "{}",
                serde_json::to_string_pretty(&rows).unwrap_or_default()
            );
        } else if args.csv {
            out!("{}", steps_csv(&rows));
        } else {
            out!("{}", steps_text(&rows));
        }
    } else if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&holes).unwrap_or_default()
        );
    } else if args.csv {
        let rounded: Vec<HoleRecord> = holes.iter().map(rounded_record).collect();
        out!("{}", journal::to_csv(&rounded));
    } else {
        out!("{}", holes_text(&holes));
    }
    Ok(())
}

/// How many decimals a value of this name is shown with, from its unit:
/// millimetres, degrees and the hole's corrected position to 0.001, forces
/// (N) to 0.1, energies (J) to 0.01, the components of a unit normal to
/// 0.000001; `None` for anything else (shown as it is).
pub fn decimals(name: &str) -> Option<i32> {
    if name.ends_with("_deg") || name.ends_with("_mm") || name.starts_with("corrected") {
        Some(3)
    } else if name.ends_with("_n") {
        Some(1)
    } else if name.ends_with("_j") {
        Some(2)
    } else if name.starts_with("normal") {
        Some(6)
    } else {
        None
    }
}

/// `value` (a number or an array of numbers) rounded to the precision of
/// `name`'s unit.
fn rounded(name: &str, value: &Value) -> Value {
    let Some(d) = decimals(name) else {
        return value.clone();
    };
    let scale = 10f64.powi(d);
    match value {
        Value::Number(n) if n.is_f64() => n
            .as_f64()
            .and_then(|x| serde_json::Number::from_f64((x * scale).round() / scale))
            .map_or_else(|| value.clone(), Value::Number),
        Value::Array(a) => Value::Array(a.iter().map(|v| rounded(name, v)).collect()),
        other => other.clone(),
    }
}

/// A hole record with every number rounded to its unit's precision.
fn rounded_record(h: &HoleRecord) -> HoleRecord {
    let Ok(Value::Object(o)) = serde_json::to_value(h) else {
        return h.clone();
    };
    let o: Map<String, Value> = o.iter().map(|(k, v)| (k.clone(), rounded(k, v))).collect();
    serde_json::from_value(Value::Object(o)).unwrap_or_else(|_| h.clone())
}

/// Columns of the journal left out of the text table of holes (the JSON and
/// CSV have them): the sequence, the corrected position's and the normal's
/// components, the serials, the slave's own alignment, the twin's truth,
/// and of a disposition its time, its reason (an accepted or scrapped
/// hole's result has it) and where a redo's new attempt starts.
fn left_out_of_text(column: &str) -> bool {
    [
        "seq",
        "corrected_",
        "normal_x",
        "normal_y",
        "normal_z",
        "tool_serial",
    ]
    .iter()
    .chain(&["head_serial", "slave_", "truth_", "disposition_at"])
    .chain(&["disposition_reason", "redo_after_step"])
    .any(|p| column.starts_with(p))
}

/// The columns of the text table of holes: the journal's, in table order,
/// less [`left_out_of_text`], with the result (free text) last.
pub fn hole_text_columns() -> Vec<&'static str> {
    let mut columns: Vec<&str> = journal::HOLE_COLUMNS
        .into_iter()
        .filter(|c| !left_out_of_text(c) && *c != "result")
        .collect();
    columns.push("result");
    columns
}

/// The holes as a text table of [`hole_text_columns`], tab-separated, each
/// number to its unit's precision, and a count.
fn holes_text(holes: &[HoleRecord]) -> String {
    let columns = hole_text_columns();
    let mut out = columns.join("\t");
    out.push('\n');
    for h in holes {
        let Ok(Value::Object(o)) = serde_json::to_value(rounded_record(h)) else {
            continue;
        };
        let cells: Vec<String> = columns
            .iter()
            .map(|c| match o.get(*c) {
                None | Some(Value::Null) => String::new(),
                Some(Value::String(s)) => s.clone(),
                Some(Value::Number(n)) => match (n.as_f64(), decimals(c)) {
                    (Some(x), Some(d)) if n.is_f64() => format!("{x:.*}", d as usize),
                    _ => n.to_string(),
                },
                Some(other) => other.to_string(),
            })
            .collect();
        out.push_str(&cells.join("\t"));
        out.push('\n');
    }
    out.push_str(&format!("{} holes\n", holes.len()));
    out
}

/// One step of a hole, its begin paired with its end.
#[derive(Debug, Clone, Serialize)]
pub struct StepRow {
    /// The hole.
    pub hole: String,
    /// The step.
    pub step: Step,
    /// When it began (absent when the journal holds no begin for it).
    pub start: Option<String>,
    /// When it ended (absent while it is open).
    pub end: Option<String>,
    /// `done`, `failed` or `open`.
    pub result: &'static str,
    /// Why it failed.
    pub error: Option<String>,
    /// What the step was commanded with and what it measured.
    pub measurements: Map<String, Value>,
}

/// The step log of a hole as one row per step.
fn step_rows(hole: &str, log: &[StepRecord]) -> Vec<StepRow> {
    let mut rows: Vec<StepRow> = Vec::new();
    let object = |v: &Value| v.as_object().cloned().unwrap_or_default();
    for r in log {
        if r.phase == Phase::Begun {
            rows.push(StepRow {
                hole: hole.to_owned(),
                step: r.step,
                start: Some(r.at.clone()),
                end: None,
                result: "open",
                error: None,
                measurements: object(&r.detail),
            });
            continue;
        }
        let i = match rows
            .iter()
            .rposition(|s| s.step == r.step && s.end.is_none())
        {
            Some(i) => i,
            None => {
                rows.push(StepRow {
                    hole: hole.to_owned(),
                    step: r.step,
                    start: None,
                    end: None,
                    result: "open",
                    error: None,
                    measurements: Map::new(),
                });
                rows.len() - 1
            }
        };
        let row = &mut rows[i];
        row.end = Some(r.at.clone());
        if r.phase == Phase::Failed {
            row.result = "failed";
            row.error = Some(match r.detail.get("reason") {
                Some(Value::String(s)) => s.clone(),
                _ => r.detail.to_string(),
            });
        } else {
            row.result = "done";
            row.measurements.extend(object(&r.detail));
        }
    }
    rows
}

/// A step's measurements as `name=value` pairs, rounded.
fn measurements_text(m: &Map<String, Value>) -> String {
    m.iter()
        .map(|(k, v)| match rounded(k, v) {
            Value::String(s) => format!("{k}={s}"),
            v => format!("{k}={v}"),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The columns of the steps' text table and CSV, in order.
pub const STEP_COLUMNS: [&str; 6] = ["hole", "step", "start", "end", "result", "measurements"];

fn step_cells(s: &StepRow) -> [String; 6] {
    let result = match &s.error {
        Some(e) => format!("failed: {e}"),
        None => s.result.to_owned(),
    };
    [
        s.hole.clone(),
        s.step.to_string(),
        s.start.clone().unwrap_or_default(),
        s.end.clone().unwrap_or_default(),
        result,
        measurements_text(&s.measurements),
    ]
}

fn steps_text(rows: &[StepRow]) -> String {
    let mut out = STEP_COLUMNS.join("\t");
    out.push('\n');
    for s in rows {
        out.push_str(&step_cells(s).join("\t"));
        out.push('\n');
    }
    let failed = rows.iter().filter(|s| s.result == "failed").count();
    out.push_str(&format!("{} steps, {failed} failed\n", rows.len()));
    out
}

fn steps_csv(rows: &[StepRow]) -> String {
    let field = |s: &str| {
        if s.contains([',', '"', '\n', '\r']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_owned()
        }
    };
    let mut out = STEP_COLUMNS.join(",");
    out.push_str("\r\n");
    for s in rows {
        let cells: Vec<String> = step_cells(s).iter().map(|c| field(c)).collect();
        out.push_str(&cells.join(","));
        out.push_str("\r\n");
    }
    out
}

/// One event as a line: time, who, what, outcome (an operator command);
/// time, who, the hole, the disposition, the states and the reason (an
/// operator's disposition of a hole); or time, kind and detail (any other
/// event).
fn event_line(at: &str, kind: &str, detail: &str) -> String {
    let v: Value = serde_json::from_str(detail).unwrap_or(Value::Null);
    let text = |k: &str| v.get(k).and_then(Value::as_str);
    match (
        kind,
        text("channel"),
        text("user"),
        text("command"),
        v.get("accepted").and_then(Value::as_bool),
    ) {
        ("command", Some(channel), Some(user), Some(command), Some(accepted)) => {
            let role = text("role").unwrap_or("?");
            let verdict = if accepted { "accepted" } else { "refused" };
            let outcome = text("outcome").unwrap_or("");
            format!("{at}  {user} ({role}, {channel})  {command}  {verdict}: {outcome}")
        }
        ("disposition", ..) => format!(
            "{at}  {}  disposition  hole {} {}: {} -> {} (reason: {})",
            text("by").unwrap_or("?"),
            text("hole").unwrap_or("?"),
            text("disposition").unwrap_or("?"),
            text("from").unwrap_or("?"),
            text("to").unwrap_or("?"),
            text("reason").unwrap_or(""),
        ),
        _ => format!("{at}  {kind}  {detail}"),
    }
}
