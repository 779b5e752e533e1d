//! The live feed on `/ws`: one JSON text message per publication.
//!
//! The first message is the whole snapshot, `{"type": "snapshot", ...}`,
//! with the hole geometry. Each later one is `{"type": "update", "seq",
//! "changed_at_us", ...}` carrying only the snapshot's top-level keys whose
//! value changed since the previous message (so usually `hole_status`,
//! `current_step`, `robots`, ...; never the geometry). When the geometry
//! itself changes (a new program), a whole `snapshot` is sent again. The
//! client merges updates key by key.
//!
//! The feed follows the hub's watch channel: a slow client is not queued
//! for, it gets the newest snapshot when it can take one (updates are
//! differences against what that client was last sent, so nothing is lost
//! but intermediate states).

use std::sync::Arc;

use axum::extract::ws::{Message, WebSocket};
use control::{Hub, Snapshot};
use serde_json::{Map, Value};

/// Largest message a client may send (the feed takes none but pings and
/// the close).
pub(crate) const MAX_INCOMING: usize = 4096;

/// Builds the messages for one client.
#[derive(Debug, Default)]
pub(crate) struct Encoder {
    holes: Option<Arc<Vec<control::HoleGeometry>>>,
    sent: Map<String, Value>,
}

/// The snapshot's keys, without the hole geometry (not serialised at all:
/// it is the big part and rarely changes).
fn fields(snap: &Snapshot) -> Result<Map<String, Value>, serde_json::Error> {
    let mut light = snap.clone();
    light.holes = Arc::default();
    match serde_json::to_value(&light)? {
        Value::Object(mut m) => {
            m.remove("holes");
            Ok(m)
        }
        other => Err(serde::ser::Error::custom(format!(
            "a snapshot serialised as {other}, not an object"
        ))),
    }
}

impl Encoder {
    /// The whole snapshot, as the first message or after a geometry change.
    pub(crate) fn full(&mut self, snap: &Snapshot) -> Result<String, serde_json::Error> {
        let fields = fields(snap)?;
        let mut msg = Map::with_capacity(fields.len() + 2);
        msg.insert("type".into(), Value::from("snapshot"));
        msg.extend(fields.clone());
        msg.insert("holes".into(), serde_json::to_value(&*snap.holes)?);
        self.holes = Some(snap.holes.clone());
        self.sent = fields;
        serde_json::to_string(&msg)
    }

    /// The message for a new publication: a whole snapshot when the
    /// geometry changed, else the changed keys.
    pub(crate) fn next(&mut self, snap: &Snapshot) -> Result<String, serde_json::Error> {
        let same_holes = self
            .holes
            .as_ref()
            .is_some_and(|h| Arc::ptr_eq(h, &snap.holes) || **h == *snap.holes);
        if !same_holes {
            return self.full(snap);
        }
        let fields = fields(snap)?;
        let mut msg = Map::new();
        msg.insert("type".into(), Value::from("update"));
        for (k, v) in &fields {
            let always = k == "seq" || k == "changed_at_us";
            if always || self.sent.get(k) != Some(v) {
                msg.insert(k.clone(), v.clone());
            }
        }
        self.sent = fields;
        serde_json::to_string(&msg)
    }
}

/// Feeds one client until it closes or the connection fails.
pub(crate) async fn feed(mut socket: WebSocket, hub: Hub) {
    let mut rx = hub.subscribe();
    let mut encoder = Encoder::default();
    let first = {
        let snap = rx.borrow_and_update().clone();
        encoder.full(&snap)
    };
    let Ok(first) = first else {
        return;
    };
    if socket.send(Message::Text(first.into())).await.is_err() {
        return;
    }
    loop {
        tokio::select! {
            incoming = socket.recv() => match incoming {
                // Pings are answered by the socket itself; anything else
                // from the client is ignored.
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => return,
                Some(Ok(_)) => {}
            },
            changed = rx.changed() => {
                if changed.is_err() {
                    return;
                }
                let snap = rx.borrow_and_update().clone();
                let Ok(text) = encoder.next(&snap) else {
                    return;
                };
                if socket.send(Message::Text(text.into())).await.is_err() {
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use control::{HoleGeometry, HoleStatus};

    fn parse(s: &str) -> Map<String, Value> {
        match serde_json::from_str(s).unwrap() {
            Value::Object(m) => m,
            other => panic!("not an object: {other}"),
        }
    }

    fn snapshot() -> Snapshot {
        let mut s = Snapshot::new();
        s.holes = Arc::new(vec![HoleGeometry {
            id: "H1".into(),
            position_mm: [1.0, 2.0, 0.0],
            side: 1,
            reference: false,
        }]);
        s.hole_status = vec![HoleStatus::Planned];
        s.seq = 7;
        s.changed_at_us = 1_000;
        s
    }

    #[test]
    fn the_first_message_is_whole_then_only_changes() {
        let mut e = Encoder::default();
        let mut s = snapshot();
        let first = parse(&e.full(&s).unwrap());
        assert_eq!(first["type"], "snapshot");
        assert_eq!(first["seq"], 7);
        assert_eq!(first["holes"][0]["id"], "H1");
        assert_eq!(first["hole_status"][0], "planned");
        assert!(first.contains_key("robots"));

        s.seq = 8;
        s.changed_at_us = 2_000;
        s.hole_status[0] = HoleStatus::Active;
        let upd = parse(&e.next(&s).unwrap());
        assert_eq!(upd["type"], "update");
        assert_eq!(upd["seq"], 8);
        assert_eq!(upd["changed_at_us"], 2_000);
        assert_eq!(upd["hole_status"][0], "active");
        assert!(!upd.contains_key("holes"));
        assert!(!upd.contains_key("robots"), "unchanged keys are left out");

        s.seq = 9;
        let upd = parse(&e.next(&s).unwrap());
        assert_eq!(upd.len(), 3, "{upd:?}");
    }

    #[test]
    fn new_geometry_sends_the_whole_snapshot_again() {
        let mut e = Encoder::default();
        let mut s = snapshot();
        e.full(&s).unwrap();
        // The same geometry in a new allocation is no change.
        s.holes = Arc::new((*s.holes).clone());
        assert_eq!(parse(&e.next(&s).unwrap())["type"], "update");
        let mut holes = (*s.holes).clone();
        holes[0].id = "H9".into();
        s.holes = Arc::new(holes);
        let msg = parse(&e.next(&s).unwrap());
        assert_eq!(msg["type"], "snapshot");
        assert_eq!(msg["holes"][0]["id"], "H9");
    }
}
