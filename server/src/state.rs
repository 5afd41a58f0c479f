//! State shared by the HTTP handlers and every session: the configuration, the clock, each
//! session's world (scene, lights, users), the store that keeps the sessions' shared state, the
//! render devices, metrics.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use mrdome_protocol::Pose;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::backend::RenderBackend;
use crate::clock::{Clock, SystemClock, TokenBucket};
use crate::config::Config;
use crate::config::SessionConfig;
use crate::devices::RenderDevices;
use crate::frame_slot::UserId;
use crate::lifecycle::{Lifecycle, Unsupervised};
use crate::metrics::Metrics;
use crate::recording::Recorder;
use crate::render_thread::{DeviceHealth, DeviceSummary, Served};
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
        "session {session:?}'s stored state (revision {revision}) does not fit its scenes: \
         {reason}"
    )]
    Restore {
        session: String,
        revision: u64,
        reason: String,
    },
}

/// What a server's sessions are served from beyond its start-up configuration
/// ([`crate::allocation::host`], [`crate::server::reload`]).
#[derive(Debug, Default)]
pub struct Hosted {
    /// The sessions allocations have handed it, which a reload of the configuration keeps.
    pub allocated: Vec<SessionConfig>,
    /// The configuration the last reload read (`None`: the start-up one): its top-level scene
    /// and limits are what an allocation's sessions are checked and loaded with.
    pub config: Option<Config>,
}

/// State shared by the HTTP handlers and every session.
#[derive(Debug)]
pub struct ServerState {
    pub config: Config,
    pub metrics: Metrics,
    /// Where sessions and the render thread read the time.
    pub clock: Arc<dyn Clock>,
    /// When this state was made, as `clock` read it: the time serving began, from which a
    /// recording counts its times and the fire of a show running since then burns.
    pub started: Instant,
    /// Where each session is recorded, when the server records ([`ServerState::record`]).
    recorder: OnceLock<Arc<Recorder>>,
    /// What runs the server hears: ready, alive (from the render loop), status, stopping.
    pub lifecycle: Arc<dyn Lifecycle>,
    /// Whether the render devices are up (each render thread recovers from its device's loss).
    pub device_health: DeviceHealth,
    /// Where each session's shared state is kept across restarts; without one, an operator's
    /// edits last as long as the process.
    store: Option<Arc<Store>>,
    /// Set once the render devices are up; `/readyz` and new sessions wait for them.
    pub(crate) render: OnceLock<Arc<RenderDevices>>,
    /// Set instead of `render` on a server started without a GPU, on another render backend.
    pub(crate) backend: OnceLock<Arc<dyn RenderBackend>>,
    /// Every session's world: none until serving starts, then as the configuration (and each
    /// reload of it) has them.
    worlds: Arc<Worlds>,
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
    /// WebSocket handshakes, over every peer, at `connections.max_handshakes_per_s`.
    handshakes: std::sync::Mutex<TokenBucket>,
    /// Held while the user count changes and the lifecycle hears it, so it hears the counts in
    /// the order they happened.
    counting: std::sync::Mutex<()>,
    /// What the sessions are served from beyond the start-up configuration: the allocations'
    /// sessions and the last configuration a reload read. Held through a whole reload or
    /// allocation, so the two take turns.
    pub(crate) hosted: tokio::sync::Mutex<Hosted>,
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
        Self::supervised(config, metrics, clock, store, Arc::new(Unsupervised))
    }

    /// [`ServerState::with_store`] that tells `lifecycle` when it is ready, alive and
    /// stopping.
    pub fn supervised(
        config: Config,
        metrics: Metrics,
        clock: Arc<dyn Clock>,
        store: Option<Arc<Store>>,
        lifecycle: Arc<dyn Lifecycle>,
    ) -> Arc<Self> {
        let started = clock.now();
        let tokens = Tokens::new(started);
        let rate = config.connections.max_handshakes_per_s;
        Arc::new(Self {
            handshakes: std::sync::Mutex::new(TokenBucket::new(rate, 2.0 * rate)),
            counting: std::sync::Mutex::new(()),
            hosted: tokio::sync::Mutex::new(Hosted::default()),
            user_permits: Arc::new(Semaphore::new(config.max_users)),
            config,
            metrics,
            clock,
            started,
            recorder: OnceLock::new(),
            lifecycle,
            device_health: DeviceHealth::default(),
            store,
            render: OnceLock::new(),
            backend: OnceLock::new(),
            worlds: Arc::default(),
            tokens,
            next_user: AtomicU64::new(1),
            stop: CancellationToken::new(),
            sessions: TaskTracker::new(),
            ready: tokio::sync::watch::Sender::new(false),
        })
    }

    /// Makes every configured session's world from the scenes `scenes` gives it, with the
    /// shared state the store kept for it, as serving starts, and serves them. With a store it
    /// reads the database: call it off the async runtime.
    ///
    /// # Errors
    /// A session `scenes` has no scene for, or whose stored state cannot be read or does not
    /// fit its scenes; no world is served then.
    pub fn serve(&self, scenes: &Scenes) -> Result<(), ServeError> {
        let list = self
            .config
            .sessions
            .iter()
            .map(|session| self.make_world(session, scenes))
            .collect::<Result<_, _>>()?;
        self.worlds.set(list);
        self.tell_sessions();
        Ok(())
    }

    /// Tells the lifecycle the sessions served now.
    fn tell_sessions(&self) {
        let names: Vec<String> = self.worlds.list().iter().map(|w| w.name.clone()).collect();
        self.lifecycle.sessions(&names);
    }

    /// Counts a user in (`joined`) or out: the gauge, then the lifecycle, hear the new count.
    pub fn count_user(&self, joined: bool) {
        let _counting = self
            .counting
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if joined {
            self.metrics.users_connected.inc();
        } else {
            self.metrics.users_connected.dec();
        }
        let users = u64::try_from(self.metrics.users_connected.get()).unwrap_or(0);
        self.lifecycle.users(users);
    }

    /// A new world for `session`, with the shared state the store kept for it.
    fn make_world(
        &self,
        session: &SessionConfig,
        scenes: &Scenes,
    ) -> Result<Arc<World>, ServeError> {
        let world = self
            .worlds
            .make(session, scenes)
            .map_err(ServeError::NoScene)?;
        if let Some(store) = &self.store {
            restore(store, &world, self.clock.now())?;
        }
        if let Some(recorder) = self.recorder.get() {
            world.record_to(recorder.session(&world.name));
        }
        Ok(world)
    }

    /// Records every session with `recorder`, from their first users on. Call it before
    /// [`ServerState::serve`]; a second recorder is refused (returned).
    ///
    /// # Errors
    /// The state already has a recorder.
    pub fn record(&self, recorder: Arc<Recorder>) -> Result<(), Arc<Recorder>> {
        self.recorder.set(recorder)
    }

    /// What the render threads need of the state to serve its worlds.
    pub fn served(&self) -> Served {
        Served {
            worlds: self.world_list(),
            metrics: self.metrics.clone(),
            clock: Arc::clone(&self.clock),
            since: self.started,
            lifecycle: Arc::clone(&self.lifecycle),
            health: self.device_health.clone(),
            decode_ahead: self.config.decode_ahead,
            budget: self.config.render,
            gpus: self.config.gpus.clone(),
        }
    }

    /// The recorder, when the server records.
    pub fn recorder(&self) -> Option<&Arc<Recorder>> {
        self.recorder.get()
    }

    /// Serves the sessions of `config`, reloaded, with the scenes `scenes` gives them. A
    /// session the configuration no longer has is closed: its users are told `removed`. A new
    /// one gets a world (with its stored state). One whose scenes or palette changed gets a
    /// new world, and its users are removed; one whose scenes and palette are as they were
    /// keeps its world and its users, and takes the new tokens for the hellos to come. Every
    /// other setting is read only at start-up.
    ///
    /// The worlds it replaces or closes are held under their edit guards from before their
    /// successors read the store until they are retired: an edit under way lands first (and
    /// is what the new world restores), and none starts on them after.
    ///
    /// # Errors
    /// A session with no scene in `scenes`, or whose stored state cannot be read or does not
    /// fit; nothing changes then, tokens included.
    pub async fn reload(
        self: &Arc<Self>,
        config: Config,
        scenes: Scenes,
    ) -> Result<Reloaded, ServeError> {
        let before = self.worlds.list();
        let mut reloaded = Reloaded::default();
        // Each session's world as it was, if it stays.
        let kept: Vec<Option<Arc<World>>> = config
            .sessions
            .iter()
            .map(|session| {
                let world = before.iter().find(|w| w.name == session.name)?;
                let same = scenes
                    .of(&session.name)
                    .is_some_and(|choices| world.serves(&choices))
                    && world.config().palette == session.palette;
                same.then(|| Arc::clone(world))
            })
            .collect();
        let ending: Vec<Arc<World>> = before
            .iter()
            .filter(|w| !kept.iter().flatten().any(|k| Arc::ptr_eq(k, w)))
            .cloned()
            .collect();
        let mut guards = Vec::with_capacity(ending.len());
        for world in &ending {
            guards.push(world.edit().await);
        }
        let making: Vec<SessionConfig> = config
            .sessions
            .iter()
            .zip(&kept)
            .filter(|(_, kept)| kept.is_none())
            .map(|(session, _)| session.clone())
            .collect();
        let state = Arc::clone(self);
        let made = tokio::task::spawn_blocking(move || {
            making
                .iter()
                .map(|session| state.make_world(session, &scenes))
                .collect::<Result<Vec<_>, _>>()
        })
        .await
        .map_err(|join| ServeError::NoScene(format!("the reload panicked: {join}")))??;
        let mut made = made.into_iter();
        let mut list = Vec::with_capacity(config.sessions.len());
        for (session, kept) in config.sessions.iter().zip(kept) {
            match kept {
                Some(world) => {
                    world.reconfigure(session.clone());
                    reloaded.kept.push(session.name.clone());
                    list.push(world);
                }
                None => {
                    let Some(world) = made.next() else {
                        unreachable!("a world was made for every session not kept");
                    };
                    if before.iter().any(|w| w.name == session.name) {
                        reloaded.replaced.push(session.name.clone());
                    } else {
                        reloaded.added.push(session.name.clone());
                    }
                    list.push(world);
                }
            }
        }
        reloaded.removed = ending
            .iter()
            .filter(|w| !config.sessions.iter().any(|s| s.name == w.name))
            .map(|w| w.name.clone())
            .collect();
        self.worlds.set(list);
        self.tell_sessions();
        for world in &ending {
            world.retire();
            for (id, _) in world.user_list() {
                world.kick(id);
            }
        }
        drop(guards);
        Ok(reloaded)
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

    /// The render devices, once they are up.
    pub fn devices(&self) -> Option<&Arc<RenderDevices>> {
        self.render.get()
    }

    /// Where sessions hand their frames: the render devices once they are up, or the
    /// backend a server without a GPU was started on
    /// ([`start_on_backend`](crate::server::start_on_backend)).
    pub fn render_backend(&self) -> Option<Arc<dyn RenderBackend>> {
        match self.backend.get() {
            Some(backend) => Some(Arc::clone(backend)),
            None => self
                .devices()
                .map(|devices| Arc::clone(devices) as Arc<dyn RenderBackend>),
        }
    }

    /// The world of the session named `name` (`None`: no such session, or not serving yet).
    pub fn world(&self, name: &str) -> Option<Arc<World>> {
        self.worlds.get(name)
    }

    /// Every session's world, in the order of the configuration (none before serving starts).
    pub fn worlds(&self) -> Vec<Arc<World>> {
        self.worlds.list()
    }

    /// The served worlds, for the render thread to find a frame's world by its id.
    pub fn world_list(&self) -> Arc<Worlds> {
        Arc::clone(&self.worlds)
    }

    /// The first render device, once the devices are up.
    pub fn device(&self) -> Option<&DeviceSummary> {
        self.render.get().and_then(|devices| devices.summary(0))
    }

    pub fn next_user_id(&self) -> UserId {
        self.next_user.fetch_add(1, Ordering::Relaxed)
    }

    /// Makes `id` the next user's (a replay gives each user their recorded id).
    pub(crate) fn set_next_user_id(&self, id: UserId) {
        self.next_user.store(id, Ordering::Relaxed);
    }

    /// Whether one more WebSocket handshake fits the handshake rate now.
    pub fn admit_handshake(&self) -> bool {
        let now = self.clock.now();
        self.handshakes
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take(now)
    }

    /// The connected users of every session, sorted by id.
    pub fn users(&self) -> Vec<(UserId, UserInfo)> {
        let mut users: Vec<_> = self.worlds().iter().flat_map(|w| w.user_list()).collect();
        users.sort_by_key(|(id, _)| *id);
        users
    }

    /// Every tracked user's id and latest pose, in every session.
    pub fn poses(&self) -> Vec<(UserId, Pose)> {
        self.worlds().iter().flat_map(|w| w.poses()).collect()
    }
}

/// What a reload did to each session, by name.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Reloaded {
    pub added: Vec<String>,
    pub removed: Vec<String>,
    /// Given a new world: their scenes or palette changed.
    pub replaced: Vec<String>,
    /// Kept with their users; their tokens are the reloaded ones.
    pub kept: Vec<String>,
}

/// Puts back the shared state `store` kept for `world`'s session, if it kept any.
fn restore(store: &Store, world: &World, now: std::time::Instant) -> Result<(), ServeError> {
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
        .restore(&stored.state, revision, now)
        .map_err(|reason| ServeError::Restore {
            session: session.clone(),
            revision,
            reason,
        })?;
    tracing::info!(
        %session,
        revision,
        lights = lights.len(),
        "state restored from the store"
    );
    Ok(())
}
