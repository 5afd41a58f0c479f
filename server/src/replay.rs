//! Replaying a [`crate::recording`]: the real sessions and render path driven from the file
//! under a virtual clock, each outbound frame compared with the one recorded.
//!
//! The replay makes a server state from the recorded configuration (tokens replaced by its
//! own, pings off) with a [`ManualClock`], restores the recorded shared state, starts the
//! render thread, and then does every recorded event in time order, one at a time:
//!
//! - a connect starts [`session::run`] on an in-memory transport with the recorded hello (and
//!   the user's recorded id, since flashlights are named by it);
//! - a message is sent to its user's session at its recorded time, and the replay waits until
//!   the session has handled it and asks for the next;
//! - a render is where the timing decided: the frame the render took (held until then by
//!   [`ReplayBackend`], so that the frames the recording dropped are dropped again) goes to the
//!   render thread with the clock at the render's recorded reading, and the replay waits for
//!   the frame the session sends and compares its payload's hash;
//! - an edit of the shared state (from the operator API) is made again; one that a session's
//!   message made is then made a second time, which changes nothing.
//!
//! On the adapter that recorded it, every hash matches. On another, the frames whose images
//! the recording kept are compared by PSNR.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::Bytes;
use futures_util::{Sink, Stream};
use mrdome_protocol::{RenderedFrame, Role};
use tokio::sync::{mpsc, watch};

use crate::backend::RenderBackend;
use crate::clock::{Clock, ManualClock};
use crate::config::{Config, FileConfig};
use crate::devices::RenderDevices;
use crate::frame_slot::{PendingFrame, UserFrames, UserId};
use crate::metrics::Metrics;
use crate::recording::{Recorded, Recording, file_hash, frame_hash};
use crate::render_thread::RenderService;
use crate::session;
use crate::state::ServerState;
use crate::store::SharedState;
use crate::transport::memory::MemoryError;
use crate::transport::{CloseFrame, Message};
use crate::world::Scenes;

/// How long the replay waits for a session to take a message, or for a frame to come back.
const PATIENCE: Duration = Duration::from_secs(120);

/// What to replay with.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Where the configuration's relative paths (its scenes) are found [default: the recorded
    /// working directory where it exists, else the current one].
    pub root: Option<PathBuf>,
}

/// How one recorded frame came out in the replay.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameMatch {
    /// The same payload, byte for byte.
    Same,
    /// Another payload; its PSNR against the recorded image where the recording kept it.
    Differs { psnr_db: Option<f64> },
    /// No frame came back, for this reason.
    Missing(String),
}

/// One recorded frame's result.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    pub user: UserId,
    pub sequence: u64,
    /// When it was drawn, seconds into the recording.
    pub at_s: f64,
    pub outcome: FrameMatch,
}

/// What a replay found.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub session: String,
    pub recorded_adapter: String,
    pub adapter: String,
    pub frames: Vec<FrameResult>,
    /// Frames the recording dropped (replaced in their slots), and the replay.
    pub recorded_drops: u64,
    pub replayed_drops: u64,
    /// What differs from the recording's conditions (a scene file changed, a user refused).
    pub warnings: Vec<String>,
}

impl ReplayReport {
    /// Frames whose payloads matched.
    pub fn same(&self) -> usize {
        self.count(|m| matches!(m, FrameMatch::Same))
    }

    pub fn differing(&self) -> usize {
        self.count(|m| matches!(m, FrameMatch::Differs { .. }))
    }

    pub fn missing(&self) -> usize {
        self.count(|m| matches!(m, FrameMatch::Missing(_)))
    }

    /// Every frame came back identical, and as many were dropped.
    pub fn identical(&self) -> bool {
        self.same() == self.frames.len() && self.recorded_drops == self.replayed_drops
    }

    fn count(&self, f: impl Fn(&FrameMatch) -> bool) -> usize {
        self.frames.iter().filter(|r| f(&r.outcome)).count()
    }
}

/// Replays `recording`; `progress` hears (events done, events in all) as it goes.
///
/// # Errors
/// The recorded configuration or scenes cannot be served here, the render device cannot be
/// started, or a session stops answering.
pub async fn replay(
    recording: &Recording,
    options: &ReplayOptions,
    mut progress: impl FnMut(usize, usize),
) -> anyhow::Result<ReplayReport> {
    let header = &recording.header;
    let root = options.root.clone().unwrap_or_else(|| {
        if header.working_dir.is_dir() {
            header.working_dir.clone()
        } else {
            PathBuf::from(".")
        }
    });
    let mut report = ReplayReport {
        session: header.session.clone(),
        recorded_adapter: header.adapter.clone(),
        ..ReplayReport::default()
    };
    for (path, recorded) in &header.scenes {
        let now = std::fs::read(root.join(path)).map(|b| file_hash(&b));
        match now {
            Ok(hash) if &hash == recorded => {}
            Ok(_) => report.warnings.push(format!(
                "the scene file {path} has changed since the recording"
            )),
            Err(err) => anyhow::bail!(
                "cannot read the scene file {path} under {}: {err}",
                root.display()
            ),
        }
    }
    let config = replay_config(&header.config, &header.session, &root)?;
    let scenes = Scenes::load(&config)?;
    let clock = ManualClock::new();
    let state = ServerState::with_clock(config, Metrics::new(), Arc::new(clock.clone()));
    state.serve(&scenes)?;
    let base = state.started;
    let world = state.world(&header.session).ok_or_else(|| {
        anyhow::anyhow!(
            "the recorded configuration has no session {:?}",
            header.session
        )
    })?;
    let shared = SharedState::from_json(&header.state)
        .map_err(|e| anyhow::anyhow!("the recorded shared state: {e}"))?;
    world
        .restore(&shared, 0, base)
        .map_err(|e| anyhow::anyhow!("the recorded shared state does not fit the scene: {e}"))?;
    world.set_show_since(
        header
            .show_since_ns
            .map(|ns| base + Duration::from_nanos(ns)),
    );

    // One device, the default adapter's, whatever the recorded server had.
    let served = crate::render_thread::Served {
        gpus: None,
        ..state.served()
    };
    let (devices, services) = tokio::task::spawn_blocking(move || RenderDevices::start(served))
        .await
        .map_err(|e| anyhow::anyhow!("starting the renderer panicked: {e}"))??;
    report.adapter = devices
        .summary(0)
        .map(|d| d.adapter.clone())
        .unwrap_or_default();
    if state.render.set(Arc::clone(&devices)).is_err() {
        anyhow::bail!("the replay's renderer was already set");
    }
    let backend = Arc::new(ReplayBackend {
        render: devices,
        held: Mutex::new(HashMap::new()),
        drops: AtomicU64::new(0),
    });

    let mut users: HashMap<UserId, ReplayUser> = HashMap::new();
    let total = recording.events.len();
    for (done, event) in recording.events.iter().enumerate() {
        progress(done, total);
        // Each reading as recorded: a render's is later than the messages that came while it
        // was drawn, which the replay sends after it, so the clock goes back for them.
        clock.set(base + Duration::from_nanos(event.at_ns));
        let Some(id) = event.user else {
            if let Recorded::State(json) = &event.what {
                let wanted = SharedState::from_json(json)
                    .map_err(|e| anyhow::anyhow!("a recorded shared state: {e}"))?;
                if let Err(err) = world
                    .edit_state(None, None, clock.now(), move |_| Ok(wanted))
                    .await
                {
                    report
                        .warnings
                        .push(format!("a recorded edit was refused: {err}"));
                }
            }
            continue;
        };
        match &event.what {
            Recorded::Connected { hello, role } => {
                let hello = with_token(hello, *role, &state.config, &header.session)?;
                let user = ReplayUser::join(&state, &backend, id, hello).await?;
                if user.ended() {
                    report
                        .warnings
                        .push(format!("user {id} was refused in the replay"));
                } else {
                    users.insert(id, user);
                }
            }
            Recorded::Control(text) => deliver(&mut users, id, Message::Text(text.clone())).await?,
            Recorded::Camera(bytes) | Recorded::Environment(bytes) => {
                deliver(&mut users, id, Message::Binary(bytes.clone())).await?;
            }
            Recorded::PeerClosed { code, reason } => {
                let close = code.map(|code| CloseFrame {
                    code,
                    reason: reason.clone(),
                });
                deliver(&mut users, id, Message::Close(close)).await?;
            }
            Recorded::Dropped { .. } => report.recorded_drops += 1,
            Recorded::Rendered {
                sequence,
                drawn_ns,
                hash,
                sample,
            } => {
                clock.set(base + Duration::from_nanos(*drawn_ns));
                let outcome = match users.get_mut(&id) {
                    None => FrameMatch::Missing("the user is not connected in the replay".into()),
                    Some(user) => match backend.release(id, *sequence) {
                        Err(why) => FrameMatch::Missing(why),
                        Ok(()) => user.frame(*sequence, hash, sample.as_ref()).await,
                    },
                };
                report.frames.push(FrameResult {
                    user: id,
                    sequence: *sequence,
                    at_s: event.at_ns as f64 / 1e9,
                    outcome,
                });
            }
            Recorded::Closed { .. } => {
                if let Some(user) = users.remove(&id) {
                    user.leave().await;
                }
            }
            Recorded::State(_) => {}
        }
    }
    progress(total, total);
    for (_, user) in users.drain() {
        user.leave().await;
    }
    report.replayed_drops = backend.drops.load(Ordering::Relaxed);
    state.stop.cancel();
    tokio::task::spawn_blocking(move || services.into_iter().for_each(RenderService::shutdown))
        .await?;
    Ok(report)
}

/// The recorded configuration, for `session` alone, as the replay serves it: paths under
/// `root`, each role's token its own known one, and no pings (a replay has no network).
fn replay_config(text: &str, session: &str, root: &Path) -> anyhow::Result<Config> {
    let mut file: FileConfig =
        toml::from_str(text).map_err(|e| anyhow::anyhow!("the recorded configuration: {e}"))?;
    file.sessions.retain(|s| s.name == session);
    file.scene = root.join(&file.scene);
    for session in &mut file.sessions {
        session.scene = session.scene.as_ref().map(|p| root.join(p));
        session.scenes = session.scenes.iter().map(|p| root.join(p)).collect();
        for (role, token) in [
            (Role::Visitor, &mut session.token),
            (Role::Operator, &mut session.operator_token),
            (Role::Display, &mut session.display_token),
            (Role::Capture, &mut session.capture_token),
        ] {
            if token.is_some() {
                *token = Some(replay_token(role));
            }
        }
    }
    // The longest the configuration allows: no ping comes within any replay of note.
    file.connections.ping_interval_s = 3599.0;
    file.connections.peer_timeout_s = 3600.0;
    file.connections.slow_client_close_s = 3600.0;
    Ok(file.validate()?)
}

fn replay_token(role: Role) -> String {
    format!("replay-{role}")
}

/// `hello` with the token that gives `role` in the replay's configuration (none where the role
/// needs none).
fn with_token(hello: &str, role: Role, config: &Config, session: &str) -> anyhow::Result<String> {
    let mut fields: serde_json::Map<String, serde_json::Value> = serde_json::from_str(hello)
        .map_err(|e| anyhow::anyhow!("a recorded hello is not a JSON object: {e}"))?;
    let needed = config.session(session).is_some_and(|s| match role {
        Role::Visitor => s.token.is_some(),
        Role::Operator => s.operator_token.is_some(),
        Role::Display => s.display_token.is_some(),
        Role::Capture => s.capture_token.is_some(),
    });
    if needed {
        fields.insert("token".into(), replay_token(role).into());
    }
    Ok(serde_json::Value::Object(fields).to_string())
}

async fn deliver(
    users: &mut HashMap<UserId, ReplayUser>,
    id: UserId,
    message: Message,
) -> anyhow::Result<()> {
    match users.get_mut(&id) {
        Some(user) => user.send(message).await,
        // A user the replay refused, or who has left: what they sent goes nowhere.
        None => Ok(()),
    }
}

/// A user's frames waiting in a replay, oldest first, with the user's slot to render them for.
type Waiting = (Arc<UserFrames>, VecDeque<PendingFrame>);

/// Frames a user may have waiting in a replay before the oldest is let go.
const WAITING: usize = 64;

/// The render side in a replay: each user's frames wait here until the recording says which
/// was taken for rendering, and the ones before it were dropped. (A frame may be taken a
/// moment after the session read the time for the next one, so the recording's order of the
/// two readings does not always say whether the next replaced it; the frames wait in order,
/// and the render names the one it took.)
#[derive(Debug)]
pub struct ReplayBackend {
    render: Arc<RenderDevices>,
    held: Mutex<HashMap<UserId, Waiting>>,
    drops: AtomicU64,
}

impl ReplayBackend {
    /// Sends user `id`'s waiting frame `sequence` to the render thread; the frames before it
    /// are dropped.
    fn release(&self, id: UserId, sequence: u64) -> Result<(), String> {
        let mut held = self.held.lock().unwrap_or_else(PoisonError::into_inner);
        let Some((user, waiting)) = held.get_mut(&id) else {
            return Err("no frame was waiting".into());
        };
        let Some(at) = waiting.iter().position(|f| f.header.sequence == sequence) else {
            let sequences: Vec<u64> = waiting.iter().map(|f| f.header.sequence).collect();
            return Err(format!(
                "frame {sequence} was not waiting (these were: {sequences:?})"
            ));
        };
        let dropped = waiting.drain(..at).count();
        self.drops.fetch_add(dropped as u64, Ordering::Relaxed);
        if let Some(frame) = waiting.pop_front() {
            self.render.submit(user, frame);
        }
        Ok(())
    }
}

impl RenderBackend for ReplayBackend {
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        let mut held = self.held.lock().unwrap_or_else(PoisonError::into_inner);
        let (_, waiting) = held
            .entry(user.id)
            .or_insert_with(|| (Arc::clone(user), VecDeque::new()));
        waiting.push_back(frame);
        // Whether it replaced one is the recorded render's to say (`release`).
        if waiting.len() > WAITING {
            self.drops.fetch_add(1, Ordering::Relaxed);
            return waiting.pop_front();
        }
        None
    }

    fn leave(&self, user: UserId) {
        let left = self
            .held
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(&user);
        // All but the newest were replaced, as the slot would have it.
        if let Some((_, waiting)) = left {
            let replaced = waiting.len().saturating_sub(1);
            self.drops.fetch_add(replaced as u64, Ordering::Relaxed);
        }
        self.render.leave(user);
    }
}

/// A replayed user: their session's task and its transport's other end.
struct ReplayUser {
    to_session: Option<mpsc::UnboundedSender<Message>>,
    from_session: mpsc::UnboundedReceiver<Message>,
    /// Messages sent so far, and (from the transport) how many the session has taken when it
    /// last asked for another; `u64::MAX` once it has ended.
    sent: u64,
    taken: watch::Receiver<u64>,
    task: tokio::task::JoinHandle<()>,
}

impl ReplayUser {
    async fn join(
        state: &Arc<ServerState>,
        backend: &Arc<ReplayBackend>,
        id: UserId,
        hello: String,
    ) -> anyhow::Result<Self> {
        state.set_next_user_id(id);
        let (to_session, incoming) = mpsc::unbounded_channel();
        let (outgoing, from_session) = mpsc::unbounded_channel();
        let (taken_tx, taken) = watch::channel(0);
        let transport = ReplayTransport {
            incoming,
            outgoing,
            taken: 0,
            asked: taken_tx,
        };
        let render = Arc::clone(backend);
        let task = tokio::spawn(session::run(transport, Arc::clone(state), move || {
            Some(render)
        }));
        let mut user = Self {
            to_session: Some(to_session),
            from_session,
            sent: 0,
            taken,
            task,
        };
        user.send(Message::Text(hello)).await?;
        Ok(user)
    }

    fn ended(&self) -> bool {
        *self.taken.borrow() == u64::MAX
    }

    /// Sends `message` and waits until the session has handled it (or ended).
    async fn send(&mut self, message: Message) -> anyhow::Result<()> {
        let Some(to_session) = &self.to_session else {
            return Ok(());
        };
        if to_session.send(message).is_err() {
            return Ok(());
        }
        self.sent += 1;
        let sent = self.sent;
        match tokio::time::timeout(PATIENCE, self.taken.wait_for(|&taken| taken >= sent)).await {
            Ok(_) => Ok(()),
            Err(_) => anyhow::bail!("a session did not take a message within {PATIENCE:?}"),
        }
    }

    /// Waits for the session to send frame `sequence`, and compares it with the recorded
    /// `hash` (and `sample`, when the hashes differ).
    async fn frame(&mut self, sequence: u64, hash: &str, sample: Option<&Bytes>) -> FrameMatch {
        loop {
            let next = tokio::time::timeout(PATIENCE, self.from_session.recv()).await;
            let message = match next {
                Err(_) => return FrameMatch::Missing(format!("no frame within {PATIENCE:?}")),
                Ok(None) => return FrameMatch::Missing("the session ended".into()),
                Ok(Some(message)) => message,
            };
            match message {
                Message::Binary(bytes) => {
                    let Ok(frame) = RenderedFrame::parse(&bytes) else {
                        continue;
                    };
                    if frame.header.sequence != sequence {
                        continue;
                    }
                    if frame_hash(frame.payload) == hash {
                        return FrameMatch::Same;
                    }
                    let psnr_db = sample.and_then(|jpeg| psnr(jpeg, frame.payload));
                    return FrameMatch::Differs { psnr_db };
                }
                Message::Text(text) => {
                    // A render that failed is answered with an error naming the frame.
                    if let Ok(serde_json::Value::Object(error)) = serde_json::from_str(&text)
                        && error.get("type").and_then(|t| t.as_str()) == Some("error")
                        && error.get("sequence").and_then(serde_json::Value::as_u64)
                            == Some(sequence)
                    {
                        let message = error.get("message").and_then(|m| m.as_str()).unwrap_or("");
                        return FrameMatch::Missing(format!("the render failed: {message}"));
                    }
                }
                _ => {}
            }
        }
    }

    /// The peer goes away; waits for the session to end.
    async fn leave(mut self) {
        self.to_session = None;
        if tokio::time::timeout(PATIENCE, &mut self.task)
            .await
            .is_err()
        {
            self.task.abort();
        }
    }
}

/// PSNR in dB of the RGB of two JPEGs of one size; `None` when either does not decode or the
/// sizes differ.
fn psnr(recorded: &[u8], replayed: &[u8]) -> Option<f64> {
    let (w, h) = mrdome_model::codec::jpeg_dimensions(recorded).ok()?;
    let mut codec = mrdome_model::codec::JpegCodec::new().ok()?;
    let (mut a, mut b) = (Vec::new(), Vec::new());
    codec.decode_rgba(recorded, w, h, &mut a).ok()?;
    codec.decode_rgba(replayed, w, h, &mut b).ok()?;
    let (mut sum, mut n) = (0.0f64, 0u64);
    for (pa, pb) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for c in 0..3 {
            let d = f64::from(pa[c]) - f64::from(pb[c]);
            sum += d * d;
            n += 1;
        }
    }
    let mse = sum / n.max(1) as f64;
    Some(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    })
}

/// A session's end of a replayed connection: it tells the replay how many messages the session
/// had taken each time it asks for one more and finds none, and that it has ended when dropped.
struct ReplayTransport {
    incoming: mpsc::UnboundedReceiver<Message>,
    outgoing: mpsc::UnboundedSender<Message>,
    taken: u64,
    asked: watch::Sender<u64>,
}

impl Stream for ReplayTransport {
    type Item = Result<Message, MemoryError>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        match self.incoming.poll_recv(cx) {
            Poll::Ready(Some(message)) => {
                self.taken += 1;
                Poll::Ready(Some(Ok(message)))
            }
            Poll::Ready(None) => {
                self.asked.send_replace(u64::MAX);
                Poll::Ready(None)
            }
            Poll::Pending => {
                let taken = self.taken;
                self.asked.send_replace(taken);
                Poll::Pending
            }
        }
    }
}

impl Sink<Message> for ReplayTransport {
    type Error = MemoryError;

    fn poll_ready(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), MemoryError>> {
        Poll::Ready(Ok(()))
    }

    fn start_send(self: Pin<&mut Self>, message: Message) -> Result<(), MemoryError> {
        // The replay reads what it needs; a send after it has gone is not a failure.
        drop(self.outgoing.send(message));
        Ok(())
    }

    fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), MemoryError>> {
        Poll::Ready(Ok(()))
    }

    fn poll_close(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), MemoryError>> {
        Poll::Ready(Ok(()))
    }
}

impl Drop for ReplayTransport {
    fn drop(&mut self) {
        self.asked.send_replace(u64::MAX);
    }
}
