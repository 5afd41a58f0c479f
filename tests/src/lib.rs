//! Helpers shared by the end-to-end tests: a server in-process on port 0 with the demo scene
//! (on the real clock, or on one the test moves ahead), joining it, sending a frame and taking
//! its render, waiting until a session has handled what was sent, raw HTTP GETs, frame analysis,
//! and tolerant image comparison that writes `actual` and `difference` PNGs when it fails.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, OnceLock, PoisonError};
use std::time::{Duration, Instant};

use mrdome_model::scene::Scene;
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::Config;
use mrdome_server::server::RunningServer;
use mrdome_server::world::Scenes;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Whether a GPU opens on this machine (`mrdome_render::test_gpu`): where none does, the
/// end-to-end tests skip after one message, unless `MRDOME_REQUIRE_GPU=1` (CI) makes that a
/// failure.
pub fn gpu_available() -> bool {
    mrdome_render::test_gpu::shared().is_some()
}

/// Returns from an end-to-end test early where no GPU opens and none is required. The servers
/// the tests start open devices of their own, so the tests run side by side.
#[macro_export]
macro_rules! skip_without_gpu {
    () => {
        if !$crate::gpu_available() {
            return;
        }
    };
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The default scene, loaded once per test binary.
pub fn demo_scene() -> Arc<Scene> {
    static SCENE: OnceLock<Arc<Scene>> = OnceLock::new();
    Arc::clone(SCENE.get_or_init(|| {
        Arc::new(Scene::load(&repo_root().join("scenes/demo-dome.json")).expect("demo scene loads"))
    }))
}

/// The demo scene with chroma keying off: camera frames are the background the render is
/// drawn over, as in a room without cloth.
pub fn unkeyed_demo_scene() -> Arc<Scene> {
    let mut scene = (*demo_scene()).clone();
    scene.keying.enabled = false;
    Arc::new(scene)
}

/// Starts a server on 127.0.0.1 port 0 with the demo scene and waits until it is ready.
pub async fn start_server(config: Config) -> RunningServer {
    start_server_with(config, demo_scene()).await
}

/// Starts a server on 127.0.0.1 port 0 with `scene` and waits until it is ready.
pub async fn start_server_with(config: Config, scene: Arc<Scene>) -> RunningServer {
    mrdome_server::server::start("127.0.0.1:0".parse().expect("valid address"), config, scene)
        .await
        .expect("server starts")
}

/// [`start_server_with`] on `clock`.
pub async fn start_server_on(
    config: Config,
    scenes: impl Into<Scenes>,
    clock: Arc<dyn Clock>,
) -> RunningServer {
    mrdome_server::server::start_with_clock(
        "127.0.0.1:0".parse().expect("valid address"),
        config,
        scenes,
        clock,
    )
    .await
    .expect("server starts")
}

/// The real clock, which a test can move ahead: what the server would see after waiting,
/// without the wait (a rate limit's bucket refilled, for one).
#[derive(Debug, Clone, Default)]
pub struct SkipClock {
    ahead: Arc<Mutex<Duration>>,
}

impl SkipClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the clock `by` ahead of the real one, on top of earlier skips.
    pub fn skip(&self, by: Duration) {
        *self.ahead.lock().unwrap_or_else(PoisonError::into_inner) += by;
    }
}

impl Clock for SkipClock {
    fn now(&self) -> Instant {
        SystemClock.now() + *self.ahead.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The next thing the server sends `client`, waiting at most 30 s (lavapipe on a busy machine
/// can take seconds for a first frame).
pub async fn next_event(client: &mut mrdome_protocol::Client) -> mrdome_protocol::ServerEvent {
    tokio::time::timeout(std::time::Duration::from_secs(30), client.next_event())
        .await
        .expect("an answer within 30 s")
        .expect("event")
}

/// Sends a ping and waits for its pong: the session has handled every message `client` sent
/// before it. Anything else arriving first fails the test.
pub async fn handled(client: &mut mrdome_protocol::Client, nonce: u64) {
    client
        .send(&mrdome_protocol::ClientMessage::Ping { nonce })
        .await
        .expect("send ping");
    match next_event(client).await {
        mrdome_protocol::ServerEvent::Message(mrdome_protocol::ServerMessage::Pong {
            nonce: n,
        }) if n == nonce => {}
        other => panic!("expected pong {nonce}, got {other:?}"),
    }
}

/// The `demo` session's operator token in [`roles_config`].
pub const OPERATOR_TOKEN: &str = "operator-token";
/// The `demo` session's capture token in [`roles_config`].
pub const CAPTURE_TOKEN: &str = "capture-token";

/// The default configuration, with a token for the `demo` session's operator and capture
/// roles (its visitors need none).
pub fn roles_config() -> Config {
    let mut file = mrdome_server::config::FileConfig::default();
    file.sessions[0].operator_token = Some(OPERATOR_TOKEN.into());
    file.sessions[0].capture_token = Some(CAPTURE_TOKEN.into());
    file.validate().expect("valid config")
}

/// Joins the `demo` session of `server` as visitor `name` with key colour `key`, frames
/// returned as raw RGBA8 (the tests read pixels).
pub async fn join(server: &RunningServer, name: &str, key: [u8; 3]) -> mrdome_protocol::Client {
    join_with(server, name, key, None).await
}

/// [`join`] with the join `token`, which gives the role.
pub async fn join_as(
    server: &RunningServer,
    name: &str,
    key: [u8; 3],
    token: &str,
) -> mrdome_protocol::Client {
    join_with(server, name, key, Some(token)).await
}

async fn join_with(
    server: &RunningServer,
    name: &str,
    [r, g, b]: [u8; 3],
    token: Option<&str>,
) -> mrdome_protocol::Client {
    let mut hello =
        mrdome_protocol::Hello::new("demo", name, mrdome_protocol::KeyColor::new(r, g, b))
            .with_output(mrdome_protocol::OutputFormat::Rgba8);
    hello.token = token.map(str::to_owned);
    mrdome_protocol::Client::connect(&server.ws_url(), hello)
        .await
        .expect("join")
        .0
}

/// The header of RGBA8 camera frame `sequence` of `width` x `height`, captured at `pose`, at
/// 30 frames a second.
pub fn rgba_header(
    sequence: u64,
    pose: mrdome_protocol::Pose,
    (width, height): (u32, u32),
) -> mrdome_protocol::CameraFrameHeader {
    mrdome_protocol::CameraFrameHeader {
        sequence,
        capture_time_us: sequence * 33_000,
        pose,
        format: mrdome_protocol::PixelFormat::Rgba8,
        width,
        height,
        payload_len: width * height * 4,
    }
}

/// Streams grey RGBA8 frames of `size`, captured at `pose`, `fps` a second on `tx`, numbered
/// from 1, until the connection ends: a camera that sends whatever comes back.
pub async fn stream_frames(
    mut tx: mrdome_protocol::client::ClientSender,
    pose: mrdome_protocol::Pose,
    (width, height): (u32, u32),
    fps: u64,
) {
    let video = vec![100u8; (width * height * 4) as usize];
    let mut sequence = 0;
    loop {
        sequence += 1;
        if tx
            .send_frame(&rgba_header(sequence, pose, (width, height)), &video)
            .await
            .is_err()
        {
            return;
        }
        tokio::time::sleep(Duration::from_millis(1000 / fps)).await;
    }
}

/// Sends `video` (RGBA8, `width` x `height`) as frame `sequence`, captured at `pose`, and
/// returns the rendered frame's pixels, checking that it is that frame's answer. A `key`
/// message (what the server says after a calibration) is passed over.
pub async fn rendered(
    client: &mut mrdome_protocol::Client,
    sequence: u64,
    pose: mrdome_protocol::Pose,
    size: (u32, u32),
    video: &[u8],
) -> Vec<u8> {
    rendered_frame(client, sequence, pose, size, video)
        .await
        .payload
        .to_vec()
}

/// [`rendered`], with the rendered frame's header.
pub async fn rendered_frame(
    client: &mut mrdome_protocol::Client,
    sequence: u64,
    pose: mrdome_protocol::Pose,
    (width, height): (u32, u32),
    video: &[u8],
) -> mrdome_protocol::OwnedRenderedFrame {
    let header = rgba_header(sequence, pose, (width, height));
    client.send_frame(&header, video).await.expect("send");
    loop {
        match next_event(client).await {
            mrdome_protocol::ServerEvent::Frame(f) => {
                assert_eq!(f.header.sequence, sequence);
                return f;
            }
            mrdome_protocol::ServerEvent::Message(mrdome_protocol::ServerMessage::Key {
                ..
            }) => {}
            other => panic!("expected frame {sequence}, got {other:?}"),
        }
    }
}

/// A plain HTTP/1.1 GET; returns the status code and body.
pub async fn http_get(server: &RunningServer, path: &str) -> (u16, String) {
    http_get_at(server.addr, path)
        .await
        .expect("an HTTP answer")
}

/// A plain HTTP/1.1 GET of `path` at `addr`: the status code and body, or why there is no
/// answer (nothing listening yet, say).
pub async fn http_get_at(addr: SocketAddr, path: &str) -> std::io::Result<(u16, String)> {
    let mut stream = tokio::net::TcpStream::connect(addr).await?;
    let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await?;
    let mut response = String::new();
    stream.read_to_string(&mut response).await?;
    let status = response
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("no status line in {response:?}")))?;
    let body = response
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    Ok((status, body))
}

/// Bounding box (min x, min y, max x, max y) of pixels that differ from `background`.
pub fn changed_bbox(rgba: &[u8], width: u32, background: [u8; 4]) -> Option<[u32; 4]> {
    let mut bbox: Option<[u32; 4]> = None;
    for (i, px) in rgba.chunks_exact(4).enumerate() {
        if px != background {
            let (x, y) = ((i as u32) % width, (i as u32) / width);
            bbox = Some(match bbox {
                None => [x, y, x, y],
                Some([a, b, c, d]) => [a.min(x), b.min(y), c.max(x), d.max(y)],
            });
        }
    }
    bbox
}

/// Result of comparing an image with its golden.
#[derive(Debug)]
pub struct ImageDiff {
    pub max_diff: u8,
    pub mean_diff: f64,
    /// Fraction of pixels whose largest channel difference exceeds the per-pixel tolerance.
    pub outlier_fraction: f64,
}

/// Compares `actual` with the golden PNG at `golden`. On failure (or a missing golden) writes
/// `NAME.actual.png` and `NAME.diff.png` beside the golden and panics with the figures.
/// `MRDOME_UPDATE_GOLDEN=1` rewrites the golden instead, outside CI only.
pub fn assert_matches_golden(
    golden: &Path,
    actual: &[u8],
    width: u32,
    height: u32,
    pixel_tolerance: u8,
    max_outliers: f64,
) {
    let actual_path = golden.with_extension("actual.png");
    let diff_path = golden.with_extension("diff.png");
    let write = |path: &Path, data: &[u8]| {
        image::save_buffer(path, data, width, height, image::ColorType::Rgba8).expect("write png");
    };
    if std::env::var_os("MRDOME_UPDATE_GOLDEN").is_some() && std::env::var_os("CI").is_none() {
        write(golden, actual);
        return;
    }
    let expected = match image::open(golden) {
        Ok(img) => img.to_rgba8(),
        Err(err) => {
            write(&actual_path, actual);
            panic!(
                "golden {} is missing or unreadable ({err}); wrote {}. Review it and rerun with \
                 MRDOME_UPDATE_GOLDEN=1 to accept it",
                golden.display(),
                actual_path.display()
            );
        }
    };
    assert_eq!(
        (expected.width(), expected.height()),
        (width, height),
        "golden size differs"
    );
    let mut diff_img = vec![0u8; actual.len()];
    let (mut max_diff, mut sum, mut outliers) = (0u8, 0u64, 0usize);
    for (i, (a, e)) in actual
        .chunks_exact(4)
        .zip(expected.as_raw().chunks_exact(4))
        .enumerate()
    {
        let d = a
            .iter()
            .zip(e)
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap_or(0);
        max_diff = max_diff.max(d);
        sum += u64::from(d);
        if d > pixel_tolerance {
            outliers += 1;
        }
        let v = d.saturating_mul(8);
        diff_img[i * 4..i * 4 + 4].copy_from_slice(&[v, v, v, 255]);
    }
    let n = (width * height) as f64;
    let result = ImageDiff {
        max_diff,
        mean_diff: sum as f64 / n,
        outlier_fraction: outliers as f64 / n,
    };
    if result.outlier_fraction > max_outliers {
        write(&actual_path, actual);
        write(&diff_path, &diff_img);
        panic!(
            "image differs from golden {}: {result:?} (tolerance {pixel_tolerance} per pixel, at most \
             {max_outliers} of pixels beyond it); wrote {} and {}",
            golden.display(),
            actual_path.display(),
            diff_path.display()
        );
    }
}

/// A clock that, while held, blocks the render threads (`mrdome-render-N`, and only them) in
/// every reading: a wedged render loop, as a hung driver call would leave it.
#[derive(Debug, Default)]
pub struct WedgingClock {
    held: Mutex<bool>,
    freed: Condvar,
}

impl WedgingClock {
    /// Wedges the render thread's next reading (`true`) until freed (`false`).
    pub fn hold(&self, held: bool) {
        *self.held.lock().unwrap_or_else(PoisonError::into_inner) = held;
        self.freed.notify_all();
    }
}

impl Clock for WedgingClock {
    fn now(&self) -> Instant {
        let render = std::thread::current()
            .name()
            .is_some_and(|name| name.starts_with("mrdome-render-"));
        if render {
            let held = self.held.lock().unwrap_or_else(PoisonError::into_inner);
            drop(
                self.freed
                    .wait_while(held, |held| *held)
                    .unwrap_or_else(PoisonError::into_inner),
            );
        }
        SystemClock.now()
    }
}
