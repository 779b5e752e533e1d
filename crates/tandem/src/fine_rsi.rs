//! The cell's RSI ports for fine corrections (`[[robot]] rsi` in the cell
//! config): bound before the robots are told anything, passed to the
//! runner, named to simulated robots (`robot-sim --rsi ADDR`), and how the
//! run's fine corrections were made, for the report.

use cellconfig::CellConfig;
use coord::RsiPort;
use rsi::{Cycle, Realtime};
use runner::{FineCounts, FineReport};
use serde_json::{Value, json};

use crate::Failure;

/// Binds each robot's RSI port that the config names (robot 1's first).
///
/// # Errors
/// A [`Failure`] naming the robot's `rsi.listen` and the system's reason.
pub fn bind(config: &CellConfig) -> Result<[Option<RsiPort>; 2], Failure> {
    let mut ports = [None, None];
    for r in &config.robots {
        let Some(rsi) = r.rsi else { continue };
        let cycle = Cycle::from_ms(rsi.cycle_ms).ok_or_else(|| {
            Failure::input(format!(
                "{}: {}.rsi.cycle_ms: {} ms is not an RSI cycle (4 or 12)",
                config.path.display(),
                r.table,
                rsi.cycle_ms
            ))
        })?;
        let port = RsiPort::bind(rsi.listen, cycle, Realtime::default()).map_err(|e| {
            Failure::input(format!(
                "{}: {}.rsi.listen: {e}",
                config.path.display(),
                r.table
            ))
        })?;
        if let Some(slot) = ports.get_mut(usize::from(r.address) - 1) {
            *slot = Some(port);
        }
    }
    Ok(ports)
}

/// The arguments that tell a simulated robot where its port is
/// (`--rsi ADDR --cycle-ms N`), robot 1's first; none for a robot without.
pub fn robot_sim_args(ports: &[Option<RsiPort>; 2]) -> Result<Vec<Vec<String>>, Failure> {
    ports
        .iter()
        .map(|p| match p {
            None => Ok(Vec::new()),
            Some(p) => Ok(vec![
                "--rsi".to_string(),
                p.local_addr().map_err(Failure::other)?.to_string(),
                "--cycle-ms".to_string(),
                p.cycle().ms().to_string(),
            ]),
        })
        .collect()
}

fn counts_json(c: &FineCounts) -> Value {
    json!({
        "rsi": c.rsi,
        "eki_no_rsi": c.eki,
        "eki_beyond_rsi_limits": c.beyond_rsi,
        "eki_after_rsi_failed": c.fallback,
        "eki_rsi_given_up": c.given_up,
        "rsi_cycles": c.rsi_cycles,
        "rsi_ms_mean": if c.rsi > 0 { Some(c.rsi_total_ms / c.rsi as f64) } else { None },
        "rsi_ms_max": if c.rsi > 0 { Some(c.rsi_max_ms) } else { None },
        "rsi_controller_ms_mean": if c.rsi > 0 { Some(c.rsi_controller_s * 1000.0 / c.rsi as f64) } else { None },
        "lin_modelled_ms_mean": if c.rsi > 0 && c.lin_modelled_s > 0.0 { Some(c.lin_modelled_s * 1000.0 / c.rsi as f64) } else { None },
    })
}

/// The report's `fine_corrections`: per robot, how each was made, and the
/// first fallbacks' reasons.
pub fn report_json(r: &FineReport) -> Value {
    json!({
        "robot1": counts_json(&r.counts[0]),
        "robot2": counts_json(&r.counts[1]),
        "fallbacks": r.fallbacks,
    })
}

/// One line per robot for the text report, from [`report_json`]'s form;
/// none for a robot that made no fine correction.
pub fn report_lines_json(report: &Value) -> Vec<String> {
    ["robot1", "robot2"]
        .iter()
        .enumerate()
        .filter_map(|(i, k)| {
            let c = &report[*k];
            let n = |k: &str| c[k].as_u64().unwrap_or(0);
            let (rsi, beyond, fallback, given_up, eki) = (
                n("rsi"),
                n("eki_beyond_rsi_limits"),
                n("eki_after_rsi_failed"),
                n("eki_rsi_given_up"),
                n("eki_no_rsi"),
            );
            let total = rsi + beyond + fallback + given_up + eki;
            if total == 0 {
                return None;
            }
            let mut timing = match (c["rsi_ms_mean"].as_f64(), c["rsi_ms_max"].as_f64()) {
                (Some(mean), Some(max)) => {
                    format!(" (command to Done mean {mean:.1} ms, max {max:.1} ms")
                }
                _ => String::new(),
            };
            if let Some(rsi) = c["rsi_controller_ms_mean"].as_f64() {
                timing += &format!("; {rsi:.1} ms of RSI cycles");
                if let Some(lin) = c["lin_modelled_ms_mean"].as_f64() {
                    timing += &format!(" against {lin:.1} ms modelled for the same moves as LINs");
                }
            }
            if !timing.is_empty() {
                timing += ")";
            }
            Some(format!(
                "robot {}: {total} fine corrections, {rsi} over RSI{timing}, {beyond} as EKI moves beyond the RSI limits, {fallback} after RSI failed, {given_up} after RSI was given up, {eki} without RSI",
                i + 1
            ))
        })
        .collect()
}

/// One line per robot for the text report.
pub fn report_lines(r: &FineReport) -> Vec<String> {
    report_lines_json(&report_json(r))
}
