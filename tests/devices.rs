//! Every GPU of a host, with two devices opened on the one adapter (`gpus = [0, 0]`) standing in
//! for two GPUs: two sessions are placed on different devices and both stream; then the device
//! of the first is lost and kept from coming back, and its session moves to the other device,
//! where its user gets frames again, while the second session's user is never interrupted. The
//! device let back up takes its place in `/readyz` again.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{ErrorCode, Hello, Intrinsics, KeyColor, OutputFormat, Pose, ServerMessage};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::{FileConfig, SessionConfig};
use mrdome_server::gpus::Gpus;
use mrdome_server::server::RunningServer;
use mrdome_tests::{http_get, start_server, stream_frames};

const W: u32 = 64;
const H: u32 = 48;
/// Camera frames per second each user sends.
const FPS: u64 = 10;
/// The longest a user may go without frames after the loss, and the longest gap the other
/// session's user may see while the moved session's renderer is made beside theirs.
const RECOVERY: Duration = Duration::from_secs(5);

/// What one user has received: when each frame came, and every error.
#[derive(Debug, Default)]
struct Received {
    frames: Vec<Instant>,
    errors: Vec<String>,
    /// Anything else, or the end of the stream.
    trouble: Vec<String>,
}

type Log = Arc<Mutex<Received>>;

fn log(received: &Log) -> std::sync::MutexGuard<'_, Received> {
    received.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Joins session `session` and streams RGBA frames at [`FPS`] until aborted; what comes back
/// is logged.
async fn stream(
    server: &RunningServer,
    session: &str,
    key: [u8; 3],
    tasks: &mut Vec<tokio::task::JoinHandle<()>>,
) -> Log {
    let [r, g, b] = key;
    let hello =
        Hello::new(session, "viewer", KeyColor::new(r, g, b)).with_output(OutputFormat::Rgba8);
    let (client, _) = Client::connect(&server.ws_url(), hello)
        .await
        .expect("join");
    let (tx, mut rx) = client.split();
    let received = Log::default();
    let logged = Arc::clone(&received);
    tasks.push(tokio::spawn(async move {
        loop {
            let event = rx.next_event().await;
            let mut log = log(&logged);
            match event {
                Ok(ServerEvent::Frame(_)) => log.frames.push(SystemClock.now()),
                Ok(ServerEvent::Message(ServerMessage::Error(e))) => {
                    log.errors
                        .push(format!("{:?} {}: {}", e.code, e.fatal, e.message));
                }
                Ok(other) => log.trouble.push(format!("{other:?}")),
                Err(err) => {
                    log.trouble.push(err.to_string());
                    return;
                }
            }
        }
    }));
    let pose = Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose");
    tasks.push(tokio::spawn(stream_frames(tx, pose, (W, H), FPS)));
    received
}

/// Waits up to `within` for `done`, checking every 10 ms.
async fn wait_for(what: &str, within: Duration, done: impl Fn() -> bool) -> Instant {
    let deadline = SystemClock.now() + within;
    loop {
        if done() {
            return SystemClock.now();
        }
        assert!(
            SystemClock.now() < deadline,
            "{what}: not within {within:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// How many frames `received` has had since `at`.
fn frames_since(received: &Log, at: Instant) -> usize {
    log(received).frames.iter().filter(|t| **t > at).count()
}

/// The value of per-device series `name` of device `device` in the exposition `text`.
fn device_series(text: &str, name: &str, device: usize) -> Option<f64> {
    let label = format!("device=\"{device}\"");
    text.lines()
        .filter(|line| line.starts_with(&format!("{name}{{")) && line.contains(&label))
        .find_map(|line| line.rsplit_once(' ')?.1.parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_devices_serve_a_session_each_and_a_lost_devices_session_moves_to_the_other() {
    mrdome_tests::skip_without_gpu!();
    let config = FileConfig {
        gpus: Some(Gpus::List(vec![0, 0])),
        sessions: vec![SessionConfig::named("north"), SessionConfig::named("south")],
        ..FileConfig::default()
    }
    .validate()
    .expect("valid config");
    let server = start_server(config).await;
    let devices = Arc::clone(server.state.devices().expect("serving"));
    assert_eq!(devices.len(), 2);
    let north = devices.device_of("north").expect("north is placed");
    let south = devices.device_of("south").expect("south is placed");
    assert_ne!(north, south, "the two sessions share a device");
    let (status, ready) = http_get(&server, "/readyz").await;
    assert_eq!(status, 200, "{ready}");
    assert!(
        ready.starts_with("ready: 2 of 2 render devices up"),
        "{ready}"
    );
    assert!(
        ready.contains(&format!("device {north}: "))
            && ready.contains(", up, sessions: north\n")
            && ready.contains(", up, sessions: south\n"),
        "{ready}"
    );

    let mut tasks = Vec::new();
    let a = stream(&server, "north", [0, 200, 60], &mut tasks).await;
    let b = stream(&server, "south", [210, 0, 190], &mut tasks).await;
    let began = SystemClock.now();
    wait_for("both users streaming", Duration::from_secs(30), || {
        frames_since(&a, began) >= 3 && frames_since(&b, began) >= 3
    })
    .await;
    // Each device drew its own session's frames.
    let (_, metrics) = http_get(&server, "/metrics").await;
    for device in [north, south] {
        let drawn = device_series(&metrics, "mrdome_frames_rendered_total", device);
        assert!(
            drawn.is_some_and(|n| n >= 3.0),
            "device {device}: {drawn:?}\n{metrics}"
        );
        assert_eq!(
            device_series(&metrics, "mrdome_device_sessions", device),
            Some(1.0)
        );
    }

    // North's device is lost, and stays lost.
    let health = server.state.device_health.clone();
    health.keep_down(north, true);
    let lost_at = SystemClock.now();
    assert!(health.lose_device_at(north));
    let down_at = wait_for("the loss seen", RECOVERY, || health.is_down(north)).await;
    assert!(
        health.lost().is_none(),
        "a device is left: the server is not degraded"
    );
    let rendered_on_lost = || {
        let text = server.state.metrics.render();
        device_series(&text, "mrdome_frames_rendered_total", north)
    };
    let drawn_before = rendered_on_lost();
    // North's user gets frames again, which only the device left can draw.
    let again_at = wait_for("north's frames again", RECOVERY, || {
        frames_since(&a, down_at) >= 5
    })
    .await;
    assert_eq!(devices.device_of("north"), Some(south));
    assert_eq!(
        rendered_on_lost(),
        drawn_before,
        "the lost device drew frames"
    );
    println!(
        "device loss: north's frames again after {:?} on device {south}",
        again_at.saturating_duration_since(lost_at)
    );
    let (status, ready) = http_get(&server, "/readyz").await;
    assert_eq!(status, 200, "{ready}");
    assert!(
        ready.starts_with("ready: 1 of 2 render devices up"),
        "{ready}"
    );
    assert!(
        ready.contains(", up, sessions: north, south\n")
            && ready.contains(", lost (")
            && ready.contains("sessions: none"),
        "{ready}"
    );

    // South's user was never interrupted: no error, and no long gap between frames.
    tokio::time::sleep(Duration::from_millis(500)).await;
    {
        let south_log = log(&b);
        assert!(south_log.errors.is_empty(), "{:?}", south_log.errors);
        assert!(south_log.trouble.is_empty(), "{:?}", south_log.trouble);
        let gap = south_log
            .frames
            .windows(2)
            .map(|w| w[1].saturating_duration_since(w[0]))
            .max()
            .unwrap_or_default();
        println!("south's longest gap between frames: {gap:?}");
        assert!(gap < RECOVERY, "{gap:?}");
        let last = south_log.frames.last().copied();
        assert!(
            last.is_some_and(|t| t > again_at),
            "south stopped streaming"
        );
    }
    // North's user heard at most of frames that failed on the lost device, never the end.
    {
        let north_log = log(&a);
        assert!(north_log.trouble.is_empty(), "{:?}", north_log.trouble);
        assert!(
            north_log
                .errors
                .iter()
                .all(|e| e.starts_with(&format!("{:?} false", ErrorCode::Internal))),
            "{:?}",
            north_log.errors
        );
    }

    // Let back up, the device takes its place again; nothing moves back.
    health.keep_down(north, false);
    wait_for("the device back up", Duration::from_secs(30), || {
        !health.is_down(north)
    })
    .await;
    let (status, ready) = http_get(&server, "/readyz").await;
    assert_eq!(status, 200, "{ready}");
    assert!(
        ready.starts_with("ready: 2 of 2 render devices up"),
        "{ready}"
    );
    assert_eq!(devices.device_of("north"), Some(south));
    let (_, metrics) = http_get(&server, "/metrics").await;
    assert_eq!(
        device_series(&metrics, "mrdome_device_losses_total", north),
        Some(1.0)
    );
    assert_eq!(
        device_series(&metrics, "mrdome_device_losses_total", south),
        Some(0.0)
    );
    assert_eq!(
        device_series(&metrics, "mrdome_device_up", north),
        Some(1.0)
    );
    assert_eq!(server.state.users().len(), 2);
    for task in tasks {
        task.abort();
    }
    server.stop().await.expect("clean stop");
}
