//! The journal's seal: a side file (`journal.sqlite.seal`) that knows how
//! much history the journal holds, so that a journal whose history is
//! incomplete or altered is refused when it is opened.
//!
//! # Why a side file
//!
//! In WAL mode most of a journal's recent history lives in
//! `journal.sqlite-wal` until a checkpoint copies it into the main file. A
//! journal copied without its WAL, or with the WAL cut short or damaged (a
//! WAL frame whose checksum fails ends the WAL there), opens as a perfectly
//! valid *older* database: SQLite cannot tell, and a resume would drill the
//! holes whose drill steps were lost again. Nothing kept inside the
//! database can tell either, since it would be lost with the WAL; SQLite's
//! checksum VFS only finds damaged pages, not missing ones. So the seal is a
//! small file next to the journal, replaced atomically and synced (temporary
//! file, fsync, rename, fsync of the folder) at every commit.
//!
//! # What it holds
//!
//! A seal state: the number of commits the journal has made, the number
//! of rows of each table and a digest of their content: the XOR of one
//! SHA-256 per row (over the table's name and each column's type and
//! value, the row's key included). The XOR of row hashes is a set digest:
//! a commit updates it from the rows it touched (the old version out, the
//! new one in) and the rows it appended, at a cost independent of the
//! journal's size, and opening recomputes it from every row. The state is
//! also kept in the database (`meta` key `journal.seal`, left out of the
//! digest), written in the same transaction as the rows it describes.
//!
//! # The protocol of a commit
//!
//! 1. In the write transaction, the new state is computed;
//! 2. the seal file is replaced by `{sealed: old state, pending: new state}`;
//! 3. the transaction commits (the WAL is synced: `synchronous=FULL`);
//! 4. the seal file is replaced by `{sealed: new state}`;
//! 5. only then does the journal call (e.g. `begin_step`) return.
//!
//! A crash between 2 and 4 leaves a seal that accepts either state: the call
//! had not returned, so the step it recorded was never commanded, and the
//! journal with or without that commit is a true record. Every commit a
//! caller acted upon is in the seal's `sealed` state.
//!
//! # What opening checks
//!
//! `PRAGMA integrity_check` (the file's structure and its indexes, which
//! `quick_check` leaves out: a damaged `steps_hole` index could hide a
//! hole's drill step from the step rules), the digest recomputed from
//! every row against the state the database recorded (altered, missing or
//! added rows: main-file damage), and that state against the seal file's
//! (fewer commits: lost history; another state: a seal of another journal,
//! or edits).
//!
//! The seal is not a signature: whoever can write both the journal and its
//! seal can make them agree. It detects incomplete copies, damage and edits
//! made with SQLite alone.

use std::path::{Path, PathBuf};

use rusqlite::types::ValueRef;
use rusqlite::{Connection, Row};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The `meta` key under which the database keeps its own seal state.
pub(crate) const SEAL_KEY: &str = "journal.seal";

/// The first line of the format name in every seal file.
const FORMAT: &str = "tandem hole journal seal 1";

/// The most bytes a seal file may have.
const SEAL_LIMIT: fileio::Limit = fileio::Limit::new("journal seal", 64 * 1024);

/// The seal file of the journal at `path`: its name with `.seal` appended.
pub fn seal_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".seal");
    PathBuf::from(name)
}

/// What the journal holds: rows per table and their digest.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct Content {
    /// Rows of `holes`.
    pub holes: u64,
    /// Rows of `steps`.
    pub steps: u64,
    /// Rows of `events`.
    pub events: u64,
    /// Rows of `meta` (the seal state's own row left out).
    pub meta: u64,
    /// The highest `steps.id` (steps are only appended).
    pub last_step: i64,
    /// The highest `events.id` (events are only appended).
    pub last_event: i64,
    /// The XOR of the rows' hashes, in hexadecimal.
    pub digest: String,
}

/// The journal's state after a commit: how many commits, and its content.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SealState {
    /// Commits since the journal was created or first sealed.
    pub commits: u64,
    /// The rows after that commit.
    #[serde(flatten)]
    pub content: Content,
}

/// The seal file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SealFile {
    /// [`FORMAT`].
    pub format: String,
    /// The last state a journal call returned after (none before the
    /// journal's first commit).
    pub sealed: Option<SealState>,
    /// The state of a commit under way, not yet confirmed.
    pub pending: Option<SealState>,
}

impl SealFile {
    /// Whether the database's recorded state is one the seal accepts.
    pub fn accepts(&self, state: &SealState) -> bool {
        self.sealed.as_ref() == Some(state) || self.pending.as_ref() == Some(state)
    }

    /// The commits of the history a caller has acted upon.
    pub fn sealed_commits(&self) -> u64 {
        self.sealed.as_ref().map_or(0, |s| s.commits)
    }
}

/// A row of a table, by key, whose old version a commit replaces.
#[derive(Debug, Clone)]
pub(crate) enum RowKey {
    /// The row of `holes` with this id.
    Hole(String),
    /// The row of `meta` with this key.
    Meta(String),
}

/// Hashes a row (every column of a `SELECT *`) of `table`.
fn row_hash(table: &str, row: &Row<'_>, columns: usize) -> rusqlite::Result<[u8; 32]> {
    let mut h = Sha256::new();
    h.update(b"tandem.journal.row\0");
    h.update(table.as_bytes());
    h.update([0]);
    for i in 0..columns {
        match row.get_ref(i)? {
            ValueRef::Null => h.update([0]),
            ValueRef::Integer(n) => {
                h.update([1]);
                h.update(n.to_be_bytes());
            }
            ValueRef::Real(x) => {
                h.update([2]);
                h.update(x.to_bits().to_be_bytes());
            }
            ValueRef::Text(t) => {
                h.update([3]);
                h.update((t.len() as u64).to_be_bytes());
                h.update(t);
            }
            ValueRef::Blob(b) => {
                h.update([4]);
                h.update((b.len() as u64).to_be_bytes());
                h.update(b);
            }
        }
    }
    Ok(h.finalize().into())
}

/// The running sum of a [`Content`] while rows go in and out.
struct Tally {
    content: Content,
    digest: [u8; 32],
}

impl Tally {
    fn new(content: Content) -> Result<Tally, String> {
        let digest = from_hex(&content.digest).ok_or_else(|| {
            format!(
                "the recorded digest {:?} is not hexadecimal",
                content.digest
            )
        })?;
        Ok(Tally { content, digest })
    }

    fn count(&mut self, table: &str) -> &mut u64 {
        match table {
            "holes" => &mut self.content.holes,
            "steps" => &mut self.content.steps,
            "events" => &mut self.content.events,
            _ => &mut self.content.meta,
        }
    }

    /// Runs `sql` (a `SELECT *` of `table`) and puts every row in (or takes
    /// it out): the XOR is its own inverse, the count goes up or down.
    fn rows(
        &mut self,
        conn: &Connection,
        table: &str,
        sql: &str,
        params: impl rusqlite::Params,
        add: bool,
    ) -> rusqlite::Result<()> {
        let mut stmt = conn.prepare_cached(sql)?;
        let columns = stmt.column_count();
        let mut rows = stmt.query(params)?;
        while let Some(row) = rows.next()? {
            let h = row_hash(table, row, columns)?;
            for (d, x) in self.digest.iter_mut().zip(h) {
                *d ^= x;
            }
            if table == "steps" {
                self.content.last_step = self.content.last_step.max(row.get(0)?);
            } else if table == "events" {
                self.content.last_event = self.content.last_event.max(row.get(0)?);
            }
            let n = self.count(table);
            *n = if add { *n + 1 } else { n.saturating_sub(1) };
        }
        Ok(())
    }

    fn keyed(&mut self, conn: &Connection, key: &RowKey, add: bool) -> rusqlite::Result<()> {
        match key {
            RowKey::Hole(id) => self.rows(
                conn,
                "holes",
                "SELECT * FROM holes WHERE id = ?1",
                [id],
                add,
            ),
            RowKey::Meta(k) => self.rows(
                conn,
                "meta",
                &format!("SELECT * FROM meta WHERE key = ?1 AND key <> '{SEAL_KEY}'"),
                [k],
                add,
            ),
        }
    }

    fn finish(mut self) -> Content {
        self.content.digest = to_hex(&self.digest);
        self.content
    }
}

/// The content of the journal `conn` has open, from every row.
pub(crate) fn compute(conn: &Connection) -> rusqlite::Result<Content> {
    let mut t = Tally {
        content: Content::default(),
        digest: [0; 32],
    };
    t.rows(conn, "holes", "SELECT * FROM holes", [], true)?;
    t.rows(conn, "steps", "SELECT * FROM steps", [], true)?;
    t.rows(conn, "events", "SELECT * FROM events", [], true)?;
    t.rows(
        conn,
        "meta",
        &format!("SELECT * FROM meta WHERE key <> '{SEAL_KEY}'"),
        [],
        true,
    )?;
    Ok(t.finish())
}

/// A commit's update of the seal state: the old versions of the rows it
/// touches are taken out before it writes ([`Update::start`]), their new
/// versions and the rows it appended put in after ([`Update::finish`]).
pub(crate) struct Update {
    before: SealState,
    tally: Tally,
    keys: Vec<RowKey>,
}

impl Update {
    /// Starts from the state `conn` recorded; takes the rows of `keys` out.
    pub fn start(
        conn: &Connection,
        before: SealState,
        keys: Vec<RowKey>,
    ) -> Result<Update, crate::JournalError> {
        let mut tally = Tally::new(before.content.clone()).map_err(crate::JournalError::Corrupt)?;
        for k in &keys {
            tally.keyed(conn, k, false)?;
        }
        Ok(Update {
            before,
            tally,
            keys,
        })
    }

    /// Puts the rows of the keys back in and the appended rows in: the
    /// state before the commit and after it.
    pub fn finish(mut self, conn: &Connection) -> rusqlite::Result<(SealState, SealState)> {
        for k in std::mem::take(&mut self.keys) {
            self.tally.keyed(conn, &k, true)?;
        }
        let (step, event) = (self.tally.content.last_step, self.tally.content.last_event);
        self.tally.rows(
            conn,
            "steps",
            "SELECT * FROM steps WHERE id > ?1",
            [step],
            true,
        )?;
        self.tally.rows(
            conn,
            "events",
            "SELECT * FROM events WHERE id > ?1",
            [event],
            true,
        )?;
        let after = SealState {
            commits: self.before.commits + 1,
            content: self.tally.finish(),
        };
        Ok((self.before, after))
    }
}

/// The state the database recorded, if any.
pub(crate) fn recorded(conn: &Connection) -> Result<Option<SealState>, String> {
    let text: Option<String> = conn
        .query_row("SELECT value FROM meta WHERE key = ?1", [SEAL_KEY], |r| {
            r.get(0)
        })
        .map(Some)
        .or_else(|e| match e {
            rusqlite::Error::QueryReturnedNoRows => Ok(None),
            e => Err(e.to_string()),
        })?;
    text.map(|t| {
        serde_json::from_str(&t).map_err(|e| format!("its recorded seal state does not read: {e}"))
    })
    .transpose()
}

/// Records `state` in the database (in the caller's transaction).
pub(crate) fn record(conn: &Connection, state: &SealState) -> rusqlite::Result<()> {
    let text = serde_json::to_string(state).unwrap_or_default();
    conn.execute(
        "INSERT INTO meta (key, value) VALUES (?1, ?2) \
         ON CONFLICT(key) DO UPDATE SET value = excluded.value",
        [SEAL_KEY, text.as_str()],
    )?;
    Ok(())
}

/// Reads the seal file at `seal`: `Ok(None)` when there is none.
pub(crate) fn read(seal: &Path) -> Result<Option<SealFile>, String> {
    if !seal.exists() {
        return Ok(None);
    }
    let text = fileio::read_text(seal, SEAL_LIMIT).map_err(|e| e.to_string())?;
    let file: SealFile = serde_json::from_str(&text)
        .map_err(|e| format!("{}: not a journal seal: {e}", seal.display()))?;
    if file.format != FORMAT {
        return Err(format!(
            "{}: not a journal seal of this format ({:?})",
            seal.display(),
            file.format
        ));
    }
    Ok(Some(file))
}

/// Replaces the seal file at `seal`, durably.
pub(crate) fn write(
    seal: &Path,
    sealed: Option<&SealState>,
    pending: Option<&SealState>,
) -> Result<(), fileio::WriteError> {
    let file = SealFile {
        format: FORMAT.to_owned(),
        sealed: sealed.cloned(),
        pending: pending.cloned(),
    };
    let mut text = serde_json::to_string_pretty(&file).unwrap_or_default();
    text.push('\n');
    fileio::write_atomic(seal, text.as_bytes())
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(text: &str) -> Option<[u8; 32]> {
    if text.is_empty() {
        return Some([0; 32]);
    }
    if text.len() != 64 || !text.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn hex_round_trips_and_refuses_what_is_not() {
        let b: [u8; 32] = std::array::from_fn(|i| (i * 37) as u8);
        assert_eq!(from_hex(&to_hex(&b)), Some(b));
        assert_eq!(from_hex("zz"), None);
        assert_eq!(from_hex(&"g".repeat(64)), None);
    }

    #[test]
    fn the_seal_path_appends_to_the_name() {
        assert_eq!(
            seal_path(Path::new("/x/journal.sqlite")),
            Path::new("/x/journal.sqlite.seal")
        );
    }
}
