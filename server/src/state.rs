//! State shared by the HTTP handlers and every session: the configuration, the clock, the scene
//! and its controllable lights, the connected users and their poses, the render queue, metrics.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

use mrdome_protocol::{ColorTransferSettings, KeyColor, Pose};
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::clock::{Clock, SystemClock};
use crate::config::Config;
use crate::frame_slot::{FrameQueue, UserId};
use crate::metrics::Metrics;
use crate::render_thread::DeviceSummary;
use mrdome_model::chroma_key::KeyParams;
use mrdome_model::lights::SceneLights;
use mrdome_model::raytrace::Picker;
use mrdome_model::scene::{Keying, Scene};
use mrdome_model::sh::live::{EnvironmentFeed, Projection};

/// What the server knows of a connected user. The render thread reads the tracked poses
/// ([`ServerState::poses`]) for the imposters.
#[derive(Debug, Clone)]
pub struct UserInfo {
    pub name: String,
    pub session: String,
    /// The key colour in force (the hello's, until `set_key` or `calibrate_key`).
    pub key_color: KeyColor,
    /// The pose of the user's latest valid frame or pose update.
    pub pose: Option<Pose>,
}

/// State shared by the HTTP handlers and every session.
#[derive(Debug)]
pub struct ServerState {
    pub config: Config,
    pub metrics: Metrics,
    /// Where sessions and the render thread read the time.
    pub clock: Arc<dyn Clock>,
    /// Set once the render thread is up; `/readyz` and new sessions wait for it.
    pub(crate) render: OnceLock<(Arc<FrameQueue>, DeviceSummary)>,
    /// The scene's colour transfer, each new session's starting settings; set when serving
    /// starts.
    pub(crate) scene_color_transfer: OnceLock<ColorTransferSettings>,
    /// The scene's keying: each new session's key settings; set when serving starts.
    pub(crate) scene_keying: OnceLock<Keying>,
    /// How live environment captures are projected; `None` when the scene has no environment
    /// light. Set when serving starts.
    pub(crate) scene_environment: OnceLock<Option<Projection>>,
    /// The newest live environment capture, for the render thread.
    pub environment: Arc<EnvironmentFeed>,
    /// The lights users control; set when serving starts.
    pub(crate) lights: OnceLock<Arc<SceneLights>>,
    /// The wand's ray test over the scene's meshes; set when serving starts.
    pub(crate) picker: OnceLock<Picker>,
    pub user_permits: Arc<Semaphore>,
    next_user: AtomicU64,
    users: Mutex<BTreeMap<UserId, UserInfo>>,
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
        Arc::new(Self {
            user_permits: Arc::new(Semaphore::new(config.max_users)),
            config,
            metrics,
            clock,
            render: OnceLock::new(),
            scene_color_transfer: OnceLock::new(),
            scene_keying: OnceLock::new(),
            scene_environment: OnceLock::new(),
            environment: Arc::new(EnvironmentFeed::default()),
            lights: OnceLock::new(),
            picker: OnceLock::new(),
            next_user: AtomicU64::new(1),
            users: Mutex::new(BTreeMap::new()),
            stop: CancellationToken::new(),
            sessions: TaskTracker::new(),
            ready: tokio::sync::watch::Sender::new(false),
        })
    }

    /// Takes what sessions need of `scene` (its colour transfer, keying, controllable lights,
    /// meshes to pick and environment projection) as serving starts; returns the lights, which
    /// the render thread draws. Only the first scene is taken.
    pub fn serve_scene(&self, scene: &Scene) -> Arc<SceneLights> {
        if self.scene_color_transfer.set(scene.color_transfer).is_err() {
            tracing::warn!(
                "serving the same state twice: keeping the first scene's colour transfer"
            );
        }
        if self.scene_keying.set(scene.keying).is_err() {
            tracing::warn!("serving the same state twice: keeping the first scene's keying");
        }
        let environment_lights = scene
            .environment
            .as_ref()
            .map_or(0, |e| e.point_lights.len());
        let lights = Arc::new(SceneLights::new(
            scene.light_specs.clone(),
            environment_lights,
        ));
        if self.lights.set(Arc::clone(&lights)).is_err() {
            tracing::warn!("serving the same state twice: keeping the first scene's lights");
        }
        match Picker::new(scene) {
            Ok(picker) => {
                if self.picker.set(picker).is_err() {
                    tracing::warn!(
                        "serving the same state twice: keeping the first scene's meshes to pick"
                    );
                }
            }
            Err(err) => {
                tracing::error!(cause = %err, "cannot build the wand's ray test; pick finds nothing")
            }
        }
        let projection = scene.environment.as_ref().map(|e| e.projection);
        if self.scene_environment.set(projection).is_err() {
            tracing::warn!("serving the same state twice: keeping the first scene's environment");
        }
        lights
    }

    /// Resolves once the render device and scene are up.
    pub async fn wait_ready(&self) {
        let mut ready = self.ready.subscribe();
        // The sender lives as long as `self`, so this cannot fail while we borrow it.
        if ready.wait_for(|r| *r).await.is_err() {
            tracing::debug!("ready signal dropped");
        }
    }

    pub fn render_queue(&self) -> Option<Arc<FrameQueue>> {
        self.render.get().map(|(q, _)| Arc::clone(q))
    }

    /// The scene's colour-transfer settings (the defaults before serving starts).
    pub fn scene_color_transfer(&self) -> ColorTransferSettings {
        self.scene_color_transfer.get().copied().unwrap_or_default()
    }

    /// What the ray from `origin` along the unit `dir` hits first (`None`: nothing, or not
    /// serving yet).
    pub fn pick(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<mrdome_protocol::Picked> {
        self.picker.get()?.pick(origin, dir)
    }

    /// The lights users control (`None` before serving starts).
    pub fn lights(&self) -> Option<&Arc<SceneLights>> {
        self.lights.get()
    }

    /// How the scene projects environment captures, if it has environment light.
    pub fn scene_environment(&self) -> Option<Projection> {
        self.scene_environment.get().copied().flatten()
    }

    pub fn scene_keying(&self) -> Keying {
        self.scene_keying.get().copied().unwrap_or(Keying {
            enabled: true,
            params: KeyParams::default(),
        })
    }

    pub fn device(&self) -> Option<&DeviceSummary> {
        self.render.get().map(|(_, d)| d)
    }

    pub fn next_user_id(&self) -> UserId {
        self.next_user.fetch_add(1, Ordering::Relaxed)
    }

    pub fn add_user(&self, id: UserId, info: UserInfo) {
        self.users
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(id, info);
    }

    pub fn remove_user(&self, id: UserId) {
        self.users
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(&id);
    }

    pub fn set_key_color(&self, id: UserId, key_color: KeyColor) {
        if let Some(u) = self
            .users
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get_mut(&id)
        {
            u.key_color = key_color;
        }
    }

    pub fn set_pose(&self, id: UserId, pose: Pose) {
        if let Some(u) = self
            .users
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get_mut(&id)
        {
            u.pose = Some(pose);
        }
    }

    /// Every user's id and latest pose, for those who have sent one.
    pub fn poses(&self) -> Vec<(UserId, Pose)> {
        let users = self.users.lock().unwrap_or_else(PoisonError::into_inner);
        users
            .iter()
            .filter_map(|(id, u)| u.pose.map(|p| (*id, p)))
            .collect()
    }

    /// The connected users, sorted by id.
    pub fn users(&self) -> Vec<(UserId, UserInfo)> {
        let users = self.users.lock().unwrap_or_else(PoisonError::into_inner);
        users.iter().map(|(id, u)| (*id, u.clone())).collect()
    }
}
