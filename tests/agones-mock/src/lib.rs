//! A mock Agones SDK server for tests, on 127.0.0.1: tonic serving the agones crate's own
//! `sdk.proto` and `beta/beta.proto` (the Counters and Lists), recording every call with the
//! time it came, and keeping a game server record the way the sidecar does: `Ready`,
//! `Allocate` and `Shutdown` set its state, `SetAnnotation` and `SetLabel` its metadata (with
//! the SDK's `agones.dev/sdk-` prefix), Counters and Lists declared up front with their
//! capacities. [`Mock::allocate`] does what an allocation does: the state `Allocated` and the
//! allocation's metadata, sent to every watcher.

// A tonic service answers with `tonic::Status`, whatever its size.
#![allow(clippy::result_large_err)]

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use futures_util::{Stream, StreamExt};
use tokio::sync::watch;
use tonic::{Request, Response, Status};

// Generated from the protos, whose comments are not written for rustdoc.
#[allow(
    missing_debug_implementations,
    clippy::all,
    clippy::pedantic,
    rustdoc::broken_intra_doc_links,
    rustdoc::invalid_html_tags,
    rustdoc::bare_urls,
    rustdoc::invalid_rust_codeblocks
)]
pub mod proto {
    tonic::include_proto!("agones.dev.sdk");
    pub mod beta {
        tonic::include_proto!("agones.dev.sdk.beta");
    }
}

use proto::GameServer;
use proto::game_server::{ObjectMeta, Status as ServerStatus};

/// The prefix the SDK puts before the keys of the labels and annotations it sets.
pub const SDK_PREFIX: &str = "agones.dev/sdk-";

/// One call the mock was made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Call {
    Ready,
    Allocate,
    Shutdown,
    /// One ping on the health stream.
    Health,
    GetGameServer,
    WatchGameServer,
    SetLabel(String, String),
    SetAnnotation(String, String),
    Reserve(i64),
    GetCounter(String),
    UpdateCounter {
        name: String,
        count: Option<i64>,
        capacity: Option<i64>,
        diff: i64,
    },
    GetList(String),
    UpdateList {
        name: String,
        capacity: i64,
        mask: Vec<String>,
    },
    AddListValue(String, String),
    RemoveListValue(String, String),
}

/// A call and when it came, from the mock's start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    pub at: Duration,
    pub call: Call,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counter {
    pub count: i64,
    pub capacity: i64,
}

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct List {
    pub capacity: i64,
    pub values: Vec<String>,
}

#[derive(Debug)]
struct Inner {
    started: tokio::time::Instant,
    calls: Mutex<Vec<Recorded>>,
    counters: Mutex<BTreeMap<String, Counter>>,
    lists: Mutex<BTreeMap<String, List>>,
    server: watch::Sender<GameServer>,
}

/// The running mock; it serves until dropped.
#[derive(Debug, Clone)]
pub struct Mock {
    inner: Arc<Inner>,
    addr: SocketAddr,
    _serving: Arc<tokio::task::AbortHandle>,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Mock {
    /// Serves on a free port of 127.0.0.1 a game server `Scheduled`, with `counters` and
    /// `lists` declared (name, capacity), as a Fleet's template declares them.
    ///
    /// # Errors
    /// When no port can be bound.
    pub async fn start(counters: &[(&str, i64)], lists: &[(&str, i64)]) -> std::io::Result<Self> {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let server = GameServer {
            object_meta: Some(ObjectMeta {
                name: "mrdome-test".into(),
                namespace: "default".into(),
                ..ObjectMeta::default()
            }),
            spec: None,
            status: Some(ServerStatus {
                state: "Scheduled".into(),
                address: "127.0.0.1".into(),
                ..ServerStatus::default()
            }),
        };
        let inner = Arc::new(Inner {
            started: tokio::time::Instant::now(),
            calls: Mutex::default(),
            counters: Mutex::new(
                counters
                    .iter()
                    .map(|(name, capacity)| {
                        let capacity = *capacity;
                        ((*name).to_owned(), Counter { count: 0, capacity })
                    })
                    .collect(),
            ),
            lists: Mutex::new(
                lists
                    .iter()
                    .map(|(name, capacity)| {
                        let list = List {
                            capacity: *capacity,
                            values: Vec::new(),
                        };
                        ((*name).to_owned(), list)
                    })
                    .collect(),
            ),
            server: watch::Sender::new(server),
        });
        let incoming = tonic::transport::server::TcpIncoming::from_listener(listener, true, None)
            .map_err(std::io::Error::other)?;
        let serving = tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(proto::sdk_server::SdkServer::new(Sdk(Arc::clone(&inner))))
                .add_service(proto::beta::sdk_server::SdkServer::new(Beta(Arc::clone(
                    &inner,
                ))))
                .serve_with_incoming(incoming),
        );
        Ok(Self {
            inner,
            addr,
            _serving: Arc::new(serving.abort_handle()),
        })
    }

    pub fn port(&self) -> u16 {
        self.addr.port()
    }

    /// Every call so far, in the order they came.
    pub fn calls(&self) -> Vec<Recorded> {
        lock(&self.inner.calls).clone()
    }

    /// The game server's state (`Scheduled`, `Ready`, `Allocated`, `Shutdown`).
    pub fn state(&self) -> String {
        self.inner
            .server
            .borrow()
            .status
            .as_ref()
            .map(|s| s.state.clone())
            .unwrap_or_default()
    }

    /// The game server's annotations.
    pub fn annotations(&self) -> BTreeMap<String, String> {
        let server = self.inner.server.borrow();
        server
            .object_meta
            .as_ref()
            .map(|m| m.annotations.clone().into_iter().collect())
            .unwrap_or_default()
    }

    pub fn counter(&self, name: &str) -> Option<Counter> {
        lock(&self.inner.counters).get(name).copied()
    }

    pub fn list(&self, name: &str) -> Option<List> {
        lock(&self.inner.lists).get(name).cloned()
    }

    /// Allocates the game server, as a GameServerAllocation does: state `Allocated`, with
    /// `annotations` added to its metadata and `values` (list, value) added to its Lists where
    /// they are not yet (`lists.NAME.addValues`), told to every watcher.
    pub fn allocate(&self, annotations: &[(&str, &str)], values: &[(&str, &str)]) {
        {
            let mut lists = lock(&self.inner.lists);
            for (list, value) in values {
                if let Some(list) = lists.get_mut(*list)
                    && !list.values.iter().any(|v| v == value)
                {
                    list.values.push((*value).to_owned());
                }
            }
        }
        self.inner.counter_status();
        self.inner.server.send_modify(|server| {
            let meta = server.object_meta.get_or_insert_with(ObjectMeta::default);
            for (key, value) in annotations {
                meta.annotations
                    .insert((*key).to_owned(), (*value).to_owned());
            }
            server
                .status
                .get_or_insert_with(ServerStatus::default)
                .state = "Allocated".into();
        });
    }

    /// Waits up to `within` for a call `matches` accepts; returns it.
    ///
    /// # Errors
    /// None came in time: the calls that did are returned.
    pub async fn wait_for(
        &self,
        within: Duration,
        matches: impl Fn(&Call) -> bool,
    ) -> Result<Recorded, Vec<Recorded>> {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            if let Some(found) = self.calls().into_iter().find(|r| matches(&r.call)) {
                return Ok(found);
            }
            if tokio::time::Instant::now() >= deadline {
                return Err(self.calls());
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

impl Inner {
    fn record(&self, call: Call) {
        let at = self.started.elapsed();
        lock(&self.calls).push(Recorded { at, call });
    }

    fn set_state(&self, state: &str) {
        self.server.send_modify(|server| {
            server
                .status
                .get_or_insert_with(ServerStatus::default)
                .state = state.into();
        });
    }

    fn counter_status(&self) {
        let counters = lock(&self.counters).clone();
        let lists = lock(&self.lists).clone();
        self.server.send_modify(|server| {
            let status = server.status.get_or_insert_with(ServerStatus::default);
            status.counters = counters
                .into_iter()
                .map(|(name, c)| {
                    let counter = proto::game_server::status::CounterStatus {
                        count: c.count,
                        capacity: c.capacity,
                    };
                    (name, counter)
                })
                .collect();
            status.lists = lists
                .into_iter()
                .map(|(name, l)| {
                    let list = proto::game_server::status::ListStatus {
                        capacity: l.capacity,
                        values: l.values,
                    };
                    (name, list)
                })
                .collect();
        });
    }
}

/// The SDK service.
#[derive(Debug)]
struct Sdk(Arc<Inner>);

type Answer<T> = Result<Response<T>, Status>;

#[tonic::async_trait]
impl proto::sdk_server::Sdk for Sdk {
    async fn ready(&self, _: Request<proto::Empty>) -> Answer<proto::Empty> {
        self.0.record(Call::Ready);
        self.0.set_state("Ready");
        Ok(Response::new(proto::Empty {}))
    }

    async fn allocate(&self, _: Request<proto::Empty>) -> Answer<proto::Empty> {
        self.0.record(Call::Allocate);
        self.0.set_state("Allocated");
        Ok(Response::new(proto::Empty {}))
    }

    async fn shutdown(&self, _: Request<proto::Empty>) -> Answer<proto::Empty> {
        self.0.record(Call::Shutdown);
        self.0.set_state("Shutdown");
        Ok(Response::new(proto::Empty {}))
    }

    async fn health(
        &self,
        request: Request<tonic::Streaming<proto::Empty>>,
    ) -> Answer<proto::Empty> {
        let mut pings = request.into_inner();
        while let Some(ping) = pings.next().await {
            ping?;
            self.0.record(Call::Health);
        }
        Ok(Response::new(proto::Empty {}))
    }

    async fn get_game_server(&self, _: Request<proto::Empty>) -> Answer<GameServer> {
        self.0.record(Call::GetGameServer);
        Ok(Response::new(self.0.server.borrow().clone()))
    }

    type WatchGameServerStream = Pin<Box<dyn Stream<Item = Result<GameServer, Status>> + Send>>;

    async fn watch_game_server(
        &self,
        _: Request<proto::Empty>,
    ) -> Answer<Self::WatchGameServerStream> {
        self.0.record(Call::WatchGameServer);
        let mut changes = self.0.server.subscribe();
        changes.mark_changed();
        let stream = futures_util::stream::unfold(changes, |mut changes| async move {
            changes.changed().await.ok()?;
            let server = changes.borrow_and_update().clone();
            Some((Ok(server), changes))
        });
        Ok(Response::new(Box::pin(stream)))
    }

    async fn set_label(&self, request: Request<proto::KeyValue>) -> Answer<proto::Empty> {
        let kv = request.into_inner();
        self.0
            .record(Call::SetLabel(kv.key.clone(), kv.value.clone()));
        self.0.server.send_modify(|server| {
            let meta = server.object_meta.get_or_insert_with(ObjectMeta::default);
            meta.labels
                .insert(format!("{SDK_PREFIX}{}", kv.key), kv.value);
        });
        Ok(Response::new(proto::Empty {}))
    }

    async fn set_annotation(&self, request: Request<proto::KeyValue>) -> Answer<proto::Empty> {
        let kv = request.into_inner();
        self.0
            .record(Call::SetAnnotation(kv.key.clone(), kv.value.clone()));
        self.0.server.send_modify(|server| {
            let meta = server.object_meta.get_or_insert_with(ObjectMeta::default);
            meta.annotations
                .insert(format!("{SDK_PREFIX}{}", kv.key), kv.value);
        });
        Ok(Response::new(proto::Empty {}))
    }

    async fn reserve(&self, request: Request<proto::Duration>) -> Answer<proto::Empty> {
        self.0.record(Call::Reserve(request.into_inner().seconds));
        self.0.set_state("Reserved");
        Ok(Response::new(proto::Empty {}))
    }
}

/// The beta SDK service: Counters and Lists, declared up front as a Fleet declares them.
#[derive(Debug)]
struct Beta(Arc<Inner>);

fn not_declared(kind: &str, name: &str) -> Status {
    Status::not_found(format!("{kind} not found: {name}"))
}

impl Beta {
    fn counter(&self, name: &str) -> Result<proto::beta::Counter, Status> {
        let counters = lock(&self.0.counters);
        let c = counters
            .get(name)
            .ok_or_else(|| not_declared("counter", name))?;
        Ok(proto::beta::Counter {
            name: name.to_owned(),
            count: c.count,
            capacity: c.capacity,
        })
    }

    fn list(&self, name: &str) -> Result<proto::beta::List, Status> {
        let lists = lock(&self.0.lists);
        let l = lists.get(name).ok_or_else(|| not_declared("list", name))?;
        Ok(proto::beta::List {
            name: name.to_owned(),
            capacity: l.capacity,
            values: l.values.clone(),
        })
    }

    /// Changes list `name` with `change`, which may refuse; the game server's status follows.
    fn change_list(
        &self,
        name: &str,
        change: impl FnOnce(&mut List) -> Result<(), Status>,
    ) -> Answer<proto::beta::List> {
        {
            let mut lists = lock(&self.0.lists);
            let list = lists
                .get_mut(name)
                .ok_or_else(|| not_declared("list", name))?;
            change(list)?;
        }
        self.0.counter_status();
        Ok(Response::new(self.list(name)?))
    }
}

#[tonic::async_trait]
impl proto::beta::sdk_server::Sdk for Beta {
    async fn get_counter(
        &self,
        request: Request<proto::beta::GetCounterRequest>,
    ) -> Answer<proto::beta::Counter> {
        let name = request.into_inner().name;
        self.0.record(Call::GetCounter(name.clone()));
        Ok(Response::new(self.counter(&name)?))
    }

    async fn update_counter(
        &self,
        request: Request<proto::beta::UpdateCounterRequest>,
    ) -> Answer<proto::beta::Counter> {
        let update = request
            .into_inner()
            .counter_update_request
            .ok_or_else(|| Status::invalid_argument("no counterUpdateRequest"))?;
        self.0.record(Call::UpdateCounter {
            name: update.name.clone(),
            count: update.count,
            capacity: update.capacity,
            diff: update.count_diff,
        });
        {
            let mut counters = lock(&self.0.counters);
            let counter = counters
                .get_mut(&update.name)
                .ok_or_else(|| not_declared("counter", &update.name))?;
            let mut next = *counter;
            if let Some(capacity) = update.capacity {
                next.capacity = capacity;
            }
            if let Some(count) = update.count {
                next.count = count;
            }
            next.count += update.count_diff;
            if next.capacity < 0 || next.count < 0 || next.count > next.capacity {
                return Err(Status::out_of_range(format!(
                    "counter {}: count {} outside 0..={}",
                    update.name, next.count, next.capacity
                )));
            }
            *counter = next;
        }
        self.0.counter_status();
        Ok(Response::new(self.counter(&update.name)?))
    }

    async fn get_list(
        &self,
        request: Request<proto::beta::GetListRequest>,
    ) -> Answer<proto::beta::List> {
        let name = request.into_inner().name;
        self.0.record(Call::GetList(name.clone()));
        Ok(Response::new(self.list(&name)?))
    }

    async fn update_list(
        &self,
        request: Request<proto::beta::UpdateListRequest>,
    ) -> Answer<proto::beta::List> {
        let request = request.into_inner();
        let list = request
            .list
            .ok_or_else(|| Status::invalid_argument("no list"))?;
        let mask = request.update_mask.map(|m| m.paths).unwrap_or_default();
        self.0.record(Call::UpdateList {
            name: list.name.clone(),
            capacity: list.capacity,
            mask: mask.clone(),
        });
        self.change_list(&list.name, |held| {
            if mask.iter().any(|p| p == "capacity") {
                if !(0..=1000).contains(&list.capacity) {
                    return Err(Status::out_of_range("capacity outside 0..=1000"));
                }
                held.capacity = list.capacity;
                held.values
                    .truncate(usize::try_from(list.capacity).unwrap_or(0));
            }
            if mask.iter().any(|p| p == "values") {
                held.values = list.values;
            }
            Ok(())
        })
    }

    async fn add_list_value(
        &self,
        request: Request<proto::beta::AddListValueRequest>,
    ) -> Answer<proto::beta::List> {
        let request = request.into_inner();
        self.0.record(Call::AddListValue(
            request.name.clone(),
            request.value.clone(),
        ));
        self.change_list(&request.name, |list| {
            if list.values.contains(&request.value) {
                return Err(Status::already_exists(request.value));
            }
            if i64::try_from(list.values.len()).unwrap_or(i64::MAX) >= list.capacity {
                return Err(Status::out_of_range("the list is at its capacity"));
            }
            list.values.push(request.value);
            Ok(())
        })
    }

    async fn remove_list_value(
        &self,
        request: Request<proto::beta::RemoveListValueRequest>,
    ) -> Answer<proto::beta::List> {
        let request = request.into_inner();
        self.0.record(Call::RemoveListValue(
            request.name.clone(),
            request.value.clone(),
        ));
        self.change_list(&request.name, |list| {
            let before = list.values.len();
            list.values.retain(|v| *v != request.value);
            if list.values.len() == before {
                return Err(Status::not_found(request.value));
            }
            Ok(())
        })
    }
}
