//! The store against real files in temporary directories: migrations, reopening, revisions,
//! conflicts, newer and damaged files, canonical export.

use std::path::Path;

use mrdome_protocol::LightSpec;
use rusqlite::Connection;

use mrdome_model::scene::PhantomSpec;

use super::{FILE_NAME, SharedState, Show, Store, StoreError, Stored, Vehicle, schema};

fn light(json: &str) -> LightSpec {
    serde_json::from_str(json).expect("a light")
}

fn lamp(intensity: f32) -> LightSpec {
    LightSpec::Point {
        id: "lamp".into(),
        position: [0.0, 2.0, 0.0],
        color: [1.0, 0.9, 0.8],
        intensity,
        radius: Some(6.0),
        shadows: true,
        real: false,
    }
}

fn state(lights: Vec<LightSpec>) -> SharedState {
    SharedState {
        lights,
        ..SharedState::default()
    }
}

fn edits(store: &Store, session: &str) -> Vec<(i64, String)> {
    let connection = store.connection();
    let mut query = connection
        .prepare("SELECT revision, state FROM edits WHERE session = ?1 ORDER BY revision")
        .expect("prepares");
    query
        .query_map([session], |row| Ok((row.get(0)?, row.get(1)?)))
        .expect("queries")
        .collect::<Result<_, _>>()
        .expect("rows")
}

/// The version a raw connection reads from the store's file.
fn user_version(dir: &Path) -> i64 {
    let connection = Connection::open(dir.join(FILE_NAME)).expect("opens");
    schema::version(&connection).expect("reads")
}

#[test]
fn a_new_directory_gets_the_newest_schema_in_wal_mode() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dir = tmp.path().join("data/nested");
    let store = Store::open(&dir).expect("opens");
    assert_eq!(store.path(), dir.join(FILE_NAME));
    assert_eq!(user_version(&dir), schema::latest());
    let connection = store.connection();
    let mode: String = connection
        .query_row("PRAGMA journal_mode", [], |row| row.get(0))
        .expect("reads");
    assert_eq!(mode, "wal");
    // 2 is FULL.
    let synchronous: i64 = connection
        .query_row("PRAGMA synchronous", [], |row| row.get(0))
        .expect("reads");
    assert_eq!(synchronous, 2);
    drop(connection);
    assert_eq!(store.load("demo").expect("reads"), None);
    assert_eq!(store.export("demo").expect("reads"), None);
    // Opening it again migrates nothing.
    drop(store);
    Store::open(&dir).expect("reopens");
    assert_eq!(user_version(&dir), schema::latest());
}

#[test]
fn a_reopened_store_has_every_sessions_state() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let spot = light(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    );
    let north = state(vec![lamp(2.0), spot]);
    let south = state(Vec::new());
    {
        let store = Store::open(tmp.path()).expect("opens");
        store
            .commit("north", None, &state(vec![lamp(1.0)]))
            .expect("commits");
        store.commit("north", Some(1), &north).expect("commits");
        store.commit("south", Some(0), &south).expect("commits");
    }
    let store = Store::open(tmp.path()).expect("reopens");
    let loaded = |session| store.load(session).expect("reads");
    assert_eq!(
        loaded("north"),
        Some(Stored {
            revision: 2,
            state: north
        })
    );
    assert_eq!(
        loaded("south"),
        Some(Stored {
            revision: 1,
            state: south
        })
    );
    assert_eq!(loaded("east"), None);
}

#[test]
fn each_commit_is_the_next_revision_and_is_appended_to_the_edits() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let store = Store::open(tmp.path()).expect("opens");
    for (i, intensity) in [1.0, 2.0, 3.0].into_iter().enumerate() {
        let revision = store
            .commit("demo", Some(i as u64), &state(vec![lamp(intensity)]))
            .expect("commits");
        assert_eq!(revision, i as u64 + 1);
    }
    // Without a base revision, on top of whatever is there.
    assert_eq!(store.commit("demo", None, &state(Vec::new())).ok(), Some(4));
    let edits = edits(&store, "demo");
    assert_eq!(edits.iter().map(|e| e.0).collect::<Vec<_>>(), [1, 2, 3, 4]);
    let second = SharedState::from_json(&edits[1].1).expect("a state");
    assert_eq!(second, state(vec![lamp(2.0)]));
    assert_eq!(edits[3].1, r#"{"lights":[]}"#);
    assert_eq!(
        store.load("demo").expect("reads").map(|s| s.revision),
        Some(4)
    );
}

#[test]
fn an_edit_on_a_stale_revision_is_a_conflict_and_stores_nothing() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let store = Store::open(tmp.path()).expect("opens");
    store
        .commit("demo", Some(0), &state(vec![lamp(1.0)]))
        .expect("commits");
    let err = store
        .commit("demo", Some(0), &state(vec![lamp(9.0)]))
        .expect_err("built on revision 0, but it is at 1");
    assert!(
        matches!(&err, StoreError::Conflict { session, current: 1 } if session == "demo"),
        "{err:?}"
    );
    assert!(err.to_string().contains("revision 1"), "{err}");
    let err = store
        .commit("demo", Some(2), &state(vec![lamp(9.0)]))
        .expect_err("ahead of the store");
    assert!(
        matches!(err, StoreError::Conflict { current: 1, .. }),
        "{err:?}"
    );
    assert_eq!(
        store.load("demo").expect("reads"),
        Some(Stored {
            revision: 1,
            state: state(vec![lamp(1.0)])
        })
    );
    assert_eq!(edits(&store, "demo").len(), 1);
    // Another session's revisions are its own.
    assert_eq!(
        store.commit("other", Some(0), &state(Vec::new())).ok(),
        Some(1)
    );
}

#[test]
fn a_store_from_a_newer_build_is_refused_and_left_as_it_is() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    {
        let store = Store::open(tmp.path()).expect("opens");
        store
            .commit("demo", None, &state(vec![lamp(1.0)]))
            .expect("commits");
    }
    let newer = schema::latest() + 4;
    {
        let connection = Connection::open(tmp.path().join(FILE_NAME)).expect("opens");
        connection
            .pragma_update(None, "user_version", newer)
            .expect("sets the version");
    }
    let file = tmp.path().join(FILE_NAME);
    let before = std::fs::read(&file).expect("reads");
    let err = Store::open(tmp.path()).expect_err("too new");
    assert!(
        matches!(err, StoreError::TooNew { found, known, .. } if found == newer && known == schema::latest()),
        "{err:?}"
    );
    let message = err.to_string();
    for needle in [
        format!("schema version {newer}"),
        format!("version {}", schema::latest()),
        "newer mrdome".to_owned(),
        file.display().to_string(),
    ] {
        assert!(message.contains(&needle), "{message:?} lacks {needle:?}");
    }
    assert_eq!(std::fs::read(&file).expect("reads"), before, "unchanged");
    assert_eq!(user_version(tmp.path()), newer);
}

#[test]
fn equal_states_export_the_same_bytes_and_restore_to_the_same_state() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let store = Store::open(tmp.path()).expect("opens");
    // The same lights, written differently: field order, spacing, integers, a default, and a
    // negative zero.
    let a = state(vec![
        light(
            r#"{"kind":"spot","id":"s","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
        ),
        light(
            r#"{"id":"d","kind":"directional","direction":[-0.0,-1,0],"color":[1,1,1],"intensity":2}"#,
        ),
    ]);
    let b = state(vec![
        light(
            r#"{ "beam_degrees": 40.0, "softness": 0.2, "intensity": 3.0, "color": [1.0, 1.0, 1.0],
                   "direction": [0.0, -1.0, 0.0], "position": [0.0, 2.0, 1.0], "id": "s", "kind": "spot" }"#,
        ),
        light(
            r#"{"kind":"directional","id":"d","direction":[0.0,-1.0,0.0],"color":[1,1,1],"intensity":2.0,"shadows":false}"#,
        ),
    ]);
    assert_eq!(a, b, "equal states");
    store.commit("north", None, &a).expect("commits");
    store.commit("south", None, &b).expect("commits");
    let north = store.export("north").expect("reads").expect("stored");
    let south = store.export("south").expect("reads").expect("stored");
    assert_eq!(north, south);
    assert!(!north.contains("-0"), "{north}");
    assert_eq!(SharedState::from_json(&north).expect("parses"), a);
    // After a reopen, the same bytes still.
    drop(store);
    let store = Store::open(tmp.path()).expect("reopens");
    assert_eq!(store.export("north").expect("reads"), Some(north));
    // A different state is different bytes.
    store
        .commit("south", None, &state(vec![lamp(1.0)]))
        .expect("commits");
    assert_ne!(store.export("south").expect("reads"), Some(south));
}

#[test]
fn a_damaged_or_foreign_file_is_a_clear_error() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let file = tmp.path().join(FILE_NAME);
    std::fs::write(
        &file,
        b"not a database at all, just text that goes on ".repeat(200),
    )
    .expect("writes");
    let err = Store::open(tmp.path()).expect_err("not a database");
    assert!(matches!(err, StoreError::Damaged { .. }), "{err:?}");
    let message = err.to_string();
    assert!(message.contains(&file.display().to_string()), "{message}");
    assert!(message.contains("move it aside"), "{message}");

    // A database cut short after its header.
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let file = tmp.path().join(FILE_NAME);
    {
        let store = Store::open(tmp.path()).expect("opens");
        store
            .commit("demo", None, &state(vec![lamp(1.0)]))
            .expect("commits");
    }
    let bytes = std::fs::read(&file).expect("reads");
    std::fs::write(&file, &bytes[..bytes.len().min(200)]).expect("writes");
    let opened = Store::open(tmp.path()).and_then(|store| store.load("demo"));
    let err = opened.expect_err("cut short");
    assert!(matches!(err, StoreError::Damaged { .. }), "{err:?}");

    // A data directory that is a file.
    let err = Store::open(&file.join("below")).expect_err("a file, not a directory");
    assert!(matches!(err, StoreError::CreateDir { .. }), "{err:?}");
}

#[test]
fn a_stored_state_that_is_not_valid_names_its_session_and_revision() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let store = Store::open(tmp.path()).expect("opens");
    store
        .commit("demo", None, &state(vec![lamp(1.0)]))
        .expect("commits");
    let set = |text: &str| {
        store
            .connection()
            .execute("UPDATE sessions SET state = ?1", [text])
            .expect("updates");
    };
    for (text, reason) in [
        ("{\"lights\": [", "EOF"),
        (r#"{"lights":[],"extra":1}"#, "unknown field"),
        (
            r#"{"lights":[{"kind":"point","id":"a","position":[0,0,0],"color":[1,1,1],"intensity":-1}]}"#,
            "intensity",
        ),
        (
            r#"{"lights":[{"kind":"point","id":"a","position":[0,0,0],"color":[1,1,1],"intensity":1},
                          {"kind":"point","id":"a","position":[0,1,0],"color":[1,1,1],"intensity":1}]}"#,
            "two lights",
        ),
    ] {
        set(text);
        let err = store.load("demo").expect_err("not valid");
        let message = err.to_string();
        assert!(
            matches!(err, StoreError::BadState { revision: 1, .. }),
            "{err:?}"
        );
        assert!(
            message.contains("\"demo\"") && message.contains(reason),
            "{message}"
        );
    }
}

#[test]
fn a_version_1_store_is_migrated_and_reads_its_lights_alone() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let path = tmp.path().join(FILE_NAME);
    {
        // What a build of schema version 1 left: its tables and a lights-only document.
        let connection = Connection::open(&path).expect("opens");
        connection
            .execute_batch(
                "CREATE TABLE sessions (session TEXT PRIMARY KEY NOT NULL,
                     revision INTEGER NOT NULL CHECK (revision >= 1), state TEXT NOT NULL) STRICT;
                 CREATE TABLE edits (session TEXT NOT NULL,
                     revision INTEGER NOT NULL CHECK (revision >= 1), state TEXT NOT NULL,
                     PRIMARY KEY (session, revision)) STRICT;
                 INSERT INTO sessions VALUES ('demo', 3, '{\"lights\":[]}');
                 PRAGMA user_version = 1;",
            )
            .expect("a version-1 database");
    }
    let store = Store::open(tmp.path()).expect("migrates");
    assert_eq!(user_version(tmp.path()), schema::latest());
    let loaded = store.load("demo").expect("reads").expect("stored");
    assert_eq!((loaded.revision, loaded.state), (3, state(Vec::new())));
}

#[test]
fn a_whole_state_round_trips_and_defaults_are_left_out() {
    let phantom: PhantomSpec = serde_json::from_str(
        r#"{"id":"table","quad":{"center":[-0.0,0.75,0],"size":[1.6,1],"subdivisions":8}}"#,
    )
    .expect("a phantom");
    let whole = SharedState {
        scene: Some("bunny-table".into()),
        lights: vec![lamp(1.5)],
        phantoms: Some(vec![phantom]),
        show: Show::Stopped,
        vehicle: Vehicle {
            position: [-0.0, 2.5, -40.0],
        },
    };
    let json = whole.to_json().expect("writes");
    assert!(
        json.starts_with(r#"{"scene":"bunny-table","lights":"#),
        "{json}"
    );
    assert!(
        json.contains(r#""center":[0.0,0.75,0.0]"#),
        "no negative zero: {json}"
    );
    assert!(
        json.ends_with(r#""show":"stopped","vehicle":{"position":[0.0,2.5,-40.0]}}"#),
        "{json}"
    );
    assert_eq!(SharedState::from_json(&json).expect("reads"), whole);
    assert_eq!(
        SharedState::from_json(&json)
            .expect("reads")
            .to_json()
            .expect("writes"),
        json
    );
    // At their defaults the new fields are left out: a version-1 document, byte for byte.
    assert_eq!(
        state(Vec::new()).to_json().expect("writes"),
        r#"{"lights":[]}"#
    );
    let err = SharedState::from_json(r#"{"lights":[],"show":"paused"}"#).expect_err("no such show");
    assert!(err.contains("paused"), "{err}");
    let err = SharedState::from_json(r#"{"lights":[],"vehicle":{"position":[0,3e5,0]}}"#)
        .expect_err("too far");
    assert!(err.contains("300000"), "{err}");
}
