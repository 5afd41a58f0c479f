//! The store's schema and its migrations. `PRAGMA user_version` counts the migrations a
//! database has had; opening it runs the ones it lacks, all in one transaction, and refuses a
//! database with more than this build knows.

use std::path::Path;

use rusqlite::{Connection, TransactionBehavior};

use super::StoreError;

/// Every migration, in order: migration n takes a database from version n - 1 to n. A change to
/// the tables, or to the state document's shape, is a new one at the end; these never change.
const MIGRATIONS: &[&str] = &[
    // 1: each session's latest state, and every edit that made one.
    "CREATE TABLE sessions (
         session TEXT PRIMARY KEY NOT NULL,
         revision INTEGER NOT NULL CHECK (revision >= 1),
         state TEXT NOT NULL
     ) STRICT;
     CREATE TABLE edits (
         session TEXT NOT NULL,
         revision INTEGER NOT NULL CHECK (revision >= 1),
         state TEXT NOT NULL,
         PRIMARY KEY (session, revision)
     ) STRICT;",
    // 2: the state document may name the scene, the phantoms and whether the show runs, which
    // a build of version 1 would refuse to read. The tables are as they were.
    "-- no change to the tables",
];

/// The schema version this build writes: the number of migrations it knows.
pub(super) fn latest() -> i64 {
    // A handful of migrations: the count fits.
    i64::try_from(MIGRATIONS.len()).unwrap_or(i64::MAX)
}

/// The schema version of the database `connection` has open (0: a new file).
pub(super) fn version(connection: &Connection) -> rusqlite::Result<i64> {
    connection.query_row("PRAGMA user_version", [], |row| row.get(0))
}

/// Whether this build can use a database of version `found`.
pub(super) fn check(path: &Path, found: i64) -> Result<(), StoreError> {
    let known = latest();
    if found > known {
        return Err(StoreError::TooNew {
            path: path.to_owned(),
            found,
            known,
        });
    }
    if found < 0 {
        return Err(StoreError::UnknownVersion {
            path: path.to_owned(),
            found,
        });
    }
    Ok(())
}

/// Runs the migrations the database lacks, in one transaction: all of them or none.
pub(super) fn migrate(connection: &mut Connection, path: &Path) -> Result<(), StoreError> {
    let fail = |doing| move |source| StoreError::sqlite(path, doing, source);
    let transaction = connection
        .transaction_with_behavior(TransactionBehavior::Immediate)
        .map_err(fail("begin its migration"))?;
    // Again inside the transaction: another process may have migrated it meanwhile.
    let found = version(&transaction).map_err(fail("read its schema version"))?;
    check(path, found)?;
    let done = usize::try_from(found).unwrap_or(usize::MAX);
    for (number, sql) in (1_i64..).zip(MIGRATIONS).skip(done) {
        transaction
            .execute_batch(sql)
            .map_err(fail("migrate its schema"))?;
        transaction
            .pragma_update(None, "user_version", number)
            .map_err(fail("record its schema version"))?;
        tracing::info!(path = %path.display(), version = number, "store schema migrated");
    }
    transaction.commit().map_err(fail("commit its migration"))
}
