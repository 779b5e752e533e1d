//! The cell server and robot clients over real loopback sockets, in one
//! process: authentication and refusals, broadcast sections by address code,
//! the heartbeat watchdog, reconnects.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

use comm::client::{self, ClientConfig, Robot};
use comm::link::Encoding;
use comm::server::{Cell, CellEvent, ServerConfig};
use proto::auth::Psk;
use proto::msg::{Command, Kuka, MotionType, MoveCommand, RobotState, Section, Status};
use tokio::net::TcpListener;

struct Dummy {
    moves: u32,
}

impl Robot for Dummy {
    fn start_move(&mut self, _m: &MoveCommand) -> Result<Duration, (u16, String)> {
        self.moves += 1;
        Ok(Duration::from_millis(1))
    }
    fn status(&mut self) -> Status {
        Status {
            joints_deg: [0.0, -90.0, 90.0, 0.0, 0.0, 0.0],
            pose: Kuka::default(),
            e1_mm: 0.0,
            state: RobotState::Idle,
            error_code: 0,
            mode: Some(proto::msg::OperatingMode::AutomaticExternal),
        }
    }
    fn stop(&mut self) {}
}

fn key(n: u8) -> Psk {
    Psk::new(&[n; 32]).unwrap()
}

/// Encodes `message` on `link` and writes it to `s` (a robot by hand).
async fn send_by_hand(
    s: &mut tokio::net::TcpStream,
    link: &mut comm::link::Link,
    message: &proto::Message,
) {
    use tokio::io::AsyncWriteExt;
    let mut out = Vec::new();
    link.encode(comm::clock::now_us(), message, &mut out)
        .unwrap();
    s.write_all(&out).await.unwrap();
}

async fn cell(robots: &[u16]) -> Cell {
    let keys: HashMap<u16, Psk> = robots.iter().map(|a| (*a, key(*a as u8))).collect();
    let config = ServerConfig {
        keys,
        heartbeat: Duration::from_millis(50),
        ..ServerConfig::default()
    };
    Cell::start(
        TcpListener::bind("127.0.0.1:0").await.unwrap(),
        None,
        config,
    )
    .unwrap()
}

fn client_config(server: SocketAddr, address: u16, psk: Psk) -> ClientConfig {
    ClientConfig {
        server,
        address,
        key: Some(psk),
        encoding: Encoding::Binary,
        status_every: 5,
    }
}

fn spawn_client(
    config: ClientConfig,
) -> tokio::task::JoinHandle<Result<(), comm::server::CommError>> {
    tokio::spawn(async move {
        let mut robot = Dummy { moves: 0 };
        client::run(&config, &mut robot).await
    })
}

fn ping(addrs: &[u16]) -> Vec<Section> {
    addrs
        .iter()
        .map(|a| Section {
            address: *a,
            command: Command::Ping,
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_join_and_acknowledge_their_own_sections() {
    let cell = cell(&[1, 2]).await;
    let a = cell.local_addr();
    let mut joined = cell.events();
    let c1 = spawn_client(client_config(a, 1, key(1)));
    let c2 = spawn_client(client_config(a, 2, key(2)));
    cell.wait_for_robots(&[1, 2], Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(cell.robots(), vec![1, 2]);
    // Each robot is taken in with its first status report.
    for _ in 0..2 {
        match tokio::time::timeout(Duration::from_secs(2), joined.recv())
            .await
            .unwrap()
            .unwrap()
        {
            CellEvent::Joined {
                status: Some(s),
                rejoined: false,
                ..
            } => assert_eq!(s.state, RobotState::Idle),
            other => panic!("expected Joined with a status, got {other:?}"),
        }
    }
    let r = cell
        .broadcast(ping(&[1, 2]), Duration::from_secs(2))
        .await
        .unwrap();
    assert!(r.missing.is_empty());
    assert_eq!(r.acks.len(), 2);
    assert!(r.completed.is_some());
    // A section for robot 1 only: robot 2 receives the broadcast and ignores it.
    let r = cell
        .broadcast(ping(&[1]), Duration::from_secs(2))
        .await
        .unwrap();
    assert_eq!(r.acks.iter().map(|(a, _)| *a).collect::<Vec<_>>(), vec![1]);
    // Moves: acknowledged, then done.
    let mut ev = cell.events();
    let mv = Section {
        address: 2,
        command: Command::Move(MoveCommand {
            move_id: 42,
            target: Kuka::default(),
            config: None,
            e1_mm: 0.0,
            motion: MotionType::Ptp,
            speed: 1.0,
            start_at_us: 0,
        }),
    };
    let r = cell
        .broadcast(vec![mv], Duration::from_secs(2))
        .await
        .unwrap();
    assert_eq!(r.acks.len(), 1);
    let done = tokio::time::timeout(Duration::from_secs(2), async {
        loop {
            if let Ok(CellEvent::Done {
                address: 2,
                move_id: 42,
                ..
            }) = ev.recv().await
            {
                return;
            }
        }
    })
    .await;
    assert!(done.is_ok(), "no Done from robot 2");
    // Broadcasting to a robot that is not there is an error.
    assert!(
        cell.broadcast(ping(&[7]), Duration::from_millis(100))
            .await
            .is_err()
    );
    c1.abort();
    c2.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_key_unknown_code_and_duplicates_are_refused_while_others_work() {
    let cell = cell(&[1, 2]).await;
    let a = cell.local_addr();
    let mut ev = cell.events();
    let good = spawn_client(client_config(a, 1, key(1)));
    cell.wait_for_robots(&[1], Duration::from_secs(5))
        .await
        .unwrap();

    // Wrong key for robot 2.
    let bad = spawn_client(client_config(a, 2, key(9)));
    let e = bad.await.unwrap();
    assert!(
        matches!(
            e,
            Err(comm::server::CommError::Handshake(_)) | Err(comm::server::CommError::Io { .. })
        ),
        "{e:?}"
    );
    // Unknown address code.
    let unknown = spawn_client(client_config(a, 5, key(5)));
    assert!(unknown.await.unwrap().is_err());
    // Duplicate of robot 1 with the right key.
    let dup = spawn_client(client_config(a, 1, key(1)));
    assert!(dup.await.unwrap().is_err());

    let mut reasons = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
    while let Ok(Ok(e)) = tokio::time::timeout_at(deadline, ev.recv()).await {
        if let CellEvent::Refused { peer, reason } = e {
            assert!(peer.ip().is_loopback());
            reasons.push(reason);
        }
    }
    assert!(
        reasons.iter().any(|r| r.contains("authentication failed")),
        "{reasons:?}"
    );
    assert!(
        reasons.iter().any(|r| r.contains("unknown address code 5")),
        "{reasons:?}"
    );
    assert!(
        reasons.iter().any(|r| r.contains("already held")),
        "{reasons:?}"
    );
    // Robot 1 kept working throughout.
    let r = cell
        .broadcast(ping(&[1]), Duration::from_secs(2))
        .await
        .unwrap();
    assert!(r.missing.is_empty());
    assert_eq!(cell.robots(), vec![1]);
    good.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_robot_is_lost_within_three_heartbeats_and_may_rejoin() {
    let cell = cell(&[1, 3]).await;
    let a = cell.local_addr();
    let mut ev = cell.events();

    // A robot that authenticates by hand and then goes silent (socket open).
    let mut s = tokio::net::TcpStream::connect(a).await.unwrap();
    let mut link = comm::link::Link::new(Encoding::Binary, comm::link::Side::Robot, 3, 0);
    let nonce = proto::auth::nonce().unwrap();
    send_by_hand(&mut s, &mut link, &proto::Message::Hello { nonce }).await;
    let mut buf = vec![0u8; 4096];
    let challenge = loop {
        use tokio::io::AsyncReadExt;
        let n = s.read(&mut buf).await.unwrap();
        link.push(&buf[..n]);
        if let Some(f) = link.next_frame().unwrap() {
            break f;
        }
    };
    let proto::Message::Challenge {
        nonce: server_nonce,
    } = challenge.message
    else {
        panic!("expected a challenge");
    };
    let mac = proto::auth::client_mac(&key(3), 3, &server_nonce, &nonce);
    send_by_hand(&mut s, &mut link, &proto::Message::Auth { mac }).await;
    // The server's proof, checked as `proto::auth`'s documentation gives it:
    // HMAC-SHA256(psk, "tandem-auth-server" | address BE | client_nonce |
    // server_nonce), computed here from that text alone.
    let welcome = loop {
        use tokio::io::AsyncReadExt;
        if let Some(f) = link.next_frame().unwrap() {
            break f;
        }
        let n = s.read(&mut buf).await.unwrap();
        link.push(&buf[..n]);
    };
    let proto::Message::Welcome { mac: proof, .. } = welcome.message else {
        panic!("expected a welcome, got {:?}", welcome.message);
    };
    let documented = {
        use hmac::Mac;
        let mut m = hmac::Hmac::<sha2::Sha256>::new_from_slice(&[3u8; 32]).unwrap();
        m.update(b"tandem-auth-server");
        m.update(&3u16.to_be_bytes());
        m.update(&nonce);
        m.update(&server_nonce);
        <[u8; 32]>::from(m.finalize().into_bytes())
    };
    assert_eq!(
        proof, documented,
        "the server's proof is not the documented one"
    );
    // It sends no status report, so the server takes it in only after the
    // handshake timeout (2 s) has passed without one.
    cell.wait_for_robots(&[3], Duration::from_secs(10))
        .await
        .unwrap();
    let joined_at = std::time::Instant::now();
    let lost = tokio::time::timeout(Duration::from_secs(2), async {
        loop {
            if let Ok(CellEvent::Lost { address: 3, reason }) = ev.recv().await {
                return reason;
            }
        }
    })
    .await
    .unwrap();
    let after = joined_at.elapsed();
    assert!(lost.contains("silent"), "{lost}");
    assert!(
        // 3 periods of 50 ms, one more tick, and slack for a loaded 2-core machine.
        after <= Duration::from_millis(50 * 3 + 50 + 300),
        "lost after {after:?}"
    );
    assert!(!cell.robots().contains(&3));

    // A proper robot that disconnects and reconnects is taken back.
    let c = spawn_client(client_config(a, 1, key(1)));
    cell.wait_for_robots(&[1], Duration::from_secs(5))
        .await
        .unwrap();
    c.abort();
    let _ = c.await;
    tokio::time::timeout(Duration::from_secs(2), async {
        while cell.robots().contains(&1) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .unwrap();
    let mut ev = cell.events();
    let c = spawn_client(client_config(a, 1, key(1)));
    let rejoined = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            if let Ok(CellEvent::Joined {
                address: 1,
                rejoined,
                ..
            }) = ev.recv().await
            {
                return rejoined;
            }
        }
    })
    .await
    .unwrap();
    assert!(rejoined);
    let r = cell
        .broadcast(ping(&[1]), Duration::from_secs(2))
        .await
        .unwrap();
    assert!(r.missing.is_empty());
    c.abort();
    drop(s);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_binary_robot_from_another_ip_than_its_controller_is_refused_even_with_its_key() {
    let keys: HashMap<u16, Psk> = [1u16, 2].iter().map(|a| (*a, key(*a as u8))).collect();
    let config = ServerConfig {
        keys,
        heartbeat: Duration::from_millis(50),
        // Robot 1's controller is 127.0.0.2; the test client comes from 127.0.0.1.
        binary_from: [(1u16, "127.0.0.2".parse().unwrap())].into_iter().collect(),
        ..ServerConfig::default()
    };
    let cell = Cell::start(
        TcpListener::bind("127.0.0.1:0").await.unwrap(),
        None,
        config,
    )
    .unwrap();
    let a = cell.local_addr();
    let mut ev = cell.events();
    let refused = spawn_client(client_config(a, 1, key(1)));
    assert!(refused.await.unwrap().is_err());
    let mut reason = None;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Ok(Ok(e)) = tokio::time::timeout_at(deadline, ev.recv()).await {
        if let CellEvent::Refused { reason: r, .. } = e {
            reason = Some(r);
            break;
        }
    }
    let reason = reason.unwrap();
    assert!(reason.contains("its controller is 127.0.0.2"), "{reason}");
    // Robot 2 has no controller address: its key alone admits it.
    let good = spawn_client(client_config(a, 2, key(2)));
    cell.wait_for_robots(&[2], Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(cell.robots(), vec![2]);
    good.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_prober_is_not_told_which_address_codes_exist() {
    use tokio::io::AsyncReadExt;
    let cell = cell(&[1]).await;
    let mut ev = cell.events();
    // An unknown code (5) and a known one without its key (1): the prober
    // gets the same short refusal; the cell's events keep the reason.
    for code in [5u16, 1] {
        let mut s = tokio::net::TcpStream::connect(cell.local_addr())
            .await
            .unwrap();
        let mut link = comm::link::Link::new(Encoding::Binary, comm::link::Side::Robot, code, 0);
        let nonce = proto::auth::nonce().unwrap();
        send_by_hand(&mut s, &mut link, &proto::Message::Hello { nonce }).await;
        let mut buf = vec![0u8; 4096];
        let told = loop {
            if let Some(f) = link.next_frame().unwrap() {
                match f.message {
                    proto::Message::Refused { reason } => break reason,
                    proto::Message::Challenge { .. } => {
                        // Answer the challenge with a wrong proof.
                        let wrong = proto::Message::Auth { mac: [7; 32] };
                        send_by_hand(&mut s, &mut link, &wrong).await;
                        continue;
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
            let n = s.read(&mut buf).await.unwrap();
            assert!(n > 0, "closed without a refusal");
            link.push(&buf[..n]);
        };
        assert_eq!(
            told,
            comm::server::REFUSED_BEFORE_AUTHENTICATION,
            "code {code}"
        );
        let reason = tokio::time::timeout(Duration::from_secs(2), async {
            loop {
                if let Ok(CellEvent::Refused { reason, .. }) = ev.recv().await {
                    return reason;
                }
            }
        })
        .await
        .unwrap();
        let want = if code == 5 {
            "unknown address code 5"
        } else {
            "authentication failed"
        };
        assert!(reason.contains(want), "{reason}");
    }
}

/// A robot whose follow ends when told (a test double of the RSI object).
struct Follower {
    following: bool,
    end_asked: bool,
    stopped: bool,
}

impl Robot for Follower {
    fn start_move(&mut self, _m: &MoveCommand) -> Result<Duration, (u16, String)> {
        Ok(Duration::from_millis(1))
    }
    fn status(&mut self) -> Status {
        Dummy { moves: 0 }.status()
    }
    fn stop(&mut self) {
        self.stopped = true;
        self.following = false;
    }
    fn start_follow(&mut self, _f: &proto::FollowCommand) -> Result<(), (u16, String)> {
        self.following = true;
        Ok(())
    }
    fn end_follow(&mut self) {
        self.end_asked = true;
    }
    fn follow_ended(&mut self) -> Option<Result<(), (u16, String)>> {
        (self.following && self.end_asked).then_some(Ok(()))
    }
}

/// The next Done or Error of `address` (other events skipped).
async fn reply(ev: &mut tokio::sync::broadcast::Receiver<CellEvent>, address: u16) -> CellEvent {
    tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match ev.recv().await.unwrap() {
                e @ (CellEvent::Done { address: a, .. }
                | CellEvent::RobotError { address: a, .. })
                    if a == address =>
                {
                    return e;
                }
                _ => {}
            }
        }
    })
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrected_motion_is_refused_without_rsi_and_a_follow_ends_when_told() {
    let cell = cell(&[1, 2]).await;
    let a = cell.local_addr();
    let mut ev = cell.events();
    let _plain = spawn_client(client_config(a, 1, key(1)));
    let config = client_config(a, 2, key(2));
    let _follower = tokio::spawn(async move {
        let mut robot = Follower {
            following: false,
            end_asked: false,
            stopped: false,
        };
        let r = client::run(&config, &mut robot).await;
        (r, robot.stopped)
    });
    cell.wait_for_robots(&[1, 2], Duration::from_secs(5))
        .await
        .unwrap();
    let follow = |address, move_id| Section {
        address,
        command: Command::Follow(proto::FollowCommand {
            move_id,
            start_at_us: 0,
        }),
    };
    let lead = Section {
        address: 1,
        command: Command::LeadLin(MoveCommand {
            move_id: 6,
            target: Kuka::default(),
            config: None,
            e1_mm: 0.0,
            motion: MotionType::Lin,
            speed: 1.0,
            start_at_us: 0,
        }),
    };
    let on = proto::RsiFailure::On.code();
    // A robot without RSI: both refused as a failed RSI_ON.
    for (section, id) in [(follow(1, 5), 5), (lead, 6)] {
        let r = cell
            .broadcast(vec![section], Duration::from_secs(2))
            .await
            .unwrap();
        assert_eq!(r.acks.len(), 1);
        match reply(&mut ev, 1).await {
            CellEvent::RobotError { move_id, code, .. } => assert_eq!((move_id, code), (id, on)),
            other => panic!("{other:?}"),
        }
    }
    // The follower: a Hold does not end it, a second follow is busy, and
    // EndFollow ends it with its Done.
    cell.broadcast(vec![follow(2, 7)], Duration::from_secs(2))
        .await
        .unwrap();
    let hold = Section {
        address: 2,
        command: Command::Hold,
    };
    cell.broadcast(vec![hold], Duration::from_secs(2))
        .await
        .unwrap();
    cell.broadcast(vec![follow(2, 8)], Duration::from_secs(2))
        .await
        .unwrap();
    match reply(&mut ev, 2).await {
        CellEvent::RobotError { move_id, code, .. } => assert_eq!((move_id, code), (8, 3)),
        other => panic!("{other:?}"),
    }
    let end = Section {
        address: 2,
        command: Command::EndFollow,
    };
    cell.broadcast(vec![end], Duration::from_secs(2))
        .await
        .unwrap();
    match reply(&mut ev, 2).await {
        // Started at once (start 0): its duration is the follow's, seconds
        // at most, not the robot clock's reading.
        CellEvent::Done {
            move_id,
            duration_us,
            ..
        } => assert!(
            move_id == 7 && duration_us < 10_000_000,
            "{move_id} {duration_us}"
        ),
        other => panic!("{other:?}"),
    }
}
