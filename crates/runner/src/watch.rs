//! The robots as the operator interfaces show them, from the cell server's
//! events: connected or not, the last status or error text, the operating
//! mode each robot's status reports, and an alarm for as long as a robot is
//! lost (cleared when it joins again).
//!
//! Owns only the mapping from [`CellEvent`]s to the hub; the hole cycle
//! reacts to the same events itself ([`crate::Runner`]).

use comm::server::{Cell, CellEvent};
use control::Hub;

/// The alarm cause standing for robot `address` being lost.
pub fn lost_cause(address: u16) -> String {
    format!("robot {address} lost")
}

/// Keeps the robots' states in `hub` from `cell`'s events until the cell
/// server stops: the connected robots now, then every join, loss, error and
/// status. Call it before the robots connect to see their first status
/// (which a join carries) and mode.
pub fn watch_robots(cell: &Cell, hub: &Hub) -> tokio::task::JoinHandle<()> {
    let events = cell.events();
    let connected = cell.robots();
    hub.publish(|s| {
        for r in s.robots.iter_mut() {
            r.connected = connected.contains(&r.address);
        }
    });
    let hub = hub.clone();
    follow_events(events, move |e| follow(&hub, e))
}

/// Calls `f` with every event of `events` (skipping over what a slow
/// reader missed) until the cell server stops, on a task of its own.
pub fn follow_events(
    mut events: tokio::sync::broadcast::Receiver<CellEvent>,
    mut f: impl FnMut(&CellEvent) + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        loop {
            match events.recv().await {
                Ok(e) => f(&e),
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(_) => break,
            }
        }
    })
}

/// What one event changes in the hub.
fn follow(hub: &Hub, e: &CellEvent) {
    let (address, connected, text) = match e {
        CellEvent::Joined {
            address, status, ..
        } => {
            hub.clear_condition(&lost_cause(*address));
            if let Some(st) = status {
                hub.set_mode(*address, st.mode);
            }
            (*address, Some(true), "joined".to_string())
        }
        CellEvent::Lost { address, reason } => {
            let text = format!("robot {address} lost: {reason}");
            hub.raise_condition(&format!("robot {address}"), &lost_cause(*address), &text);
            (*address, Some(false), format!("lost: {reason}"))
        }
        CellEvent::RobotError { address, text, .. } => (*address, None, format!("error: {text}")),
        CellEvent::Status { address, status } => {
            hub.set_mode(*address, status.mode);
            return;
        }
        _ => return,
    };
    hub.publish(|s| {
        if let Some(r) = s.robots.iter_mut().find(|r| r.address == address) {
            if let Some(c) = connected {
                r.connected = c;
            }
            r.status = text;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::{AlarmState, OperatingMode, Snapshot};
    use proto::msg::{RobotState, Status};

    fn status(mode: Option<OperatingMode>) -> Status {
        Status {
            joints_deg: [0.0; 6],
            pose: Default::default(),
            e1_mm: 0.0,
            state: RobotState::Idle,
            error_code: 0,
            mode,
        }
    }

    /// Robot 2 joins with `status`.
    fn joined(rejoined: bool, status: Option<Status>) -> CellEvent {
        CellEvent::Joined {
            address: 2,
            peer: std::net::SocketAddr::from(([127, 0, 0, 1], 1)),
            encoding: comm::link::Encoding::Binary,
            rejoined,
            status,
        }
    }

    #[test]
    fn modes_joins_and_losses_reach_the_hub_with_a_lost_robots_alarm() {
        let hub = Hub::new(Snapshot::new());
        let manual = status(Some(OperatingMode::ManualReducedSpeed));
        follow(&hub, &joined(false, Some(manual)));
        let s = hub.snapshot();
        assert!(s.robots[1].connected);
        assert_eq!(s.robots[1].mode, Some(OperatingMode::ManualReducedSpeed));
        assert!(
            s.not_ready()
                .is_some_and(|w| w.contains("robot 2 is in MANUAL_REDUCED_SPEED"))
        );
        follow(
            &hub,
            &CellEvent::Status {
                address: 2,
                status: status(Some(OperatingMode::AutomaticExternal)),
            },
        );
        assert_eq!(
            hub.snapshot().operational_mode.as_deref(),
            Some("robots differ: robot 1 unknown, robot 2 AUTOMATIC_EXTERNAL")
        );
        follow(
            &hub,
            &CellEvent::Lost {
                address: 2,
                reason: "silent for 300 ms".into(),
            },
        );
        let s = hub.snapshot();
        assert!(!s.robots[1].connected);
        assert_eq!(s.alarms.len(), 1);
        assert_eq!(s.alarms[0].source, "robot 2");
        assert_eq!(s.alarms[0].text, "robot 2 lost: silent for 300 ms");
        assert!(s.alarms[0].cause_present());
        follow(&hub, &joined(true, None));
        let s = hub.snapshot();
        assert!(
            s.alarms[0].cleared_at_us.is_some(),
            "cleared when it is back"
        );
        assert_eq!(
            s.alarms[0].state,
            AlarmState::Active,
            "still to acknowledge"
        );
        assert!(s.alarms[0].resettable());
    }
}
