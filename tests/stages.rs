//! An operator's stage edits on the GPU: a session switched to another scene, or given other
//! phantoms, draws every pixel as a server serving that scene alone does; a stopped show sends
//! each camera frame back as it came, and a restarted one draws the scene again; a moved
//! vehicle draws the surround's sphere as a scene with the sphere moved the other way does.

use std::collections::BTreeMap;
use std::sync::Arc;

use mrdome_model::scene::Scene;
use mrdome_protocol::client::Client;
use mrdome_protocol::{Hello, KeyColor, OutputFormat, Pose};
use mrdome_server::clock::ManualClock;
use mrdome_server::config::{Config, FileConfig, SessionConfig};
use mrdome_server::server::RunningServer;
use mrdome_server::store::{SharedState, Show, Vehicle};
use mrdome_server::world::{SceneChoice, Scenes};
use mrdome_tests::{rendered, repo_root, start_server_on};

const W: u32 = 160;
const H: u32 = 120;
const KEY: [u8; 3] = [0, 200, 60];

fn scene(file: &str) -> Arc<Scene> {
    Arc::new(Scene::load(&repo_root().join("scenes").join(file)).expect("scene loads"))
}

fn config() -> Config {
    FileConfig {
        sessions: vec![SessionConfig::named("north")],
        ..FileConfig::default()
    }
    .validate()
    .expect("valid config")
}

/// Cloth of the key colour with a person left of the middle.
fn video() -> Vec<u8> {
    let mut rgba = Vec::with_capacity((W * H * 4) as usize);
    for y in 0..H {
        for x in 0..W {
            let person = (W / 10..W / 4).contains(&x) && y > H / 4;
            let [r, g, b] = if person { [150, 112, 92] } else { KEY };
            rgba.extend_from_slice(&[r, g, b, 255]);
        }
    }
    rgba
}

async fn join(server: &RunningServer) -> Client {
    let [r, g, b] = KEY;
    let hello = Hello::new("north", "ann", KeyColor::new(r, g, b)).with_output(OutputFormat::Rgba8);
    Client::connect(&server.ws_url(), hello)
        .await
        .expect("join")
        .0
}

/// The first frame a session serving `scene` alone gives from `pose`.
async fn alone(scene: Arc<Scene>, pose: Pose) -> Vec<u8> {
    let server = start_server_on(config(), scene, Arc::new(ManualClock::new())).await;
    let mut ann = join(&server).await;
    let frame = rendered(&mut ann, 0, pose, (W, H), &video()).await;
    server.stop().await.expect("server stops");
    frame
}

/// Makes `next` of the session's state, as the operator API does (without a store).
async fn edit(
    server: &RunningServer,
    next: impl FnOnce(SharedState) -> SharedState + Send + 'static,
) {
    let world = server.state.world("north").expect("the session");
    world
        .edit_state(None, None, server.state.clock.now(), move |now| {
            Ok(next(now))
        })
        .await
        .expect("the edit is made");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_switched_scene_and_edited_phantoms_draw_as_served_alone_and_a_stopped_show_sends_the_video()
 {
    mrdome_tests::skip_without_gpu!();
    let (demo, bunny) = (scene("demo-dome.json"), scene("bunny-table.json"));
    let pose = bunny.default_pose(W, H);
    // The bunny's table scene as its file would be without the table: loaded, not edited.
    let path = repo_root().join("scenes/bunny-table.json");
    let mut file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("reads")).expect("JSON");
    file.as_object_mut().expect("an object").remove("phantoms");
    let bare = Scene::from_json_str(&file.to_string(), &repo_root().join("scenes"));
    let bare = Arc::new(bare.expect("the scene without its phantoms"));
    let want_bunny = alone(Arc::clone(&bunny), pose).await;
    let want_bare = alone(bare, pose).await;
    assert!(
        want_bunny != want_bare,
        "the table's phantom takes the bunny's shadow"
    );

    let choices = vec![
        SceneChoice {
            name: "demo-dome".into(),
            scene: demo,
        },
        SceneChoice {
            name: "bunny-table".into(),
            scene: Arc::clone(&bunny),
        },
    ];
    let scenes = Scenes::Choices(BTreeMap::from([("north".to_owned(), choices)]));
    let server = start_server_on(config(), scenes, Arc::new(ManualClock::new())).await;
    let mut ann = join(&server).await;
    let video = video();
    let before = rendered(&mut ann, 0, pose, (W, H), &video).await;
    assert!(before != want_bunny, "the demo dome is another scene");

    let lights = bunny.light_specs.clone();
    edit(&server, |now| SharedState {
        scene: Some("bunny-table".into()),
        lights,
        phantoms: None,
        ..now
    })
    .await;
    let switched = rendered(&mut ann, 1, pose, (W, H), &video).await;
    assert!(
        switched == want_bunny,
        "the switched scene differs from it served alone"
    );

    edit(&server, |now| SharedState {
        phantoms: Some(Vec::new()),
        ..now
    })
    .await;
    let edited = rendered(&mut ann, 2, pose, (W, H), &video).await;
    assert!(
        edited == want_bare,
        "without its phantom the scene differs from it served alone"
    );

    // Stopped, the camera frame comes back as it came; started again, the scene is drawn.
    for (sequence, show, want, what) in [
        (
            3,
            Show::Stopped,
            &video,
            "a stopped show sends the camera frame back as it came",
        ),
        (
            4,
            Show::Running,
            &want_bare,
            "a restarted show draws the scene again",
        ),
    ] {
        edit(&server, move |now| SharedState { show, ..now }).await;
        let frame = rendered(&mut ann, sequence, pose, (W, H), &video).await;
        assert!(frame == *want, "{what}");
    }
    server.stop().await.expect("server stops");
}

/// The cathedral scene with its surround on a sphere of 8 m about `centre`.
fn on_a_sphere(centre: [f64; 3]) -> Arc<Scene> {
    let path = repo_root().join("scenes/surround.json");
    let mut file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("reads")).expect("JSON");
    file["surround"]["radius_m"] = serde_json::json!(8.0);
    file["surround"]["centre"] = serde_json::json!(centre);
    let scene = Scene::from_json_str(&file.to_string(), &repo_root().join("scenes"));
    Arc::new(scene.expect("the cathedral on a sphere"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moved_vehicle_draws_the_surround_as_the_sphere_moved_the_other_way_does() {
    mrdome_tests::skip_without_gpu!();
    let scene = on_a_sphere([0.0, 1.0, 0.0]);
    let pose = scene.default_pose(W, H);
    // The vehicle 2 m to the right and 3 m ahead: the sphere is as far behind and to the left.
    let want = alone(on_a_sphere([-2.0, 1.0, 3.0]), pose).await;
    let server = start_server_on(config(), scene, Arc::new(ManualClock::new())).await;
    let mut ann = join(&server).await;
    let video = video();
    let start = rendered(&mut ann, 0, pose, (W, H), &video).await;
    assert!(start != want, "the sphere's surround shows parallax");
    let vehicle = Vehicle {
        position: [2.0, 0.0, -3.0],
    };
    edit(&server, move |now| SharedState { vehicle, ..now }).await;
    let moved = rendered(&mut ann, 1, pose, (W, H), &video).await;
    assert!(
        moved == want,
        "the moved vehicle differs from the sphere moved the other way"
    );
    edit(&server, |now| SharedState {
        vehicle: Vehicle::default(),
        ..now
    })
    .await;
    let back = rendered(&mut ann, 2, pose, (W, H), &video).await;
    assert!(
        back == start,
        "back at its start, the vehicle sees what it did"
    );
    server.stop().await.expect("server stops");
}
