//! An operator's edits of a world's shared state: its lights, and its stage (scene, phantoms)
//! and show. Each is made under the world's edit guard and, with a store, committed before it
//! is answered, so that an answer means the edit is durable; an edit made on a stale base
//! revision changes nothing.
//!
//! Each edit runs in a task of its own (`tokio::spawn`) that holds the guard from the change to
//! the commit and the world's taking it: a caller that goes away (an HTTP client that hangs up)
//! cannot leave an edit committed but not taken, so the world's revision is always the store's.
//! The commit runs on the blocking pool (`spawn_blocking`): it waits for SQLite's fsync, which
//! must not hold a runtime worker, and the store's one connection already serialises the writes
//! that SQLite would serialise anyway, so a thread of the store's own would add a channel and an
//! answer per edit and nothing else. A world a reload has retired takes no more edits.

use std::sync::Arc;
use std::time::Instant;

use mrdome_model::lights::SceneLights;
use mrdome_model::scene::{PhantomSpec, Scene};
use mrdome_protocol::LightSpec;

use super::stage::Stage;
use super::{World, is_flashlight, operator_lights};
use crate::store::{SharedState, Store, StoreError};

/// Why an edit of a world's shared state was not made.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The world refused the change, for this reason.
    #[error("{0}")]
    Refused(String),
    /// The edit was made on a revision that is no longer the current one.
    #[error("the edit was made on revision {base}, but the session is at revision {current}")]
    Conflict { base: u64, current: u64 },
    /// An operator's change could not be committed to the store, and was rolled back.
    #[error("the change could not be saved")]
    NotSaved,
    /// The session was closed or replaced by a reload of the configuration.
    #[error("the session was closed or changed by a reload of the server's configuration")]
    Retired,
    /// The edit failed inside the server (a task that panicked); nothing changed.
    #[error("the edit failed: {0}")]
    Failed(String),
}

/// Why an operator's edit did not reach the store.
#[derive(Debug, thiserror::Error)]
enum SaveError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the store task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// A made edit of the lights: the session's revision after it, and every light now.
#[derive(Debug, Clone, PartialEq)]
pub struct Edited {
    pub revision: u64,
    pub lights: Vec<LightSpec>,
}

/// The session's shared state, the revision it is at and the stage it shows, one moment's.
#[derive(Debug, Clone)]
pub struct Exported {
    pub revision: u64,
    pub state: SharedState,
    pub stage: Arc<Stage>,
}

impl World {
    /// Makes an operator's `change` to the world's lights and, with a `store`, commits the
    /// shared state it leaves before it returns. Where `base_revision` is given and is not the
    /// current revision, nothing changes. A commit that fails rolls the change back.
    ///
    /// # Errors
    /// [`EditError`]: refused by the lights, a stale base revision, not saved, or a retired
    /// world.
    pub async fn edit_lights(
        self: &Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        change: impl FnOnce(&SceneLights) -> Result<Vec<LightSpec>, String> + Send + 'static,
    ) -> Result<Edited, EditError> {
        let world = Arc::clone(self);
        let edited =
            run_to_completion(async move { world.lights_edit(store, base_revision, change).await })
                .await;
        if edited.is_ok() {
            self.record_state(None);
        }
        edited
    }

    async fn lights_edit(
        self: Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        change: impl FnOnce(&SceneLights) -> Result<Vec<LightSpec>, String>,
    ) -> Result<Edited, EditError> {
        let editing = self.edit().await;
        let current = self.checked_revision(base_revision)?;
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
            ..self.shared_state()
        };
        if state.lights == before {
            // Nothing the store keeps has changed (a light set as it was).
            return Ok(unsaved);
        }
        match self.save(store, current, state).await {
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

    /// Makes an operator's edit of the whole shared state: `next` turns the state now into the
    /// one wanted (another scene, other phantoms, the show stopped or started, an imported
    /// state); it runs under the edit guard, so what it reads of the world is the state it
    /// edits. The new stage is made (the phantoms' shadows computed) on the blocking pool and
    /// checked before anything changes; with a `store` the state is committed, and only then
    /// does the world take it. A show started at `now` runs from `now`.
    ///
    /// # Errors
    /// [`EditError`]: an unknown scene, phantoms or lights that do not fit it, a stale base
    /// revision, not saved (nothing changed), or a retired world.
    pub async fn edit_state(
        self: &Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        now: Instant,
        next: impl FnOnce(SharedState) -> Result<SharedState, String> + Send + 'static,
    ) -> Result<Exported, EditError> {
        let world = Arc::clone(self);
        let edited =
            run_to_completion(
                async move { world.state_edit(store, base_revision, now, next).await },
            )
            .await;
        if edited.is_ok() {
            self.record_state(Some(now));
        }
        edited
    }

    /// Switches the world to its scene `name`: the lights and phantoms become that scene's
    /// own (users' flashlights stay where they fit), the show as it was. Switching to the scene
    /// in force changes nothing.
    ///
    /// # Errors
    /// As [`World::edit_state`]; a scene the session does not have is `Refused`.
    pub async fn switch_scene(
        self: &Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        now: Instant,
        name: &str,
    ) -> Result<Exported, EditError> {
        let Some(scene) = self.scene_of(name) else {
            return Err(EditError::Refused(format!(
                "session {:?} has no scene {name:?} (its scenes are {:?})",
                self.name,
                self.scene_names()
            )));
        };
        let name = name.to_owned();
        self.edit_state(store, base_revision, now, move |state| {
            if state.scene.as_deref() == Some(name.as_str()) {
                return Ok(state);
            }
            Ok(switched(&state, name, &scene))
        })
        .await
    }

    async fn state_edit(
        self: Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        now: Instant,
        next: impl FnOnce(SharedState) -> Result<SharedState, String>,
    ) -> Result<Exported, EditError> {
        let editing = self.edit().await;
        let current = self.checked_revision(base_revision)?;
        let before = self.shared_state();
        let wanted = self.normalised(next(before.clone()).map_err(EditError::Refused)?);
        let stage = self.stage();
        let same_stage = wanted.scene.as_deref() == Some(stage.scene_name.as_str())
            && wanted.phantoms == stage.phantoms;
        let staged = if same_stage {
            None
        } else {
            let world = Arc::clone(&self);
            let state = wanted.clone();
            let made = tokio::task::spawn_blocking(move || world.make_stage(&state))
                .await
                .map_err(|join| EditError::Failed(format!("making the new stage: {join}")))?;
            Some(made.map_err(EditError::Refused)?)
        };
        let environment_lights = staged
            .as_ref()
            .map_or_else(|| stage.environment_lights(), Stage::environment_lights);
        // The lights must fit the stage they will light before anything is saved.
        SceneLights::validate(&wanted.lights, environment_lights).map_err(EditError::Refused)?;
        let revision = match store {
            Some(store) if wanted != before => {
                let revision = match self.save(store, current, wanted.clone()).await {
                    Ok(revision) => revision,
                    Err(cause) => {
                        tracing::error!(session = %self.name, %cause, "cannot save the session's state; nothing changed");
                        return Err(EditError::NotSaved);
                    }
                };
                self.set_revision(&editing, revision);
                revision
            }
            _ => current,
        };
        self.take_state(&wanted, staged, now);
        tracing::debug!(session = %self.name, revision, "state saved");
        Ok(Exported {
            revision,
            state: wanted,
            stage: self.stage(),
        })
    }

    /// `state` as the store writes it: its scene by name, its phantoms with every default, so
    /// that equal states are one document.
    fn normalised(&self, mut state: SharedState) -> SharedState {
        if state.scene.is_none() {
            state.scene = Some(self.first_scene().to_owned());
        }
        state.phantoms = state
            .phantoms
            .map(|specs| specs.iter().map(PhantomSpec::with_defaults).collect());
        state
    }

    /// The shared state, the revision it is at and the stage, read under the edit guard so
    /// that they are one moment's.
    pub async fn exported(&self) -> Exported {
        let _editing = self.edit().await;
        Exported {
            revision: self.revision(),
            state: self.shared_state(),
            stage: self.stage(),
        }
    }

    /// Puts back the shared state a store kept at `revision`, as serving starts. A scene the
    /// session no longer has (its file renamed or dropped from the configuration) gives way to
    /// the session's first scene with that scene's lights, with a warning: a museum's server
    /// still starts. Returns every light now.
    ///
    /// # Errors
    /// Why the state does not fit this world's scene (phantoms or lights past its limits);
    /// nothing changes then.
    pub fn restore(
        &self,
        state: &SharedState,
        revision: u64,
        now: Instant,
    ) -> Result<Vec<LightSpec>, String> {
        let mut state = self.normalised(state.clone());
        if let Some(name) = state.scene.as_deref()
            && self.scene_of(name).is_none()
        {
            tracing::warn!(
                session = %self.name,
                stored = name,
                serves = self.first_scene(),
                "the stored scene is not one of the session's scenes: serving its first, with its own lights and phantoms"
            );
            let first = &self.choices[0];
            state = switched(&state, first.name.clone(), &first.scene);
        }
        let stage = self.make_stage(&state)?;
        SceneLights::validate(&state.lights, stage.environment_lights())?;
        self.take_state(&state, Some(stage), now);
        self.revision
            .store(revision, std::sync::atomic::Ordering::Release);
        Ok(self.lights.current())
    }

    /// The current revision, unless `base_revision` names another or the world is retired;
    /// called under the edit guard.
    fn checked_revision(&self, base_revision: Option<u64>) -> Result<u64, EditError> {
        if self.is_retired() {
            return Err(EditError::Retired);
        }
        let current = self.revision();
        match base_revision {
            Some(base) if base != current => Err(EditError::Conflict { base, current }),
            _ => Ok(current),
        }
    }

    /// Commits `state` on the blocking pool as the edit after revision `current`.
    async fn save(
        &self,
        store: Arc<Store>,
        current: u64,
        state: SharedState,
    ) -> Result<u64, SaveError> {
        let session = self.name.clone();
        tokio::task::spawn_blocking(move || store.commit(&session, Some(current), &state))
            .await
            .map_err(SaveError::from)
            .and_then(|committed| committed.map_err(SaveError::from))
    }
}

/// `state` switched to the scene `name` (which is `scene`): the scene's own lights and
/// phantoms, the show and the vehicle as they were.
fn switched(state: &SharedState, name: String, scene: &Scene) -> SharedState {
    SharedState {
        scene: Some(name),
        lights: scene.light_specs.clone(),
        phantoms: None,
        show: state.show,
        vehicle: state.vehicle,
    }
}

/// Runs `edit` to its end in a task of its own, whether or not its caller still waits.
async fn run_to_completion<T: Send + 'static>(
    edit: impl std::future::Future<Output = Result<T, EditError>> + Send + 'static,
) -> Result<T, EditError> {
    tokio::spawn(edit)
        .await
        .map_err(|join| EditError::Failed(join.to_string()))?
}
