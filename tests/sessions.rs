//! Dome sessions are worlds apart: two sessions with different scenes on one server and one
//! device, two people in each, give every user the very pixels they get with their session
//! served alone; a light added in one session changes nothing in the other.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use mrdome_model::scene::Scene;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    ClientMessage, Hello, KeyColor, LightSpec, OutputFormat, Pose, ServerMessage,
};
use mrdome_server::clock::ManualClock;
use mrdome_server::config::{Config, FileConfig, SessionConfig};
use mrdome_server::world::Scenes;
use mrdome_tests::{next_event, rendered, repo_root, start_server_on};

const W: u32 = 160;
const H: u32 = 120;
const FRAMES: u64 = 4;
/// The frame after which each session's first user adds [`lamp`], where the run adds it.
const LAMP_AFTER: u64 = 1;
const ANN_KEY: [u8; 3] = [0, 200, 60];
const BOB_KEY: [u8; 3] = [210, 0, 190];
const PERSON: [u8; 3] = [150, 112, 92];
/// Every session's operator token; Ann is each session's operator.
const OPERATOR: &str = "op";

fn scene(file: &str) -> Arc<Scene> {
    Arc::new(Scene::load(&repo_root().join("scenes").join(file)).expect("scene loads"))
}

/// `north` serves the demo dome, `south` the bunny on its table.
fn scenes() -> BTreeMap<String, Arc<Scene>> {
    BTreeMap::from([
        ("north".to_owned(), scene("demo-dome.json")),
        ("south".to_owned(), scene("bunny-table.json")),
    ])
}

fn config(sessions: &[&str]) -> Config {
    FileConfig {
        sessions: sessions
            .iter()
            .map(|s| SessionConfig {
                operator_token: Some(OPERATOR.into()),
                ..SessionConfig::named(s)
            })
            .collect(),
        ..FileConfig::default()
    }
    .validate()
    .expect("valid config")
}

/// A bright white point light just in front of both scenes' meshes.
fn lamp() -> LightSpec {
    serde_json::from_str(
        r#"{"kind":"point","id":"lamp","position":[0.3,1.2,0.8],"color":[1,1,1],"intensity":6}"#,
    )
    .expect("a point light")
}

/// Cloth of `key` with a person standing left of the middle, clear of the meshes.
fn video(key: [u8; 3]) -> Vec<u8> {
    let mut rgba = Vec::with_capacity((W * H * 4) as usize);
    for y in 0..H {
        for x in 0..W {
            let person = (W / 10..W / 4).contains(&x) && y > H / 4;
            let [r, g, b] = if person { PERSON } else { key };
            rgba.extend_from_slice(&[r, g, b, 255]);
        }
    }
    rgba
}

struct Person {
    client: Client,
    pose: Pose,
    video: Vec<u8>,
}

async fn join(
    server: &mrdome_server::server::RunningServer,
    session: &str,
    name: &str,
    key: [u8; 3],
) -> Client {
    let [r, g, b] = key;
    let mut hello =
        Hello::new(session, name, KeyColor::new(r, g, b)).with_output(OutputFormat::Rgba8);
    if name == "ann" {
        hello = hello.with_token(OPERATOR);
    }
    Client::connect(&server.ws_url(), hello)
        .await
        .expect("join")
        .0
}

/// Serves `sessions` of [`scenes`] on one server, Ann (the operator) and Bob in each; every
/// frame in turn, session by session. Where `lamp_in` names a session, its Ann adds [`lamp`]
/// after frame [`LAMP_AFTER`]. Returns each session's frames, Ann's and Bob's in turn.
async fn run(sessions: &[&str], lamp_in: &[&str]) -> BTreeMap<String, Vec<Vec<u8>>> {
    let all = scenes();
    let each = sessions
        .iter()
        .map(|s| ((*s).to_owned(), Arc::clone(&all[*s])))
        .collect();
    let clock = Arc::new(ManualClock::new());
    let server = start_server_on(config(sessions), Scenes::Each(each), clock.clone()).await;
    let mut domes = Vec::new();
    for session in sessions {
        let scene = &all[*session];
        let ann_pose = scene.default_pose(W, H);
        let target = scene.bounds().centre().map(|v| v as f32);
        let bob_pose = Pose::look_at([0.9, 1.5, 2.2], target, ann_pose.intrinsics).expect("pose");
        let mut people = Vec::new();
        for (name, key, pose) in [("ann", ANN_KEY, ann_pose), ("bob", BOB_KEY, bob_pose)] {
            let client = join(&server, session, name, key).await;
            people.push(Person {
                client,
                pose,
                video: video(key),
            });
        }
        domes.push((*session, people));
    }
    let mut frames: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for sequence in 0..FRAMES {
        for (session, people) in &mut domes {
            for person in people.iter_mut() {
                // The same time passes between frames in every run.
                clock.advance(Duration::from_millis(40));
                let pixels = rendered(
                    &mut person.client,
                    sequence,
                    person.pose,
                    (W, H),
                    &person.video,
                )
                .await;
                frames
                    .entry((*session).to_owned())
                    .or_default()
                    .push(pixels);
            }
            if sequence == LAMP_AFTER && lamp_in.contains(session) {
                let ann = &mut people[0].client;
                ann.send(&ClientMessage::SetLight { light: lamp() })
                    .await
                    .expect("send");
                match next_event(ann).await {
                    ServerEvent::Message(ServerMessage::Lights { lights }) => {
                        assert!(lights.iter().any(|l| l.id() == "lamp"));
                    }
                    other => panic!("expected the lights, got {other:?}"),
                }
            }
        }
    }
    server.stop().await.expect("server stops");
    frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_sessions_on_one_device_match_each_served_alone_and_keep_their_lights() {
    mrdome_tests::skip_without_gpu!();
    let north_alone = run(&["north"], &["north"]).await;
    let south_alone = run(&["south"], &[]).await;
    let both = run(&["north", "south"], &["north"]).await;

    for (session, alone) in [("north", &north_alone), ("south", &south_alone)] {
        let (got, want) = (&both[session], &alone[session]);
        assert_eq!(got.len(), want.len());
        for (i, (got, want)) in got.iter().zip(want).enumerate() {
            let (frame, user) = (i / 2, ["ann", "bob"][i % 2]);
            assert!(
                got == want,
                "{session}, {user}'s frame {frame}: the pixels differ from the session served alone"
            );
        }
    }
    // The comparison can tell: the scenes differ, and the lamp changes north's frames (Ann's
    // frame after it against the one before, from the same pose and video).
    assert!(both["north"][0] != both["south"][0]);
    let at = |frame: u64| (frame * 2) as usize;
    assert!(
        both["north"][at(LAMP_AFTER + 1)] != both["north"][at(LAMP_AFTER)],
        "the lamp lights north"
    );
    // Had it leaked into south, south would light up the same way: the same lamp added there
    // changes south's frames.
    let south_lit = run(&["south"], &["south"]).await;
    assert!(
        south_lit["south"][at(LAMP_AFTER + 1)] != south_alone["south"][at(LAMP_AFTER + 1)],
        "the lamp would show in south"
    );
}
