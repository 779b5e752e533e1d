//! The HMI's HTTP and WebSocket behaviour against a hub the tests drive:
//! login and sessions, the role and state checks on commands and their
//! audit, the request checks, the journal export and the live feed.

#![allow(clippy::unwrap_used)]

mod support;

use std::net::SocketAddr;

use control::{CellState, Command, HoleStatus, Hub, Identity, Role};
use futures_util::{SinkExt, StreamExt};
use reqwest::StatusCode;
use reqwest::header::{CONTENT_TYPE, COOKIE, SET_COOKIE};
use serde_json::{Value, json};
use support::{OPERATOR, VIEWER, bounded, sample_journal, serve, snapshot};
use tokio_tungstenite::tungstenite::{self, Message};

fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .no_proxy()
        .timeout(std::time::Duration::from_secs(30))
        .build()
        .unwrap()
}

/// A client whose connections come from `ip` (another loopback address).
fn client_from(ip: [u8; 4]) -> reqwest::Client {
    reqwest::Client::builder()
        .no_proxy()
        .local_address(std::net::IpAddr::from(ip))
        .timeout(std::time::Duration::from_secs(30))
        .build()
        .unwrap()
}

async fn post(
    addr: SocketAddr,
    path: &str,
    cookie: Option<&str>,
    body: Value,
) -> reqwest::Response {
    let mut req = client()
        .post(format!("http://{addr}{path}"))
        .header(CONTENT_TYPE, "application/json")
        .body(body.to_string());
    if let Some(c) = cookie {
        req = req.header(COOKIE, c);
    }
    req.send().await.unwrap()
}

async fn get(addr: SocketAddr, path: &str, cookie: Option<&str>) -> reqwest::Response {
    let mut req = client().get(format!("http://{addr}{path}"));
    if let Some(c) = cookie {
        req = req.header(COOKIE, c);
    }
    req.send().await.unwrap()
}

/// Logs in; returns the `name=value` pair for the Cookie header.
async fn login(addr: SocketAddr, (user, password): (&str, &str)) -> String {
    let res = post(
        addr,
        "/api/login",
        None,
        json!({"user": user, "password": password}),
    )
    .await;
    assert_eq!(res.status(), StatusCode::OK);
    let set = res.headers()[SET_COOKIE].to_str().unwrap().to_string();
    set.split(';').next().unwrap().to_string()
}

async fn error_of(res: reqwest::Response) -> (StatusCode, String) {
    let status = res.status();
    let body: Value = res.json().await.unwrap();
    (
        status,
        body["error"].as_str().unwrap_or_default().to_string(),
    )
}

#[tokio::test]
async fn the_right_password_opens_a_strict_httponly_session() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let res = post(
            addr,
            "/api/login",
            None,
            json!({"user": "ana", "password": OPERATOR.1}),
        )
        .await;
        assert_eq!(res.status(), StatusCode::OK);
        let set = res.headers()[SET_COOKIE].to_str().unwrap().to_string();
        let body: Value = res.json().await.unwrap();
        assert_eq!(body, json!({"user": "ana", "role": "operator"}));
        assert!(set.starts_with("tandem_session="), "{set}");
        assert!(set.contains("HttpOnly"), "{set}");
        assert!(set.contains("SameSite=Strict"), "{set}");
        assert!(
            !set.contains("Secure"),
            "plain HTTP: no Secure flag ({set})"
        );
        let token = set
            .split(';')
            .next()
            .unwrap()
            .trim_start_matches("tandem_session=");
        assert_eq!(token.len(), 64, "32 random bytes in hex: {token}");

        let cookie = format!("tandem_session={token}");
        let me: Value = get(addr, "/api/me", Some(&cookie))
            .await
            .json()
            .await
            .unwrap();
        assert_eq!(me, json!({"user": "ana", "role": "operator"}));
        let (status, msg) = error_of(get(addr, "/api/me", None).await).await;
        assert_eq!(
            (status, msg.as_str()),
            (StatusCode::UNAUTHORIZED, "not logged in")
        );
        let (status, _) = error_of(get(addr, "/api/me", Some("tandem_session=00ff")).await).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED);
    })
    .await;
}

#[tokio::test]
async fn behind_a_tls_proxy_the_cookie_is_secure() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let res = client()
            .post(format!("http://{addr}/api/login"))
            .header(CONTENT_TYPE, "application/json")
            .header("x-forwarded-proto", "https")
            .body(json!({"user": VIEWER.0, "password": VIEWER.1}).to_string())
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        assert!(
            res.headers()[SET_COOKIE]
                .to_str()
                .unwrap()
                .contains("; Secure")
        );
    })
    .await;
}

#[tokio::test]
async fn a_wrong_password_or_an_unknown_user_is_refused_alike() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        for (user, password) in [("ana", "wrong password"), ("nobody", OPERATOR.1)] {
            let res = post(
                addr,
                "/api/login",
                None,
                json!({"user": user, "password": password}),
            )
            .await;
            assert!(res.headers().get(SET_COOKIE).is_none());
            let (status, msg) = error_of(res).await;
            assert_eq!(status, StatusCode::UNAUTHORIZED);
            assert_eq!(msg, "wrong user name or password");
        }
    })
    .await;
}

#[tokio::test]
async fn five_failed_logins_lock_the_name_even_for_the_right_password() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        for i in 1..=5 {
            let res = post(
                addr,
                "/api/login",
                None,
                json!({"user": "ana", "password": format!("guess {i}")}),
            )
            .await;
            let (status, msg) = error_of(res).await;
            assert_eq!(status, StatusCode::UNAUTHORIZED, "failure {i}");
            assert_eq!(msg.contains("locked"), i == 5, "failure {i}: {msg}");
        }
        let res = post(
            addr,
            "/api/login",
            None,
            json!({"user": "ana", "password": OPERATOR.1}),
        )
        .await;
        assert!(res.headers().get(SET_COOKIE).is_none());
        let (status, msg) = error_of(res).await;
        assert_eq!(status, StatusCode::TOO_MANY_REQUESTS);
        assert!(msg.contains("too many failed logins for \"ana\""), "{msg}");
        // Another user is not affected.
        login(addr, VIEWER).await;
    })
    .await;
}

#[tokio::test]
async fn guessing_from_another_address_does_not_lock_the_operator_out_and_is_audited() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        // The guesser connects from 127.0.0.2, the operator from 127.0.0.1.
        let guesser = client_from([127, 0, 0, 2]);
        for i in 1..=6 {
            let res = guesser
                .post(format!("http://{addr}/api/login"))
                .header(CONTENT_TYPE, "application/json")
                .body(json!({"user": "ana", "password": format!("guess {i}")}).to_string())
                .send()
                .await
                .unwrap();
            let (status, msg) = error_of(res).await;
            if i < 6 {
                assert_eq!(status, StatusCode::UNAUTHORIZED, "failure {i}: {msg}");
            } else {
                assert_eq!(status, StatusCode::TOO_MANY_REQUESTS, "{msg}");
                assert!(msg.contains("127.0.0.2"), "{msg}");
            }
        }
        // The real operator, elsewhere, still gets in.
        login(addr, OPERATOR).await;
        // The failures and the lockout are in the audit trail.
        let refused: Vec<_> = hub
            .audit_log()
            .into_iter()
            .filter(|e| e.command == "login" && !e.accepted)
            .collect();
        assert_eq!(refused.len(), 5, "{refused:?}");
        assert!(refused.iter().all(|e| e.channel == "hmi 127.0.0.2"));
        assert!(refused[4].outcome.contains("locked"), "{:?}", refused[4]);
    })
    .await;
}

#[tokio::test]
async fn a_burst_of_logins_from_one_address_queues_behind_nobody() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let guesser = client_from([127, 0, 0, 3]);
        let burst: Vec<_> = (0..20)
            .map(|i| {
                let guesser = guesser.clone();
                tokio::spawn(async move {
                    let res = guesser
                        .post(format!("http://{addr}/api/login"))
                        .header(CONTENT_TYPE, "application/json")
                        .body(json!({"user": format!("x{i}"), "password": "guess"}).to_string())
                        .send()
                        .await
                        .unwrap();
                    error_of(res).await
                })
            })
            .collect();
        login(addr, OPERATOR).await;
        let mut busy = 0;
        for b in burst {
            let (status, msg) = b.await.unwrap();
            if status == StatusCode::TOO_MANY_REQUESTS {
                assert!(msg.contains("already being checked"), "{msg}");
                busy += 1;
            } else {
                assert_eq!(status, StatusCode::UNAUTHORIZED, "{msg}");
            }
        }
        // One check at a time from that address: the rest were turned away
        // at once instead of queueing ahead of the operator.
        assert!(busy > 0, "no login of the burst was turned away");
    })
    .await;
}

#[tokio::test]
async fn a_command_without_a_session_is_401_and_audited() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let (status, msg) =
            error_of(post(addr, "/api/command", None, json!({"command": "start"})).await).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED);
        assert_eq!(msg, "start refused: not logged in");
        assert_eq!(hub.snapshot().state, CellState::Idle);
        let log = hub.audit_log();
        assert_eq!(log.len(), 1);
        assert_eq!(log[0].user, "");
        assert_eq!(log[0].channel, "hmi");
        assert_eq!(log[0].command, "start");
        assert!(!log[0].accepted);
        // The trail is served too.
        let served: Value = get(addr, "/api/audit", None).await.json().await.unwrap();
        assert_eq!(served[0]["command"], "start");
        assert_eq!(served[0]["accepted"], false);
    })
    .await;
}

#[tokio::test]
async fn a_viewer_is_refused_403_audited_and_nothing_changes() {
    bounded(async {
        let hub = Hub::new(snapshot());
        hub.command(Command::Start, &Identity::local()).unwrap();
        let addr = serve(&hub, None).await;
        let cookie = login(addr, VIEWER).await;
        let seq = hub.snapshot().seq;
        let (status, msg) = error_of(
            post(
                addr,
                "/api/command",
                Some(&cookie),
                json!({"command": "hold"}),
            )
            .await,
        )
        .await;
        assert_eq!(status, StatusCode::FORBIDDEN);
        assert_eq!(
            msg,
            "hold refused: user \"vic\" does not have the operator role"
        );
        let snap = hub.snapshot();
        assert_eq!(snap.state, CellState::Running);
        assert_eq!(snap.seq, seq);
        let last = hub.audit_log().pop().unwrap();
        assert_eq!(
            (last.user.as_str(), last.role, last.accepted),
            ("vic", Role::Viewer, false)
        );
        assert_eq!(last.channel, "hmi");
        assert_eq!(last.outcome, msg);
    })
    .await;
}

#[tokio::test]
async fn an_operator_holds_and_resumes_and_a_command_out_of_turn_is_409() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let cookie = login(addr, OPERATOR).await;
        let res = post(
            addr,
            "/api/command",
            Some(&cookie),
            json!({"command": "start"}),
        )
        .await;
        assert_eq!(res.status(), StatusCode::OK);
        assert_eq!(
            res.json::<Value>().await.unwrap(),
            json!({"command": "start", "state": "running"})
        );
        let res = post(
            addr,
            "/api/command",
            Some(&cookie),
            json!({"command": "Hold"}),
        )
        .await;
        assert_eq!(res.status(), StatusCode::OK);
        assert_eq!(hub.snapshot().state, CellState::Holding);
        assert!(
            hub.snapshot().message.contains("hold by ana (hmi)"),
            "{}",
            hub.snapshot().message
        );

        let (status, msg) = error_of(
            post(
                addr,
                "/api/command",
                Some(&cookie),
                json!({"command": "start"}),
            )
            .await,
        )
        .await;
        assert_eq!(status, StatusCode::CONFLICT);
        assert_eq!(msg, "start refused: the cell is holding");

        let res = post(
            addr,
            "/api/command",
            Some(&cookie),
            json!({"command": "resume"}),
        )
        .await;
        assert_eq!(res.status(), StatusCode::OK);
        assert_eq!(hub.snapshot().state, CellState::Running);
        let log = hub.audit_log();
        let summary: Vec<(&str, bool)> = log
            .iter()
            .map(|e| (e.command.as_str(), e.accepted))
            .collect();
        assert_eq!(
            summary,
            [
                ("start", true),
                ("hold", true),
                ("start", false),
                ("resume", true)
            ]
        );
        assert!(log.iter().all(|e| e.user == "ana" && e.channel == "hmi"));
    })
    .await;
}

#[tokio::test]
async fn an_operator_acknowledges_an_alarm_others_are_refused_and_all_audited() {
    bounded(async {
        let hub = Hub::new(snapshot());
        hub.command(Command::Start, &Identity::local()).unwrap();
        hub.finish(
            CellState::Faulted,
            "held at hole H05 during drill: robot 2 lost",
        );
        let addr = serve(&hub, None).await;
        let ack = |cookie: Option<String>, id: u64| async move {
            post(
                addr,
                "/api/alarm/ack",
                cookie.as_deref(),
                json!({ "id": id }),
            )
            .await
        };
        let v: Value = get(addr, "/api/state", None).await.json().await.unwrap();
        assert_eq!(v["alarms"][0]["id"], 1);
        assert_eq!(v["alarms"][0]["state"], "active");
        assert_eq!(
            v["alarms"][0]["text"],
            "held at hole H05 during drill: robot 2 lost"
        );

        let (status, msg) = error_of(ack(None, 1).await).await;
        assert_eq!(
            (status, msg.as_str()),
            (
                StatusCode::UNAUTHORIZED,
                "acknowledge refused: not logged in"
            )
        );
        let viewer = login(addr, VIEWER).await;
        let (status, msg) = error_of(ack(Some(viewer), 1).await).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
        assert!(msg.contains("operator role"), "{msg}");
        assert_eq!(hub.snapshot().alarms[0].state, control::AlarmState::Active);

        let operator = login(addr, OPERATOR).await;
        let (status, msg) = error_of(ack(Some(operator.clone()), 9).await).await;
        assert_eq!(
            (status, msg.as_str()),
            (
                StatusCode::NOT_FOUND,
                "acknowledge refused: there is no alarm 9"
            )
        );
        let res = ack(Some(operator.clone()), 1).await;
        assert_eq!(res.status(), StatusCode::OK);
        let v: Value = res.json().await.unwrap();
        assert_eq!(v, json!({"id": 1, "state": "acknowledged"}));
        let a = hub.snapshot().alarms[0].clone();
        assert_eq!(a.acknowledged_by.as_deref(), Some("ana (hmi)"));
        let (status, msg) = error_of(ack(Some(operator), 1).await).await;
        assert_eq!(status, StatusCode::CONFLICT);
        assert!(msg.contains("acknowledged by ana (hmi)"), "{msg}");
        let (status, _) =
            error_of(post(addr, "/api/alarm/ack", None, json!({ "id": "one" })).await).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);

        let audited: Vec<_> = hub
            .audit_log()
            .into_iter()
            .filter(|e| e.command == "acknowledge")
            .map(|e| (e.user, e.accepted))
            .collect();
        assert_eq!(
            audited,
            [
                (String::new(), false),
                ("vic".into(), false),
                ("ana".into(), false),
                ("ana".into(), true),
                ("ana".into(), false),
            ]
        );
    })
    .await;
}

#[tokio::test]
async fn an_operator_resets_an_alarm_whose_cause_has_cleared_and_others_are_refused() {
    bounded(async {
        let hub = Hub::new(snapshot());
        hub.set_safety(true, false);
        let addr = serve(&hub, None).await;
        let reset = |cookie: Option<String>, id: u64| async move {
            post(
                addr,
                "/api/alarm/reset",
                cookie.as_deref(),
                json!({ "id": id }),
            )
            .await
        };
        let (status, msg) = error_of(reset(None, 1).await).await;
        assert_eq!(
            (status, msg.as_str()),
            (StatusCode::UNAUTHORIZED, "reset refused: not logged in")
        );
        let viewer = login(addr, VIEWER).await;
        let (status, _) = error_of(reset(Some(viewer), 1).await).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
        let operator = login(addr, OPERATOR).await;
        let (status, msg) = error_of(reset(Some(operator.clone()), 1).await).await;
        assert_eq!(status, StatusCode::CONFLICT, "the E-stop is still pressed");
        assert!(
            msg.contains("cannot be reset while its cause lasts"),
            "{msg}"
        );
        let (status, _) = error_of(reset(Some(operator.clone()), 5).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        hub.set_safety(false, false);
        let res = reset(Some(operator.clone()), 1).await;
        assert_eq!(res.status(), StatusCode::OK);
        let v: Value = res.json().await.unwrap();
        assert_eq!(v, json!({"id": 1, "state": "reset"}));
        let v: Value = get(addr, "/api/state", None).await.json().await.unwrap();
        assert_eq!(v["alarms"][0]["state"], "reset");
        assert_eq!(v["alarms"][0]["reset_by"], "ana (hmi)");
        let (status, msg) = error_of(reset(Some(operator), 1).await).await;
        assert_eq!(status, StatusCode::CONFLICT);
        assert!(msg.contains("was reset by ana (hmi)"), "{msg}");
        let audited: Vec<bool> = hub
            .audit_log()
            .into_iter()
            .filter(|e| e.command == "reset")
            .map(|e| e.accepted)
            .collect();
        assert_eq!(audited, [false, false, false, false, true, false]);
    })
    .await;
}

#[tokio::test]
async fn logout_ends_the_session() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let cookie = login(addr, OPERATOR).await;
        let res = post(addr, "/api/logout", Some(&cookie), json!({})).await;
        assert_eq!(res.status(), StatusCode::OK);
        assert!(
            res.headers()[SET_COOKIE]
                .to_str()
                .unwrap()
                .contains("Max-Age=0")
        );
        assert_eq!(
            res.json::<Value>().await.unwrap(),
            json!({"logged_out": true})
        );
        assert_eq!(
            get(addr, "/api/me", Some(&cookie)).await.status(),
            StatusCode::UNAUTHORIZED
        );
        let res = post(
            addr,
            "/api/command",
            Some(&cookie),
            json!({"command": "start"}),
        )
        .await;
        assert_eq!(res.status(), StatusCode::UNAUTHORIZED);
        assert_eq!(hub.snapshot().state, CellState::Idle);
    })
    .await;
}

#[tokio::test]
async fn posts_must_be_json_from_this_origin() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let cookie = login(addr, OPERATOR).await;
        // A cross-site form would send this.
        let res = client()
            .post(format!("http://{addr}/api/command"))
            .header(COOKIE, &cookie)
            .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
            .body("command=start")
            .send()
            .await
            .unwrap();
        let (status, msg) = error_of(res).await;
        assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
        assert!(msg.contains("Content-Type: application/json"), "{msg}");
        let res = client()
            .post(format!("http://{addr}/api/command"))
            .header(COOKIE, &cookie)
            .header(CONTENT_TYPE, "application/json")
            .header("origin", "http://attacker.example")
            .body(json!({"command": "start"}).to_string())
            .send()
            .await
            .unwrap();
        let (status, msg) = error_of(res).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
        assert!(msg.contains("cross-origin"), "{msg}");
        assert_eq!(hub.snapshot().state, CellState::Idle);
        assert!(
            hub.audit_log().is_empty(),
            "refused before reaching the hub"
        );
        // The same request from the page's own origin goes through.
        let res = client()
            .post(format!("http://{addr}/api/command"))
            .header(COOKIE, &cookie)
            .header(CONTENT_TYPE, "application/json; charset=utf-8")
            .header("origin", format!("http://{addr}"))
            .body(json!({"command": "start"}).to_string())
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::OK);
    })
    .await;
}

#[tokio::test]
async fn malformed_bodies_get_400_or_422_with_a_message() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let raw = |body: &'static str| {
            client()
                .post(format!("http://{addr}/api/login"))
                .header(CONTENT_TYPE, "application/json")
                .body(body)
                .send()
        };
        let (status, msg) = error_of(raw("{\"user\": ").await.unwrap()).await;
        assert_eq!(status, StatusCode::BAD_REQUEST);
        assert!(!msg.is_empty());
        let (status, msg) = error_of(raw("{\"user\": \"ana\"}").await.unwrap()).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(msg.contains("password"), "{msg}");
        let (status, msg) =
            error_of(raw("{\"user\": \"ana\", \"password\": 7}").await.unwrap()).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(msg.contains("password"), "{msg}");
        let (status, msg) = error_of(raw("[1, 2]").await.unwrap()).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{msg}");

        let cookie = login(addr, OPERATOR).await;
        let (status, msg) = error_of(
            post(
                addr,
                "/api/command",
                Some(&cookie),
                json!({"command": "halt"}),
            )
            .await,
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(
            msg,
            "command: unknown command \"halt\": use start, hold, resume or abort"
        );
        let (status, msg) = error_of(
            post(
                addr,
                "/api/command",
                Some(&cookie),
                json!({"command": "start", "force": true}),
            )
            .await,
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(msg.contains("force"), "{msg}");
        let big = "x".repeat(64 * 1024);
        let res = post(addr, "/api/command", Some(&cookie), json!({"command": big})).await;
        assert_eq!(res.status(), StatusCode::PAYLOAD_TOO_LARGE);
        assert!(
            hub.audit_log().is_empty(),
            "no malformed command reached the hub"
        );
    })
    .await;
}

#[tokio::test]
async fn unknown_routes_are_404_and_wrong_methods_405() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let (status, msg) = error_of(get(addr, "/api/nothing", None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert_eq!(msg, "no such route: GET /api/nothing");
        assert_eq!(
            get(addr, "/etc/passwd", None).await.status(),
            StatusCode::NOT_FOUND
        );
        let (status, msg) = error_of(get(addr, "/api/command", None).await).await;
        assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
        assert!(msg.contains("/api/command"), "{msg}");
    })
    .await;
}

#[tokio::test]
async fn the_page_is_served_by_the_cell_with_strict_headers() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let res = get(addr, "/", None).await;
        assert_eq!(res.status(), StatusCode::OK);
        let h = res.headers().clone();
        assert!(h[CONTENT_TYPE].to_str().unwrap().starts_with("text/html"));
        let csp = h["content-security-policy"].to_str().unwrap();
        assert!(csp.starts_with("default-src 'self'"), "{csp}");
        assert!(!csp.contains("unsafe"), "{csp}");
        assert_eq!(h["x-content-type-options"], "nosniff");
        let html = res.text().await.unwrap();
        assert!(html.contains("<script src=\"/app.js\""));
        assert_eq!(html.matches("<script").count(), 1, "no inline script");
        assert!(
            !html.contains("http://") && !html.contains("https://"),
            "nothing from elsewhere"
        );
        for (path, kind) in [
            ("/app.js", "text/javascript"),
            ("/style.css", "text/css"),
            ("/favicon.svg", "image/svg+xml"),
        ] {
            let res = get(addr, path, None).await;
            assert_eq!(res.status(), StatusCode::OK, "{path}");
            assert!(
                res.headers()[CONTENT_TYPE]
                    .to_str()
                    .unwrap()
                    .starts_with(kind),
                "{path}"
            );
            assert_eq!(res.headers()["x-content-type-options"], "nosniff");
            let text = res.text().await.unwrap();
            assert!(
                !text.contains("https://"),
                "{path} loads nothing from elsewhere"
            );
        }
        let api = get(addr, "/api/state", None).await;
        assert_eq!(api.headers()["cache-control"], "no-store");
    })
    .await;
}

#[tokio::test]
async fn state_is_the_snapshot() {
    bounded(async {
        let hub = Hub::new(snapshot());
        hub.publish(|s| s.current_hole = Some("H03".into()));
        let addr = serve(&hub, None).await;
        let v: Value = get(addr, "/api/state", None).await.json().await.unwrap();
        assert_eq!(v["state"], "idle");
        assert_eq!(v["current_hole"], "H03");
        assert_eq!(v["seq"], hub.snapshot().seq);
        assert_eq!(v["holes"].as_array().unwrap().len(), support::HOLES);
        assert_eq!(v["calibration"]["residuals"].as_array().unwrap().len(), 8);
    })
    .await;
}

#[tokio::test]
async fn the_journal_is_served_as_json_and_as_a_csv_attachment() {
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let path = sample_journal(dir.path());
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, Some(path)).await;

        let res = get(addr, "/api/journal", None).await;
        assert_eq!(res.status(), StatusCode::OK);
        let text = res.text().await.unwrap();
        // The page takes the columns' order from the keys: table order.
        let first = &text[..text.find('}').unwrap()];
        let at: Vec<usize> = journal::HOLE_COLUMNS
            .iter()
            .map(|c| first.find(&format!("\"{c}\":")).unwrap())
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{first}");
        let rows: Vec<Value> = serde_json::from_str(&text).unwrap();
        assert_eq!(rows.len(), support::COLUMNS * support::ROWS);
        assert_eq!(rows[0]["id"], "H01");
        assert_eq!(rows[0]["state"], "done");
        assert_eq!(rows[0]["drill_depth_mm"], 6.9);
        assert_eq!(rows[0]["tool_serial"], "T-0042");
        assert_eq!(rows[2]["state"], "needs_inspection");
        assert_eq!(rows[3]["state"], "skipped");
        assert_eq!(rows[4]["state"], "planned");
        assert_eq!(
            rows[0].as_object().unwrap().len(),
            journal::HOLE_COLUMNS.len()
        );

        let res = get(addr, "/api/journal.csv", None).await;
        assert_eq!(res.status(), StatusCode::OK);
        assert!(
            res.headers()[CONTENT_TYPE]
                .to_str()
                .unwrap()
                .starts_with("text/csv")
        );
        let disposition = res.headers()["content-disposition"]
            .to_str()
            .unwrap()
            .to_string();
        assert!(disposition.starts_with("attachment;"), "{disposition}");
        assert!(
            disposition.contains("filename=\"hole-journal.csv\""),
            "{disposition}"
        );
        let csv = res.text().await.unwrap();
        let lines: Vec<&str> = csv.split("\r\n").filter(|l| !l.is_empty()).collect();
        assert_eq!(lines[0], journal::HOLE_COLUMNS.join(","));
        assert_eq!(lines.len(), 1 + support::COLUMNS * support::ROWS);
        assert!(lines[1].starts_with("H01,1,done,"), "{}", lines[1]);
        assert!(
            lines[4].contains("\"normal out of tolerance, \"\"1.3 deg\"\"\""),
            "the skip reason is quoted: {}",
            lines[4]
        );
    })
    .await;
}

#[tokio::test]
async fn a_hole_is_served_with_its_journal_row_and_step_history() {
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let path = sample_journal(dir.path());
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, Some(path.clone())).await;

        let res = get(addr, "/api/hole/H01", None).await;
        assert_eq!(res.status(), StatusCode::OK);
        let v: Value = res.json().await.unwrap();
        assert_eq!(v["hole"]["id"], "H01");
        assert_eq!(v["hole"]["state"], "done");
        assert_eq!(v["hole"]["tool_serial"], "T-0042");
        assert_eq!(
            v["hole"].as_object().unwrap().len(),
            journal::HOLE_COLUMNS.len()
        );
        let steps = v["steps"].as_array().unwrap();
        // Nine steps, each begun and done, in the journal's order.
        assert_eq!(steps.len(), 18, "{steps:?}");
        assert_eq!(
            (steps[0]["step"].as_str(), steps[0]["phase"].as_str()),
            (Some("approach"), Some("begun"))
        );
        let clamp_done = steps
            .iter()
            .find(|s| s["step"] == "clamp" && s["phase"] == "done")
            .unwrap();
        assert_eq!(clamp_done["detail"]["clamp_force_robot1_n"], 800.0);
        let journal = journal::Journal::open_for_reading(&path).unwrap();
        assert_eq!(
            serde_json::to_value(journal.steps("H01").unwrap()).unwrap(),
            v["steps"]
        );

        // The failed hole: the step that failed and why.
        let v: Value = get(addr, "/api/hole/H03", None).await.json().await.unwrap();
        assert_eq!(v["hole"]["state"], "needs_inspection");
        let last = v["steps"].as_array().unwrap().last().unwrap().clone();
        assert_eq!(
            (last["step"].as_str(), last["phase"].as_str()),
            (Some("drill"), Some("failed"))
        );
        assert!(
            last["detail"].to_string().contains("spindle torque limit"),
            "{last}"
        );

        // A planned hole has no steps yet; an unknown one is 404.
        let v: Value = get(addr, "/api/hole/H05", None).await.json().await.unwrap();
        assert_eq!(v["steps"], serde_json::json!([]));
        let (status, msg) = error_of(get(addr, "/api/hole/H99", None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(
            msg.contains("H99") && msg.contains("not in the plan"),
            "{msg}"
        );
        let long = format!("/api/hole/{}", "x".repeat(300));
        let (status, _) = error_of(get(addr, &long, None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);

        let addr = serve(&hub, None).await;
        let (status, msg) = error_of(get(addr, "/api/hole/H01", None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(msg.contains("no hole journal"), "{msg}");
    })
    .await;
}

#[tokio::test]
async fn a_missing_or_unconfigured_journal_is_404_and_never_created() {
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("not-yet.sqlite");
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, Some(path.clone())).await;
        let (status, msg) = error_of(get(addr, "/api/journal", None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(msg.contains("does not exist yet"), "{msg}");
        assert!(!path.exists(), "the HMI only reads the journal");

        let addr = serve(&hub, None).await;
        let (status, msg) = error_of(get(addr, "/api/journal.csv", None).await).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(msg.contains("no hole journal"), "{msg}");

        std::fs::write(
            &path,
            b"this is not a database, just some bytes that are long enough",
        )
        .unwrap();
        let addr = serve(&hub, Some(path)).await;
        let (status, msg) = error_of(get(addr, "/api/journal", None).await).await;
        assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(msg.contains("journal"), "{msg}");
    })
    .await;
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => return serde_json::from_str(&t).unwrap(),
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            other => panic!("expected a text message, got {other:?}"),
        }
    }
}

#[tokio::test]
async fn the_feed_starts_with_the_snapshot_then_sends_each_change() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
            .await
            .unwrap();
        let first = next_json(&mut ws).await;
        let snap = hub.snapshot();
        assert_eq!(first["type"], "snapshot");
        assert_eq!(first["seq"], snap.seq);
        assert_eq!(first["changed_at_us"], snap.changed_at_us);
        assert_eq!(first["holes"].as_array().unwrap().len(), support::HOLES);
        assert_eq!(first["holes"][2]["id"], "H01");
        assert_eq!(first["hole_status"][2], "planned");
        assert_eq!(first["rails"].as_array().unwrap().len(), 2);

        hub.publish(|s| {
            s.current_hole = Some("H01".into());
            s.hole_status[2] = HoleStatus::Active;
        });
        let upd = next_json(&mut ws).await;
        let snap = hub.snapshot();
        assert_eq!(upd["type"], "update");
        assert_eq!(upd["seq"], snap.seq);
        assert_eq!(upd["changed_at_us"], snap.changed_at_us);
        assert_eq!(upd["current_hole"], "H01");
        assert_eq!(upd["hole_status"][2], "active");
        assert!(upd.get("holes").is_none(), "the geometry is sent once");
        assert!(upd.get("rails").is_none(), "unchanged keys are left out");

        // A command is a publication too.
        hub.command(Command::Start, &Identity::local()).unwrap();
        let upd = next_json(&mut ws).await;
        assert_eq!(upd["state"], "running");
        assert_eq!(upd["seq"], hub.snapshot().seq);

        ws.send(Message::Close(None)).await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn a_websocket_from_another_site_is_refused() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let mut req =
            tungstenite::client::IntoClientRequest::into_client_request(format!("ws://{addr}/ws"))
                .unwrap();
        req.headers_mut()
            .insert("origin", "http://attacker.example".parse().unwrap());
        match tokio_tungstenite::connect_async(req).await {
            Err(tungstenite::Error::Http(res)) => assert_eq!(res.status(), 403),
            other => panic!("expected a 403, got {other:?}"),
        }
        let mut req =
            tungstenite::client::IntoClientRequest::into_client_request(format!("ws://{addr}/ws"))
                .unwrap();
        req.headers_mut()
            .insert("origin", format!("http://{addr}").parse().unwrap());
        let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
        assert_eq!(next_json(&mut ws).await["type"], "snapshot");
    })
    .await;
}

/// A WebSocket to the feed from the loopback address `ip`: the socket, or
/// the HTTP status of the refusal.
async fn feed_from(addr: SocketAddr, ip: [u8; 4]) -> Result<Ws, u16> {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket
        .bind(SocketAddr::from((std::net::Ipv4Addr::from(ip), 0)))
        .unwrap();
    let tcp = socket.connect(addr).await.unwrap();
    match tokio_tungstenite::client_async(
        format!("ws://{addr}/ws"),
        tokio_tungstenite::MaybeTlsStream::Plain(tcp),
    )
    .await
    {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::Error::Http(res)) => Err(res.status().as_u16()),
        Err(e) => panic!("{e}"),
    }
}

#[tokio::test]
async fn one_address_without_a_login_takes_a_few_feed_slots_not_all() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let mut held = Vec::new();
        for _ in 0..8 {
            held.push(feed_from(addr, [127, 0, 0, 5]).await.unwrap());
        }
        assert_eq!(feed_from(addr, [127, 0, 0, 5]).await.err(), Some(429));
        // Another address still gets the feed.
        let mut other = feed_from(addr, [127, 0, 0, 1]).await.unwrap();
        assert_eq!(next_json(&mut other).await["type"], "snapshot");
        // A closed client gives its slot back.
        let mut first = held.remove(0);
        first.send(Message::Close(None)).await.unwrap();
        drop(first);
        let mut again = None;
        for _ in 0..50 {
            if let Ok(ws) = feed_from(addr, [127, 0, 0, 5]).await {
                again = Some(ws);
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
        assert!(again.is_some(), "the slot was not given back");
    })
    .await;
}

#[tokio::test]
async fn a_request_for_another_host_name_is_refused_against_dns_rebinding() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let with_host = |host: &str, path: &str| {
            client()
                .get(format!("http://{addr}{path}"))
                .header(reqwest::header::HOST, host)
                .send()
        };
        // A rebinding page: its own name on this server's address, Origin
        // and Host agreeing.
        let res = client()
            .post(format!("http://{addr}/api/command"))
            .header(reqwest::header::HOST, "evil.example")
            .header("origin", "http://evil.example")
            .header(CONTENT_TYPE, "application/json")
            .body(json!({"command": "start"}).to_string())
            .send()
            .await
            .unwrap();
        let (status, msg) = error_of(res).await;
        assert_eq!(status, StatusCode::MISDIRECTED_REQUEST, "{msg}");
        assert!(msg.contains("evil.example"), "{msg}");
        let res = with_host("evil.example:8080", "/api/state").await.unwrap();
        assert_eq!(res.status(), StatusCode::MISDIRECTED_REQUEST);
        // Its IP address, localhost and the configured name are served.
        let port = addr.port();
        for host in [
            format!("127.0.0.1:{port}"),
            format!("localhost:{port}"),
            format!("cell.example:{port}"),
            "CELL.example".to_string(),
        ] {
            let res = with_host(&host, "/api/state").await.unwrap();
            assert_eq!(res.status(), StatusCode::OK, "{host}");
        }
        assert_eq!(hub.snapshot().state, CellState::Idle);
    })
    .await;
}

/// A raw TCP connection to the HMI from the loopback address `ip`.
async fn tcp_from(addr: SocketAddr, ip: [u8; 4]) -> tokio::net::TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket
        .bind(SocketAddr::from((std::net::Ipv4Addr::from(ip), 0)))
        .unwrap();
    socket.connect(addr).await.unwrap()
}

/// Whether the server closes `tcp` (reads end or fail) before `within`.
async fn closed_within(tcp: &mut tokio::net::TcpStream, within: std::time::Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 1024];
    let deadline = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(deadline, tcp.read(&mut buf)).await {
            Err(_) => return false,
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            // An answer (the 408 of a timed-out head): read on to the close.
            Ok(Ok(_)) => continue,
        }
    }
}

/// Limits small enough to reach in a test.
fn small_limits() -> hmi::ConnectionLimits {
    hmi::ConnectionLimits {
        total: 8,
        per_source: 3,
        header_read_timeout: std::time::Duration::from_millis(400),
        request_timeout: std::time::Duration::from_secs(30),
    }
}

/// The HMI within [`small_limits`] but a patient header-read timeout, so
/// that silent connections stay until the test closes them.
async fn serve_patient(hub: &Hub) -> SocketAddr {
    let limits = hmi::ConnectionLimits {
        header_read_timeout: std::time::Duration::from_secs(30),
        ..small_limits()
    };
    support::serve_limited(hub, None, limits).await
}

#[tokio::test]
async fn a_head_sent_a_line_at_a_time_is_cut_off_and_so_is_an_idle_keep_alive() {
    use tokio::io::AsyncWriteExt;
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = support::serve_limited(&hub, None, small_limits()).await;
        // Slowloris: a header line every 150 ms never completes the head.
        let mut slow = tcp_from(addr, [127, 0, 0, 1]).await;
        slow.write_all(b"GET /api/state HTTP/1.1\r\n")
            .await
            .unwrap();
        let mut cut = false;
        for i in 0..20 {
            tokio::time::sleep(std::time::Duration::from_millis(150)).await;
            if slow
                .write_all(format!("X-Slow-{i}: 1\r\n").as_bytes())
                .await
                .is_err()
            {
                cut = true;
                break;
            }
        }
        assert!(
            cut || closed_within(&mut slow, std::time::Duration::from_secs(2)).await,
            "a head trickling in for 3 s was still open"
        );
        // A whole request is answered; the connection left idle after it is
        // closed at the same limit.
        let mut idle = tcp_from(addr, [127, 0, 0, 1]).await;
        idle.write_all(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            .await
            .unwrap();
        let mut first = [0u8; 12];
        tokio::io::AsyncReadExt::read_exact(&mut idle, &mut first)
            .await
            .unwrap();
        assert_eq!(&first, b"HTTP/1.1 200");
        assert!(
            closed_within(&mut idle, std::time::Duration::from_secs(5)).await,
            "an idle keep-alive connection was kept"
        );
    })
    .await;
}

#[tokio::test]
async fn connections_over_a_sources_share_are_closed_and_another_source_still_connects() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve_patient(&hub).await;
        // The flooding source holds its share with connections that send
        // nothing.
        let mut flood = Vec::new();
        for _ in 0..3 {
            flood.push(tcp_from(addr, [127, 0, 0, 9]).await);
        }
        // Let the server accept them before the next one.
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        let mut over = tcp_from(addr, [127, 0, 0, 9]).await;
        assert!(
            closed_within(&mut over, std::time::Duration::from_secs(5)).await,
            "a fourth connection from one source was kept"
        );
        // The operator's browser, from another address, is served.
        let res = client_from([127, 0, 0, 1])
            .get(format!("http://{addr}/api/state"))
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        // A closed connection gives its place back.
        drop(flood.pop());
        let mut served = false;
        for _ in 0..50 {
            let res = client_from([127, 0, 0, 9])
                .get(format!("http://{addr}/api/state"))
                .send()
                .await;
            if res.is_ok_and(|r| r.status() == StatusCode::OK) {
                served = true;
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
        assert!(served, "the source's place was not given back");
    })
    .await;
}

#[tokio::test]
async fn connections_over_the_total_are_closed() {
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve_patient(&hub).await;
        let mut held = Vec::new();
        for ip in 20..24u8 {
            for _ in 0..2 {
                held.push(tcp_from(addr, [127, 0, 0, ip]).await);
            }
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        let mut over = tcp_from(addr, [127, 0, 0, 30]).await;
        assert!(
            closed_within(&mut over, std::time::Duration::from_secs(5)).await,
            "a ninth connection was kept with a total of 8"
        );
    })
    .await;
}

/// Sends one raw HTTP/1.1 request over `io` and returns the whole answer
/// (the request asks the server to close the connection after it).
async fn raw_exchange<S>(io: &mut S, request: &str) -> String
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    io.write_all(request.as_bytes()).await.unwrap();
    let mut answer = Vec::new();
    // A TLS peer may end without close_notify: what was read is the answer.
    let _ = io.read_to_end(&mut answer).await;
    String::from_utf8_lossy(&answer).into_owned()
}

#[tokio::test]
async fn over_native_tls_the_hmi_logs_in_with_a_secure_cookie_and_plain_http_gets_nothing() {
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let pki = dir.path().join("pki");
        let tls = hmi::tls::server_config(&pki, &["cell.example".into()]).unwrap();
        let hub = Hub::new(snapshot());
        let addr =
            support::serve_with(&hub, None, hmi::ConnectionLimits::default(), Some(tls)).await;

        // A client that trusts the certificate the HMI made in the PKI folder.
        let pem = std::fs::read(hmi::tls::certificate_path(&pki)).unwrap();
        let mut roots = rustls::RootCertStore::empty();
        use rustls::pki_types::pem::PemObject;
        for cert in rustls::pki_types::CertificateDer::pem_slice_iter(&pem) {
            roots.add(cert.unwrap()).unwrap();
        }
        #[allow(deprecated)] // the server's provider (`hmi::tls`)
        let provider = rustls::crypto::ring::default_provider();
        let client = rustls::ClientConfig::builder_with_provider(std::sync::Arc::new(provider))
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth();
        let connector = tokio_rustls::TlsConnector::from(std::sync::Arc::new(client));
        let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
        let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
        let mut tls = connector.connect(name, tcp).await.unwrap();
        let body = json!({"user": OPERATOR.0, "password": OPERATOR.1}).to_string();
        let answer = raw_exchange(
            &mut tls,
            &format!(
                "POST /api/login HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
                 Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            ),
        )
        .await;
        assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
        let cookie = answer
            .lines()
            .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
            .unwrap();
        assert!(cookie.contains("; Secure"), "{cookie}");

        // Plain HTTP to the TLS port is not answered.
        let mut plain = tokio::net::TcpStream::connect(addr).await.unwrap();
        let answer = raw_exchange(
            &mut plain,
            "GET /api/state HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        )
        .await;
        assert!(!answer.contains("HTTP/1.1 200"), "{answer}");
    })
    .await;
}

#[tokio::test]
async fn an_operator_disposes_of_a_hole_needing_inspection_others_are_refused_and_audited() {
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let path = sample_journal(dir.path());
        let mut s = snapshot();
        s.set_hole("H03", HoleStatus::NeedsInspection);
        s.counts.needs_inspection = 1;
        let hub = Hub::new(s);
        let addr = serve(&hub, Some(path.clone())).await;
        let dispose = |cookie: Option<String>, id: &'static str, body: Value| async move {
            post(
                addr,
                &format!("/api/hole/{id}/disposition"),
                cookie.as_deref(),
                body,
            )
            .await
        };
        let scrap = json!({"disposition": "scrap", "reason": "burr through the skin"});

        let (status, msg) = error_of(dispose(None, "H03", scrap.clone()).await).await;
        assert_eq!(
            (status, msg.as_str()),
            (
                StatusCode::UNAUTHORIZED,
                "disposition refused: not logged in"
            )
        );
        let viewer = login(addr, VIEWER).await;
        let (status, msg) = error_of(dispose(Some(viewer), "H03", scrap.clone()).await).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
        assert!(msg.contains("operator role"), "{msg}");

        let operator = login(addr, OPERATOR).await;
        let op = || Some(operator.clone());
        for (id, body, want, needle) in [
            (
                "H03",
                json!({"disposition": "keep", "reason": "x"}),
                StatusCode::UNPROCESSABLE_ENTITY,
                "use accept, redo or scrap",
            ),
            (
                "H03",
                json!({"disposition": "accept", "reason": "  "}),
                StatusCode::UNPROCESSABLE_ENTITY,
                "the reason is empty",
            ),
            (
                "H03",
                json!({"disposition": "accept", "reason": "x".repeat(501)}),
                StatusCode::UNPROCESSABLE_ENTITY,
                "more than the 500",
            ),
            (
                "H03",
                json!({"disposition": "accept"}),
                StatusCode::UNPROCESSABLE_ENTITY,
                "reason",
            ),
            (
                "H01",
                scrap.clone(),
                StatusCode::CONFLICT,
                "the hole is done, not needs_inspection",
            ),
            (
                "H99",
                scrap.clone(),
                StatusCode::NOT_FOUND,
                "there is no hole H99",
            ),
        ] {
            let (status, msg) = error_of(dispose(op(), id, body.clone()).await).await;
            assert_eq!(status, want, "{id} {body}: {msg}");
            assert!(msg.contains(needle), "{id} {body}: {msg}");
        }
        assert_eq!(hub.snapshot().counts.needs_inspection, 1, "nothing changed");

        let res = dispose(op(), "H03", scrap.clone()).await;
        assert_eq!(res.status(), StatusCode::OK);
        let v: Value = res.json().await.unwrap();
        assert_eq!(
            v,
            json!({"hole": "H03", "disposition": "scrap", "state": "scrapped"})
        );
        let s = hub.snapshot();
        let i = s.holes.iter().position(|h| h.id == "H03").unwrap();
        assert_eq!(s.hole_status[i], HoleStatus::Scrapped);
        assert_eq!((s.counts.needs_inspection, s.counts.scrapped), (0, 1));
        let v: Value = get(addr, "/api/hole/H03", None).await.json().await.unwrap();
        assert_eq!(v["hole"]["state"], "scrapped");
        assert_eq!(v["hole"]["disposition"], "scrap");
        assert_eq!(v["hole"]["disposition_by"], "ana (operator, hmi)");
        assert_eq!(v["hole"]["disposition_reason"], "burr through the skin");
        // Once disposed of, the hole needs no inspection any more.
        let (status, _) = error_of(dispose(op(), "H03", scrap.clone()).await).await;
        assert_eq!(status, StatusCode::CONFLICT);

        let audited: Vec<_> = hub
            .audit_log()
            .into_iter()
            .filter(|e| e.command == "disposition")
            .map(|e| (e.user, e.accepted))
            .collect();
        // The unknown disposition and the missing field never reach the hub.
        let mut want = vec![(String::new(), false), ("vic".to_string(), false)];
        want.extend(std::iter::repeat_n(("ana".to_string(), false), 4));
        want.push(("ana".into(), true));
        want.push(("ana".into(), false));
        assert_eq!(audited, want);

        // Without a journal there is nothing to record it in.
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, Some(dir.path().join("none.sqlite"))).await;
        let operator = login(addr, OPERATOR).await;
        let res = post(addr, "/api/hole/H03/disposition", Some(&operator), scrap).await;
        let (status, msg) = error_of(res).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{msg}");
        assert!(
            !dir.path().join("none.sqlite").exists(),
            "a journal was created"
        );
    })
    .await;
}
