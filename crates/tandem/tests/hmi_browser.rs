//! The web HMI in headless Chromium against a real `tandem demo` on the
//! twin: the demo waits for an operator's Start, the holes change colour as
//! they are drilled, Hold holds between holes and Resume resumes, a
//! viewer's Hold is refused and audited, and after the run the journal,
//! the response times and the calibration report are on the page.
//! Screenshots go to `<target>/hmi-screenshots/demo-*.png`; with
//! `TANDEM_HMI_DOCS=1` the README's `docs/hmi-*.png` are written from here.
//!
//! A second test runs `tandem run --programs` on loopback robots: the
//! operator chooses the program and types the panel's serial in the page,
//! a bad serial is refused with its reason, the job runs, and the summary
//! and the choice of the next job are shown when it ends.
//!
//! Needs `chromium` and `chromedriver`; fails without them unless
//! `TANDEM_SKIP_BROWSER=1`.

#![allow(clippy::unwrap_used)]

#[path = "../../hmi/tests/support/browser.rs"]
mod browser;
#[path = "support/cell.rs"]
mod cell;

use std::path::Path;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use browser::{Browser, skipped};
use control::{Role, Users};
use fantoccini::Locator;
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, BufReader};

const BIN: &str = env!("CARGO_BIN_EXE_tandem");
const OPERATOR: (&str, &str) = ("ana", "correct horse battery");
const VIEWER: (&str, &str) = ("vic", "staple paperclip");
const HOLES: usize = 24;
/// The whole test, demo included, is bounded by this.
const LIMIT: Duration = Duration::from_secs(300);
/// A run of 24 holes at 20 times real speed takes well under this.
const RUN_LIMIT: Duration = Duration::from_secs(240);

/// The demo process, in its own process group: interrupted (SIGINT, its
/// clean way out with `--keep-serving`) at the end, killed with everything
/// it started if the test fails.
struct Demo {
    child: tokio::process::Child,
    stderr: Arc<Mutex<String>>,
}

impl Demo {
    fn log(&self) -> String {
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn signal(&self, sig: &str) {
        if let Some(pid) = self.child.id() {
            let _ = std::process::Command::new("kill")
                .args([sig, "--", &format!("-{pid}")])
                .stderr(Stdio::null())
                .status();
        }
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal("-KILL");
        }
    }
}

/// Starts the demo; returns it with the HMI's URL from its `HMI: URL` line.
async fn start_demo(dir: &Path) -> (Demo, String) {
    let users_file = dir.join("users.toml");
    let mut users = Users::default();
    users.set(OPERATOR.0, Role::Operator, OPERATOR.1).unwrap();
    users.set(VIEWER.0, Role::Viewer, VIEWER.1).unwrap();
    users.write(&users_file).unwrap();
    let mut cmd = tokio::process::Command::new(BIN);
    cmd.args(["demo", "--hmi", "127.0.0.1:0", "--users"])
        .arg(&users_file)
        .args([
            "--speed",
            "20",
            "--holes",
            &HOLES.to_string(),
            "--wait-start",
            "--keep-serving",
            "--out",
        ])
        .arg(dir.join("run"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .kill_on_drop(true);
    #[cfg(unix)]
    cmd.process_group(0);
    let mut child = cmd.spawn().unwrap();
    let stderr = child.stderr.take().unwrap();
    let log = Arc::new(Mutex::new(String::new()));
    let (url_tx, url_rx) = tokio::sync::oneshot::channel();
    let sink = log.clone();
    tokio::spawn(async move {
        let mut lines = BufReader::new(stderr).lines();
        let mut url_tx = Some(url_tx);
        while let Ok(Some(line)) = lines.next_line().await {
            if let Some(url) = line.strip_prefix("HMI: ")
                && let Some(tx) = url_tx.take()
            {
                let _ = tx.send(url.trim().to_string());
            }
            if let Ok(mut s) = sink.lock() {
                s.push_str(&line);
                s.push('\n');
            }
        }
    });
    let demo = Demo { child, stderr: log };
    let url = match tokio::time::timeout(Duration::from_secs(120), url_rx).await {
        Ok(Ok(url)) => url,
        _ => panic!(
            "the demo printed no `HMI: URL` line; its stderr:\n{}",
            demo.log()
        ),
    };
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    (demo, url)
}

async fn hole_statuses(b: &Browser) -> Vec<String> {
    let v = b
        .js("return [...document.querySelectorAll('#hole-map g.hole')].map(g => g.getAttribute('data-status'))")
        .await;
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap_or_default().to_string())
        .collect()
}

fn count(statuses: &[String], want: &str) -> usize {
    statuses.iter().filter(|s| *s == want).count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_runs_a_demo_from_the_browser() {
    if skipped() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (demo, url) = start_demo(dir.path()).await;
    let outcome = tokio::time::timeout(LIMIT, drive(&url)).await;
    let log = demo.log();
    match outcome {
        Ok(()) => {}
        Err(_) => panic!("the test did not finish within {LIMIT:?}; the demo's stderr:\n{log}"),
    }
    // The report is written when the job ends, while the demo serves on.
    let report_path = dir.path().join("run/report.json");
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !report_path.exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "no report while serving on after the job; the demo's stderr:\n{}",
            demo.log()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // With --keep-serving the demo ends on an interrupt, cleanly.
    demo.signal("-INT");
    let mut demo = demo;
    let status = tokio::time::timeout(Duration::from_secs(30), demo.child.wait())
        .await
        .unwrap_or_else(|_| {
            panic!(
                "the demo did not end on SIGINT; its stderr:\n{}",
                demo.log()
            )
        })
        .unwrap();
    assert!(
        status.success(),
        "the demo failed ({status}); its stderr:\n{}",
        demo.log()
    );
    let report: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("run/report.json")).unwrap())
            .unwrap();
    assert_eq!(report["holes_done"], HOLES, "{report}");
    // The operator's Hold, resumed, is in the report; the run did not stop.
    assert_eq!(report["held"], Value::Null, "{report}");
    let holds = report["holds"].as_array().unwrap();
    assert_eq!(holds.len(), 1, "{report}");
    assert!(
        holds[0]["hold"].as_str().unwrap().contains("hold by ana"),
        "{holds:?}"
    );
}

async fn drive(url: &str) {
    let b = Browser::launch(1440, 1000).await;
    b.client.goto(url).await.unwrap();
    assert_eq!(b.client.title().await.unwrap(), "Tandem cell");

    // Waiting for Start: every production hole planned.
    b.wait_text("#state", "idle").await;
    b.wait_text("#link", "live").await;
    let statuses = hole_statuses(&b).await;
    assert_eq!(count(&statuses, "planned"), HOLES, "{statuses:?}");
    assert!(count(&statuses, "reference") >= 3, "{statuses:?}");
    assert!(
        !b.client
            .find(Locator::Id("cmd-start"))
            .await
            .unwrap()
            .is_enabled()
            .await
            .unwrap()
    );

    // The operator starts the run; holes turn active, then done.
    b.log_in(OPERATOR).await;
    b.wait_text("#who", "ana · operator").await;
    b.click("cmd-start").await;
    b.wait_text("#state", "running").await;
    b.wait("a hole drilled", |c| async move {
        let v = c
            .execute(
                "return document.querySelectorAll('#hole-map g.hole.status-done').length",
                Vec::new(),
            )
            .await
            .ok()?;
        (v.as_u64()? >= 1).then_some(())
    })
    .await;

    // While it runs: the remaining time and the ETA, from measured cycles
    // once a hole is done.
    // "(N holes)" from measured cycles, "(N holes, planned)" before.
    let left = b.wait_text("#remaining", "holes)").await;
    assert!(!left.contains("planned"), "measured after a hole: {left}");
    assert!(
        b.text("#eta").await.contains(':'),
        "an ETA as a time of day"
    );
    assert!(b.js("return document.getElementById('job').hidden").await == Value::Bool(true));

    // Hold: the hole in progress is finished, then the cell is held.
    b.click("cmd-hold").await;
    b.wait_text("#state", "held").await;
    let held = hole_statuses(&b).await;
    assert_eq!(
        count(&held, "active"),
        0,
        "no hole in progress while held: {held:?}"
    );
    b.wait_text("#command-result", "hold accepted").await;
    b.click("cmd-resume").await;
    b.wait_text("#state", "running").await;

    // A viewer's Hold, forced through the page, is refused by the server.
    b.click("logout-button").await;
    b.wait("the login form", |c| async move {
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
    b.js("const h = document.getElementById('cmd-hold'); h.disabled = false; h.click();")
        .await;
    let shown = b.wait_text("#command-result", "refused").await;
    assert!(
        shown.contains("does not have the operator role") || shown.contains("the cell is"),
        "{shown}"
    );
    b.wait("the viewer's refusal in the audit table", |c| async move {
        let rows = c
            .find_all(Locator::Css("#audit-table tbody tr.refused"))
            .await
            .ok()?;
        let first = rows.first()?.text().await.ok()?;
        first.contains("vic").then_some(())
    })
    .await;

    // The run finishes; every hole is done on the map and in the journal.
    let deadline = tokio::time::Instant::now() + RUN_LIMIT;
    while !b.text("#state").await.contains("finished") {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the run did not finish within {RUN_LIMIT:?}; the page shows {:?}",
            b.text("#state").await
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let statuses = hole_statuses(&b).await;
    assert_eq!(count(&statuses, "done"), HOLES, "{statuses:?}");
    b.wait_text("#counts", &format!("{HOLES} / {HOLES} done"))
        .await;
    // The run's summary: counts, cycle time, and on the twin both tools
    // and their coaxiality against the truth.
    b.wait_text("#summary-outcome", "finished").await;
    let summary = b.text("#summary-numbers").await;
    for want in [
        &format!("{HOLES} done of {HOLES}") as &str,
        "cycle time mean / max",
        "coaxiality mean / max",
        "the twin's ground truth",
    ] {
        assert!(summary.contains(want), "{want:?} in {summary}");
    }
    assert!(!summary.contains("coaxiality mean / max–"), "{summary}");
    assert!(
        b.js("return document.getElementById('progress').hidden")
            .await
            == Value::Bool(true)
    );
    b.click("journal-refresh").await;
    b.wait("every hole done in the journal table", |c| async move {
        let rows = c
            .find_all(Locator::Css("#journal-table tbody tr.state-done"))
            .await
            .ok()?;
        (rows.len() == HOLES).then_some(())
    })
    .await;

    // The other views carry the run's data.
    let series = b
        .js("return document.querySelectorAll('#response-chart path.series').length")
        .await;
    assert_eq!(series, 2, "one response-time line per robot");
    // The calibration view: one bar per point when the report has the
    // residuals, the figures always.
    let state = b.js("return fetch('/api/state').then(r => r.json())").await;
    let cal = &state["calibration"];
    assert!(cal.is_object(), "the demo publishes its calibration: {cal}");
    let bars = b
        .js("return document.querySelectorAll('#calibration-chart rect.bar').length")
        .await;
    let residuals = cal["residuals"].as_array().map_or(0, |r| r.len());
    assert_eq!(bars, residuals, "one bar per common point");
    let numbers = b.text("#calibration-numbers").await;
    let rms = format!("{:.4} mm", cal["rms_mm"].as_f64().unwrap());
    assert!(numbers.contains(&rms), "the RMS {rms} is shown: {numbers}");
    let rails = b
        .js("return document.querySelectorAll('#cell-map line.rail').length")
        .await;
    assert_eq!(rails, 2);
    // The panel's outline from the cell geometry, not the holes' extent.
    let outline = state["panel_outline_mm"].as_array().map_or(0, |o| o.len());
    assert!(
        outline >= 4,
        "the demo publishes the panel's outline: {outline} points"
    );
    let drawn = b
        .js("return document.querySelectorAll('#cell-map polygon[data-outline]').length")
        .await;
    assert_eq!(drawn, 1);
    assert!(!b.text("#cell-map").await.contains("extent of its holes"));
    let robots = b.text("#robots tbody").await;
    assert!(
        robots.contains("master") && robots.contains("slave"),
        "{robots}"
    );
    assert_eq!(b.js("return hmi.errors").await, Value::Array(Vec::new()));

    b.screenshot_views("demo", |name| {
        (name == "calibration" && residuals == 0)
            .then(|| "the demo's calibration report has no per-point residuals".to_owned())
    })
    .await;
    b.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_chooses_the_program_and_the_panel_in_the_browser() {
    if skipped() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let port = cell::free_port();
    let hmi = format!("127.0.0.1:{}", cell::free_port());
    let (_devices, config) = tokio::task::spawn_blocking(move || {
        // The devices over Modbus TCP from `tandem device-sim`, as in
        // `tests/run.rs`.
        let (devices, modbus) = cell::device_sim();
        let config = cell::cell_dir(
            &d,
            port,
            &format!(
                "[devices]\nbackend = \"modbus\"\n\n[devices.modbus]\naddress = \"{modbus}\"\n"
            ),
        );
        let programs = d.join("programs");
        std::fs::create_dir_all(&programs).unwrap();
        std::fs::rename(cell::short_program(&d, 1), programs.join("wing.csv")).unwrap();
        (devices, config)
    })
    .await
    .unwrap();
    let text = std::fs::read_to_string(&config).unwrap().replacen(
        "users = \"users.toml\"\n",
        &format!("users = \"users.toml\"\nhmi = \"{hmi}\"\n"),
        1,
    );
    std::fs::write(&config, text).unwrap();
    let mut run = cell::Proc(
        std::process::Command::new(BIN)
            .args(["run", "--connect-timeout", "60", "--config"])
            .arg(&config)
            .arg("--programs")
            .arg(dir.path().join("programs"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let _r1 = cell::robot_sim(port, 1, &dir.path().join("keys/robot1.key"));
    let _r2 = cell::robot_sim(port, 2, &dir.path().join("keys/robot2.key"));
    let url = format!("http://{hmi}/");
    let page = async {
        let h = hmi.clone();
        tokio::task::spawn_blocking(move || {
            cell::state_until(&h, Duration::from_secs(120), |s| {
                s["programs_offered"]
                    .as_array()
                    .is_some_and(|p| !p.is_empty())
            })
        })
        .await
        .unwrap();
        let b = Browser::launch(1280, 800).await;
        b.client.goto(&url).await.unwrap();
        b.wait_text("#phase", "waiting for a job").await;
        let shown = b.js("return document.getElementById('job').hidden").await;
        assert_eq!(shown, Value::Bool(false), "the job's choice is offered");
        let start = b
            .js("return document.getElementById('cmd-start').disabled")
            .await;
        assert_eq!(start, Value::Bool(true), "nothing to start yet");
        b.log_in(("ana", "a long test password")).await;
        b.wait_text("#who", "ana · operator").await;
        let options = b
            .js("return [...document.querySelectorAll('#job-program option')].map(o => o.value)")
            .await;
        assert_eq!(options, serde_json::json!(["wing.csv"]));
        let serial = b.client.find(Locator::Id("job-serial")).await.unwrap();
        serial.send_keys("WS/1").await.unwrap();
        b.click("job-load").await;
        let refused = b.wait_text("#job-result", "not allowed").await;
        assert!(refused.contains("character 3"), "{refused}");
        serial.clear().await.unwrap();
        serial.send_keys("WS-1").await.unwrap();
        b.click("job-load").await;
        b.wait_text("#job-result", "loaded").await;
        b.wait_text("#program", "wing.csv on panel WS-1").await;
        b.wait(
            "the job's choice hidden while a job is loaded",
            |c| async move {
                let v = c
                    .execute("return document.getElementById('job').hidden", Vec::new())
                    .await
                    .ok()?;
                (v == Value::Bool(true)).then_some(())
            },
        )
        .await;
        b.wait("Start enabled", |c| async move {
            let v = c
                .execute(
                    "return document.getElementById('cmd-start').disabled",
                    Vec::new(),
                )
                .await
                .ok()?;
            (v == Value::Bool(false)).then_some(())
        })
        .await;
        b.click("cmd-start").await;
        b.wait_text("#state", "finished").await;
        b.wait_text("#summary-outcome", "finished").await;
        let summary = b.text("#summary-numbers").await;
        assert!(summary.contains("2 done of 2"), "{summary}");
        assert!(summary.contains("measured at inspection"), "{summary}");
        assert_eq!(
            b.text("#job-result").await,
            "",
            "the last answer is cleared"
        );
        let again = b.js("return document.getElementById('job').hidden").await;
        assert_eq!(again, Value::Bool(false), "the next panel's job is offered");
        let width = b.js("return document.documentElement.scrollWidth").await;
        assert!(
            width.as_u64().unwrap() <= 1280,
            "no sideways scroll at 1280 px: {width}"
        );
        assert_eq!(b.js("return hmi.errors").await, Value::Array(Vec::new()));
        b.screenshot("body", &browser::screenshot_dir().join("run-job-page.png"))
            .await;
        if let Some(d) = browser::docs_dir() {
            b.screenshot("body", &d.join("hmi-job.png")).await;
        }
        b.close().await;
    };
    tokio::time::timeout(LIMIT, page)
        .await
        .unwrap_or_else(|_| panic!("the test did not finish within {LIMIT:?}"));
    let _ = run.0.kill();
}
