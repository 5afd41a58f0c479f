//! The server as an Agones game server (the `agones` feature), through the `agones` crate's
//! SDK client.
//!
//! - [`Agones`] is the [`Lifecycle`]: `Ready` once the device and scenes are up (once only:
//!   `Ready` again would hand an allocated server back to the fleet), `Health` from the render
//!   loop at `[agones] health_every_s`, the Counter `users` (capacity `max_users`) kept at the
//!   users connected, and the List `sessions` (capacity `[agones] max_sessions`) at the
//!   sessions served. Its calls go to the SDK server in the order they were made, on a task of
//!   their own, so the render thread never waits on the network.
//! - [`Allocations`] watches the game server: once it is `Allocated`, the sessions its
//!   annotation [`SESSIONS_ANNOTATION`] names are hosted ([`allocation::host`]), and after
//!   `idle_shutdown_s` with no user the server drains (stops accepting, closes its sessions)
//!   and then calls `Shutdown`.

use std::collections::BTreeSet;
use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use agones::Sdk;
use anyhow::Context as _;
use tokio::sync::{mpsc, oneshot};

use crate::allocation::{self, IdleShutdown, SESSIONS_ANNOTATION};
use crate::config::AgonesSettings;
use crate::lifecycle::{Lifecycle, Status};
use crate::state::ServerState;

/// The Agones Counter of users connected.
pub const USERS_COUNTER: &str = "users";
/// The Agones List of sessions served.
pub const SESSIONS_LIST: &str = "sessions";
/// The annotation (the SDK prefixes `agones.dev/sdk-`) where the server says why an
/// allocation's sessions could not be hosted.
pub const ERROR_ANNOTATION: &str = "mrdome-error";
/// How often [`Allocations`] looks at whether an allocated server has been idle long enough.
const IDLE_CHECK: Duration = Duration::from_millis(250);
/// How long the server waits for the SDK server to take `Shutdown`.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(10);

/// What the server asks of the SDK server, in order.
#[derive(Debug)]
enum Call {
    Ready,
    Users(u64),
    Sessions(Vec<String>),
    Annotate(&'static str, String),
    Shutdown(oneshot::Sender<()>),
}

/// The [`Lifecycle`] of an Agones game server.
pub struct Agones {
    calls: mpsc::UnboundedSender<Call>,
    health: mpsc::Sender<()>,
    every: Duration,
    readied: AtomicBool,
}

impl fmt::Debug for Agones {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Agones")
            .field("health_every", &self.every)
            .field("readied", &self.readied)
            .finish_non_exhaustive()
    }
}

/// Watches the game server for its allocation and ends it once it is idle; run it with
/// [`Allocations::run`] once the server's state exists.
pub struct Allocations {
    sdk: Sdk,
    calls: mpsc::UnboundedSender<Call>,
    settings: AgonesSettings,
}

impl fmt::Debug for Allocations {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Allocations")
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

/// Connects to the Agones SDK server on `port` (or `AGONES_SDK_GRPC_PORT`, else 9357, as the
/// SDK has it), sets the capacities of the Counter `users` (`max_users`) and the List
/// `sessions`, and returns the lifecycle to start the server with and the watcher of its
/// allocation.
///
/// # Errors
/// When no SDK server answers within the SDK's 30 s.
pub async fn connect(
    port: Option<u16>,
    settings: AgonesSettings,
    max_users: usize,
) -> anyhow::Result<(Arc<Agones>, Allocations)> {
    let sdk = Sdk::new(port, None)
        .await
        .context("cannot reach the Agones SDK server (AGONES_SDK_GRPC_PORT)")?;
    let health = sdk.health_check();
    let (calls, received) = mpsc::unbounded_channel();
    let capacities = (
        i64::try_from(max_users).unwrap_or(i64::MAX),
        i64::try_from(settings.max_sessions).unwrap_or(i64::MAX),
    );
    tokio::spawn(make_calls(sdk.clone(), received, capacities));
    let agones = Arc::new(Agones {
        calls: calls.clone(),
        health,
        every: settings.health_every,
        readied: AtomicBool::new(false),
    });
    Ok((
        agones,
        Allocations {
            sdk,
            calls,
            settings,
        },
    ))
}

impl Agones {
    fn call(&self, call: Call) {
        if self.calls.send(call).is_err() {
            tracing::warn!("the Agones SDK calls have stopped");
        }
    }
}

impl Lifecycle for Agones {
    fn ready(&self) {
        if !self.readied.swap(true, Ordering::SeqCst) {
            self.call(Call::Ready);
        }
    }

    fn alive(&self) {
        // Full (the SDK's stream is behind) or closed: a ping lost is a ping late.
        if self.health.try_send(()).is_err() {
            tracing::debug!("an Agones health ping was not sent");
        }
    }

    fn alive_every(&self) -> Duration {
        self.every
    }

    fn status(&self, _: Status) {}

    fn reloading(&self) {}

    fn stopping(&self) {}

    fn users(&self, users: u64) {
        self.call(Call::Users(users));
    }

    fn sessions(&self, names: &[String]) {
        self.call(Call::Sessions(names.to_vec()));
    }
}

/// Makes the SDK calls in the order they were asked for. A failed call is logged and the next
/// one made: a fleet without the Counter or the List still gets Ready and Shutdown.
async fn make_calls(
    mut sdk: Sdk,
    mut calls: mpsc::UnboundedReceiver<Call>,
    (max_users, max_sessions): (i64, i64),
) {
    let mut beta = sdk.beta().clone();
    let failed = |what: &str, err: agones::errors::Error| {
        tracing::warn!(cause = %err, "Agones SDK: {what} failed");
    };
    if let Err(err) = beta.set_counter_capacity(USERS_COUNTER, max_users).await {
        failed("setting the capacity of Counter users", err);
    }
    if let Err(err) = beta.set_list_capacity(SESSIONS_LIST, max_sessions).await {
        failed("setting the capacity of List sessions", err);
    }
    // What the List holds: what the server put there, and what an allocation added itself.
    let mut listed = BTreeSet::<String>::new();
    while let Some(call) = calls.recv().await {
        match call {
            Call::Ready => {
                if let Err(err) = sdk.ready().await {
                    failed("Ready", err);
                }
            }
            Call::Users(users) => {
                let users = i64::try_from(users).unwrap_or(i64::MAX);
                if let Err(err) = beta.set_counter_count(USERS_COUNTER, users).await {
                    failed("setting Counter users", err);
                }
            }
            Call::Sessions(names) => {
                match beta.get_list_values(SESSIONS_LIST).await {
                    Ok(values) => listed = values.into_iter().collect(),
                    Err(err) => failed("reading List sessions", err),
                }
                let now: BTreeSet<String> = names.into_iter().collect();
                for gone in listed.difference(&now) {
                    if let Err(err) = beta.delete_list_value(SESSIONS_LIST, gone).await {
                        failed("removing from List sessions", err);
                    }
                }
                for new in now.difference(&listed) {
                    if let Err(err) = beta.append_list_value(SESSIONS_LIST, new).await {
                        failed("adding to List sessions", err);
                    }
                }
                listed = now;
            }
            Call::Annotate(key, value) => {
                if let Err(err) = sdk.set_annotation(key, value).await {
                    failed("setting an annotation", err);
                }
            }
            Call::Shutdown(done) => {
                if let Err(err) = sdk.shutdown().await {
                    failed("Shutdown", err);
                }
                if done.send(()).is_err() {
                    tracing::debug!("Shutdown was made after the server stopped waiting");
                }
            }
        }
    }
}

impl Allocations {
    /// Until the server stops: hosts the sessions of each allocation, and drains the server
    /// once it has been allocated and idle for `idle_shutdown_s`. Then waits for the sessions
    /// to close (the drain) and calls `Shutdown`.
    ///
    /// # Errors
    /// When the game server cannot be watched.
    pub async fn run(mut self, state: Arc<ServerState>) -> anyhow::Result<()> {
        let mut watch = self
            .sdk
            .watch_gameserver()
            .await
            .context("cannot watch the game server through the Agones SDK")?;
        let mut idle = IdleShutdown::new(self.settings.idle_shutdown);
        let mut hosted: Option<String> = None;
        let mut checks = tokio::time::interval(IDLE_CHECK);
        let mut watching = true;
        loop {
            tokio::select! {
                () = state.stop.cancelled() => break,
                next = watch.message(), if watching => match next {
                    Ok(Some(server)) => {
                        let allocated = server.status.as_ref().is_some_and(|s| s.state == "Allocated");
                        if !allocated {
                            continue;
                        }
                        idle.allocated(state.clock.now());
                        let annotation = server
                            .object_meta
                            .as_ref()
                            .and_then(|meta| meta.annotations.get(SESSIONS_ANNOTATION))
                            .cloned();
                        if let Some(text) = annotation
                            && hosted.as_ref() != Some(&text)
                        {
                            self.host(&state, &text).await;
                            hosted = Some(text);
                        }
                    }
                    Ok(None) => {
                        tracing::warn!("the Agones SDK server ended the game server's watch");
                        watching = false;
                    }
                    Err(err) => {
                        tracing::warn!(cause = %err, "watching the game server failed");
                        watching = false;
                    }
                },
                _ = checks.tick() => {
                    let users = u64::try_from(state.metrics.users_connected.get()).unwrap_or(0);
                    if idle.due(state.clock.now(), users) {
                        tracing::info!(
                            after = ?self.settings.idle_shutdown,
                            "allocated and idle: draining, then shutting down"
                        );
                        state.stop.cancel();
                    }
                }
            }
        }
        // The drain: the server closes its sessions once it stops.
        let grace = state.config.shutdown_grace + Duration::from_secs(1);
        if tokio::time::timeout(grace, state.sessions.wait())
            .await
            .is_err()
        {
            tracing::warn!("sessions still open at Shutdown");
        }
        let (done, shut) = oneshot::channel();
        if self.calls.send(Call::Shutdown(done)).is_ok()
            && tokio::time::timeout(SHUTDOWN_WAIT, shut).await.is_err()
        {
            tracing::warn!("the Agones SDK server did not take Shutdown in time");
        }
        Ok(())
    }

    /// Hosts the sessions `text` names; says why not on the game server where it cannot.
    async fn host(&self, state: &Arc<ServerState>, text: &str) {
        let hosted = match allocation::sessions_from_annotation(text) {
            Ok(sessions) => allocation::host(state, sessions, self.settings.max_sessions).await,
            Err(err) => Err(err),
        };
        match hosted {
            Ok(reloaded) => tracing::info!(
                added = ?reloaded.added,
                replaced = ?reloaded.replaced,
                kept = ?reloaded.kept,
                "hosting the allocation's sessions"
            ),
            Err(err) => {
                tracing::error!(cause = %err, "cannot host the allocation's sessions");
                // The List says what is served, whatever the allocation put in it.
                let served: Vec<String> = state.worlds().iter().map(|w| w.name.clone()).collect();
                if self.calls.send(Call::Sessions(served)).is_err() {
                    tracing::warn!("the Agones SDK calls have stopped");
                }
                if self
                    .calls
                    .send(Call::Annotate(ERROR_ANNOTATION, err.to_string()))
                    .is_err()
                {
                    tracing::warn!("the Agones SDK calls have stopped");
                }
            }
        }
    }
}
