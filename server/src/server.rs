//! The server's shared state and its lifetime: [`run`] serves an already-bound listener until a
//! shutdown future resolves, then tells every session (close 1001), waits for them, and stops the
//! render thread. Tests bind port 0 and call [`start`] to get the address and a handle.

use std::collections::BTreeMap;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

use mrdome_protocol::{ColorTransferSettings, KeyColor, Pose};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::chroma_key::KeyParams;
use crate::config::Config;
use crate::frame_slot::{FrameQueue, UserId};
use crate::lights::SceneLights;
use crate::metrics::Metrics;
use crate::raytrace::Picker;
use crate::render_thread::{DeviceSummary, RenderService, TrackedPoses};
use crate::scene::{Keying, Scene};
use crate::sh::live::{EnvironmentFeed, Projection};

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
    /// Set once the render thread is up; `/readyz` and new sessions wait for it.
    render: OnceLock<(Arc<FrameQueue>, DeviceSummary)>,
    /// The scene's colour transfer, each new session's starting settings; set when serving
    /// starts.
    scene_color_transfer: OnceLock<ColorTransferSettings>,
    /// The scene's keying: each new session's key settings; set when serving starts.
    scene_keying: OnceLock<Keying>,
    /// How live environment captures are projected; `None` when the scene has no environment
    /// light. Set when serving starts.
    scene_environment: OnceLock<Option<Projection>>,
    /// The newest live environment capture, for the render thread.
    pub environment: Arc<EnvironmentFeed>,
    /// The lights users control; set when serving starts.
    lights: OnceLock<Arc<SceneLights>>,
    /// The wand's ray test over the scene's meshes; set when serving starts.
    picker: OnceLock<Picker>,
    pub user_permits: Arc<Semaphore>,
    next_user: AtomicU64,
    users: Mutex<BTreeMap<UserId, UserInfo>>,
    /// Cancelled when the server begins to shut down.
    pub stop: CancellationToken,
    /// Every session task, so shutdown can wait for them.
    pub sessions: TaskTracker,
    /// Becomes true once the render device is up.
    ready: tokio::sync::watch::Sender<bool>,
}

impl ServerState {
    pub fn new(config: Config, metrics: Metrics) -> Arc<Self> {
        Arc::new(Self {
            user_permits: Arc::new(Semaphore::new(config.max_users)),
            config,
            metrics,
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

/// Serves `listener` until `shutdown` resolves, then closes every session and stops rendering.
///
/// The listener answers `/healthz` at once; `/readyz` and `/ws` wait until the device and the
/// scene are up.
///
/// # Errors
/// When the render device cannot be started or the listener fails.
pub async fn run(
    listener: TcpListener,
    config: Config,
    scene: Arc<Scene>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    run_with_state(
        listener,
        ServerState::new(config, Metrics::new()),
        scene,
        shutdown,
    )
    .await
}

/// [`run`] with state the caller made, so it can watch readiness and metrics.
pub async fn run_with_state(
    listener: TcpListener,
    state: Arc<ServerState>,
    scene: Arc<Scene>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    if state
        .scene_color_transfer
        .set(scene.color_transfer)
        .is_err()
    {
        tracing::warn!("serving the same state twice: keeping the first scene's colour transfer");
    }
    if state.scene_keying.set(scene.keying).is_err() {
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
    if state.lights.set(Arc::clone(&lights)).is_err() {
        tracing::warn!("serving the same state twice: keeping the first scene's lights");
    }
    match Picker::new(&scene) {
        Ok(picker) => {
            if state.picker.set(picker).is_err() {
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
    if state.scene_environment.set(projection).is_err() {
        tracing::warn!("serving the same state twice: keeping the first scene's environment");
    }
    let app = crate::http::app(Arc::clone(&state));
    let stop = state.stop.clone();
    let serve = tokio::spawn(
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                tokio::select! {
                    () = shutdown => {}
                    () = stop.cancelled() => {}
                }
            })
            .into_future(),
    );

    let metrics = state.metrics.clone();
    let poses = Arc::clone(&state);
    let tracked: TrackedPoses = Arc::new(move || poses.poses());
    let feed = Arc::clone(&state.environment);
    let started = tokio::task::spawn_blocking(move || {
        RenderService::start(scene, metrics, tracked, feed, lights)
    })
    .await;
    let service = match started {
        Ok(Ok((service, device))) => {
            tracing::info!(adapter = %device.adapter, backend = %device.backend, kind = %device.device_type, "render device ready");
            // Only this function sets it, once.
            if state.render.set((service.queue(), device)).is_err() {
                tracing::error!("render device was already set");
            }
            state.ready.send_replace(true);
            Some(service)
        }
        Ok(Err(err)) => {
            state.stop.cancel();
            // The renderer's failure is the one to report; the listener's, if any, follows it.
            if let Err(serve_err) = finish(serve, &state).await {
                tracing::warn!(cause = %serve_err, "listener also failed");
            }
            return Err(err.context("cannot start the renderer"));
        }
        Err(join) => {
            state.stop.cancel();
            if let Err(serve_err) = finish(serve, &state).await {
                tracing::warn!(cause = %serve_err, "listener also failed");
            }
            return Err(anyhow::anyhow!("renderer start-up panicked: {join}"));
        }
    };

    let served = finish(serve, &state).await;
    if let Some(service) = service {
        tokio::task::spawn_blocking(move || service.shutdown()).await?;
    }
    tracing::info!("server stopped");
    served
}

/// Waits for the HTTP server to stop accepting, then for the sessions to close.
async fn finish(
    serve: tokio::task::JoinHandle<std::io::Result<()>>,
    state: &ServerState,
) -> anyhow::Result<()> {
    let served = serve.await;
    // However the listener ended, sessions must hear about it.
    state.stop.cancel();
    state.sessions.close();
    let grace = state.config.shutdown_grace;
    if tokio::time::timeout(grace, state.sessions.wait())
        .await
        .is_err()
    {
        tracing::warn!(
            sessions = state.sessions.len(),
            "sessions did not close within the grace period"
        );
    }
    match served {
        Ok(Ok(())) => Ok(()),
        Ok(Err(err)) => Err(anyhow::Error::from(err).context("serving failed")),
        Err(join) => Err(anyhow::anyhow!("server task failed: {join}")),
    }
}

/// A server started in the background, for tests and embedding.
#[derive(Debug)]
pub struct RunningServer {
    pub addr: SocketAddr,
    pub state: Arc<ServerState>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl RunningServer {
    /// The WebSocket URL of the server.
    pub fn ws_url(&self) -> String {
        format!("ws://{}/ws", self.addr)
    }

    /// Waits until the server is ready, or fails with its start-up error.
    pub async fn ready(&mut self) -> anyhow::Result<()> {
        tokio::select! {
            () = self.state.wait_ready() => Ok(()),
            result = &mut self.task => match result {
                Ok(Ok(())) => Err(anyhow::anyhow!("the server stopped before it was ready")),
                Ok(Err(err)) => Err(err),
                Err(join) => Err(anyhow::anyhow!("the server task failed: {join}")),
            },
        }
    }

    /// Shuts the server down and waits for it to finish.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.stop.take() {
            // The server may have stopped on its own already.
            if tx.send(()).is_err() {
                tracing::debug!("server had already stopped");
            }
        }
        self.task.await?
    }
}

/// Binds `addr` (port 0 for any), starts the server on the current runtime and waits until it
/// is ready.
pub async fn start(
    addr: SocketAddr,
    config: Config,
    scene: Arc<Scene>,
) -> anyhow::Result<RunningServer> {
    let listener = TcpListener::bind(addr).await?;
    let addr = listener.local_addr()?;
    let state = ServerState::new(config, Metrics::new());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(run_with_state(
        listener,
        Arc::clone(&state),
        scene,
        async move {
            // A dropped sender also means stop.
            let _stopped = rx.await;
        },
    ));
    let mut server = RunningServer {
        addr,
        state,
        stop: Some(tx),
        task,
    };
    server.ready().await?;
    Ok(server)
}
