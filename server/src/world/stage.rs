//! What a world shows: the scenes a session may serve ([`Scenes`], [`SceneChoice`]), and the
//! [`Stage`], the scene in force with the operator's phantoms and everything made from them.
//! A stage never changes; an operator's scene switch or phantom edit makes a new one, with the
//! next version, and the render thread rebuilds the world's renderer when the version moves.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mrdome_model::raytrace::Picker;
use mrdome_model::scene::{PhantomSpec, Scene, SceneError};
use mrdome_model::sh::live::EnvironmentFeed;

use crate::config::Config;

/// One scene a session may serve, and the name an operator switches to it by.
#[derive(Debug, Clone)]
pub struct SceneChoice {
    pub name: String,
    pub scene: Arc<Scene>,
}

impl SceneChoice {
    /// `scene`, known by its own `name`.
    pub fn named_by_scene(scene: Arc<Scene>) -> Self {
        Self {
            name: scene.name.clone(),
            scene,
        }
    }
}

/// The scenes each dome session may serve.
#[derive(Debug, Clone)]
pub enum Scenes {
    /// Every session serves this scene (each in a world of its own).
    Every(Arc<Scene>),
    /// Each session its own, by session name.
    Each(BTreeMap<String, Arc<Scene>>),
    /// Each session its scenes, by session name: the first is the one it starts with.
    Choices(BTreeMap<String, Vec<SceneChoice>>),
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
    /// Loads the scenes of every session in `config` (its own `scene`, or the top-level one,
    /// then its `scenes`), each file once however many sessions name it.
    ///
    /// # Errors
    /// The first session with a scene that does not load.
    pub fn load(config: &Config) -> Result<Self, ScenesError> {
        let mut loaded: BTreeMap<&Path, Arc<Scene>> = BTreeMap::new();
        let mut each = BTreeMap::new();
        for session in &config.sessions {
            let mut choices = Vec::new();
            for (name, path) in config.scenes_of(session) {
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
                choices.push(SceneChoice { name, scene });
            }
            each.insert(session.name.clone(), choices);
        }
        Ok(Self::Choices(each))
    }

    /// The scenes `session` may serve, the one it starts with first; `None` for a session
    /// these scenes do not cover.
    pub fn of(&self, session: &str) -> Option<Vec<SceneChoice>> {
        match self {
            Self::Every(scene) => Some(vec![SceneChoice::named_by_scene(Arc::clone(scene))]),
            Self::Each(each) => Some(vec![SceneChoice::named_by_scene(Arc::clone(
                each.get(session)?,
            ))]),
            Self::Choices(each) => each.get(session).filter(|c| !c.is_empty()).cloned(),
        }
    }
}

/// The scene a world shows now, with the operator's phantoms, and what is made from it.
#[derive(Debug)]
pub struct Stage {
    /// The scene's name among the session's scenes.
    pub scene_name: String,
    /// The scene as drawn: the chosen scene with the operator's phantoms, if they edited them.
    pub scene: Arc<Scene>,
    /// The operator's phantoms (`None`: the scene's own).
    pub phantoms: Option<Vec<PhantomSpec>>,
    /// The wand's ray test over the scene's meshes (`None` when it could not be built).
    pub(super) picker: Option<Picker>,
    /// The newest live environment capture, for this stage's renderer: a new stage starts a
    /// new feed, since a capture is projected for one scene's environment.
    pub environment: Arc<EnvironmentFeed>,
    /// One more than the stage before it; the render thread rebuilds the world's renderer when
    /// it moves.
    pub version: u64,
}

impl Stage {
    /// The stage of `choice` with `phantoms` (the scene's own when `None`), at `version`. It
    /// computes the phantoms' shadows and the wand's ray test, so it takes a while for a large
    /// scene: async code calls it on the blocking pool.
    ///
    /// # Errors
    /// The phantoms' [`SceneError`], naming the phantom and field at fault.
    pub fn new(
        session: &str,
        choice: &SceneChoice,
        phantoms: Option<Vec<PhantomSpec>>,
        version: u64,
    ) -> Result<Self, SceneError> {
        let scene = match &phantoms {
            None => Arc::clone(&choice.scene),
            Some(specs) => Arc::new(choice.scene.with_phantoms(specs)?),
        };
        Ok(Self::with_scene(session, choice, scene, phantoms, version))
    }

    /// The stage a world starts with: `choice` as it is, at version 0.
    pub(super) fn first(session: &str, choice: &SceneChoice) -> Self {
        Self::with_scene(session, choice, Arc::clone(&choice.scene), None, 0)
    }

    fn with_scene(
        session: &str,
        choice: &SceneChoice,
        scene: Arc<Scene>,
        phantoms: Option<Vec<PhantomSpec>>,
        version: u64,
    ) -> Self {
        let picker = Picker::new(&scene)
            .inspect_err(|err| {
                tracing::error!(session, cause = %err, "cannot build the wand's ray test; pick finds nothing");
            })
            .ok();
        Self {
            scene_name: choice.name.clone(),
            scene,
            phantoms,
            picker,
            environment: Arc::new(EnvironmentFeed::default()),
            version,
        }
    }

    /// The phantoms now, as an operator edits them, every default spelled out.
    pub fn phantom_specs(&self) -> Vec<PhantomSpec> {
        self.scene.phantoms.iter().map(|p| p.spec()).collect()
    }

    /// The phantoms now with `phantom` in place of the one with its id, or after them.
    pub fn phantom_specs_with(&self, phantom: PhantomSpec) -> Vec<PhantomSpec> {
        let mut phantoms = self.phantom_specs();
        match phantoms.iter_mut().find(|p| p.id == phantom.id) {
            Some(slot) => *slot = phantom,
            None => phantoms.push(phantom),
        }
        phantoms
    }

    /// How many point basis lights the scene's environment adds to its lights.
    pub fn environment_lights(&self) -> usize {
        self.scene
            .environment
            .as_ref()
            .map_or(0, |e| e.point_lights.len())
    }
}
