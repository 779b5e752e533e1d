//! Headless Chromium for the browser tests, driven through chromedriver
//! (WebDriver) with fantoccini.
//!
//! chromedriver is started on a free loopback port in its own process
//! group, Chromium with a fresh profile directory; both are killed when the
//! [`Browser`] is dropped, also when a test fails. A missing chromedriver or
//! Chromium fails the test naming it and `./test` (which installs both),
//! unless `TANDEM_SKIP_BROWSER=1` is set.
//!
//! Shared by `crates/hmi/tests/browser.rs` and the `tandem` demo's browser
//! test (included there by path).

#![allow(dead_code)]

use std::future::Future;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use fantoccini::{Client, ClientBuilder, Locator};

/// How long a wait for the page may take before the test fails.
pub const WAIT_LIMIT: Duration = Duration::from_secs(30);
const POLL: Duration = Duration::from_millis(50);

const INSTALL: &str = "run the tests with `./test` at the repository root, which installs \
                       Chromium and chromedriver through apt-get where they are missing, \
                       or install them yourself (Debian: `apt-get install chromium chromium-driver`), \
                       or set TANDEM_SKIP_BROWSER=1 to skip the browser tests";

/// A running headless Chromium session.
pub struct Browser {
    /// The WebDriver client.
    pub client: Client,
    driver: tokio::process::Child,
    _profile: tempfile::TempDir,
}

fn in_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

fn find(env: &str, names: &[&str]) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(env) {
        return Some(PathBuf::from(p));
    }
    names.iter().find_map(|n| in_path(n))
}

/// Whether the browser tests are to be skipped (`TANDEM_SKIP_BROWSER=1`).
pub fn skipped() -> bool {
    if std::env::var("TANDEM_SKIP_BROWSER").is_ok_and(|v| v == "1") {
        // Written past the test harness's output capture, so that a skip is
        // seen even when the test "passes".
        use std::io::Write as _;
        let _ = std::io::stderr().write_all(
            b"\n*** TANDEM_SKIP_BROWSER=1: the HMI browser test is SKIPPED; nothing was checked in a browser ***\n\n",
        );
        true
    } else {
        false
    }
}

impl Browser {
    /// Starts chromedriver and a headless Chromium with a window of
    /// `width` x `height` CSS pixels.
    pub async fn launch(width: u32, height: u32) -> Browser {
        let driver = find("CHROMEDRIVER", &["chromedriver"]).unwrap_or_else(|| {
            panic!("chromedriver is not in PATH (nor in $CHROMEDRIVER): {INSTALL}")
        });
        let chrome = find(
            "CHROME",
            &[
                "chromium",
                "chromium-browser",
                "google-chrome",
                "google-chrome-stable",
            ],
        )
        .unwrap_or_else(|| panic!("Chromium is not in PATH (nor in $CHROME): {INSTALL}"));
        let profile = tempfile::tempdir().unwrap();
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let log = std::fs::File::create(profile.path().join("chromedriver.log")).unwrap();
        let mut cmd = tokio::process::Command::new(&driver);
        cmd.arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .kill_on_drop(true);
        #[cfg(unix)]
        cmd.process_group(0);
        let driver_child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}; {INSTALL}", driver.display()));
        let url = format!("http://127.0.0.1:{port}");
        wait_for_port(port, &driver, profile.path()).await;
        let user_data = profile.path().join("chrome-profile");
        let caps = serde_json::json!({
            "goog:chromeOptions": {
                "binary": chrome,
                "args": [
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-background-networking",
                    "--no-first-run",
                    "--disable-dev-shm-usage",
                    "--hide-scrollbars",
                    "--force-device-scale-factor=1",
                    format!("--window-size={width},{height}"),
                    format!("--user-data-dir={}", user_data.display()),
                ],
            }
        });
        let caps = caps.as_object().cloned().unwrap_or_default();
        let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&url)
            .await
            .unwrap_or_else(|e| {
                panic!(
                    "chromedriver did not start Chromium ({}): {e}; chromedriver log: {}",
                    chrome.display(),
                    std::fs::read_to_string(profile.path().join("chromedriver.log"))
                        .unwrap_or_default()
                )
            });
        client.set_window_size(width, height).await.unwrap();
        Browser {
            client,
            driver: driver_child,
            _profile: profile,
        }
    }

    /// Logs in through the page's form.
    pub async fn log_in(&self, (user, password): (&str, &str)) {
        let c = &self.client;
        let field = c.find(Locator::Id("login-user")).await.unwrap();
        field.clear().await.unwrap();
        field.send_keys(user).await.unwrap();
        let field = c.find(Locator::Id("login-password")).await.unwrap();
        field.clear().await.unwrap();
        field.send_keys(password).await.unwrap();
        self.click("login-button").await;
    }

    /// Clicks the element with id `id`.
    pub async fn click(&self, id: &str) {
        self.client
            .find(Locator::Id(id))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
    }

    /// Ends the session and stops chromedriver.
    pub async fn close(mut self) {
        let _ = self.client.clone().close().await;
        let _ = self.driver.kill().await;
    }

    /// Waits until `check` gives `Some`, failing the test with `what` after
    /// [`WAIT_LIMIT`].
    pub async fn wait<T, F, Fut>(&self, what: &str, mut check: F) -> T
    where
        F: FnMut(Client) -> Fut,
        Fut: Future<Output = Option<T>>,
    {
        let deadline = tokio::time::Instant::now() + WAIT_LIMIT;
        loop {
            if let Some(v) = check(self.client.clone()).await {
                return v;
            }
            if tokio::time::Instant::now() >= deadline {
                let state = self.text("#state").await;
                let result = self.text("#command-result").await;
                panic!(
                    "waited {WAIT_LIMIT:?} for {what}; the page shows state {state:?}, command result {result:?}"
                );
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// The text content of the element at `css` (as written, before CSS
    /// transforms such as upper case), or "" when there is none.
    pub async fn text(&self, css: &str) -> String {
        text_of(&self.client, css).await.unwrap_or_default()
    }

    /// Waits until the element at `css` has text containing `want`.
    pub async fn wait_text(&self, css: &str, want: &str) -> String {
        let what = format!("{css} to show {want:?}");
        self.wait(&what, |c| async move {
            let t = text_of(&c, css).await?;
            t.contains(want).then_some(t)
        })
        .await
    }

    /// Runs `script` in the page and returns its value.
    pub async fn js(&self, script: &str) -> serde_json::Value {
        self.client
            .execute(script, Vec::new())
            .await
            .unwrap_or_else(|e| panic!("script failed: {e}\n{script}"))
    }

    /// Writes a PNG of the element at `css` to `path`.
    pub async fn screenshot(&self, css: &str, path: &Path) {
        let e = self
            .client
            .find(Locator::Css(css))
            .await
            .unwrap_or_else(|e| panic!("no {css} to photograph: {e}"));
        self.js(&format!(
            "document.querySelector({}).scrollIntoView({{block: 'start'}})",
            serde_json::Value::from(css)
        ))
        .await;
        let png = e.screenshot().await.unwrap();
        assert!(png.starts_with(b"\x89PNG"), "{css}: not a PNG");
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).unwrap();
        }
        std::fs::write(path, png).unwrap();
    }

    /// Screenshots every view and the whole page into
    /// [`screenshot_dir`]`/{prefix}-{name}.png`; with [`docs_dir`] set, also
    /// the views the README shows into `docs/hmi-{name}.png`, but for those
    /// `leave(name)` gives a reason to leave as they are (printed).
    pub async fn screenshot_views(&self, prefix: &str, leave: impl Fn(&str) -> Option<String>) {
        let shots = screenshot_dir();
        let docs = docs_dir();
        for (view, name) in [
            ("#view-holes", "holes"),
            ("#view-cell", "cell"),
            ("#view-robots", "robots"),
            ("#view-response", "response"),
            ("#view-calibration", "calibration"),
            ("#view-journal", "journal"),
            ("#view-audit", "audit"),
            ("body", "page"),
        ] {
            self.screenshot(view, &shots.join(format!("{prefix}-{name}.png")))
                .await;
            let Some(d) = &docs else { continue };
            if !matches!(
                name,
                "holes" | "cell" | "response" | "calibration" | "journal"
            ) {
                continue;
            }
            match leave(name) {
                Some(why) => eprintln!("docs/hmi-{name}.png left as it is: {why}"),
                None => {
                    self.screenshot(view, &d.join(format!("hmi-{name}.png")))
                        .await
                }
            }
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // chromedriver and the Chromium it started share a process group:
        // end them all, also when a test panics.
        #[cfg(unix)]
        if let Some(pid) = self.driver.id() {
            let _ = std::process::Command::new("kill")
                .args(["-KILL", "--", &format!("-{pid}")])
                .stderr(Stdio::null())
                .status();
        }
    }
}

async fn text_of(c: &Client, css: &str) -> Option<String> {
    let e = c.find(Locator::Css(css)).await.ok()?;
    e.prop("textContent").await.ok()?
}

async fn wait_for_port(port: u16, driver: &Path, dir: &Path) {
    let deadline = tokio::time::Instant::now() + WAIT_LIMIT;
    while tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .is_err()
    {
        if tokio::time::Instant::now() >= deadline {
            panic!(
                "{} did not listen on port {port}; its log: {}",
                driver.display(),
                std::fs::read_to_string(dir.join("chromedriver.log")).unwrap_or_default()
            );
        }
        tokio::time::sleep(POLL).await;
    }
}

/// The repository's `docs/` when `TANDEM_HMI_DOCS=1` (screenshots for the README).
pub fn docs_dir() -> Option<PathBuf> {
    std::env::var("TANDEM_HMI_DOCS")
        .is_ok_and(|v| v == "1")
        .then(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs"))
}

/// Where the tests write their screenshots: `<target>/hmi-screenshots/`.
pub fn screenshot_dir() -> PathBuf {
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).join("hmi-screenshots")
}
