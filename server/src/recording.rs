//! Recording a dome session to an MCAP file, and reading one back for [`crate::replay`].
//!
//! With `serve --record DIR` each dome session is written to `DIR/<session>-<unix s>.mcap`
//! from its first user on. A file holds what a replay needs to drive the real session and
//! render path again, and what a viewer (Foxglove) shows as it is:
//!
//! | topic | encoding | what |
//! |---|---|---|
//! | `/users/<id>/events` | JSON | connects (the hello, without its token; the role), closes, frames dropped, frames rendered (when, and the hash of what was sent) |
//! | `/users/<id>/control` | JSON | each control message, verbatim |
//! | `/users/<id>/camera` | `foxglove.CompressedImage` | each JPEG camera frame's image |
//! | `/users/<id>/camera/raw` | `foxglove.RawImage` | each RGBA8 camera frame's pixels |
//! | `/users/<id>/camera/header` | `mrdome.camera-header` | the bytes before the image: with it, the message verbatim |
//! | `/users/<id>/pose` | `foxglove.PoseInFrame` | the pose each frame carried |
//! | `/users/<id>/environment` | `mrdome.environment` | each environment capture, verbatim |
//! | `/users/<id>/rendered` | `foxglove.CompressedImage` | every `sample_every`-th frame sent (JPEG output) |
//! | `/session/state` | JSON | the shared state after each edit of it |
//!
//! Every message's log time is the server's clock reading it acted on (a frame's arrival, a
//! render's one reading of the time), counted from
//! [`ServerState::started`](crate::state::ServerState::started) and placed at the wall time
//! serving began, so a replay sets its virtual clock to exactly those readings. The
//! file's `mrdome` metadata record holds the build, the configuration (tokens redacted), the
//! working directory, the scene files (their text and hashes), the adapter, and the shared
//! state when the recording began.
//!
//! Sessions hand what they record to one writer thread over a bounded channel and never wait
//! on it: when the disk falls behind, entries are lost and counted
//! (`recording_lost_total`), and the file says so in its closing `mrdome.end` metadata.

pub mod schemas;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self as std_mpsc, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use mrdome_protocol::{Pose, Role};
use prost::Message as _;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::clock::Clock;
use crate::frame_slot::UserId;
use crate::store::SharedState;

/// The `format` a recording's metadata names; a reader refuses others.
pub const FORMAT: &str = "mrdome.recording/1";
/// The MCAP profile the files declare.
pub const PROFILE: &str = "mrdome";
/// Entries the writer thread may fall behind by before new ones are lost.
const BACKLOG: usize = 8192;
/// How long the writer lets entries gather once one comes.
const BATCH: Duration = Duration::from_millis(50);
/// How often (in recorded time) the writer closes its chunk and flushes the file, so that a
/// server that dies loses at most this much.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// What `serve --record` was given.
#[derive(Debug, Clone)]
pub struct RecordSettings {
    /// The directory the files go in (made when missing).
    pub dir: PathBuf,
    /// The configuration the server runs, as TOML with its tokens redacted.
    pub config: String,
    /// The directory relative paths in the configuration are relative to.
    pub working_dir: PathBuf,
    /// Every how many sent frames one is kept as an image (1: all).
    pub sample_every: u32,
}

/// A session's recording header, the file's `mrdome` metadata record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format: String,
    /// The server's name and version.
    pub build: String,
    pub session: String,
    /// The render adapter, as wgpu names it: a replay on the same one reproduces every hash.
    pub adapter: String,
    /// The configuration, TOML, tokens redacted.
    pub config: String,
    pub working_dir: PathBuf,
    /// Each scene file the session may show (as the configuration names it), with the SHA-256
    /// of its contents when recording began.
    pub scenes: BTreeMap<String, String>,
    /// The same files' text: the scenes served, as they were.
    pub scene_texts: BTreeMap<String, String>,
    /// The wall time serving began, ns since the Unix epoch: log times count from it.
    pub epoch_unix_ns: u64,
    /// The shared state (store JSON) when recording began.
    pub state: String,
    /// When the show then running began, ns after the epoch.
    pub show_since_ns: Option<u64>,
    pub sample_every: u32,
}

/// What happened to a user, on `/users/<id>/events`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum UserEvent {
    /// The hello was accepted: its text without the token, and the role the token gave.
    Connected { hello: String, role: Role },
    /// The peer sent a close.
    PeerClosed { code: Option<u16>, reason: String },
    /// The frame `sequence` waited in the user's slot and `by` replaced it.
    Dropped { sequence: u64, by: u64 },
    /// The frame `sequence` was taken from the slot (the event's time) and drawn at the
    /// render's reading of the time, `drawn_ns` after the epoch, and sent with a payload of
    /// this SHA-256 (first 16 bytes, hex).
    Rendered {
        sequence: u64,
        drawn_ns: u64,
        hash: String,
        bytes: usize,
        sampled: bool,
    },
    /// The session ended, for this reason.
    Closed { reason: String },
}

/// The first 16 bytes of `payload`'s SHA-256, in hex: a rendered frame's identity.
pub fn frame_hash(payload: &[u8]) -> String {
    hex(&Sha256::digest(payload)[..16])
}

/// `bytes`' whole SHA-256, in hex: a scene file's identity.
pub fn file_hash(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

// ---------------------------------------------------------------------------------------------
// Writing

/// One thing to write, with the clock reading it happened at.
#[derive(Debug)]
struct Entry {
    session: Arc<str>,
    at: Instant,
    what: What,
}

#[derive(Debug)]
enum What {
    Open(Box<Header>),
    Event(UserId, UserEvent),
    Control(UserId, String),
    Camera {
        user: UserId,
        /// The message, or its header where `payload` is its image.
        head: Bytes,
        payload: Option<(Bytes, CameraImage)>,
    },
    Environment(UserId, Bytes),
    /// A frame sent: its sequence, when it was drawn (ns after the epoch), its payload, and
    /// whether the payload is kept as an image.
    Rendered {
        user: UserId,
        sequence: u64,
        drawn_ns: u64,
        payload: Bytes,
        sampled: bool,
    },
    State(String),
    /// Write the summaries and close every file.
    Finish,
}

/// Records every session of a server: see the module's documentation.
#[derive(Debug)]
pub struct Recorder {
    settings: RecordSettings,
    tx: SyncSender<Entry>,
    thread: Mutex<Option<JoinHandle<Vec<PathBuf>>>>,
    clock: Arc<dyn Clock>,
    epoch: Instant,
    epoch_unix_ns: u64,
    lost: Arc<AtomicU64>,
}

impl Recorder {
    /// Starts the writer thread for the sessions of a server that reads `clock` and began
    /// serving at `epoch` (`ServerState::started`).
    ///
    /// # Errors
    /// The directory cannot be made, or the thread cannot start.
    pub fn start(
        settings: RecordSettings,
        clock: Arc<dyn Clock>,
        epoch: Instant,
    ) -> std::io::Result<Arc<Self>> {
        std::fs::create_dir_all(&settings.dir)?;
        let (tx, rx) = std_mpsc::sync_channel(BACKLOG);
        // The wall time that `epoch` is, for the log times a viewer shows.
        #[allow(clippy::disallowed_methods)]
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .saturating_sub(clock.since(epoch));
        let epoch_unix_ns = u64::try_from(wall.as_nanos()).unwrap_or(u64::MAX);
        let lost = Arc::new(AtomicU64::new(0));
        let writer = WriterThread {
            dir: settings.dir.clone(),
            epoch,
            epoch_unix_ns,
            files: HashMap::new(),
            lost: Arc::clone(&lost),
        };
        let thread = std::thread::Builder::new()
            .name("mrdome-record".into())
            .spawn(move || writer.run(&rx))?;
        Ok(Arc::new(Self {
            settings,
            tx,
            thread: Mutex::new(Some(thread)),
            clock,
            epoch,
            epoch_unix_ns,
            lost,
        }))
    }

    /// The recorder of the session `name`.
    pub fn session(self: &Arc<Self>, name: &str) -> Arc<SessionRecorder> {
        Arc::new(SessionRecorder {
            recorder: Arc::clone(self),
            session: Arc::from(name),
            opened: AtomicBool::new(false),
        })
    }

    /// Entries lost so far because the writer fell behind.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }

    /// Finishes every file (its summary and indexes) and stops the writer; returns the files
    /// written. What sessions record after it is lost.
    pub fn finish(&self) -> Vec<PathBuf> {
        let thread = self
            .thread
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        let Some(thread) = thread else {
            return Vec::new();
        };
        let finish = Entry {
            session: Arc::from(""),
            at: self.clock.now(),
            what: What::Finish,
        };
        // Waits for room: the entries before it are written first.
        if self.tx.send(finish).is_err() {
            tracing::error!("the recording thread had already stopped");
        }
        thread.join().unwrap_or_else(|_| {
            tracing::error!("the recording thread panicked");
            Vec::new()
        })
    }

    fn send(&self, entry: Entry) {
        match self.tx.try_send(entry) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                let lost = self.lost.fetch_add(1, Ordering::Relaxed) + 1;
                if lost.is_power_of_two() {
                    tracing::warn!(lost, "the recording falls behind; entries are lost");
                }
            }
            // Finished: the server is stopping.
            Err(TrySendError::Disconnected(_)) => {}
        }
    }
}

/// Records one dome session; its file is opened with the session's first user.
#[derive(Debug)]
pub struct SessionRecorder {
    recorder: Arc<Recorder>,
    session: Arc<str>,
    opened: AtomicBool,
}

/// What the session tells its recording's header when the first user joins.
#[derive(Debug, Clone)]
pub struct SessionFacts {
    /// The render adapter's name.
    pub adapter: String,
    /// The scene files the session may serve, as the configuration names them.
    pub scene_files: Vec<PathBuf>,
    pub state: SharedState,
    /// When the show now running began (`None`: when serving began).
    pub show_since: Option<Instant>,
}

impl SessionRecorder {
    /// The recorder of user `id`, who has just joined with `hello` (its text) as `role`: opens
    /// the session's file, with the header `facts` gives, if this is its first user.
    pub fn join(
        self: &Arc<Self>,
        facts: impl FnOnce() -> SessionFacts,
        id: UserId,
        hello: &str,
        role: Role,
    ) -> UserRecorder {
        let now = self.recorder.clock.now();
        if !self.opened.swap(true, Ordering::AcqRel) {
            self.send(now, What::Open(Box::new(self.header(facts()))));
        }
        let user = UserRecorder {
            session: Arc::clone(self),
            id,
            rendered: 0,
        };
        let hello = without_token(hello);
        user.event(now, UserEvent::Connected { hello, role });
        user
    }

    /// The session's shared state changed to `state` at `at`.
    pub fn state(&self, at: Option<Instant>, state: &SharedState) {
        if !self.opened.load(Ordering::Acquire) {
            // Before the first user: the header's state will hold it.
            return;
        }
        match state.to_json() {
            Ok(json) => self.send(
                at.unwrap_or_else(|| self.recorder.clock.now()),
                What::State(json),
            ),
            Err(err) => tracing::error!(cause = %err, "cannot record the shared state"),
        }
    }

    fn header(&self, facts: SessionFacts) -> Header {
        let settings = &self.recorder.settings;
        let (mut scenes, mut scene_texts) = (BTreeMap::new(), BTreeMap::new());
        for path in &facts.scene_files {
            // Relative to the working directory, as a replay elsewhere finds it.
            let path = path.strip_prefix(&settings.working_dir).unwrap_or(path);
            let name = path.display().to_string();
            match std::fs::read(settings.working_dir.join(path)) {
                Ok(bytes) => {
                    scenes.insert(name.clone(), file_hash(&bytes));
                    scene_texts.insert(name, String::from_utf8_lossy(&bytes).into_owned());
                }
                Err(err) => {
                    scenes.insert(name, format!("unreadable: {err}"));
                }
            }
        }
        Header {
            format: FORMAT.into(),
            build: format!("mrdome-server {}", env!("CARGO_PKG_VERSION")),
            session: self.session.to_string(),
            adapter: facts.adapter,
            config: settings.config.clone(),
            working_dir: settings.working_dir.clone(),
            scenes,
            scene_texts,
            epoch_unix_ns: self.recorder.epoch_unix_ns,
            state: facts.state.to_json().unwrap_or_default(),
            show_since_ns: facts.show_since.map(|since| self.offset_ns(since)),
            sample_every: settings.sample_every.max(1),
        }
    }

    fn offset_ns(&self, at: Instant) -> u64 {
        let since = at.saturating_duration_since(self.recorder.epoch);
        u64::try_from(since.as_nanos()).unwrap_or(u64::MAX)
    }

    fn send(&self, at: Instant, what: What) {
        self.recorder.send(Entry {
            session: Arc::clone(&self.session),
            at,
            what,
        });
    }
}

/// Records one user of a session.
#[derive(Debug)]
pub struct UserRecorder {
    session: Arc<SessionRecorder>,
    id: UserId,
    rendered: u64,
}

impl UserRecorder {
    /// A control message, verbatim, read at `at`.
    pub fn control(&self, at: Instant, text: &str) {
        self.send(at, What::Control(self.id, text.to_owned()));
    }

    /// A camera frame read at `at`: with its parsed header's length and what it says of the
    /// image, or (a frame that did not parse) whole.
    pub fn camera(&self, at: Instant, message: &Bytes, parsed: Option<(usize, CameraImage)>) {
        let what = match parsed {
            Some((header_len, image)) if header_len <= message.len() => What::Camera {
                user: self.id,
                head: message.slice(..header_len),
                payload: Some((message.slice(header_len..), image)),
            },
            _ => What::Camera {
                user: self.id,
                head: message.clone(),
                payload: None,
            },
        };
        self.send(at, what);
    }

    /// An environment capture, verbatim, read at `at`.
    pub fn environment(&self, at: Instant, message: &Bytes) {
        self.send(at, What::Environment(self.id, message.clone()));
    }

    /// The peer's close, read at `at`.
    pub fn peer_closed(&self, at: Instant, code: Option<u16>, reason: &str) {
        let reason = reason.to_owned();
        self.event(at, UserEvent::PeerClosed { code, reason });
    }

    /// Frame `sequence` was replaced in the slot by frame `by`, at `at`.
    pub fn dropped(&self, at: Instant, sequence: u64, by: u64) {
        self.event(at, UserEvent::Dropped { sequence, by });
    }

    /// Frame `sequence`, taken from the slot and drawn at the two times, is sent with
    /// `payload` (JPEG when `jpeg`).
    pub fn rendered(
        &mut self,
        (taken_at, drawn_at): (Instant, Instant),
        sequence: u64,
        payload: &Bytes,
        jpeg: bool,
    ) {
        let every = u64::from(self.session.recorder.settings.sample_every.max(1));
        let sampled = jpeg && self.rendered.is_multiple_of(every);
        self.rendered += 1;
        // Hashed on the writer thread, off the session's.
        let what = What::Rendered {
            user: self.id,
            sequence,
            drawn_ns: self.session.offset_ns(drawn_at),
            payload: payload.clone(),
            sampled,
        };
        self.send(taken_at, what);
    }

    /// The session ended at `at`, for `reason`.
    pub fn closed(&self, at: Instant, reason: String) {
        self.event(at, UserEvent::Closed { reason });
    }

    fn event(&self, at: Instant, event: UserEvent) {
        self.send(at, What::Event(self.id, event));
    }

    fn send(&self, at: Instant, what: What) {
        self.session.send(at, what);
    }
}

/// What a camera frame's header says of its image, for a viewer.
#[derive(Debug, Clone, Copy)]
pub struct CameraImage {
    pub pose: Pose,
    /// `None`: a JPEG; else RGBA8 of this width and height.
    pub rgba: Option<(u32, u32)>,
}

/// `hello` without its `token`: a recording keeps no secret.
fn without_token(hello: &str) -> String {
    match serde_json::from_str::<serde_json::Value>(hello) {
        Ok(serde_json::Value::Object(mut fields)) => {
            fields.remove("token");
            serde_json::Value::Object(fields).to_string()
        }
        // Accepted hellos parse; keep nothing of one that somehow does not.
        _ => String::from("{}"),
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The channels of one file, by user and leaf topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Leaf {
    Events,
    Control,
    Camera,
    CameraRaw,
    CameraHeader,
    Pose,
    Environment,
    Rendered,
}

impl Leaf {
    fn topic(self) -> &'static str {
        match self {
            Self::Events => "events",
            Self::Control => "control",
            Self::Camera => "camera",
            Self::CameraRaw => "camera/raw",
            Self::CameraHeader => "camera/header",
            Self::Pose => "pose",
            Self::Environment => "environment",
            Self::Rendered => "rendered",
        }
    }

    fn from_topic(topic: &str) -> Option<(UserId, Self)> {
        let rest = topic.strip_prefix("/users/")?;
        let (id, leaf) = rest.split_once('/')?;
        let leaf = [
            Self::Events,
            Self::Control,
            Self::Camera,
            Self::CameraRaw,
            Self::CameraHeader,
            Self::Pose,
            Self::Environment,
            Self::Rendered,
        ]
        .into_iter()
        .find(|l| l.topic() == leaf)?;
        Some((id.parse().ok()?, leaf))
    }
}

const STATE_TOPIC: &str = "/session/state";

struct SessionFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<(UserId, Leaf), u16>,
    state: u16,
    image_schema: u16,
    raw_schema: u16,
    pose_schema: u16,
    /// Per channel, the next message's sequence number.
    sequences: HashMap<u16, u32>,
    flushed: Instant,
}

impl SessionFile {
    fn create(dir: &Path, header: &Header, at: Instant) -> anyhow::Result<Self> {
        let safe: String = header
            .session
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let mut path = dir.join(format!(
            "{safe}-{}.mcap",
            header.epoch_unix_ns / 1_000_000_000
        ));
        let mut n = 1;
        while path.exists() {
            n += 1;
            path = dir.join(format!(
                "{safe}-{}-{n}.mcap",
                header.epoch_unix_ns / 1_000_000_000
            ));
        }
        let file = File::create(&path)?;
        // Camera frames are JPEG already; compressing them again costs time for nothing.
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(header.build.clone())
            .compression(None)
            .create(BufWriter::new(file))?;
        let image = schemas::compressed_image();
        let raw = schemas::raw_image();
        let pose = schemas::pose_in_frame();
        let image_schema = writer.add_schema(&image.name, image.encoding, &image.data)?;
        let raw_schema = writer.add_schema(&raw.name, raw.encoding, &raw.data)?;
        let pose_schema = writer.add_schema(&pose.name, pose.encoding, &pose.data)?;
        let state = writer.add_channel(0, STATE_TOPIC, "json", &BTreeMap::new())?;
        let fields = serde_json::to_value(header)?;
        let metadata = fields
            .as_object()
            .map(|map| {
                map.iter()
                    .map(|(k, v)| match v {
                        serde_json::Value::String(s) => (k.clone(), s.clone()),
                        other => (k.clone(), other.to_string()),
                    })
                    .collect()
            })
            .unwrap_or_default();
        writer.write_metadata(&mcap::records::Metadata {
            name: "mrdome".into(),
            metadata,
        })?;
        Ok(Self {
            path,
            writer,
            channels: HashMap::new(),
            state,
            image_schema,
            raw_schema,
            pose_schema,
            sequences: HashMap::new(),
            flushed: at,
        })
    }

    fn channel(&mut self, user: UserId, leaf: Leaf) -> anyhow::Result<u16> {
        if let Some(&id) = self.channels.get(&(user, leaf)) {
            return Ok(id);
        }
        let (schema, encoding) = match leaf {
            Leaf::Camera | Leaf::Rendered => (self.image_schema, "protobuf"),
            Leaf::CameraRaw => (self.raw_schema, "protobuf"),
            Leaf::Pose => (self.pose_schema, "protobuf"),
            Leaf::Events | Leaf::Control => (0, "json"),
            Leaf::CameraHeader => (0, "mrdome.camera-header"),
            Leaf::Environment => (0, "mrdome.environment"),
        };
        let topic = format!("/users/{user}/{}", leaf.topic());
        let id = self
            .writer
            .add_channel(schema, &topic, encoding, &BTreeMap::new())?;
        self.channels.insert((user, leaf), id);
        Ok(id)
    }

    fn write(
        &mut self,
        channel: u16,
        log_time: u64,
        sequence: Option<u32>,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let next = self.sequences.entry(channel).or_insert(0);
        let sequence = sequence.unwrap_or(*next);
        *next = sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence,
                log_time,
                publish_time: log_time,
            },
            data,
        )?;
        Ok(())
    }
}

struct WriterThread {
    dir: PathBuf,
    epoch: Instant,
    epoch_unix_ns: u64,
    files: HashMap<Arc<str>, SessionFile>,
    lost: Arc<AtomicU64>,
}

impl WriterThread {
    fn run(mut self, rx: &std_mpsc::Receiver<Entry>) -> Vec<PathBuf> {
        'writing: while let Ok(first) = rx.recv() {
            // Woken by the first entry, it lets a batch gather before it writes them all: a
            // few wake-ups a second rather than several a frame, on cores the renderer shares.
            std::thread::sleep(BATCH);
            for entry in std::iter::once(first).chain(rx.try_iter()) {
                if matches!(entry.what, What::Finish) {
                    break 'writing;
                }
                let session = Arc::clone(&entry.session);
                if let Err(err) = self.write(entry) {
                    tracing::error!(session = %session, cause = %err, "cannot record; the session's recording stops");
                    if let Some(mut file) = self.files.remove(&session) {
                        drop(file.writer.finish());
                    }
                }
            }
        }
        let lost = self.lost.load(Ordering::Relaxed);
        let mut written = Vec::new();
        for (session, mut file) in self.files.drain() {
            let end = mcap::records::Metadata {
                name: "mrdome.end".into(),
                metadata: BTreeMap::from([("lost".to_owned(), lost.to_string())]),
            };
            let finished = file
                .writer
                .write_metadata(&end)
                .and_then(|()| file.writer.finish().map(|_| ()));
            match finished {
                Ok(()) => written.push(file.path),
                Err(err) => tracing::error!(%session, cause = %err, "cannot finish the recording"),
            }
        }
        written.sort();
        written
    }

    fn log_time(&self, at: Instant) -> u64 {
        let since = at.saturating_duration_since(self.epoch);
        self.epoch_unix_ns
            .saturating_add(u64::try_from(since.as_nanos()).unwrap_or(u64::MAX))
    }

    fn write(&mut self, entry: Entry) -> anyhow::Result<()> {
        let log_time = self.log_time(entry.at);
        if let What::Open(header) = &entry.what {
            let file = SessionFile::create(&self.dir, header, entry.at)?;
            tracing::info!(session = %entry.session, path = %file.path.display(), "recording the session");
            self.files.insert(Arc::clone(&entry.session), file);
            return Ok(());
        }
        let Some(file) = self.files.get_mut(&entry.session) else {
            // A session whose recording failed, or (impossible) was never opened.
            return Ok(());
        };
        let stamp = schemas::timestamp(log_time);
        match entry.what {
            What::Open(_) | What::Finish => {}
            What::Event(user, event) => {
                let channel = file.channel(user, Leaf::Events)?;
                file.write(channel, log_time, None, &serde_json::to_vec(&event)?)?;
            }
            What::Control(user, text) => {
                let channel = file.channel(user, Leaf::Control)?;
                file.write(channel, log_time, None, text.as_bytes())?;
            }
            What::Camera {
                user,
                head,
                payload,
            } => {
                let headers = file.channel(user, Leaf::CameraHeader)?;
                let sequence = file.sequences.get(&headers).copied().unwrap_or(0);
                // The image's length first: 0 says the message is all here.
                let len = payload.as_ref().map_or(0, |(image, _)| image.len());
                let mut raw = Vec::with_capacity(4 + head.len());
                raw.extend_from_slice(&u32::try_from(len).unwrap_or(u32::MAX).to_le_bytes());
                raw.extend_from_slice(&head);
                file.write(headers, log_time, Some(sequence), &raw)?;
                if let Some((data, CameraImage { pose, rgba })) = payload {
                    let frame_id = format!("user-{user}");
                    let (leaf, encoded) = match rgba {
                        None => {
                            let image = schemas::CompressedImage {
                                timestamp: Some(stamp),
                                frame_id,
                                data,
                                format: "jpeg".into(),
                            };
                            (Leaf::Camera, image.encode_to_vec())
                        }
                        Some((width, height)) => {
                            let image = schemas::RawImage {
                                timestamp: Some(stamp),
                                frame_id,
                                width,
                                height,
                                encoding: "rgba8".into(),
                                step: width.saturating_mul(4),
                                data,
                            };
                            (Leaf::CameraRaw, image.encode_to_vec())
                        }
                    };
                    let camera = file.channel(user, leaf)?;
                    file.write(camera, log_time, Some(sequence), &encoded)?;
                    let [x, y, z] = pose.position.map(f64::from);
                    let [qx, qy, qz, qw] = pose.orientation.map(f64::from);
                    let pose = schemas::PoseInFrame {
                        timestamp: Some(stamp),
                        frame_id: "dome".into(),
                        pose: Some(schemas::Pose {
                            position: Some(schemas::Vector3 { x, y, z }),
                            orientation: Some(schemas::Quaternion {
                                x: qx,
                                y: qy,
                                z: qz,
                                w: qw,
                            }),
                        }),
                    };
                    let poses = file.channel(user, Leaf::Pose)?;
                    file.write(poses, log_time, Some(sequence), &pose.encode_to_vec())?;
                }
            }
            What::Environment(user, bytes) => {
                let channel = file.channel(user, Leaf::Environment)?;
                file.write(channel, log_time, None, &bytes)?;
            }
            What::Rendered {
                user,
                sequence,
                drawn_ns,
                payload,
                sampled,
            } => {
                let event = UserEvent::Rendered {
                    sequence,
                    drawn_ns,
                    hash: frame_hash(&payload),
                    bytes: payload.len(),
                    sampled,
                };
                let events = file.channel(user, Leaf::Events)?;
                file.write(events, log_time, None, &serde_json::to_vec(&event)?)?;
                if sampled {
                    let image = schemas::CompressedImage {
                        timestamp: Some(stamp),
                        frame_id: format!("user-{user}"),
                        data: payload,
                        format: "jpeg".into(),
                    };
                    let channel = file.channel(user, Leaf::Rendered)?;
                    // The frame's own sequence (its low 32 bits) joins it to its event.
                    #[allow(clippy::cast_possible_truncation)]
                    let sequence = sequence as u32;
                    file.write(channel, log_time, Some(sequence), &image.encode_to_vec())?;
                }
            }
            What::State(json) => {
                let channel = file.state;
                file.write(channel, log_time, None, json.as_bytes())?;
            }
        }
        if entry.at.saturating_duration_since(file.flushed) >= FLUSH_EVERY {
            file.writer.flush()?;
            file.flushed = entry.at;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Reading

/// What happened in a recorded session, in the order a replay does it.
#[derive(Debug, Clone, PartialEq)]
pub enum Recorded {
    /// A user joined with this hello (token removed) as `role`.
    Connected { hello: String, role: Role },
    /// A control message, verbatim.
    Control(String),
    /// A camera frame, verbatim.
    Camera(Bytes),
    /// An environment capture, verbatim.
    Environment(Bytes),
    /// The peer closed.
    PeerClosed { code: Option<u16>, reason: String },
    /// Frame `sequence` was replaced in the slot by `by`.
    Dropped { sequence: u64, by: u64 },
    /// Frame `sequence` was taken from its slot (at the event's time), drawn `drawn_ns` after
    /// the epoch and sent with this hash; `sample` is the JPEG sent, where it was kept.
    Rendered {
        sequence: u64,
        drawn_ns: u64,
        hash: String,
        sample: Option<Bytes>,
    },
    /// The session ended.
    Closed { reason: String },
    /// The shared state became this (store JSON).
    State(String),
}

/// One recorded event: when (ns after the epoch), whose, and what.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub at_ns: u64,
    /// `None`: the session's, not a user's.
    pub user: Option<UserId>,
    pub what: Recorded,
}

/// A recording read back.
#[derive(Debug)]
pub struct Recording {
    pub header: Header,
    /// In time order (ties in the order they were written).
    pub events: Vec<Event>,
    /// Entries the server could not write, as its closing metadata says; `None` when the
    /// file has none (the server did not finish it).
    pub lost: Option<u64>,
    /// Where reading stopped before the end of the file, and why.
    pub truncated: Option<String>,
}

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },
    #[error("{path} is not an mrdome recording: {reason}")]
    NotRecording { path: PathBuf, reason: String },
}

impl Recording {
    /// Reads the recording at `path`. A file the server did not finish (it died) reads as far
    /// as it was written, and says where it stopped.
    ///
    /// # Errors
    /// The file cannot be read, or is not a recording of this format.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(Bytes::from(bytes)).map_err(|(not_mcap, reason)| {
            if not_mcap {
                ReadError::NotMcap {
                    path: path.to_owned(),
                    reason,
                }
            } else {
                ReadError::NotRecording {
                    path: path.to_owned(),
                    reason,
                }
            }
        })
    }

    /// [`Recording::open`] of bytes in memory; `Err((true, _))` when they are not MCAP.
    fn parse(shared: Bytes) -> Result<Self, (bool, String)> {
        let bytes: &[u8] = &shared;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err((true, "it does not begin with MCAP's magic".into()));
        }
        let mut header = None;
        let mut lost = None;
        let mut truncated = None;
        let records = mcap::read::LinearReader::new(bytes).map_err(|e| (true, e.to_string()))?;
        for record in records {
            match record {
                Ok(mcap::records::Record::Metadata(meta)) if meta.name == "mrdome" => {
                    header = Some(header_from(&meta.metadata).map_err(|r| (false, r))?);
                }
                Ok(mcap::records::Record::Metadata(meta)) if meta.name == "mrdome.end" => {
                    lost = meta.metadata.get("lost").and_then(|l| l.parse().ok());
                }
                Ok(_) => {}
                Err(err) => {
                    truncated = Some(err.to_string());
                    break;
                }
            }
        }
        let header = header.ok_or((false, "it has no mrdome metadata".to_owned()))?;
        if header.format != FORMAT {
            return Err((
                false,
                format!(
                    "its format is {:?}; this build reads {FORMAT:?}",
                    header.format
                ),
            ));
        }
        let epoch = header.epoch_unix_ns;
        let mut events = Vec::new();
        // Camera headers waiting for their JPEG, by user and sequence.
        let mut heads: HashMap<(UserId, u32), (usize, Bytes)> = HashMap::new();
        // Samples by user and (low 32 bits of the) frame sequence.
        let mut samples: HashMap<(UserId, u32), Bytes> = HashMap::new();
        let slice = |data: &[u8]| {
            let start = data.as_ptr() as usize - bytes.as_ptr() as usize;
            shared.slice(start..start + data.len())
        };
        let stream = mcap::MessageStream::new(bytes).map_err(|e| (true, e.to_string()))?;
        for message in stream {
            let message = match message {
                Ok(message) => message,
                Err(err) => {
                    truncated.get_or_insert_with(|| err.to_string());
                    break;
                }
            };
            let at_ns = message.log_time.saturating_sub(epoch);
            let data = match &message.data {
                std::borrow::Cow::Borrowed(data) => slice(data),
                std::borrow::Cow::Owned(data) => Bytes::copy_from_slice(data),
            };
            if message.channel.topic == STATE_TOPIC {
                let text = String::from_utf8_lossy(&data).into_owned();
                events.push(Event {
                    at_ns,
                    user: None,
                    what: Recorded::State(text),
                });
                continue;
            }
            let Some((user, leaf)) = Leaf::from_topic(&message.channel.topic) else {
                continue;
            };
            let what = match leaf {
                Leaf::Events => {
                    let event: UserEvent = serde_json::from_slice(&data)
                        .map_err(|e| (false, format!("a bad event for user {user}: {e}")))?;
                    match event {
                        UserEvent::Connected { hello, role } => Recorded::Connected { hello, role },
                        UserEvent::PeerClosed { code, reason } => {
                            Recorded::PeerClosed { code, reason }
                        }
                        UserEvent::Dropped { sequence, by } => Recorded::Dropped { sequence, by },
                        UserEvent::Rendered {
                            sequence,
                            drawn_ns,
                            hash,
                            ..
                        } => Recorded::Rendered {
                            sequence,
                            drawn_ns,
                            hash,
                            sample: None,
                        },
                        UserEvent::Closed { reason } => Recorded::Closed { reason },
                    }
                }
                Leaf::Control => Recorded::Control(String::from_utf8_lossy(&data).into_owned()),
                Leaf::Environment => Recorded::Environment(data),
                Leaf::CameraHeader => {
                    let Some(len) = data.get(..4) else {
                        return Err((false, format!("a short camera header for user {user}")));
                    };
                    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]);
                    let head = data.slice(4..);
                    if len == 0 {
                        Recorded::Camera(head)
                    } else {
                        // The frame is whole with its JPEG, which follows.
                        let index = events.len();
                        events.push(Event {
                            at_ns,
                            user: Some(user),
                            what: Recorded::Camera(head.clone()),
                        });
                        heads.insert((user, message.sequence), (index, head));
                        continue;
                    }
                }
                Leaf::Camera | Leaf::CameraRaw => {
                    let Some((index, head)) = heads.remove(&(user, message.sequence)) else {
                        continue;
                    };
                    let bad = |e: prost::DecodeError| {
                        (false, format!("a bad camera image for user {user}: {e}"))
                    };
                    let image = if leaf == Leaf::Camera {
                        schemas::CompressedImage::decode(data.as_ref())
                            .map_err(bad)?
                            .data
                    } else {
                        schemas::RawImage::decode(data.as_ref()).map_err(bad)?.data
                    };
                    let mut whole = Vec::with_capacity(head.len() + image.len());
                    whole.extend_from_slice(&head);
                    whole.extend_from_slice(&image);
                    events[index].what = Recorded::Camera(Bytes::from(whole));
                    continue;
                }
                Leaf::Rendered => {
                    let image = schemas::CompressedImage::decode(data.as_ref())
                        .map_err(|e| (false, format!("a bad sample for user {user}: {e}")))?;
                    samples.insert((user, message.sequence), image.data);
                    continue;
                }
                Leaf::Pose => continue,
            };
            events.push(Event {
                at_ns,
                user: Some(user),
                what,
            });
        }
        for event in &mut events {
            if let (
                Some(user),
                Recorded::Rendered {
                    sequence, sample, ..
                },
            ) = (event.user, &mut event.what)
            {
                #[allow(clippy::cast_possible_truncation)]
                let key = (user, *sequence as u32);
                *sample = samples.remove(&key);
            }
        }
        // A camera header whose JPEG never came (the file ends between them) is dropped.
        let unfinished: Vec<usize> = heads.into_values().map(|(index, _)| index).collect();
        let mut index = 0;
        events.retain(|_| {
            index += 1;
            !unfinished.contains(&(index - 1))
        });
        events.sort_by_key(|e| e.at_ns);
        Ok(Self {
            header,
            events,
            lost,
            truncated,
        })
    }
}

/// The header from the `mrdome` metadata record's strings.
fn header_from(map: &BTreeMap<String, String>) -> Result<Header, String> {
    let get = |key: &str| {
        map.get(key)
            .cloned()
            .ok_or_else(|| format!("its metadata has no {key:?}"))
    };
    let number = |key: &str| -> Result<u64, String> {
        get(key)?
            .parse()
            .map_err(|_| format!("its {key:?} is not a number"))
    };
    Ok(Header {
        format: get("format")?,
        build: get("build")?,
        session: get("session")?,
        adapter: get("adapter")?,
        config: get("config")?,
        working_dir: PathBuf::from(get("working_dir")?),
        scenes: serde_json::from_str(&get("scenes")?).map_err(|e| format!("its scenes: {e}"))?,
        scene_texts: serde_json::from_str(&get("scene_texts")?)
            .map_err(|e| format!("its scene texts: {e}"))?,
        epoch_unix_ns: number("epoch_unix_ns")?,
        state: get("state")?,
        show_since_ns: match map.get("show_since_ns").map(String::as_str) {
            None | Some("null") => None,
            Some(n) => Some(
                n.parse()
                    .map_err(|_| "its show_since_ns is not a number".to_owned())?,
            ),
        },
        sample_every: u32::try_from(number("sample_every")?)
            .map_err(|_| "sample_every is too big")?,
    })
}
