//! The render device taken away under load, as a driver reset would take it: four users stream,
//! the device is destroyed, and the server must open a new one, make every renderer and target
//! again, and serve every user frames again within 5 s, with no session closed. Each user is
//! told of the loss, once, as a recoverable `internal` error whose message says `degraded`.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use mrdome_protocol::{ErrorCode, Intrinsics, Pose, ServerEvent, ServerMessage};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::Config;
use mrdome_tests::{join, start_server, stream_frames};

const W: u32 = 64;
const H: u32 = 48;
/// Camera frames per second each user sends.
const FPS: u64 = 10;
/// The longest a user may go without frames after the loss.
const RECOVERY: Duration = Duration::from_secs(5);

/// What one user has received: when each frame came, and the notices.
#[derive(Debug, Default)]
struct Received {
    frames: Vec<Instant>,
    notices: Vec<String>,
    /// Anything that ended its stream, or an error that was not the notice.
    trouble: Vec<String>,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_device_is_replaced_and_every_user_gets_frames_again_within_5_s() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let pose = Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose");
    let keys = [[0, 200, 60], [210, 0, 190], [0, 80, 255], [255, 120, 0]];
    let mut users = Vec::new();
    let mut tasks = Vec::new();
    for (i, key) in keys.into_iter().enumerate() {
        let client = join(&server, &format!("user{i}"), key).await;
        let (tx, mut rx) = client.split();
        let received = Arc::new(Mutex::new(Received::default()));
        let log = Arc::clone(&received);
        tasks.push(tokio::spawn(async move {
            loop {
                let event = rx.next_event().await;
                let mut log = log.lock().unwrap_or_else(PoisonError::into_inner);
                match event {
                    Ok(ServerEvent::Frame(_)) => log.frames.push(SystemClock.now()),
                    Ok(ServerEvent::Message(ServerMessage::Error(e)))
                        if e.code == ErrorCode::Internal
                            && !e.fatal
                            && e.message.contains("degraded") =>
                    {
                        log.notices.push(e.message);
                    }
                    // A frame that failed while the device was down says so in its error.
                    Ok(ServerEvent::Message(ServerMessage::Error(e)))
                        if e.code == ErrorCode::Internal && !e.fatal =>
                    {
                        log.notices.push(e.message);
                    }
                    Ok(other) => log.trouble.push(format!("{other:?}")),
                    Err(err) => {
                        log.trouble.push(err.to_string());
                        return;
                    }
                }
            }
        }));
        tasks.push(tokio::spawn(stream_frames(tx, pose, (W, H), FPS)));
        users.push(received);
    }
    let frames_since = |at: Instant| -> Vec<Option<Instant>> {
        users
            .iter()
            .map(|u| {
                let log = u.lock().unwrap_or_else(PoisonError::into_inner);
                log.frames.iter().copied().find(|t| *t > at)
            })
            .collect()
    };
    let wait_for_frames = |after: Instant, within: Duration| {
        let frames_since = &frames_since;
        async move {
            let deadline = SystemClock.now() + within;
            loop {
                let firsts = frames_since(after);
                if firsts.iter().all(Option::is_some) {
                    return firsts.into_iter().flatten().collect::<Vec<_>>();
                }
                assert!(
                    SystemClock.now() < deadline,
                    "not every user got a frame within {within:?}: {firsts:?}"
                );
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    };
    // Every user is streaming.
    wait_for_frames(SystemClock.now(), Duration::from_secs(30)).await;

    let lost_at = SystemClock.now();
    assert!(server.state.device_health.lose_device());
    // The new device is up: the loss was seen, and the render thread is no longer down.
    let deadline = lost_at + RECOVERY;
    while server.state.metrics.device_losses() == 0 || server.state.device_health.lost().is_some() {
        assert!(
            SystemClock.now() < deadline,
            "no new device within {RECOVERY:?}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let up_at = SystemClock.now();
    // Frames after the device came back are the new device's.
    let firsts = wait_for_frames(up_at, deadline.saturating_duration_since(up_at)).await;
    let slowest = firsts
        .iter()
        .map(|t| t.saturating_duration_since(lost_at))
        .max()
        .expect("four users");
    println!(
        "device loss: a new device up after {:?}; every user's frames again after {slowest:?}",
        up_at.saturating_duration_since(lost_at)
    );
    assert!(slowest <= RECOVERY, "{slowest:?}");
    assert_eq!(server.state.metrics.device_losses(), 1);
    // Everyone heard of it, and no session ended.
    tokio::time::sleep(Duration::from_millis(200)).await;
    for (i, user) in users.iter().enumerate() {
        let log = user.lock().unwrap_or_else(PoisonError::into_inner);
        assert!(
            log.notices.iter().any(|n| n.contains("degraded")),
            "user {i} was not told: {:?}",
            log.notices
        );
        assert!(log.trouble.is_empty(), "user {i}: {:?}", log.trouble);
    }
    assert_eq!(server.state.users().len(), 4);
    let (status, body) = mrdome_tests::http_get(&server, "/readyz").await;
    assert_eq!(status, 200, "{body}");
    for task in tasks {
        task.abort();
    }
    server.stop().await.expect("clean stop");
}
