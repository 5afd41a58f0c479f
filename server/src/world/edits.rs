//! An operator's edits of a world's shared state: its lights, and its stage (scene, phantoms)
//! and show. Each is made under the world's edit guard and, with a store, committed before it
//! is answered, so that an answer means the edit is durable; an edit made on a stale base
//! revision changes nothing.
//!
//! The commit runs on the blocking pool (`spawn_blocking`): it waits for SQLite's fsync, which
//! must not hold a runtime worker, and the store's one connection already serialises the writes
//! that SQLite would serialise anyway, so a thread of the store's own would add a channel and an
//! answer per edit and nothing else. The guard, held from the change to the commit, keeps two
//! operators' edits in the same order in the world and in the store.

use std::sync::Arc;
use std::time::Instant;

use mrdome_model::lights::SceneLights;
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

/// The session's shared state and the revision it is at, one moment's.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    pub revision: u64,
    pub state: SharedState,
}

impl World {
    /// Makes an operator's `change` to the world's lights and, with a `store`, commits the
    /// shared state it leaves before it returns. Where `base_revision` is given and is not the
    /// current revision, nothing changes. A commit that fails rolls the change back.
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
    /// state). The new stage is made (the phantoms' shadows computed) on the blocking pool and
    /// checked before anything changes; with a `store` the state is committed, and only then
    /// does the world take it. A show started at `now` runs from `now`.
    ///
    /// # Errors
    /// [`EditError`]: an unknown scene, phantoms or lights that do not fit it, a stale base
    /// revision, or not saved (nothing changed).
    pub async fn edit_state(
        self: &Arc<Self>,
        store: Option<Arc<Store>>,
        base_revision: Option<u64>,
        now: Instant,
        next: impl FnOnce(SharedState) -> Result<SharedState, String>,
    ) -> Result<Exported, EditError> {
        let editing = self.edit().await;
        let current = self.checked_revision(base_revision)?;
        let before = self.shared_state();
        let wanted = next(before.clone()).map_err(EditError::Refused)?;
        let stage = self.stage();
        let same_stage = wanted.scene.as_deref().unwrap_or(self.first_scene()) == stage.scene_name
            && wanted.phantoms == stage.phantoms;
        let staged = if same_stage {
            None
        } else {
            let world = Arc::clone(self);
            let state = wanted.clone();
            let made = tokio::task::spawn_blocking(move || world.make_stage(&state))
                .await
                .map_err(|join| EditError::Refused(format!("the new stage failed: {join}")))?;
            Some(made.map_err(EditError::Refused)?)
        };
        let environment_lights = staged
            .as_ref()
            .map_or_else(|| stage.environment_lights(), Stage::environment_lights);
        // The lights must fit the stage they will light before anything is saved.
        SceneLights::new(Vec::new(), environment_lights)
            .replace(wanted.lights.clone(), |_| true)
            .map_err(EditError::Refused)?;
        let revision = match store {
            Some(store) if wanted != before => {
                let revision = self.save(store, current, wanted.clone()).await.map_err(|cause| {
                    tracing::error!(session = %self.name, %cause, "cannot save the session's state; nothing changed");
                    EditError::NotSaved
                })?;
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
        })
    }

    /// The shared state and the revision it is at, read under the edit guard so that the two
    /// are one moment's.
    pub async fn exported(&self) -> Exported {
        let _editing = self.edit().await;
        Exported {
            revision: self.revision(),
            state: self.shared_state(),
        }
    }

    /// Puts back the shared state a store kept at `revision`, as serving starts. Returns every
    /// light now.
    ///
    /// # Errors
    /// Why the state does not fit this world's scenes (a scene it does not have, phantoms or
    /// lights that do not fit); nothing changes then.
    pub fn restore(
        &self,
        state: &SharedState,
        revision: u64,
        now: Instant,
    ) -> Result<Vec<LightSpec>, String> {
        let stage = self.make_stage(state)?;
        SceneLights::new(Vec::new(), stage.environment_lights())
            .replace(state.lights.clone(), |_| true)?;
        self.take_state(state, Some(stage), now);
        self.revision
            .store(revision, std::sync::atomic::Ordering::Release);
        Ok(self.lights.current())
    }

    /// The current revision, unless `base_revision` names another.
    fn checked_revision(&self, base_revision: Option<u64>) -> Result<u64, EditError> {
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
