//! Login sessions and the failed-login limiter, kept in memory.
//!
//! A session is a random 32-byte token (from the operating system's random
//! source) handed to the browser in an `HttpOnly; SameSite=Strict` cookie.
//! The server keeps only the token's SHA-256, so a lookup never compares
//! secret bytes and a memory dump holds no usable token. A session expires
//! after [`IDLE_TIMEOUT`] without a request.
//!
//! The limiter counts failed logins per user name: after
//! [`MAX_FAILURES`] in a row the name is locked for [`LOCKOUT`], during
//! which even the right password is refused (and not checked).
//!
//! Both take the time as an argument, so their rules are tested without
//! waiting. No HTTP here.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use control::Role;
use sha2::{Digest, Sha256};

/// A session ends after this long without a request.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(8 * 3600);
/// Failed logins in a row that lock a user name.
pub const MAX_FAILURES: u32 = 5;
/// How long a user name stays locked.
pub const LOCKOUT: Duration = Duration::from_secs(30);
/// Most sessions kept at once; beyond, the longest idle one is dropped.
pub const MAX_SESSIONS: usize = 1024;
/// Most user names the limiter tracks; beyond, the oldest record is dropped.
const MAX_TRACKED_NAMES: usize = 4096;

/// Who a session belongs to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionUser {
    /// User name.
    pub user: String,
    /// Role held for the session.
    pub role: Role,
}

#[derive(Debug)]
struct Session {
    who: SessionUser,
    last_seen: Instant,
}

/// The live sessions, keyed by the SHA-256 of their token.
#[derive(Debug, Default)]
pub struct Sessions {
    by_hash: HashMap<[u8; 32], Session>,
}

/// The random source failed: no session can be made.
#[derive(Debug, thiserror::Error)]
#[error("no random bytes for a session token: {0}")]
pub struct NoRandom(String);

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(char::from(DIGITS[usize::from(b >> 4)]));
        s.push(char::from(DIGITS[usize::from(b & 0x0f)]));
    }
    s
}

impl Sessions {
    /// Opens a session for `who` at `now`; returns its token (64 hex digits).
    pub fn create(&mut self, who: SessionUser, now: Instant) -> Result<String, NoRandom> {
        let mut raw = [0u8; 32];
        getrandom::fill(&mut raw).map_err(|e| NoRandom(e.to_string()))?;
        let token = hex(&raw);
        self.purge(now);
        if self.by_hash.len() >= MAX_SESSIONS
            && let Some(oldest) = self
                .by_hash
                .iter()
                .min_by_key(|(_, s)| s.last_seen)
                .map(|(k, _)| *k)
        {
            self.by_hash.remove(&oldest);
        }
        self.by_hash.insert(
            digest(&token),
            Session {
                who,
                last_seen: now,
            },
        );
        Ok(token)
    }

    /// The session of `token` at `now`, which counts as activity; `None`
    /// for an unknown or idle-expired token (an expired one is removed).
    pub fn touch(&mut self, token: &str, now: Instant) -> Option<SessionUser> {
        let key = digest(token);
        let session = self.by_hash.get_mut(&key)?;
        if now.saturating_duration_since(session.last_seen) > IDLE_TIMEOUT {
            self.by_hash.remove(&key);
            return None;
        }
        session.last_seen = now;
        Some(session.who.clone())
    }

    /// Ends the session of `token`; whether there was one.
    pub fn remove(&mut self, token: &str) -> bool {
        self.by_hash.remove(&digest(token)).is_some()
    }

    /// How many sessions are open (expired ones may still be counted until
    /// the next login purges them).
    pub fn len(&self) -> usize {
        self.by_hash.len()
    }

    /// Whether no session is open.
    pub fn is_empty(&self) -> bool {
        self.by_hash.is_empty()
    }

    fn purge(&mut self, now: Instant) {
        self.by_hash
            .retain(|_, s| now.saturating_duration_since(s.last_seen) <= IDLE_TIMEOUT);
    }
}

#[derive(Debug, Clone, Copy)]
struct Failures {
    count: u32,
    last: Instant,
    locked_until: Option<Instant>,
}

/// Failed logins per user name.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    by_name: HashMap<String, Failures>,
}

impl LoginLimiter {
    /// `Some(remaining)` when `name` is locked at `now`.
    pub fn locked(&mut self, name: &str, now: Instant) -> Option<Duration> {
        let f = self.by_name.get_mut(name)?;
        let until = f.locked_until?;
        if now < until {
            Some(until - now)
        } else {
            // The lockout is over: the name starts afresh.
            self.by_name.remove(name);
            None
        }
    }

    /// Records a failed login for `name` at `now`; returns `true` when this
    /// failure locks the name.
    pub fn failed(&mut self, name: &str, now: Instant) -> bool {
        if !self.by_name.contains_key(name) && self.by_name.len() >= MAX_TRACKED_NAMES {
            self.by_name
                .retain(|_, f| f.locked_until.is_some_and(|until| now < until));
            if self.by_name.len() >= MAX_TRACKED_NAMES
                && let Some(oldest) = self
                    .by_name
                    .iter()
                    .min_by_key(|(_, f)| f.last)
                    .map(|(k, _)| k.clone())
            {
                self.by_name.remove(&oldest);
            }
        }
        let f = self.by_name.entry(name.to_string()).or_insert(Failures {
            count: 0,
            last: now,
            locked_until: None,
        });
        f.count += 1;
        f.last = now;
        if f.count >= MAX_FAILURES {
            f.locked_until = Some(now + LOCKOUT);
            true
        } else {
            false
        }
    }

    /// A successful login clears the name's failures.
    pub fn succeeded(&mut self, name: &str) {
        self.by_name.remove(name);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn ana() -> SessionUser {
        SessionUser {
            user: "ana".into(),
            role: Role::Operator,
        }
    }

    #[test]
    fn a_session_lasts_while_used_and_expires_when_idle() {
        let mut s = Sessions::default();
        let t0 = Instant::now();
        let token = s.create(ana(), t0).unwrap();
        assert_eq!(token.len(), 64);
        assert!(token.chars().all(|c| c.is_ascii_hexdigit()));
        // Used every 7 hours: still alive after 21 hours.
        let mut t = t0;
        for _ in 0..3 {
            t += Duration::from_secs(7 * 3600);
            assert_eq!(s.touch(&token, t), Some(ana()));
        }
        // Idle for 8 hours and a second: gone.
        t += IDLE_TIMEOUT + Duration::from_secs(1);
        assert_eq!(s.touch(&token, t), None);
        assert!(s.is_empty());
    }

    #[test]
    fn tokens_are_distinct_and_logout_ends_the_session() {
        let mut s = Sessions::default();
        let now = Instant::now();
        let a = s.create(ana(), now).unwrap();
        let b = s.create(ana(), now).unwrap();
        assert_ne!(a, b);
        assert!(s.remove(&a));
        assert!(!s.remove(&a));
        assert_eq!(s.touch(&a, now), None);
        assert_eq!(s.touch(&b, now), Some(ana()));
        assert_eq!(s.touch("not a token", now), None);
    }

    #[test]
    fn sessions_are_bounded() {
        let mut s = Sessions::default();
        let t0 = Instant::now();
        let first = s.create(ana(), t0).unwrap();
        for i in 1..=MAX_SESSIONS as u64 {
            s.create(ana(), t0 + Duration::from_millis(i)).unwrap();
        }
        assert_eq!(s.len(), MAX_SESSIONS);
        assert_eq!(s.touch(&first, t0 + Duration::from_secs(1)), None);
    }

    #[test]
    fn five_failures_lock_the_name_for_a_while() {
        let mut l = LoginLimiter::default();
        let t0 = Instant::now();
        for i in 1..MAX_FAILURES {
            assert!(!l.failed("ana", t0), "failure {i} locks too early");
            assert_eq!(l.locked("ana", t0), None);
        }
        assert!(l.failed("ana", t0));
        assert_eq!(l.locked("ana", t0), Some(LOCKOUT));
        assert_eq!(l.locked("vic", t0), None, "other names are not locked");
        let later = t0 + LOCKOUT;
        assert_eq!(l.locked("ana", later), None);
        // Afresh after the lockout: one failure does not lock again.
        assert!(!l.failed("ana", later));
    }

    #[test]
    fn success_clears_the_count() {
        let mut l = LoginLimiter::default();
        let now = Instant::now();
        for _ in 1..MAX_FAILURES {
            l.failed("ana", now);
        }
        l.succeeded("ana");
        assert!(!l.failed("ana", now));
    }

    #[test]
    fn the_limiter_is_bounded() {
        let mut l = LoginLimiter::default();
        let now = Instant::now();
        for _ in 0..MAX_FAILURES {
            l.failed("ana", now);
        }
        for i in 0..MAX_TRACKED_NAMES + 10 {
            l.failed(&format!("guess{i}"), now);
        }
        assert!(l.by_name.len() <= MAX_TRACKED_NAMES);
        assert!(l.locked("ana", now).is_some(), "a locked name is kept");
    }
}
