//! The server's lifetime: [`run`] restores each session's stored lights, serves an
//! already-bound listener until a shutdown future resolves, then tells every session (close
//! 1001), waits for them, and stops the render threads. Tests bind port 0 and call [`start`] to
//! get the address and a handle.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::TcpListener;

use crate::backend::RenderBackend;
use crate::clock::{Clock, SystemClock};
use crate::config::Config;
use crate::devices::RenderDevices;
use crate::lifecycle::{Lifecycle, Unsupervised};
use crate::metrics::Metrics;
use crate::render_thread::RenderService;
use crate::state::ServerState;
use crate::store::Store;
use crate::world::Scenes;

/// Serves `listener` until `shutdown` resolves, then closes every session and stops rendering.
/// Each configured session serves the scene `scenes` gives it, in a world of its own, with the
/// operator's lights `store` kept for it; with a store, every operator edit is committed to it
/// before it is answered.
///
/// The listener answers `/healthz` at once; `/readyz` and `/ws` wait until the device and the
/// scene are up.
///
/// # Errors
/// When a session's stored state cannot be restored, the render device cannot be started or
/// the listener fails.
pub async fn run(
    listener: TcpListener,
    config: Config,
    scenes: impl Into<Scenes>,
    store: Option<Store>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let state = ServerState::with_store(
        config,
        Metrics::new(),
        Arc::new(SystemClock),
        store.map(Arc::new),
    );
    run_with_state(listener, state, scenes.into(), shutdown).await
}

/// [`run`] with state the caller made, so it can watch readiness and metrics.
pub async fn run_with_state(
    listener: TcpListener,
    state: Arc<ServerState>,
    scenes: Scenes,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let serve = listen(listener, &state, scenes, shutdown).await?;
    let served = state.served();
    let started = tokio::task::spawn_blocking(move || RenderDevices::start(served)).await;
    let services = match started {
        Ok(Ok((devices, services))) => {
            for index in 0..devices.len() {
                if let Some(d) = devices.summary(index) {
                    tracing::info!(device = index, adapter = %d.adapter, backend = %d.backend, kind = %d.device_type, decode_ahead = d.decode_ahead, "render device ready");
                }
            }
            // Only this function sets it, once.
            if state.render.set(devices).is_err() {
                tracing::error!("render devices were already set");
            }
            // The supervisor hears it before anyone waiting on readiness can act on it.
            state.lifecycle.ready();
            state.ready.send_replace(true);
            services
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
    tokio::task::spawn_blocking(move || services.into_iter().for_each(RenderService::shutdown))
        .await?;
    tracing::info!("server stopped");
    served
}

/// Restores the sessions and serves `listener` in the background until `shutdown` resolves or
/// the server stops: what every server does before its render side is up.
async fn listen(
    listener: TcpListener,
    state: &Arc<ServerState>,
    scenes: Scenes,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<tokio::task::JoinHandle<std::io::Result<()>>> {
    // The store's reads block: off the async runtime.
    let serving = Arc::clone(state);
    tokio::task::spawn_blocking(move || serving.serve(&scenes))
        .await
        .map_err(|join| anyhow::anyhow!("restoring the sessions panicked: {join}"))??;
    let app = crate::http::app(Arc::clone(state));
    let stop = state.stop.clone();
    // Stop accepting on the caller's shutdown, or when the server stops for its own reasons.
    let accepting = stop.child_token();
    let stop_accepting = accepting.clone();
    tokio::spawn(async move {
        tokio::select! {
            () = shutdown => stop_accepting.cancel(),
            () = stop.cancelled() => {}
        }
    });
    let serve = tokio::spawn(crate::listener::serve(
        listener,
        app,
        state.config.connections.clone(),
        state.metrics.clone(),
        accepting,
    ));

    Ok(serve)
}

/// Serves `listener` as [`run_with_state`] does, with camera frames handed to `backend`
/// instead of a render thread: every part of serving but the GPU, for tests of clients on
/// machines without one. `/readyz` reports no device.
pub async fn run_on_backend(
    listener: TcpListener,
    state: Arc<ServerState>,
    scenes: Scenes,
    backend: Arc<dyn RenderBackend>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        state.backend.set(backend).is_ok(),
        "the server already has a render backend"
    );
    let serve = listen(listener, &state, scenes, shutdown).await?;
    state.lifecycle.ready();
    state.ready.send_replace(true);
    finish(serve, &state).await
}

/// Serves the configuration `load` reads again, with its scenes, as SIGHUP asks: sessions
/// added, removed, or changed keep or lose their users as [`ServerState::reload`] says; the
/// sessions allocations handed the server stay ([`crate::allocation::with_allocated`]); settings
/// read only at start-up are logged as such and left as they are. It waits until the server is
/// ready; `load`, the scenes and the store's reads run on the blocking pool.
///
/// # Errors
/// What `load` or the reload failed with; the sessions are then served as they were.
pub async fn reload(
    state: &Arc<ServerState>,
    load: impl FnOnce() -> anyhow::Result<Config> + Send + 'static,
) -> anyhow::Result<crate::state::Reloaded> {
    // A reload before serving starts would be overwritten by the start's worlds: wait.
    state.wait_ready().await;
    state.lifecycle.reloading();
    let reloaded = reload_with(state, load).await;
    state.lifecycle.ready();
    reloaded
}

async fn reload_with(
    state: &Arc<ServerState>,
    load: impl FnOnce() -> anyhow::Result<Config> + Send + 'static,
) -> anyhow::Result<crate::state::Reloaded> {
    // Held to the end, so an allocation waits for this reload.
    let mut hosted = state.hosted.lock().await;
    let allocated = hosted.allocated.clone();
    let max_sessions = state.config.agones.as_ref().map(|a| a.max_sessions);
    let (file, config, scenes) = tokio::task::spawn_blocking(move || {
        let file = load()?;
        let (config, shadowed) =
            crate::allocation::with_allocated(&file, &allocated, max_sessions)?;
        if !shadowed.is_empty() {
            tracing::info!(
                sessions = ?shadowed,
                "the file's sessions of these names are served as their allocation has them"
            );
        }
        let scenes = Scenes::load(&config)?;
        Ok::<_, anyhow::Error>((file, config, scenes))
    })
    .await
    .map_err(|join| anyhow::anyhow!("loading the configuration panicked: {join}"))??;
    let ignored = state.config.restart_only_changes(&config);
    if !ignored.is_empty() {
        tracing::warn!(
            settings = ?ignored,
            "changed settings that take effect only when the server restarts"
        );
    }
    let reloaded = state.reload(config, scenes).await?;
    // Allocations from now on are checked and loaded with the file's top-level scene.
    hosted.config = Some(file);
    Ok(reloaded)
}

/// Waits for the HTTP server to stop accepting, then for the sessions to close.
async fn finish(
    serve: tokio::task::JoinHandle<std::io::Result<()>>,
    state: &ServerState,
) -> anyhow::Result<()> {
    let served = serve.await;
    state.lifecycle.stopping();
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
    scenes: impl Into<Scenes>,
) -> anyhow::Result<RunningServer> {
    start_with_clock(addr, config, scenes, Arc::new(SystemClock)).await
}

/// [`start`] with a server that reads `clock` (a test's clock that it moves itself).
pub async fn start_with_clock(
    addr: SocketAddr,
    config: Config,
    scenes: impl Into<Scenes>,
    clock: Arc<dyn Clock>,
) -> anyhow::Result<RunningServer> {
    start_supervised(addr, config, scenes, clock, Arc::new(Unsupervised)).await
}

/// [`start_with_clock`] with a server that tells `lifecycle` when it is ready, alive and
/// stopping.
pub async fn start_supervised(
    addr: SocketAddr,
    config: Config,
    scenes: impl Into<Scenes>,
    clock: Arc<dyn Clock>,
    lifecycle: Arc<dyn Lifecycle>,
) -> anyhow::Result<RunningServer> {
    let state = ServerState::supervised(config, Metrics::new(), clock, None, lifecycle);
    start_state(addr, state, scenes).await
}

/// [`start`] on `backend` instead of a render thread ([`run_on_backend`]).
pub async fn start_on_backend(
    addr: SocketAddr,
    config: Config,
    scenes: impl Into<Scenes>,
    backend: Arc<dyn RenderBackend>,
) -> anyhow::Result<RunningServer> {
    let state = ServerState::new(config, Metrics::new());
    let scenes = scenes.into();
    start_running(addr, state, move |listener, state, stopped| {
        run_on_backend(listener, state, scenes, backend, stopped)
    })
    .await
}

/// [`start`] with state the caller made (and may have given a recorder).
pub async fn start_state(
    addr: SocketAddr,
    state: Arc<ServerState>,
    scenes: impl Into<Scenes>,
) -> anyhow::Result<RunningServer> {
    let scenes = scenes.into();
    start_running(addr, state, move |listener, state, stopped| {
        run_with_state(listener, state, scenes, stopped)
    })
    .await
}

/// Binds `addr`, spawns `serve` on the listener with a shutdown future that resolves when the
/// handle stops (or is dropped), and waits until the server is ready.
async fn start_running<F>(
    addr: SocketAddr,
    state: Arc<ServerState>,
    serve: impl FnOnce(TcpListener, Arc<ServerState>, futures_util::future::BoxFuture<'static, ()>) -> F,
) -> anyhow::Result<RunningServer>
where
    F: Future<Output = anyhow::Result<()>> + Send + 'static,
{
    let listener = TcpListener::bind(addr).await?;
    let addr = listener.local_addr()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let stopped = Box::pin(async move {
        // A dropped sender also means stop.
        let _stopped = rx.await;
    });
    let task = tokio::spawn(serve(listener, Arc::clone(&state), stopped));
    let mut server = RunningServer {
        addr,
        state,
        stop: Some(tx),
        task,
    };
    server.ready().await?;
    Ok(server)
}
