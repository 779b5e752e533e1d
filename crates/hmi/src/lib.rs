//! The operator's web HMI: one page, served by the cell itself, that shows
//! the hole map, the cell from above, the robots, the link response times,
//! the calibration report, the hole journal and the audit trail, live over a
//! WebSocket, and lets a logged-in operator Start, Hold, Resume and Abort.
//!
//! Everything the page needs is compiled into the binary (no CDN, no build
//! step). The HMI owns HTTP, sessions and presentation only: what the cell
//! does comes from the [`control::Hub`] (the runner publishes, the HMI
//! subscribes), who may command is decided by [`control::Users`] and the
//! hub's own role and state checks, and every command, accepted or refused,
//! lands in the hub's audit trail.
//!
//! Routes, roles, the session and CSRF rules and the trust boundary are in
//! the crate's README.
//!
//! ```no_run
//! # async fn run() -> Result<(), Box<dyn std::error::Error>> {
//! use std::sync::Arc;
//! use control::{Hub, Role, Snapshot, Users};
//!
//! let hub = Hub::new(Snapshot::new());
//! let mut users = Users::default();
//! users.set("ana", Role::Operator, "correct horse")?;
//! let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
//! eprintln!("HMI: http://{}/", listener.local_addr()?);
//! let config = hmi::HmiConfig { hub, users: Arc::new(users), hosts: vec![],
//!     limits: hmi::ConnectionLimits::default(), tls: None };
//! hmi::serve(listener, config).await;
//! # Ok(())
//! # }
//! ```

mod api;
mod assets;
mod conn;
pub mod session;
pub mod tls;
mod ws;

use std::sync::Arc;

pub use api::router;
pub use conn::{ConnectionLimits, HEAD_BUFFER_BYTES};

/// What the HMI serves.
#[derive(Debug, Clone)]
pub struct HmiConfig {
    /// The cell's hub: snapshots in, commands out; it also names the
    /// loaded job's journal ([`control::Hub::set_journal`]), which the
    /// journal view, the hole details and the dispositions use.
    pub hub: control::Hub,
    /// Who may log in, with what role.
    pub users: Arc<control::Users>,
    /// Host names the HMI answers to besides IP addresses and `localhost`
    /// (`name` or `name:port`, as a reverse proxy forwards them); a request
    /// for any other `Host` is refused (421), so a DNS-rebinding page
    /// cannot reach it.
    pub hosts: Vec<String>,
    /// Bounds on connections: how many, from where, how slow.
    pub limits: ConnectionLimits,
    /// Serve HTTPS with this configuration ([`tls::server_config`] makes it
    /// from the PKI folder); `None` serves plain HTTP.
    pub tls: Option<Arc<rustls::ServerConfig>>,
}

/// Serves the HMI on `listener` until the task is dropped or aborted, within
/// the configuration's [`ConnectionLimits`].
///
/// The caller binds the listener (port 0 is fine) and tells the user its
/// address. It never returns: a failed `accept` (for example when the
/// process is out of file descriptors) is tried again after a pause.
pub async fn serve(listener: tokio::net::TcpListener, config: HmiConfig) {
    let limits = config.limits;
    let tls = config.tls.clone();
    conn::serve(listener, router(config), limits, tls).await;
}
