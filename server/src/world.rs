//! A dome session's world: its scene, and everything its users change or see of each other. Each
//! `[[sessions]]` entry gets one [`World`]; nothing in one world reaches another. The render
//! thread keeps each world's GPU state (its own renderer, people, environment light and fire) by
//! [`World::index`], on the one device.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use mrdome_model::lights::SceneLights;
use mrdome_model::raytrace::Picker;
use mrdome_model::scene::{Keying, Scene, SceneError};
use mrdome_model::sh::live::{EnvironmentFeed, Projection};
use mrdome_protocol::{ColorTransferSettings, KeyColor, Picked, Pose};

use crate::config::Config;
use crate::frame_slot::UserId;

/// What the server knows of a connected user. The render thread reads the tracked poses
/// ([`World::poses`]) for the imposters.
#[derive(Debug, Clone)]
pub struct UserInfo {
    pub name: String,
    pub session: String,
    /// The key colour in force (the hello's, until `set_key` or `calibrate_key`).
    pub key_color: KeyColor,
    /// The pose of the user's latest valid frame or pose update.
    pub pose: Option<Pose>,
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
    /// The wand's ray test over the scene's meshes (`None` when it could not be built).
    picker: Option<Picker>,
    /// The newest live environment capture, for this world's renderer.
    pub environment: Arc<EnvironmentFeed>,
    /// How live environment captures are projected; `None` without environment light.
    projection: Option<Projection>,
    users: Mutex<BTreeMap<UserId, UserInfo>>,
}

impl World {
    /// A world serving `scene`, with no users yet and the scene's own lights.
    pub fn new(name: &str, index: usize, scene: Arc<Scene>) -> Self {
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
            picker,
            environment: Arc::new(EnvironmentFeed::default()),
            projection: scene.environment.as_ref().map(|e| e.projection),
            scene,
            users: Mutex::new(BTreeMap::new()),
        }
    }

    /// What the ray from `origin` along the unit `dir` hits first in this world's scene.
    pub fn pick(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<Picked> {
        self.picker.as_ref()?.pick(origin, dir)
    }

    /// How the scene projects environment captures, if it has environment light.
    pub fn projection(&self) -> Option<Projection> {
        self.projection
    }

    pub fn add_user(&self, id: UserId, info: UserInfo) {
        self.users().insert(id, info);
    }

    pub fn remove_user(&self, id: UserId) {
        self.users().remove(&id);
    }

    pub fn set_key_color(&self, id: UserId, key_color: KeyColor) {
        if let Some(u) = self.users().get_mut(&id) {
            u.key_color = key_color;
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
                Ok(Arc::new(World::new(&session.name, index, scene)))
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
            key_color: KeyColor::new(0, 200, 60),
            pose: None,
        }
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

        north.add_user(1, info("ann", "north"));
        south.add_user(2, info("bo", "south"));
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
