//! The store: each dome session's shared state (its scene, operator's lights, phantoms and
//! show) kept across restarts in one SQLite database, [`FILE_NAME`] in the data directory.
//!
//! A session's state is a JSON document ([`SharedState`], canonical: equal states are equal
//! bytes) and a revision, 0 before its first edit. [`Store::commit`] is one transaction per edit:
//! it reads the revision, refuses an edit built on another one ([`StoreError::Conflict`]), writes
//! the state with the next revision and appends it to the session's edits. The database is in
//! WAL mode with `synchronous=FULL`, so a commit that has returned survives a crash or a power
//! cut. The schema is versioned (`PRAGMA user_version` counts the migrations it has had); a
//! database a newer build wrote is refused as it is.
//!
//! Every call blocks on file I/O: async code calls it on the blocking pool. One connection
//! behind a mutex serves every session: SQLite takes one writer at a time however many
//! connections there are.

mod document;
mod schema;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, TransactionBehavior, params};

pub use document::{SharedState, Show, Vehicle};

/// The database's file name in the data directory.
pub const FILE_NAME: &str = "mrdome.sqlite3";

/// How long a statement waits for another process's write lock on the database before it fails.
const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// A session's state as the store holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct Stored {
    /// The number of edits that made it (1 after the first).
    pub revision: u64,
    pub state: SharedState,
}

/// Why the store could not do what it was asked; each names what it concerns.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot create the data directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot open the store {path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error(
        "{path} is not an mrdome store or is damaged ({source}); move it aside to start with \
         an empty store"
    )]
    Damaged {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error(
        "the store {path} has schema version {found}, newer than version {known}, the newest \
         this build knows: a newer mrdome wrote it; it is left as it is"
    )]
    TooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    #[error("the store {path} has schema version {found}, which no mrdome writes")]
    UnknownVersion { path: PathBuf, found: i64 },
    #[error("the store {path} cannot be put in WAL mode (its journal mode stays {mode:?})")]
    JournalMode { path: PathBuf, mode: String },
    #[error(
        "session {session:?}'s state changed meanwhile: it is at revision {current}, not the one \
         this edit was made on"
    )]
    Conflict { session: String, current: u64 },
    #[error("session {session:?}'s stored state at revision {revision} is not valid: {reason}")]
    BadState {
        session: String,
        revision: i64,
        reason: String,
    },
    #[error("cannot write a session's state as JSON: {0}")]
    Encode(#[source] serde_json::Error),
    #[error("the store {path}: cannot {doing}: {source}")]
    Sqlite {
        path: PathBuf,
        doing: &'static str,
        #[source]
        source: rusqlite::Error,
    },
}

impl StoreError {
    /// `source`, from doing `doing` to the database at `path`: a file that is no database, or a
    /// damaged one, is said to be so.
    fn sqlite(path: &Path, doing: &'static str, source: rusqlite::Error) -> Self {
        use rusqlite::ErrorCode::{DatabaseCorrupt, NotADatabase};
        let path = path.to_owned();
        match source.sqlite_error_code() {
            Some(NotADatabase | DatabaseCorrupt) => Self::Damaged { path, source },
            _ => Self::Sqlite {
                path,
                doing,
                source,
            },
        }
    }
}

/// The open store of one data directory.
#[derive(Debug)]
pub struct Store {
    path: PathBuf,
    connection: Mutex<Connection>,
}

impl Store {
    /// Opens the store in `dir` (created if missing): `dir/mrdome.sqlite3`, made or migrated
    /// to this build's schema, in WAL mode with `synchronous=FULL`.
    ///
    /// # Errors
    /// A directory or file that cannot be made or opened, a file that is no SQLite database or
    /// a damaged one, a schema newer than this build's (the file is left as it was), or a
    /// migration that fails (rolled back).
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
            path: dir.to_owned(),
            source,
        })?;
        let path = dir.join(FILE_NAME);
        let mut connection = Connection::open(&path).map_err(|source| StoreError::Open {
            path: path.clone(),
            source,
        })?;
        let fail = |doing| {
            let path = &path;
            move |source| StoreError::sqlite(path, doing, source)
        };
        connection
            .busy_timeout(BUSY_TIMEOUT)
            .map_err(fail("set its busy timeout"))?;
        // Before anything is written: a newer build's file is refused as it is.
        let found = schema::version(&connection).map_err(fail("read its schema version"))?;
        schema::check(&path, found)?;
        let mode: String = connection
            .query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))
            .map_err(fail("put it in WAL mode"))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::JournalMode { path, mode });
        }
        connection
            .pragma_update(None, "synchronous", "FULL")
            .map_err(fail("set synchronous=FULL"))?;
        schema::migrate(&mut connection, &path)?;
        Ok(Self {
            path,
            connection: Mutex::new(connection),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `session`'s stored state, or `None` before its first edit.
    ///
    /// # Errors
    /// The database cannot be read, or holds a state that is not valid.
    pub fn load(&self, session: &str) -> Result<Option<Stored>, StoreError> {
        let row = self
            .connection()
            .query_row(
                "SELECT revision, state FROM sessions WHERE session = ?1",
                [session],
                |row| Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?)),
            )
            .optional()
            .map_err(|source| StoreError::sqlite(&self.path, "read a session's state", source))?;
        row.map(|(revision, text)| decode(session, revision, &text))
            .transpose()
    }

    /// Stores `state` as `session`'s next revision, in one transaction that also appends it to
    /// the session's edits; returns that revision. With `base`, only if the stored revision is
    /// still `base` (0: never edited).
    ///
    /// # Errors
    /// [`StoreError::Conflict`] when the stored revision is not `base`; the database cannot be
    /// written. Nothing is stored then.
    pub fn commit(
        &self,
        session: &str,
        base: Option<u64>,
        state: &SharedState,
    ) -> Result<u64, StoreError> {
        let text = state.to_json().map_err(StoreError::Encode)?;
        let path = &self.path;
        let fail = |doing| move |source| StoreError::sqlite(path, doing, source);
        let mut connection = self.connection();
        // Immediate: the write lock from the read of the revision on, so no other writer comes
        // between the check and the write.
        let transaction = connection
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(fail("begin an edit"))?;
        let current: Option<i64> = transaction
            .query_row(
                "SELECT revision FROM sessions WHERE session = ?1",
                [session],
                |row| row.get(0),
            )
            .optional()
            .map_err(fail("read a session's revision"))?;
        let current = match current {
            None => 0,
            Some(stored) => u64::try_from(stored).map_err(|_| StoreError::BadState {
                session: session.to_owned(),
                revision: stored,
                reason: "a negative revision".to_owned(),
            })?,
        };
        if base.is_some_and(|base| base != current) {
            return Err(StoreError::Conflict {
                session: session.to_owned(),
                current,
            });
        }
        // The schema holds revisions as SQLite's signed 64-bit integers.
        let next = current
            .checked_add(1)
            .and_then(|next| i64::try_from(next).ok())
            .ok_or_else(|| StoreError::BadState {
                session: session.to_owned(),
                revision: i64::MAX,
                reason: "no revision after it".to_owned(),
            })?;
        transaction
            .execute(
                "INSERT INTO sessions (session, revision, state) VALUES (?1, ?2, ?3)
                 ON CONFLICT (session) DO UPDATE
                 SET revision = excluded.revision, state = excluded.state",
                params![session, next, text],
            )
            .map_err(fail("write a session's state"))?;
        transaction
            .execute(
                "INSERT INTO edits (session, revision, state) VALUES (?1, ?2, ?3)",
                params![session, next, text],
            )
            .map_err(fail("append an edit"))?;
        transaction.commit().map_err(fail("commit an edit"))?;
        Ok(next.unsigned_abs())
    }

    /// `session`'s stored state as canonical JSON, the document a restart restores (`None`
    /// before its first edit): the same bytes for equal states.
    ///
    /// # Errors
    /// As [`Store::load`].
    pub fn export(&self, session: &str) -> Result<Option<String>, StoreError> {
        self.load(session)?
            .map(|stored| stored.state.to_json().map_err(StoreError::Encode))
            .transpose()
    }

    /// A poisoned lock only means a thread panicked while holding it; a transaction it left
    /// open was rolled back as it unwound.
    fn connection(&self) -> MutexGuard<'_, Connection> {
        self.connection
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

/// The state stored for `session` at `revision` as `text`, checked.
fn decode(session: &str, revision: i64, text: &str) -> Result<Stored, StoreError> {
    let bad = |reason: String| StoreError::BadState {
        session: session.to_owned(),
        revision,
        reason,
    };
    let state = SharedState::from_json(text).map_err(bad)?;
    let revision = u64::try_from(revision).map_err(|_| bad("a negative revision".to_owned()))?;
    Ok(Stored { revision, state })
}
