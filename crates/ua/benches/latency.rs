//! Latency from `hub.publish` to the data-change notification at an OPC UA
//! client on loopback: the snapshot's `changed_at_us` to the moment the
//! client's callback sees the new `Cell.HolesDone`, same clock.
//!
//! The client is async-opcua's own, in this process, subscribed with a 10 ms
//! publishing interval and sampling interval 0 (the server's minimums: see
//! `ua::MIN_PUBLISHING_INTERVAL_MS`, `ua::SUBSCRIPTION_TICK_MS`). Each of a
//! bounded number of changes waits for its notification, then a varying
//! pause (0 to 12 ms) so that changes fall at every phase of the server's
//! publishing tick.
//!
//! `cargo bench -p ua --bench latency`

use std::error::Error;
use std::sync::Arc;
use std::time::Duration;

use control::{Hub, Role, Snapshot, Users};
use opcua::client::{ClientBuilder, DataChangeCallback, IdentityToken, Password};
use opcua::crypto::SecurityPolicy;
use opcua::types::{
    AttributeId, MessageSecurityMode, MonitoredItemCreateRequest, MonitoringMode,
    MonitoringParameters, NodeId, ReadValueId, TimestampsToReturn, Variant,
};
use tokio::sync::mpsc;

/// Changes measured per security mode.
const CHANGES: u32 = 300;
/// Bound on one notification's arrival.
const WAIT: Duration = Duration::from_secs(5);

type BoxError = Box<dyn Error + Send + Sync>;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted.get(i).copied().unwrap_or(f64::NAN)
}

/// Measures one security mode; returns latencies (ms).
async fn measure(
    dir: &std::path::Path,
    policy: SecurityPolicy,
    mode: MessageSecurityMode,
    identity: IdentityToken,
) -> Result<Vec<f64>, BoxError> {
    let mut users = Users::default();
    users.set("ana", Role::Operator, "correct horse")?;
    let hub = Hub::new(Snapshot::new());
    let mut config = ua::UaConfig::new(
        "127.0.0.1:0".parse()?,
        hub.clone(),
        Arc::new(users),
        dir.join("server-pki"),
    );
    config.anonymous_read = true;
    config.trust_client_certs = true;
    let server = ua::start(config).await?;
    let url = server.endpoint_url();
    let holes_done = NodeId::new(server.namespace_index(), "Cell.HolesDone");

    let mut client = ClientBuilder::new()
        .application_name("Tandem latency bench")
        .application_uri("urn:tandem:bench")
        .product_uri("urn:tandem:bench")
        .pki_dir(dir.join("client-pki"))
        .create_sample_keypair(true)
        .trust_server_certs(true)
        .session_retry_limit(3)
        .client()
        .map_err(|e| e.join("; "))?;
    let (session, event_loop) = client
        .connect_to_matching_endpoint((url.as_str(), policy.to_str(), mode), identity)
        .await?;
    let event_loop = event_loop.spawn();
    if !tokio::time::timeout(WAIT, session.wait_for_connection()).await? {
        return Err("the session did not connect".into());
    }

    let (tx, mut rx) = mpsc::unbounded_channel::<(u64, u32)>();
    let callback = DataChangeCallback::new(move |value, _item| {
        let at = control::hub::now_us();
        if let Some(Variant::UInt32(done)) = value.value {
            let _ = tx.send((at, done));
        }
    });
    let subscription = session
        .create_subscription(Duration::from_millis(10), 300, 10, 0, 0, true, callback)
        .await?;
    session
        .create_monitored_items(
            subscription,
            TimestampsToReturn::Both,
            vec![MonitoredItemCreateRequest {
                item_to_monitor: ReadValueId {
                    node_id: holes_done,
                    attribute_id: AttributeId::Value as u32,
                    ..Default::default()
                },
                monitoring_mode: MonitoringMode::Reporting,
                requested_parameters: MonitoringParameters {
                    sampling_interval: 0.0,
                    queue_size: 10,
                    discard_oldest: true,
                    ..Default::default()
                },
            }],
        )
        .await?;
    // The value at subscription time.
    tokio::time::timeout(WAIT, rx.recv()).await?;

    let mut latencies = Vec::with_capacity(CHANGES as usize);
    let mut phase: u64 = 7;
    for i in 1..=CHANGES {
        hub.publish(|s| s.counts.done = i);
        let published = hub.snapshot().changed_at_us;
        loop {
            let (at, done) = tokio::time::timeout(WAIT, rx.recv())
                .await?
                .ok_or("the subscription ended")?;
            if done == i {
                latencies.push(at.saturating_sub(published) as f64 / 1000.0);
                break;
            }
        }
        phase = (phase * 1_103_515_245 + 12_345) % (1 << 31);
        tokio::time::sleep(Duration::from_micros(phase % 12_000)).await;
    }
    session.disconnect().await?;
    let _ = event_loop.await;
    server.shutdown_and_wait().await?;
    Ok(latencies)
}

fn main() -> Result<(), BoxError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let dir = tempfile::tempdir()?;
    let cases = [
        (
            "None / anonymous",
            SecurityPolicy::None,
            MessageSecurityMode::None,
            IdentityToken::Anonymous,
        ),
        (
            "Basic256Sha256 SignAndEncrypt / operator",
            SecurityPolicy::Basic256Sha256,
            MessageSecurityMode::SignAndEncrypt,
            IdentityToken::UserName("ana".into(), Password("correct horse".into())),
        ),
    ];
    println!(
        "OPC UA data-change latency, hub.publish -> client callback, loopback, {CHANGES} changes each"
    );
    println!(
        "server: subscription tick {} ms, min publishing interval {} ms, min sampling interval {} ms; \
         client: publishing interval 10 ms, sampling interval 0",
        ua::SUBSCRIPTION_TICK_MS,
        ua::MIN_PUBLISHING_INTERVAL_MS,
        ua::MIN_SAMPLING_INTERVAL_MS
    );
    println!(
        "{:<42} {:>6} {:>8} {:>8} {:>8}",
        "security", "n", "p50 ms", "p99 ms", "max ms"
    );
    for (i, (name, policy, mode, identity)) in cases.into_iter().enumerate() {
        let case_dir = dir.path().join(i.to_string());
        let mut l = runtime.block_on(measure(&case_dir, policy, mode, identity))?;
        l.sort_by(f64::total_cmp);
        println!(
            "{:<42} {:>6} {:>8.2} {:>8.2} {:>8.2}",
            name,
            l.len(),
            percentile(&l, 0.5),
            percentile(&l, 0.99),
            l.last().copied().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
