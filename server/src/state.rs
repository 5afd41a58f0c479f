//! State shared by the HTTP handlers and every session: the configuration, the clock, each
//! session's world (scene, lights, users), the store that keeps the sessions' shared state, the
//! render queue, metrics.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

use mrdome_protocol::Pose;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::clock::{Clock, SystemClock};
use crate::config::Config;
use crate::frame_slot::{FrameQueue, UserId};
use crate::metrics::Metrics;
use crate::render_thread::DeviceSummary;
use crate::store::{Store, StoreError};
use crate::tokens::Tokens;
use crate::world::{Scenes, UserInfo, World, Worlds};

/// Why serving could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A session the scenes have no scene for.
    #[error("{0}")]
    NoScene(String),
    #[error("cannot read session {session:?}'s stored state: {source}")]
    Load {
        session: String,
        #[source]
        source: Box<StoreError>,
    },
    #[error(
        "session {session:?}'s stored lights (revision {revision}) do not fit its scene: \
         {reason}"
    )]
    Restore {
        session: String,
        revision: u64,
        reason: String,
    },
}

/// State shared by the HTTP handlers and every session.
#[derive(Debug)]
pub struct ServerState {
    pub config: Config,
    pub metrics: Metrics,
    /// Where sessions and the render thread read the time.
    pub clock: Arc<dyn Clock>,
    /// Where each session's shared state is kept across restarts; without one, an operator's
    /// edits last as long as the process.
    store: Option<Arc<Store>>,
    /// Set once the render thread is up; `/readyz` and new sessions wait for it.
    pub(crate) render: OnceLock<(Arc<FrameQueue>, DeviceSummary)>,
    /// Every session's world; set when serving starts.
    worlds: OnceLock<Worlds>,
    /// The visitor tokens operators mint, signed with a key drawn at start-up.
    pub tokens: Tokens,
    pub user_permits: Arc<Semaphore>,
    next_user: AtomicU64,
    /// Cancelled when the server begins to shut down.
    pub stop: CancellationToken,
    /// Every session task, so shutdown can wait for them.
    pub sessions: TaskTracker,
    /// Becomes true once the render device is up.
    pub(crate) ready: tokio::sync::watch::Sender<bool>,
}

impl ServerState {
    pub fn new(config: Config, metrics: Metrics) -> Arc<Self> {
        Self::with_clock(config, metrics, Arc::new(SystemClock))
    }

    /// State whose sessions and render thread read `clock`.
    pub fn with_clock(config: Config, metrics: Metrics, clock: Arc<dyn Clock>) -> Arc<Self> {
        Self::with_store(config, metrics, clock, None)
    }

    /// [`ServerState::with_clock`] whose sessions' shared state `store` keeps.
    pub fn with_store(
        config: Config,
        metrics: Metrics,
        clock: Arc<dyn Clock>,
        store: Option<Arc<Store>>,
    ) -> Arc<Self> {
        let tokens = Tokens::new(clock.now());
        Arc::new(Self {
            user_permits: Arc::new(Semaphore::new(config.max_users)),
            config,
            metrics,
            clock,
            store,
            render: OnceLock::new(),
            worlds: OnceLock::new(),
            tokens,
            next_user: AtomicU64::new(1),
            stop: CancellationToken::new(),
            sessions: TaskTracker::new(),
            ready: tokio::sync::watch::Sender::new(false),
        })
    }

    /// Makes every configured session's world from the scene `scenes` gives it, with the
    /// operator's lights the store kept for it, as serving starts; returns them, for the render
    /// thread. Only the first call makes worlds. With a store it reads the database: call it
    /// off the async runtime.
    ///
    /// # Errors
    /// A session `scenes` has no scene for, or whose stored state cannot be read or does not
    /// fit its scene.
    pub fn serve(&self, scenes: &Scenes) -> Result<Vec<Arc<World>>, ServeError> {
        let worlds = Worlds::new(&self.config, scenes).map_err(ServeError::NoScene)?;
        if let Some(store) = &self.store {
            for world in worlds.iter() {
                restore(store, world)?;
            }
        }
        if self.worlds.set(worlds).is_err() {
            tracing::warn!("serving the same state twice: keeping the first worlds");
        }
        Ok(self.worlds().cloned().collect())
    }

    /// Resolves once the render device and scene are up.
    pub async fn wait_ready(&self) {
        let mut ready = self.ready.subscribe();
        // The sender lives as long as `self`, so this cannot fail while we borrow it.
        if ready.wait_for(|r| *r).await.is_err() {
            tracing::debug!("ready signal dropped");
        }
    }

    /// The store of the sessions' shared state, if there is one.
    pub fn store(&self) -> Option<&Arc<Store>> {
        self.store.as_ref()
    }

    pub fn render_queue(&self) -> Option<Arc<FrameQueue>> {
        self.render.get().map(|(q, _)| Arc::clone(q))
    }

    /// The world of the session named `name` (`None`: no such session, or not serving yet).
    pub fn world(&self, name: &str) -> Option<&Arc<World>> {
        self.worlds.get()?.get(name)
    }

    /// Every session's world, in the order of the configuration (none before serving starts).
    pub fn worlds(&self) -> impl Iterator<Item = &Arc<World>> {
        self.worlds.get().into_iter().flat_map(Worlds::iter)
    }

    pub fn device(&self) -> Option<&DeviceSummary> {
        self.render.get().map(|(_, d)| d)
    }

    pub fn next_user_id(&self) -> UserId {
        self.next_user.fetch_add(1, Ordering::Relaxed)
    }

    /// The connected users of every session, sorted by id.
    pub fn users(&self) -> Vec<(UserId, UserInfo)> {
        let mut users: Vec<_> = self.worlds().flat_map(|w| w.user_list()).collect();
        users.sort_by_key(|(id, _)| *id);
        users
    }

    /// Every tracked user's id and latest pose, in every session.
    pub fn poses(&self) -> Vec<(UserId, Pose)> {
        self.worlds().flat_map(|w| w.poses()).collect()
    }
}

/// Puts back the operator's lights `store` kept for `world`'s session, if it kept any.
fn restore(store: &Store, world: &World) -> Result<(), ServeError> {
    let session = &world.name;
    let stored = store.load(session).map_err(|source| ServeError::Load {
        session: session.clone(),
        source: Box::new(source),
    })?;
    let Some(stored) = stored else {
        return Ok(());
    };
    let revision = stored.revision;
    let lights = world
        .restore(stored.state.lights, revision)
        .map_err(|reason| ServeError::Restore {
            session: session.clone(),
            revision,
            reason,
        })?;
    tracing::info!(
        %session,
        revision,
        lights = lights.len(),
        "lights restored from the store"
    );
    Ok(())
}
