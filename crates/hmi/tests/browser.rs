//! The HMI in headless Chromium against a server fed by a test runner:
//! the page loads, holes change colour as they are drilled, an operator
//! logs in, Hold holds and Resume resumes, and a viewer's Hold is refused
//! by the server (the page shows why; the audit trail has it). Writes a
//! screenshot of each view to `<target>/hmi-screenshots/`; with
//! `TANDEM_HMI_DOCS=1` also to `docs/hmi-*.png` for the README.
//!
//! Needs `chromium` and `chromedriver` (see `support/browser.rs`); fails
//! without them unless `TANDEM_SKIP_BROWSER=1`.

#![allow(clippy::unwrap_used)]

mod support;

use std::sync::Arc;

use control::{CellState, Hub};
use fantoccini::Locator;
use serde_json::Value;
use support::browser::{Browser, skipped};
use support::{OPERATOR, VIEWER, bounded, serve, snapshot, spawn_runner};
use tokio::sync::Semaphore;

/// The fill colour of hole `id` on the map, as the browser computed it.
async fn hole_fill(b: &Browser, id: &str) -> String {
    let v = b
        .js(&format!(
            "const m = document.querySelector('#hole-map g.hole[data-id=\"{id}\"] .mark');\n\
             return m ? getComputedStyle(m).fill : null;"
        ))
        .await;
    v.as_str().unwrap_or_default().to_string()
}

async fn hole_status(b: &Browser, id: &str) -> String {
    let v = b
        .js(&format!(
            "const g = document.querySelector('#hole-map g.hole[data-id=\"{id}\"]');\n\
             return g ? g.getAttribute('data-status') : null;"
        ))
        .await;
    v.as_str().unwrap_or_default().to_string()
}

async fn wait_hole(b: &Browser, id: &str, status: &str) {
    let what = format!("hole {id} to be {status} on the map");
    b.wait(&what, |c| async move {
        let v = c
            .execute(
                &format!(
                    "const g = document.querySelector('#hole-map g.hole[data-id=\"{id}\"]');\n\
                     return g ? g.getAttribute('data-status') : null;"
                ),
                Vec::new(),
            )
            .await
            .ok()?;
        (v.as_str() == Some(status)).then_some(())
    })
    .await;
}

async fn enabled(b: &Browser, id: &str) -> bool {
    b.client
        .find(Locator::Id(id))
        .await
        .unwrap()
        .is_enabled()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_drives_the_cell_from_the_browser() {
    if skipped() {
        return;
    }
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let journal = dir.path().join("journal.sqlite");
        let hub = Hub::new(snapshot());
        let steps = Arc::new(Semaphore::new(0));
        let runner = spawn_runner(hub.clone(), Some(journal.clone()), steps.clone());
        let addr = serve(&hub, Some(journal)).await;
        let b = Browser::launch(1440, 1000).await;
        let url = format!("http://{addr}/");

        // The page loads, fed by the WebSocket.
        b.client.goto(&url).await.unwrap();
        assert_eq!(b.client.title().await.unwrap(), "Tandem cell");
        b.wait_text("#state", "idle").await;
        b.wait_text("#link", "live").await;
        let marks = b
            .client
            .find_all(Locator::Css("#hole-map g.hole"))
            .await
            .unwrap();
        assert_eq!(marks.len(), support::HOLES);
        assert_eq!(hole_status(&b, "D1").await, "reference");
        assert_eq!(hole_status(&b, "H01").await, "planned");
        let planned_fill = hole_fill(&b, "H01").await;
        for id in ["cmd-start", "cmd-hold", "cmd-resume", "cmd-abort"] {
            assert!(!enabled(&b, id).await, "{id} is enabled before a login");
        }

        // An operator logs in: Start (only) applies to an idle cell.
        b.log_in(OPERATOR).await;
        b.wait_text("#who", "ana · operator").await;
        assert!(enabled(&b, "cmd-start").await);
        assert!(
            !enabled(&b, "cmd-resume").await,
            "resume does not apply while idle"
        );
        b.click("cmd-start").await;
        b.wait_text("#state", "running").await;
        b.wait_text("#command-result", "start accepted").await;

        // Holes change colour as the runner works them.
        wait_hole(&b, "H01", "active").await;
        assert_eq!(b.text("#current-hole").await, "H01");
        steps.add_permits(3);
        wait_hole(&b, "H03", "done").await;
        wait_hole(&b, "H04", "active").await;
        let done_fill = hole_fill(&b, "H01").await;
        assert_ne!(
            done_fill, planned_fill,
            "a done hole is drawn in another colour"
        );
        assert_eq!(done_fill, "rgb(46, 157, 91)");
        assert_eq!(hole_fill(&b, "H02").await, done_fill);

        // Hold: holding while the hole in progress finishes, then held.
        b.click("cmd-hold").await;
        b.wait_text("#state", "holding").await;
        steps.add_permits(1);
        b.wait_text("#state", "held").await;
        assert_eq!(hub.snapshot().state, CellState::Held);
        wait_hole(&b, "H04", "done").await;
        assert_eq!(
            hole_status(&b, "H05").await,
            "planned",
            "nothing is drilled while held"
        );
        assert!(enabled(&b, "cmd-resume").await);
        assert!(!enabled(&b, "cmd-hold").await);

        // Resume: the next hole begins.
        b.click("cmd-resume").await;
        b.wait_text("#state", "running").await;
        wait_hole(&b, "H05", "active").await;
        steps.add_permits(7);
        wait_hole(&b, "H06", "skipped").await;
        wait_hole(&b, "H10", "needs_inspection").await;
        wait_hole(&b, "H12", "active").await;

        // A viewer: the buttons are off, and a Hold forced through the page
        // is refused by the server, shown, and audited.
        b.click("logout-button").await;
        b.wait("the login form to return", |c| async move {
            c.find(Locator::Id("login-form"))
                .await
                .ok()?
                .is_displayed()
                .await
                .ok()?
                .then_some(())
        })
        .await;
        b.log_in(VIEWER).await;
        b.wait_text("#who", "vic · viewer").await;
        assert!(!enabled(&b, "cmd-hold").await, "a viewer cannot press Hold");
        b.js("const h = document.getElementById('cmd-hold'); h.disabled = false; h.click();")
            .await;
        let shown = b
            .wait_text("#command-result", "does not have the operator role")
            .await;
        assert_eq!(
            shown,
            "hold refused: user \"vic\" does not have the operator role"
        );
        assert_eq!(hub.snapshot().state, CellState::Running);
        let audited = hub.audit_log().pop().unwrap();
        assert_eq!((audited.user.as_str(), audited.accepted), ("vic", false));
        b.wait("the refusal in the audit table", |c| async move {
            let rows = c
                .find_all(Locator::Css("#audit-table tbody tr.refused"))
                .await
                .ok()?;
            let first = rows.first()?.text().await.ok()?;
            (first.contains("vic") && first.contains("hold")).then_some(())
        })
        .await;

        // The journal view reads the runner's journal; the filter narrows it.
        b.wait("the journal table", |c| async move {
            let rows = c
                .find_all(Locator::Css("#journal-table tbody tr"))
                .await
                .ok()?;
            (rows.len() == support::COLUMNS * support::ROWS).then_some(())
        })
        .await;
        b.click("journal-refresh").await;
        b.wait("H10 in the journal as needs_inspection", |c| async move {
            let row = c
                .find(Locator::Css("#journal-table tr[data-id=\"H10\"]"))
                .await
                .ok()?;
            row.text()
                .await
                .ok()?
                .contains("needs_inspection")
                .then_some(())
        })
        .await;
        let filter = b.client.find(Locator::Id("journal-filter")).await.unwrap();
        filter.send_keys("needs_inspection").await.unwrap();
        let rows = b
            .client
            .find_all(Locator::Css("#journal-table tbody tr"))
            .await
            .unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(b.text("#journal-status").await, "1 of 24 holes");
        filter.clear().await.unwrap();
        b.js("document.getElementById('journal-filter').dispatchEvent(new Event('input'))")
            .await;
        let href = b
            .client
            .find(Locator::Id("journal-csv"))
            .await
            .unwrap()
            .attr("href")
            .await
            .unwrap();
        assert_eq!(href.as_deref(), Some("/api/journal.csv"));

        // A click on a hole: its journal record and step history.
        b.js(
            "document.querySelector('#hole-map g.hole[data-id=\"H10\"] .mark')\n\
              .dispatchEvent(new MouseEvent('click', {bubbles: true}));",
        )
        .await;
        b.wait_text("#hole-steps tbody", "spindle torque limit")
            .await;
        assert_eq!(b.text("#hole-title").await, "H10");
        assert_eq!(
            b.text("#hole-record dd[data-key=\"state\"]").await,
            "needs_inspection"
        );
        let failed: Value = b
            .js(
                "const r = document.querySelector('#hole-steps tbody tr.phase-failed');\n\
                 return r ? r.dataset.step : null;",
            )
            .await;
        assert_eq!(failed, "drill");
        b.js(
            "document.querySelector('#hole-map g.hole[data-id=\"H01\"] .mark')\n\
              .dispatchEvent(new MouseEvent('click', {bubbles: true}));",
        )
        .await;
        b.wait_text("#hole-steps tbody", "clamp_force_robot1_n 800")
            .await;
        let rows: Value = b
            .js("return document.querySelectorAll('#hole-steps tbody tr').length")
            .await;
        assert_eq!(rows, 18, "every step of H01, begun and done");
        b.click("hole-close").await;
        let hidden: Value = b
            .js("return document.getElementById('view-hole').hidden")
            .await;
        assert_eq!(hidden, true);

        // The other views are drawn from the snapshot.
        let robots = b.text("#robots tbody").await;
        assert!(
            robots.contains("robot 1") && robots.contains("connected"),
            "{robots}"
        );
        let series: Value = b
            .js("return document.querySelectorAll('#response-chart path.series').length")
            .await;
        assert_eq!(series, 2, "one response-time line per robot");
        let bars: Value = b
            .js("return document.querySelectorAll('#calibration-chart rect.bar').length")
            .await;
        assert_eq!(bars, 8, "one bar per common point");
        let numbers = b.text("#calibration-numbers").await;
        assert!(
            numbers.contains("RMS") && numbers.contains("mm"),
            "{numbers}"
        );
        let cell: Value = b
            .js("return document.querySelectorAll('#cell-map line.rail').length")
            .await;
        assert_eq!(cell, 2, "both rails from above");

        // No script error and nothing blocked by the Content-Security-Policy.
        let errors: Value = b.js("return hmi.errors").await;
        assert_eq!(errors, Value::Array(Vec::new()));

        b.screenshot_views("hmi", |_| None).await;

        b.close().await;
        runner.abort();
    })
    .await;
}

/// The class attribute of the element with id `id`.
async fn class_of(b: &Browser, id: &str) -> String {
    let v = b
        .js(&format!(
            "const e = document.getElementById('{id}'); return e ? e.className : null;"
        ))
        .await;
    v.as_str().unwrap_or_default().to_string()
}

/// Waits until the element with id `id` has class `want`.
async fn wait_class(b: &Browser, id: &str, want: &str) {
    let what = format!("#{id} to have class {want:?}");
    b.wait(&what, |c| async move {
        let v = c
            .execute(
                &format!("return document.getElementById('{id}').className"),
                Vec::new(),
            )
            .await
            .ok()?;
        v.as_str()?.split(' ').any(|k| k == want).then_some(())
    })
    .await;
}

fn console_operator() -> control::Identity {
    control::Identity {
        user: "ana".into(),
        role: control::Role::Operator,
        channel: "test".into(),
    }
}

/// What breaks the header's layout at the window's size: an item whose
/// parts wrap onto a second line, a text line taller than one line, a
/// header taller than its three rows (140 px), a page wider than the window.
const LAYOUT_PROBLEMS: &str = r#"
const problems = [];
const line = (e) => parseFloat(getComputedStyle(e).lineHeight) || 20;
for (const sel of ['.safety', '#login-form', '#who-box', '.commands', '.status', '#now']) {
  const box = document.querySelector(sel);
  if (!box || box.offsetParent === null) continue;
  const tops = [...box.children].filter((c) => c.offsetParent !== null && c.getBoundingClientRect().height > 0)
    .map((c) => Math.round(c.getBoundingClientRect().top + c.getBoundingClientRect().height / 2));
  if (tops.length && Math.max(...tops) - Math.min(...tops) > 4) problems.push(`${sel} wraps onto two lines`);
}
for (const sel of ['.brand', '#now', '#counts', '.program > div:first-child', '#message', '#state']) {
  const e = document.querySelector(sel);
  if (!e || e.offsetParent === null) continue;
  const h = e.getBoundingClientRect().height;
  const sub = sel === '.brand' ? 2 : 1;
  if (h > line(e) * sub * 1.5 + 10) problems.push(`${sel} is ${h} px high: it wraps`);
}
const header = document.getElementById('top').getBoundingClientRect().height;
if (header > 140) problems.push(`the header is ${header} px high`);
const doc = document.documentElement;
if (doc.scrollWidth > window.innerWidth) problems.push(`the page is ${doc.scrollWidth} px wide in a ${window.innerWidth} px window`);
return problems;
"#;

/// The header fits a 1280 x 800 window: nothing wraps, no horizontal scroll.
async fn assert_fits(b: &Browser, when: &str) {
    let problems = b.js(LAYOUT_PROBLEMS).await;
    assert_eq!(problems, Value::Array(Vec::new()), "at 1280 x 800, {when}");
}

/// The header at a panel PC's 1280 x 800, driven through the hub by hand:
/// safety states not read yet are shown as unknown, an operator's Hold is
/// no protective stop, a fault is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_header_shows_only_what_is_known() {
    if skipped() {
        return;
    }
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let b = Browser::launch(1280, 800).await;
        b.client.goto(&format!("http://{addr}/")).await.unwrap();
        b.wait_text("#state", "idle").await;
        b.wait_text("#link", "live").await;
        let size: Value = b.js("return [window.innerWidth, window.innerHeight]").await;
        assert_eq!(size[0], 1280, "{size}");
        assert_fits(&b, "idle, logged out").await;

        // Safety: the E-stop, the guard and the mode not read yet: grey
        // "unknown", never a healthy-looking lamp.
        for (id, text) in [
            ("estop", "E-stop: unknown"),
            ("guard", "guard: unknown"),
            ("mode", "mode: unknown"),
        ] {
            assert_eq!(b.text(&format!("#{id}")).await, text);
            assert!(class_of(&b, id).await.contains("unknown"), "{id}");
        }
        assert!(!class_of(&b, "pstop").await.contains("warn"));

        // Positions not yet reported are "–", never zeros.
        let a1: Value = b
            .js("return document.querySelector('#robots tr[data-address=\"1\"] td:nth-child(5)').textContent")
            .await;
        assert_eq!(a1, "–", "A1 before the first status");
        hub.publish(|s| s.robots[0].joints_deg = [12.5, 0.0, 90.0, 0.0, 45.0, 0.0]);
        b.wait("A1 once known", |c| async move {
            let v = c
                .execute(
                    "return document.querySelector('#robots tr[data-address=\"1\"] td:nth-child(5)').textContent",
                    Vec::new(),
                )
                .await
                .ok()?;
            (v.as_str() == Some("12.50")).then_some(())
        })
        .await;

        // A normal Hold: held between holes, the protective stop stays off.
        let op = console_operator();
        hub.command(control::Command::Start, &op).unwrap();
        hub.command(control::Command::Hold, &op).unwrap();
        let runner = hub.clone();
        let checkpoint = tokio::spawn(async move { runner.checkpoint().await });
        b.wait_text("#state", "held").await;
        assert_eq!(class_of(&b, "pstop").await, "lamp off");
        b.wait_text("#next-action", "Press Resume").await;
        assert_eq!(b.text("#next-message").await, "hold by ana (test)");
        hub.command(control::Command::Resume, &op).unwrap();
        checkpoint.await.unwrap();
        b.wait_text("#state", "running").await;

        // The phase is always shown: a step with its hole, the runner's
        // phase text, else what the state means.
        hub.publish(|s| {
            s.current_hole = Some("H05".into());
            s.current_step = Some(journal::Step::Reference);
        });
        b.wait_text("#phase", "referencing the datum holes").await;
        assert_eq!(b.text("#now").await.split_whitespace().collect::<Vec<_>>().join(" "),
            "now referencing the datum holes before H05");
        hub.publish(|s| s.current_step = Some(journal::Step::FootChange));
        b.wait_text("#phase", "changing the pressure feet").await;
        hub.publish(|s| s.current_step = Some(journal::Step::Drill));
        b.wait_text("#phase", "drilling").await;
        assert_eq!(b.text("#at-hole").await, "at");
        hub.publish(|s| {
            s.current_step = None;
            s.phase = "rail travel to E1 1800 mm".into();
        });
        b.wait_text("#phase", "rail travel to E1 1800 mm").await;
        assert_fits(&b, "on rail travel").await;
        assert_eq!(b.text("#current-hole").await, "");
        hub.publish(|s| s.phase.clear());
        b.wait_text("#phase", "between holes").await;

        // A source that publishes the E-stop: the lamp shows it.
        hub.publish(|s| s.emergency_stop = Some(false));
        wait_class(&b, "estop", "ok").await;
        assert_eq!(b.text("#estop").await, "E-stop");
        hub.publish(|s| s.emergency_stop = Some(true));
        wait_class(&b, "estop", "alarm").await;

        // A fault: the protective stop lights, the whole message is
        // readable and the page says how to go on.
        let message = "held at hole H05 during drill: robot 2 lost: receive: connection reset \
                       by peer (and in the safe state: robot 2 spindle: no answer within 2 s)";
        hub.finish(CellState::Faulted, message);
        b.wait_text("#state", "faulted").await;
        wait_class(&b, "pstop", "warn").await;
        let title: Value = b.js("return document.getElementById('message').title").await;
        assert_eq!(title, message, "the header's message has the whole text on hover");
        assert_eq!(b.text("#next-message").await, message);
        let shown: Value = b
            .js("const e = document.getElementById('next-message');\n\
                 return !document.getElementById('next').hidden && e.scrollWidth <= e.clientWidth \
                 && e.getBoundingClientRect().height > 0;")
            .await;
        assert_eq!(shown, true, "the panel shows the message whole");
        assert_fits(&b, "faulted with a long message").await;
        b.log_in(OPERATOR).await;
        b.wait_text("#who", "ana · operator").await;
        assert_fits(&b, "logged in").await;
        let next = b.text("#next-action").await;
        assert!(
            next.contains("tandem demo --resume DIR") && next.contains("tandem run"),
            "{next}"
        );

        let errors: Value = b.js("return hmi.errors").await;
        assert_eq!(errors, Value::Array(Vec::new()));
        b.close().await;
    })
    .await;
}

/// The text and class of robot `address`'s link cell in the robots table.
async fn robot_link(b: &Browser, address: u16) -> (String, String) {
    let v = b
        .js(&format!(
            "const td = document.querySelector('#robots tr[data-address=\"{address}\"] td.link');\n\
             return td ? [td.textContent, td.className, td.parentNode.lastChild.textContent] : null;"
        ))
        .await;
    (
        v[0].as_str().unwrap_or_default().to_string(),
        format!(
            "{} | {}",
            v[1].as_str().unwrap_or_default(),
            v[2].as_str().unwrap_or_default()
        ),
    )
}

/// A finished job: the robots' links closing is shown as the job's end,
/// not as a red failure, and the last command's answer is cleared; a fault
/// still shows a lost robot in red.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_normal_end_does_not_look_like_a_failure() {
    if skipped() {
        return;
    }
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let b = Browser::launch(1280, 800).await;
        b.client.goto(&format!("http://{addr}/")).await.unwrap();
        b.wait_text("#state", "idle").await;
        b.log_in(OPERATOR).await;
        b.wait_text("#who", "ana · operator").await;
        b.click("cmd-start").await;
        b.wait_text("#command-result", "start accepted").await;

        hub.finish(CellState::Finished, "every hole worked");
        hub.publish(|s| {
            for r in &mut s.robots {
                r.connected = false;
                r.status = "lost: receive: connection reset by peer".into();
            }
        });
        b.wait_text("#state", "finished").await;
        b.wait("robot 2's link to show the job's end", |c| async move {
            let v = c
                .execute(
                    "return document.querySelector('#robots tr[data-address=\"2\"] td.link').textContent",
                    Vec::new(),
                )
                .await
                .ok()?;
            (v.as_str() == Some("job ended")).then_some(())
        })
        .await;
        let (text, class) = robot_link(&b, 2).await;
        assert_eq!(text, "job ended");
        assert_eq!(class, "link neutral | ", "neutral, no stale status");
        assert_eq!(b.text("#command-result").await, "", "the answer to Start is stale");
        assert_eq!(b.text("#phase").await, "job ended");

        // A normal end raises no alarm.
        assert_eq!(b.text("#alarm-count").await, "none");

        // The same link lost in a fault is a failure.
        let hub2 = Hub::new(snapshot());
        let addr2 = serve(&hub2, None).await;
        hub2.command(control::Command::Start, &console_operator()).unwrap();
        hub2.publish(|s| s.current_hole = Some("H05".into()));
        hub2.finish(CellState::Faulted, "robot 2 lost: receive: connection reset by peer");
        hub2.publish(|s| {
            s.robots[1].connected = false;
            s.robots[1].status = "lost: receive: connection reset by peer".into();
        });
        b.client.goto(&format!("http://{addr2}/")).await.unwrap();
        b.wait_text("#state", "faulted").await;
        b.wait_text("#robots tr[data-address=\"2\"] td.link", "not connected").await;
        let (_, class) = robot_link(&b, 2).await;
        assert!(class.starts_with("link bad"), "{class}");

        // The fault is an alarm: time, source, text, state; the operator
        // (still logged in: same origin's cookie, another port) acknowledges it.
        b.wait_text("#alarm-table tbody", "robot 2 lost").await;
        let row: Value = b
            .js("return [...document.querySelectorAll('#alarm-table tbody tr[data-id=\"1\"] td')].map((t) => t.textContent)")
            .await;
        assert_eq!(row[1], "cell, hole H05");
        let marked: Value = b
            .js("return document.querySelector('#hole-map g.hole[data-id=\"H05\"]').classList.contains('alarmed')")
            .await;
        assert_eq!(marked, true, "the faulted hole is marked on the map");
        assert_eq!(row[2], "robot 2 lost: receive: connection reset by peer");
        assert_eq!(row[3], "active");
        assert_eq!(row[4], "AcknowledgeReset");
        b.log_in(OPERATOR).await;
        b.wait_text("#who", "ana · operator").await;
        b.wait("the Acknowledge button enabled", |c| async move {
            let v = c
                .execute("const b = document.querySelector('#alarm-table button.ack'); return b && !b.disabled;", Vec::new())
                .await
                .ok()?;
            (v == Value::Bool(true)).then_some(())
        })
        .await;
        b.js("document.querySelector('#alarm-table button.ack').click()").await;
        b.wait_text("#alarm-table tbody", "acknowledged by ana (hmi)").await;
        assert_eq!(b.text("#alarm-result").await, "alarm 1 acknowledged");
        assert_eq!(b.text("#alarm-count").await, "0 active of 1, newest first");
        let marked: Value = b
            .js("return document.querySelector('#hole-map g.hole[data-id=\"H05\"]').classList.contains('alarmed')")
            .await;
        assert_eq!(marked, false, "an acknowledged alarm no longer marks its hole");
        let audited = hub2.audit_log().pop().unwrap();
        assert_eq!((audited.command.as_str(), audited.accepted), ("acknowledge", true));

        // Reset beside Acknowledge: the acknowledged fault may be reset.
        wait_reset_enabled(&b, 1).await;
        b.js("document.querySelector('#alarm-table button.reset[data-id=\"1\"]').click()").await;
        b.wait_text("#alarm-table tbody", "reset by ana (hmi)").await;
        assert_eq!(b.text("#alarm-result").await, "alarm 1 reset");
        let audited = hub2.audit_log().pop().unwrap();
        assert_eq!((audited.command.as_str(), audited.accepted), ("reset", true));

        // An E-stop's alarm: Reset waits for its cause to clear.
        hub2.set_safety(true, false);
        b.wait_text("#alarm-table tbody", "emergency stop pressed").await;
        wait_class(&b, "estop", "alarm").await;
        let v: Value = b.js(&reset_enabled(2)).await;
        assert_eq!(v, Value::Bool(false), "not while the E-stop is pressed");
        let why: Value = b
            .js("return document.querySelector('#alarm-table button.reset[data-id=\"2\"]').title")
            .await;
        assert_eq!(why, "its cause is still present");
        assert!(b.text("#alarm-table tbody").await.contains("cause present"));
        hub2.set_safety(false, false);
        wait_class(&b, "estop", "ok").await;
        wait_reset_enabled(&b, 2).await;
        b.js("document.querySelector('#alarm-table button.reset[data-id=\"2\"]').click()").await;
        b.wait_text("#alarm-result", "alarm 2 reset").await;
        assert!(b.text("#alarm-table tbody").await.contains("cleared"));
        b.close().await;
    })
    .await;
}

/// A script answering whether alarm `id`'s Reset button is enabled (`null`
/// without one).
fn reset_enabled(id: u64) -> String {
    format!(
        "const b = document.querySelector('#alarm-table button.reset[data-id=\"{id}\"]'); \
         return b ? !b.disabled : null;"
    )
}

/// Waits until alarm `id`'s Reset button is enabled.
async fn wait_reset_enabled(b: &Browser, id: u64) {
    let js = reset_enabled(id);
    b.wait(&format!("Reset of alarm {id} enabled"), |c| {
        let js = js.clone();
        async move {
            let v = c.execute(&js, Vec::new()).await.ok()?;
            (v == Value::Bool(true)).then_some(())
        }
    })
    .await;
}

/// Pixel distance on the hole map between the centres of holes `a` and `b`.
const MARK_DISTANCE: &str = r#"
const c = (id) => { const r = document.querySelector(`#hole-map g.hole[data-id="${id}"] .mark`).getBoundingClientRect();
  return [r.left + r.width / 2, r.top + r.height / 2]; };
const [a, b] = [c(arguments[0]), c(arguments[1])];
return Math.hypot(a[0] - b[0], a[1] - b[1]);
"#;

/// The scale bar of `#svg`: [its length in mm, its length in px].
async fn scale_bar(b: &Browser, svg: &str) -> (f64, f64) {
    let v = b
        .js(&format!(
            "const l = document.querySelector('#{svg} line.scale-bar[data-mm]');\n\
             return [Number(l.dataset.mm), l.getBoundingClientRect().width];"
        ))
        .await;
    (v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
}

async fn mark_distance(b: &Browser, a: &str, c: &str) -> f64 {
    b.client
        .execute(MARK_DISTANCE, vec![a.into(), c.into()])
        .await
        .unwrap()
        .as_f64()
        .unwrap()
}

fn near(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs()
}

/// The hole map: ids on hover, a true scale bar, zoom by buttons and wheel,
/// the drilling side marked, state colours unlike the robots'; the cell
/// view: a true scale bar and the panel's outline when published.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hole_map_and_cell_view_can_be_read() {
    if skipped() {
        return;
    }
    bounded(async {
        let hub = Hub::new(snapshot());
        let addr = serve(&hub, None).await;
        let b = Browser::launch(1280, 800).await;
        b.client.goto(&format!("http://{addr}/")).await.unwrap();
        b.wait_text("#state", "idle").await;
        wait_hole(&b, "H05", "planned").await;

        // Hover: the id, side and state in a tip.
        b.js("const m = document.querySelector('#hole-map g.hole[data-id=\"H05\"] .mark');\n\
              const r = m.getBoundingClientRect();\n\
              m.dispatchEvent(new MouseEvent('mouseover', {bubbles: true, clientX: r.left + 2, clientY: r.top + 2}));")
            .await;
        let tip: Value = b
            .js("const t = document.getElementById('hole-tip'); return t.hidden ? null : t.textContent;")
            .await;
        assert_eq!(tip, "H05 (side 1): planned");

        // The scale bar's pixels per mm are the map's: H01 to H02 is 150 mm.
        let per_mm = mark_distance(&b, "H01", "H02").await / 150.0;
        let (mm, px) = scale_bar(&b, "hole-map").await;
        assert!(near(px / mm, per_mm, 0.02), "bar {px} px for {mm} mm, map {per_mm} px/mm");
        assert_eq!(b.text("#hole-scale text").await, format!("{mm} mm"));

        // Zoom in by the button, out by the wheel, back to the whole panel.
        b.click("zoom-in").await;
        let zoomed = mark_distance(&b, "H01", "H02").await / 150.0;
        assert!(near(zoomed, per_mm * 1.5, 0.02), "{zoomed} vs {per_mm}");
        assert_eq!(b.text("#zoom-level").await, "150 %");
        let (mm, px) = scale_bar(&b, "hole-map").await;
        assert!(near(px / mm, zoomed, 0.02), "the bar follows the zoom");
        b.js("const m = document.getElementById('hole-map'); const r = m.getBoundingClientRect();\n\
              m.dispatchEvent(new WheelEvent('wheel', {deltaY: 100, bubbles: true, cancelable: true, clientX: r.left + r.width / 2, clientY: r.top + r.height / 2}));")
            .await;
        assert_eq!(b.text("#zoom-level").await, "120 %");
        b.click("zoom-fit").await;
        assert_eq!(b.text("#zoom-level").await, "100 %");
        assert!(near(mark_distance(&b, "H01", "H02").await / 150.0, per_mm, 0.01));

        // The drilling side: side 2 holes carry a dot, and the legend says so.
        let dots: Value = b
            .js("return ['H01', 'H02'].map((id) => !!document.querySelector(`#hole-map g.hole[data-id=\"${id}\"] .side-dot`))")
            .await;
        assert_eq!(dots, serde_json::json!([false, true]), "H01 side 1, H02 side 2");
        assert!(b.text("#hole-legend").await.contains("drilled from side 2"));

        // No state colour is a robot's colour (robot 1 blue, robot 2 orange).
        let colours: Value = b
            .js("return [...document.querySelectorAll('#hole-legend .legend-item:not(.side) .swatch')]\n\
                 .map((s) => getComputedStyle(s).backgroundColor.match(/\\d+/g).slice(0, 3).map(Number));")
            .await;
        let colours = colours.as_array().unwrap();
        assert_eq!(colours.len(), 7);
        for c in colours {
            let c: Vec<f64> = c.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            for robot in [[31.0, 111.0, 209.0], [217.0, 115.0, 13.0]] {
                let d = (0..3).map(|i| (c[i] - robot[i]).powi(2)).sum::<f64>().sqrt();
                assert!(d > 75.0, "state colour {c:?} is too near robot colour {robot:?}");
            }
        }

        // The cell view: its scale bar against the rails, 2400 mm apart.
        let rails: Value = b
            .js("return [...document.querySelectorAll('#cell-map line.rail')].map((l) => l.getBoundingClientRect().top)")
            .await;
        let per_mm = (rails[0].as_f64().unwrap() - rails[1].as_f64().unwrap()).abs() / 2400.0;
        let (mm, px) = scale_bar(&b, "cell-map").await;
        assert!(near(px / mm, per_mm, 0.03), "cell bar {px} px for {mm} mm, rails {per_mm} px/mm");
        assert!(b.text("#cell-map").await.contains("extent of its holes"));
        // A published outline is drawn at its true size.
        hub.publish(|s| {
            s.panel_outline_mm = vec![[-150.0, 0.0], [1200.0, 0.0], [1200.0, 450.0], [-150.0, 450.0]]
        });
        let width = b
            .wait("the panel outline", |c| async move {
                c.execute(
                    "const p = document.querySelector('#cell-map polygon[data-outline]');\n\
                     return p ? p.getBoundingClientRect().width : null;",
                    Vec::new(),
                )
                .await
                .ok()?
                .as_f64()
            })
            .await;
        let per_mm_now = {
            let (mm, px) = scale_bar(&b, "cell-map").await;
            px / mm
        };
        assert!(near(width, 1350.0 * per_mm_now, 0.03), "outline {width} px");

        let errors: Value = b.js("return hmi.errors").await;
        assert_eq!(errors, Value::Array(Vec::new()));
        b.close().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_disposes_of_a_hole_needing_inspection_a_viewer_cannot() {
    if skipped() {
        return;
    }
    bounded(async {
        let dir = tempfile::tempdir().unwrap();
        let path = support::sample_journal(dir.path());
        let mut s = snapshot();
        s.set_hole("H01", control::HoleStatus::Done);
        s.set_hole("H03", control::HoleStatus::NeedsInspection);
        s.counts.needs_inspection = 1;
        let hub = Hub::new(s);
        let addr = serve(&hub, Some(path)).await;
        let b = Browser::launch(1280, 800).await;
        b.client.goto(&format!("http://{addr}/")).await.unwrap();
        wait_hole(&b, "H03", "needs_inspection").await;
        let open = |id: &str| {
            format!(
                "document.querySelector('#hole-map g.hole[data-id=\"{id}\"] .mark')\n\
                 .dispatchEvent(new MouseEvent('click', {{bubbles: true}}));"
            )
        };

        // A done hole offers no disposition; its drill step shows the
        // twin's truth it was scored against, and no other step does.
        b.js(&open("H01")).await;
        b.wait_text("#hole-record dd[data-key=\"state\"]", "done").await;
        let hidden: Value = b
            .js("return document.getElementById('hole-disposition').hidden")
            .await;
        assert_eq!(hidden, true);
        let truth: Value = b
            .js("return [...document.querySelectorAll('#hole-steps tbody tr')]\n\
                 .filter((r) => r.lastChild.textContent).map((r) => [r.dataset.step, r.lastChild.textContent])")
            .await;
        assert_eq!(
            truth,
            serde_json::json!([["drill", "master 0.110 mm · axis 0.021° · slave 0.135 mm · axis 0.032° · coaxiality 0.047 mm · axes apart 0.026°"]])
        );
        assert_eq!(
            b.text("#hole-truth").await,
            "scored against the twin's truth at: drill (the tools clamped while the master drilled)"
        );
        assert!(!b.text("#hole-steps tbody").await.contains("truth_"), "the detail repeats the truth");

        // A viewer sees the choice for H03, disabled; the server refuses it too.
        b.log_in(VIEWER).await;
        b.wait_text("#who", "viewer").await;
        b.js(&open("H03")).await;
        b.wait_text("#hole-record dd[data-key=\"state\"]", "needs_inspection")
            .await;
        assert_eq!(
            b.text("#hole-truth").await,
            "no step scored against a truth (only the twin knows it)"
        );
        b.wait("the disposition shown", |c| async move {
            let v = c
                .execute("return document.getElementById('hole-disposition').hidden", Vec::new())
                .await
                .ok()?;
            (v == Value::Bool(false)).then_some(())
        })
        .await;
        for id in ["dispose-accept", "dispose-redo", "dispose-scrap", "disposition-reason"] {
            assert!(!enabled(&b, id).await, "{id} enabled for a viewer");
        }
        let refused: Value = b
            .js("return fetch('/api/hole/H03/disposition', {method: 'POST', credentials: 'same-origin',\n\
                   headers: {'Content-Type': 'application/json'},\n\
                   body: JSON.stringify({disposition: 'scrap', reason: 'I say so'})}).then((r) => r.status)")
            .await;
        assert_eq!(refused, 403);
        b.click("logout-button").await;

        // The operator: no reason is refused, with the server's words; a
        // reason and Scrap scrap it, on the map and in the details.
        b.log_in(OPERATOR).await;
        b.wait_text("#who", "operator").await;
        b.wait("the disposition enabled", |c| async move {
            let e = c.find(Locator::Id("dispose-scrap")).await.ok()?;
            e.is_enabled().await.ok()?.then_some(())
        })
        .await;
        b.click("dispose-scrap").await;
        b.wait_text("#disposition-result", "the reason is empty").await;
        assert_eq!(hole_status(&b, "H03").await, "needs_inspection");
        let reason = b.client.find(Locator::Id("disposition-reason")).await.unwrap();
        reason.send_keys("burr through the skin").await.unwrap();
        b.click("dispose-scrap").await;
        b.wait_text("#disposition-result", "now scrapped").await;
        wait_hole(&b, "H03", "scrapped").await;
        b.wait_text("#hole-record dd[data-key=\"state\"]", "scrapped").await;
        assert_eq!(
            b.text("#hole-record dd[data-key=\"disposition_reason\"]").await,
            "burr through the skin"
        );
        assert_eq!(
            b.text("#hole-record dd[data-key=\"disposition_by\"]").await,
            "ana (operator, hmi)"
        );
        let hidden: Value = b
            .js("return document.getElementById('hole-disposition').hidden")
            .await;
        assert_eq!(hidden, true, "a scrapped hole needs no disposition");
        let scrapped = hole_fill(&b, "H03").await;
        assert_ne!(scrapped, hole_fill(&b, "H01").await);
        assert!(b.text("#counts").await.contains("1 scrapped"));
        assert!(b.text("#hole-legend").await.contains("scrapped"));

        let errors: Value = b.js("return hmi.errors").await;
        assert_eq!(errors, Value::Array(Vec::new()));
        b.close().await;
    })
    .await;
}
