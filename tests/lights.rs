//! Lights under users' control: one user's `set_light` and `remove_light` change the shared
//! scene, and both users' next frames show it; bad requests are refused with the reason and
//! change nothing. A user's flashlight and wand; a person standing between a virtual light and
//! a virtual box shadows it, and a flashlight pointed at a person brightens them.

use std::sync::Arc;

use mrdome_model::scene::Scene;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{ClientMessage, ErrorCode, Intrinsics, LightSpec, Pose, ServerMessage};
use mrdome_server::config::Config;
use mrdome_tests::{
    OPERATOR_TOKEN, join, join_as, next_event, rendered, repo_root, roles_config, start_server_with,
};

/// Ann's key colour (and, where the scene does not key, everyone's).
const KEY: [u8; 3] = [0, 200, 60];
/// Bob's, where the scene keys: a session's key colours must differ.
const BOB_KEY: [u8; 3] = [210, 0, 190];

const W: u32 = 320;
const H: u32 = 240;

/// A box on a floor, lit only by the point light "lamp" above it.
fn scene() -> Arc<Scene> {
    let json = r##"{
        "name": "lamp room",
        "backdrop_srgb": "#000000",
        "ambient": [0.0, 0.0, 0.0],
        "lights": [{"kind": "point", "id": "lamp", "position": [0.0, 2.0, 0.0],
                    "color": [1.0, 1.0, 1.0], "intensity": 2.0, "shadows": true}],
        "meshes": [
            {"id": "box", "obj": "cube.obj", "albedo": [0.8, 0.8, 0.8],
             "translation": [0.0, 0.25, 0.0], "scale": 0.5},
            {"id": "floor", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5],
             "translation": [0.0, -0.01, 0.0], "scale": [4.0, 0.02, 4.0]}
        ],
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    }"##;
    Arc::new(Scene::from_json_str(json, &repo_root().join("scenes")).expect("scene"))
}

fn pose(from: [f32; 3]) -> Pose {
    Pose::look_at(
        from,
        [0.0, 0.3, 0.0],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose")
}

/// The rendered colour at the box's top face (green channel), as `pose` sees it over a black
/// camera frame.
async fn box_top(client: &mut Client, sequence: u64, pose: Pose) -> u8 {
    box_top_over(client, sequence, pose, &vec![0u8; (W * H * 4) as usize]).await
}

/// [`box_top`] over the camera frame `video`.
async fn box_top_over(client: &mut Client, sequence: u64, pose: Pose, video: &[u8]) -> u8 {
    let frame = rendered(client, sequence, pose, (W, H), video).await;
    let [x, y] = pose.project([0.0, 0.5, 0.0]).expect("box top in view");
    frame[((y as u32 * W + x as u32) * 4 + 1) as usize]
}

async fn answer(client: &mut Client, message: ClientMessage) -> ServerMessage {
    client.send(&message).await.expect("send");
    match next_event(client).await {
        ServerEvent::Message(m) => m,
        other => panic!("expected an answer, got {other:?}"),
    }
}

fn lamp(position: [f32; 3], intensity: f32) -> LightSpec {
    LightSpec::Point {
        id: "lamp".into(),
        position,
        color: [1.0, 1.0, 1.0],
        intensity,
        radius: None,
        shadows: true,
        real: false,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_light_one_user_moves_moves_in_both_users_next_frames() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server_with(roles_config(), scene()).await;
    let (ann_pose, bob_pose) = (pose([0.0, 1.6, 2.0]), pose([1.8, 1.4, -1.0]));
    // Both are the session's operators: the lights are theirs to change.
    let mut ann = join_as(&server, "ann", KEY, OPERATOR_TOKEN).await;
    let mut bob = join_as(&server, "bob", KEY, OPERATOR_TOKEN).await;
    let ann_before = box_top(&mut ann, 1, ann_pose).await;
    let bob_before = box_top(&mut bob, 1, bob_pose).await;
    assert!(
        ann_before > 60 && bob_before > 60,
        "{ann_before} {bob_before}"
    );

    // Ann dims the lamp and moves it low to one side: the box top (facing up) darkens.
    let ServerMessage::Lights { lights } = answer(
        &mut ann,
        ClientMessage::SetLight {
            light: lamp([2.0, 0.6, 0.0], 0.5),
        },
    )
    .await
    else {
        panic!("expected the lights");
    };
    assert_eq!(lights, vec![lamp([2.0, 0.6, 0.0], 0.5)]);
    let ann_dim = box_top(&mut ann, 2, ann_pose).await;
    let bob_dim = box_top(&mut bob, 2, bob_pose).await;
    assert!(
        ann_dim + 30 < ann_before && bob_dim + 30 < bob_before,
        "{ann_dim} {bob_dim}"
    );

    // Bob removes it: nothing lights the box (no ambient).
    let removed = answer(&mut bob, ClientMessage::RemoveLight { id: "lamp".into() }).await;
    assert_eq!(removed, ServerMessage::Lights { lights: vec![] });
    assert_eq!(box_top(&mut ann, 3, ann_pose).await, 0);
    assert_eq!(box_top(&mut bob, 3, bob_pose).await, 0);

    // Refusals change nothing: an unknown id, a bad field.
    let refused = answer(&mut bob, ClientMessage::RemoveLight { id: "lamp".into() }).await;
    assert!(
        matches!(&refused, ServerMessage::Error(e) if e.code == ErrorCode::BadMessage && e.message.contains("\"lamp\"")),
        "{refused:?}"
    );
    let bad = r#"{"type":"set_light","light":{"kind":"spot","id":"torch","position":[0,1,0],"direction":[0,-1,0],"color":[1,1,1],"intensity":1,"beam_degrees":200}}"#;
    ann.send_raw_text(bad.into()).await.expect("send");
    let refused = match next_event(&mut ann).await {
        ServerEvent::Message(m) => m,
        other => panic!("{other:?}"),
    };
    assert!(
        matches!(&refused, ServerMessage::Error(e) if e.code == ErrorCode::BadMessage && e.message.contains("beam_degrees")),
        "{refused:?}"
    );

    // Ann adds a spot aimed at the box (a new light: the pipelines are rebuilt).
    let torch = LightSpec::Spot {
        id: "torch".into(),
        position: [0.0, 2.0, 0.0],
        direction: [0.0, -1.0, 0.0],
        color: [1.0, 1.0, 1.0],
        intensity: 2.0,
        beam_degrees: 40.0,
        softness: 0.2,
        radius: None,
        shadows: true,
        real: false,
    };
    answer(&mut ann, ClientMessage::SetLight { light: torch }).await;
    let ann_torch = box_top(&mut ann, 4, ann_pose).await;
    let bob_torch = box_top(&mut bob, 4, bob_pose).await;
    assert!(
        ann_torch.abs_diff(ann_before) <= 2 && bob_torch.abs_diff(bob_before) <= 2,
        "the spot straight above lights the top as the lamp did: {ann_torch} / {ann_before}, {bob_torch} / {bob_before}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flashlight_follows_its_user_and_the_wand_names_what_it_points_at() {
    mrdome_tests::skip_without_gpu!();
    let json = r##"{
        "name": "dark room",
        "backdrop_srgb": "#000000",
        "ambient": [0.0, 0.0, 0.0],
        "meshes": [
            {"id": "box", "name": "Box", "obj": "cube.obj", "albedo": [0.8, 0.8, 0.8],
             "translation": [0.0, 0.25, 0.0], "scale": 0.5, "info": "A box in the dark."},
            {"id": "floor", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5],
             "translation": [0.0, -0.01, 0.0], "scale": [4.0, 0.02, 4.0]}
        ],
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    }"##;
    let scene = Arc::new(Scene::from_json_str(json, &repo_root().join("scenes")).expect("scene"));
    let server = start_server_with(Config::default(), scene).await;
    let (ann_pose, bob_pose) = (pose([0.0, 1.6, 2.0]), pose([1.8, 1.4, -1.0]));
    let mut ann = join(&server, "ann", KEY).await;
    let mut bob = join(&server, "bob", KEY).await;
    assert_eq!(box_top(&mut ann, 1, ann_pose).await, 0, "a dark room");

    // Ann switches her flashlight on: it lights what she looks at, for Bob too.
    let on = ClientMessage::SetFlashlight(
        serde_json::from_str(r#"{"on":true,"intensity":4.0,"beam_degrees":40.0}"#).expect("json"),
    );
    let ServerMessage::Lights { lights } = answer(&mut ann, on).await else {
        panic!("expected the lights");
    };
    assert_eq!(lights.len(), 1);
    assert!(lights[0].id().starts_with("flashlight-"));
    let ann_lit = box_top(&mut ann, 2, ann_pose).await;
    let bob_lit = box_top(&mut bob, 2, bob_pose).await;
    assert!(ann_lit > 20 && bob_lit > 20, "{ann_lit} {bob_lit}");

    // The wand: straight ahead is the box, the sky above the floor's far edge is nothing.
    let ahead = answer(&mut ann, ClientMessage::Pick { pixel: None }).await;
    let ServerMessage::Picked { hit: Some(hit) } = ahead else {
        panic!("expected the box, got {ahead:?}");
    };
    assert_eq!((hit.id.as_str(), hit.name.as_str()), ("box", "Box"));
    assert_eq!(hit.info.as_deref(), Some("A box in the dark."));
    assert!(
        hit.distance_m > 1.5 && hit.distance_m < 2.5,
        "{}",
        hit.distance_m
    );
    let sky = answer(
        &mut ann,
        ClientMessage::Pick {
            pixel: Some([1.0, 1.0]),
        },
    )
    .await;
    assert_eq!(sky, ServerMessage::Picked { hit: None });
    // Bob has sent a frame, so his wand works too; one without a pose is refused.
    let bob_pick = answer(&mut bob, ClientMessage::Pick { pixel: None }).await;
    assert!(
        matches!(bob_pick, ServerMessage::Picked { hit: Some(_) }),
        "{bob_pick:?}"
    );
    let mut cara = join(&server, "cara", KEY).await;
    let refused = answer(&mut cara, ClientMessage::Pick { pixel: None }).await;
    assert!(
        matches!(&refused, ServerMessage::Error(e) if e.code == ErrorCode::BadMessage),
        "{refused:?}"
    );

    // Off, and the room is dark again for both.
    let off = ClientMessage::SetFlashlight(serde_json::from_str(r#"{"on":false}"#).expect("json"));
    assert_eq!(
        answer(&mut ann, off).await,
        ServerMessage::Lights { lights: vec![] }
    );
    assert_eq!(box_top(&mut ann, 3, ann_pose).await, 0);
    assert_eq!(box_top(&mut bob, 3, bob_pose).await, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_person_between_a_virtual_light_and_a_virtual_box_darkens_it() {
    mrdome_tests::skip_without_gpu!();
    // Keyed (people are imposters only where frames are keyed); the lamp is up and to the
    // side, so someone standing half-way along the line to the box's top hides it.
    let json = r##"{
        "name": "lamp and person",
        "backdrop_srgb": "#000000",
        "ambient": [0.0, 0.0, 0.0],
        "lights": [{"kind": "point", "id": "lamp", "position": [-1.5, 2.5, 0.0],
                    "color": [1.0, 1.0, 1.0], "intensity": 4.0, "shadows": true}],
        "meshes": [
            {"id": "box", "obj": "cube.obj", "albedo": [0.8, 0.8, 0.8],
             "translation": [0.0, 0.25, 0.0], "scale": 0.5},
            {"id": "floor", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5],
             "translation": [0.0, -0.01, 0.0], "scale": [4.0, 0.02, 4.0]}
        ],
        "shadows": {"people_hz": 0},
        "color_transfer": {"enabled": false}
    }"##;
    let scene = Arc::new(Scene::from_json_str(json, &repo_root().join("scenes")).expect("scene"));
    let server = start_server_with(roles_config(), scene).await;
    // Each camera sees the cloth in its own headset light's colour.
    let cloth = [0u8, 200, 60, 255].repeat((W * H) as usize);
    let bob_cloth = [BOB_KEY[0], BOB_KEY[1], BOB_KEY[2], 255].repeat((W * H) as usize);
    let ann_pose = pose([0.0, 1.6, 2.0]);
    let bob_aside = pose([2.0, 1.6, -2.0]);
    // Eyes at 1.6 m, half-way from the lamp to the box: the card reaches 1.75 m, the line
    // from the lamp to the box's top passes 1.5 m up there.
    let bob_between = pose([-0.75, 1.6, 0.0]);
    let mut ann = join_as(&server, "ann", KEY, OPERATOR_TOKEN).await;
    let mut bob = join(&server, "bob", BOB_KEY).await;
    box_top_over(&mut bob, 1, bob_aside, &bob_cloth).await;
    let lit = box_top_over(&mut ann, 1, ann_pose, &cloth).await;
    assert!(lit > 60, "the lamp lights the box's top: {lit}");

    box_top_over(&mut bob, 2, bob_between, &bob_cloth).await;
    let shadowed = box_top_over(&mut ann, 2, ann_pose, &cloth).await;
    assert!(
        shadowed < 5,
        "Bob between the lamp and the box shadows its top: {shadowed} (lit {lit})"
    );

    // Bob steps aside again: the light comes back.
    box_top_over(&mut bob, 3, bob_aside, &bob_cloth).await;
    let again = box_top_over(&mut ann, 3, ann_pose, &cloth).await;
    assert!(again.abs_diff(lit) <= 1, "{again} against {lit}");

    // The same lamp as a real light: Bob's shadow in it is in the video, none is drawn.
    let mut real = lamp([-1.5, 2.5, 0.0], 4.0);
    if let LightSpec::Point { real: r, .. } = &mut real {
        *r = true;
    }
    answer(&mut ann, ClientMessage::SetLight { light: real }).await;
    box_top_over(&mut bob, 4, bob_between, &bob_cloth).await;
    let real_light = box_top_over(&mut ann, 4, ann_pose, &cloth).await;
    assert!(real_light.abs_diff(lit) <= 1, "{real_light} against {lit}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flashlight_pointed_at_a_person_brightens_them_and_nothing_else() {
    mrdome_tests::skip_without_gpu!();
    // Keyed, in a room lit evenly (ambient 0.1): Bob's albedo is estimated under it.
    let json = r##"{
        "name": "a person by flashlight",
        "backdrop_srgb": "#000000",
        "ambient": [0.1, 0.1, 0.1],
        "meshes": [
            {"id": "floor", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5],
             "translation": [0.0, -0.01, 0.0], "scale": [4.0, 0.02, 4.0]}
        ],
        "color_transfer": {"enabled": false}
    }"##;
    let scene = Arc::new(Scene::from_json_str(json, &repo_root().join("scenes")).expect("scene"));
    let server = start_server_with(Config::default(), scene).await;
    let chest = [0.0, 1.2, 0.0];
    let look = |from: [f32; 3], at: [f32; 3]| {
        Pose::look_at(from, at, Intrinsics::from_vertical_fov(W, H, 60.0)).expect("pose")
    };
    let ann_pose = look([0.0, 1.5, 2.2], chest);
    let bob_pose = look([0.0, 1.6, 0.0], [0.0, 1.6, -2.0]);
    // Ann's camera sees only real things (a grey room, and Bob); Bob's sees his cloth.
    let grey = 90u8;
    let room = [grey, grey, grey, 255].repeat((W * H) as usize);
    let bob_cloth = [BOB_KEY[0], BOB_KEY[1], BOB_KEY[2], 255].repeat((W * H) as usize);
    let mut ann = join(&server, "ann", KEY).await;
    let mut bob = join(&server, "bob", BOB_KEY).await;
    let [x, y] = ann_pose.project([0.0, 1.2, 0.0]).expect("Bob in view");
    let at = |frame: &[u8], x: f64, y: f64| frame[((y as u32 * W + x as u32) * 4 + 1) as usize];
    let mut sequence = 0;
    let mut ann_frame = async |ann: &mut Client, bob: &mut Client| {
        sequence += 1;
        rendered(bob, sequence, bob_pose, (W, H), &bob_cloth).await;
        rendered(ann, sequence, ann_pose, (W, H), &room).await
    };
    let before = ann_frame(&mut ann, &mut bob).await;
    assert_eq!(
        at(&before, x, y),
        grey,
        "no virtual light: Bob as the video shows him"
    );

    // Ann points her flashlight at Bob: he is brighter, the room beside him is not.
    let on = ClientMessage::SetFlashlight(
        serde_json::from_str(r#"{"on":true,"intensity":3.0,"beam_degrees":30.0}"#).expect("json"),
    );
    assert!(matches!(
        answer(&mut ann, on).await,
        ServerMessage::Lights { .. }
    ));
    let lit = ann_frame(&mut ann, &mut bob).await;
    assert!(
        at(&lit, x, y) > grey + 20,
        "Bob in Ann's flashlight: {} (video {grey})",
        at(&lit, x, y)
    );
    assert_eq!(
        at(&lit, 2.0, 2.0),
        grey,
        "the real room beside Bob is not lit"
    );

    // Off: Bob is as the video shows him again.
    let off = ClientMessage::SetFlashlight(serde_json::from_str(r#"{"on":false}"#).expect("json"));
    answer(&mut ann, off).await;
    let after = ann_frame(&mut ann, &mut bob).await;
    assert_eq!(at(&after, x, y), grey);
}
