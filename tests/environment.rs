//! Live environment light: a capture client streams equirectangular HDR captures of the room,
//! and every viewer's next frames light the bunny and shadow the real table by them. A capture
//! that cannot be used (NaN texels, a Radiance file of another size than its header says, a
//! scene without environment light) is refused with the reason and changes nothing.

use std::sync::Arc;
use std::time::Duration;

use mrdome_model::scene::Scene;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{EnvironmentFormat, EnvironmentFrameHeader, ErrorCode, ServerMessage};
use mrdome_tests::{
    CAPTURE_TOKEN, SkipClock, join, join_as, next_event, rendered, repo_root, roles_config,
    start_server, start_server_on,
};

const W: u32 = 640;
const H: u32 = 480;
/// The real table and everything else in the room, as the viewer's camera sees it.
const GREY: u8 = 150;
const KEY: [u8; 3] = [0, 200, 60];
const BACKDROP: [u8; 3] = [0x3a, 0x3f, 0x4a];

/// The bunny on the table under Grace Cathedral, without colour transfer (which would pull the
/// bunny toward the grey video) and with live captures applied at once.
fn scene() -> Arc<Scene> {
    let mut scene = Scene::load(&repo_root().join("scenes/bunny-table.json")).expect("scene");
    scene.color_transfer.enabled = false;
    if let Some(env) = scene.environment.as_mut() {
        env.smoothing_half_life_s = 0.0;
    }
    Arc::new(scene)
}

/// Sends a capture and returns the server's answer.
async fn capture(client: &mut Client, message: Vec<u8>) -> ServerMessage {
    client.send_raw_binary(message).await.expect("send capture");
    match next_event(client).await {
        ServerEvent::Message(m) => m,
        other => panic!("expected an answer to the capture, got {other:?}"),
    }
}

fn uniform_capture(capture_time_us: u64, radiance: [f32; 3]) -> Vec<u8> {
    let (w, h) = (64, 32);
    EnvironmentFrameHeader::rgb32f_message(capture_time_us, w, h, &vec![radiance; (w * h) as usize])
}

fn pixel(rgba: &[u8], [x, y]: [f64; 2]) -> [u8; 3] {
    let i = (y as usize * W as usize + x as usize) * 4;
    [rgba[i], rgba[i + 1], rgba[i + 2]]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_client_relights_the_bunny_and_its_shadow_for_every_viewer() {
    mrdome_tests::skip_without_gpu!();
    let scene = scene();
    let pose = scene.default_pose(W, H);
    let bunny = pose
        .project(scene.world_bounds_centre(0).expect("the bunny"))
        .expect("the bunny is in view");
    // The server's clock is moved ahead where the test would otherwise wait for the capture
    // rate limit's bucket to refill.
    let clock = SkipClock::new();
    let server = start_server_on(roles_config(), Arc::clone(&scene), Arc::new(clock.clone())).await;
    let mut viewer = join(&server, "viewer", KEY).await;
    let mut camera = join_as(&server, "ladybug", KEY, CAPTURE_TOKEN).await;

    // The camera sees cloth where the bunny is and the grey table everywhere else: the bunny's
    // pixels are found over bare cloth first.
    let cloth: Vec<u8> = (0..W * H)
        .flat_map(|_| [KEY[0], KEY[1], KEY[2], 255])
        .collect();
    let bare = rendered(&mut viewer, 1, pose, (W, H), &cloth).await;
    let on_bunny: Vec<bool> = bare
        .chunks_exact(4)
        .map(|p| {
            p[..3]
                .iter()
                .zip(&BACKDROP)
                .any(|(a, b)| a.abs_diff(*b) > 2)
        })
        .collect();
    assert!(
        on_bunny.iter().filter(|b| **b).count() > 1000,
        "the bunny is drawn"
    );
    let video: Vec<u8> = on_bunny
        .iter()
        .flat_map(|&b| {
            if b {
                [KEY[0], KEY[1], KEY[2], 255]
            } else {
                [GREY, GREY, GREY, 255]
            }
        })
        .collect();

    // Grace Cathedral: warm white light on the bunny, a grey shadow on the table.
    let before = rendered(&mut viewer, 2, pose, (W, H), &video).await;
    let lit = pixel(&before, bunny);
    assert!(
        lit.iter().all(|&c| c > 40),
        "bunny under the probe: {lit:?}"
    );

    // The room goes red: only red light, from everywhere.
    let answer = capture(&mut camera, uniform_capture(5_000_000, [2.0, 0.0, 0.0])).await;
    let ServerMessage::Environment {
        capture_time_us,
        order,
        coefficients,
    } = answer
    else {
        panic!("expected the environment answer, got {answer:?}");
    };
    assert_eq!(
        (capture_time_us, order, coefficients.len()),
        (5_000_000, 2, 9)
    );
    // Constant radiance L: L00 = 2 sqrt(pi) L, every other coefficient 0 (up to the
    // quadrature error of a 64x32 map, 1e-3 of L00).
    let l00 = 2.0 * std::f32::consts::PI.sqrt() * 2.0;
    assert!(
        (coefficients[0][0] - l00).abs() < 1e-3 * l00,
        "{:?}",
        coefficients[0]
    );
    assert!(
        coefficients
            .iter()
            .skip(1)
            .flatten()
            .all(|c| c.abs() < 1e-3 * l00),
        "{coefficients:?}"
    );

    let after = rendered(&mut viewer, 3, pose, (W, H), &video).await;
    let [r, g, b] = pixel(&after, bunny);
    assert!(
        r > 40 && g == 0 && b == 0,
        "bunny under red light: {:?}",
        [r, g, b]
    );
    // The table keeps its green and blue (there is no such light to shadow) and loses red
    // under the bunny.
    let mut shadowed = 0;
    for p in after.chunks_exact(4) {
        let video_like = p[1] == GREY && p[2] == GREY;
        if video_like && p[0] < GREY - 10 {
            shadowed += 1;
        }
    }
    assert!(
        shadowed > 200,
        "{shadowed} table pixels in a red-only shadow"
    );
    let before_shadowed = before
        .chunks_exact(4)
        .filter(|p| p[0] < GREY - 10 && p[1] < GREY - 10 && p[2] < GREY - 10 && p[0] > 0)
        .count();
    assert!(
        before_shadowed > 200,
        "{before_shadowed} pixels in the probe's grey shadow"
    );

    // A capture with a NaN texel is refused and the light stays red.
    let mut texels = vec![[1.0f32, 1.0, 1.0]; 64 * 32];
    texels[100][1] = f32::NAN;
    let refused = capture(
        &mut camera,
        EnvironmentFrameHeader::rgb32f_message(6_000_000, 64, 32, &texels),
    )
    .await;
    let ServerMessage::Error(error) = refused else {
        panic!("expected a refusal, got {refused:?}");
    };
    assert_eq!(error.code, ErrorCode::UndecodableImage);
    assert!(!error.fatal);
    assert!(error.message.contains("NaN"), "{}", error.message);
    let still = rendered(&mut viewer, 4, pose, (W, H), &video).await;
    assert_eq!(pixel(&still, bunny), [r, g, b]);

    // A Radiance file whose size is not the header's is refused before it is decoded.
    let hdr = std::fs::read(repo_root().join("../shared/data/probes/grace.hdr")).expect("probe");
    let wrong = EnvironmentFrameHeader {
        capture_time_us: 7_000_000,
        format: EnvironmentFormat::Radiance,
        width: 64,
        height: 32,
        payload_len: hdr.len() as u32,
    }
    .encode_message(&hdr);
    let refused = capture(&mut camera, wrong).await;
    assert!(
        matches!(&refused, ServerMessage::Error(e) if e.code == ErrorCode::UndecodableImage && e.message.contains("header said 64x32")),
        "{refused:?}"
    );

    // The real probe file, streamed live, brings the original light back.
    let (pw, ph) = {
        let map = mrdome_model::sh::EnvironmentMap::from_hdr_bytes(&hdr).expect("probe");
        (map.width(), map.height())
    };
    let probe = EnvironmentFrameHeader {
        capture_time_us: 8_000_000,
        format: EnvironmentFormat::Radiance,
        width: pw,
        height: ph,
        payload_len: hdr.len() as u32,
    }
    .encode_message(&hdr);
    // Captures come at most 10 a second (3 at once): the bucket refills in 0.3 s.
    clock.skip(Duration::from_millis(400));
    let answer = capture(&mut camera, probe).await;
    assert!(
        matches!(answer, ServerMessage::Environment { .. }),
        "{answer:?}"
    );
    let back = rendered(&mut viewer, 5, pose, (W, H), &video).await;
    let restored = pixel(&back, bunny);
    assert!(
        restored.iter().zip(&lit).all(|(a, b)| a.abs_diff(*b) <= 1),
        "{restored:?} against {lit:?}"
    );

    // A burst past the rate is answered, not silently lost.
    clock.skip(Duration::from_millis(400));
    for i in 0..6 {
        let message = uniform_capture(9_000_000 + i, [1.0; 3]);
        camera.send_raw_binary(message).await.expect("send capture");
    }
    let (mut taken, mut dropped) = (0, 0);
    for _ in 0..6 {
        match next_event(&mut camera).await {
            ServerEvent::Message(ServerMessage::Environment { .. }) => taken += 1,
            ServerEvent::Message(ServerMessage::Error(e)) if e.code == ErrorCode::RateLimited => {
                dropped += 1
            }
            other => panic!("expected an answer to the burst, got {other:?}"),
        }
    }
    assert!(
        taken >= 3 && dropped >= 1,
        "{taken} taken, {dropped} dropped"
    );

    // `mrdome capture` streams a turning probe the same way (in a session of its own, with a
    // bucket of its own).
    mrdome::capture::run(&capture_args(&server, 0.5))
        .await
        .expect("the capture tool streams");
}

fn capture_args(
    server: &mrdome_server::server::RunningServer,
    seconds: f64,
) -> mrdome::capture::CaptureArgs {
    mrdome::capture::CaptureArgs {
        url: server.ws_url(),
        session: "demo".into(),
        token: Some(CAPTURE_TOKEN.into()),
        probe: repo_root().join("../shared/data/probes/grace.hdr"),
        rate: 8.0,
        seconds,
        turn: 90.0,
        gain: 1.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scene_without_environment_light_refuses_captures() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(roles_config()).await;
    let mut camera = join_as(&server, "ladybug", KEY, CAPTURE_TOKEN).await;
    let refused = capture(&mut camera, uniform_capture(1, [1.0, 1.0, 1.0])).await;
    let ServerMessage::Error(error) = refused else {
        panic!("expected a refusal, got {refused:?}");
    };
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(
        error.message.contains("no environment light"),
        "{}",
        error.message
    );
    // A malformed header gets the frame codes.
    let mut bad = uniform_capture(1, [1.0; 3]);
    bad.truncate(bad.len() - 4);
    let refused = capture(&mut camera, bad).await;
    assert!(
        matches!(&refused, ServerMessage::Error(e) if e.code == ErrorCode::PayloadMismatch),
        "{refused:?}"
    );
    let failed = mrdome::capture::run(&capture_args(&server, 0.2))
        .await
        .expect_err("the capture tool reports the refusal");
    assert!(
        failed.to_string().contains("no environment light"),
        "{failed}"
    );
}
