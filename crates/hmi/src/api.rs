//! The HTTP side: routes, the JSON API, login and sessions, the request
//! checks (JSON content type and same origin on every POST) and the security
//! headers on every response.
//!
//! Reading (the page, the snapshot, the journal, the audit trail, the live
//! feed) needs no login; commands need an operator's session, and every
//! command that reaches a handler goes to the hub, which audits it.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use axum::Router;
use axum::extract::rejection::JsonRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{ConnectInfo, DefaultBodyLimit, FromRequest, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use control::{
    AckRefusal, Command, DisposeRefusal, Hub, Identity, JobRefusal, JobRequest, Lockout,
    LoginLimiter, PanelSerial, Refusal, ResetRefusal, Role, Users,
};
use serde::Deserialize;
use serde_json::json;
use tokio::sync::Semaphore;

use crate::HmiConfig;
use crate::assets;
use crate::session::{SessionUser, Sessions};
use crate::ws;

/// The session cookie's name.
pub(crate) const COOKIE: &str = "tandem_session";
/// Largest request body accepted (the API's bodies are a few dozen bytes).
const BODY_LIMIT: usize = 16 * 1024;
/// Password checks run at once (Argon2 is slow on purpose: more would let a
/// burst of logins take every core).
const VERIFY_SLOTS: usize = 2;
/// Logins waiting for or in a password check at once, from all addresses;
/// beyond, a login is refused at once (503) instead of queueing.
const MAX_PENDING_LOGINS: usize = 16;
/// Most WebSocket clients at once.
pub(crate) const WS_CLIENTS: usize = 256;
/// Of those, kept for clients with a session: the rest is all that
/// clients without a login may take.
const WS_KEPT_FOR_SESSIONS: usize = 32;
/// Most WebSocket clients without a login from one address.
const WS_PER_ADDRESS: usize = 8;
/// Longest user name or password looked at (longer ones cannot be right).
const MAX_CREDENTIAL: usize = 1024;

const CSP: &str = "default-src 'self'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

/// Shared by the handlers.
#[derive(Debug)]
pub(crate) struct App {
    pub(crate) hub: Hub,
    users: Arc<Users>,
    hosts: Vec<String>,
    sessions: Mutex<Sessions>,
    limiter: Mutex<LoginLimiter>,
    verify_slots: Semaphore,
    /// The addresses with a login waiting for or in a password check: one
    /// each, so that one address's burst cannot queue ahead of the others.
    pending: Mutex<std::collections::HashSet<std::net::IpAddr>>,
    pub(crate) ws_slots: Arc<Semaphore>,
    /// The slots clients without a login may take.
    ws_anonymous: Arc<Semaphore>,
    /// Live clients without a login, per address.
    ws_by_address: Arc<Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
}

/// A live client's count against its address, given back on drop.
struct AddressSlot {
    counts: Arc<Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
    address: std::net::IpAddr,
}

impl Drop for AddressSlot {
    fn drop(&mut self) {
        let mut counts = lock(&self.counts);
        if let Some(n) = counts.get_mut(&self.address) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                counts.remove(&self.address);
            }
        }
    }
}

/// An address's place among the pending logins, given back on drop.
struct Pending<'a> {
    app: &'a App,
    source: std::net::IpAddr,
}

impl Drop for Pending<'_> {
    fn drop(&mut self) {
        lock(&self.app.pending).remove(&self.source);
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // The guarded maps are updated in single statements: a panic elsewhere
    // cannot leave them half changed.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The HMI as an axum [`Router`], for embedding in a larger server; most
/// callers use [`serve`](crate::serve). Serve it with
/// `into_make_service_with_connect_info::<SocketAddr>()`: logins are
/// limited per peer address (a login without it is refused with a 500).
pub fn router(config: HmiConfig) -> Router {
    let app = Arc::new(App {
        hub: config.hub,
        users: config.users,
        hosts: config.hosts,
        sessions: Mutex::new(Sessions::default()),
        limiter: Mutex::new(LoginLimiter::default()),
        verify_slots: Semaphore::new(VERIFY_SLOTS),
        pending: Mutex::new(std::collections::HashSet::new()),
        ws_slots: Arc::new(Semaphore::new(WS_CLIENTS)),
        ws_anonymous: Arc::new(Semaphore::new(WS_CLIENTS - WS_KEPT_FOR_SESSIONS)),
        ws_by_address: Arc::new(Mutex::new(std::collections::HashMap::new())),
    });
    Router::new()
        .route("/", get(assets::index))
        .route("/index.html", get(assets::index))
        .route("/app.js", get(assets::app_js))
        .route("/style.css", get(assets::style_css))
        .route("/favicon.svg", get(assets::favicon))
        .route("/ws", get(websocket))
        .route("/api/state", get(state))
        .route("/api/audit", get(audit))
        .route("/api/journal", get(journal_json))
        .route("/api/journal.csv", get(journal_csv))
        .route("/api/hole/{id}", get(hole_json))
        .route("/api/hole/{id}/disposition", post(dispose))
        .route("/api/me", get(me))
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/command", post(command))
        .route("/api/job", post(choose_job))
        .route("/api/alarm/ack", post(acknowledge))
        .route("/api/alarm/reset", post(reset_alarm))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn(check_post))
        .layer(middleware::from_fn_with_state(app.clone(), check_host))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(middleware::from_fn(security_headers))
        .with_state(app)
}

/// An API error: a status and a message, sent as `{"error": message}`.
#[derive(Debug)]
pub(crate) struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, axum::Json(json!({ "error": self.message }))).into_response()
    }
}

/// A JSON body whose rejections (bad syntax 400, wrong fields 422) are
/// answered as [`ApiError`]s carrying serde's message.
pub(crate) struct JsonBody<T>(T);

impl<S, T> FromRequest<S> for JsonBody<T>
where
    axum::Json<T>: FromRequest<S, Rejection = JsonRejection>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(v)) => Ok(JsonBody(v)),
            Err(r) => Err(ApiError::new(r.status(), r.body_text())),
        }
    }
}

async fn security_headers(req: Request, next: Next) -> Response {
    let api = req.uri().path().starts_with("/api/");
    let mut res = next.run(req).await;
    let h = res.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    let cache = if api { "no-store" } else { "no-cache" };
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    res
}

/// Whether the request's `Origin`, when it has one, is this server (the
/// `Host` it was sent to). Browsers send `Origin` on every POST and on
/// WebSocket handshakes; tools that send none are not browsers, and a
/// cross-site page cannot lend them a user's cookie.
pub(crate) fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return true;
    };
    let (Ok(origin), Some(Ok(host))) = (
        origin.to_str(),
        headers.get(header::HOST).map(|h| h.to_str()),
    ) else {
        return false;
    };
    origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .is_some_and(|o| o.eq_ignore_ascii_case(host))
}

/// Whether `host` (a `Host` header: `name`, `name:port`, `[v6]:port`) is
/// one this HMI answers to: an IP address (a rebinding page reaches the
/// server only under a DNS name), `localhost`, or one of `names` (with or
/// without the port).
pub(crate) fn known_host(host: &str, names: &[String]) -> bool {
    let bare = if let Some(rest) = host.strip_prefix('[') {
        match rest.split_once(']') {
            Some((v6, port)) if port.is_empty() || port.starts_with(':') => {
                return v6.parse::<std::net::Ipv6Addr>().is_ok();
            }
            _ => return false,
        }
    } else {
        host.rsplit_once(':').map_or(host, |(name, _)| name)
    };
    bare.parse::<std::net::Ipv4Addr>().is_ok()
        || bare.eq_ignore_ascii_case("localhost")
        || names
            .iter()
            .any(|n| n.eq_ignore_ascii_case(host) || n.eq_ignore_ascii_case(bare))
}

/// Every request must name a known `Host` ([`known_host`]).
async fn check_host(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    if !known_host(host, &app.hosts) {
        let shown: String = host.chars().take(80).collect();
        return ApiError::new(
            StatusCode::MISDIRECTED_REQUEST,
            format!(
                "Host {shown:?} is not one of this HMI's names (an IP address, localhost, or \
                 [cell] hmi_hosts)"
            ),
        )
        .into_response();
    }
    next.run(req).await
}

/// Every request but GET and HEAD must be JSON (a cross-site form cannot
/// send that without a CORS preflight, which this server never grants) and
/// come from this server's own origin.
async fn check_post(req: Request, next: Next) -> Response {
    if matches!(*req.method(), Method::GET | Method::HEAD) {
        return next.run(req).await;
    }
    let json = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|v| v.trim().eq_ignore_ascii_case("application/json"));
    if !json {
        return ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!(
                "{} {} needs Content-Type: application/json",
                req.method(),
                req.uri().path()
            ),
        )
        .into_response();
    }
    if !same_origin(req.headers()) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "cross-origin request refused: the Origin header is not this server",
        )
        .into_response();
    }
    next.run(req).await
}

async fn not_found(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        format!("no such route: {method} {}", uri.path()),
    )
}

async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{} does not take {method}", uri.path()),
    )
}

/// The session token from the request's cookies, if any.
fn token(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.to_string())
}

impl App {
    /// The request's session, refreshed.
    fn session(&self, headers: &HeaderMap) -> Option<SessionUser> {
        let token = token(headers)?;
        lock(&self.sessions).touch(&token, Instant::now())
    }
}

fn set_cookie(value: &str, headers: &HeaderMap, clear: bool) -> Result<HeaderValue, ApiError> {
    // Behind a TLS-terminating proxy the cookie is marked Secure.
    let secure = headers
        .get("x-forwarded-proto")
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("https"));
    let mut cookie = format!("{COOKIE}={value}; Path=/; HttpOnly; SameSite=Strict");
    if clear {
        cookie.push_str("; Max-Age=0");
    }
    if secure {
        cookie.push_str("; Secure");
    }
    HeaderValue::from_str(&cookie)
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))
}

async fn state(State(app): State<Arc<App>>) -> Response {
    axum::Json(app.hub.snapshot()).into_response()
}

async fn audit(State(app): State<Arc<App>>) -> Response {
    axum::Json(app.hub.audit_log()).into_response()
}

async fn me(State(app): State<Arc<App>>, headers: HeaderMap) -> Result<Response, ApiError> {
    match app.session(&headers) {
        Some(who) => Ok(axum::Json(json!({ "user": who.user, "role": who.role })).into_response()),
        None => Err(ApiError::new(StatusCode::UNAUTHORIZED, "not logged in")),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LoginBody {
    user: String,
    password: String,
}

/// Records a refused login in the hub's audit trail (journaled with the
/// commands).
fn audit_login(app: &App, user: &str, source: std::net::IpAddr, outcome: String) {
    app.hub.record(control::AuditEntry {
        at_us: control::hub::now_us(),
        channel: format!("hmi {source}"),
        user: user.chars().take(64).collect(),
        role: Role::Viewer,
        command: "login".into(),
        accepted: false,
        outcome,
    });
}

async fn login(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<std::net::SocketAddr>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<LoginBody>,
) -> Result<Response, ApiError> {
    let source = peer.ip();
    let wrong = || ApiError::new(StatusCode::UNAUTHORIZED, "wrong user name or password");
    if body.user.is_empty() {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "user: give a user name",
        ));
    }
    if body.user.len() > MAX_CREDENTIAL || body.password.len() > MAX_CREDENTIAL {
        return Err(wrong());
    }
    let locked = |app: &App| {
        lock(&app.limiter)
            .locked(&source, &body.user, Instant::now())
            .map(|left| {
                ApiError::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    format!(
                        "too many failed logins for \"{}\" from {source}: try again in {} s",
                        body.user,
                        left.as_secs().max(1)
                    ),
                )
            })
    };
    if let Some(e) = locked(&app) {
        return Err(e);
    }
    // One pending login per address, and a bound on all of them: a burst
    // from one address waits for nobody and delays nobody.
    let _pending = {
        let mut pending = lock(&app.pending);
        if pending.contains(&source) {
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                format!("a login from {source} is already being checked: try again when it ends"),
            ));
        }
        if pending.len() >= MAX_PENDING_LOGINS {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too many logins are being checked: try again in a moment",
            ));
        }
        pending.insert(source);
        Pending { app: &app, source }
    };
    let _slot = app
        .verify_slots
        .acquire()
        .await
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string()))?;
    // Failures may have piled up while this request waited for a slot.
    if let Some(e) = locked(&app) {
        return Err(e);
    }
    let users = app.users.clone();
    let (user, password) = (body.user.clone(), body.password);
    let role = tokio::task::spawn_blocking(move || users.verify(&user, &password))
        .await
        .map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("password check failed: {e}"),
            )
        })?;
    let Some(role) = role else {
        let lockout = lock(&app.limiter).failed(&source, &body.user, Instant::now());
        let message = match lockout {
            Lockout::None => {
                audit_login(
                    &app,
                    &body.user,
                    source,
                    "wrong user name or password".into(),
                );
                return Err(wrong());
            }
            Lockout::Name(d) => format!(
                "wrong user name or password; \"{}\" is now locked for {} s from {source}",
                body.user,
                d.as_secs()
            ),
            Lockout::Source(d) => format!(
                "wrong user name or password; {source} is now locked for {} s for every user",
                d.as_secs()
            ),
        };
        audit_login(&app, &body.user, source, message.clone());
        return Err(ApiError::new(StatusCode::UNAUTHORIZED, message));
    };
    lock(&app.limiter).succeeded(&source, &body.user);
    let token = {
        let mut sessions = lock(&app.sessions);
        if let Some(old) = token(&headers) {
            sessions.remove(&old);
        }
        sessions
            .create(
                SessionUser {
                    user: body.user.clone(),
                    role,
                },
                Instant::now(),
            )
            .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string()))?
    };
    let cookie = set_cookie(&token, &headers, false)?;
    Ok((
        [(header::SET_COOKIE, cookie)],
        axum::Json(json!({ "user": body.user, "role": role })),
    )
        .into_response())
}

async fn logout(State(app): State<Arc<App>>, headers: HeaderMap) -> Result<Response, ApiError> {
    let ended = token(&headers).is_some_and(|t| lock(&app.sessions).remove(&t));
    let cookie = set_cookie("", &headers, true)?;
    Ok((
        [(header::SET_COOKIE, cookie)],
        axum::Json(json!({ "logged_out": ended })),
    )
        .into_response())
}

/// Who sends an operator action through the HMI. Without a session the
/// action still goes to the hub, as an anonymous viewer, so that the
/// refusal is in the audit trail.
fn identity(who: Option<&SessionUser>) -> Identity {
    Identity {
        user: who.map(|w| w.user.clone()).unwrap_or_default(),
        role: who.map(|w| w.role).unwrap_or(Role::Viewer),
        channel: "hmi".to_string(),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandBody {
    command: String,
}

async fn command(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<CommandBody>,
) -> Result<Response, ApiError> {
    let Some(cmd) = Command::parse(&body.command) else {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "command: unknown command \"{}\": use start, hold, resume or abort",
                body.command
            ),
        ));
    };
    let who = app.session(&headers);
    match app.hub.command(cmd, &identity(who.as_ref())) {
        Ok(state) => Ok(axum::Json(json!({
            "command": cmd.as_str(),
            "state": state.as_str(),
        }))
        .into_response()),
        Err(_) if who.is_none() => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            format!("{} refused: not logged in", cmd.as_str()),
        )),
        Err(r @ Refusal::NotOperator { .. }) => {
            Err(ApiError::new(StatusCode::FORBIDDEN, r.to_string()))
        }
        Err(r @ (Refusal::NotNow { .. } | Refusal::NotReady { .. } | Refusal::NoJob { .. })) => {
            Err(ApiError::new(StatusCode::CONFLICT, r.to_string()))
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JobBody {
    program: String,
    panel_serial: String,
}

/// An operator chooses the next job: a program from those offered and the
/// panel's serial. Through the hub (which checks the role and the state,
/// hands it to the loader and audits it): `{program, panel_serial, job}`
/// once loaded; 401 without a login, 403 for a viewer, 422 for a bad serial
/// or a program not offered, 409 when a job is loaded or the loader refuses.
async fn choose_job(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<JobBody>,
) -> Result<Response, ApiError> {
    let who = app.session(&headers);
    if who.is_none() {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "job refused: not logged in",
        ));
    }
    let panel_serial = PanelSerial::parse(&body.panel_serial)
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
    let request = JobRequest {
        program: body.program,
        panel_serial,
    };
    match app
        .hub
        .request_job(request.clone(), &identity(who.as_ref()))
        .await
    {
        Ok(line) => Ok(axum::Json(json!({
            "program": request.program,
            "panel_serial": request.panel_serial,
            "job": line,
        }))
        .into_response()),
        Err(r @ JobRefusal::NotOperator { .. }) => {
            Err(ApiError::new(StatusCode::FORBIDDEN, r.to_string()))
        }
        Err(r @ JobRefusal::UnknownProgram { .. }) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            r.to_string(),
        )),
        Err(r @ JobRefusal::NotOffered) => Err(ApiError::new(StatusCode::NOT_FOUND, r.to_string())),
        Err(r @ (JobRefusal::NotNow { .. } | JobRefusal::NotLoaded { .. } | JobRefusal::Busy)) => {
            Err(ApiError::new(StatusCode::CONFLICT, r.to_string()))
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AckBody {
    id: u64,
}

/// An operator acknowledges an alarm, through the hub (which audits it).
async fn acknowledge(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<AckBody>,
) -> Result<Response, ApiError> {
    alarm_action(&app, &headers, body.id, AlarmAction::Acknowledge)
}

/// An operator resets an alarm (its cause cleared, or acknowledged when it
/// has none: `control::Alarm::resettable`), through the hub (which audits
/// it).
async fn reset_alarm(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<AckBody>,
) -> Result<Response, ApiError> {
    alarm_action(&app, &headers, body.id, AlarmAction::Reset)
}

/// What an operator does to an alarm.
#[derive(Debug, Clone, Copy)]
enum AlarmAction {
    Acknowledge,
    Reset,
}

/// Alarm `id` acknowledged or reset by the session's user: `{id, state}`
/// when done; 401 without a login, 403 for a viewer, 404 for no such
/// alarm, 409 for any other refusal.
fn alarm_action(
    app: &App,
    headers: &HeaderMap,
    id: u64,
    action: AlarmAction,
) -> Result<Response, ApiError> {
    let who = app.session(headers);
    let me = identity(who.as_ref());
    // A refusal as (not an operator, no such alarm, its text).
    let (name, done, refused) = match action {
        AlarmAction::Acknowledge => (
            "acknowledge",
            "acknowledged",
            app.hub.acknowledge(id, &me).err().map(|r| {
                let role = matches!(r, AckRefusal::NotOperator { .. });
                (role, matches!(r, AckRefusal::Unknown { .. }), r.to_string())
            }),
        ),
        AlarmAction::Reset => (
            "reset",
            "reset",
            app.hub.reset(id, &me).err().map(|r| {
                let role = matches!(r, ResetRefusal::NotOperator { .. });
                (
                    role,
                    matches!(r, ResetRefusal::Unknown { .. }),
                    r.to_string(),
                )
            }),
        ),
    };
    let code = match refused {
        None => return Ok(axum::Json(json!({ "id": id, "state": done })).into_response()),
        Some(_) if who.is_none() => {
            return Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                format!("{name} refused: not logged in"),
            ));
        }
        Some((true, _, text)) => (StatusCode::FORBIDDEN, text),
        Some((_, true, text)) => (StatusCode::NOT_FOUND, text),
        Some((_, _, text)) => (StatusCode::CONFLICT, text),
    };
    Err(ApiError::new(code.0, code.1))
}

/// Reads the journal with `read` on a blocking thread, opened read-only;
/// a hole not in the plan is 404.
async fn read_journal<T: Send + 'static>(
    app: &App,
    read: impl FnOnce(&journal::Journal) -> Result<T, journal::JournalError> + Send + 'static,
) -> Result<T, ApiError> {
    let Some(path) = app.hub.journal() else {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "this cell serves no hole journal",
        ));
    };
    tokio::task::spawn_blocking(move || {
        // Opening a missing file would create it: the HMI only reads.
        if !path.exists() {
            return Err(ApiError::new(
                StatusCode::NOT_FOUND,
                "the hole journal does not exist yet (no program planned)",
            ));
        }
        let journal = journal::Journal::open_for_reading(&path)
            .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        read(&journal).map_err(|e| match e {
            journal::JournalError::UnknownHole(_) => {
                ApiError::new(StatusCode::NOT_FOUND, e.to_string())
            }
            e => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        })
    })
    .await
    .map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("reading the journal failed: {e}"),
        )
    })?
}

/// Every hole of the journal.
async fn journal_records(app: &App) -> Result<Vec<journal::HoleRecord>, ApiError> {
    read_journal(app, |j| j.holes()).await
}

/// Longest hole id looked up (longer ones cannot be in a plan).
const MAX_HOLE_ID: usize = 256;

/// One hole's journal row and its step log, oldest first.
async fn hole_json(
    State(app): State<Arc<App>>,
    axum::extract::Path(id): axum::extract::Path<String>,
) -> Result<Response, ApiError> {
    if id.is_empty() || id.len() > MAX_HOLE_ID {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("hole id: give 1 to {MAX_HOLE_ID} bytes"),
        ));
    }
    let (hole, steps) = read_journal(&app, move |j| Ok((j.hole(&id)?, j.steps(&id)?))).await?;
    Ok(axum::Json(json!({ "hole": hole, "steps": steps })).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DispositionBody {
    disposition: String,
    reason: String,
}

/// An operator's disposition of a hole that needs inspection, through the
/// hub (which checks the role and the reason, records it in the journal,
/// publishes the hole's state and audits it).
async fn dispose(
    State(app): State<Arc<App>>,
    axum::extract::Path(id): axum::extract::Path<String>,
    headers: HeaderMap,
    JsonBody(body): JsonBody<DispositionBody>,
) -> Result<Response, ApiError> {
    let Some(disposition) = journal::Disposition::parse(&body.disposition) else {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "disposition: unknown disposition \"{}\": use accept, redo or scrap",
                body.disposition
            ),
        ));
    };
    if id.is_empty() || id.len() > MAX_HOLE_ID {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("hole id: give 1 to {MAX_HOLE_ID} bytes"),
        ));
    }
    let who = app.session(&headers);
    let identity = identity(who.as_ref());
    let (hub, path, hole) = (app.hub.clone(), app.hub.journal(), id.clone());
    let result = tokio::task::spawn_blocking(move || {
        let open = || {
            let no_journal = |why: &str| DisposeRefusal::NoJournal {
                hole: hole.clone(),
                why: why.into(),
            };
            let path = path.ok_or_else(|| no_journal("this cell serves no hole journal"))?;
            // Opening a missing file would create a journal.
            if !path.exists() {
                return Err(no_journal(
                    "the hole journal does not exist yet (no program planned)",
                ));
            }
            journal::Journal::open(&path).map_err(|e| DisposeRefusal::Journal {
                hole: hole.clone(),
                why: e.to_string(),
            })
        };
        hub.dispose(&identity, &hole, disposition, &body.reason, open)
    })
    .await
    .map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("recording the disposition failed: {e}"),
        )
    })?;
    match result {
        Ok(state) => Ok(axum::Json(json!({
            "hole": id,
            "disposition": disposition,
            "state": state,
        }))
        .into_response()),
        Err(_) if who.is_none() => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "disposition refused: not logged in",
        )),
        Err(r @ DisposeRefusal::NotOperator { .. }) => {
            Err(ApiError::new(StatusCode::FORBIDDEN, r.to_string()))
        }
        Err(r @ DisposeRefusal::BadReason { .. }) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            r.to_string(),
        )),
        Err(r @ (DisposeRefusal::NoJournal { .. } | DisposeRefusal::UnknownHole { .. })) => {
            Err(ApiError::new(StatusCode::NOT_FOUND, r.to_string()))
        }
        Err(r @ DisposeRefusal::NotNeedsInspection { .. }) => {
            Err(ApiError::new(StatusCode::CONFLICT, r.to_string()))
        }
        Err(r) => Err(ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            r.to_string(),
        )),
    }
}

async fn journal_json(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
    let records = journal_records(&app).await?;
    // The records' serde form: one object per hole, the columns in table order.
    Ok(axum::Json(records).into_response())
}

async fn journal_csv(State(app): State<Arc<App>>) -> Result<Response, ApiError> {
    let records = journal_records(&app).await?;
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8"),
            (
                header::CONTENT_DISPOSITION,
                "attachment; filename=\"hole-journal.csv\"",
            ),
        ],
        journal::to_csv(&records),
    )
        .into_response())
}

async fn websocket(
    State(app): State<Arc<App>>,
    ConnectInfo(peer): ConnectInfo<std::net::SocketAddr>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    // A WebSocket is not bound by the same-origin policy: refuse other
    // sites' pages here.
    if !same_origin(&headers) {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "cross-origin WebSocket refused: the Origin header is not this server",
        ));
    }
    // Clients without a login: at most a few per address, and never the
    // slots kept for logged-in ones.
    let anonymous = if app.session(&headers).is_some() {
        None
    } else {
        let address = peer.ip();
        let per_address = {
            let mut counts = lock(&app.ws_by_address);
            let n = counts.entry(address).or_insert(0);
            if *n >= WS_PER_ADDRESS {
                return Err(ApiError::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    format!(
                        "too many live clients without a login from {address} (at most \
                         {WS_PER_ADDRESS})"
                    ),
                ));
            }
            *n += 1;
            AddressSlot {
                counts: app.ws_by_address.clone(),
                address,
            }
        };
        let Ok(slot) = app.ws_anonymous.clone().try_acquire_owned() else {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "too many live clients without a login (at most {}): log in for one of \
                     the {WS_KEPT_FOR_SESSIONS} kept for sessions",
                    WS_CLIENTS - WS_KEPT_FOR_SESSIONS
                ),
            ));
        };
        Some((per_address, slot))
    };
    let Ok(slot) = app.ws_slots.clone().try_acquire_owned() else {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("too many live clients (at most {WS_CLIENTS})"),
        ));
    };
    let hub = app.hub.clone();
    Ok(upgrade
        .max_message_size(ws::MAX_INCOMING)
        .on_upgrade(move |socket| async move {
            ws::feed(socket, hub).await;
            drop(slot);
            drop(anonymous);
        }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ip_addresses_localhost_and_configured_names_are_known_hosts() {
        let names = vec!["cell7.plant.example".to_string()];
        for ok in [
            "127.0.0.1:8080",
            "10.1.2.3",
            "[::1]:8080",
            "[fe80::1]",
            "localhost:8080",
            "LOCALHOST",
            "cell7.plant.example",
            "cell7.plant.example:443",
        ] {
            assert!(known_host(ok, &names), "{ok}");
        }
        for bad in [
            "",
            "evil.example",
            "evil.example:8080",
            "[::1",
            "[nope]:1",
            "cell7",
        ] {
            assert!(!known_host(bad, &names), "{bad}");
        }
    }

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            if let Ok(v) = HeaderValue::from_str(v) {
                h.append(*k, v);
            }
        }
        h
    }

    #[test]
    fn the_origin_must_be_this_host() {
        assert!(same_origin(&headers(&[("host", "127.0.0.1:8080")])));
        assert!(same_origin(&headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://127.0.0.1:8080")
        ])));
        assert!(same_origin(&headers(&[
            ("host", "cell.example:443"),
            ("origin", "https://cell.example:443")
        ])));
        assert!(!same_origin(&headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://evil.example")
        ])));
        assert!(!same_origin(&headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "null")
        ])));
        assert!(!same_origin(&headers(&[(
            "origin",
            "http://127.0.0.1:8080"
        )])));
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let h = headers(&[("cookie", "a=1; tandem_session=abc; b=2")]);
        assert_eq!(token(&h).as_deref(), Some("abc"));
        let h = headers(&[("cookie", "a=1"), ("cookie", "tandem_session=def")]);
        assert_eq!(token(&h).as_deref(), Some("def"));
        assert_eq!(token(&headers(&[("cookie", "xtandem_session=1")])), None);
        assert_eq!(token(&HeaderMap::new()), None);
    }
}
