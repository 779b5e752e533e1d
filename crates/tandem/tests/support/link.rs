//! What the tests of the robot link share: a pre-shared key file, the
//! runtime a test's cell server runs on, and a loopback cell server.

#![allow(dead_code)] // each test file uses its part

use std::path::{Path, PathBuf};

use comm::server::{Cell, ServerConfig};
use proto::auth::Psk;

/// A key file `name` in `dir` of 32 bytes `byte`, and its key.
pub fn key_file(dir: &Path, name: &str, byte: u8) -> (PathBuf, Psk) {
    let text: String = std::iter::repeat_n(format!("{byte:02x}"), 32).collect();
    let path = dir.join(name);
    std::fs::write(&path, &text).unwrap();
    (path, Psk::parse_key_file(&text).unwrap())
}

/// The runtime a test's cell server runs on: two workers, as the cell's.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A cell server on a free loopback port (binary robots only) with
/// `config`.
pub async fn cell(config: ServerConfig) -> Cell {
    Cell::start(
        tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap(),
        None,
        config,
    )
    .unwrap()
}
