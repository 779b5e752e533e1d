//! Login sessions and the failed-login limiter, kept in memory.
//!
//! A session is a random 32-byte token (from the operating system's random
//! source) handed to the browser in an `HttpOnly; SameSite=Strict` cookie.
//! The server keeps only the token's SHA-256, so a lookup never compares
//! secret bytes and a memory dump holds no usable token. A session expires
//! after [`IDLE_TIMEOUT`] without a request.
//!
//! The limiter counts failed logins per source address and user name: after
//! [`MAX_FAILURES`] in a row from one address the name is locked **for that
//! address** for [`LOCKOUT`], doubled at each further lockout up to
//! [`MAX_LOCKOUT`], during which even the right password from there is
//! refused (and not checked). A source that fails [`MAX_SOURCE_FAILURES`]
//! times over any names is locked for every name the same way. The real
//! operator at another address still logs in: nobody can lock a user out by
//! guessing from elsewhere.
//!
//! Sessions are limited per user ([`MAX_SESSIONS_PER_USER`]: a new one ends
//! that user's longest idle one), so no user's logins evict another's.
//!
//! Both take the time as an argument, so their rules are tested without
//! waiting. No HTTP here.

use std::collections::HashMap;
use std::net::IpAddr;
use std::time::{Duration, Instant};

use control::Role;
use sha2::{Digest, Sha256};

/// A session ends after this long without a request.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(8 * 3600);
/// Failed logins in a row that lock a user name.
pub const MAX_FAILURES: u32 = 5;
/// How long a user name stays locked for an address at its first lockout.
pub const LOCKOUT: Duration = Duration::from_secs(30);
/// The longest lockout (each further lockout doubles the last).
pub const MAX_LOCKOUT: Duration = Duration::from_secs(15 * 60);
/// Failed logins in a row from one address, over any names, that lock the
/// address for every name.
pub const MAX_SOURCE_FAILURES: u32 = 20;
/// Most sessions one user keeps at once; a new one ends the user's longest
/// idle one.
pub const MAX_SESSIONS_PER_USER: usize = 16;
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
        // The user's own longest idle session makes room for the new one;
        // when the table is full, the longest idle session of whoever holds
        // the most.
        let mut counts: HashMap<&str, usize> = HashMap::new();
        for s in self.by_hash.values() {
            *counts.entry(s.who.user.as_str()).or_default() += 1;
        }
        let own = counts.get(who.user.as_str()).copied().unwrap_or(0);
        let victim = if own >= MAX_SESSIONS_PER_USER {
            self.by_hash
                .iter()
                .filter(|(_, s)| s.who.user == who.user)
                .min_by_key(|(_, s)| s.last_seen)
                .map(|(k, _)| *k)
        } else if self.by_hash.len() >= MAX_SESSIONS {
            self.by_hash
                .iter()
                .min_by_key(|(_, s)| {
                    let n = counts.get(s.who.user.as_str()).copied().unwrap_or(0);
                    (std::cmp::Reverse(n), s.last_seen)
                })
                .map(|(k, _)| *k)
        } else {
            None
        };
        if let Some(k) = victim {
            self.by_hash.remove(&k);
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
    /// Lockouts so far: each doubles the next one's length.
    lockouts: u32,
}

impl Failures {
    fn new(now: Instant) -> Failures {
        Failures {
            count: 0,
            last: now,
            locked_until: None,
            lockouts: 0,
        }
    }

    /// Counts one more failure at `now`; locks when `count` reaches
    /// `limit`. Returns the lockout's length when this failure locks.
    fn fail(&mut self, now: Instant, limit: u32) -> Option<Duration> {
        self.count += 1;
        self.last = now;
        if self.count < limit {
            return None;
        }
        let length = LOCKOUT
            .checked_mul(1u32 << self.lockouts.min(16))
            .map_or(MAX_LOCKOUT, |d| d.min(MAX_LOCKOUT));
        self.locked_until = Some(now + length);
        self.lockouts = self.lockouts.saturating_add(1);
        self.count = 0;
        Some(length)
    }

    fn remaining(&self, now: Instant) -> Option<Duration> {
        self.locked_until
            .filter(|until| now < *until)
            .map(|until| until - now)
    }
}

/// What a failed login did ([`LoginLimiter::failed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lockout {
    /// Counted, nothing locked.
    None,
    /// The user name is now locked for this address, this long.
    Name(Duration),
    /// The address is now locked for every name, this long.
    Source(Duration),
}

/// Failed logins per source address and user name, and per address.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    by_name: HashMap<(IpAddr, String), Failures>,
    by_source: HashMap<IpAddr, Failures>,
}

/// Drops, when `map` is full, the records that are not locked, then the
/// oldest one.
fn make_room<K: Clone + Eq + std::hash::Hash>(map: &mut HashMap<K, Failures>, now: Instant) {
    if map.len() < MAX_TRACKED_NAMES {
        return;
    }
    map.retain(|_, f| f.remaining(now).is_some());
    if map.len() >= MAX_TRACKED_NAMES
        && let Some(oldest) = map
            .iter()
            .min_by_key(|(_, f)| f.last)
            .map(|(k, _)| k.clone())
    {
        map.remove(&oldest);
    }
}

impl LoginLimiter {
    /// `Some(remaining)` when `name` is locked for logins from `source` at
    /// `now` (the name for that address, or the address for every name).
    pub fn locked(&mut self, source: IpAddr, name: &str, now: Instant) -> Option<Duration> {
        let by_name = self
            .by_name
            .get(&(source, name.to_string()))
            .and_then(|f| f.remaining(now));
        let by_source = self.by_source.get(&source).and_then(|f| f.remaining(now));
        by_name.max(by_source)
    }

    /// Records a failed login for `name` from `source` at `now`; says what
    /// it locked.
    pub fn failed(&mut self, source: IpAddr, name: &str, now: Instant) -> Lockout {
        let key = (source, name.to_string());
        if !self.by_name.contains_key(&key) {
            make_room(&mut self.by_name, now);
        }
        if !self.by_source.contains_key(&source) {
            make_room(&mut self.by_source, now);
        }
        let by_name = self
            .by_name
            .entry(key)
            .or_insert_with(|| Failures::new(now))
            .fail(now, MAX_FAILURES);
        let by_source = self
            .by_source
            .entry(source)
            .or_insert_with(|| Failures::new(now))
            .fail(now, MAX_SOURCE_FAILURES);
        match (by_source, by_name) {
            (Some(d), _) => Lockout::Source(d),
            (None, Some(d)) => Lockout::Name(d),
            (None, None) => Lockout::None,
        }
    }

    /// A successful login from `source` clears its failures for `name` and
    /// its run of failures over names (the lockout lengths are kept, so a
    /// guesser that also knows one password still backs off).
    pub fn succeeded(&mut self, source: IpAddr, name: &str) {
        if let Some(f) = self.by_name.get_mut(&(source, name.to_string())) {
            f.count = 0;
        }
        if let Some(f) = self.by_source.get_mut(&source) {
            f.count = 0;
        }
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
        // Many users, a session each: the table stays at its bound.
        for i in 1..=MAX_SESSIONS as u64 {
            let who = SessionUser {
                user: format!("user{i}"),
                role: Role::Viewer,
            };
            s.create(who, t0 + Duration::from_millis(i)).unwrap();
        }
        assert_eq!(s.len(), MAX_SESSIONS);
        assert!(s.touch(&first, t0 + Duration::from_secs(1)).is_none());
    }

    const HERE: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 1));
    const THERE: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 2));

    #[test]
    fn five_failures_lock_the_name_for_that_address_only() {
        let mut l = LoginLimiter::default();
        let t0 = Instant::now();
        for i in 1..MAX_FAILURES {
            assert_eq!(l.failed(HERE, "ana", t0), Lockout::None, "failure {i}");
            assert_eq!(l.locked(HERE, "ana", t0), None);
        }
        assert_eq!(l.failed(HERE, "ana", t0), Lockout::Name(LOCKOUT));
        assert_eq!(l.locked(HERE, "ana", t0), Some(LOCKOUT));
        assert_eq!(
            l.locked(HERE, "vic", t0),
            None,
            "other names are not locked"
        );
        assert_eq!(
            l.locked(THERE, "ana", t0),
            None,
            "the operator at another address still logs in"
        );
        let later = t0 + LOCKOUT;
        assert_eq!(l.locked(HERE, "ana", later), None);
        // Afresh after the lockout: one failure does not lock again.
        assert_eq!(l.failed(HERE, "ana", later), Lockout::None);
    }

    #[test]
    fn each_further_lockout_doubles_up_to_the_longest() {
        let mut l = LoginLimiter::default();
        let mut t = Instant::now();
        let mut want = LOCKOUT;
        for _ in 0..8 {
            let mut last = Lockout::None;
            for _ in 0..MAX_FAILURES {
                last = l.failed(HERE, "ana", t);
            }
            assert_eq!(last, Lockout::Name(want));
            // Another user logs in from the same address meanwhile, so its
            // run over names does not reach the address's own limit.
            l.succeeded(HERE, "vic");
            t += want;
            want = (want * 2).min(MAX_LOCKOUT);
        }
        assert_eq!(want, MAX_LOCKOUT);
    }

    #[test]
    fn an_address_guessing_over_many_names_is_locked_for_all() {
        let mut l = LoginLimiter::default();
        let now = Instant::now();
        let mut last = Lockout::None;
        for i in 0..MAX_SOURCE_FAILURES {
            last = l.failed(HERE, &format!("name{i}"), now);
        }
        assert_eq!(last, Lockout::Source(LOCKOUT));
        assert_eq!(l.locked(HERE, "ana", now), Some(LOCKOUT));
        assert_eq!(l.locked(THERE, "ana", now), None);
    }

    #[test]
    fn success_clears_the_count() {
        let mut l = LoginLimiter::default();
        let now = Instant::now();
        for _ in 1..MAX_FAILURES {
            l.failed(HERE, "ana", now);
        }
        l.succeeded(HERE, "ana");
        assert_eq!(l.failed(HERE, "ana", now), Lockout::None);
    }

    #[test]
    fn the_limiter_is_bounded() {
        let mut l = LoginLimiter::default();
        let now = Instant::now();
        for _ in 0..MAX_FAILURES {
            l.failed(HERE, "ana", now);
        }
        for i in 0..MAX_TRACKED_NAMES + 10 {
            l.failed(THERE, &format!("guess{i}"), now);
        }
        assert!(l.by_name.len() <= MAX_TRACKED_NAMES);
        assert!(
            l.locked(HERE, "ana", now).is_some(),
            "a locked name is kept"
        );
    }

    #[test]
    fn one_users_logins_do_not_evict_anothers_session() {
        let mut s = Sessions::default();
        let t0 = Instant::now();
        let operator = s.create(ana(), t0).unwrap();
        let viewer = || SessionUser {
            user: "vic".into(),
            role: Role::Viewer,
        };
        let first_viewer = s.create(viewer(), t0).unwrap();
        for i in 1..=(MAX_SESSIONS as u64) {
            s.create(viewer(), t0 + Duration::from_millis(i)).unwrap();
        }
        let later = t0 + Duration::from_secs(1);
        assert_eq!(s.touch(&operator, later), Some(ana()));
        assert_eq!(s.touch(&first_viewer, later), None);
        assert_eq!(s.len(), 1 + MAX_SESSIONS_PER_USER);
    }
}
