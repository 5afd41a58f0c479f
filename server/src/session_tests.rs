//! Every control message, frame path and refusal of a session, over a transport in memory and
//! the fake render backend: no GPU, no socket, no sleep. Rate limits read a manual clock the
//! tests move; timeouts run on tokio's paused time.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;
use mrdome_model::scene::Scene;
use mrdome_model::sh::Window;
use mrdome_model::sh::live::Projection;
use mrdome_protocol::{
    AMBIGUITY_NOT_MEASURED, CameraFrameHeader, ClientMessage, ColorTransferUpdate,
    EnvironmentFrameHeader, ErrorCode, ErrorMessage, Flashlight, Hello, Intrinsics, KeyColor,
    KeyModelPhase, KeyUpdate, Lens, LightSpec, OutputFormat, PROTOCOL_VERSION, PixelFormat, Pose,
    RenderedFrame, RenderedFrameHeader, Role, ServerMessage, Stage, Welcome, close,
};
use tokio::task::JoinHandle;

use crate::backend::{FakeAnswer, FakeBackend};
use crate::clock::{Clock, ManualClock};
use crate::config::{Config, FileConfig, SessionConfig};
use crate::metrics::{DropReason, Metrics, Refusal};
use crate::state::{ServeError, ServerState};
use crate::store::{SharedState, Store};
use crate::transport::memory::{self, MemoryError, Peer};
use crate::transport::{CloseFrame, Message, Violation};
use crate::world::{Scenes, World};
use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;

const W: u32 = 32;
const H: u32 = 24;
const GREEN: KeyColor = KeyColor::new(0, 200, 60);
/// Long enough for anything a session does here; on paused time it costs nothing.
const PATIENCE: Duration = Duration::from_secs(30);

/// A server's state without a render thread, its clock, and the fake render side.
struct Dome {
    state: Arc<ServerState>,
    clock: ManualClock,
    fake: Arc<FakeBackend>,
    /// How many users [`Dome::join`] has joined: each takes the next palette colour, so their
    /// keys never conflict.
    joined: std::sync::atomic::AtomicUsize,
}

/// The tokens of the `demo` session's roles (its visitors need none).
const OPERATOR: &str = "op";
const DISPLAY: &str = "wall";
const CAPTURE: &str = "cap";

/// The `demo` session with a token for each role, and a `locked` one only visitors with its
/// token may join.
fn config() -> FileConfig {
    let demo = SessionConfig {
        operator_token: Some(OPERATOR.into()),
        display_token: Some(DISPLAY.into()),
        capture_token: Some(CAPTURE.into()),
        ..SessionConfig::named("demo")
    };
    let mut sessions = vec![demo];
    sessions.push(SessionConfig {
        token: Some("s3cret".into()),
        ..SessionConfig::named("locked")
    });
    FileConfig {
        handshake_timeout_s: 0.5,
        sessions,
        ..FileConfig::default()
    }
}

impl Dome {
    fn new() -> Self {
        Self::with(config().validate().expect("valid config"))
    }

    /// The dome with `config`'s sessions, each serving a scene of nothing but its name.
    fn with(config: Config) -> Self {
        let empty = Scene::from_json_str(r#"{"name": "empty"}"#, Path::new("."));
        Self::with_scene(config, Arc::new(empty.expect("a scene with a name")))
    }

    /// The dome with `config`'s sessions, each serving `scene` in a world of its own.
    fn with_scene(config: Config, scene: Arc<Scene>) -> Self {
        let dome = Self::unserved_with(config);
        dome.state
            .serve(&Scenes::from(scene))
            .expect("every session has the scene");
        dome
    }

    /// The dome before serving starts: no session has a world yet.
    fn unserved() -> Self {
        Self::unserved_with(config().validate().expect("valid config"))
    }

    fn unserved_with(config: Config) -> Self {
        Self::unserved_with_store(config, None)
    }

    /// The dome serving `scene`, whose sessions' shared state the store in `dir` keeps (and
    /// has restored, where it kept any).
    fn stored(scene: &Scene, dir: &Path) -> Self {
        let store = Store::open(dir).expect("the store opens");
        let config = config().validate().expect("valid config");
        let dome = Self::unserved_with_store(config, Some(Arc::new(store)));
        dome.state
            .serve(&Scenes::from(Arc::new(scene.clone())))
            .expect("serves");
        dome
    }

    fn unserved_with_store(config: Config, store: Option<Arc<Store>>) -> Self {
        let clock = ManualClock::new();
        let state = ServerState::with_store(config, Metrics::new(), Arc::new(clock.clone()), store);
        Self {
            state,
            clock,
            fake: FakeBackend::new(),
            joined: std::sync::atomic::AtomicUsize::new(0),
        }
    }

    /// The dome with `scene`'s lights, meshes to pick, keying and colour transfer.
    fn serving(scene: &Scene) -> Self {
        Self::with_scene(
            config().validate().expect("valid config"),
            Arc::new(scene.clone()),
        )
    }

    /// The world of the session named `name`.
    fn world(&self, name: &str) -> Arc<World> {
        self.state.world(name).expect("a configured session")
    }

    /// `method path` (under `/api/v1/sessions/demo/`) as the demo session's operator, with
    /// the JSON `body`.
    async fn operate(&self, method: &str, path: &str, body: &str) -> (u16, serde_json::Value) {
        let path = format!("/api/v1/sessions/demo/{path}");
        api(self, method, &path, Some(OPERATOR), body).await
    }

    /// A connection to a new session (no hello sent yet).
    fn connect(&self) -> Client {
        let fake = Arc::clone(&self.fake);
        self.connect_to(move || Some(fake))
    }

    /// A connection whose render side is `render`.
    fn connect_to(
        &self,
        render: impl FnOnce() -> Option<Arc<FakeBackend>> + Send + 'static,
    ) -> Client {
        self.connect_holding(memory::UNREAD, render)
    }

    /// A connection to whose peer the session's sends wait once `unread` messages are unread.
    fn connect_holding(
        &self,
        unread: usize,
        render: impl FnOnce() -> Option<Arc<FakeBackend>> + Send + 'static,
    ) -> Client {
        let (transport, peer) = memory::pair_holding(unread);
        let task = tokio::spawn(crate::session::run(
            transport,
            Arc::clone(&self.state),
            render,
        ));
        Client { peer, task }
    }

    /// A visitor that has joined the `demo` session as `name`, frames as raw RGBA8, with the
    /// next colour of the default palette (the first is [`GREEN`]).
    async fn join(&self, name: &str) -> (Client, Welcome) {
        self.join_with(name, None).await
    }

    /// [`Dome::join`] with the join `token` (which gives the role).
    async fn join_as(&self, name: &str, token: &str) -> (Client, Welcome) {
        self.join_with(name, Some(token)).await
    }

    async fn join_with(&self, name: &str, token: Option<&str>) -> (Client, Welcome) {
        let n = self
            .joined
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let key = DEFAULT_PALETTE[n % DEFAULT_PALETTE.len()];
        let mut client = self.connect();
        let mut hello = Hello::new("demo", name, key).with_output(OutputFormat::Rgba8);
        hello.token = token.map(str::to_owned);
        client.send(&ClientMessage::Hello(hello));
        match client.message().await {
            ServerMessage::Welcome(welcome) => (client, welcome),
            other => panic!("expected a welcome, got {other:?}"),
        }
    }
}

/// The client's end of a session.
struct Client {
    peer: Peer,
    task: JoinHandle<()>,
}

impl Client {
    fn send_message(&self, message: Message) {
        self.peer
            .to_session
            .send(Ok(message))
            .expect("session reads");
    }

    fn send(&self, message: &ClientMessage) {
        self.send_message(Message::Text(message.to_json()));
    }

    fn send_text(&self, text: &str) {
        self.send_message(Message::Text(text.to_owned()));
    }

    fn send_binary(&self, bytes: Vec<u8>) {
        self.send_message(Message::Binary(Bytes::from(bytes)));
    }

    fn send_frame(&self, sequence: u64, pose: Pose) {
        let header = header(sequence, pose);
        self.send_binary(header.encode_message(&vec![90u8; (W * H * 4) as usize]));
    }

    /// The next thing the session sends.
    async fn recv(&mut self) -> Message {
        tokio::time::timeout(PATIENCE, self.peer.from_session.recv())
            .await
            .expect("the session answers")
            .expect("the session is still there")
    }

    /// The next message, which must be JSON.
    async fn message(&mut self) -> ServerMessage {
        match self.recv().await {
            Message::Text(text) => ServerMessage::from_json(&text).expect("a server message"),
            other => panic!("expected a JSON message, got {other:?}"),
        }
    }

    /// The next message, which must be an error.
    async fn error(&mut self) -> ErrorMessage {
        match self.message().await {
            ServerMessage::Error(error) => error,
            other => panic!("expected an error, got {other:?}"),
        }
    }

    /// The next message, which must be a rendered frame.
    async fn frame(&mut self) -> (RenderedFrameHeader, Vec<u8>) {
        match self.recv().await {
            Message::Binary(bytes) => {
                let frame = RenderedFrame::parse(&bytes).expect("a rendered frame");
                (frame.header, frame.payload.to_vec())
            }
            other => panic!("expected a rendered frame, got {other:?}"),
        }
    }

    /// Sends a ping and waits for its pong, passing over rendered frames and answering the
    /// server's WebSocket pings as a WebSocket peer does: every message before it has been
    /// handled.
    async fn sync(&mut self, nonce: u64) {
        self.send(&ClientMessage::Ping { nonce });
        loop {
            match self.recv().await {
                Message::Binary(_) => {}
                Message::Ping(payload) => self.send_message(Message::Pong(payload)),
                Message::Text(text) => match ServerMessage::from_json(&text) {
                    Ok(ServerMessage::Pong { nonce: n }) if n == nonce => return,
                    other => panic!("expected pong {nonce}, got {other:?}"),
                },
                other => panic!("expected pong {nonce}, got {other:?}"),
            }
        }
    }

    /// The close the session sends, and then the session's end.
    async fn closed(mut self) -> CloseFrame {
        let frame = match self.recv().await {
            Message::Close(Some(frame)) => frame,
            other => panic!("expected a close, got {other:?}"),
        };
        // Answer it, as a WebSocket peer does.
        self.peer.to_session.send(Ok(Message::Close(None))).ok();
        self.ended().await;
        frame
    }

    /// Waits for the session to end.
    async fn ended(self) {
        tokio::time::timeout(PATIENCE, self.task)
            .await
            .expect("the session ends")
            .expect("the session does not panic");
    }
}

fn pose_from(from: [f32; 3], at: [f32; 3]) -> Pose {
    Pose::look_at(from, at, Intrinsics::from_vertical_fov(W, H, 60.0)).expect("pose")
}

fn pose() -> Pose {
    pose_from([0.0, 1.2, 2.6], [0.0, 0.35, 0.0])
}

fn header(sequence: u64, pose: Pose) -> CameraFrameHeader {
    CameraFrameHeader {
        sequence,
        capture_time_us: sequence * 16_667,
        pose,
        format: PixelFormat::Rgba8,
        width: W,
        height: H,
        payload_len: W * H * 4,
    }
}

fn frame(sequence: u64) -> Vec<u8> {
    header(sequence, pose()).encode_message(&vec![90u8; (W * H * 4) as usize])
}

/// A box on a floor lit by the point light "lamp", as the lights tests have it.
fn lamp_room() -> Scene {
    let json = r##"{
        "name": "lamp room",
        "backdrop_srgb": "#000000",
        "ambient": [0.0, 0.0, 0.0],
        "lights": [{"kind": "point", "id": "lamp", "position": [0.0, 2.0, 0.0],
                    "color": [1.0, 1.0, 1.0], "intensity": 2.0, "shadows": true}],
        "meshes": [
            {"id": "box", "obj": "cube.obj", "albedo": [0.8, 0.8, 0.8],
             "translation": [0.0, 0.25, 0.0], "scale": 0.5}
        ],
        "color_transfer": {"enabled": false}
    }"##;
    let scenes = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
    Scene::from_json_str(json, &scenes).expect("scene")
}

fn light_ids(lights: &[LightSpec]) -> Vec<&str> {
    lights.iter().map(LightSpec::id).collect()
}

async fn lights(client: &mut Client) -> Vec<LightSpec> {
    match client.message().await {
        ServerMessage::Lights { lights } => lights,
        other => panic!("expected the lights, got {other:?}"),
    }
}

// ---- the handshake ----

#[tokio::test(start_paused = true)]
async fn a_hello_is_welcomed_and_the_user_tracked_until_bye() {
    let dome = Dome::new();
    let (mut client, welcome) = dome.join("ann").await;
    assert_eq!(welcome.protocol_version, PROTOCOL_VERSION);
    assert_eq!(welcome.session, "demo");
    assert_eq!(welcome.output, OutputFormat::Rgba8);
    assert_eq!(welcome.limits.frames, dome.state.config.limits);
    assert_eq!(welcome.limits.max_users, Some(16));
    let users = dome.state.users();
    assert_eq!(users.len(), 1);
    assert_eq!(users[0].0, welcome.user_id);
    assert_eq!(users[0].1.name, "ann");
    assert_eq!(users[0].1.key_color, GREEN);
    assert_eq!(dome.state.metrics.users_connected.get(), 1);
    client.sync(1).await;

    client.send(&ClientMessage::Bye {});
    let close = client.closed().await;
    assert_eq!((close.code, close.reason.as_str()), (close::NORMAL, "bye"));
    assert!(dome.state.users().is_empty());
    assert_eq!(dome.state.metrics.users_connected.get(), 0);
    assert_eq!(dome.fake.left(), vec![welcome.user_id]);
    assert_eq!(dome.state.user_permits.available_permits(), 16);
}

/// Sends `first` as the first message and returns the fatal error and the close code.
async fn refused_with(dome: &Dome, first: Message) -> (ErrorMessage, u16) {
    let mut client = dome.connect();
    client.send_message(first);
    let error = client.error().await;
    assert!(error.fatal, "{error:?}");
    let close = client.closed().await;
    (error, close.code)
}

async fn refused(dome: &Dome, hello: Hello) -> (ErrorCode, u16) {
    let (error, code) =
        refused_with(dome, Message::Text(ClientMessage::Hello(hello).to_json())).await;
    (error.code, code)
}

#[tokio::test(start_paused = true)]
async fn hellos_are_refused_for_version_session_token_and_name() {
    let dome = Dome::new();
    let mut v3 = Hello::new("demo", "x", GREEN);
    v3.protocol_version = PROTOCOL_VERSION + 1;
    assert_eq!(
        refused(&dome, v3).await,
        (ErrorCode::UnsupportedVersion, close::UNSUPPORTED_VERSION)
    );
    let nowhere = Message::Text(ClientMessage::Hello(Hello::new("nowhere", "x", GREEN)).to_json());
    let (error, code) = refused_with(&dome, nowhere).await;
    assert_eq!(
        (error.code, code),
        (ErrorCode::UnknownSession, close::UNKNOWN_SESSION)
    );
    // The refusal names the sessions there are, so a client can correct its hello.
    assert!(
        error.message.contains("\"demo\"") && error.message.contains("\"locked\""),
        "{}",
        error.message
    );
    assert_eq!(
        refused(&dome, Hello::new("locked", "x", GREEN)).await,
        (ErrorCode::Unauthorized, close::UNAUTHORIZED)
    );
    assert_eq!(
        refused(&dome, Hello::new("locked", "x", GREEN).with_token("wrong")).await,
        (ErrorCode::Unauthorized, close::UNAUTHORIZED)
    );
    assert_eq!(
        refused(&dome, Hello::new("demo", "", GREEN)).await.0,
        ErrorCode::BadHandshake
    );
    // The right token is let in.
    let mut client = dome.connect();
    let hello = Hello::new("locked", "x", GREEN).with_token("s3cret");
    client.send(&ClientMessage::Hello(hello));
    assert!(matches!(client.message().await, ServerMessage::Welcome(_)));
    assert!(
        dome.state
            .users()
            .iter()
            .all(|(_, u)| u.session == "locked")
    );
}

#[tokio::test(start_paused = true)]
async fn a_key_colour_without_chroma_is_refused_with_the_reason() {
    let dome = Dome::new();
    let grey = Hello::new("demo", "grey", KeyColor::new(128, 128, 128));
    let (error, code) =
        refused_with(&dome, Message::Text(ClientMessage::Hello(grey).to_json())).await;
    assert_eq!(error.code, ErrorCode::BadHandshake);
    assert!(error.message.contains("chroma"), "{}", error.message);
    assert_eq!(code, close::BAD_REQUEST);
}

#[tokio::test(start_paused = true)]
async fn the_first_message_must_be_a_hello_and_a_second_hello_is_refused() {
    let dome = Dome::new();
    let (error, code) = refused_with(&dome, Message::Binary(Bytes::from(frame(1)))).await;
    assert_eq!(
        (error.code, code),
        (ErrorCode::HandshakeRequired, close::BAD_REQUEST)
    );
    let (error, code) = refused_with(&dome, Message::Text("{\"type\":\"hello\"".into())).await;
    assert_eq!(
        (error.code, code),
        (ErrorCode::BadMessage, close::BAD_REQUEST)
    );
    let (error, _) = refused_with(
        &dome,
        Message::Text(ClientMessage::Ping { nonce: 1 }.to_json()),
    )
    .await;
    assert_eq!(error.code, ErrorCode::HandshakeRequired);

    // WebSocket pings and pongs may come at any time, before the hello too: they are no first
    // message.
    let mut early = dome.connect();
    early.send_message(Message::Ping(Bytes::from_static(b"are you there")));
    early.send_message(Message::Pong(Bytes::from_static(b"unasked")));
    early.send(&ClientMessage::Hello(Hello::new("demo", "early", GREEN)));
    assert!(matches!(early.message().await, ServerMessage::Welcome(_)));
    drop(early);

    // A duplicate hello after joining is a recoverable bad message.
    let (mut client, _) = dome.join("ann").await;
    client.send(&ClientMessage::Hello(Hello::new("demo", "again", GREEN)));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(!error.fatal);
    client.sync(2).await;
    assert_eq!(dome.state.users().len(), 1);

    // A name already in the dome is no refusal: each connection is its own user.
    let (_twin, twin) = dome.join("ann").await;
    let ids: Vec<u64> = dome.state.users().iter().map(|(id, _)| *id).collect();
    assert_eq!(ids.len(), 2);
    assert!(ids.contains(&twin.user_id), "{ids:?}");
}

#[tokio::test(start_paused = true)]
async fn no_hello_within_the_timeout_is_refused_on_paused_time() {
    let dome = Dome::new();
    let mut client = dome.connect();
    let started = tokio::time::Instant::now();
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::HandshakeTimeout);
    assert_eq!(started.elapsed(), Duration::from_millis(500));
    assert_eq!(client.closed().await.code, close::HANDSHAKE_TIMEOUT);
}

#[tokio::test(start_paused = true)]
async fn a_full_server_a_starting_renderer_and_shutdown_refuse_or_close() {
    let dome = Dome::with(
        FileConfig {
            max_users: 1,
            ..FileConfig::default()
        }
        .validate()
        .expect("valid"),
    );
    // The renderer still starting.
    let mut client = dome.connect_to(|| None);
    client.send(&ClientMessage::Hello(Hello::new("demo", "early", GREEN)));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::Internal);
    assert!(error.message.contains("starting"), "{}", error.message);
    client.closed().await;

    let (first, _) = dome.join("first").await;
    assert_eq!(
        refused(&dome, Hello::new("demo", "second", GREEN)).await,
        (ErrorCode::ServerFull, close::SERVER_FULL)
    );
    // Shutdown closes the joined session with 1001 and refuses a connection waiting for its
    // hello (one whose hello is already there may be served first, and closed at once).
    dome.state.stop.cancel();
    assert_eq!(first.closed().await.code, close::GOING_AWAY);
    let mut late = dome.connect();
    let error = late.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::ShuttingDown, true));
    assert_eq!(late.closed().await.code, close::GOING_AWAY);
}

// ---- control messages ----

#[tokio::test(start_paused = true)]
async fn ping_is_answered_with_its_nonce_and_bad_text_with_its_code() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    client.sync(u64::MAX).await;
    for (text, code) in [
        ("{not json", ErrorCode::BadMessage),
        (r#"{"type":"dance"}"#, ErrorCode::UnknownMessage),
        (
            r#"{"type":"set_output","output":{"format":"jpeg","quality":0}}"#,
            ErrorCode::BadMessage,
        ),
    ] {
        client.send_text(text);
        let error = client.error().await;
        assert_eq!(error.code, code, "{text}: {error:?}");
        assert!(!error.fatal);
        client.sync(7).await;
    }
    let metrics = dome.state.metrics.render();
    assert!(
        metrics.contains("frame_errors_total{code=\"unknown_message\"} 1"),
        "{metrics}"
    );
}

#[tokio::test(start_paused = true)]
async fn a_pose_is_tracked_and_a_bad_one_refused() {
    let dome = Dome::new();
    let (mut client, welcome) = dome.join("ann").await;
    assert!(dome.state.poses().is_empty());
    client.send(&ClientMessage::Pose {
        pose: pose(),
        capture_time_us: 5,
    });
    client.sync(1).await;
    let poses = dome.state.poses();
    assert_eq!(poses.len(), 1);
    assert_eq!(poses[0].0, welcome.user_id);
    assert_eq!(poses[0].1.position, pose().position);

    client.send_text(
        r#"{"type":"pose","capture_time_us":0,"pose":{"position":[0,0,0],"orientation":[0,0,0,0],"intrinsics":{"fx":100,"fy":100,"cx":32,"cy":24}}}"#,
    );
    assert_eq!(client.error().await.code, ErrorCode::BadPose);
    assert_eq!(dome.state.poses()[0].1.position, pose().position);
}

#[tokio::test(start_paused = true)]
async fn set_key_changes_the_key_of_the_next_frames_and_refuses_grey() {
    let dome = Dome::new();
    let (mut client, welcome) = dome.join("ann").await;
    let grey = KeyUpdate {
        key_color: Some(KeyColor::new(200, 200, 200)),
        ..Default::default()
    };
    client.send(&ClientMessage::SetKey(grey));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(!error.fatal);

    let blue = KeyColor::new(30, 60, 220);
    client.send(&ClientMessage::SetKey(KeyUpdate {
        key_color: Some(blue),
        similarity: Some(0.3),
        ..Default::default()
    }));
    match client.message().await {
        ServerMessage::Key { key } => {
            assert_eq!(key.key_color, blue);
            assert!((key.similarity - 0.3).abs() < 1e-6);
            assert!(!key.calibrated);
        }
        other => panic!("expected the key, got {other:?}"),
    }
    assert_eq!(dome.state.users()[0].1.key_color, blue);
    client.send_frame(1, pose());
    client.frame().await;
    let submitted = dome.fake.submitted();
    assert_eq!(submitted.len(), 1);
    assert_eq!(
        (submitted[0].user, submitted[0].key_color),
        (welcome.user_id, blue)
    );
}

#[tokio::test(start_paused = true)]
async fn calibrate_key_takes_the_next_frame_as_bare_cloth() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    client.send(&ClientMessage::CalibrateKey {});
    // Unevenly lit green cloth.
    let cloth: Vec<u8> = (0..W * H)
        .flat_map(|i| {
            let shade = 0.75 + 0.25 * f64::from(i % W) / f64::from(W);
            [0, (200.0 * shade) as u8, (60.0 * shade) as u8, 255]
        })
        .collect();
    client.send_binary(header(1, pose()).encode_message(&cloth));
    let key = match client.message().await {
        ServerMessage::Key { key } => key,
        other => panic!("expected the calibrated key, got {other:?}"),
    };
    assert!(key.calibrated);
    let [r, g, b] = key.key_color.0;
    assert!(
        g > 120 && r < 30 && b < 80,
        "green cloth: {}",
        key.key_color
    );
    // The frame is rendered too, with the calibrated key.
    assert_eq!(client.frame().await.0.sequence, 1);
    assert_eq!(dome.fake.submitted()[0].key_color, key.key_color);

    // A frame that is no cloth at all: refused with its sequence, the key stays.
    client.send(&ClientMessage::CalibrateKey {});
    client.send_binary(header(2, pose()).encode_message(&vec![0u8; (W * H * 4) as usize]));
    let error = client.error().await;
    assert_eq!(
        (error.code, error.sequence),
        (ErrorCode::BadMessage, Some(2))
    );
    assert!(
        error.message.starts_with("calibration failed"),
        "{}",
        error.message
    );
    assert_eq!(client.frame().await.0.sequence, 2);
    // Keyed by what the model has learned since: the calibrated key, moved by the cloth of
    // frame 1 at most a little.
    let learned = dome.fake.submitted()[1].key_color;
    let moved = (0..3)
        .map(|c| learned.0[c].abs_diff(key.key_color.0[c]))
        .max();
    assert!(moved <= Some(2), "{learned} after {}", key.key_color);
}

#[tokio::test(start_paused = true)]
async fn a_user_who_never_calibrates_is_keyed_by_what_their_frames_show_of_the_cloth() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    let ask = |client: &mut Client| client.send(&ClientMessage::SetKey(KeyUpdate::default()));
    ask(&mut client);
    let seeded = match client.message().await {
        ServerMessage::Key { key } => key,
        other => panic!("expected the key, got {other:?}"),
    };
    assert_eq!(seeded.key_color, GREEN, "an empty set_key changes nothing");
    let model = seeded.model.expect("the default scene learns the cloth");
    assert_eq!((model.phase, model.frames), (KeyModelPhase::Seeded, 0));
    // The cloth is dimmer and a little bluer than the hello said: 10 frames of it.
    let cloth = [0u8, 150, 70, 255].repeat((W * H) as usize);
    for sequence in 1..=10 {
        client.send_binary(header(sequence, pose()).encode_message(&cloth));
        assert_eq!(client.frame().await.0.sequence, sequence);
    }
    ask(&mut client);
    let learned = match client.message().await {
        ServerMessage::Key { key } => key,
        other => panic!("expected the key, got {other:?}"),
    };
    let model = learned.model.expect("model");
    assert_eq!((model.phase, model.frames), (KeyModelPhase::Tracking, 10));
    assert_eq!(learned.key_color, KeyColor::new(0, 150, 70));
    assert!(!learned.calibrated);
    // Frames after the first were keyed by what the ones before showed, and the world knows
    // the key in force.
    let submitted = dome.fake.submitted();
    assert_eq!(submitted[0].key_color, GREEN);
    assert_eq!(submitted[9].key_color, KeyColor::new(0, 150, 70));
    assert_eq!(dome.state.users()[0].1.key_color, KeyColor::new(0, 150, 70));

    // set_key starts the model afresh from the key it gives.
    client.send(&ClientMessage::SetKey(KeyUpdate {
        similarity: Some(0.25),
        ..KeyUpdate::default()
    }));
    match client.message().await {
        ServerMessage::Key { key } => {
            let model = key.model.expect("model");
            assert_eq!((model.phase, model.frames), (KeyModelPhase::Seeded, 0));
            assert_eq!(key.key_color, KeyColor::new(0, 150, 70));
        }
        other => panic!("expected the key, got {other:?}"),
    }
}

#[tokio::test(start_paused = true)]
async fn each_frame_reports_how_much_of_it_the_key_found_ambiguous() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    let ambiguous = |header: &RenderedFrameHeader| header.stage(Stage::AmbiguousPpm);
    // Before any frame has shown the cloth, nothing says what is unlike it.
    let cloth = [0u8, 150, 70, 255].repeat((W * H) as usize);
    client.send_binary(header(1, pose()).encode_message(&cloth));
    assert_eq!(
        ambiguous(&client.frame().await.0),
        Some(AMBIGUITY_NOT_MEASURED)
    );
    client.send_binary(header(2, pose()).encode_message(&cloth));
    assert_eq!(ambiguous(&client.frame().await.0), Some(0), "bare cloth");
    // A jacket of a green near the cloth's, which the key takes for cloth, over pixels 8..24
    // x 6..18: 4 x 3 of the frame's 8 x 6 samples, of which all but the corners have most of
    // their neighbours in it. 8 of 48.
    let mut jacket = cloth.clone();
    for y in 6..18 {
        for x in 8..24 {
            let i = ((y * W + x) * 4) as usize;
            jacket[i..i + 3].copy_from_slice(&[0, 150, 40]);
        }
    }
    client.send_binary(header(3, pose()).encode_message(&jacket));
    assert_eq!(ambiguous(&client.frame().await.0), Some(166_667));
    // The operator's list of users has the latest.
    let latest = dome.state.users()[0].1.stats.ambiguous;
    assert_eq!(latest, Some(8.0 / 48.0));
    // Measured frames go to the metrics; the one before the cloth was seen does not.
    let metrics = dome.state.metrics.render();
    assert!(
        metrics.contains("mrdome_key_ambiguous_fraction_count 2"),
        "{metrics}"
    );
    assert!(metrics.contains("mrdome_key_ambiguous_fraction_bucket{le=\"0.001\"} 1"));
}

#[tokio::test(start_paused = true)]
async fn set_color_transfer_is_echoed_and_carried_by_the_next_frames() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    let update = ColorTransferUpdate {
        variance_blend: Some(0.25),
        stride: Some(4),
        per_object: Some(true),
        ..Default::default()
    };
    client.send(&ClientMessage::SetColorTransfer(update));
    let settings = match client.message().await {
        ServerMessage::ColorTransfer { color_transfer, .. } => color_transfer,
        other => panic!("expected the colour transfer, got {other:?}"),
    };
    assert_eq!((settings.variance_blend, settings.stride), (0.25, 4));
    assert!(settings.per_object, "the user's own switch");
    client.send_frame(1, pose());
    client.frame().await;
    assert_eq!(dome.fake.submitted()[0].color_transfer, settings);
    client.send_text(r#"{"type":"set_color_transfer","stride":0}"#);
    assert_eq!(client.error().await.code, ErrorCode::BadMessage);
}

#[tokio::test(start_paused = true)]
async fn set_output_switches_between_raw_and_jpeg_frames() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    client.send_frame(1, pose());
    let (header, payload) = client.frame().await;
    assert_eq!(
        (header.format, header.width, header.height),
        (PixelFormat::Rgba8, W, H)
    );
    assert_eq!(header.capture_time_us, 16_667, "the capture time is echoed");
    let mut expected = Vec::new();
    FakeBackend::pixels(1, W, H, &mut expected);
    assert_eq!(payload, expected);

    let jpeg = OutputFormat::Jpeg { quality: 80 };
    client.send(&ClientMessage::SetOutput { output: jpeg });
    assert_eq!(
        client.message().await,
        ServerMessage::Output { output: jpeg }
    );
    client.send_frame(2, pose());
    let (header, payload) = client.frame().await;
    assert_eq!((header.format, header.sequence), (PixelFormat::Jpeg, 2));
    assert!(payload.starts_with(&[0xFF, 0xD8]), "a JPEG");
    assert_eq!(header.payload_len as usize, payload.len());
    assert_eq!(dome.state.metrics.frames_sent.get(), 2);
}

#[tokio::test(start_paused = true)]
async fn set_light_and_remove_light_change_the_shared_lights() {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, welcome) = dome.join_as("ann", OPERATOR).await;
    assert_eq!(welcome.role, Some(Role::Operator));
    let spot: LightSpec = serde_json::from_str(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    )
    .expect("a spot");
    ann.send(&ClientMessage::SetLight {
        light: spot.clone(),
    });
    assert_eq!(light_ids(&lights(&mut ann).await), ["lamp", "spot"]);
    ann.send(&ClientMessage::RemoveLight { id: "lamp".into() });
    assert_eq!(light_ids(&lights(&mut ann).await), ["spot"]);

    ann.send(&ClientMessage::RemoveLight {
        id: "nothing".into(),
    });
    let error = ann.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(
        error.message.starts_with("the lights are unchanged"),
        "{}",
        error.message
    );
    let current = dome.world("demo").lights.current();
    assert_eq!(light_ids(&current), ["spot"]);

    // A flashlight's id is a user's, not the session's: neither set nor removed by hand.
    let mut torch = spot;
    if let LightSpec::Spot { id, .. } = &mut torch {
        *id = "flashlight-99".into();
    }
    ann.send(&ClientMessage::SetLight { light: torch });
    let error = ann.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(
        error.message.contains("set_flashlight"),
        "{}",
        error.message
    );
    ann.send(&ClientMessage::RemoveLight {
        id: "flashlight-99".into(),
    });
    assert_eq!(ann.error().await.code, ErrorCode::BadMessage);
    assert_eq!(light_ids(&dome.world("demo").lights.current()), ["spot"]);

    // Any role may list the lights, and listing changes nothing.
    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    wall.send(&ClientMessage::GetLights {});
    assert_eq!(light_ids(&lights(&mut wall).await), ["spot"]);
    ann.send(&ClientMessage::GetLights {});
    assert_eq!(light_ids(&lights(&mut ann).await), ["spot"]);
    assert_eq!(light_ids(&dome.world("demo").lights.current()), ["spot"]);
}

#[tokio::test(start_paused = true)]
async fn a_hello_before_the_worlds_are_made_is_refused_with_the_reason() {
    let dome = Dome::unserved();
    let mut client = dome.connect();
    client.send(&ClientMessage::Hello(Hello::new("demo", "early", GREEN)));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::Internal);
    assert!(
        error.message.contains("still starting"),
        "{}",
        error.message
    );
    assert!(dome.state.users().is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_flashlight_follows_its_user_and_goes_when_they_do() {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, welcome) = dome.join("ann").await;
    let id = format!("flashlight-{}", welcome.user_id);
    let on: Flashlight = serde_json::from_str(r#"{"on":true}"#).expect("flashlight");
    // No pose yet: on, but placed with the first pose.
    ann.send(&ClientMessage::SetFlashlight(on));
    assert_eq!(light_ids(&lights(&mut ann).await), ["lamp"]);
    ann.send(&ClientMessage::Pose {
        pose: pose(),
        capture_time_us: 0,
    });
    ann.sync(1).await;
    let spot_at = |dome: &Dome| {
        dome.world("demo")
            .lights
            .current()
            .into_iter()
            .find_map(|l| match l {
                LightSpec::Spot {
                    id: i, position, ..
                } if i == id => Some(position),
                _ => None,
            })
    };
    assert_eq!(spot_at(&dome), Some(pose().position));
    // It moves with the next frame's pose.
    let moved = pose_from([1.0, 1.5, 2.0], [0.0, 0.35, 0.0]);
    ann.send_frame(1, moved);
    ann.frame().await;
    assert_eq!(spot_at(&dome), Some(moved.position));
    // Off, and on again, and then the user leaves: it goes with them.
    let off = Flashlight { on: false, ..on };
    ann.send(&ClientMessage::SetFlashlight(off));
    assert_eq!(light_ids(&lights(&mut ann).await), ["lamp"]);
    ann.send(&ClientMessage::SetFlashlight(on));
    assert_eq!(light_ids(&lights(&mut ann).await), ["lamp", id.as_str()]);
    ann.send(&ClientMessage::Bye {});
    ann.closed().await;
    assert_eq!(spot_at(&dome), None);
}

#[tokio::test(start_paused = true)]
async fn pick_needs_a_pose_and_finds_what_the_camera_looks_at() {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, _) = dome.join("ann").await;
    ann.send(&ClientMessage::Pick { pixel: None });
    let error = ann.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(error.message.contains("pose first"), "{}", error.message);

    ann.send(&ClientMessage::Pose {
        pose: pose_from([0.0, 0.25, 3.0], [0.0, 0.25, 0.0]),
        capture_time_us: 0,
    });
    ann.send(&ClientMessage::Pick { pixel: None });
    match ann.message().await {
        ServerMessage::Picked { hit: Some(hit) } => {
            assert_eq!(hit.id, "box");
            assert!((hit.distance_m - 2.75).abs() < 0.01, "{}", hit.distance_m);
        }
        other => panic!("expected the box, got {other:?}"),
    }
    // Through a corner pixel, above the box: nothing.
    ann.send(&ClientMessage::Pick {
        pixel: Some([0.5, 0.5]),
    });
    assert_eq!(ann.message().await, ServerMessage::Picked { hit: None });
}

// ---- frames ----

#[tokio::test(start_paused = true)]
async fn frames_at_the_rate_limit_all_pass_and_a_burst_over_it_is_cut() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    let max_fps = dome.state.config.limits.max_fps;
    let interval = Duration::from_secs_f64(1.0 / f64::from(max_fps));
    // Two seconds at exactly the cap: every frame is rendered.
    let frames = 2 * max_fps as u64;
    for sequence in 1..=frames {
        dome.clock.advance(interval);
        client.send_frame(sequence, pose());
        assert_eq!(client.frame().await.0.sequence, sequence);
    }
    assert_eq!(dome.state.metrics.dropped_count(DropReason::RateLimited), 0);

    // A burst in one instant: the bucket's allowance passes (a quarter second of frames),
    // the rest are dropped, counted, and not answered.
    let burst = (max_fps / 4.0).max(3.0) as u64;
    dome.clock.advance(Duration::from_secs(1));
    for sequence in 0..burst + 5 {
        client.send_frame(1000 + sequence, pose());
    }
    client.sync(1).await;
    assert_eq!(dome.state.metrics.dropped_count(DropReason::RateLimited), 5);
    assert_eq!(dome.fake.submitted().len() as u64, frames + burst);
    assert_eq!(dome.state.metrics.frames_received.get(), frames + burst);
    // A frame's interval later the next one passes again.
    dome.clock.advance(interval);
    client.send_frame(2000, pose());
    client.sync(2).await;
    assert_eq!(
        dome.fake.submitted().last().map(|s| s.header.sequence),
        Some(2000)
    );
    assert_eq!(
        dome.fake.submitted().last().map(|s| s.received_at),
        Some(dome.clock.now())
    );
}

#[tokio::test(start_paused = true)]
async fn a_newer_frame_replaces_one_waiting_and_failures_are_reported() {
    let dome = Dome::new();
    dome.fake.set_answer(FakeAnswer::Hold);
    let (mut client, _) = dome.join("ann").await;
    for sequence in 1..=3 {
        client.send_frame(sequence, pose());
    }
    client.sync(1).await;
    assert_eq!(dome.state.metrics.dropped_count(DropReason::Replaced), 2);
    dome.fake.release();
    assert_eq!(client.frame().await.0.sequence, 3);

    dome.fake.set_answer(FakeAnswer::Fail {
        code: ErrorCode::Internal,
        message: "the server failed to render this frame".into(),
    });
    client.send_frame(4, pose());
    let error = client.error().await;
    assert_eq!(
        (error.code, error.sequence, error.fatal),
        (ErrorCode::Internal, Some(4), false)
    );
    dome.fake.set_answer(FakeAnswer::Render);
    client.send_frame(5, pose());
    assert_eq!(client.frame().await.0.sequence, 5);
}

/// `pose()` through a 200-degree Kannala-Brandt lens.
fn fisheye_pose() -> Pose {
    Pose {
        lens: Lens::KannalaBrandt {
            fov_degrees: 200.0,
            k: [-0.02, 0.003, -0.0005, 0.00002],
        },
        ..pose()
    }
}

#[tokio::test(start_paused = true)]
async fn a_fisheye_frame_reaches_the_renderer_with_its_lens_and_a_bad_lens_is_refused() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    client.send_frame(1, fisheye_pose());
    let (rendered, _) = client.frame().await;
    assert_eq!(rendered.sequence, 1);
    let submitted = dome.fake.submitted();
    assert_eq!(submitted.len(), 1);
    assert_eq!(submitted[0].header.pose.lens, fisheye_pose().lens);
    assert_eq!(
        submitted[0].header.pose,
        fisheye_pose().validated().expect("valid")
    );
    // A lens without an inverse in its field of view, and an unknown lens model, are the
    // client's to fix: answered, not rendered, and the session goes on.
    let no_inverse = Pose {
        lens: Lens::KannalaBrandt {
            fov_degrees: 150.0,
            k: [-0.3, 0.0, 0.0, 0.0],
        },
        ..pose()
    };
    client.send_frame(2, no_inverse);
    let error = client.error().await;
    assert_eq!((error.code, error.sequence), (ErrorCode::BadPose, Some(2)));
    assert!(error.message.contains("has no inverse"), "{error:?}");
    let mut unknown = header(3, fisheye_pose()).encode_message(&vec![90u8; (W * H * 4) as usize]);
    unknown[84] = 9;
    client.send_binary(unknown);
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::BadHeader);
    assert!(error.message.contains("unknown lens model 9"), "{error:?}");
    client.send_frame(4, pose());
    client.frame().await;
    let submitted = dome.fake.submitted();
    assert_eq!(submitted.len(), 2);
    assert_eq!(submitted[1].header.pose.lens, Lens::Pinhole);
    // A pose message with a lens is tracked with it.
    client.send(&ClientMessage::Pose {
        pose: fisheye_pose(),
        capture_time_us: 5,
    });
    client.sync(6).await;
    assert_eq!(dome.state.poses()[0].1.lens, fisheye_pose().lens);
}

#[tokio::test(start_paused = true)]
async fn bad_binary_headers_get_their_codes_and_the_session_goes_on() {
    let dome = Dome::new();
    let (mut client, _) = dome.join("ann").await;
    let valid = frame(7);
    let with = |offset: usize, bytes: &[u8]| {
        let mut m = valid.clone();
        m[offset..offset + bytes.len()].copy_from_slice(bytes);
        m
    };
    let mut jpeg = header(9, pose());
    jpeg.format = PixelFormat::Jpeg;
    jpeg.payload_len = 64;
    let cases: Vec<(&str, Vec<u8>, ErrorCode)> = vec![
        ("wrong magic", with(0, b"XXXX"), ErrorCode::BadHeader),
        ("truncated", valid[..5].to_vec(), ErrorCode::BadHeader),
        (
            "header version 2",
            with(4, &2u16.to_le_bytes()),
            ErrorCode::UnsupportedVersion,
        ),
        ("unknown pixel format", with(68, &[9]), ErrorCode::BadHeader),
        (
            "zero width",
            with(72, &0u32.to_le_bytes()),
            ErrorCode::BadDimensions,
        ),
        (
            "payload shorter than its length",
            valid[..valid.len() - 10].to_vec(),
            ErrorCode::PayloadMismatch,
        ),
        ("zero quaternion", with(36, &[0u8; 16]), ErrorCode::BadPose),
        (
            "NaN position",
            with(24, &f32::NAN.to_le_bytes()),
            ErrorCode::BadPose,
        ),
    ];
    for (i, (name, bytes, code)) in cases.into_iter().enumerate() {
        client.send_binary(bytes);
        let error = client.error().await;
        assert_eq!(error.code, code, "{name}: {error:?}");
        assert!(!error.fatal, "{name}");
        client.sync(i as u64).await;
    }
    // A JPEG that does not decode is the render side's to refuse; here nothing was rendered.
    assert!(dome.fake.submitted().is_empty());
    client.send_binary(jpeg.encode_message(&[0xAB; 64]));
    client.sync(100).await;
    assert_eq!(dome.fake.submitted().len(), 1);
}

#[tokio::test(start_paused = true)]
async fn oversize_frames_are_refused_and_an_oversize_message_ends_the_session() {
    let dome = Dome::new();
    let (mut client, welcome) = dome.join("ann").await;
    let limits = dome.state.config.limits;
    let mut big = header(8, pose());
    (big.width, big.height) = (limits.max_width, limits.max_height);
    assert!(u64::from(big.width) * u64::from(big.height) > u64::from(limits.max_frame_pixels));
    big.payload_len = 16;
    client.send_binary(big.encode_message(&[0u8; 16]));
    assert_eq!(client.error().await.code, ErrorCode::FrameTooLarge);
    client.sync(1).await;

    // A message over the WebSocket's limit never reaches the session: the socket reports it,
    // and the session closes with 1009 and forgets the user.
    client
        .peer
        .to_session
        .send(Err(MemoryError::Violation(Violation::TooBig)))
        .expect("session reads");
    let close = client.closed().await;
    assert_eq!(
        (close.code, close.reason.as_str()),
        (close::MESSAGE_TOO_BIG, "message too big")
    );
    assert!(dome.state.users().is_empty());
    assert_eq!(dome.fake.left(), vec![welcome.user_id]);

    // Invalid UTF-8 and other breaches of WebSocket close with their codes, joined or not;
    // a read that just fails (the peer gone) sends nothing.
    for (violation, code) in [
        (Violation::InvalidUtf8, close::INVALID_PAYLOAD),
        (Violation::Protocol, close::PROTOCOL_ERROR),
    ] {
        let (joined, _) = dome.join("bob").await;
        for client in [joined, dome.connect()] {
            client
                .peer
                .to_session
                .send(Err(MemoryError::Violation(violation)))
                .expect("session reads");
            assert_eq!(client.closed().await.code, code);
        }
    }
    let (mut client, _) = dome.join("cy").await;
    client
        .peer
        .to_session
        .send(Err(MemoryError::Injected("connection reset".into())))
        .expect("session reads");
    assert!(client.peer.from_session.recv().await.is_none());
    client.ended().await;
}

// ---- peers that answer nothing or read slowly ----

#[tokio::test(start_paused = true)]
async fn the_server_pings_and_closes_a_peer_that_answers_nothing() {
    let dome = Dome::new();
    let limits = dome.state.config.connections.clone();
    let (mut client, _) = dome.join("ann").await;
    // A peer that answers each ping stays as long as it does.
    for _ in 0..6 {
        let Message::Ping(payload) = client.recv().await else {
            panic!("expected a ping")
        };
        client.send_message(Message::Pong(payload));
    }
    // Silent, it is closed once the peer timeout has passed since it last said anything.
    let silent = tokio::time::Instant::now();
    let close = loop {
        match client.recv().await {
            Message::Ping(_) => {}
            Message::Close(Some(frame)) => break frame,
            other => panic!("expected pings, then a close, got {other:?}"),
        }
    };
    assert_eq!(close.code, close::PEER_TIMEOUT);
    let waited = silent.elapsed();
    assert!(
        waited >= limits.peer_timeout && waited <= limits.peer_timeout + limits.ping_interval,
        "closed after {waited:?} of silence"
    );
    assert_eq!(dome.state.metrics.refused_count(Refusal::PeerTimeout), 1);
    client.ended().await;
    assert!(dome.state.users().is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_peer_that_reads_slowly_gets_the_newest_frames_then_is_closed_and_others_are_not() {
    let mut file = config();
    file.connections.slow_client_close_s = 2.0;
    let dome = Dome::with(file.validate().expect("valid"));
    let limit = dome.state.config.connections.slow_client_close;
    // A peer whose socket takes one message and then waits for it to read.
    let fake = Arc::clone(&dome.fake);
    let mut slow = dome.connect_holding(1, move || Some(fake));
    let key = DEFAULT_PALETTE[DEFAULT_PALETTE.len() - 1];
    let hello = Hello::new("demo", "slow", key).with_output(OutputFormat::Rgba8);
    slow.send(&ClientMessage::Hello(hello));
    assert!(matches!(slow.message().await, ServerMessage::Welcome(_)));
    let (mut fast, _) = dome.join("fast").await;
    // 10 frames a second each; the slow one reads nothing.
    let step = Duration::from_millis(100);
    let mut fast_frames = 0;
    let mut sequence = 0;
    loop {
        sequence += 1;
        assert!(sequence < 100, "the slow peer was never closed");
        slow.send_frame(sequence, pose());
        fast.send_frame(sequence, pose());
        assert_eq!(fast.frame().await.0.sequence, sequence);
        fast_frames += 1;
        dome.clock.advance(step);
        tokio::time::sleep(step).await;
        if dome.state.metrics.refused_count(Refusal::SlowClient) == 1 {
            break;
        }
    }
    // It fell behind at its third frame and was closed once it had been behind for the limit.
    let behind_frames = u64::try_from(limit.as_millis() / step.as_millis()).expect("small");
    assert!(
        (behind_frames..=behind_frames + 3).contains(&(sequence - 2)),
        "closed at frame {sequence}"
    );
    assert!(dome.state.metrics.dropped_count(DropReason::Backlog) >= behind_frames);
    // What it reads now: the frame its socket held, the newest one the writer had taken, and
    // the close, ahead of any frame still waiting.
    let mut seen = Vec::new();
    let close = loop {
        match slow.recv().await {
            Message::Binary(bytes) => {
                seen.push(
                    RenderedFrame::parse(&bytes)
                        .expect("a frame")
                        .header
                        .sequence,
                );
            }
            Message::Close(Some(frame)) => break frame,
            other => panic!("expected frames, then the close, got {other:?}"),
        }
    };
    assert_eq!(close.code, close::TOO_SLOW);
    assert!(
        seen.len() <= 2 && seen.windows(2).all(|w| w[0] < w[1]),
        "{seen:?}"
    );
    slow.ended().await;
    // The other user never missed a frame and is still served.
    assert_eq!(fast_frames, sequence);
    fast.sync(1).await;
    assert_eq!(dome.state.users().len(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_peer_whose_pong_waits_behind_its_unread_frames_is_closed_as_slow() {
    let mut file = config();
    file.connections.ping_interval_s = 0.5;
    file.connections.slow_client_close_s = 2.0;
    let dome = Dome::with(file.validate().expect("valid"));
    let (mut late, _) = dome.join("late").await;
    let (mut prompt, _) = dome.join("prompt").await;
    // Both take every frame at once (their sockets never fill), but only `prompt` answers the
    // server's pings as it reads: `late`'s pong would come after frames it has not read.
    let step = Duration::from_millis(100);
    let mut sequence = 0;
    let close = 'run: loop {
        sequence += 1;
        assert!(sequence < 100, "the late reader was never closed");
        late.send_frame(sequence, pose());
        prompt.send_frame(sequence, pose());
        dome.clock.advance(step);
        tokio::time::sleep(step).await;
        for (client, answers) in [(&mut late, false), (&mut prompt, true)] {
            while let Ok(message) = client.peer.from_session.try_recv() {
                match message {
                    Message::Ping(payload) if answers => {
                        client.send_message(Message::Pong(payload));
                    }
                    Message::Close(Some(frame)) => break 'run frame,
                    _ => {}
                }
            }
        }
    };
    assert_eq!(close.code, close::TOO_SLOW);
    // A ping goes out within 0.5 s; unanswered with frames after it for 2 s, it is too slow.
    assert!((20..=30).contains(&sequence), "closed at frame {sequence}");
    assert_eq!(dome.state.metrics.refused_count(Refusal::SlowClient), 1);
    // The connection lingers until the peer answers the close (it reads, only slowly).
    late.peer.to_session.send(Ok(Message::Close(None))).ok();
    late.ended().await;
    prompt.sync(1).await;
    assert_eq!(dome.state.users().len(), 1);
}

// ---- environment captures ----

fn uniform_capture(capture_time_us: u64, radiance: [f32; 3]) -> Vec<u8> {
    let (w, h) = (64, 32);
    EnvironmentFrameHeader::rgb32f_message(capture_time_us, w, h, &vec![radiance; (w * h) as usize])
}

#[tokio::test(start_paused = true)]
async fn environment_captures_are_projected_published_and_rate_limited() {
    let dome = Dome::new();
    let (mut client, _) = dome.join_as("ann", CAPTURE).await;
    // A scene without environment light refuses them.
    client.send_binary(uniform_capture(1, [1.0; 3]));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::BadMessage);
    assert!(
        error.message.contains("no environment light"),
        "{}",
        error.message
    );

    // A scene with environment light (order 2, no window) takes them.
    let coefficients = vec![[0.5f64; 3]; 9];
    let json = serde_json::json!({
        "name": "lit",
        "environment": { "coefficients": coefficients, "window": "none" },
    });
    let scene = Scene::from_json_str(&json.to_string(), Path::new(".")).expect("scene");
    let dome = Dome::serving(&scene);
    assert_eq!(
        dome.world("demo").projection(),
        Some(Projection {
            order: 2,
            window: Window::None,
            intensity: 1.0,
            points: None,
        })
    );
    let (mut client, _) = dome.join_as("ann", CAPTURE).await;
    client.send_binary(uniform_capture(1_000, [2.0; 3]));
    match client.message().await {
        ServerMessage::Environment {
            capture_time_us,
            order,
            coefficients,
        } => {
            assert_eq!((capture_time_us, order, coefficients.len()), (1_000, 2, 9));
            // A uniform 2 has L00 = 2 sqrt(4 pi).
            let l00 = 2.0 * (4.0 * std::f32::consts::PI).sqrt();
            assert!(
                (coefficients[0][0] / l00 - 1.0).abs() < 0.01,
                "{:?}",
                coefficients[0]
            );
        }
        other => panic!("expected the environment, got {other:?}"),
    }
    let mut seen = 0;
    assert!(
        dome.world("demo")
            .environment()
            .newer_than(&mut seen)
            .is_some(),
        "published"
    );

    // A NaN texel: refused, nothing published.
    let mut texels = vec![[1.0f32; 3]; 64 * 32];
    texels[100][1] = f32::NAN;
    client.send_binary(EnvironmentFrameHeader::rgb32f_message(
        2_000, 64, 32, &texels,
    ));
    let error = client.error().await;
    assert_eq!(error.code, ErrorCode::UndecodableImage);
    assert!(error.message.contains("NaN"), "{}", error.message);
    assert!(
        dome.world("demo")
            .environment()
            .newer_than(&mut seen)
            .is_none()
    );

    // A malformed header gets the frame codes.
    let mut short = uniform_capture(3_000, [1.0; 3]);
    short.truncate(short.len() - 4);
    client.send_binary(short);
    assert_eq!(client.error().await.code, ErrorCode::PayloadMismatch);

    // The bucket (3 at once, 10 a second) has one capture left: then they are refused, until
    // the clock moves.
    let mut answers = Vec::new();
    for i in 0..3 {
        client.send_binary(uniform_capture(4_000 + i, [1.0; 3]));
        answers.push(client.message().await);
    }
    assert!(
        matches!(answers[0], ServerMessage::Environment { .. }),
        "{answers:?}"
    );
    for answer in &answers[1..] {
        assert!(
            matches!(answer, ServerMessage::Error(e) if e.code == ErrorCode::RateLimited),
            "{answer:?}"
        );
    }
    dome.clock.advance(Duration::from_millis(100));
    client.send_binary(uniform_capture(5_000, [1.0; 3]));
    assert!(matches!(
        client.message().await,
        ServerMessage::Environment { .. }
    ));
}

// ---- sessions are worlds apart ----

/// Two open sessions, `north` and `south`, each serving `scene` in a world of its own.
fn two_domes(scene: &Scene) -> Dome {
    let session = |name: &str| SessionConfig {
        operator_token: Some(OPERATOR.into()),
        capture_token: Some(CAPTURE.into()),
        ..SessionConfig::named(name)
    };
    let config = FileConfig {
        sessions: vec![session("north"), session("south")],
        ..config()
    };
    Dome::with_scene(
        config.validate().expect("valid config"),
        Arc::new(scene.clone()),
    )
}

async fn join_session(dome: &Dome, session: &str, name: &str, token: &str) -> Client {
    let mut client = dome.connect();
    let hello = Hello::new(session, name, GREEN)
        .with_output(OutputFormat::Rgba8)
        .with_token(token);
    client.send(&ClientMessage::Hello(hello));
    match client.message().await {
        ServerMessage::Welcome(welcome) => assert_eq!(welcome.session, session),
        other => panic!("expected a welcome, got {other:?}"),
    }
    client
}

#[tokio::test(start_paused = true)]
async fn nothing_a_user_does_in_one_session_reaches_another() {
    let dome = two_domes(&lamp_room());
    let mut ann = join_session(&dome, "north", "ann", OPERATOR).await;
    let mut bo = join_session(&dome, "south", "bo", OPERATOR).await;
    let (north, south) = (dome.world("north"), dome.world("south"));

    // Ann's lights are north's; south keeps the scene's own.
    let spot: LightSpec = serde_json::from_str(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    )
    .expect("a spot");
    ann.send(&ClientMessage::SetLight { light: spot });
    assert_eq!(light_ids(&lights(&mut ann).await), ["lamp", "spot"]);
    assert_eq!(light_ids(&south.lights.current()), ["lamp"]);
    // Bo, south's operator, cannot remove a light that is not in his world.
    bo.send(&ClientMessage::RemoveLight { id: "spot".into() });
    assert_eq!(bo.error().await.code, ErrorCode::BadMessage);
    assert_eq!(light_ids(&north.lights.current()), ["lamp", "spot"]);

    // Ann's flashlight and pose stay in north: south's renderer sees neither.
    let on: Flashlight = serde_json::from_str(r#"{"on":true}"#).expect("flashlight");
    ann.send(&ClientMessage::SetFlashlight(on));
    lights(&mut ann).await;
    ann.send(&ClientMessage::Pose {
        pose: pose(),
        capture_time_us: 0,
    });
    ann.sync(1).await;
    assert_eq!(north.poses().len(), 1);
    assert!(south.poses().is_empty(), "Ann is no imposter in south");
    assert_eq!(light_ids(&south.lights.current()), ["lamp"]);
    assert_eq!(north.lights.current().len(), 3, "lamp, spot, flashlight");

    // Each world lists its own users; the server lists both.
    let names = |world: &World| -> Vec<String> {
        world.user_list().into_iter().map(|(_, u)| u.name).collect()
    };
    assert_eq!(
        (names(&north), names(&south)),
        (vec!["ann".to_owned()], vec!["bo".to_owned()])
    );
    assert_eq!(dome.state.users().len(), 2);

    // Frames go to the render side tagged with their user's world.
    ann.send_frame(1, pose());
    bo.send_frame(1, pose());
    ann.frame().await;
    bo.frame().await;
    let worlds: Vec<(u64, u64)> = dome
        .fake
        .submitted()
        .iter()
        .map(|s| (s.user, s.world))
        .collect();
    assert_eq!(worlds.len(), 2);
    let world_of = |name: &str| {
        let id = dome
            .state
            .users()
            .into_iter()
            .find(|(_, u)| u.name == name)
            .expect("a connected user")
            .0;
        worlds
            .iter()
            .find(|(user, _)| *user == id)
            .expect("their frame was submitted")
            .1
    };
    assert_eq!((world_of("ann"), world_of("bo")), (north.id, south.id));

    // When Ann leaves, her flashlight leaves north; south never had it.
    ann.send(&ClientMessage::Bye {});
    ann.closed().await;
    assert_eq!(light_ids(&north.lights.current()), ["lamp", "spot"]);
    assert_eq!(names(&south), ["bo"]);
}

#[tokio::test(start_paused = true)]
async fn environment_captures_light_only_their_own_session() {
    let coefficients = vec![[0.5f64; 3]; 9];
    let json = serde_json::json!({
        "name": "lit",
        "environment": { "coefficients": coefficients, "window": "none" },
    });
    let scene = Scene::from_json_str(&json.to_string(), Path::new(".")).expect("scene");
    let dome = two_domes(&scene);
    let mut ann = join_session(&dome, "north", "ann", CAPTURE).await;
    ann.send_binary(uniform_capture(1_000, [2.0; 3]));
    assert!(matches!(
        ann.message().await,
        ServerMessage::Environment { .. }
    ));
    let (mut north_seen, mut south_seen) = (0, 0);
    assert!(
        dome.world("north")
            .environment()
            .newer_than(&mut north_seen)
            .is_some()
    );
    assert!(
        dome.world("south")
            .environment()
            .newer_than(&mut south_seen)
            .is_none()
    );
}

// ---- roles and key colours ----

#[tokio::test(start_paused = true)]
async fn a_visitors_shared_edits_are_forbidden_and_change_nothing() {
    let dome = Dome::serving(&lamp_room());
    let (mut visitor, welcome) = dome.join("ann").await;
    assert_eq!(
        (welcome.protocol_version, welcome.role),
        (PROTOCOL_VERSION, Some(Role::Visitor))
    );
    let spot: LightSpec = serde_json::from_str(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    )
    .expect("a spot");
    visitor.send(&ClientMessage::SetLight { light: spot });
    let error = visitor.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::Forbidden, false));
    assert!(error.message.contains("set_light"), "{}", error.message);
    visitor.send(&ClientMessage::RemoveLight { id: "lamp".into() });
    assert_eq!(visitor.error().await.code, ErrorCode::Forbidden);
    assert_eq!(light_ids(&dome.world("demo").lights.current()), ["lamp"]);
    // Environment captures are the capture clients' (and the operator's).
    visitor.send_binary(uniform_capture(1, [1.0; 3]));
    assert_eq!(visitor.error().await.code, ErrorCode::Forbidden);
    // What is the visitor's own still works, and the session goes on.
    let on: Flashlight = serde_json::from_str(r#"{"on":true}"#).expect("flashlight");
    visitor.send(&ClientMessage::SetFlashlight(on));
    assert_eq!(light_ids(&lights(&mut visitor).await), ["lamp"]);
    visitor.sync(1).await;
}

#[tokio::test(start_paused = true)]
async fn displays_and_capture_clients_send_no_camera() {
    let dome = Dome::new();
    for (token, role) in [(DISPLAY, Role::Display), (CAPTURE, Role::Capture)] {
        let (mut client, welcome) = dome.join_as(role.as_str(), token).await;
        assert_eq!(welcome.role, Some(role));
        client.send_frame(7, pose());
        let error = client.error().await;
        assert_eq!(
            (error.code, error.sequence, error.fatal),
            (ErrorCode::Forbidden, Some(7), false)
        );
        client.send(&ClientMessage::Pose {
            pose: pose(),
            capture_time_us: 0,
        });
        assert_eq!(client.error().await.code, ErrorCode::Forbidden);
        client.sync(1).await;
    }
    assert!(
        dome.fake.submitted().is_empty(),
        "no frame reached the renderer"
    );
    assert!(dome.state.poses().is_empty());
}

/// A version-1 hello as a version-1 client writes it.
fn v1_hello(name: &str, key: KeyColor, token: Option<&str>) -> Hello {
    Hello {
        protocol_version: 1,
        token: token.map(str::to_owned),
        ..Hello::new("demo", name, key).with_output(OutputFormat::Rgba8)
    }
}

#[tokio::test(start_paused = true)]
async fn a_version_1_client_joins_as_a_visitor_and_hears_only_version_1_codes() {
    let dome = Dome::serving(&lamp_room());
    // Even with the operator's token: version 1 knows no roles.
    let mut old = dome.connect();
    old.send(&ClientMessage::Hello(v1_hello(
        "old",
        GREEN,
        Some(OPERATOR),
    )));
    let welcome = match old.message().await {
        ServerMessage::Welcome(welcome) => welcome,
        other => panic!("expected a welcome, got {other:?}"),
    };
    assert_eq!((welcome.protocol_version, welcome.role), (1, None));
    let json = ServerMessage::Welcome(welcome).to_json();
    assert!(!json.contains("role"), "a version-1 welcome: {json}");
    assert_eq!(dome.state.users()[0].1.role, Role::Visitor);
    // It streams.
    old.send_frame(1, pose());
    assert_eq!(old.frame().await.0.sequence, 1);
    // A shared edit is refused in version 1's words.
    let spot: LightSpec = serde_json::from_str(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    )
    .expect("a spot");
    old.send(&ClientMessage::SetLight { light: spot });
    let error = old.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::BadMessage, false));
    assert_eq!(light_ids(&dome.world("demo").lights.current()), ["lamp"]);
    // A key conflict in its handshake is a bad_handshake.
    let mut second = dome.connect();
    second.send(&ClientMessage::Hello(v1_hello("second", GREEN, None)));
    let error = second.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::BadHandshake, true));
    assert_eq!(second.closed().await.code, close::BAD_REQUEST);
}

#[tokio::test(start_paused = true)]
async fn a_key_colour_near_another_users_is_refused_and_a_distinct_one_joins() {
    let dome = Dome::new();
    let (mut ann, _) = dome.join("ann").await; // green
    let near_green = KeyColor::new(20, 210, 80);
    let mut bo = dome.connect();
    bo.send(&ClientMessage::Hello(Hello::new("demo", "bo", near_green)));
    let error = bo.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::KeyConflict, true));
    assert!(error.message.contains("ann"), "{}", error.message);
    // It names the nearest free palette colour: not green, which Ann has.
    let named = error
        .message
        .split("palette is ")
        .nth(1)
        .expect("a free colour is named");
    let free = DEFAULT_PALETTE
        .iter()
        .find(|c| named.starts_with(&c.to_string()))
        .expect("a palette colour");
    assert_ne!(*free, GREEN);
    assert_eq!(bo.closed().await.code, close::BAD_REQUEST);
    assert_eq!(dome.state.users().len(), 1);

    // The colour it named joins.
    let mut bo = dome.connect();
    bo.send(&ClientMessage::Hello(Hello::new("demo", "bo", *free)));
    assert!(matches!(bo.message().await, ServerMessage::Welcome(_)));
    // set_key is held to it too: Bo may not take Ann's green, and keeps his key.
    bo.send(&ClientMessage::SetKey(KeyUpdate {
        key_color: Some(near_green),
        ..KeyUpdate::default()
    }));
    let error = bo.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::KeyConflict, false));
    let bo_info = dome
        .state
        .users()
        .into_iter()
        .find(|(_, u)| u.name == "bo")
        .expect("bo is in")
        .1;
    assert_eq!(bo_info.key_color, *free);
    // A display's key colour counts for nothing.
    let (_wall, welcome) = dome.join_as("wall", DISPLAY).await;
    assert_eq!(welcome.role, Some(Role::Display));
    ann.sync(1).await;
}

// ---- the operator API ----

/// An operator API request to `dome` as `method path` with the bearer `token` and JSON `body`;
/// the status and the JSON answer (`Null` for an empty one).
async fn api(
    dome: &Dome,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, serde_json::Value) {
    use tower::ServiceExt;
    let mut request = axum::http::Request::builder().method(method).uri(path);
    if let Some(token) = token {
        request = request.header("authorization", format!("Bearer {token}"));
    }
    if !body.is_empty() {
        request = request.header("content-type", "application/json");
    }
    let request = request
        .body(axum::body::Body::from(body.to_owned()))
        .expect("a request");
    let response = crate::http::app(Arc::clone(&dome.state))
        .oneshot(request)
        .await
        .expect("the router answers");
    let status = response.status().as_u16();
    let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
        .await
        .expect("a body");
    let json = if bytes.is_empty() {
        serde_json::Value::Null
    } else {
        serde_json::from_slice(&bytes).unwrap_or_else(|_| {
            serde_json::Value::String(String::from_utf8_lossy(&bytes).into_owned())
        })
    };
    (status, json)
}

/// The error code of an API refusal, checking that its body is the JSON error.
fn api_error(answer: &(u16, serde_json::Value)) -> (u16, &str) {
    let code = answer.1["error"]["code"]
        .as_str()
        .unwrap_or_else(|| panic!("a JSON error body, got {}", answer.1));
    assert!(answer.1["error"]["message"].is_string(), "{}", answer.1);
    (answer.0, code)
}

#[tokio::test(start_paused = true)]
async fn the_openapi_document_lists_every_route_and_every_route_is_served() {
    let document = crate::api::openapi();
    let json = serde_json::to_value(&document).expect("serialises");
    let mut listed: Vec<String> = Vec::new();
    for (path, item) in json["paths"].as_object().expect("paths") {
        for method in item.as_object().expect("an item").keys() {
            listed.push(format!("{} {path}", method.to_uppercase()));
        }
    }
    listed.sort();
    let expected = [
        "DELETE /api/v1/sessions/{session}/lights/{id}",
        "DELETE /api/v1/sessions/{session}/phantoms/{id}",
        "DELETE /api/v1/sessions/{session}/users/{id}",
        "GET /api/v1/openapi.json",
        "GET /api/v1/sessions",
        "GET /api/v1/sessions/{session}/lights",
        "GET /api/v1/sessions/{session}/phantoms",
        "GET /api/v1/sessions/{session}/scene",
        "GET /api/v1/sessions/{session}/show",
        "GET /api/v1/sessions/{session}/state",
        "GET /api/v1/sessions/{session}/users",
        "GET /api/v1/sessions/{session}/vehicle",
        "POST /api/v1/sessions/{session}/tokens",
        "PUT /api/v1/sessions/{session}/lights/{id}",
        "PUT /api/v1/sessions/{session}/phantoms/{id}",
        "PUT /api/v1/sessions/{session}/scene",
        "PUT /api/v1/sessions/{session}/show",
        "PUT /api/v1/sessions/{session}/state",
        "PUT /api/v1/sessions/{session}/vehicle",
    ];
    assert_eq!(listed, expected);
    assert!(json["components"]["securitySchemes"]["operator_token"].is_object());
    // Each listed route is routed: with no token it is refused by the API (401), never
    // unknown to the router (404 with no JSON body) or to the method (405).
    let dome = Dome::new();
    for route in &listed {
        let (method, path) = route.split_once(' ').expect("method and path");
        let path = path.replace("{session}", "demo").replace("{id}", "1");
        let answer = api(&dome, method, &path, None, "").await;
        if path.ends_with("openapi.json") {
            assert_eq!(answer.0, 200);
            assert_eq!(answer.1, json, "the served document is the generated one");
        } else {
            assert_eq!(api_error(&answer), (401, "unauthorized"), "{route}");
        }
    }
}

#[tokio::test(start_paused = true)]
async fn the_api_refuses_bad_requests_with_a_json_error_and_changes_nothing() {
    let dome = Dome::serving(&lamp_room());
    let before = dome.world("demo").lights.current();
    // No token, a wrong token, a visitor's idea of a token.
    for token in [None, Some("wrong"), Some("s3cret")] {
        let answer = api(&dome, "GET", "/api/v1/sessions/demo/lights", token, "").await;
        assert_eq!(api_error(&answer), (401, "unauthorized"), "{token:?}");
    }
    // An unknown session, to a caller who operates another.
    let answer = api(
        &dome,
        "GET",
        "/api/v1/sessions/nowhere/users",
        Some(OPERATOR),
        "",
    )
    .await;
    assert_eq!(api_error(&answer), (404, "unknown_session"));
    // A session's operator token does not reach another session.
    let answer = api(
        &dome,
        "GET",
        "/api/v1/sessions/locked/users",
        Some(OPERATOR),
        "",
    )
    .await;
    assert_eq!(api_error(&answer), (401, "unauthorized"));
    // Malformed JSON, an unknown field, a bad lifetime, an oversized body.
    let mint = "/api/v1/sessions/demo/tokens";
    for body in ["{", r#"{"ttl":5}"#, r#"{"ttl_s":"soon"}"#] {
        let answer = api(&dome, "POST", mint, Some(OPERATOR), body).await;
        assert_eq!(api_error(&answer), (400, "bad_request"), "{body}");
    }
    for ttl in ["0", "-5", "1e9"] {
        let body = format!(r#"{{"ttl_s":{ttl}}}"#);
        let answer = api(&dome, "POST", mint, Some(OPERATOR), &body).await;
        assert_eq!(api_error(&answer), (400, "bad_request"), "{body}");
    }
    let huge = format!(r#"{{"ttl_s":1{}}}"#, " ".repeat(crate::api::MAX_BODY_BYTES));
    let answer = api(&dome, "POST", mint, Some(OPERATOR), &huge).await;
    assert_eq!(api_error(&answer), (413, "payload_too_large"));
    // An unknown user.
    let answer = dome.operate("DELETE", "users/99", "").await;
    assert_eq!(api_error(&answer), (404, "unknown_user"));
    assert_eq!(dome.world("demo").lights.current(), before);
}

#[tokio::test(start_paused = true)]
async fn the_api_lists_sessions_and_users_and_removes_a_user() {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, welcome) = dome.join("ann").await;
    let (_wall, _) = dome.join_as("wall", DISPLAY).await;
    ann.send_frame(1, pose());
    ann.frame().await;

    let (status, sessions) = api(&dome, "GET", "/api/v1/sessions", Some(OPERATOR), "").await;
    assert_eq!(status, 200);
    assert_eq!(sessions[0]["name"], "demo");
    assert_eq!(sessions[0]["scene"], "lamp room");
    assert_eq!(sessions[0]["users"], 2);
    assert_eq!(
        sessions.as_array().map(Vec::len),
        Some(1),
        "only the sessions it operates"
    );

    let (status, users) = dome.operate("GET", "users", "").await;
    assert_eq!(status, 200);
    let ann_row = &users[0];
    assert_eq!(ann_row["id"], welcome.user_id);
    assert_eq!(
        (ann_row["name"].as_str(), ann_row["role"].as_str()),
        (Some("ann"), Some("visitor"))
    );
    assert_eq!(ann_row["key_color"], GREEN.to_string());
    assert_eq!(ann_row["frames"], 1);
    assert_eq!(users[1]["role"], "display");

    let (status, lights) = dome.operate("GET", "lights", "").await;
    assert_eq!(status, 200);
    assert_eq!(lights["lights"][0]["id"], "lamp");

    let path = format!("/api/v1/sessions/demo/users/{}", welcome.user_id);
    let (status, _) = api(&dome, "DELETE", &path, Some(OPERATOR), "").await;
    assert_eq!(status, 204);
    let error = ann.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::Removed, true));
    assert_eq!(ann.closed().await.code, close::REMOVED);
    let names: Vec<String> = dome
        .state
        .users()
        .into_iter()
        .map(|(_, u)| u.name)
        .collect();
    assert_eq!(names, ["wall"]);
}

#[tokio::test(start_paused = true)]
async fn a_token_minted_for_one_session_opens_no_other() {
    let dome = Dome::new();
    let body = r#"{"ttl_s":60}"#;
    let (status, _) = api(
        &dome,
        "POST",
        "/api/v1/sessions/locked/tokens",
        Some(OPERATOR),
        body,
    )
    .await;
    assert_eq!(status, 401, "demo's operator does not operate locked");

    let (status, minted) = dome.operate("POST", "tokens", "").await;
    assert_eq!(status, 201);
    assert_eq!(minted["expires_in_s"], 900.0);
    // Minted for demo, it opens nothing in locked.
    let token = minted["token"].as_str().expect("a token").to_owned();
    let hello = Hello::new("locked", "kiosk", GREEN).with_token(&token);
    assert_eq!(
        refused(&dome, hello).await,
        (ErrorCode::Unauthorized, close::UNAUTHORIZED)
    );
}

#[tokio::test(start_paused = true)]
async fn a_minted_token_for_a_locked_session_works_once_then_not_and_not_after_expiry() {
    let config = FileConfig {
        sessions: vec![SessionConfig {
            token: Some("visitors".into()),
            operator_token: Some(OPERATOR.into()),
            ..SessionConfig::named("kiosk")
        }],
        ..config()
    };
    let dome = Dome::with(config.validate().expect("valid config"));
    let token = mint_token(&dome, "kiosk", 60).await;
    let mut kiosk = dome.connect();
    kiosk.send(&ClientMessage::Hello(
        Hello::new("kiosk", "visitor-1", GREEN).with_token(&token),
    ));
    match kiosk.message().await {
        ServerMessage::Welcome(welcome) => assert_eq!(welcome.role, Some(Role::Visitor)),
        other => panic!("expected a welcome, got {other:?}"),
    }
    // Used once: refused the second time.
    let again = Hello::new("kiosk", "visitor-2", DEFAULT_PALETTE[1]).with_token(&token);
    assert_eq!(
        refused(&dome, again).await,
        (ErrorCode::Unauthorized, close::UNAUTHORIZED)
    );
    // Expired: refused, on the server's clock.
    let late = mint_token(&dome, "kiosk", 60).await;
    dome.clock.advance(Duration::from_secs(61));
    let hello = Hello::new("kiosk", "visitor-3", DEFAULT_PALETTE[2]).with_token(&late);
    assert_eq!(
        refused(&dome, hello).await,
        (ErrorCode::Unauthorized, close::UNAUTHORIZED)
    );
    // One still in time works.
    let fresh = mint_token(&dome, "kiosk", 60).await;
    dome.clock.advance(Duration::from_secs(59));
    let mut ok = dome.connect();
    ok.send(&ClientMessage::Hello(
        Hello::new("kiosk", "visitor-4", DEFAULT_PALETTE[3]).with_token(&fresh),
    ));
    assert!(matches!(ok.message().await, ServerMessage::Welcome(_)));
}

#[tokio::test(start_paused = true)]
async fn a_kiosk_link_comes_back_with_its_token_and_as_a_qr_code_and_bad_links_are_refused() {
    let dome = Dome::new();
    let body = r#"{"link":"http://dome.local:8080/?session=demo&station=0,1.3,2.6"}"#;
    let (status, minted) = dome.operate("POST", "tokens", body).await;
    assert_eq!(status, 201, "{minted}");
    let token = minted["token"].as_str().expect("a token");
    let link = minted["link"].as_str().expect("a link");
    assert_eq!(
        link,
        format!("http://dome.local:8080/?session=demo&station=0,1.3,2.6&token={token}")
    );
    let expected = qrcode::QrCode::new(link.as_bytes())
        .expect("a QR code")
        .render::<qrcode::render::svg::Color<'_>>()
        .min_dimensions(240, 240)
        .build();
    assert_eq!(minted["qr_svg"].as_str(), Some(expected.as_str()));
    assert!(expected.contains("<svg"));

    let (_, plain) = dome
        .operate("POST", "tokens", r#"{"link":"https://dome.example/"}"#)
        .await;
    let token = plain["token"].as_str().expect("a token");
    assert_eq!(
        plain["link"],
        format!("https://dome.example/?token={token}")
    );
    let (_, none) = dome.operate("POST", "tokens", "").await;
    assert!(none.get("link").is_none() && none.get("qr_svg").is_none());

    let long = format!(r#"{{"link":"http://dome/{}"}}"#, "a".repeat(2048));
    for body in [
        r#"{"link":"ftp://dome/"}"#,
        r#"{"link":"http://dome/ a"}"#,
        r#"{"link":"http://dome/#x"}"#,
        r#"{"link":"http://dome/?session=demo&token=old"}"#,
        long.as_str(),
    ] {
        let answer = dome.operate("POST", "tokens", body).await;
        assert_eq!(api_error(&answer), (400, "bad_request"), "{body}");
    }
}

/// A visitor token minted by `session`'s operator through the API, valid `ttl_s` seconds.
async fn mint_token(dome: &Dome, session: &str, ttl_s: u32) -> String {
    let path = format!("/api/v1/sessions/{session}/tokens");
    let body = format!(r#"{{"ttl_s":{ttl_s}}}"#);
    let (status, minted) = api(dome, "POST", &path, Some(OPERATOR), &body).await;
    assert_eq!(status, 201, "{minted}");
    minted["token"].as_str().expect("a token").to_owned()
}

// ---- the store ----

fn spot(id: &str, intensity: f32) -> LightSpec {
    LightSpec::Spot {
        id: id.into(),
        position: [0.0, 2.0, 1.0],
        direction: [0.0, -1.0, 0.0],
        color: [1.0; 3],
        intensity,
        beam_degrees: 40.0,
        softness: 0.2,
        radius: None,
        shadows: false,
        real: false,
    }
}

/// `client`'s flashlight, on and placed at [`pose`]; its id.
async fn flashlight_on(client: &mut Client, welcome: &Welcome) -> String {
    let on: Flashlight = serde_json::from_str(r#"{"on":true}"#).expect("flashlight");
    client.send(&ClientMessage::SetFlashlight(on));
    lights(client).await;
    client.send(&ClientMessage::Pose {
        pose: pose(),
        capture_time_us: 0,
    });
    client.sync(77).await;
    format!("flashlight-{}", welcome.user_id)
}

#[tokio::test(start_paused = true)]
async fn an_operators_edit_is_in_the_store_when_its_lights_answer_arrives() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::stored(&lamp_room(), tmp.path());
    let store = Arc::clone(dome.state.store().expect("a store"));
    assert_eq!(
        store.load("demo").expect("reads"),
        None,
        "nothing edited yet"
    );
    let (mut ann, welcome) = dome.join_as("ann", OPERATOR).await;
    // Ann's flashlight is among the world's lights, and never in the store.
    let torch = flashlight_on(&mut ann, &welcome).await;
    assert_eq!(
        store.load("demo").expect("reads"),
        None,
        "a flashlight is no edit"
    );

    ann.send(&ClientMessage::SetLight {
        light: spot("spot", 3.0),
    });
    let answered = lights(&mut ann).await;
    assert_eq!(light_ids(&answered), ["lamp", torch.as_str(), "spot"]);
    let stored = store.load("demo").expect("reads").expect("stored");
    assert_eq!(stored.revision, 1);
    assert_eq!(light_ids(&stored.state.lights), ["lamp", "spot"]);
    assert_eq!(stored.state.lights[1], spot("spot", 3.0));

    // A refused edit, and a light set as it was, store nothing.
    ann.send(&ClientMessage::RemoveLight { id: "none".into() });
    assert_eq!(ann.error().await.code, ErrorCode::BadMessage);
    ann.send(&ClientMessage::SetLight {
        light: spot("spot", 3.0),
    });
    lights(&mut ann).await;
    assert_eq!(
        store.load("demo").expect("reads").map(|s| s.revision),
        Some(1)
    );

    // A removal is the next revision; the export is that state's canonical document.
    ann.send(&ClientMessage::RemoveLight { id: "lamp".into() });
    assert_eq!(light_ids(&lights(&mut ann).await), [torch.as_str(), "spot"]);
    let stored = store.load("demo").expect("reads").expect("stored");
    assert_eq!(stored.revision, 2);
    let only_spot = SharedState {
        scene: Some("lamp room".into()),
        lights: vec![spot("spot", 3.0)],
        ..SharedState::default()
    };
    assert_eq!(stored.state, only_spot);
    assert_eq!(
        store.export("demo").expect("reads"),
        Some(only_spot.to_json().expect("writes"))
    );
    // The other session was never edited.
    assert_eq!(store.load("locked").expect("reads"), None);
}

#[tokio::test(start_paused = true)]
async fn a_new_server_over_the_same_store_restores_the_operators_lights() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let edited = {
        let dome = Dome::stored(&lamp_room(), tmp.path());
        let (mut ann, welcome) = dome.join_as("ann", OPERATOR).await;
        flashlight_on(&mut ann, &welcome).await;
        for light in [spot("a", 1.0), spot("b", 2.0), spot("a", 4.0)] {
            ann.send(&ClientMessage::SetLight { light });
            lights(&mut ann).await;
        }
        ann.send(&ClientMessage::RemoveLight { id: "lamp".into() });
        let last = lights(&mut ann).await;
        // Removed, and set again: drawn last.
        ann.send(&ClientMessage::SetLight {
            light: lamp_room().light_specs[0].clone(),
        });
        let mut last_ids = light_ids(&last)
            .into_iter()
            .map(str::to_owned)
            .collect::<Vec<_>>();
        last_ids.push("lamp".into());
        let answered = lights(&mut ann).await;
        assert_eq!(light_ids(&answered), last_ids);
        ann.send(&ClientMessage::Bye {});
        ann.closed().await;
        crate::world::operator_lights(&answered)
    };
    assert_eq!(light_ids(&edited), ["a", "b", "lamp"]);
    assert_eq!(edited[0], spot("a", 4.0));

    // A new server over the same store: the world starts with the operator's lights, in order,
    // and its next edit is the store's next revision.
    let dome = Dome::stored(&lamp_room(), tmp.path());
    assert_eq!(dome.world("demo").lights.current(), edited);
    assert_eq!(
        dome.world("locked").lights.current(),
        lamp_room().light_specs
    );
    let (mut bo, _) = dome.join_as("bo", OPERATOR).await;
    bo.send(&ClientMessage::RemoveLight { id: "b".into() });
    assert_eq!(light_ids(&lights(&mut bo).await), ["a", "lamp"]);
    let store = dome.state.store().expect("a store");
    assert_eq!(
        store.load("demo").expect("reads").map(|s| s.revision),
        Some(6)
    );
}

#[tokio::test(start_paused = true)]
async fn an_edit_the_store_refuses_is_undone_and_answered_as_internal() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::stored(&lamp_room(), tmp.path());
    let (mut ann, _) = dome.join_as("ann", OPERATOR).await;
    let (mut bo, bo_welcome) = dome.join("bo").await;
    let torch = flashlight_on(&mut bo, &bo_welcome).await;
    // Another writer on the same data directory edits the session behind this server's back:
    // the world's revision is stale, and the store refuses Ann's edit.
    let other = Store::open(tmp.path()).expect("opens");
    other
        .commit("demo", None, &SharedState::default())
        .expect("commits");
    let before = dome.world("demo").lights.current();
    assert_eq!(light_ids(&before), ["lamp", torch.as_str()]);

    ann.send(&ClientMessage::SetLight {
        light: spot("spot", 3.0),
    });
    let error = ann.error().await;
    assert_eq!((error.code, error.fatal), (ErrorCode::Internal, false));
    assert!(
        error.message.starts_with("the lights are unchanged"),
        "{}",
        error.message
    );
    assert!(
        !error.message.contains("revision"),
        "no internals: {}",
        error.message
    );
    assert_eq!(dome.world("demo").lights.current(), before, "undone");
    let stored = other.load("demo").expect("reads").expect("stored");
    assert_eq!((stored.revision, stored.state), (1, SharedState::default()));
    // Nothing else is disturbed: both sessions go on, Bo's flashlight with them.
    ann.sync(1).await;
    bo.send_frame(1, pose());
    bo.frame().await;
    assert_eq!(
        light_ids(&dome.world("demo").lights.current()),
        ["lamp", torch.as_str()]
    );
}

#[tokio::test(start_paused = true)]
async fn stored_lights_that_do_not_fit_the_scene_stop_the_start() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    // Three shadowed point lights take 18 shadow maps: more than fit.
    let cube = |id: &str| LightSpec::Point {
        id: id.into(),
        position: [0.0, 2.0, 0.0],
        color: [1.0; 3],
        intensity: 1.0,
        radius: None,
        shadows: true,
        real: false,
    };
    let too_many = SharedState {
        lights: vec![cube("a"), cube("b"), cube("c")],
        ..SharedState::default()
    };
    Store::open(tmp.path())
        .expect("opens")
        .commit("demo", None, &too_many)
        .expect("commits");
    let store = Arc::new(Store::open(tmp.path()).expect("opens"));
    let config = config().validate().expect("valid config");
    let state = ServerState::with_store(
        config,
        Metrics::new(),
        Arc::new(ManualClock::new()),
        Some(store),
    );
    let err = state
        .serve(&Scenes::from(Arc::new(lamp_room())))
        .expect_err("does not fit");
    assert!(
        matches!(&err, ServeError::Restore { session, revision: 1, .. } if session == "demo"),
        "{err:?}"
    );
    assert!(err.to_string().contains("shadow maps"), "{err}");
    assert!(state.world("demo").is_none(), "nothing is served");
}

// ---- the operator API's edits ----

fn spot_json(id: &str, intensity: &str) -> String {
    format!(
        r#"{{"kind":"spot","id":"{id}","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":{intensity},"beam_degrees":40}}"#
    )
}

#[tokio::test(start_paused = true)]
async fn api_edits_carry_revisions_and_a_stale_one_is_refused_with_the_current() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::stored(&lamp_room(), tmp.path());
    let put = |id: &str, base: Option<u64>| {
        let base = base.map_or(String::new(), |b| format!(r#","base_revision":{b}"#));
        format!(r#"{{"light":{}{base}}}"#, spot_json(id, "3"))
    };
    let (status, lights) = api(
        &dome,
        "PUT",
        "/api/v1/sessions/demo/lights/a",
        Some(OPERATOR),
        &put("a", Some(0)),
    )
    .await;
    assert_eq!(
        (status, lights["revision"].as_u64()),
        (200, Some(1)),
        "{lights}"
    );
    // Two operators each on revision 1: the first lands, the second is told the current one.
    let (status, _) = api(
        &dome,
        "PUT",
        "/api/v1/sessions/demo/lights/b",
        Some(OPERATOR),
        &put("b", Some(1)),
    )
    .await;
    assert_eq!(status, 200);
    let stale = api(
        &dome,
        "PUT",
        "/api/v1/sessions/demo/lights/c",
        Some(OPERATOR),
        &put("c", Some(1)),
    )
    .await;
    assert_eq!(api_error(&stale), (409, "conflict"));
    assert_eq!(stale.1["error"]["current_revision"], 2);
    // Without a base revision, edits of different lights both land.
    for id in ["c", "d"] {
        let (status, _) = api(
            &dome,
            "PUT",
            &format!("/api/v1/sessions/demo/lights/{id}"),
            Some(OPERATOR),
            &put(id, None),
        )
        .await;
        assert_eq!(status, 200);
    }
    let (_, lights) = dome.operate("GET", "lights", "").await;
    let ids: Vec<&str> = lights["lights"]
        .as_array()
        .expect("lights")
        .iter()
        .filter_map(|l| l["id"].as_str())
        .collect();
    assert_eq!(ids, ["lamp", "a", "b", "c", "d"]);
    assert_eq!(lights["revision"], 4);
    // A removal with a stale base changes nothing; with the current one it lands.
    let stale = dome.operate("DELETE", "lights/a?base_revision=3", "").await;
    assert_eq!(api_error(&stale), (409, "conflict"));
    let (status, lights) = dome.operate("DELETE", "lights/a?base_revision=4", "").await;
    assert_eq!((status, lights["revision"].as_u64()), (200, Some(5)));
    // The store has every acknowledged edit: a restart over it restores them.
    let restarted = Dome::stored(&lamp_room(), tmp.path());
    let (_, again) = api(
        &restarted,
        "GET",
        "/api/v1/sessions/demo/lights",
        Some(OPERATOR),
        "",
    )
    .await;
    assert_eq!(again["lights"], lights["lights"]);
    assert_eq!(again["revision"], 5);
}

#[tokio::test(start_paused = true)]
async fn api_edits_refuse_bad_lights_and_change_nothing() {
    let dome = Dome::serving(&lamp_room());
    let before = dome.world("demo").lights.current();
    let path = "/api/v1/sessions/demo/lights/s";
    // Not JSON (NaN is no JSON number), a number past f64; JSON of the wrong shape.
    for intensity in ["NaN", "1e999"] {
        let body = format!(r#"{{"light":{}}}"#, spot_json("s", intensity));
        let answer = api(&dome, "PUT", path, Some(OPERATOR), &body).await;
        assert_eq!(api_error(&answer), (400, "bad_request"), "{intensity}");
    }
    let body = format!(r#"{{"light":{}}}"#, spot_json("s", r#""bright""#));
    let answer = api(&dome, "PUT", path, Some(OPERATOR), &body).await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    // Valid JSON, an invalid light: negative intensity; the path's id not the light's; a
    // flashlight's id.
    let body = format!(r#"{{"light":{}}}"#, spot_json("s", "-1"));
    let answer = api(&dome, "PUT", path, Some(OPERATOR), &body).await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    let body = format!(r#"{{"light":{}}}"#, spot_json("other", "3"));
    assert_eq!(
        api_error(&api(&dome, "PUT", path, Some(OPERATOR), &body).await),
        (400, "bad_request")
    );
    let body = format!(r#"{{"light":{}}}"#, spot_json("flashlight-9", "3"));
    let answer = dome.operate("PUT", "lights/flashlight-9", &body).await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    // Removing a light that is not there.
    let answer = dome.operate("DELETE", "lights/none", "").await;
    assert_eq!(api_error(&answer), (422, "invalid"));
    let answer = dome
        .operate("DELETE", "lights/lamp?base_revision=x", "")
        .await;
    assert_eq!(api_error(&answer), (400, "bad_request"));
    assert_eq!(dome.world("demo").lights.current(), before);
}

#[tokio::test(start_paused = true)]
async fn a_session_state_exports_byte_for_byte_and_imports_back() {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::stored(&lamp_room(), tmp.path());
    let body = format!(r#"{{"light":{}}}"#, spot_json("spot", "3"));
    dome.operate("PUT", "lights/spot", &body).await;
    let export = |dome: &Dome| {
        let dome_state = Arc::clone(&dome.state);
        async move {
            use tower::ServiceExt;
            let request = axum::http::Request::builder()
                .uri("/api/v1/sessions/demo/state")
                .header("authorization", format!("Bearer {OPERATOR}"))
                .body(axum::body::Body::empty())
                .expect("a request");
            let response = crate::http::app(dome_state)
                .oneshot(request)
                .await
                .expect("answers");
            assert_eq!(response.status(), 200);
            axum::body::to_bytes(response.into_body(), 1 << 20)
                .await
                .expect("a body")
        }
    };
    let first = export(&dome).await;
    assert_eq!(export(&dome).await, first, "the same state, the same bytes");
    let exported: serde_json::Value = serde_json::from_slice(&first).expect("JSON");
    assert_eq!(exported["revision"], 1);
    // A restarted server exports the same bytes.
    let restarted = Dome::stored(&lamp_room(), tmp.path());
    assert_eq!(export(&restarted).await, first);

    // Import into a fresh session: the lights replace the scene's; the export then matches
    // but for the revision.
    let other = tempfile::tempdir().expect("a temporary directory");
    let fresh = Dome::stored(&lamp_room(), other.path());
    let import = serde_json::json!({"lights": exported["lights"]}).to_string();
    let (status, lights) = api(
        &fresh,
        "PUT",
        "/api/v1/sessions/demo/state",
        Some(OPERATOR),
        &import,
    )
    .await;
    assert_eq!(
        (status, lights["revision"].as_u64()),
        (200, Some(1)),
        "{lights}"
    );
    assert_eq!(export(&fresh).await, first);
    // A stale import and an invalid one change nothing.
    let stale = serde_json::json!({"revision": 0, "lights": []}).to_string();
    assert_eq!(
        api_error(
            &api(
                &fresh,
                "PUT",
                "/api/v1/sessions/demo/state",
                Some(OPERATOR),
                &stale
            )
            .await
        ),
        (409, "conflict")
    );
    let bad = r#"{"lights":[{"kind":"point","id":"p","position":[0,1,0],"color":[1,1,1],"intensity":-2}]}"#;
    let answer = api(
        &fresh,
        "PUT",
        "/api/v1/sessions/demo/state",
        Some(OPERATOR),
        bad,
    )
    .await;
    assert_eq!(answer.0 / 100, 4, "{}", answer.1);
    assert_eq!(export(&fresh).await, first);
}

mod dome;
mod recorded;
mod stage_edits;
