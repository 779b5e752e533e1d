#![allow(clippy::unwrap_used)]
//! The server against a third-party client: Python `asyncua`, driven through
//! `tests/ua_client.py` (`./test` at the repository root sets it up, at the
//! pinned version; `TANDEM_SKIP_OPCUA=1` skips the tests that need it).
//!
//! Each test starts a server on a free loopback port with its own PKI
//! folder, over a hub fed by a small runner that works holes and honours
//! Hold at its checkpoint between holes.

#[path = "../../tandem/tests/support/python.rs"]
mod python;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use control::{CellState, Checkpoint, Command, Hub, Identity, Role, Snapshot, Users};
use serde_json::Value;
use tokio::io::AsyncBufReadExt;
use tokio::task::JoinHandle;
use ua::{UaConfig, UaServer};

/// Bound on one client run (start-up, key exchange and the work itself).
const CLIENT_LIMIT: Duration = Duration::from_secs(90);
/// Bound on waiting for the cell to reach a state.
const STATE_LIMIT: Duration = Duration::from_secs(60);

const OPERATOR: (&str, &str) = ("ana", "correct horse");
const VIEWER: (&str, &str) = ("vic", "battery staple");

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("ua_client.py")
}

/// Whether python3 with asyncua is here; fails the test naming it and
/// `./test` unless TANDEM_SKIP_OPCUA=1 says to skip.
fn python_ready() -> bool {
    python::ready("asyncua", "TANDEM_SKIP_OPCUA")
}

/// Runs the client; returns its exit code and the JSON lines it printed.
async fn client(args: &[&str]) -> (i32, Vec<Value>) {
    let run = tokio::process::Command::new("python3")
        .arg(script())
        .args(args)
        .kill_on_drop(true)
        .output();
    let out = tokio::time::timeout(CLIENT_LIMIT, run)
        .await
        .unwrap_or_else(|_| panic!("ua_client.py {args:?} did not finish"))
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| {
            serde_json::from_str(l).unwrap_or_else(|e| panic!("ua_client.py printed {l:?}: {e}"))
        })
        .collect();
    let code = out.status.code().unwrap_or(-1);
    if code != 0 {
        eprintln!(
            "ua_client.py {args:?} exited {code}:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    (code, lines)
}

/// The result line of a client run that must succeed as a process.
async fn result(args: &[&str]) -> Value {
    let (code, lines) = client(args).await;
    assert_eq!(code, 0, "ua_client.py {args:?}");
    lines.last().cloned().unwrap()
}

fn users() -> Arc<Users> {
    let mut u = Users::default();
    u.set(OPERATOR.0, Role::Operator, OPERATOR.1).unwrap();
    u.set(VIEWER.0, Role::Viewer, VIEWER.1).unwrap();
    Arc::new(u)
}

/// A test runner: `holes` holes of `step` each, Hold honoured between holes.
async fn runner(hub: Hub, holes: u32, step: Duration) {
    if hub.wait_for_start().await == Checkpoint::Abort {
        hub.finish(CellState::Aborted, "aborted before start");
        return;
    }
    for i in 0..holes {
        if hub.checkpoint().await == Checkpoint::Abort {
            hub.finish(CellState::Aborted, "aborted by the operator");
            return;
        }
        hub.publish(|s| {
            s.current_hole = Some(format!("H{:03}", i + 1));
            s.current_step = Some(journal::Step::Drill);
            for r in &mut s.robots {
                r.joints_deg[0] = f64::from(i);
                r.e1_mm = 100.0 * f64::from(i);
            }
        });
        tokio::time::sleep(step).await;
        hub.publish(|s| {
            s.counts.done += 1;
            s.current_step = None;
        });
    }
    hub.finish(CellState::Finished, "program finished");
}

fn initial(holes: u32) -> Snapshot {
    let mut s = Snapshot::new();
    s.program = "test-panel".into();
    s.program_loaded = true;
    s.counts.total = holes;
    for (r, role) in s
        .robots
        .iter_mut()
        .zip([control::RobotRole::Master, control::RobotRole::Slave])
    {
        r.connected = true;
        r.role = Some(role);
        r.speed_override = 0.2;
    }
    // Both robots report AUT (an unknown mode has no value: the model's
    // tests check that).
    s.set_mode(1, Some(control::OperatingMode::Automatic));
    s.set_mode(2, Some(control::OperatingMode::Automatic));
    s
}

struct Cell {
    hub: Hub,
    server: UaServer,
    dir: tempfile::TempDir,
    runner: JoinHandle<()>,
}

impl Cell {
    async fn start(holes: u32, step: Duration, anonymous_read: bool, trust: bool) -> Cell {
        Cell::start_with(holes, step, anonymous_read, trust, |_| {}).await
    }

    /// [`Cell::start`], with `tune` changing the configuration last.
    async fn start_with(
        holes: u32,
        step: Duration,
        anonymous_read: bool,
        trust: bool,
        tune: impl FnOnce(&mut UaConfig),
    ) -> Cell {
        let dir = tempfile::tempdir().unwrap();
        let hub = Hub::new(initial(holes));
        let mut config = UaConfig::new(
            "127.0.0.1:0".parse().unwrap(),
            hub.clone(),
            users(),
            dir.path().join("pki"),
        );
        config.anonymous_read = anonymous_read;
        config.trust_client_certs = trust;
        tune(&mut config);
        let server = ua::start(config).await.unwrap();
        let runner = tokio::spawn(runner(hub.clone(), holes, step));
        Cell {
            hub,
            server,
            dir,
            runner,
        }
    }

    fn url(&self) -> String {
        self.server.endpoint_url()
    }

    fn node(&self, id: &str) -> String {
        format!("ns={};s={id}", self.server.namespace_index())
    }

    fn pki(&self) -> PathBuf {
        self.dir.path().join("pki")
    }

    /// A client certificate and key made by asyncua's own tools.
    async fn client_cert(&self) -> (String, String) {
        let cert = self.dir.path().join("client").join("cert.der");
        let key = self.dir.path().join("client").join("key.pem");
        let (cert, key) = (cert.display().to_string(), key.display().to_string());
        let r = result(&["gen-cert", "--cert", &cert, "--key", &key]).await;
        assert_eq!(r["cert"], cert.as_str());
        (cert, key)
    }

    fn start_program(&self) {
        self.hub
            .command(Command::Start, &Identity::local())
            .unwrap();
    }

    async fn wait_for(&self, state: CellState) {
        let mut rx = self.hub.subscribe();
        tokio::time::timeout(STATE_LIMIT, rx.wait_for(|s| s.state == state))
            .await
            .unwrap_or_else(|_| panic!("the cell never became {state:?}"))
            .unwrap();
    }

    async fn stop(self) {
        self.runner.abort();
        self.server.shutdown_and_wait().await.unwrap();
    }
}

/// Secured client arguments: mode, certificate and optionally a user.
fn secured<'a>(
    mode: &'a str,
    cert: &'a (String, String),
    user: Option<(&'a str, &'a str)>,
) -> Vec<&'a str> {
    let mut v = vec![
        "--mode",
        mode,
        "--cert",
        cert.0.as_str(),
        "--key",
        cert.1.as_str(),
    ];
    if let Some((name, password)) = user {
        v.extend(["--user", name, "--password", password]);
    }
    v
}

async fn call(cell: &Cell, method: &str, extra: &[&str]) -> Value {
    let url = cell.url();
    let mut args = vec!["call", url.as_str(), "--method", method];
    args.extend_from_slice(extra);
    result(&args).await
}

/// Browse paths from Objects and the node ids the README documents.
const PATHS: [(&str, &str); 22] = [
    ("DeviceSet", "DeviceSet"),
    ("DeviceSet/MotionDeviceSystem", "MotionDeviceSystem"),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot1",
        "Robot1",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot1/Axes/A1/ParameterSet/ActualPosition",
        "Robot1.A1.ActualPosition",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot2/Axes/A6/ParameterSet/ActualPosition",
        "Robot2.A6.ActualPosition",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot2/Axes/E1/ParameterSet/ActualPosition",
        "Robot2.E1.ActualPosition",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot1/ParameterSet/SpeedOverride",
        "Robot1.SpeedOverride",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot2/ParameterSet/OnPath",
        "Robot2.OnPath",
    ),
    (
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot2/ParameterSet/InControl",
        "Robot2.InControl",
    ),
    (
        "DeviceSet/MotionDeviceSystem/Controllers/Controller1/TaskControls/TaskControl1/ParameterSet/TaskProgramName",
        "TaskControl1.TaskProgramName",
    ),
    (
        "DeviceSet/MotionDeviceSystem/Controllers/Controller1/TaskControls/TaskControl1/ParameterSet/TaskProgramLoaded",
        "TaskControl1.TaskProgramLoaded",
    ),
    (
        "DeviceSet/MotionDeviceSystem/Controllers/Controller1/TaskControls/TaskControl1/ParameterSet/ExecutionMode",
        "TaskControl1.ExecutionMode",
    ),
    (
        "DeviceSet/MotionDeviceSystem/SafetyStates/SafetyState1/ParameterSet/EmergencyStop",
        "SafetyState1.EmergencyStop",
    ),
    (
        "DeviceSet/MotionDeviceSystem/SafetyStates/SafetyState1/ParameterSet/ProtectiveStop",
        "SafetyState1.ProtectiveStop",
    ),
    (
        "DeviceSet/MotionDeviceSystem/SafetyStates/SafetyState1/ParameterSet/OperationalMode",
        "SafetyState1.OperationalMode",
    ),
    ("Cell/State", "Cell.State"),
    ("Cell/CurrentHole", "Cell.CurrentHole"),
    ("Cell/HolesTotal", "Cell.HolesTotal"),
    ("Cell/HolesDone", "Cell.HolesDone"),
    ("Cell/HolesNeedingInspection", "Cell.HolesNeedingInspection"),
    ("Cell/Roles", "Cell.Roles"),
    ("Cell/Hold", "Cell.Hold"),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_anonymous_client_browses_the_robotics_model_and_reads_values() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(24, Duration::from_millis(50), true, true).await;
    assert_eq!(cell.server.namespace_index(), 2, "the README's ns=2");
    let url = cell.url();
    let mut args = vec!["browse", url.as_str()];
    for (path, _) in PATHS {
        args.extend(["--path", path]);
    }
    let r = result(&args).await;
    assert_eq!(r["status"], "Good", "{r}");
    assert_eq!(r["missing"], serde_json::json!([]), "{r}");
    for (path, id) in PATHS {
        assert_eq!(r["found"][path], cell.node(id).as_str(), "{path}");
    }
    // The Browse service (not only TranslateBrowsePaths) walks the tree.
    let tree: Vec<&str> = r["tree"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for p in [
        "DeviceSet/MotionDeviceSystem/MotionDevices/Robot2/Axes/E1/ParameterSet/ActualPosition",
        "DeviceSet/MotionDeviceSystem/SafetyStates/SafetyState1/ParameterSet/OperationalMode",
        "Cell/Start",
        "Cell/Abort",
    ] {
        assert!(tree.contains(&p), "{p} not browsed: {tree:?}");
    }
    let objects: Vec<&str> = r["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(
        objects.contains(&"2:DeviceSet") && objects.contains(&"2:Cell"),
        "{objects:?}"
    );

    let ids = [
        "Cell.State",
        "Cell.HolesTotal",
        "Cell.HolesDone",
        "Cell.Roles",
        "Cell.CurrentHole",
        "TaskControl1.TaskProgramName",
        "TaskControl1.TaskProgramLoaded",
        "SafetyState1.OperationalMode",
        "Robot1.SpeedOverride",
        "Robot2.InControl",
    ];
    let nodes: Vec<String> = ids.iter().map(|id| cell.node(id)).collect();
    let mut args = vec!["read", url.as_str()];
    for n in &nodes {
        args.extend(["--node", n.as_str()]);
    }
    let r = result(&args).await;
    let v = |id: &str| r["values"][cell.node(id)].clone();
    assert_eq!(v("Cell.State"), "idle");
    assert_eq!(v("Cell.HolesTotal"), 24);
    assert_eq!(v("Cell.HolesDone"), 0);
    assert_eq!(v("Cell.Roles"), "robot 1 master, robot 2 slave");
    assert_eq!(v("Cell.CurrentHole"), "");
    assert_eq!(v("TaskControl1.TaskProgramName"), "test-panel");
    assert_eq!(v("TaskControl1.TaskProgramLoaded"), true);
    assert_eq!(v("SafetyState1.OperationalMode"), "AUTOMATIC");
    assert_eq!(v("Robot1.SpeedOverride"), 20.0);
    assert_eq!(v("Robot2.InControl"), true);
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subscription_sees_holes_done_rise() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(24, Duration::from_millis(100), true, true).await;
    let url = cell.url();
    let node = cell.node("Cell.HolesDone");
    let mut child = tokio::process::Command::new("python3")
        .arg(script())
        .args([
            "watch", &url, "--node", &node, "--until", "5", "--wait", "60",
        ])
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let mut next = async || -> Value {
        let line = tokio::time::timeout(CLIENT_LIMIT, lines.next_line())
            .await
            .expect("the watching client went quiet")
            .unwrap()
            .expect("the watching client ended early");
        serde_json::from_str(&line).unwrap()
    };
    // The first notification is the value at subscription time: 0, the
    // cell is idle. Start the program only then, so that every hole done
    // is seen as a change.
    let first = next().await;
    assert_eq!(first["value"], 0, "{first}");
    cell.start_program();
    let mut last = next().await;
    while last.get("status").is_none() {
        last = next().await;
    }
    let status = tokio::time::timeout(CLIENT_LIMIT, child.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "{last}");
    assert_eq!(last["status"], "Good", "{last}");
    let values: Vec<u64> = last["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(values[0], 0);
    assert!(values.windows(2).all(|w| w[0] < w[1]), "rising: {values:?}");
    assert!(values.len() >= 3, "several changes seen: {values:?}");
    assert!(*values.last().unwrap() >= 5, "{values:?}");
    let mut rx = cell.hub.subscribe();
    let done = rx.borrow_and_update().counts.done;
    assert!(u64::from(done) >= 5, "the hub agrees: {done}");
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_holds_the_cell_over_sign_and_encrypt() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(10_000, Duration::from_millis(100), true, true).await;
    let cert = cell.client_cert().await;
    cell.start_program();
    let r = call(
        &cell,
        "Hold",
        &secured("SignAndEncrypt", &cert, Some(OPERATOR)),
    )
    .await;
    assert_eq!(r["status"], "Good", "{r}");
    assert_eq!(r["output"], "holding");
    cell.wait_for(CellState::Held).await;
    let url = cell.url();
    let state = cell.node("Cell.State");
    let stop = cell.node("SafetyState1.ProtectiveStop");
    let r = result(&["read", &url, "--node", &state, "--node", &stop]).await;
    assert_eq!(r["values"][&state], "held");
    // An operator's Hold is not a protective stop: only a fault stop is.
    assert_eq!(r["values"][&stop], false);
    let hold = cell
        .hub
        .audit_log()
        .into_iter()
        .find(|e| e.command == "hold")
        .unwrap();
    assert!(hold.accepted);
    assert_eq!(
        (hold.channel.as_str(), hold.user.as_str(), hold.role),
        ("opcua", "ana", Role::Operator)
    );

    let r = call(
        &cell,
        "Resume",
        &secured("SignAndEncrypt", &cert, Some(OPERATOR)),
    )
    .await;
    assert_eq!(r["output"], "running", "{r}");
    let r = call(
        &cell,
        "Abort",
        &secured("SignAndEncrypt", &cert, Some(OPERATOR)),
    )
    .await;
    assert_eq!(r["output"], "aborting", "{r}");
    cell.wait_for(CellState::Aborted).await;
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plant_system_loads_a_job_as_an_operator() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(4, Duration::from_millis(50), true, true).await;
    let cert = cell.client_cert().await;
    let operator = secured("SignAndEncrypt", &cert, Some(OPERATOR));
    let load = |who: &[&str], program: &str, serial: &str| {
        let mut extra: Vec<String> = who.iter().map(|s| s.to_string()).collect();
        extra.extend([
            "--arg".into(),
            program.into(),
            "--arg".into(),
            serial.into(),
        ]);
        extra
    };
    let call_with = async |extra: Vec<String>| {
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        call(&cell, "LoadJob", &extra).await
    };
    // Started with one program: there is no job to choose.
    let r = call_with(load(&operator, "wing.csv", "P-1")).await;
    assert_eq!(r["status"], "BadNotSupported", "{r}");

    // The cell offers jobs once its job has ended; a loader publishes each.
    let mut requests = cell.hub.offer_jobs(vec!["wing.csv".into()]);
    cell.hub.finish(CellState::Finished, "done");
    let hub = cell.hub.clone();
    let loader = tokio::spawn(async move {
        while let Some(t) = requests.recv().await {
            let mut s = Snapshot::new();
            s.program = t.request.program.clone();
            s.program_loaded = true;
            s.panel_serial = Some(t.request.panel_serial.to_string());
            hub.load_job(&s);
            let _ = t.reply.send(Ok(format!(
                "loaded {} for panel {}",
                t.request.program, t.request.panel_serial
            )));
        }
    });
    let r = call_with(load(&[], "wing.csv", "P-1")).await;
    assert_eq!(r["status"], "BadUserAccessDenied", "anonymous: {r}");
    let r = call_with(load(&operator, "wing.csv", "a/b")).await;
    assert_eq!(r["status"], "BadInvalidArgument", "a bad serial: {r}");
    let r = call_with(load(&operator, "flap.csv", "P-1")).await;
    assert_eq!(r["status"], "BadInvalidArgument", "not offered: {r}");
    let r = call_with(load(&operator, "wing.csv", "P-1")).await;
    assert_eq!(r["status"], "Good", "{r}");
    assert_eq!(r["output"], "loaded wing.csv for panel P-1", "{r}");
    let node = cell.node("Cell.PanelSerial");
    let v = result(&["read", &cell.url(), "--node", &node]).await;
    assert_eq!(v["values"][&node], "P-1", "{v}");
    let r = call_with(load(&operator, "wing.csv", "P-2")).await;
    assert_eq!(r["status"], "BadInvalidState", "a job is loaded: {r}");
    let seen: Vec<(String, Role, bool)> = cell
        .hub
        .audit_log()
        .into_iter()
        .filter(|e| e.channel == "opcua" && e.command == "job")
        .map(|e| (e.user, e.role, e.accepted))
        .collect();
    assert_eq!(
        seen,
        vec![
            ("ana".into(), Role::Operator, false),
            ("".into(), Role::Viewer, false),
            ("ana".into(), Role::Operator, false),
            ("ana".into(), Role::Operator, true),
            ("ana".into(), Role::Operator, false),
        ],
        "the bad serial is refused before the hub"
    );
    loader.abort();
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_commands_are_audited_with_the_real_identity() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(10_000, Duration::from_millis(100), true, true).await;
    let cert = cell.client_cert().await;
    cell.start_program();

    let anonymous = call(&cell, "Hold", &[]).await;
    assert_eq!(anonymous["status"], "BadUserAccessDenied", "{anonymous}");
    let viewer = call(
        &cell,
        "Hold",
        &secured("SignAndEncrypt", &cert, Some(VIEWER)),
    )
    .await;
    assert_eq!(viewer["status"], "BadUserAccessDenied", "{viewer}");
    let signed_only = call(&cell, "Hold", &secured("Sign", &cert, Some(OPERATOR))).await;
    assert_eq!(
        signed_only["status"], "BadUserAccessDenied",
        "{signed_only}"
    );
    let not_now = call(
        &cell,
        "Resume",
        &secured("SignAndEncrypt", &cert, Some(OPERATOR)),
    )
    .await;
    assert_eq!(not_now["status"], "BadInvalidState", "{not_now}");

    assert_eq!(
        cell.hub.snapshot().state,
        CellState::Running,
        "nothing was applied"
    );
    let log: Vec<_> = cell
        .hub
        .audit_log()
        .into_iter()
        .filter(|e| e.channel == "opcua")
        .collect();
    let seen: Vec<(&str, Role, &str, bool)> = log
        .iter()
        .map(|e| (e.user.as_str(), e.role, e.command.as_str(), e.accepted))
        .collect();
    assert_eq!(
        seen,
        vec![
            ("", Role::Viewer, "hold", false),
            ("vic", Role::Viewer, "hold", false),
            ("ana", Role::Viewer, "hold", false),
            ("ana", Role::Operator, "resume", false),
        ]
    );
    assert!(
        log[3].outcome.contains("the cell is running"),
        "{}",
        log[3].outcome
    );
    cell.stop().await;
}

/// How long a user name stays locked in the lockout test: longer than a
/// client run takes to log in, short enough to wait for.
const TEST_LOCKOUT: Duration = Duration::from_secs(4);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_passwords_are_refused_locked_out_and_audited() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start_with(24, Duration::from_millis(100), true, true, |c| {
        c.login = control::LoginLimits {
            max_failures: 2,
            lockout: TEST_LOCKOUT,
            ..control::LoginLimits::default()
        };
    })
    .await;
    let cert = cell.client_cert().await;
    let url = cell.url();
    let login = async |who: (&str, &str)| -> String {
        let mut args = vec!["connect", url.as_str()];
        args.extend(secured("SignAndEncrypt", &cert, Some(who)));
        let r = result(&args).await;
        r["status"].as_str().unwrap().to_string()
    };
    assert_eq!(
        login((OPERATOR.0, "wrong horse")).await,
        "BadIdentityTokenRejected"
    );
    assert_eq!(
        login(("nobody", OPERATOR.1)).await,
        "BadIdentityTokenRejected"
    );
    // The second failure in a row for "ana" locks the name.
    assert_eq!(
        login((OPERATOR.0, "wrong horse")).await,
        "BadIdentityTokenRejected"
    );
    assert_eq!(
        login(OPERATOR).await,
        "BadUserAccessDenied",
        "the right password is refused during the lockout"
    );
    assert_eq!(login(VIEWER).await, "Good", "other names are not locked");
    tokio::time::sleep(TEST_LOCKOUT).await;
    assert_eq!(
        login(OPERATOR).await,
        "Good",
        "the right one is let in after it"
    );
    let audit = cell.hub.audit_log();
    let seen: Vec<(&str, &str, bool)> = audit
        .iter()
        .map(|e| (e.user.as_str(), e.command.as_str(), e.accepted))
        .collect();
    assert_eq!(
        seen,
        [
            ("ana", "login", false),
            ("nobody", "login", false),
            ("ana", "login", false)
        ],
        "every failed login and no successful one: {audit:?}"
    );
    assert!(audit.iter().all(|e| e.channel == ua::CHANNEL), "{audit:?}");
    assert!(audit[2].outcome.contains("now locked"), "{audit:?}");
    assert_eq!(
        cell.hub.take_unjournaled().len(),
        3,
        "journaled by the runner"
    );
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_clients_fill_their_share_and_the_operator_still_logs_in() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start_with(24, Duration::from_millis(100), true, true, |c| {
        c.limits.max_sessions = 4;
        c.limits.unsecured_sessions = 3;
    })
    .await;
    let cert = cell.client_cert().await;
    let url = cell.url();
    // One more anonymous session than the share, one of them never
    // activated: the stack alone would give all four.
    let mut holder = tokio::process::Command::new("python3")
        .arg(script())
        .args(["hold", &url, "--count", "4", "--unactivated", "1"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(holder.stdout.take().unwrap()).lines();
    let line = tokio::time::timeout(CLIENT_LIMIT, lines.next_line())
        .await
        .expect("the holding client went quiet")
        .unwrap()
        .expect("the holding client ended early");
    let held: Value = serde_json::from_str(&line).unwrap();
    let sessions: Vec<&str> = held["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(&sessions[..3], ["Created", "Good", "Good"], "{held}");
    assert_ne!(sessions[3], "Good", "beyond the share: {held}");
    let mut args = vec!["connect", url.as_str()];
    args.extend(secured("SignAndEncrypt", &cert, Some(OPERATOR)));
    let r = result(&args).await;
    assert_eq!(
        r["status"], "Good",
        "the operator still gets a session: {r}"
    );
    // Closed sessions give their slots back.
    drop(holder.stdin.take());
    let status = tokio::time::timeout(CLIENT_LIMIT, holder.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success());
    let r = result(&["connect", &url]).await;
    assert_eq!(r["status"], "Good", "a slot is free again: {r}");
    // Clients killed with their sessions open: the front closes those
    // sessions for them, and their slots come back too.
    let mut holder = tokio::process::Command::new("python3")
        .arg(script())
        .args(["hold", &url, "--count", "3", "--unactivated", "1"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(holder.stdout.take().unwrap()).lines();
    let line = tokio::time::timeout(CLIENT_LIMIT, lines.next_line())
        .await
        .expect("the holding client went quiet")
        .unwrap()
        .expect("the holding client ended early");
    assert!(line.contains(r#"["Created", "Good", "Good"]"#), "{line}");
    holder.kill().await.unwrap();
    let r = result(&["connect", &url]).await;
    assert_eq!(
        r["status"], "Good",
        "the killed clients' slots are back: {r}"
    );
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_certificates_are_refused_until_trusted() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(24, Duration::from_millis(100), false, false).await;
    let cert = cell.client_cert().await;
    let url = cell.url();
    let mut args = vec!["connect", url.as_str()];
    args.extend(secured("SignAndEncrypt", &cert, Some(OPERATOR)));
    let r = result(&args).await;
    assert_ne!(r["status"], "Good", "an unknown certificate: {r}");
    let rejected: Vec<_> = std::fs::read_dir(cell.pki().join("rejected"))
        .unwrap()
        .collect();
    assert_eq!(
        rejected.len(),
        1,
        "the refused certificate waits in rejected/"
    );
    let trusted = ua::trust_client_certificate(&cell.pki(), Path::new(&cert.0)).unwrap();
    assert!(trusted.starts_with(cell.pki().join("trusted")));
    let r = result(&args).await;
    assert_eq!(r["status"], "Good", "trusted now: {r}");
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_anonymous_read_there_is_no_unsecured_endpoint() {
    if !python_ready() {
        return;
    }
    let cell = Cell::start(24, Duration::from_millis(100), false, true).await;
    let url = cell.url();
    let r = result(&["endpoints", &url]).await;
    let endpoints = r["endpoints"].as_array().unwrap();
    let mut seen: Vec<(String, String, Vec<String>)> = endpoints
        .iter()
        .map(|e| {
            let tokens = e["tokens"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_str().unwrap().to_string())
                .collect();
            (
                e["policy"].as_str().unwrap().to_string(),
                e["mode"].as_str().unwrap().to_string(),
                tokens,
            )
        })
        .collect();
    seen.sort();
    let user_name = vec!["UserName".to_string()];
    assert_eq!(
        seen,
        vec![
            (
                "Basic256Sha256".to_string(),
                "Sign".to_string(),
                user_name.clone()
            ),
            (
                "Basic256Sha256".to_string(),
                "SignAndEncrypt".to_string(),
                user_name
            ),
        ]
    );
    assert!(
        endpoints.iter().all(|e| e["url"] == url.as_str()),
        "{endpoints:?}"
    );
    let r = result(&["connect", &url]).await;
    assert_ne!(r["status"], "Good", "no anonymous session over None: {r}");
    cell.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn port_zero_reports_the_real_port_and_the_certificate_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let pki = dir.path().join("pki");
    let hub = Hub::new(Snapshot::new());
    let config = UaConfig::new(
        "127.0.0.1:0".parse().unwrap(),
        hub.clone(),
        users(),
        pki.clone(),
    );
    let server = ua::start(config.clone()).await.unwrap();
    let port = server.local_addr().port();
    assert_ne!(port, 0);
    assert_eq!(
        server.endpoint_url(),
        format!("opc.tcp://127.0.0.1:{port}/")
    );
    let cert = std::fs::read(pki.join("own").join("cert.der")).unwrap();

    // The port is taken while the server runs: a clear error, no panic.
    let mut busy = config.clone();
    busy.addr = server.local_addr();
    let e = ua::start(busy).await.unwrap_err();
    assert!(matches!(e, ua::UaError::Bind { .. }), "{e}");
    assert!(e.to_string().contains(&port.to_string()), "{e}");

    server.shutdown_and_wait().await.unwrap();
    let again = ua::start(config).await.unwrap();
    assert_eq!(
        std::fs::read(pki.join("own").join("cert.der")).unwrap(),
        cert,
        "same identity"
    );
    again.shutdown_and_wait().await.unwrap();
}

/// Reads what the server sends on `stream` until it closes (bounded).
async fn until_closed(stream: &mut tokio::net::TcpStream) -> Vec<u8> {
    use tokio::io::AsyncReadExt;
    let mut got = Vec::new();
    tokio::time::timeout(CLIENT_LIMIT, stream.read_to_end(&mut got))
        .await
        .expect("the server kept the connection open")
        .unwrap();
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_are_capped_per_source_and_silent_ones_closed() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = UaConfig::new(
        "127.0.0.1:0".parse().unwrap(),
        Hub::new(Snapshot::new()),
        users(),
        dir.path().join("pki"),
    );
    config.limits.max_connections_per_source = 3;
    config.limits.open_timeout = Duration::from_millis(300);
    let server = ua::start(config).await.unwrap();
    let addr = server.local_addr();
    let mut open = Vec::new();
    for _ in 0..3 {
        open.push(tokio::net::TcpStream::connect(addr).await.unwrap());
    }
    // The fourth from the same address is told why and closed at once.
    let mut fourth = tokio::net::TcpStream::connect(addr).await.unwrap();
    let refused = until_closed(&mut fourth).await;
    assert_eq!(&refused[..4], b"ERRF", "{refused:?}");
    let status = u32::from_le_bytes(refused[8..12].try_into().unwrap());
    assert_eq!(status, opcua::types::StatusCode::BadTcpServerTooBusy.bits());
    // The three say nothing: each is closed once the time to open a secure
    // channel is over, and their places are free again.
    for mut stream in open {
        let got = until_closed(&mut stream).await;
        assert!(got.starts_with(b"ERRF"), "{got:?}");
    }
    let mut again = tokio::net::TcpStream::connect(addr).await.unwrap();
    use tokio::io::AsyncWriteExt;
    again.write_all(b"HELF").await.unwrap();
    let got = until_closed(&mut again).await;
    let status = u32::from_le_bytes(got[8..12].try_into().unwrap());
    assert_ne!(
        status,
        opcua::types::StatusCode::BadTcpServerTooBusy.bits(),
        "admitted again (then closed: it opened no channel)"
    );
    server.shutdown_and_wait().await.unwrap();
}
