//! A dome session's world: its scenes and stage, and everything its users change or see of each
//! other. Each `[[sessions]]` entry gets one [`World`]; nothing in one world reaches another.
//! The render thread keeps each world's GPU state (its own renderer, people, environment light
//! and fire) by [`World::id`], on the one device, for the world's current [`Stage`]. A reload of
//! the configuration changes the served [`Worlds`]: a world it drops is retired, never reused.

mod edits;
mod stage;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, PoisonError, RwLock};
use std::time::{Duration, Instant};

use mrdome_model::chroma_key::KeyParams;
use mrdome_model::chroma_key::palette::{self, DEFAULT_PALETTE};
use mrdome_model::lights::SceneLights;
use mrdome_model::scene::{Keying, Scene};
use mrdome_model::sh::live::{EnvironmentFeed, Projection};
use mrdome_protocol::{ColorTransferSettings, KeyColor, LightSpec, Picked, Pose, Role};

use crate::config::{Config, SessionConfig};
use crate::frame_slot::UserId;
use crate::recording::SessionRecorder;
use crate::store::{SharedState, Show, Vehicle};

pub use edits::{EditError, Edited, Exported};
pub use stage::{SceneChoice, Scenes, ScenesError, Stage};

/// How the ids of users' flashlights begin (`flashlight-<user id>`): lights that come and go
/// with their users, and no part of the session's shared state.
pub const FLASHLIGHT_ID_PREFIX: &str = "flashlight-";

/// Whether `light` is a user's flashlight.
pub fn is_flashlight(light: &LightSpec) -> bool {
    light.id().starts_with(FLASHLIGHT_ID_PREFIX)
}

/// Refuses an operator's edit of a light whose id is a flashlight's: flashlights come and go
/// with their users (`set_flashlight`) and are no part of the session's shared state.
///
/// # Errors
/// Why, for the operator.
pub fn not_a_flashlight(id: &str) -> Result<(), String> {
    if id.starts_with(FLASHLIGHT_ID_PREFIX) {
        return Err(format!(
            "ids starting {FLASHLIGHT_ID_PREFIX:?} are users' flashlights, which each user turns \
             on and off with set_flashlight"
        ));
    }
    Ok(())
}

/// The operator's lights among `lights`: every one but users' flashlights, in order.
pub fn operator_lights(lights: &[LightSpec]) -> Vec<LightSpec> {
    lights
        .iter()
        .filter(|l| !is_flashlight(l))
        .cloned()
        .collect()
}

/// What the server knows of a connected user. The render thread reads the tracked poses
/// ([`World::poses`]) for the imposters.
#[derive(Debug, Clone)]
pub struct UserInfo {
    pub name: String,
    pub session: String,
    pub role: Role,
    /// The key colour in force (the hello's, until `set_key` or `calibrate_key`).
    pub key_color: KeyColor,
    /// The key settings in force with it: their reach decides which colours it conflicts with.
    pub key_params: KeyParams,
    /// The pose of the user's latest valid frame or pose update.
    pub pose: Option<Pose>,
    /// How the user's frames are going.
    pub stats: UserStats,
    /// Notified when the session's operator removes the user; their session then ends.
    pub removal: Arc<tokio::sync::Notify>,
}

/// A user's rendered frames as the operator sees them: smoothed over the last second or so.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UserStats {
    /// Rendered frames sent per second.
    pub fps: f64,
    /// Milliseconds from a camera frame's arrival to its rendered frame's send.
    pub latency_ms: f64,
    /// Rendered frames sent in all.
    pub frames: u64,
    /// The fraction of the user's latest camera frame whose ambiguity was measured that the
    /// key found ambiguous (`chroma_key::online`): clothes that match their light.
    pub ambiguous: Option<f64>,
    last_sent: Option<Instant>,
}

impl UserStats {
    /// Each frame moves the averages this far toward it.
    const WEIGHT: f64 = 0.2;

    /// Counts a frame sent at `now`, `latency` after its camera frame arrived.
    pub fn record(&mut self, now: Instant, latency: Duration) {
        let latency_ms = latency.as_secs_f64() * 1e3;
        if let Some(last) = self.last_sent {
            let interval = now.saturating_duration_since(last).as_secs_f64();
            if interval > 0.0 {
                let fps = 1.0 / interval;
                self.fps = if self.frames < 2 {
                    fps
                } else {
                    self.fps + Self::WEIGHT * (fps - self.fps)
                };
            }
            self.latency_ms += Self::WEIGHT * (latency_ms - self.latency_ms);
        } else {
            self.latency_ms = latency_ms;
        }
        self.frames += 1;
        self.last_sent = Some(now);
    }

    /// The fps as of `now`: zero once no frame has gone for two seconds.
    pub fn fps_at(&self, now: Instant) -> f64 {
        match self.last_sent {
            Some(last) if now.saturating_duration_since(last) < Duration::from_secs(2) => self.fps,
            _ => 0.0,
        }
    }
}

/// A key colour within keying distance of another user's in the same session.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}", self.message())]
pub struct KeyConflict {
    pub wanted: KeyColor,
    /// The user whose key colour it is too near.
    pub near: String,
    pub near_color: KeyColor,
    /// The nearest colour of the session's palette that is free, if any is.
    pub free: Option<KeyColor>,
}

impl KeyConflict {
    fn message(&self) -> String {
        let suggestion = match self.free {
            Some(free) => format!("the nearest free colour of the session's palette is {free}"),
            None => "every colour of the session's palette is taken".to_owned(),
        };
        format!(
            "key colour {} is within keying distance of {}'s {}: each would key out the cloth \
             the other's light colours; {suggestion}",
            self.wanted, self.near, self.near_color
        )
    }
}

/// Why a user could not join a world.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JoinRefused {
    #[error(transparent)]
    KeyConflict(KeyConflict),
    #[error("the session was closed by a reload of the server's configuration")]
    Retired,
}

/// A world's id: unique among every world the process has made, so that a session the
/// configuration drops and adds again is a new world, with new GPU state.
pub type WorldId = u64;

/// Whether a world's show is on, and since when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShowNow {
    pub show: Show,
    /// When it last started (`None`: it has run since serving began). The fire's flames are a
    /// function of the time since.
    pub since: Option<Instant>,
}

/// One dome session's world.
#[derive(Debug)]
pub struct World {
    /// The session's name, as a hello gives it.
    pub name: String,
    pub id: WorldId,
    /// The session's configuration: its tokens, palette and scene files. A reload changes
    /// its tokens in place.
    config: RwLock<SessionConfig>,
    /// The scenes the session may serve; the first is the one it starts with.
    choices: Vec<SceneChoice>,
    /// The scene in force and what is made from it; replaced whole by a switch or an edit of
    /// the phantoms.
    stage: RwLock<Arc<Stage>>,
    /// The lights this world's users control.
    pub lights: Arc<SceneLights>,
    show: Mutex<ShowNow>,
    /// Where the session's vehicle is.
    vehicle: Mutex<Vehicle>,
    /// Held by an operator's edit from the change to its commit to the store, so that the
    /// session's edits reach the store one at a time, in the order they were made.
    editing: tokio::sync::Mutex<()>,
    /// The revision of the session's stored state, the one its next edit is made on (0: never
    /// edited). Written only under `editing`, and at start-up.
    revision: AtomicU64,
    users: Mutex<BTreeMap<UserId, UserInfo>>,
    /// Set when the configuration no longer has the session: the render thread frees its GPU
    /// state, and no one joins it.
    retired: AtomicBool,
    /// Where the session is recorded, when the server records.
    recording: OnceLock<Arc<SessionRecorder>>,
    /// The newest frame of the session's dome output, for its displays (each holds a
    /// receiver while it is connected).
    dome_frames: tokio::sync::watch::Sender<Option<DomeFrame>>,
    /// Whether a task renders the dome output now (`crate::dome`): one at a time.
    dome_running: AtomicBool,
    /// The newest composite of a dome camera in the session, which the dome output shows
    /// reprojected while it is fresh (`crate::dome::CAMERA_FRESH`).
    dome_camera: Mutex<Option<DomeShot>>,
    /// The MJPEG streams of the dome output served now (`crate::mjpeg`).
    mjpeg_readers: AtomicUsize,
}

/// One reader of a session's dome MJPEG stream, counted as long as this is held
/// ([`World::add_mjpeg_reader`]).
#[derive(Debug)]
pub struct MjpegReader {
    world: Arc<World>,
}

impl Drop for MjpegReader {
    fn drop(&mut self) {
        self.world.mjpeg_readers.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A dome camera's composite: the rendered frame of a camera user whose pose has a fisheye
/// lens, with that camera, when it was made and whose it is.
#[derive(Debug, Clone)]
pub struct DomeShot {
    pub camera: crate::dome_camera::DomeCamera,
    /// RGBA8, the camera's frame size.
    pub rgba: Arc<[u8]>,
    pub at: Instant,
    pub user: UserId,
}

/// One frame of a session's dome output: a whole rendered-frame message (`MRDR` header and
/// JPEG), and the server's time it shows.
#[derive(Debug, Clone)]
pub struct DomeFrame {
    pub bytes: axum::body::Bytes,
    /// Where the JPEG starts in `bytes`: the header's length.
    pub payload_at: usize,
    pub at: Instant,
    /// Its number: the dome output's frames are numbered from 1.
    pub sequence: u64,
}

impl DomeFrame {
    /// The frame's JPEG, without its header.
    pub fn jpeg(&self) -> &[u8] {
        self.bytes.get(self.payload_at..).unwrap_or_default()
    }
}

impl World {
    /// A world serving `scene`, with no users yet, the scene's own lights, and the default
    /// key palette.
    pub fn new(name: &str, id: WorldId, scene: Arc<Scene>) -> Self {
        Self::configured(
            SessionConfig::named(name),
            id,
            vec![SceneChoice::named_by_scene(scene)],
        )
    }

    /// The world of the session `config` describes, which may serve each of `choices` (the
    /// first to start with).
    ///
    /// # Panics
    /// When `choices` is empty: a world serves a scene.
    pub fn configured(config: SessionConfig, id: WorldId, choices: Vec<SceneChoice>) -> Self {
        let name = config.name.clone();
        let first = choices.first().expect("a world has a scene");
        let stage = Stage::first(&name, first);
        let lights = Arc::new(SceneLights::new(
            stage.scene.light_specs.clone(),
            stage.environment_lights(),
        ));
        Self {
            name,
            id,
            config: RwLock::new(config),
            lights,
            stage: RwLock::new(Arc::new(stage)),
            choices,
            show: Mutex::new(ShowNow {
                show: Show::Running,
                since: None,
            }),
            vehicle: Mutex::new(Vehicle::default()),
            editing: tokio::sync::Mutex::new(()),
            revision: AtomicU64::new(0),
            users: Mutex::new(BTreeMap::new()),
            retired: AtomicBool::new(false),
            recording: OnceLock::new(),
            dome_frames: tokio::sync::watch::Sender::new(None),
            dome_running: AtomicBool::new(false),
            dome_camera: Mutex::new(None),
            mjpeg_readers: AtomicUsize::new(0),
        }
    }

    /// The session's dome output from now on: a display holds this while it is connected
    /// (the dome is rendered only while someone holds one).
    pub fn watch_dome(&self) -> tokio::sync::watch::Receiver<Option<DomeFrame>> {
        let mut watching = self.dome_frames.subscribe();
        // Only frames made from now on are news to this display.
        watching.mark_unchanged();
        watching
    }

    /// How many displays watch the dome output now.
    pub fn dome_watchers(&self) -> usize {
        self.dome_frames.receiver_count()
    }

    /// The number of the newest dome frame (0: none yet).
    pub fn dome_sequence(&self) -> u64 {
        self.dome_frames.borrow().as_ref().map_or(0, |f| f.sequence)
    }

    /// Hands the newest dome frame to every display watching.
    pub fn publish_dome(&self, frame: DomeFrame) {
        self.dome_frames.send_modify(|newest| *newest = Some(frame));
    }

    /// Keeps `shot` as the dome camera's newest composite: in place of its camera's last one,
    /// or of another camera's once that one is no longer fresh
    /// ([`CAMERA_FRESH`](crate::dome_camera::CAMERA_FRESH) older than `shot`), so that two
    /// fisheye cameras in one session do not take turns frame by frame. Returns whether it
    /// was kept.
    pub fn publish_dome_camera(&self, shot: DomeShot) -> bool {
        let mut kept = self
            .dome_camera
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        let taken = kept.as_ref().is_none_or(|old| {
            old.user == shot.user
                || shot.at.saturating_duration_since(old.at) > crate::dome_camera::CAMERA_FRESH
        });
        if taken {
            *kept = Some(shot);
        }
        taken
    }

    /// The dome camera's newest composite, if one was published.
    pub fn dome_camera(&self) -> Option<DomeShot> {
        self.dome_camera
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Counts one more reader of the dome's MJPEG stream, unless `max` read it already.
    pub fn add_mjpeg_reader(self: &Arc<Self>, max: u32) -> Option<MjpegReader> {
        let max = usize::try_from(max).unwrap_or(usize::MAX);
        self.mjpeg_readers
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()?;
        Some(MjpegReader {
            world: Arc::clone(self),
        })
    }

    /// The readers of the dome's MJPEG stream now.
    pub fn mjpeg_readers(&self) -> usize {
        self.mjpeg_readers.load(Ordering::SeqCst)
    }

    /// Takes the right to render the dome output; `false` when a task has it already.
    pub fn claim_dome(&self) -> bool {
        self.dome_running
            .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    }

    /// Gives the right to render the dome output back ([`World::claim_dome`]).
    pub fn release_dome(&self) {
        self.dome_running.store(false, Ordering::SeqCst);
    }

    /// Records the session with `recorder` from now on (once: later calls change nothing).
    pub fn record_to(&self, recorder: Arc<SessionRecorder>) {
        drop(self.recording.set(recorder));
    }

    /// The session's recorder, when it is recorded.
    pub fn recording(&self) -> Option<&Arc<SessionRecorder>> {
        self.recording.get()
    }

    /// Tells the recording, if any, the shared state now, as an edit at `at` left it (`None`:
    /// the recorder's clock now).
    fn record_state(&self, at: Option<Instant>) {
        if let Some(recording) = self.recording.get() {
            recording.state(at, &self.shared_state());
        }
    }

    /// Makes the show in force have run since `since` (a replay puts back the recorded one).
    pub(crate) fn set_show_since(&self, since: Option<Instant>) {
        self.show
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .since = since;
    }

    /// The session's configuration now (its tokens, palette and scene files).
    pub fn config(&self) -> SessionConfig {
        self.config
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The most pixels the session's frames are drawn at (its `max_render_pixels`).
    pub fn render_pixels(&self) -> u32 {
        self.config
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .render_pixels()
    }

    /// Takes a reloaded configuration of the session whose scenes are as they were: its
    /// tokens, for the hellos to come.
    pub fn reconfigure(&self, config: SessionConfig) {
        *self.config.write().unwrap_or_else(PoisonError::into_inner) = config;
    }

    /// The key colours suggested to a user whose colour conflicts: the session's palette, or
    /// six hues 60 degrees apart.
    pub fn palette(&self) -> Vec<KeyColor> {
        self.config
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .palette
            .clone()
            .unwrap_or_else(|| DEFAULT_PALETTE.to_vec())
    }

    /// Whether this world serves exactly `choices`: the same names, and scenes equal to them.
    pub fn serves(&self, choices: &[SceneChoice]) -> bool {
        self.choices.len() == choices.len()
            && self
                .choices
                .iter()
                .zip(choices)
                .all(|(a, b)| a.name == b.name && *a.scene == *b.scene)
    }

    /// The stage now: the scene in force and what is made from it.
    pub fn stage(&self) -> Arc<Stage> {
        Arc::clone(&self.stage.read().unwrap_or_else(PoisonError::into_inner))
    }

    /// The scene in force (with the operator's phantoms).
    pub fn scene(&self) -> Arc<Scene> {
        Arc::clone(&self.stage().scene)
    }

    /// The names of the scenes the session may switch to, the one it starts with first.
    pub fn scene_names(&self) -> Vec<String> {
        self.choices.iter().map(|c| c.name.clone()).collect()
    }

    /// The scene named `name` among the session's scenes, as its file has it.
    pub fn scene_of(&self, name: &str) -> Option<Arc<Scene>> {
        self.choices
            .iter()
            .find(|c| c.name == name)
            .map(|c| Arc::clone(&c.scene))
    }

    fn first_scene(&self) -> &str {
        self.choices.first().map_or("", |c| c.name.as_str())
    }

    /// The scene's colour transfer: each new user's starting settings.
    pub fn color_transfer(&self) -> ColorTransferSettings {
        self.stage().scene.color_transfer
    }

    /// The scene's keying: each new user's key settings.
    pub fn keying(&self) -> Keying {
        self.stage().scene.keying
    }

    /// Where the session's environment captures go: the stage's feed.
    pub fn environment(&self) -> Arc<EnvironmentFeed> {
        Arc::clone(&self.stage().environment)
    }

    /// Whether the show is on, and since when.
    pub fn show(&self) -> ShowNow {
        *self.show.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Where the session's vehicle is now.
    pub fn vehicle(&self) -> Vehicle {
        *self.vehicle.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Marks the world as no longer served: no one joins it, and the render thread frees it.
    pub fn retire(&self) {
        self.retired.store(true, Ordering::Release);
    }

    pub fn is_retired(&self) -> bool {
        self.retired.load(Ordering::Acquire)
    }

    /// The session's shared state now, as the store keeps it.
    pub fn shared_state(&self) -> SharedState {
        let stage = self.stage();
        SharedState {
            scene: Some(stage.scene_name.clone()),
            lights: operator_lights(&self.lights.current()),
            phantoms: stage.phantoms.clone(),
            show: self.show().show,
            vehicle: self.vehicle(),
        }
    }

    /// The stage `state` asks for, at the next version. Blocks while it computes the
    /// phantoms' shadows.
    fn make_stage(&self, state: &SharedState) -> Result<Stage, String> {
        let name = state.scene.as_deref().unwrap_or(self.first_scene());
        let Some(choice) = self.choices.iter().find(|c| c.name == name) else {
            return Err(format!(
                "session {:?} has no scene {name:?} (its scenes are {:?})",
                self.name,
                self.scene_names()
            ));
        };
        Stage::new(
            &self.name,
            choice,
            state.phantoms.clone(),
            self.stage().version + 1,
        )
        .map_err(|err| err.to_string())
    }

    /// Takes `state`, checked to fit: the new `stage` where there is one, the operator's
    /// lights (users' flashlights after them where they still fit), the show, the vehicle.
    fn take_state(&self, state: &SharedState, stage: Option<Stage>, now: Instant) {
        // The lights change under the stage's lock: the render thread, which reads the stage
        // before the lights, never draws a new stage with the old stage's lights.
        let mut current = self.stage.write().unwrap_or_else(PoisonError::into_inner);
        if let Some(stage) = stage {
            *current = Arc::new(stage);
        }
        self.lights.rebase(
            state.lights.clone(),
            current.environment_lights(),
            is_flashlight,
        );
        drop(current);
        *self.vehicle.lock().unwrap_or_else(PoisonError::into_inner) = state.vehicle;
        let mut show = self.show.lock().unwrap_or_else(PoisonError::into_inner);
        if show.show != state.show {
            *show = ShowNow {
                show: state.show,
                since: (state.show == Show::Running).then_some(now),
            };
        }
    }

    /// Waits until no other operator edit of this world is under way; the edit holds the guard
    /// until its commit is done.
    pub async fn edit(&self) -> tokio::sync::MutexGuard<'_, ()> {
        self.editing.lock().await
    }

    /// The revision of the session's stored state (0: never edited).
    pub fn revision(&self) -> u64 {
        self.revision.load(Ordering::Acquire)
    }

    /// Records that an edit, made under [`World::edit`]'s guard, was stored as `revision`.
    pub fn set_revision(&self, _editing: &tokio::sync::MutexGuard<'_, ()>, revision: u64) {
        self.revision.store(revision, Ordering::Release);
    }

    /// What the ray from `origin` along the unit `dir` hits first in this world's scene.
    pub fn pick(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<Picked> {
        self.stage().picker.as_ref()?.pick(origin, dir)
    }

    /// How the scene projects environment captures, if it has environment light.
    pub fn projection(&self) -> Option<Projection> {
        self.stage()
            .scene
            .environment
            .as_ref()
            .map(|e| e.projection)
    }

    /// Adds a user, unless the world is retired or their key colour conflicts with another's
    /// (only users who send camera frames have key colours that count, and only where the scene
    /// keys). The checks and the insert are one step under the users' lock, so two hellos at
    /// once cannot both take one colour, and a reload that retires the world and then removes
    /// its users misses none.
    ///
    /// # Errors
    /// [`JoinRefused`]: the [`KeyConflict`], naming the nearest free palette colour, or the
    /// world's retirement.
    pub fn join(&self, id: UserId, info: UserInfo) -> Result<(), JoinRefused> {
        let keying = self.keying();
        let mut users = self.users();
        if self.is_retired() {
            return Err(JoinRefused::Retired);
        }
        if keying.enabled && info.role.sends_camera() {
            self.check_key(&users, id, info.key_color, &info.key_params)
                .map_err(JoinRefused::KeyConflict)?;
        }
        users.insert(id, info);
        Ok(())
    }

    /// Changes a user's key, unless the new colour conflicts with another user's.
    ///
    /// # Errors
    /// The [`KeyConflict`]; the user's key is unchanged.
    pub fn set_key(
        &self,
        id: UserId,
        color: KeyColor,
        params: KeyParams,
    ) -> Result<(), KeyConflict> {
        let keying = self.keying();
        let mut users = self.users();
        let counts = keying.enabled && users.get(&id).is_some_and(|u| u.role.sends_camera());
        if counts {
            self.check_key(&users, id, color, &params)?;
        }
        if let Some(u) = users.get_mut(&id) {
            u.key_color = color;
            u.key_params = params;
        }
        Ok(())
    }

    fn check_key(
        &self,
        users: &BTreeMap<UserId, UserInfo>,
        id: UserId,
        color: KeyColor,
        params: &KeyParams,
    ) -> Result<(), KeyConflict> {
        let others: Vec<&UserInfo> = users
            .iter()
            .filter(|(other, u)| **other != id && u.role.sends_camera())
            .map(|(_, u)| u)
            .collect();
        let Some(near) = others
            .iter()
            .filter(|u| palette::within_reach(color, params, u.key_color, &u.key_params))
            .min_by(|a, b| {
                let d = |u: &UserInfo| palette::key_distance(color, u.key_color);
                d(a).total_cmp(&d(b))
            })
        else {
            return Ok(());
        };
        let taken: Vec<(KeyColor, KeyParams)> =
            others.iter().map(|u| (u.key_color, u.key_params)).collect();
        Err(KeyConflict {
            wanted: color,
            near: near.name.clone(),
            near_color: near.key_color,
            free: palette::nearest_free(color, params, &self.palette(), &taken),
        })
    }

    pub fn remove_user(&self, id: UserId) {
        self.users().remove(&id);
    }

    /// Ends user `id`'s session (they are told `removed`, close 4403); false when no such user
    /// is in this world.
    pub fn kick(&self, id: UserId) -> bool {
        match self.users().get(&id) {
            Some(u) => {
                u.removal.notify_one();
                true
            }
            None => false,
        }
    }

    /// Counts a rendered frame sent to user `id`.
    pub fn record_sent(&self, id: UserId, now: Instant, latency: Duration) {
        if let Some(u) = self.users().get_mut(&id) {
            u.stats.record(now, latency);
        }
    }

    /// Keeps the fraction of user `id`'s latest camera frame the key found ambiguous.
    pub fn record_ambiguous(&self, id: UserId, fraction: f64) {
        if let Some(u) = self.users().get_mut(&id) {
            u.stats.ambiguous = Some(fraction);
        }
    }

    pub fn set_pose(&self, id: UserId, pose: Pose) {
        if let Some(u) = self.users().get_mut(&id) {
            u.pose = Some(pose);
        }
    }

    /// Every user's id and latest pose, for those who have sent one.
    pub fn poses(&self) -> Vec<(UserId, Pose)> {
        self.users()
            .iter()
            .filter_map(|(id, u)| u.pose.map(|p| (*id, p)))
            .collect()
    }

    /// The world's users, sorted by id.
    /// How many users are connected.
    pub fn user_count(&self) -> usize {
        self.users().len()
    }

    pub fn user_list(&self) -> Vec<(UserId, UserInfo)> {
        self.users()
            .iter()
            .map(|(id, u)| (*id, u.clone()))
            .collect()
    }

    /// A poisoned lock only means a thread panicked while holding it; the map is still whole.
    fn users(&self) -> MutexGuard<'_, BTreeMap<UserId, UserInfo>> {
        self.users.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Every world a server serves, in the order of `[[sessions]]`; a reload of the configuration
/// adds, replaces and retires worlds while it serves.
#[derive(Debug, Default)]
pub struct Worlds {
    list: RwLock<Vec<Arc<World>>>,
    next_id: AtomicU64,
}

impl Worlds {
    /// One world per session of `config`, each with the scenes `scenes` gives it.
    ///
    /// # Errors
    /// The name of a session `scenes` has no scene for.
    pub fn new(config: &Config, scenes: &Scenes) -> Result<Self, String> {
        let worlds = Self::default();
        let list = config
            .sessions
            .iter()
            .map(|session| worlds.make(session, scenes))
            .collect::<Result<_, String>>()?;
        worlds.set(list);
        Ok(worlds)
    }

    /// A new world, with the next id, for `session`, serving the scenes `scenes` gives it; it
    /// is not served until it is in the list ([`Worlds::set`]).
    ///
    /// # Errors
    /// When `scenes` has no scene for the session.
    pub fn make(&self, session: &SessionConfig, scenes: &Scenes) -> Result<Arc<World>, String> {
        let choices = scenes
            .of(&session.name)
            .ok_or_else(|| format!("no scene for session {:?}", session.name))?;
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        Ok(Arc::new(World::configured(session.clone(), id, choices)))
    }

    /// Serves `list`, in its order, in place of the worlds before.
    pub fn set(&self, list: Vec<Arc<World>>) {
        *self.list.write().unwrap_or_else(PoisonError::into_inner) = list;
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Vec<Arc<World>>> {
        self.list.read().unwrap_or_else(PoisonError::into_inner)
    }

    /// The world of the session named `name`.
    pub fn get(&self, name: &str) -> Option<Arc<World>> {
        self.read().iter().find(|w| w.name == name).cloned()
    }

    /// The world with id `id`, while it is served.
    pub fn by_id(&self, id: WorldId) -> Option<Arc<World>> {
        self.read().iter().find(|w| w.id == id).cloned()
    }

    /// Every world served now, in order.
    pub fn list(&self) -> Vec<Arc<World>> {
        self.read().clone()
    }

    pub fn len(&self) -> usize {
        self.read().len()
    }

    pub fn is_empty(&self) -> bool {
        self.read().is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::Clock;
    use crate::config::FileConfig;
    use mrdome_protocol::Intrinsics;
    use std::path::Path;

    fn scene(name: &str) -> Arc<Scene> {
        let json = format!(r#"{{"name": "{name}"}}"#);
        Arc::new(Scene::from_json_str(&json, Path::new(".")).expect("a scene with a name"))
    }

    fn two_sessions() -> Config {
        FileConfig {
            sessions: vec![SessionConfig::named("north"), SessionConfig::named("south")],
            ..FileConfig::default()
        }
        .validate()
        .expect("valid")
    }

    fn info(name: &str, session: &str) -> UserInfo {
        UserInfo {
            name: name.into(),
            session: session.into(),
            role: Role::Visitor,
            key_color: KeyColor::new(0, 200, 60),
            key_params: KeyParams::default(),
            pose: None,
            stats: UserStats::default(),
            removal: Arc::default(),
        }
    }

    fn keyed(name: &str, role: Role, key_color: KeyColor) -> UserInfo {
        UserInfo {
            role,
            key_color,
            ..info(name, "north")
        }
    }

    #[test]
    fn a_key_colour_near_another_users_is_refused_with_the_nearest_free_one() {
        let world = World::new("north", 0, scene("ice"));
        let green = KeyColor::new(0, 200, 60);
        let magenta = KeyColor::new(210, 0, 190);
        world
            .join(1, keyed("ann", Role::Visitor, green))
            .expect("the first joins");
        let Err(JoinRefused::KeyConflict(conflict)) =
            world.join(2, keyed("bo", Role::Visitor, KeyColor::new(20, 210, 80)))
        else {
            panic!("a near green conflicts")
        };
        assert_eq!(
            (conflict.near.as_str(), conflict.near_color),
            ("ann", green)
        );
        let free = conflict.free.expect("the palette has free colours");
        assert!(free != green && DEFAULT_PALETTE.contains(&free));
        assert!(
            conflict.to_string().contains(&free.to_string()),
            "{conflict}"
        );
        assert_eq!(world.user_list().len(), 1, "a refused user is not added");
        world
            .join(2, keyed("bo", Role::Visitor, magenta))
            .expect("a distinct colour joins");

        // A display or capture client sends no camera: its key colour does not count.
        world
            .join(3, keyed("wall", Role::Display, green))
            .expect("displays key nothing");
        // set_key is held to the same rule, and a refused change leaves the key as it was.
        let err = world
            .set_key(2, green, KeyParams::default())
            .expect_err("Bo may not take Ann's green");
        assert_eq!(err.near, "ann");
        let bo = world
            .user_list()
            .into_iter()
            .find(|(id, _)| *id == 2)
            .expect("bo")
            .1;
        assert_eq!(bo.key_color, magenta);
        world
            .set_key(2, KeyColor::new(0, 80, 255), KeyParams::default())
            .expect("blue is free");
        // Ann may change her own key to a near shade: only others count.
        world
            .set_key(1, KeyColor::new(20, 210, 80), KeyParams::default())
            .expect("her own shade");
    }

    #[test]
    fn user_stats_follow_the_frames_and_fall_to_zero_when_they_stop() {
        let t0 = crate::clock::ManualClock::new().now();
        let mut stats = UserStats::default();
        for i in 0..20 {
            stats.record(
                t0 + Duration::from_millis(50 * i),
                Duration::from_millis(30),
            );
        }
        let last = t0 + Duration::from_millis(50 * 19);
        assert!((stats.fps_at(last) - 20.0).abs() < 0.01, "{}", stats.fps);
        assert!((stats.latency_ms - 30.0).abs() < 0.01);
        assert_eq!(stats.frames, 20);
        assert_eq!(stats.fps_at(last + Duration::from_secs(3)), 0.0);
    }

    #[test]
    fn a_kicked_user_is_notified_and_an_unknown_one_is_not_found() {
        let world = World::new("north", 0, scene("ice"));
        let user = info("ann", "north");
        let removal = Arc::clone(&user.removal);
        world.join(1, user).expect("joins");
        assert!(world.kick(1));
        assert!(!world.kick(2));
        // The permit is stored: the session hears it even if it waits only afterwards.
        let waited = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .expect("runtime")
            .block_on(async {
                tokio::time::timeout(Duration::from_secs(1), removal.notified()).await
            });
        assert!(waited.is_ok());
    }

    #[test]
    fn a_full_palette_says_so() {
        let config = SessionConfig {
            palette: Some(DEFAULT_PALETTE[..1].to_vec()),
            ..SessionConfig::named("north")
        };
        let world = World::configured(config, 0, vec![SceneChoice::named_by_scene(scene("ice"))]);
        world
            .join(1, keyed("ann", Role::Visitor, DEFAULT_PALETTE[0]))
            .expect("joins");
        let Err(JoinRefused::KeyConflict(conflict)) =
            world.join(2, keyed("bo", Role::Operator, DEFAULT_PALETTE[0]))
        else {
            panic!("the same colour conflicts")
        };
        assert_eq!(conflict.free, None);
        assert!(conflict.to_string().contains("every colour"), "{conflict}");
    }

    #[test]
    fn each_session_gets_a_world_of_its_own() {
        let config = two_sessions();
        let scenes = Scenes::Each(BTreeMap::from([
            ("north".to_owned(), scene("ice")),
            ("south".to_owned(), scene("sand")),
        ]));
        let worlds = Worlds::new(&config, &scenes).expect("worlds");
        let (north, south) = (
            worlds.get("north").expect("north"),
            worlds.get("south").expect("south"),
        );
        assert_ne!(north.id, south.id);
        assert_eq!(
            (north.scene().name.as_str(), south.scene().name.as_str()),
            ("ice", "sand")
        );
        assert!(!Arc::ptr_eq(&north.lights, &south.lights));
        assert!(!Arc::ptr_eq(&north.environment(), &south.environment()));

        north.join(1, info("ann", "north")).expect("joins");
        south.join(2, info("bo", "south")).expect("joins");
        let pose = Pose {
            position: [1.0, 1.6, 0.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics: Intrinsics::from_vertical_fov(4, 4, 60.0),
            lens: mrdome_protocol::Lens::Pinhole,
        };
        north.set_pose(1, pose);
        south.set_pose(1, pose); // not south's user: nothing happens
        assert_eq!(north.poses().len(), 1);
        assert!(south.poses().is_empty());
        assert_eq!(south.user_list()[0].0, 2);
    }

    #[test]
    fn one_scene_for_every_session_still_makes_separate_worlds() {
        let config = two_sessions();
        let worlds = Worlds::new(&config, &Scenes::from(scene("shared"))).expect("worlds");
        assert_eq!(worlds.len(), 2);
        let list = worlds.list();
        let [a, b] = [0, 1].map(|i| &list[i]);
        assert!(Arc::ptr_eq(&a.scene(), &b.scene()));
        assert!(!Arc::ptr_eq(&a.lights, &b.lights));
    }

    #[test]
    fn a_session_without_a_scene_is_an_error() {
        let scenes = Scenes::Each(BTreeMap::from([("north".to_owned(), scene("ice"))]));
        let err = Worlds::new(&two_sessions(), &scenes).expect_err("south has no scene");
        assert!(err.contains("south"), "{err}");
    }

    #[test]
    fn scenes_load_each_file_once_and_name_the_session_that_fails() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut file = FileConfig {
            scene: root.join("scenes/demo-dome.json"),
            sessions: vec![
                SessionConfig::named("north"),
                SessionConfig {
                    scene: Some(root.join("scenes/three-lights.json")),
                    scenes: vec![root.join("scenes/bunny-table.json")],
                    ..SessionConfig::named("south")
                },
                SessionConfig::named("east"),
            ],
            ..FileConfig::default()
        };
        let Scenes::Choices(each) =
            Scenes::load(&file.clone().validate().expect("valid")).expect("loads")
        else {
            panic!("per session")
        };
        assert!(Arc::ptr_eq(&each["north"][0].scene, &each["east"][0].scene));
        assert_ne!(each["north"][0].scene.name, each["south"][0].scene.name);
        // Each scene is known by its file name; a session's extra scenes follow its first.
        let names = |session: &str| {
            each[session]
                .iter()
                .map(|c| c.name.clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(names("north"), ["demo-dome"]);
        assert_eq!(names("south"), ["three-lights", "bunny-table"]);

        file.sessions[2].scene = Some(root.join("scenes/no-such-scene.json"));
        let err = Scenes::load(&file.validate().expect("valid")).expect_err("missing file");
        assert_eq!(err.session, "east");
        assert!(err.to_string().contains("no-such-scene.json"), "{err}");
    }
}
