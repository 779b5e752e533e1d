//! Values follow the hub: a task that watches the hub's snapshots and writes
//! the variables whose value changed into the address space, stamped with
//! the snapshot's publication time, so that subscriptions are notified.
//!
//! Owns only the copy of the last values written; the model's shape lives
//! in the `model` module.

use std::sync::Arc;

use control::Snapshot;
use opcua::server::SubscriptionCache;
use opcua::types::{DataValue, DateTime, NodeId, Variant};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use crate::methods::CellNodeManager;
use crate::model;

/// 100 ns ticks from 1601-01-01 to 1970-01-01.
const UNIX_EPOCH_TICKS: i64 = 116_444_736_000_000_000;

/// An OPC UA time from microseconds since the Unix epoch.
pub fn opc_time(unix_us: u64) -> DateTime {
    let ticks = i64::try_from(unix_us)
        .ok()
        .and_then(|us| us.checked_mul(10))
        .and_then(|t| t.checked_add(UNIX_EPOCH_TICKS))
        .unwrap_or(i64::MAX);
    DateTime::from(ticks)
}

/// Equal values, NaN included (so an absent robot is not rewritten every time).
fn same(a: &Variant, b: &Variant) -> bool {
    match (a, b) {
        (Variant::Double(x), Variant::Double(y)) => x.to_bits() == y.to_bits(),
        _ => a == b,
    }
}

/// The variables of `now` that differ from `last` (same order, same ids).
pub fn changes<'a>(
    last: &[(String, Variant)],
    now: &'a [(String, Variant)],
) -> Vec<&'a (String, Variant)> {
    now.iter()
        .zip(last)
        .filter(|(n, l)| n.0 != l.0 || !same(&n.1, &l.1))
        .map(|(n, _)| n)
        .collect()
}

/// Writes the changes from `last` to `snapshot`; `last` becomes `snapshot`'s values.
fn write(
    nodes: &CellNodeManager,
    subscriptions: &SubscriptionCache,
    ns: u16,
    last: &mut Vec<(String, Variant)>,
    snapshot: &Snapshot,
) {
    let now = model::values(snapshot);
    let source = opc_time(snapshot.changed_at_us);
    let server = DateTime::now();
    let updates: Vec<(NodeId, DataValue)> = changes(last, &now)
        .into_iter()
        .map(|(id, value)| {
            let value = DataValue {
                value: Some(value.clone()),
                status: Some(model::status(snapshot, id, value)),
                source_timestamp: Some(source),
                server_timestamp: Some(server),
                ..DataValue::null()
            };
            (NodeId::new(ns, id.clone()), value)
        })
        .collect();
    if !updates.is_empty() {
        // Every id was created by `model::build`: an unknown one cannot
        // occur, and there is nobody to report it to but the next write.
        let _ = nodes.set_values(
            subscriptions,
            updates.iter().map(|(id, v)| (id, None, v.clone())),
        );
    }
    *last = now;
}

/// Follows `rx` until `stop`; `last` holds the values the model was built with.
pub async fn run(
    nodes: Arc<CellNodeManager>,
    subscriptions: Arc<SubscriptionCache>,
    ns: u16,
    mut last: Vec<(String, Variant)>,
    mut rx: watch::Receiver<Arc<Snapshot>>,
    stop: CancellationToken,
) {
    loop {
        let snapshot = rx.borrow_and_update().clone();
        write(&nodes, &subscriptions, ns, &mut last, &snapshot);
        tokio::select! {
            _ = stop.cancelled() => return,
            changed = rx.changed() => {
                if changed.is_err() {
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opcua::types::UAString;

    #[test]
    fn times_convert_from_the_unix_epoch() {
        let t = opc_time(1_700_000_000_123_456);
        assert_eq!(t.ticks(), 1_700_000_000_123_456 * 10 + UNIX_EPOCH_TICKS);
        assert_eq!(opc_time(0).ticks(), UNIX_EPOCH_TICKS);
        assert_eq!(opc_time(u64::MAX), DateTime::endtimes());
    }

    #[test]
    fn only_changed_values_are_written() {
        let a = vec![
            ("x".to_string(), Variant::Double(f64::NAN)),
            ("y".to_string(), Variant::UInt32(1)),
            ("z".to_string(), Variant::String(UAString::from("idle"))),
        ];
        let mut b = a.clone();
        assert!(changes(&a, &b).is_empty(), "NaN equals NaN here");
        b[1].1 = Variant::UInt32(2);
        let c = changes(&a, &b);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].0, "y");
    }
}
