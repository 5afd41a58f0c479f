//! An operator's edits of a session's stage through the API (scene switch, phantoms, show,
//! whole-state import), kept in a store and restored; and reloads of the configuration, which
//! add, replace and retire worlds while their neighbours' users stay.

use std::collections::BTreeMap;

use super::*;
use crate::store::Show;
use crate::world::SceneChoice;
use mrdome_protocol::surfaces::{PhantomKind, TracedPlane, TracedSurface};

/// A room with one lamp and a table the virtual things stand on.
fn table_room() -> Scene {
    let json = r##"{
        "name": "table room",
        "lights": [{"kind": "spot", "id": "over-table", "position": [0.0, 2.5, 0.0],
                    "direction": [0.0, -1.0, 0.0], "color": [1.0, 1.0, 1.0],
                    "intensity": 5.0, "beam_degrees": 50}],
        "phantoms": [{"id": "table", "quad": {"center": [0.0, 0.75, 0.0], "size": [1.6, 1.0],
                      "subdivisions": 4}}]
    }"##;
    Scene::from_json_str(json, Path::new(".")).expect("a scene")
}

/// Each session may serve the lamp room (first) and the table room.
fn two_scenes() -> Scenes {
    let choices = vec![
        SceneChoice {
            name: "lamp-room".into(),
            scene: Arc::new(lamp_room()),
        },
        SceneChoice {
            name: "table-room".into(),
            scene: Arc::new(table_room()),
        },
    ];
    Scenes::Choices(BTreeMap::from([
        ("demo".to_owned(), choices.clone()),
        ("locked".to_owned(), choices),
    ]))
}

impl Dome {
    /// The dome serving [`two_scenes`], whose shared state the store in `dir` keeps.
    fn staged(dir: &Path) -> Self {
        let store = Store::open(dir).expect("the store opens");
        let config = config().validate().expect("valid config");
        let dome = Self::unserved_with_store(config, Some(Arc::new(store)));
        dome.state.serve(&two_scenes()).expect("serves");
        dome
    }

    /// What the store keeps of the demo session.
    fn stored_state(&self) -> crate::store::Stored {
        self.state
            .store()
            .expect("a store")
            .load("demo")
            .expect("reads")
            .expect("stored")
    }
}

#[tokio::test(start_paused = true)]
async fn an_operator_switches_the_scene_and_a_restart_keeps_it() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let (status, scene) = dome.operate("GET", "scene", "").await;
    assert_eq!(status, 200);
    assert_eq!(scene["scene"], "lamp-room");
    assert_eq!(
        scene["scenes"],
        serde_json::json!(["lamp-room", "table-room"])
    );
    let world = dome.world("demo");
    assert_eq!(world.stage().version, 0);

    // An unknown scene changes nothing.
    let answer = dome.operate("PUT", "scene", r#"{"scene":"nowhere"}"#).await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    assert!(
        answer.1["error"]["message"]
            .as_str()
            .unwrap_or("")
            .contains("table-room")
    );
    assert_eq!(world.stage().version, 0);

    let (status, switched) = dome
        .operate(
            "PUT",
            "scene",
            r#"{"scene":"table-room","base_revision":0}"#,
        )
        .await;
    assert_eq!(status, 200, "{switched}");
    assert_eq!(
        (switched["scene"].as_str(), switched["revision"].as_u64()),
        (Some("table-room"), Some(1))
    );
    let stage = world.stage();
    assert_eq!(
        (stage.scene_name.as_str(), stage.version),
        ("table-room", 1)
    );
    assert_eq!(
        stage.scene.phantoms.len(),
        1,
        "the table room's own phantom"
    );
    assert_eq!(world.lights.current(), table_room().light_specs);
    // The other session is as it was.
    assert_eq!(dome.world("locked").stage().scene_name, "lamp-room");

    // A second switch on the same base is stale.
    let answer = dome
        .operate("PUT", "scene", r#"{"scene":"lamp-room","base_revision":0}"#)
        .await;
    assert_eq!(api_error(&answer), (409, "conflict"));
    assert_eq!(answer.1["error"]["current_revision"], 1);

    let stored = dome.stored_state();
    assert_eq!(stored.state.scene.as_deref(), Some("table-room"));
    drop(dome);
    let again = Dome::staged(tmp.path());
    let world = again.world("demo");
    assert_eq!(world.stage().scene_name, "table-room");
    assert_eq!(world.lights.current(), table_room().light_specs);
    assert_eq!(world.revision(), 1);
}

#[tokio::test(start_paused = true)]
async fn phantoms_are_read_edited_and_removed_and_a_bad_one_changes_nothing() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    let (status, phantoms) = dome.operate("GET", "phantoms", "").await;
    assert_eq!(status, 200);
    assert_eq!(phantoms["phantoms"], serde_json::json!([]));

    let table = r#"{"phantom":{"id":"table","quad":{"center":[0,0.75,0],"size":[1.6,1]}}}"#;
    let (status, phantoms) = dome.operate("PUT", "phantoms/table", table).await;
    assert_eq!(status, 200, "{phantoms}");
    // Every default is spelled out.
    assert_eq!(phantoms["phantoms"][0]["quad"]["subdivisions"], 32);
    assert_eq!(
        phantoms["phantoms"][0]["albedo"],
        serde_json::json!([0.5, 0.5, 0.5])
    );
    assert_eq!(phantoms["revision"], 1);
    assert_eq!(world.scene().phantoms.len(), 1);
    let version = world.stage().version;

    // Invalid phantoms, a body for another id: refused, nothing changes.
    for (body, expected) in [
        (
            r#"{"phantom":{"id":"table","quad":{"center":[0,0.75,0],"size":[0,1]}}}"#,
            (422, "invalid"),
        ),
        (
            r#"{"phantom":{"id":"table","quad":{"center":[0,1e39,0],"size":[1,1]}}}"#,
            (422, "invalid"),
        ),
        (
            r#"{"phantom":{"id":"table","quad":{"center":[0,0,0],"size":[1,1],"subdivisions":0}}}"#,
            (422, "invalid"),
        ),
        (
            r#"{"phantom":{"id":"floor","quad":{"center":[0,0,0],"size":[1,1]}}}"#,
            (400, "bad_request"),
        ),
        (r#"{"phantom":{"id":"table"}}"#, (422, "invalid")),
        ("{", (400, "bad_request")),
    ] {
        let answer = dome.operate("PUT", "phantoms/table", body).await;
        assert_eq!(api_error(&answer), expected, "{body}");
    }
    assert_eq!(world.stage().version, version);
    assert_eq!(world.revision(), 1);

    let answer = dome.operate("DELETE", "phantoms/nope", "").await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    let (status, phantoms) = dome
        .operate("DELETE", "phantoms/table?base_revision=1", "")
        .await;
    assert_eq!(status, 200);
    assert_eq!(phantoms["phantoms"], serde_json::json!([]));
    assert!(world.scene().phantoms.is_empty());

    // The operator's phantoms (none) are what a restart restores, not the scene's.
    dome.operate("PUT", "scene", r#"{"scene":"table-room"}"#)
        .await;
    assert_eq!(
        world.scene().phantoms.len(),
        1,
        "a switch brings the scene's own"
    );
    dome.operate("DELETE", "phantoms/table", "").await;
    drop((dome, world));
    let again = Dome::staged(tmp.path());
    let world = again.world("demo");
    assert_eq!(world.stage().scene_name, "table-room");
    assert!(world.scene().phantoms.is_empty());
}

/// A traced outline message: the surface `id` with these screen points of `pose`, on the
/// plane through `point` with normal `normal`.
fn traced(id: &str, pose: Pose, points: Vec<[f64; 2]>, plane: TracedPlane) -> ClientMessage {
    ClientMessage::TraceSurface(TracedSurface {
        id: id.into(),
        kind: Some(PhantomKind::Table),
        pose,
        points,
        plane,
    })
}

fn table_plane() -> TracedPlane {
    TracedPlane {
        marker: None,
        point: Some([0.0, 0.75, 0.0]),
        normal: Some([0.0, 1.0, 0.0]),
    }
}

#[tokio::test(start_paused = true)]
async fn an_operator_traces_a_table_top_that_every_user_gets_and_a_restart_keeps() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    let (mut ann, _) = dome.join_as("ann", OPERATOR).await;
    let pose = Pose::look_at(
        [0.0, 2.5, 2.0],
        [0.0, 0.75, 0.0],
        Intrinsics::from_vertical_fov(640, 480, 60.0),
    )
    .expect("a pose");
    let on_screen = |points: &[[f64; 3]]| -> Vec<[f64; 2]> {
        points
            .iter()
            .map(|p| pose.project(*p).expect("in view"))
            .collect()
    };
    let corners = on_screen(&[
        [-0.8, 0.75, -0.5],
        [0.8, 0.75, -0.5],
        [0.8, 0.75, 0.5],
        [-0.8, 0.75, 0.5],
    ]);
    ann.send(&traced("table", pose, corners.clone(), table_plane()));
    let surface = match ann.message().await {
        ServerMessage::Surface { surface } => surface,
        other => panic!("expected the surface, got {other:?}"),
    };
    assert_eq!(
        (surface.id.as_str(), surface.kind),
        ("table", PhantomKind::Table)
    );
    assert!((surface.area - 1.6).abs() < 1e-4, "{}", surface.area);
    assert_eq!(surface.revision, world.revision());
    assert!(matches!(
        world.scene().phantoms[0].shape,
        mrdome_model::scene::PhantomShape::Polygon { .. }
    ));
    let version = world.stage().version;

    // Refused with the reason, and nothing changes.
    let high = Pose::look_at(
        [0.0, 10.0, 0.01],
        [0.0, 0.0, 0.0],
        Intrinsics::from_vertical_fov(640, 480, 60.0),
    )
    .expect("a pose");
    let wide: Vec<[f64; 2]> = [[-5.5, -5.5], [5.5, -5.5], [5.5, 5.5], [-5.5, 5.5]]
        .iter()
        .map(|&[x, z]| high.project([x, 0.0, z]).expect("in view"))
        .collect();
    let floor = TracedPlane {
        marker: None,
        point: Some([0.0, 0.0, 0.0]),
        normal: Some([0.0, 1.0, 0.0]),
    };
    let marker = TracedPlane {
        marker: Some(7),
        point: None,
        normal: None,
    };
    let bow_tie = vec![corners[0], corners[2], corners[1], corners[3]];
    for (message, want) in [
        (
            traced("t", pose, corners.clone(), marker),
            "marker 7 is unknown",
        ),
        (traced("t", pose, bow_tie, table_plane()), "crosses itself"),
        (traced("t", high, wide, floor), "square metres"),
        (
            traced(
                "t",
                pose,
                vec![[10.0, 10.0], [600.0, 10.0], [300.0, 200.0]],
                table_plane(),
            ),
            "too grazing",
        ),
    ] {
        ann.send(&message);
        let error = ann.error().await;
        assert_eq!(error.code, ErrorCode::BadMessage, "{want}");
        assert!(
            error.message.starts_with("the surface is not captured")
                && error.message.contains(want),
            "{want}: {}",
            error.message
        );
    }
    // A visitor captures nothing.
    let (mut bob, _) = dome.join("bob").await;
    bob.send(&traced("t", pose, corners, table_plane()));
    assert_eq!(bob.error().await.code, ErrorCode::Forbidden);
    assert_eq!(world.stage().version, version);
    assert_eq!(world.scene().phantoms.len(), 1);

    // The surface is the session's phantom after a restart.
    drop((ann, bob, dome, world));
    let again = Dome::staged(tmp.path());
    let world = again.world("demo");
    let spec = &again.world("demo").stage().phantom_specs()[0];
    assert_eq!(
        (spec.id.as_str(), spec.kind),
        ("table", Some(PhantomKind::Table))
    );
    assert!(spec.polygon.is_some());
    assert_eq!(world.scene().phantoms.len(), 1);
}

#[tokio::test(start_paused = true)]
async fn stopping_the_show_is_stored_and_starting_it_restarts_its_clock() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    assert_eq!(world.show().show, Show::Running);
    let (status, show) = dome.operate("PUT", "show", r#"{"show":"stopped"}"#).await;
    assert_eq!(status, 200);
    assert_eq!(
        (show["show"].as_str(), show["revision"].as_u64()),
        (Some("stopped"), Some(1))
    );
    assert_eq!(world.show().show, Show::Stopped);
    let answer = dome.operate("PUT", "show", r#"{"show":"paused"}"#).await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    let (_, sessions) = api(&dome, "GET", "/api/v1/sessions", Some(OPERATOR), "").await;
    assert_eq!(sessions[0]["show"], "stopped");

    drop((dome, world));
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    assert_eq!(
        world.show().show,
        Show::Stopped,
        "a restart keeps the show stopped"
    );
    dome.clock.advance(Duration::from_secs(90));
    let (status, show) = dome.operate("PUT", "show", r#"{"show":"running"}"#).await;
    assert_eq!((status, show["show"].as_str()), (200, Some("running")));
    assert_eq!(
        world.show().since,
        Some(dome.clock.now()),
        "the show runs from now"
    );
    let (_, show) = dome.operate("GET", "show", "").await;
    assert_eq!(show["revision"], 2);
}

#[tokio::test(start_paused = true)]
async fn a_moved_vehicle_is_stored_kept_by_a_scene_switch_and_out_of_bounds_refused() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    assert!(world.vehicle().is_at_start());
    let (status, vehicle) = dome
        .operate("PUT", "vehicle", r#"{"position":[1.5,0,-20]}"#)
        .await;
    assert_eq!(status, 200, "{vehicle}");
    assert_eq!(vehicle["revision"], 1);
    assert_eq!(vehicle["position"], serde_json::json!([1.5, 0.0, -20.0]));
    assert_eq!(world.vehicle().position, [1.5, 0.0, -20.0]);
    // Past 100 km, the wrong shape, past f32, an unknown field, not JSON, a stale revision:
    // refused, unchanged.
    for (body, refusal) in [
        (r#"{"position":[2e5,0,0]}"#, (422, "invalid")),
        (r#"{"position":[0,-1e6,0]}"#, (422, "invalid")),
        (r#"{"position":[0,0]}"#, (422, "invalid")),
        (r#"{"position":[0,0,1e39]}"#, (422, "invalid")),
        (r#"{"position":[0,0,0],"heading":90}"#, (422, "invalid")),
        (r#"{"position":"#, (400, "bad_request")),
        (
            r#"{"position":[0,0,0],"base_revision":0}"#,
            (409, "conflict"),
        ),
    ] {
        let answer = dome.operate("PUT", "vehicle", body).await;
        assert_eq!(api_error(&answer), refusal, "{body}");
    }
    assert_eq!(world.vehicle().position, [1.5, 0.0, -20.0]);
    // A switch of scene keeps it; the export carries it, and an import of a state without
    // one puts it back at its start.
    dome.operate("PUT", "scene", r#"{"scene":"table-room"}"#)
        .await;
    assert_eq!(world.vehicle().position, [1.5, 0.0, -20.0]);
    let (_, exported) = dome.operate("GET", "state", "").await;
    assert_eq!(
        exported["vehicle"],
        serde_json::json!({"position": [1.5, 0.0, -20.0]})
    );
    assert_eq!(
        stored_vehicle(&dome),
        [1.5, 0.0, -20.0],
        "the store keeps it"
    );

    drop((dome, world));
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    assert_eq!(
        world.vehicle().position,
        [1.5, 0.0, -20.0],
        "a restart keeps the vehicle where it was"
    );
    let (_, vehicle) = dome.operate("GET", "vehicle", "").await;
    assert_eq!(vehicle["revision"], 2);
    let (status, _) = dome
        .operate("PUT", "state", r#"{"scene":"lamp-room","lights":[]}"#)
        .await;
    assert_eq!(status, 200);
    assert!(world.vehicle().is_at_start());
    let (_, exported) = dome.operate("GET", "state", "").await;
    assert!(exported.get("vehicle").is_none(), "at its start, left out");
}

/// Where the store keeps the demo session's vehicle.
fn stored_vehicle(dome: &Dome) -> [f32; 3] {
    dome.stored_state().state.vehicle.position
}

#[tokio::test(start_paused = true)]
async fn an_export_imported_elsewhere_is_the_same_state() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    dome.operate("PUT", "scene", r#"{"scene":"table-room"}"#)
        .await;
    let spot = format!(r#"{{"light":{}}}"#, spot_json("spot", "2.5"));
    dome.operate("PUT", "lights/spot", &spot).await;
    let wide =
        r#"{"phantom":{"id":"table","quad":{"center":[0,0.7,0],"size":[2,1],"subdivisions":6}}}"#;
    dome.operate("PUT", "phantoms/table", wide).await;
    dome.operate("PUT", "show", r#"{"show":"stopped"}"#).await;
    let (status, exported) = dome.operate("GET", "state", "").await;
    assert_eq!(status, 200);
    assert_eq!(exported["revision"], 4);
    assert_eq!(exported["scene"], "table-room");
    assert_eq!(exported["show"], "stopped");
    assert_eq!(
        exported["phantoms"][0]["quad"]["size"],
        serde_json::json!([2.0, 1.0])
    );

    let elsewhere = tempfile::tempdir().expect("a temporary directory");
    let other = Dome::staged(elsewhere.path());
    let mut body = exported.clone();
    body.as_object_mut().expect("an object").remove("revision");
    // An unknown scene, a phantom past the limits: refused whole.
    for (field, bad) in [
        ("scene", serde_json::json!("nowhere")),
        (
            "phantoms",
            serde_json::json!([{"id": "p", "quad": {"center": [0, 0, 0], "size": [-1, 1]}}]),
        ),
    ] {
        let mut wrong = body.clone();
        wrong[field] = bad;
        let answer = other.operate("PUT", "state", &wrong.to_string()).await;
        assert_eq!(api_error(&answer), (422, "invalid"), "{field}");
    }
    assert_eq!(other.world("demo").revision(), 0);
    let (status, imported) = other.operate("PUT", "state", &body.to_string()).await;
    assert_eq!(status, 200, "{imported}");
    let (_, again) = other.operate("GET", "state", "").await;
    let strip = |mut v: serde_json::Value| {
        v.as_object_mut().expect("an object").remove("revision");
        v
    };
    assert_eq!(strip(again), strip(exported));
    assert!(matches!(
        other.world("demo").scene().phantoms[0].shape,
        mrdome_model::scene::PhantomShape::Quad {
            size: [2.0, 1.0],
            ..
        }
    ));
}

/// The sessions of [`config`] after a reload: `demo` with a new operator token, `locked`
/// gone, `annex` new.
fn reloaded_config() -> Config {
    let demo = SessionConfig {
        operator_token: Some("op2".into()),
        display_token: Some(DISPLAY.into()),
        capture_token: Some(CAPTURE.into()),
        ..SessionConfig::named("demo")
    };
    FileConfig {
        sessions: vec![demo, SessionConfig::named("annex")],
        ..config()
    }
    .validate()
    .expect("valid config")
}

async fn welcome_role(dome: &Dome, session: &str, token: Option<&str>) -> Result<Role, ErrorCode> {
    let mut client = dome.connect();
    let mut hello = Hello::new(session, "probe", KeyColor::new(0, 80, 255));
    hello.token = token.map(str::to_owned);
    client.send(&ClientMessage::Hello(hello));
    match client.message().await {
        ServerMessage::Welcome(welcome) => Ok(welcome.role.expect("a version-2 welcome")),
        ServerMessage::Error(error) => Err(error.code),
        other => panic!("expected a welcome or an error, got {other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn a_reload_adds_and_removes_sessions_and_rotates_tokens_without_dropping_users() {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, _) = dome.join("ann").await;
    let demo_id = dome.world("demo").id;
    let mut carl = dome.connect();
    let hello = Hello::new("locked", "carl", GREEN).with_token("s3cret");
    carl.send(&ClientMessage::Hello(hello));
    assert!(matches!(carl.message().await, ServerMessage::Welcome(_)));
    let locked = dome.world("locked");

    let reloaded = dome
        .state
        .reload(reloaded_config(), Scenes::from(Arc::new(lamp_room())))
        .await
        .expect("reloads");
    assert_eq!(reloaded.added, ["annex"]);
    assert_eq!(reloaded.removed, ["locked"]);
    assert_eq!(reloaded.kept, ["demo"]);
    assert!(reloaded.replaced.is_empty());

    // Carl's session is gone: he is told, and why.
    let error = carl.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::Removed, true));
    assert!(error.message.contains("reloaded"), "{}", error.message);
    assert_eq!(carl.closed().await.code, close::REMOVED);
    assert!(locked.is_retired());
    // Ann's world is the one she joined, and she is still served.
    assert_eq!(dome.world("demo").id, demo_id);
    ann.sync(7).await;
    ann.send_frame(1, pose());
    ann.frame().await;

    // The rotated token: the old one makes no operator, the new one does; everywhere.
    assert_eq!(
        welcome_role(&dome, "demo", Some(OPERATOR)).await,
        Ok(Role::Visitor)
    );
    assert_eq!(
        welcome_role(&dome, "demo", Some("op2")).await,
        Ok(Role::Operator)
    );
    assert_eq!(welcome_role(&dome, "annex", None).await, Ok(Role::Visitor));
    assert_eq!(
        welcome_role(&dome, "locked", Some("s3cret")).await,
        Err(ErrorCode::UnknownSession)
    );
    let answer = dome.operate("GET", "users", "").await;
    assert_eq!(api_error(&answer), (401, "unauthorized"));
    let (status, _) = api(&dome, "GET", "/api/v1/sessions/demo/users", Some("op2"), "").await;
    assert_eq!(status, 200);
}

#[tokio::test(start_paused = true)]
async fn a_reload_that_changes_a_scene_replaces_that_world_and_a_failed_one_changes_nothing() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let (ann, _) = dome.join("ann").await;
    let before = dome.world("demo");
    // An operator's edit the replacing world must restore.
    dome.operate("PUT", "show", r#"{"show":"stopped"}"#).await;

    // Each session must have a scene: a reload that lacks one changes nothing, not even the
    // tokens it would have rotated.
    let only_demo = Scenes::Each(BTreeMap::from([(
        "demo".to_owned(),
        Arc::new(table_room()),
    )]));
    let err = dome
        .state
        .reload(reloaded_config(), only_demo)
        .await
        .expect_err("annex has no scene");
    assert!(err.to_string().contains("annex"), "{err}");
    assert!(Arc::ptr_eq(&dome.world("demo"), &before));
    assert!(!before.is_retired());
    assert_eq!(before.config().operator_token.as_deref(), Some(OPERATOR));

    // The same scenes again keep the worlds; other scenes replace them, and remove users.
    let config = config().validate().expect("valid config");
    let same = dome
        .state
        .reload(config.clone(), two_scenes())
        .await
        .expect("reloads");
    assert_eq!(same.kept, ["demo", "locked"]);
    let changed = dome
        .state
        .reload(config, Scenes::from(Arc::new(table_room())))
        .await
        .expect("reloads");
    assert_eq!(changed.replaced, ["demo", "locked"]);
    let after = dome.world("demo");
    assert_ne!(after.id, before.id);
    assert!(before.is_retired());
    // The stored state's scene is not among the new ones: the first, with the stored show.
    assert_eq!(after.scene().name, "table room");
    assert_eq!(after.show().show, Show::Stopped);
    assert_eq!(after.revision(), 1);
    let mut ann = ann;
    assert_eq!(ann.error().await.code, ErrorCode::Removed);
    // The retired world takes no edit, and no user.
    let err = before
        .edit_state(None, None, dome.clock.now(), Ok)
        .await
        .expect_err("retired");
    assert!(matches!(err, crate::world::EditError::Retired), "{err}");
    let info = crate::world::UserInfo {
        name: "late".into(),
        session: "demo".into(),
        role: Role::Visitor,
        key_color: GREEN,
        key_params: Default::default(),
        pose: None,
        stats: Default::default(),
        removal: Arc::default(),
    };
    assert_eq!(
        before.join(99, info),
        Err(crate::world::JoinRefused::Retired)
    );
}

#[tokio::test(start_paused = true)]
async fn two_phantom_edits_at_once_both_land_and_a_flashlight_outlives_a_switch() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let table = r#"{"phantom":{"id":"table","quad":{"center":[0,0.75,0],"size":[1.6,1]}}}"#;
    let floor = r#"{"phantom":{"id":"floor","quad":{"center":[0,0,0],"size":[4,4]}}}"#;
    let (a, b) = tokio::join!(
        dome.operate("PUT", "phantoms/table", table),
        dome.operate("PUT", "phantoms/floor", floor)
    );
    assert_eq!((a.0, b.0), (200, 200));
    let (_, phantoms) = dome.operate("GET", "phantoms", "").await;
    let mut ids: Vec<&str> = phantoms["phantoms"]
        .as_array()
        .expect("a list")
        .iter()
        .filter_map(|p| p["id"].as_str())
        .collect();
    ids.sort_unstable();
    assert_eq!(ids, ["floor", "table"]);
    assert_eq!(phantoms["revision"], 2);

    // Ann's flashlight is hers: a switch of scene keeps it where it fits.
    let (mut ann, welcome) = dome.join("ann").await;
    let torch = flashlight_on(&mut ann, &welcome).await;
    let (status, _) = dome
        .operate("PUT", "scene", r#"{"scene":"table-room"}"#)
        .await;
    assert_eq!(status, 200);
    assert_eq!(
        light_ids(&dome.world("demo").lights.current()),
        ["over-table", torch.as_str()]
    );
}

#[test]
fn scenes_of_one_name_are_refused_even_through_the_top_level_scene() {
    let file = FileConfig {
        scene: "scenes/demo-dome.json".into(),
        sessions: vec![SessionConfig {
            scenes: vec!["other/demo-dome.json".into()],
            ..SessionConfig::named("demo")
        }],
        ..FileConfig::default()
    };
    let err = file.validate().expect_err("two scenes named demo-dome");
    assert!(err.to_string().contains("demo-dome"), "{err}");
}

#[tokio::test(start_paused = true)]
async fn an_edit_whose_caller_goes_away_lands_whole_in_the_world_and_the_store() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::staged(tmp.path());
    let world = dome.world("demo");
    let store = dome.state.store().cloned();
    // The caller gives up at once, as an HTTP client that hangs up mid-commit.
    let edit = world.edit_state(store, Some(0), dome.clock.now(), |now| {
        Ok(SharedState {
            show: Show::Stopped,
            ..now
        })
    });
    assert!(
        tokio::time::timeout(Duration::ZERO, edit).await.is_err(),
        "given up before its answer"
    );
    // The edit's own task goes on to commit it...
    let stored_revision = || {
        dome.state
            .store()
            .and_then(|s| s.load("demo").expect("reads"))
            .map_or(0, |s| s.revision)
    };
    for _ in 0..5_000 {
        if stored_revision() == 1 {
            break;
        }
        tokio::task::yield_now().await;
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(stored_revision(), 1, "the abandoned edit was committed");
    // ...and the world takes it before the guard is free: world and store agree.
    let exported = world.exported().await;
    assert_eq!((exported.revision, exported.state.show), (1, Show::Stopped));
    let stored = dome.stored_state();
    assert_eq!(stored.revision, 1);
    assert_eq!(stored.state, exported.state);
    let (status, _) = dome
        .operate("PUT", "show", r#"{"show":"running","base_revision":1}"#)
        .await;
    assert_eq!(status, 200, "the next edit is made on the store's revision");
}
