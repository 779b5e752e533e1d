//! Latency of the live feed: from `hub.publish` (the snapshot's
//! `changed_at_us`) to the WebSocket message parsed by a client on
//! loopback, for 1 and 10 connected clients.
//!
//! `cargo bench -p hmi --bench latency` prints a table. Each run publishes
//! [`PUBLICATIONS`] changes, one every [`PERIOD`] (a hole finished, the
//! robots moved, a response time added: what the runner publishes while
//! drilling), and is bounded by [`RUN_LIMIT`].

#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use control::hub::now_us;
use control::{HoleGeometry, HoleStatus, Hub, Snapshot, Users};
use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::Message;

const PUBLICATIONS: u64 = 2000;
const PERIOD: Duration = Duration::from_millis(2);
const RUN_LIMIT: Duration = Duration::from_secs(60);
const HOLES: usize = 240;

fn snapshot() -> Snapshot {
    let mut s = Snapshot::new();
    s.program = "bench".into();
    s.program_loaded = true;
    s.holes = Arc::new(
        (0..HOLES)
            .map(|i| HoleGeometry {
                id: format!("H{i}"),
                position_mm: [(i % 24) as f64 * 40.0, (i / 24) as f64 * 40.0, 0.0],
                side: 1,
                reference: i < 4,
            })
            .collect(),
    );
    s.hole_status = (0..HOLES)
        .map(|i| {
            if i < 4 {
                HoleStatus::Reference
            } else {
                HoleStatus::Planned
            }
        })
        .collect();
    s
}

struct Figures {
    clients: usize,
    received: usize,
    expected: usize,
    p50_us: u64,
    p99_us: u64,
    max_us: u64,
    wall: Duration,
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

async fn run(clients: usize) -> Figures {
    let hub = Hub::new(snapshot());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let server = tokio::spawn(hmi::serve(
        listener,
        hmi::HmiConfig {
            hub: hub.clone(),
            users: Arc::new(Users::default()),
            hosts: Vec::new(),
            limits: hmi::ConnectionLimits::default(),
            tls: None,
        },
    ));
    let first_seq = hub.snapshot().seq;
    let last_seq = first_seq + PUBLICATIONS;
    let mut readers = Vec::new();
    let mut ready = Vec::new();
    for _ in 0..clients {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
            .await
            .unwrap();
        // The whole snapshot first.
        match ws.next().await {
            Some(Ok(Message::Text(_))) => {}
            other => panic!("no first snapshot: {other:?}"),
        }
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        ready.push(rx);
        readers.push(tokio::spawn(async move {
            let _ = tx.send(());
            let mut latencies = Vec::with_capacity(PUBLICATIONS as usize);
            while let Some(Ok(msg)) = ws.next().await {
                let Message::Text(text) = msg else { continue };
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                let at = now_us();
                let changed = v["changed_at_us"].as_u64().unwrap();
                latencies.push(at.saturating_sub(changed));
                if v["seq"].as_u64().unwrap() >= last_seq {
                    break;
                }
            }
            latencies
        }));
    }
    for r in ready {
        r.await.unwrap();
    }
    let start = Instant::now();
    let mut tick = tokio::time::interval(PERIOD);
    for i in 0..PUBLICATIONS {
        tick.tick().await;
        let hole = 4 + (i as usize % (HOLES - 4));
        hub.publish(|s| {
            s.current_hole = Some(format!("H{hole}"));
            s.current_step = Some(
                [
                    journal::Step::Drill,
                    journal::Step::Countersink,
                    journal::Step::Rivet,
                ][i as usize % 3],
            );
            s.hole_status[hole] = if i % 2 == 0 {
                HoleStatus::Active
            } else {
                HoleStatus::Done
            };
            s.robots[0].e1_mm = i as f64;
            s.robots[1].e1_mm = 2.0 * i as f64;
            s.push_responses([(1, 3.0 + (i % 7) as f64 * 0.1), (2, 3.2)]);
        });
    }
    let mut all = Vec::new();
    for r in readers {
        let lat = tokio::time::timeout(RUN_LIMIT, r)
            .await
            .expect("a client never saw the last publication")
            .unwrap();
        all.extend(lat);
    }
    let wall = start.elapsed();
    server.abort();
    all.sort_unstable();
    Figures {
        clients,
        received: all.len(),
        expected: clients * PUBLICATIONS as usize,
        p50_us: percentile(&all, 0.50),
        p99_us: percentile(&all, 0.99),
        max_us: all.last().copied().unwrap_or(0),
        wall,
    }
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    println!(
        "HMI live feed latency, hub.publish -> WebSocket message parsed on loopback\n\
         ({PUBLICATIONS} publications, one every {} ms, {HOLES} holes, 2 robots, 600 response samples)\n",
        PERIOD.as_millis()
    );
    println!(
        "{:>8} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "clients", "messages", "p50 ms", "p99 ms", "max ms", "run s"
    );
    for clients in [1, 10] {
        let f = rt.block_on(async {
            tokio::time::timeout(RUN_LIMIT * 2, run(clients))
                .await
                .expect("the run took too long")
        });
        println!(
            "{:>8} {:>4}/{:<5} {:>10.3} {:>10.3} {:>10.3} {:>8.1}",
            f.clients,
            f.received,
            f.expected,
            f.p50_us as f64 / 1000.0,
            f.p99_us as f64 / 1000.0,
            f.max_us as f64 / 1000.0,
            f.wall.as_secs_f64()
        );
    }
    println!(
        "\nmessages: received / published x clients; fewer means the feed coalesced \
         publications a client could not take in time (it always gets the newest)."
    );
}
