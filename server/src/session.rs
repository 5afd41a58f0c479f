//! One user's session: handshake, validation of every incoming message, submission of camera
//! frames to the render side, and encoding and sending of the rendered frames.
//!
//! A session runs over any [`Transport`] (the WebSocket, or one in memory) and any
//! [`RenderBackend`] (the render thread, or a fake one), and reads the time from the state's
//! clock. Every error after the handshake is answered with an error message and the session
//! carries on; nothing a client sends can affect another user's session. Shutdown closes with
//! 1001. Its logs are in a `session` span (the dome session's name) and a `user` span (id and
//! name) inside it.

use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::store::SharedState;

use axum::body::Bytes;
use mrdome_protocol::{
    CameraFrame, CameraFrameHeader, ClientMessage, ColorTransferSettings, EnvironmentFrame,
    ErrorCode, ErrorMessage, Flashlight, Hello, KeyModel, KeyModelPhase, KeySettings, KeyUpdate,
    OutputFormat, Phase, PixelFormat, Pose, ReferenceUsed, RenderedFrameHeader, Role,
    ServerMessage, Welcome, WelcomeLimits,
};
use tokio::sync::mpsc;
use tracing::Instrument;

use crate::backend::RenderBackend;
use crate::clock::TokenBucket;
use crate::dome_camera::DomeCamera;
use crate::frame_slot::{PendingFrame, UserFrames, UserId};
use crate::frame_slot::{RenderOutcome, RenderedRgba, report_wire};
use crate::metrics::{DropReason, Refusal};
use crate::outbox::{OnSent, Outbox, Queue, Split, SplitError};
use crate::recording::{CameraImage, SessionFacts, UserRecorder};
use crate::render_thread::degraded;
use crate::state::ServerState;
use crate::tokens::Tokens;
use crate::transport::{CloseFrame, Message, Transport, TransportError};
use crate::world::{
    DomeFrame, DomeShot, EditError, FLASHLIGHT_ID_PREFIX, JoinRefused, UserInfo, UserStats, World,
    not_a_flashlight,
};
use mrdome_model::chroma_key::calibrate::Calibration;
use mrdome_model::chroma_key::online::{ClothModel, ClothObservation, ModelPhase, Observation};
use mrdome_model::chroma_key::{self, ClothLevels, KeyError, KeyParams, Keyer};
use mrdome_model::codec::{CodecError, JpegCodec};
use mrdome_model::lights::SceneLights;
use mrdome_model::resample::render_size;
use mrdome_model::sh::live::Projected;
use mrdome_model::sh::{EnvironmentMap, ShError};

/// Results the render thread may hold for one user before it drops the next (counted as
/// `backlog`): one being encoded, one ready.
pub const OUTCOME_CAPACITY: usize = 2;

/// How long a leaving connection lingers for its writer to send what is queued (the close) and
/// for the peer to answer the close, before it is dropped. A peer closed for reading too slowly
/// has the configured peer timeout instead: the close waits behind what the socket's buffers
/// already hold, which such a peer takes seconds to read.
const CLOSE_FLUSH: Duration = Duration::from_secs(1);

/// Environment captures per second one user may send; more are dropped (`rate_limited`).
/// Lighting needs a few a second; each costs a projection on the blocking pool.
pub const MAX_ENVIRONMENT_RATE: f32 = 10.0;

/// Why a session could not go on.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// Reading from or writing to the client failed: it has gone.
    #[error("the connection failed: {0}")]
    Connection(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Work the session handed to the blocking pool panicked or was cancelled.
    #[error("the {task} task failed: {source}")]
    Task {
        task: &'static str,
        #[source]
        source: tokio::task::JoinError,
    },
    #[error("cannot create a JPEG encoder: {0}")]
    Encoder(#[source] CodecError),
    #[error("cannot encode a rendered frame as JPEG: {0}")]
    Encode(#[source] CodecError),
    #[error("an encoded frame of {0} bytes is more than its header can describe")]
    FrameTooLong(usize),
}

impl SessionError {
    fn connection(err: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Connection(Box::new(err))
    }
}

/// Why a session ended.
#[derive(Debug)]
pub enum Ended {
    /// The connection ended without a close (or its read failed).
    Closed,
    /// The client closed the connection or said `bye`.
    Left,
    /// The server is stopping.
    ShuttingDown,
    /// The session's operator removed the user.
    Removed,
    /// No message from the peer, not even a pong, within the peer timeout.
    TimedOut,
    /// The peer read slower than its frames came for the configured time.
    TooSlow,
    /// The session could not go on.
    Failed(SessionError),
}

impl fmt::Display for Ended {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Ended::Closed => f.write_str("connection closed"),
            Ended::Left => f.write_str("client said bye"),
            Ended::ShuttingDown => f.write_str("server shutting down"),
            Ended::Removed => f.write_str("removed by the operator or a reload"),
            Ended::TimedOut => f.write_str("no answer to pings"),
            Ended::TooSlow => f.write_str("reading slower than its frames came"),
            Ended::Failed(err) => write!(f, "{err}"),
        }
    }
}

/// Why a change to the lights was not made (an operator's edit, or a flashlight's).
type LightsError = EditError;

/// The model that learns a user's cloth, where their scene keys and learns and they send a
/// camera, seeded by their key.
fn cloth_model(world: &World, role: Role, keyer: Keyer) -> Option<ClothModel> {
    let keying = world.keying();
    (keying.enabled && keying.learn && role.sends_camera()).then(|| ClothModel::new(keyer))
}

/// The `key` message's report of a cloth model.
fn key_model(model: &ClothModel) -> KeyModel {
    let keyer = model.keyer();
    let light = keyer.levels().map_or(&[1.0][..], ClothLevels::values);
    KeyModel {
        phase: match model.phase() {
            ModelPhase::Seeded => KeyModelPhase::Seeded,
            ModelPhase::WarmingUp => KeyModelPhase::WarmingUp,
            ModelPhase::Tracking => KeyModelPhase::Tracking,
        },
        frames: model.observed(),
        dark: keyer.params().dark as f32,
        light_min: light.iter().copied().fold(f64::INFINITY, f64::min) as f32,
        light_max: light.iter().copied().fold(f64::NEG_INFINITY, f64::max) as f32,
    }
}

/// Why a frame of bare cloth did not calibrate the key (the messages are the client's).
#[derive(Debug, thiserror::Error)]
enum CalibrationError {
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error(transparent)]
    Key(#[from] KeyError),
}

/// Whether the session goes on after a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    Continue,
    Leave,
}

/// Serves one connection until the client leaves, errs fatally, or the server stops. `render`
/// gives the render side once it is up; it is asked when the hello has been checked (`None`:
/// still starting, and the client is told so).
pub async fn run<T, B>(
    mut socket: T,
    state: Arc<ServerState>,
    render: impl FnOnce() -> Option<Arc<B>>,
) where
    T: Transport,
    B: RenderBackend + ?Sized + 'static,
{
    let Some(joined) = handshake(&mut socket, &state, render).await else {
        return;
    };
    let id = state.next_user_id();
    let session = tracing::info_span!("session", session = %joined.hello.session);
    let user =
        tracing::info_span!(parent: &session, "user", user = id, name = %joined.hello.user_name);
    serve_user(socket, state, id, joined).instrument(user).await;
}

/// A client whose hello was accepted.
struct Joined<B: ?Sized> {
    hello: Hello,
    /// The hello as it came, for the recording.
    hello_text: String,
    /// The world of the session the hello named.
    world: Arc<World>,
    role: Role,
    keyer: Keyer,
    backend: Arc<B>,
    permit: tokio::sync::OwnedSemaphorePermit,
}

/// Welcomes a joined user, serves them, and forgets them when they go.
async fn serve_user<T, B>(mut socket: T, state: Arc<ServerState>, id: UserId, joined: Joined<B>)
where
    T: Transport,
    B: RenderBackend + ?Sized + 'static,
{
    let Joined {
        hello,
        hello_text,
        world,
        role,
        keyer,
        backend,
        permit,
    } = joined;
    let version = hello.protocol_version;
    let removal = Arc::new(tokio::sync::Notify::new());
    let (outcomes_tx, outcomes_rx) = mpsc::channel(OUTCOME_CAPACITY);
    let frames = UserFrames::new(id, world.id, outcomes_tx);
    let info = UserInfo {
        name: hello.user_name.clone(),
        session: hello.session.clone(),
        role,
        key_color: hello.key_color,
        key_params: *keyer.params(),
        pose: None,
        stats: UserStats::default(),
        removal: Arc::clone(&removal),
    };
    match world.join(id, info) {
        Ok(()) => {}
        Err(refused @ JoinRefused::KeyConflict(_)) => {
            let code = ErrorCode::KeyConflict.for_version(version, Phase::Handshake);
            refuse(&mut socket, code, &refused.to_string()).await;
            return;
        }
        Err(refused @ JoinRefused::Retired) => {
            refuse(&mut socket, ErrorCode::UnknownSession, &refused.to_string()).await;
            return;
        }
    }
    let welcome = ServerMessage::Welcome(Welcome {
        protocol_version: version,
        user_id: id,
        session: hello.session.clone(),
        limits: WelcomeLimits {
            frames: state.config.limits,
            max_users: u32::try_from(state.config.max_users).ok(),
            // Since protocol version 2: a version-1 welcome stays as it was.
            max_render_pixels: (version >= 2).then(|| world.render_pixels()),
        },
        output: hello.output,
        role: (version >= 2).then_some(role),
    });
    if let Err(err) = send_json(&mut socket, &welcome).await {
        tracing::debug!(cause = %err, "welcome not delivered");
        world.remove_user(id);
        return;
    }
    state.count_user(true);
    tracing::info!("user joined");
    let record = world.recording().map(|recording| {
        let facts = || {
            let config = world.config();
            let mut scene_files = vec![state.config.scene_of(&config).to_owned()];
            scene_files.extend(config.scenes.iter().cloned());
            SessionFacts {
                adapter: state
                    .devices()
                    .and_then(|devices| devices.adapter_of(world.id))
                    .or_else(|| state.device().map(|d| d.adapter.as_str()))
                    .unwrap_or_default()
                    .to_owned(),
                scene_files,
                state: world.shared_state(),
                show_since: world.show().since,
            }
        };
        recording.join(facts, id, &hello_text, role)
    });

    // From here the session reads and a writer task of its own writes, so that a peer that
    // reads slowly holds up nothing (newest frame wins, `outbox`).
    let outbox = Outbox::new(Arc::clone(&state.clock));
    let (socket, writer) = Split::new(socket, Arc::clone(&outbox));
    let on_sent: OnSent = {
        let (metrics, world, clock) = (
            state.metrics.clone(),
            Arc::clone(&world),
            Arc::clone(&state.clock),
        );
        Box::new(move |send, received_at| {
            let total = clock.since(received_at);
            metrics.stage("send", send);
            metrics.stage("total", total);
            metrics.frames_sent.inc();
            world.record_sent(id, clock.now(), total);
        })
    };
    let mut writing = tokio::spawn(Arc::clone(&outbox).write(writer, on_sent).in_current_span());
    let mut session = Session {
        id,
        socket,
        state: Arc::clone(&state),
        world: Arc::clone(&world),
        role,
        version,
        frames,
        backend: Arc::clone(&backend),
        output: hello.output,
        bucket: TokenBucket::for_rate(f64::from(state.config.limits.max_fps)),
        environment_bucket: TokenBucket::for_rate(f64::from(MAX_ENVIRONMENT_RATE)),
        codec: None,
        jpeg: Vec::new(),
        color_transfer: world.color_transfer(),
        last_reference: None,
        cloth: cloth_model(&world, role, keyer),
        keyer,
        calibrated: false,
        calibrate_next: false,
        pose: None,
        flashlight: None,
        frames_out: 0,
        pings_sent: 0,
        ping: None,
        record,
    };
    let ended = session.serve(outcomes_rx, &removal).await;
    if let Ended::Failed(err) = &ended
        && !matches!(err, SessionError::Connection(_))
    {
        tracing::error!(cause = %err, "the session failed");
    }
    tracing::info!(reason = %ended, "user left");
    if let Some(record) = session.record.take() {
        record.closed(state.clock.now(), ended.to_string());
    }

    if session.flashlight.is_some() {
        world.lights.remove(&session.flashlight_id()).ok();
    }
    backend.leave(id);
    world.remove_user(id);
    state.count_user(false);
    drop(permit);
    // The user is gone; the connection lingers so that what is queued (the close, at least)
    // goes out and the peer's answer is read. Reading on until then also keeps the peer's own
    // frames from sitting unread when the socket closes, which would reset the connection and
    // lose the close on the peer's side.
    let linger = match ended {
        Ended::TooSlow => state.config.connections.peer_timeout.max(CLOSE_FLUSH),
        _ => CLOSE_FLUSH,
    };
    let mut reader = {
        let session = session;
        session.socket
    };
    outbox.shut();
    let flushed = async {
        let (written, ()) = tokio::join!(&mut writing, await_close_answer(&mut reader));
        written
    };
    if tokio::time::timeout(linger, flushed).await.is_err() {
        tracing::debug!(
            "the peer did not take the close within {linger:?}: its connection is dropped"
        );
        writing.abort();
    }
}

/// Waits for and checks the hello. On refusal it has already told the client and closed.
async fn handshake<T, B>(
    socket: &mut T,
    state: &ServerState,
    render: impl FnOnce() -> Option<Arc<B>>,
) -> Option<Joined<B>>
where
    T: Transport,
    B: RenderBackend + ?Sized + 'static,
{
    let first = tokio::select! {
        () = state.stop.cancelled() => {
            refuse(socket, ErrorCode::ShuttingDown, "the server is shutting down").await;
            return None;
        }
        first = tokio::time::timeout(state.config.handshake_timeout, next_message(socket)) => first,
    };
    let text = match first {
        Err(_) => {
            let msg = "no hello within the handshake timeout";
            refuse(socket, ErrorCode::HandshakeTimeout, msg).await;
            return None;
        }
        Ok(None) => return None,
        Ok(Some(Message::Text(text))) => text,
        Ok(Some(_)) => {
            let msg = "the first message must be a hello (JSON text)";
            refuse(socket, ErrorCode::HandshakeRequired, msg).await;
            return None;
        }
    };
    // Parses and checks every field; the protocol version is checked first.
    let hello = match Hello::from_json(&text) {
        Ok(hello) => hello,
        Err(err) => {
            refuse(socket, err.code(), err.message()).await;
            return None;
        }
    };
    let Some(world) = state.world(&hello.session).filter(|w| !w.is_retired()) else {
        if state.worlds().is_empty() {
            let msg = "the dome sessions are still starting; try again shortly";
            refuse(socket, ErrorCode::Internal, msg).await;
        } else {
            let names: Vec<String> = state
                .worlds()
                .iter()
                .filter(|w| !w.is_retired())
                .map(|w| format!("{:?}", w.name))
                .collect();
            let msg = format!(
                "no dome session named {:?}; this server has {}",
                hello.session,
                names.join(", ")
            );
            refuse(socket, ErrorCode::UnknownSession, &msg).await;
        }
        return None;
    };
    // The session's tokens as the configuration has them now (a reload rotates them).
    let dome = world.config();
    // A key colour without chroma (grey, black, white) cannot be keyed: refuse it now, with
    // the reason, rather than send frames that are all video.
    let keyer = match Keyer::new(hello.key_color, world.keying().params) {
        Ok(keyer) => keyer,
        Err(err) => {
            refuse(socket, ErrorCode::BadHandshake, &err.to_string()).await;
            return None;
        }
    };
    // The token decides the role; a version-1 client, which knows no roles, is a visitor. A
    // token an operator minted admits one visitor, once, before it expires; once used, it is
    // worth what no token is (a visitor in an open session, nothing in a locked one).
    let token = hello.token.as_deref();
    let role = match token.filter(|t| Tokens::is_minted(t)) {
        Some(minted) => match state.tokens.redeem(&dome.name, minted, state.clock.now()) {
            Ok(()) => Some(Role::Visitor),
            Err(reason) => {
                tracing::info!(%reason, "a minted token was refused");
                dome.role_for(None)
            }
        },
        None => dome.role_for(token),
    };
    let Some(role) = role else {
        let msg = "the join token is missing or wrong";
        refuse(socket, ErrorCode::Unauthorized, msg).await;
        return None;
    };
    let role = if hello.protocol_version < 2 {
        Role::Visitor
    } else {
        role
    };
    let Some(backend) = render() else {
        let msg = "the renderer is still starting; try again shortly";
        refuse(socket, ErrorCode::Internal, msg).await;
        return None;
    };
    let Ok(permit) = Arc::clone(&state.user_permits).try_acquire_owned() else {
        let msg = format!(
            "the server already has its maximum of {} users",
            state.config.max_users
        );
        refuse(socket, ErrorCode::ServerFull, &msg).await;
        return None;
    };
    Some(Joined {
        hello,
        hello_text: text,
        world,
        role,
        keyer,
        backend,
        permit,
    })
}

/// The server's WebSocket ping awaiting its pong.
#[derive(Debug, Clone, Copy)]
struct Ping {
    nonce: u64,
    sent: tokio::time::Instant,
    /// Frames handed to the outbox when it was sent.
    frames_out: u64,
}

struct Session<T: Transport, B: ?Sized> {
    id: UserId,
    /// The connection: read here, written by the user's writer task through its outbox.
    socket: Split<T>,
    state: Arc<ServerState>,
    /// The world of this user's dome session: its lights, people and environment.
    world: Arc<World>,
    /// What the user may do, from their join token.
    role: Role,
    /// The protocol version the client speaks: errors are sent in its vocabulary.
    version: u16,
    frames: Arc<UserFrames>,
    backend: Arc<B>,
    output: OutputFormat,
    bucket: TokenBucket,
    /// Caps environment captures at [`MAX_ENVIRONMENT_RATE`].
    environment_bucket: TokenBucket,
    /// Taken out while an encode runs on the blocking pool, put back after.
    codec: Option<JpegCodec>,
    /// The JPEG output buffer, reused from frame to frame likewise.
    jpeg: Vec<u8>,
    /// The scene's colour transfer with this user's `set_color_transfer` overrides; every
    /// frame carries the settings in force when it arrived.
    color_transfer: ColorTransferSettings,
    /// The reference this user's last frame with a colour transfer moved toward.
    last_reference: Option<ReferenceUsed>,
    /// This user's key colour and settings; every frame carries the keyer in force when it
    /// arrived.
    keyer: Keyer,
    /// What has been learned of the user's cloth from their frames, where the scene learns it
    /// and the user sends a camera; `keyer` follows it.
    cloth: Option<ClothModel>,
    /// Whether `keyer` came from `calibrate_key`.
    calibrated: bool,
    /// Set by `calibrate_key`: the next camera frame is bare cloth to calibrate from.
    calibrate_next: bool,
    /// The user's latest pose, from a frame or a pose message.
    pose: Option<Pose>,
    /// The user's flashlight, while it is on.
    flashlight: Option<Flashlight>,
    /// Rendered frames handed to the outbox.
    frames_out: u64,
    /// Where what the user sends, and what is rendered for them, is recorded.
    record: Option<UserRecorder>,
    /// Pings sent; the last one's pong, while it is awaited.
    pings_sent: u64,
    ping: Option<Ping>,
}

impl<T, B> Session<T, B>
where
    T: Transport,
    B: RenderBackend + ?Sized + 'static,
{
    /// Closes a peer that has been behind for the configured time; `Some` once it has. Behind
    /// is either of: its frames replaced unsent in the outbox (the socket takes no more), or
    /// frames sent since a ping it has not answered (the frames wait unread in the socket's
    /// buffers on both sides, and the pong behind them).
    async fn too_slow(&mut self) -> Option<Ended> {
        let limit = self.state.config.connections.slow_client_close;
        let unread = self
            .ping
            .filter(|p| self.frames_out > p.frames_out)
            .map(|p| p.sent.elapsed());
        let behind = self.socket.outbox().behind_for().max(unread)?;
        if behind < limit {
            return None;
        }
        let dropped = self.socket.outbox().dropped();
        tracing::info!(
            ?behind,
            dropped,
            "closing a peer that reads slower than its frames come"
        );
        self.state.metrics.refused(Refusal::SlowClient);
        send_close(
            &mut self.socket,
            mrdome_protocol::close::TOO_SLOW,
            "reading too slowly",
        )
        .await;
        Some(Ended::TooSlow)
    }

    /// The session's main loop; returns why it ended.
    async fn serve(
        &mut self,
        mut outcomes: mpsc::Receiver<RenderOutcome>,
        removal: &tokio::sync::Notify,
    ) -> Ended {
        let connections = &self.state.config.connections;
        let (ping_every, peer_timeout) = (connections.ping_interval, connections.peer_timeout);
        let mut pings =
            tokio::time::interval_at(tokio::time::Instant::now() + ping_every, ping_every);
        pings.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut heard = tokio::time::Instant::now();
        let mut device = self.state.device_health.subscribe();
        let mut losses = device.borrow_and_update().losses;
        // A display watches the session's dome output (rendered while someone watches).
        let mut dome = (self.role == Role::Display).then(|| {
            let watching = self.world.watch_dome();
            crate::dome::watched(&self.state, &self.world, &self.backend);
            watching
        });
        loop {
            tokio::select! {
                // Each loss is told once, however soon the new device came up.
                Ok(()) = device.changed() => {
                    let state = device.borrow_and_update().clone();
                    if state.losses > losses {
                        losses = state.losses;
                        let reason = state.reason.unwrap_or_default();
                        let notice = ErrorMessage::recoverable(ErrorCode::Internal, degraded(&reason), None);
                        if let Err(err) = self.send_error(notice).await {
                            return Ended::Failed(err);
                        }
                    }
                }
                _ = pings.tick() => {
                    if heard.elapsed() >= peer_timeout {
                        tracing::info!(silent = ?heard.elapsed(), "closing a peer that answers nothing");
                        self.state.metrics.refused(Refusal::PeerTimeout);
                        send_close(&mut self.socket, mrdome_protocol::close::PEER_TIMEOUT, "no answer to pings").await;
                        return Ended::TimedOut;
                    }
                    if let Some(ended) = self.too_slow().await {
                        return ended;
                    }
                    // One ping at a time: its pong says the peer has read all sent before it.
                    if self.ping.is_none() {
                        self.pings_sent += 1;
                        let nonce = Bytes::copy_from_slice(&self.pings_sent.to_le_bytes());
                        self.ping = Some(Ping {
                            nonce: self.pings_sent,
                            sent: tokio::time::Instant::now(),
                            frames_out: self.frames_out,
                        });
                        if self.socket.send(Message::Ping(nonce)).await.is_err() {
                            return Ended::Closed;
                        }
                    }
                }
                () = self.state.stop.cancelled() => {
                    send_close(&mut self.socket, mrdome_protocol::close::GOING_AWAY, "server shutting down").await;
                    return Ended::ShuttingDown;
                }
                () = removal.notified() => {
                    let code = ErrorCode::Removed.for_version(self.version, Phase::Session);
                    let reason = if self.world.is_retired() {
                        "the session was closed or changed when the server's configuration was reloaded"
                    } else {
                        "the session's operator removed you"
                    };
                    let error = ErrorMessage::fatal(code, reason);
                    self.state.metrics.error(code);
                    if send_json(&mut self.socket, &ServerMessage::Error(error)).await.is_ok() {
                        send_close(&mut self.socket, mrdome_protocol::close::REMOVED, "removed").await;
                    }
                    return Ended::Removed;
                }
                message = self.socket.recv() => {
                    heard = tokio::time::Instant::now();
                    // The one reading of the time the message is handled at (and recorded at).
                    let at = self.state.clock.now();
                    let message = match message {
                        Some(Ok(message)) => message,
                        Some(Err(err)) => {
                            read_failed(&mut self.socket, &err).await;
                            return Ended::Closed;
                        }
                        None => return Ended::Closed,
                    };
                    match self.on_message(message, at).await {
                        Ok(Step::Continue) => {}
                        Ok(Step::Leave) => return Ended::Left,
                        Err(err) => return Ended::Failed(err),
                    }
                }
                Some(frame) = next_dome_frame(dome.as_mut()) => {
                    // Newest wins in the outbox, as for a user's own frames.
                    match self.socket.outbox().frame(frame.bytes, frame.at) {
                        Queue::Queued => {}
                        Queue::Replaced => self.state.metrics.dropped(DropReason::Backlog),
                        Queue::Refused => {
                            return Ended::Failed(SessionError::connection(
                                SplitError::<T::Failure>::NotReading,
                            ));
                        }
                    }
                    self.frames_out += 1;
                    if let Some(ended) = self.too_slow().await {
                        return ended;
                    }
                }
                Some(outcome) = outcomes.recv() => {
                    if let Err(err) = self.on_outcome(outcome).await {
                        return Ended::Failed(err);
                    }
                    if let Some(ended) = self.too_slow().await {
                        return ended;
                    }
                }
            }
        }
    }

    /// Handles one client message, read at `at`; `Err` when the session cannot go on.
    async fn on_message(&mut self, message: Message, at: Instant) -> Result<Step, SessionError> {
        match message {
            Message::Binary(bytes) if mrdome_protocol::frame::is_environment(&bytes) => {
                if let Some(record) = &self.record {
                    record.environment(at, &bytes);
                }
                self.on_environment(bytes, at)
                    .await
                    .map(|()| Step::Continue)
            }
            Message::Binary(bytes) => self.on_frame(bytes, at).await.map(|()| Step::Continue),
            Message::Text(text) => {
                if let Some(record) = &self.record {
                    record.control(at, &text);
                }
                self.on_control(&text).await
            }
            Message::Close(frame) => {
                if let Some(record) = &self.record {
                    let (code, reason) =
                        frame.map_or((None, String::new()), |f| (Some(f.code), f.reason));
                    record.peer_closed(at, code, &reason);
                }
                Ok(Step::Leave)
            }
            // The WebSocket layer answers pings itself.
            Message::Pong(payload) => {
                if self
                    .ping
                    .is_some_and(|p| payload[..] == p.nonce.to_le_bytes())
                {
                    self.ping = None;
                }
                Ok(Step::Continue)
            }
            Message::Ping(_) => Ok(Step::Continue),
        }
    }

    async fn on_frame(&mut self, bytes: Bytes, received_at: Instant) -> Result<(), SessionError> {
        let header = match CameraFrame::parse(&bytes, &self.state.config.limits) {
            Ok(frame) => frame.header,
            Err(err) => {
                if let Some(record) = &self.record {
                    record.camera(received_at, &bytes, None);
                }
                return self.send_error(ErrorMessage::for_frame(&err, &bytes)).await;
            }
        };
        let header_len = bytes.len() - header.payload_len as usize;
        if let Some(record) = &self.record {
            let rgba =
                (header.format == PixelFormat::Rgba8).then_some((header.width, header.height));
            let image = CameraImage {
                pose: header.pose,
                rgba,
            };
            record.camera(received_at, &bytes, Some((header_len, image)));
        }
        if !self.role.sends_camera() {
            let message = format!("a {} sends no camera frames", self.role);
            let error =
                ErrorMessage::recoverable(ErrorCode::Forbidden, message, Some(header.sequence));
            return self.send_error(error).await;
        }
        if !self.bucket.take(received_at) {
            self.state.metrics.dropped(DropReason::RateLimited);
            return Ok(());
        }
        self.state.metrics.frames_received.inc();
        self.moved(header.pose);
        let payload = bytes.slice(header_len..);
        if std::mem::take(&mut self.calibrate_next) {
            self.calibrate(&header, payload.clone()).await?;
        }
        let frame = PendingFrame {
            render_size: render_size(header.width, header.height, self.world.render_pixels()),
            header,
            payload,
            received_at,
            color_transfer: self.color_transfer,
            keyer: self.keyer,
            learn_cloth: self.cloth.is_some(),
            cloth_spread: self.cloth.as_ref().and_then(ClothModel::known_spread),
        };
        if let Some(replaced) = self.backend.submit(&self.frames, frame) {
            self.state.metrics.dropped(DropReason::Replaced);
            if let Some(record) = &self.record {
                record.dropped(received_at, replaced.header.sequence, header.sequence);
            }
        }
        Ok(())
    }

    async fn on_control(&mut self, text: &str) -> Result<Step, SessionError> {
        // Parsing validates every field (poses renormalised, output ranges checked).
        let message = match ClientMessage::from_json(text) {
            Ok(m) => m,
            Err(err) => {
                let error = ErrorMessage::from_protocol_error(&err, Phase::Session);
                return self.send_error(error).await.map(|()| Step::Continue);
            }
        };
        if let Some(refusal) = self.forbidden(&message) {
            let error = ErrorMessage::recoverable(ErrorCode::Forbidden, refusal, None);
            return self.send_error(error).await.map(|()| Step::Continue);
        }
        match message {
            ClientMessage::Pose { pose, .. } => self.moved(pose),
            ClientMessage::SetOutput { output } => {
                self.output = output;
                send_json(&mut self.socket, &ServerMessage::Output { output }).await?;
            }
            ClientMessage::SetColorTransfer(update) => {
                // Already range-checked by the parse; only this session's copy changes.
                self.color_transfer = self.color_transfer.with(&update);
                let color_transfer = self.color_transfer;
                let reference = self.last_reference;
                send_json(
                    &mut self.socket,
                    &ServerMessage::ColorTransfer {
                        color_transfer,
                        reference,
                    },
                )
                .await?;
            }
            ClientMessage::SetKey(update) if update == KeyUpdate::default() => {
                // Nothing to change: the key in force and what has been learned of the cloth.
                self.send_key().await?;
            }
            ClientMessage::SetKey(update) => {
                // Ranges were checked by the parse; whether the colour can be keyed is checked
                // here, and a refused update changes nothing.
                let mut params = *self.keyer.params();
                let set = |value: Option<f32>, field: &mut f64| {
                    if let Some(v) = value {
                        *field = f64::from(v);
                    }
                };
                set(update.similarity, &mut params.similarity);
                set(update.softness, &mut params.softness);
                set(update.despill, &mut params.despill);
                let color = update.key_color.unwrap_or(self.keyer.color());
                match Keyer::new(color, params) {
                    Ok(keyer) => {
                        if let Err(conflict) = self.world.set_key(self.id, color, params) {
                            let error = ErrorMessage::recoverable(
                                ErrorCode::KeyConflict,
                                format!("the key is unchanged: {conflict}"),
                                None,
                            );
                            self.send_error(error).await?;
                            return Ok(Step::Continue);
                        }
                        self.keyer = keyer;
                        self.calibrated = false;
                        // The cloth is learned afresh from the key given.
                        self.cloth = self.cloth.as_ref().map(|_| ClothModel::new(keyer));
                        self.send_key().await?;
                    }
                    Err(err) => {
                        let error =
                            ErrorMessage::recoverable(ErrorCode::BadMessage, err.to_string(), None);
                        self.send_error(error).await?;
                    }
                }
            }
            ClientMessage::CalibrateKey {} => self.calibrate_next = true,
            ClientMessage::SetLight { light } => {
                let store = self.state.store().cloned();
                let changed = self
                    .world
                    .edit_lights(store, None, |lights| {
                        not_a_flashlight(light.id())?;
                        lights.set(light)
                    })
                    .await
                    .map(|edited| edited.lights);
                self.answer_lights(changed).await?;
            }
            ClientMessage::RemoveLight { id } => {
                let store = self.state.store().cloned();
                let changed = self
                    .world
                    .edit_lights(store, None, move |lights| {
                        not_a_flashlight(&id)?;
                        lights.remove(&id)
                    })
                    .await
                    .map(|edited| edited.lights);
                self.answer_lights(changed).await?;
            }
            ClientMessage::GetLights {} => {
                let lights = self.lights().current();
                send_json(&mut self.socket, &ServerMessage::Lights { lights }).await?;
            }
            ClientMessage::SetFlashlight(flashlight) => {
                let changed = self.set_flashlight(flashlight.on.then_some(flashlight));
                self.answer_lights(changed).await?;
            }
            ClientMessage::Pick { pixel } => {
                let hit = self.pose.and_then(|pose| {
                    let dir = match pixel {
                        Some([x, y]) => pose.pixel_ray([f64::from(x), f64::from(y)])?,
                        None => pose.rotate_to_world([0.0, 0.0, -1.0]),
                    };
                    self.world.pick(pose.position.map(f64::from), dir)
                });
                if self.pose.is_none() {
                    let error = ErrorMessage::recoverable(
                        ErrorCode::BadMessage,
                        "pick needs a pose first: send a camera frame or a pose",
                        None,
                    );
                    self.send_error(error).await?;
                } else {
                    send_json(&mut self.socket, &ServerMessage::Picked { hit }).await?;
                }
            }
            ClientMessage::TraceSurface(traced) => self.trace_surface(traced).await?,
            ClientMessage::Ping { nonce } => {
                send_json(&mut self.socket, &ServerMessage::Pong { nonce }).await?
            }
            ClientMessage::Bye {} => {
                send_close(&mut self.socket, mrdome_protocol::close::NORMAL, "bye").await;
                return Ok(Step::Leave);
            }
            ClientMessage::Hello(_) => {
                let msg = "already joined: hello is only valid as the first message";
                let error = ErrorMessage::recoverable(ErrorCode::BadMessage, msg, None);
                self.send_error(error).await?;
            }
        }
        Ok(Step::Continue)
    }

    /// A live environment capture: decoded and projected off the async runtime, published as
    /// the light every view moves toward, and acknowledged with its coefficients. A capture
    /// that cannot be used is refused with the reason; the light stays as it was.
    async fn on_environment(&mut self, bytes: Bytes, at: Instant) -> Result<(), SessionError> {
        let header = match EnvironmentFrame::parse(&bytes, &self.state.config.limits) {
            Ok(frame) => frame.header,
            Err(err) => {
                let error = ErrorMessage::recoverable(err.code(), err.to_string(), None);
                return self.send_error(error).await;
            }
        };
        if !self.role.sends_environment() {
            let message = format!(
                "a {} may not send environment captures: they come from the session's capture \
                 clients",
                self.role
            );
            let error = ErrorMessage::recoverable(ErrorCode::Forbidden, message, None);
            return self.send_error(error).await;
        }
        let Some(projection) = self.world.projection() else {
            let message = "this scene has no environment light to update: give it an \
                           `environment` block";
            let error = ErrorMessage::recoverable(ErrorCode::BadMessage, message, None);
            return self.send_error(error).await;
        };
        if !self.environment_bucket.take(at) {
            self.state.metrics.dropped(DropReason::RateLimited);
            let message = format!(
                "environment capture dropped: at most {MAX_ENVIRONMENT_RATE} per second are taken"
            );
            let error = ErrorMessage::recoverable(ErrorCode::RateLimited, message, None);
            return self.send_error(error).await;
        }
        let payload = bytes.slice(bytes.len() - header.payload_len as usize..);
        let joined = tokio::task::spawn_blocking(move || -> Result<Projected, ShError> {
            let frame = EnvironmentFrame {
                header,
                payload: &payload,
            };
            let map = match frame.rgb32f_texels() {
                Some(texels) => EnvironmentMap::new(header.width, header.height, texels),
                None => EnvironmentMap::from_hdr_bytes_sized(&payload, header.width, header.height),
            }?;
            projection.project(&map)
        })
        .await;
        let capture = match joined {
            Ok(Ok(capture)) => capture,
            Ok(Err(reason)) => {
                let message =
                    format!("environment capture refused, the light is unchanged: {reason}");
                let error = ErrorMessage::recoverable(ErrorCode::UndecodableImage, message, None);
                return self.send_error(error).await;
            }
            Err(source) => {
                return Err(SessionError::Task {
                    task: "environment projection",
                    source,
                });
            }
        };
        let radiance = &capture.radiance;
        let reply = ServerMessage::Environment {
            capture_time_us: header.capture_time_us,
            order: radiance.order() as u8,
            coefficients: radiance
                .as_slice()
                .iter()
                .map(|c| c.map(|v| v as f32))
                .collect(),
        };
        self.world.environment().publish(capture);
        tracing::debug!(
            capture_time_us = header.capture_time_us,
            "environment capture published"
        );
        send_json(&mut self.socket, &reply).await
    }

    /// This user's new pose: tracked for the imposters, and their flashlight follows it.
    fn moved(&mut self, pose: Pose) {
        self.world.set_pose(self.id, pose);
        self.pose = Some(pose);
        if self.flashlight.is_some()
            && let Some(Err(reason)) = self.place_flashlight()
        {
            tracing::warn!(%reason, "cannot move the flashlight");
        }
    }

    fn flashlight_id(&self) -> String {
        format!("{FLASHLIGHT_ID_PREFIX}{}", self.id)
    }

    /// The lights this session's users control.
    fn lights(&self) -> &Arc<SceneLights> {
        &self.world.lights
    }

    /// Puts the flashlight at the user's camera, pointing where they look (`None` until the
    /// first pose).
    fn place_flashlight(&self) -> Option<Result<Vec<mrdome_protocol::LightSpec>, LightsError>> {
        let (flashlight, pose, lights) = (self.flashlight?, self.pose?, self.lights());
        let ahead = pose.rotate_to_world([0.0, 0.0, -1.0]).map(|v| v as f32);
        let spot = flashlight.spot(self.flashlight_id(), pose.position, ahead);
        Some(lights.set(spot).map_err(LightsError::Refused))
    }

    /// Turns the flashlight on (with these settings) or off; every light now, or why not.
    fn set_flashlight(
        &mut self,
        flashlight: Option<Flashlight>,
    ) -> Result<Vec<mrdome_protocol::LightSpec>, LightsError> {
        let lights = Arc::clone(self.lights());
        let previous = self.flashlight;
        self.flashlight = flashlight;
        match flashlight {
            None if previous.is_some() => lights
                .remove(&self.flashlight_id())
                .map_err(LightsError::Refused),
            None => Ok(lights.current()),
            Some(_) => match self.place_flashlight() {
                // No pose yet: it lights up with the first one.
                None => Ok(lights.current()),
                Some(Err(reason)) => {
                    self.flashlight = previous;
                    Err(reason)
                }
                Some(Ok(all)) => Ok(all),
            },
        }
    }

    /// Answers `set_light`, `remove_light` or `set_flashlight`: every light now, or why nothing
    /// changed.
    async fn answer_lights(
        &mut self,
        changed: Result<Vec<mrdome_protocol::LightSpec>, LightsError>,
    ) -> Result<(), SessionError> {
        match changed {
            Ok(lights) => {
                tracing::info!(count = lights.len(), "lights changed");
                send_json(&mut self.socket, &ServerMessage::Lights { lights }).await
            }
            Err(LightsError::Refused(reason)) => {
                let message = format!("the lights are unchanged: {reason}");
                let error = ErrorMessage::recoverable(ErrorCode::BadMessage, message, None);
                self.send_error(error).await
            }
            Err(err @ (LightsError::NotSaved | LightsError::Failed(_))) => {
                let message = format!("the lights are unchanged: {err}");
                let error = ErrorMessage::recoverable(ErrorCode::Internal, message, None);
                self.send_error(error).await
            }
            // A session's edits name no base revision: a conflict is the store's, written by
            // another process; a retired world's users are being removed.
            Err(err @ (LightsError::Conflict { .. } | LightsError::Retired)) => {
                let message = format!("the lights are unchanged: {err}");
                let error = ErrorMessage::recoverable(ErrorCode::BadMessage, message, None);
                self.send_error(error).await
            }
        }
    }

    /// Captures the surface an operator traced: lifted to its plane, cleaned and triangulated
    /// (`mrdome_model::outline::capture`), then the session's phantom with its id (added, or
    /// replaced) for every user, saved as the session's other edits are. Answered with its
    /// record; any refusal is `bad_message` with the reason, and changes nothing.
    async fn trace_surface(
        &mut self,
        traced: mrdome_protocol::TracedSurface,
    ) -> Result<(), SessionError> {
        use mrdome_model::outline::{self, Naming, PhantomKind, PlaneFrame};
        use mrdome_model::scene::{PhantomSpec, PolygonSpec};
        let refuse = |reason: String| {
            let message = format!("the surface is not captured: {reason}");
            ErrorMessage::recoverable(ErrorCode::BadMessage, message, None)
        };
        let plane = match (traced.plane.marker, traced.plane.point, traced.plane.normal) {
            (None, Some(point), Some(normal)) => PlaneFrame::new(point, normal),
            (marker, ..) => {
                // Markers name a plane once they are found in camera frames; none has been.
                let reason = format!(
                    "marker {} is unknown: no marker has been seen (give the plane as a point and a normal)",
                    marker.map_or_else(|| "?".to_owned(), |m| m.to_string())
                );
                return self.send_error(refuse(reason)).await;
            }
        };
        let kind = traced.kind.unwrap_or(PhantomKind::Prop);
        let naming = Naming {
            id: traced.id.clone(),
            kind,
            revision: 0,
        };
        // The crossing check is quadratic in the points (16 million pairs at 4,096): off the
        // session's task.
        let (pose, points) = (traced.pose, traced.points);
        let captured = tokio::task::spawn_blocking(move || {
            plane.and_then(|p| outline::capture(naming, &pose, &points, &p))
        })
        .await;
        let record = match captured {
            Ok(Ok(record)) => record,
            Ok(Err(err)) => return self.send_error(refuse(err.to_string())).await,
            Err(err) => {
                let message = format!("the surface is not captured: {err}");
                let error = ErrorMessage::recoverable(ErrorCode::Internal, message, None);
                return self.send_error(error).await;
            }
        };
        let spec = PhantomSpec {
            id: record.id.clone(),
            kind: Some(kind),
            quad: None,
            polygon: Some(PolygonSpec {
                pose: record.pose,
                points: record.polygon.clone(),
            }),
            cuboid: None,
            albedo: None,
        };
        let editing = Arc::clone(&self.world);
        let store = self.state.store().cloned();
        let edited = self
            .world
            .edit_state(store, None, self.state.clock.now(), move |now| {
                Ok(SharedState {
                    phantoms: Some(editing.stage().phantom_specs_with(spec)),
                    ..now
                })
            })
            .await;
        match edited {
            Ok(exported) => {
                tracing::info!(
                    surface = record.id,
                    area = record.area,
                    revision = exported.revision,
                    "surface captured"
                );
                let surface = mrdome_protocol::SurfaceRecord {
                    revision: exported.revision,
                    ..record
                };
                send_json(&mut self.socket, &ServerMessage::Surface { surface }).await
            }
            Err(err @ (EditError::NotSaved | EditError::Failed(_))) => {
                let message = format!("the surface is not captured: {err}");
                let error = ErrorMessage::recoverable(ErrorCode::Internal, message, None);
                self.send_error(error).await
            }
            Err(err) => self.send_error(refuse(err.to_string())).await,
        }
    }

    /// Folds what a frame showed of the cloth into the user's model; the frames that arrive
    /// from now on are keyed by what it has made of it. A key colour the model has moved into
    /// another user's reach is not taken: the last one that was not stays.
    fn learn_cloth(&mut self, seen: &ClothObservation) {
        let Some(model) = &mut self.cloth else {
            return;
        };
        if !model.update(seen) {
            return;
        }
        let learned = *model.keyer();
        if (learned.color(), learned.params()) != (self.keyer.color(), self.keyer.params())
            && let Err(conflict) = self
                .world
                .set_key(self.id, learned.color(), *learned.params())
        {
            tracing::debug!(key = %learned.color(), %conflict, "a learned key colour is kept out");
            return;
        }
        self.keyer = learned;
    }

    /// Tells the client the key now in force (the world already has it).
    async fn send_key(&mut self) -> Result<(), SessionError> {
        let p = self.keyer.params();
        let key = KeySettings {
            key_color: self.keyer.color(),
            similarity: p.similarity as f32,
            softness: p.softness as f32,
            despill: p.despill as f32,
            calibrated: self.calibrated,
            model: self.cloth.as_ref().map(key_model),
        };
        send_json(&mut self.socket, &ServerMessage::Key { key }).await
    }

    /// Estimates the key colour and similarity from `payload`, a frame of bare cloth, off the
    /// async runtime; answers with the new key, or with why the frame would not do (the old
    /// key stays).
    async fn calibrate(
        &mut self,
        header: &CameraFrameHeader,
        payload: Bytes,
    ) -> Result<(), SessionError> {
        let (width, height, format) = (header.width, header.height, header.format);
        let base = *self.keyer.params();
        let sequence = header.sequence;
        let joined = tokio::task::spawn_blocking(
            move || -> Result<(Keyer, Calibration), CalibrationError> {
                let decoded;
                let rgba: &[u8] = match format {
                    PixelFormat::Rgba8 => &payload,
                    PixelFormat::Jpeg => {
                        let mut codec = JpegCodec::new()?;
                        let mut out = Vec::new();
                        codec.decode_rgba(&payload, width, height, &mut out)?;
                        decoded = out;
                        &decoded
                    }
                };
                let found = chroma_key::calibrate::calibrate(rgba, width, height, None)?;
                // Calibration estimates the colour and the similarity; the user's other settings stay.
                let params = KeyParams {
                    similarity: found.params.similarity,
                    dark: found.params.dark,
                    ..base
                };
                Ok((Keyer::new(found.key, params)?, found))
            },
        )
        .await;
        match joined {
            Ok(Ok((keyer, found))) => {
                if let Err(conflict) = self.world.set_key(self.id, keyer.color(), *keyer.params()) {
                    let message = format!("calibration found a key too near another's: {conflict}");
                    let error =
                        ErrorMessage::recoverable(ErrorCode::KeyConflict, message, Some(sequence));
                    return self.send_error(error).await;
                }
                tracing::info!(key = %keyer.color(), "key calibrated");
                self.keyer = keyer;
                self.calibrated = true;
                // The model goes on from the calibration, as after its warm-up.
                if self.cloth.is_some() {
                    self.cloth = Some(ClothModel::calibrated(keyer, &found));
                }
                self.send_key().await
            }
            Ok(Err(reason)) => {
                let message = format!("calibration failed, the key is unchanged: {reason}");
                let error =
                    ErrorMessage::recoverable(ErrorCode::BadMessage, message, Some(sequence));
                self.send_error(error).await
            }
            Err(source) => Err(SessionError::Task {
                task: "calibration",
                source,
            }),
        }
    }

    async fn on_outcome(&mut self, outcome: RenderOutcome) -> Result<(), SessionError> {
        match outcome {
            RenderOutcome::Failed {
                sequence,
                code,
                message,
            } => {
                self.send_error(ErrorMessage::recoverable(code, message, Some(sequence)))
                    .await
            }
            RenderOutcome::Frame(mut frame) => {
                let ambiguous = frame.cloth.take().and_then(|seen| self.observed(seen));
                // Sent by the writer, which times it; newest wins.
                let message = self.encode(frame, ambiguous).await?;
                self.frames_out += 1;
                if let Some(record) = &mut self.record {
                    let payload = message.bytes.slice(message.payload_at..);
                    let jpeg = matches!(self.output, OutputFormat::Jpeg { .. });
                    let times = (message.taken_at, message.rendered_at);
                    record.rendered(times, message.sequence, &payload, jpeg);
                }
                match self
                    .socket
                    .outbox()
                    .frame(message.bytes, message.received_at)
                {
                    Queue::Queued => Ok(()),
                    Queue::Replaced => {
                        self.state.metrics.dropped(DropReason::Backlog);
                        Ok(())
                    }
                    Queue::Refused => Err(SessionError::connection(
                        SplitError::<T::Failure>::NotReading,
                    )),
                }
            }
        }
    }

    /// A fisheye camera's composite, while the session's dome output is watched, is what the
    /// dome shows (reprojected from the camera's lens into the dome's) for as long as it is
    /// fresh: offered to the world as its dome camera's newest shot.
    fn offer_dome_camera(&self, header: &CameraFrameHeader, rgba: &[u8]) {
        if header.pose.lens.is_pinhole() || self.world.dome_watchers() == 0 {
            return;
        }
        let Ok(camera) = DomeCamera::new(header.pose, header.width, header.height) else {
            return;
        };
        self.world.publish_dome_camera(DomeShot {
            camera,
            rgba: Arc::from(rgba),
            at: self.state.clock.now(),
            user: self.id,
        });
    }

    /// Takes in what a camera frame's decode observed: the cloth into the user's model, the
    /// ambiguous fraction into the metrics and the operator's list of users. Returns that
    /// fraction, for the frame's header.
    fn observed(&mut self, seen: Observation) -> Option<f64> {
        if let Some(cloth) = &seen.cloth {
            self.learn_cloth(cloth);
        }
        if let Some(fraction) = seen.ambiguous {
            self.state.metrics.key_ambiguous(fraction);
            self.world.record_ambiguous(self.id, fraction);
        }
        seen.ambiguous
    }

    /// Encodes a rendered frame in the user's output format, off the async runtime, and frames
    /// it with its header, which reports `ambiguous` (the fraction of the camera frame the key
    /// found ambiguous, where it was measured).
    async fn encode(
        &mut self,
        frame: RenderedRgba,
        ambiguous: Option<f64>,
    ) -> Result<EncodedFrame, SessionError> {
        let RenderedRgba {
            header,
            rgba,
            mut stages,
            reference,
            stats_stride,
            cloth: _,
            received_at,
            taken_at,
            rendered_at,
        } = frame;
        if reference.is_some() {
            self.last_reference = reference;
        }
        let started = self.state.clock.now();
        let (format, payload, rgba) = match self.output {
            OutputFormat::Rgba8 => (PixelFormat::Rgba8, None, rgba),
            OutputFormat::Jpeg { quality } => {
                let codec = match self.codec.take() {
                    Some(c) => c,
                    None => JpegCodec::new().map_err(SessionError::Encoder)?,
                };
                let (w, h) = (header.width, header.height);
                let mut jpeg = std::mem::take(&mut self.jpeg);
                let joined = tokio::task::spawn_blocking(move || {
                    let mut codec = codec;
                    let result = codec.encode_rgba(&rgba, w, h, quality, &mut jpeg);
                    (codec, rgba, jpeg, result)
                })
                .await;
                let (codec, rgba, jpeg, result) = joined.map_err(|source| SessionError::Task {
                    task: "JPEG encode",
                    source,
                })?;
                self.codec = Some(codec);
                if let Err(err) = result {
                    self.frames.give_back(rgba);
                    return Err(SessionError::Encode(err));
                }
                (PixelFormat::Jpeg, Some(jpeg), rgba)
            }
        };
        self.offer_dome_camera(&header, &rgba);
        let body: &[u8] = payload.as_deref().unwrap_or(&rgba);
        stages.encode = self.state.clock.since(started);
        self.state.metrics.stage("encode", stages.encode);
        let mut stage_us = stages.to_wire();
        stage_us.extend(report_wire(reference, stats_stride, ambiguous));
        let reply = RenderedFrameHeader {
            sequence: header.sequence,
            capture_time_us: header.capture_time_us,
            format,
            width: header.width,
            height: header.height,
            payload_len: u32::try_from(body.len())
                .map_err(|_| SessionError::FrameTooLong(body.len()))?,
            stage_us,
        };
        let mut bytes = Vec::with_capacity(64 + body.len());
        reply.encode(&mut bytes);
        let payload_at = bytes.len();
        bytes.extend_from_slice(body);
        // The message owns its copy; the buffers go back for the next frame.
        if let Some(jpeg) = payload {
            self.jpeg = jpeg;
        }
        self.frames.give_back(rgba);
        Ok(EncodedFrame {
            bytes: Bytes::from(bytes),
            payload_at,
            sequence: header.sequence,
            received_at,
            taken_at,
            rendered_at,
        })
    }

    /// Tells the client one of its messages was refused; the session carries on.
    /// Why this user's role may not send `message`, or `None` when it may.
    fn forbidden(&self, message: &ClientMessage) -> Option<String> {
        let role = self.role;
        let allowed = match message {
            ClientMessage::SetLight { .. } | ClientMessage::RemoveLight { .. } => {
                role.edits_shared_state()
            }
            ClientMessage::TraceSurface(_) => role.captures_surfaces(),
            ClientMessage::Pose { .. }
            | ClientMessage::SetFlashlight(_)
            | ClientMessage::Pick { .. }
            | ClientMessage::CalibrateKey {} => role.sends_camera(),
            _ => true,
        };
        (!allowed).then(|| {
            let what = match message {
                ClientMessage::SetLight { .. } | ClientMessage::RemoveLight { .. } => {
                    "the session's lights are the operator's to change"
                }
                ClientMessage::TraceSurface(_) => {
                    "surfaces are captured by the session's operator or its capture client"
                }
                _ => "this role sends no camera, so has no pose, flashlight or key to calibrate",
            };
            format!("a {role} may not send {}: {what}", message.kind())
        })
    }

    /// Sends `error`, its code as the client's protocol version knows it.
    async fn send_error(&mut self, mut error: ErrorMessage) -> Result<(), SessionError> {
        error.code = error.code.for_version(self.version, Phase::Session);
        self.state.metrics.error(error.code);
        tracing::debug!(code = error.code.as_str(), message = %error.message, "refused a message");
        send_json(&mut self.socket, &ServerMessage::Error(error)).await
    }
}

struct EncodedFrame {
    bytes: Bytes,
    /// Where the payload begins, after the header.
    payload_at: usize,
    sequence: u64,
    received_at: Instant,
    taken_at: Instant,
    rendered_at: Instant,
}

/// The next frame of the dome output `watching` gives; never, without one.
async fn next_dome_frame(
    watching: Option<&mut tokio::sync::watch::Receiver<Option<DomeFrame>>>,
) -> Option<DomeFrame> {
    let Some(watching) = watching else {
        return std::future::pending().await;
    };
    if watching.changed().await.is_err() {
        // The world has gone; the session hears of it otherwise.
        return std::future::pending().await;
    }
    watching.borrow_and_update().clone()
}

/// The next message but pings and pongs (which the WebSocket layer answers, at any time);
/// `None` once the connection has ended. A message that breaks the WebSocket protocol ends it
/// with the close RFC 6455 gives the breach.
async fn next_message<T: Transport>(socket: &mut T) -> Option<Message> {
    loop {
        match socket.recv().await {
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
            Some(Ok(m)) => return Some(m),
            Some(Err(err)) => {
                if read_failed(socket, &err).await {
                    answered_within(socket, CLOSE_FLUSH).await;
                }
                return None;
            }
            None => return None,
        }
    }
}

/// A failed read: the peer's breach of the protocol is answered with its close (then `true`:
/// the caller awaits the peer's answer, or a joined session's connection lingers for it); any
/// other failure means the connection has gone.
async fn read_failed<T: Transport>(socket: &mut T, err: &T::Failure) -> bool {
    match err.violation() {
        Some(violation) => {
            let (code, reason) = violation.close();
            tracing::info!(code, cause = %err, "closing a connection that broke the protocol");
            send_close(socket, code, reason).await;
            true
        }
        None => {
            tracing::debug!(cause = %err, "read failed");
            false
        }
    }
}

async fn send_json<T: Transport>(
    socket: &mut T,
    message: &ServerMessage,
) -> Result<(), SessionError> {
    socket
        .send(Message::Text(message.to_json()))
        .await
        .map_err(SessionError::connection)
}

/// Sends a fatal error and closes with the code the protocol gives that error.
async fn refuse<T: Transport>(socket: &mut T, code: ErrorCode, message: &str) {
    tracing::info!(code = code.as_str(), message, "refused a connection");
    let error = ServerMessage::Error(ErrorMessage::fatal(code, message));
    if send_json(socket, &error).await.is_ok() {
        close(
            socket,
            code.close_code()
                .unwrap_or(mrdome_protocol::close::BAD_REQUEST),
            code.as_str(),
        )
        .await;
    }
}

/// Closes a connection the session does not own a writer for (before it has joined): sends the
/// close and gives the peer a moment to answer it, so that the TCP connection ends cleanly.
async fn close<T: Transport>(socket: &mut T, code: u16, reason: &str) {
    send_close(socket, code, reason).await;
    answered_within(socket, CLOSE_FLUSH).await;
}

/// Awaits the peer's answer to a close for at most `within`.
async fn answered_within<T: Transport>(socket: &mut T, within: Duration) {
    if tokio::time::timeout(within, await_close_answer(socket))
        .await
        .is_err()
    {
        tracing::debug!("peer did not answer the close");
    }
}

/// Sends the close; a joined session's connection then lingers for the answer once its user has
/// left ([`serve_user`]'s end), so that the user is not held while a slow peer reads.
async fn send_close<T: Transport>(socket: &mut T, code: u16, reason: &str) {
    let frame = CloseFrame {
        code,
        reason: reason.into(),
    };
    // The peer may already be gone; a close is best effort by nature.
    if socket.send(Message::Close(Some(frame))).await.is_err() {
        tracing::debug!("close frame not delivered");
    }
}

/// Reads (and drops) what the peer sends until it answers the close or goes.
async fn await_close_answer<T: Transport>(socket: &mut T) {
    while let Some(Ok(m)) = socket.recv().await {
        if matches!(m, Message::Close(_)) {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, SystemClock};

    #[test]
    fn bucket_allows_the_cap_with_jitter_and_refuses_floods() {
        let mut b = TokenBucket::for_rate(15.0);
        let t0 = SystemClock.now();
        // 15 fps with +-10 ms jitter for two seconds: every frame passes.
        for i in 0..30u64 {
            let jitter = if i % 2 == 0 { 10 } else { 0 };
            assert!(
                b.take(t0 + Duration::from_millis(i * 66 + jitter)),
                "frame {i}"
            );
        }
        // A burst of 20 frames in one instant: only the burst allowance passes.
        let t1 = t0 + Duration::from_secs(3);
        let passed = (0..20).filter(|_| b.take(t1)).count();
        assert!(passed <= 4, "{passed}");
    }
}
