//! Colour transfer per user: a `set_color_transfer` from one user changes that user's frames,
//! is answered with the settings in force, refuses bad values without ending the session, and
//! leaves every other user's frames exactly as they were.

use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{ClientMessage, ColorTransferUpdate, ErrorCode, ServerMessage, Stage};
use mrdome_server::config::Config;
use mrdome_tests::{
    demo_scene, join, next_event, rendered, rendered_frame, start_server_with, unkeyed_demo_scene,
};

/// Every user's key colour here.
const KEY: [u8; 3] = [0, 200, 60];

const W: u32 = 320;
const H: u32 = 240;

/// A warm, textured room: the demo scene's grey bunny visibly takes on its colour.
fn room() -> Vec<u8> {
    (0..W * H)
        .flat_map(|i| {
            let (x, y) = (i % W, i / W);
            let grain = ((x * 7 + y * 13) % 17) as u8;
            [190 + grain, 110 + grain / 2, 50 + (y % 9) as u8, 255]
        })
        .collect()
}

async fn frame(client: &mut Client, sequence: u64, video: &[u8]) -> Vec<u8> {
    let pose = demo_scene().default_pose(W, H);
    rendered(client, sequence, pose, (W, H), video).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_users_knobs_change_their_frames_and_nobody_elses() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server_with(Config::default(), unkeyed_demo_scene()).await;
    let (mut ann, mut bob) = (
        join(&server, "ann", KEY).await,
        join(&server, "bob", KEY).await,
    );
    let video = room();

    let ann_before = frame(&mut ann, 1, &video).await;
    let bob_before = frame(&mut bob, 1, &video).await;
    assert!(
        ann_before == bob_before,
        "same scene, pose, video and settings"
    );
    let bunny = ann_before
        .chunks_exact(4)
        .zip(video.chunks_exact(4))
        .filter(|(a, v)| a != v)
        .count();
    assert!(bunny > 200, "the bunny is in view ({bunny} pixels)");

    // Ann turns the variance all the way to the room's and halves the mean's pull.
    let update = ColorTransferUpdate {
        variance_blend: Some(1.0),
        mean_blend: Some(0.5),
        ..Default::default()
    };
    ann.send(&ClientMessage::SetColorTransfer(update))
        .await
        .expect("send");
    match next_event(&mut ann).await {
        ServerEvent::Message(ServerMessage::ColorTransfer {
            color_transfer,
            reference,
        }) => {
            assert_eq!(
                (color_transfer.variance_blend, color_transfer.mean_blend),
                (1.0, 0.5)
            );
            // The reference ann's last frame moved toward: the room's real pixels (the scene
            // has no phantoms), all of them.
            let used = reference.expect("a frame with a transfer came before");
            assert_eq!(used.kind, mrdome_protocol::ReferenceKind::Room);
            assert!(used.pixels > 1000, "{used:?}");
            assert!(
                color_transfer.enabled,
                "fields not given keep the scene's values"
            );
        }
        other => panic!("expected the colour-transfer answer, got {other:?}"),
    }
    let ann_after = frame(&mut ann, 2, &video).await;
    let bob_after = frame(&mut bob, 2, &video).await;
    let changed = ann_after
        .chunks_exact(4)
        .zip(ann_before.chunks_exact(4))
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed > bunny / 2,
        "ann's bunny changed in {changed} of {bunny} pixels"
    );
    assert!(
        bob_after == bob_before,
        "bob's frames are untouched by ann's knobs"
    );

    // A bad value is refused, not fatal, and changes nothing.
    ann.send(&ClientMessage::SetColorTransfer(ColorTransferUpdate {
        stride: Some(0),
        ..Default::default()
    }))
    .await
    .expect("send");
    match next_event(&mut ann).await {
        ServerEvent::Message(ServerMessage::Error(e)) => {
            assert_eq!((e.code, e.fatal), (ErrorCode::BadMessage, false));
            assert!(e.message.contains("stride"), "{}", e.message);
        }
        other => panic!("expected an error, got {other:?}"),
    }
    assert!(frame(&mut ann, 3, &video).await == ann_after);

    // Off: ann gets the plain composite, bob still the scene's transfer.
    ann.send(&ClientMessage::SetColorTransfer(ColorTransferUpdate {
        enabled: Some(false),
        ..Default::default()
    }))
    .await
    .expect("send");
    assert!(matches!(
        next_event(&mut ann).await,
        ServerEvent::Message(ServerMessage::ColorTransfer { color_transfer, .. }) if !color_transfer.enabled
    ));
    let ann_plain = frame(&mut ann, 4, &video).await;
    assert!(ann_plain != ann_after && ann_plain != bob_before);
    assert!(frame(&mut bob, 4, &video).await == bob_before);

    ann.close().await.expect("close");
    bob.close().await.expect("close");
    server.stop().await.expect("clean stop");
}

/// The rendered frame's `stats_stride`: the stride its statistics sampled at, the user's own
/// on a server that is not behind, and 0 with the transfer off.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_frame_says_the_stride_its_statistics_sampled_at() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server_with(Config::default(), unkeyed_demo_scene()).await;
    let mut ann = join(&server, "ann", KEY).await;
    let video = room();
    let pose = demo_scene().default_pose(W, H);
    let stride = |f: &mrdome_protocol::OwnedRenderedFrame| f.header.stage(Stage::StatsStride);

    let f = rendered_frame(&mut ann, 1, pose, (W, H), &video).await;
    assert_eq!(stride(&f), Some(1), "the scene's stride");
    for (sequence, update, expected) in [
        (
            2,
            ColorTransferUpdate {
                stride: Some(3),
                ..Default::default()
            },
            3,
        ),
        (
            3,
            ColorTransferUpdate {
                enabled: Some(false),
                ..Default::default()
            },
            0,
        ),
    ] {
        ann.send(&ClientMessage::SetColorTransfer(update))
            .await
            .expect("send");
        assert!(matches!(
            next_event(&mut ann).await,
            ServerEvent::Message(ServerMessage::ColorTransfer { .. })
        ));
        let f = rendered_frame(&mut ann, sequence, pose, (W, H), &video).await;
        assert_eq!(stride(&f), Some(expected), "frame {sequence}");
    }
    ann.close().await.expect("close");
    server.stop().await.expect("clean stop");
}
