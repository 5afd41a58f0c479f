//! A dome session's world: its scene, and everything its users change or see of each other. Each
//! `[[sessions]]` entry gets one [`World`]; nothing in one world reaches another. The render
//! thread keeps each world's GPU state (its own renderer, people, environment light and fire) by
//! [`World::index`], on the one device.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use mrdome_model::chroma_key::KeyParams;
use mrdome_model::chroma_key::palette::{self, DEFAULT_PALETTE};
use mrdome_model::lights::SceneLights;
use mrdome_model::raytrace::Picker;
use mrdome_model::scene::{Keying, Scene, SceneError};
use mrdome_model::sh::live::{EnvironmentFeed, Projection};
use mrdome_protocol::{ColorTransferSettings, KeyColor, LightSpec, Picked, Pose, Role};

use crate::config::Config;
use crate::frame_slot::UserId;
use crate::store::{SharedState, Store, StoreError};

/// How the ids of users' flashlights begin (`flashlight-<user id>`): lights that come and go
/// with their users, and no part of the session's shared state.
pub const FLASHLIGHT_ID_PREFIX: &str = "flashlight-";

/// Whether `light` is a user's flashlight.
pub fn is_flashlight(light: &LightSpec) -> bool {
    light.id().starts_with(FLASHLIGHT_ID_PREFIX)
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

/// The scene each dome session serves.
#[derive(Debug, Clone)]
pub enum Scenes {
    /// Every session serves this scene (each in a world of its own).
    Every(Arc<Scene>),
    /// Each session its own, by session name.
    Each(BTreeMap<String, Arc<Scene>>),
}

/// A session's scene file could not be loaded.
#[derive(Debug, thiserror::Error)]
#[error("session {session:?}: cannot load scene {path}: {source}")]
pub struct ScenesError {
    pub session: String,
    pub path: PathBuf,
    #[source]
    pub source: SceneError,
}

impl From<Arc<Scene>> for Scenes {
    fn from(scene: Arc<Scene>) -> Self {
        Self::Every(scene)
    }
}

impl Scenes {
    /// Loads the scene of every session in `config` (its own `scene`, or the top-level one),
    /// each file once however many sessions name it.
    ///
    /// # Errors
    /// The first session whose scene does not load.
    pub fn load(config: &Config) -> Result<Self, ScenesError> {
        let mut loaded: BTreeMap<&Path, Arc<Scene>> = BTreeMap::new();
        let mut each = BTreeMap::new();
        for session in &config.sessions {
            let path = config.scene_of(session);
            let scene = match loaded.get(path) {
                Some(scene) => Arc::clone(scene),
                None => {
                    let scene = Arc::new(Scene::load(path).map_err(|source| ScenesError {
                        session: session.name.clone(),
                        path: path.to_owned(),
                        source,
                    })?);
                    loaded.insert(path, Arc::clone(&scene));
                    scene
                }
            };
            each.insert(session.name.clone(), scene);
        }
        Ok(Self::Each(each))
    }

    /// The scene `session` serves, if it has one.
    pub fn of(&self, session: &str) -> Option<Arc<Scene>> {
        match self {
            Self::Every(scene) => Some(Arc::clone(scene)),
            Self::Each(each) => each.get(session).cloned(),
        }
    }
}

/// One dome session's world.
#[derive(Debug)]
pub struct World {
    /// The session's name, as a hello gives it.
    pub name: String,
    /// The world's place among the server's worlds (the order of `[[sessions]]`).
    pub index: usize,
    pub scene: Arc<Scene>,
    /// The scene's colour transfer: each new user's starting settings.
    pub color_transfer: ColorTransferSettings,
    /// The scene's keying: each new user's key settings.
    pub keying: Keying,
    /// The lights this world's users control.
    pub lights: Arc<SceneLights>,
    /// Held by an operator's edit of the lights from the change to its commit to the store, so
    /// that the session's edits reach the store one at a time, in the order they were made.
    editing: tokio::sync::Mutex<()>,
    /// The revision of the session's stored state, the one its next edit is made on (0: never
    /// edited). Written only under `editing`, and at start-up.
    revision: AtomicU64,
    /// The wand's ray test over the scene's meshes (`None` when it could not be built).
    picker: Option<Picker>,
    /// The newest live environment capture, for this world's renderer.
    pub environment: Arc<EnvironmentFeed>,
    /// How live environment captures are projected; `None` without environment light.
    projection: Option<Projection>,
    /// The key colours suggested to a user whose colour conflicts.
    palette: Vec<KeyColor>,
    users: Mutex<BTreeMap<UserId, UserInfo>>,
}

impl World {
    /// A world serving `scene`, with no users yet, the scene's own lights, and the default
    /// key palette.
    pub fn new(name: &str, index: usize, scene: Arc<Scene>) -> Self {
        Self::with_palette(name, index, scene, DEFAULT_PALETTE.to_vec())
    }

    /// [`World::new`] suggesting key colours from `palette`.
    pub fn with_palette(
        name: &str,
        index: usize,
        scene: Arc<Scene>,
        palette: Vec<KeyColor>,
    ) -> Self {
        let environment_lights = scene
            .environment
            .as_ref()
            .map_or(0, |e| e.point_lights.len());
        let lights = Arc::new(SceneLights::new(
            scene.light_specs.clone(),
            environment_lights,
        ));
        let picker = Picker::new(&scene)
            .inspect_err(|err| {
                tracing::error!(session = name, cause = %err, "cannot build the wand's ray test; pick finds nothing");
            })
            .ok();
        Self {
            name: name.to_owned(),
            index,
            color_transfer: scene.color_transfer,
            keying: scene.keying,
            lights,
            editing: tokio::sync::Mutex::new(()),
            revision: AtomicU64::new(0),
            picker,
            environment: Arc::new(EnvironmentFeed::default()),
            projection: scene.environment.as_ref().map(|e| e.projection),
            palette,
            scene,
            users: Mutex::new(BTreeMap::new()),
        }
    }

    /// Puts back the operator's lights a store kept at `revision`: `lights` replace every light
    /// but users' flashlights, in their order. Returns every light now.
    ///
    /// # Errors
    /// Why the lights do not fit this world's scene (two with one id, or past the limits with
    /// the scene's environment lights); nothing changes then.
    pub fn restore(&self, lights: Vec<LightSpec>, revision: u64) -> Result<Vec<LightSpec>, String> {
        let all = self.lights.replace(lights, |l| !is_flashlight(l))?;
        self.revision.store(revision, Ordering::Release);
        Ok(all)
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
        self.picker.as_ref()?.pick(origin, dir)
    }

    /// How the scene projects environment captures, if it has environment light.
    pub fn projection(&self) -> Option<Projection> {
        self.projection
    }

    /// Adds a user, unless their key colour conflicts with another's (only users who send
    /// camera frames have key colours that count, and only where the scene keys); the check
    /// and the insert are one step, so two hellos at once cannot both take one colour.
    ///
    /// # Errors
    /// The [`KeyConflict`], naming the nearest free palette colour.
    pub fn join(&self, id: UserId, info: UserInfo) -> Result<(), KeyConflict> {
        let mut users = self.users();
        if self.keying.enabled && info.role.sends_camera() {
            self.check_key(&users, id, info.key_color, &info.key_params)?;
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
        let mut users = self.users();
        let counts = self.keying.enabled && users.get(&id).is_some_and(|u| u.role.sends_camera());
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
            free: palette::nearest_free(color, params, &self.palette, &taken),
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

/// Why an edit of a world's lights was not made.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The scene's lights refused the change, for this reason.
    #[error("{0}")]
    Refused(String),
    /// The edit was made on a revision that is no longer the current one.
    #[error("the edit was made on revision {base}, but the session is at revision {current}")]
    Conflict { base: u64, current: u64 },
    /// An operator's change could not be committed to the store, and was rolled back.
    #[error("the change could not be saved")]
    NotSaved,
}

/// Why an operator's edit did not reach the store.
#[derive(Debug, thiserror::Error)]
enum SaveError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the store task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// A made edit: the session's revision after it, and every light now.
#[derive(Debug, Clone, PartialEq)]
pub struct Edited {
    pub revision: u64,
    pub lights: Vec<LightSpec>,
}

impl World {
    /// Makes an operator's `change` to the world's lights and, with a `store`, commits the
    /// operator's lights it leaves before it returns, so that an answer means the edit is
    /// durable. Where `base_revision` is given and is not the current revision, nothing
    /// changes. A commit that fails rolls the change back.
    ///
    /// The commit runs on the blocking pool (`spawn_blocking`): it waits for SQLite's fsync,
    /// which must not hold a runtime worker, and the store's one connection already
    /// serialises the writes that SQLite would serialise anyway, so a thread of the store's
    /// own would add a channel and an answer per edit and nothing else. The world's edit
    /// guard, held from the change to the commit, keeps two operators' edits in the same
    /// order in the world and in the store.
    ///
    /// # Errors
    /// [`EditError`]: refused by the lights, a stale base revision, or not saved.
    pub async fn edit_lights(
        self: &Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        change: impl FnOnce(&SceneLights) -> Result<Vec<LightSpec>, String>,
    ) -> Result<Edited, EditError> {
        let editing = self.edit().await;
        let current = self.revision();
        if let Some(base) = base_revision
            && base != current
        {
            return Err(EditError::Conflict { base, current });
        }
        let before = operator_lights(&self.lights.current());
        let all = change(&self.lights).map_err(EditError::Refused)?;
        let unsaved = Edited {
            revision: current,
            lights: all.clone(),
        };
        let Some(store) = store else {
            return Ok(unsaved);
        };
        let state = SharedState {
            lights: operator_lights(&all),
        };
        if state.lights == before {
            // Nothing the store keeps has changed (a light set as it was).
            return Ok(unsaved);
        }
        let session = self.name.clone();
        let saved =
            tokio::task::spawn_blocking(move || store.commit(&session, Some(current), &state))
                .await
                .map_err(SaveError::from)
                .and_then(|committed| committed.map_err(SaveError::from));
        match saved {
            Ok(revision) => {
                self.set_revision(&editing, revision);
                tracing::debug!(session = %self.name, revision, "lights saved");
                Ok(Edited {
                    revision,
                    lights: all,
                })
            }
            Err(cause) => {
                tracing::error!(session = %self.name, %cause, "cannot save the lights; the change is undone");
                // Only another user's flashlight, turned on meanwhile, can leave the lights
                // before the change no room; they then stay as changed, unsaved.
                if let Err(reason) = self.lights.replace(before, |l| !is_flashlight(l)) {
                    tracing::error!(%reason, "cannot undo the unsaved change to the lights");
                }
                Err(EditError::NotSaved)
            }
        }
    }
}

impl World {
    /// The operator's lights and the revision they are at, read under the edit guard so that
    /// the two are one moment's.
    pub async fn exported(&self) -> Edited {
        let _editing = self.edit().await;
        Edited {
            revision: self.revision(),
            lights: operator_lights(&self.lights.current()),
        }
    }
}

/// Every world a server serves, in the order of `[[sessions]]`.
#[derive(Debug, Default)]
pub struct Worlds {
    list: Vec<Arc<World>>,
}

impl Worlds {
    /// One world per session of `config`, each with the scene `scenes` gives it.
    ///
    /// # Errors
    /// The name of a session `scenes` has no scene for.
    pub fn new(config: &Config, scenes: &Scenes) -> Result<Self, String> {
        let list = config
            .sessions
            .iter()
            .enumerate()
            .map(|(index, session)| {
                let scene = scenes
                    .of(&session.name)
                    .ok_or_else(|| format!("no scene for session {:?}", session.name))?;
                let palette = session
                    .palette
                    .clone()
                    .unwrap_or_else(|| DEFAULT_PALETTE.to_vec());
                Ok(Arc::new(World::with_palette(
                    &session.name,
                    index,
                    scene,
                    palette,
                )))
            })
            .collect::<Result<_, String>>()?;
        Ok(Self { list })
    }

    /// The world of the session named `name`.
    pub fn get(&self, name: &str) -> Option<&Arc<World>> {
        self.list.iter().find(|w| w.name == name)
    }

    pub fn iter(&self) -> impl Iterator<Item = &Arc<World>> {
        self.list.iter()
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::Clock;
    use crate::config::{FileConfig, SessionConfig};
    use mrdome_protocol::Intrinsics;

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
        let conflict = world
            .join(2, keyed("bo", Role::Visitor, KeyColor::new(20, 210, 80)))
            .expect_err("a near green conflicts");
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
        let world = World::with_palette("north", 0, scene("ice"), DEFAULT_PALETTE[..1].to_vec());
        world
            .join(1, keyed("ann", Role::Visitor, DEFAULT_PALETTE[0]))
            .expect("joins");
        let conflict = world
            .join(2, keyed("bo", Role::Operator, DEFAULT_PALETTE[0]))
            .expect_err("the same colour");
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
        assert_eq!((north.index, south.index), (0, 1));
        assert_eq!(
            (north.scene.name.as_str(), south.scene.name.as_str()),
            ("ice", "sand")
        );
        assert!(!Arc::ptr_eq(&north.lights, &south.lights));
        assert!(!Arc::ptr_eq(&north.environment, &south.environment));

        north.join(1, info("ann", "north")).expect("joins");
        south.join(2, info("bo", "south")).expect("joins");
        let pose = Pose {
            position: [1.0, 1.6, 0.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics: Intrinsics::from_vertical_fov(4, 4, 60.0),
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
        let [a, b] = [0, 1].map(|i| worlds.iter().nth(i).expect("two worlds"));
        assert!(Arc::ptr_eq(&a.scene, &b.scene));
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
                    ..SessionConfig::named("south")
                },
                SessionConfig::named("east"),
            ],
            ..FileConfig::default()
        };
        let Scenes::Each(each) =
            Scenes::load(&file.clone().validate().expect("valid")).expect("loads")
        else {
            panic!("per session")
        };
        assert!(Arc::ptr_eq(&each["north"], &each["east"]));
        assert_ne!(each["north"].name, each["south"].name);

        file.sessions[2].scene = Some(root.join("scenes/no-such-scene.json"));
        let err = Scenes::load(&file.validate().expect("valid")).expect_err("missing file");
        assert_eq!(err.session, "east");
        assert!(err.to_string().contains("no-such-scene.json"), "{err}");
    }
}
