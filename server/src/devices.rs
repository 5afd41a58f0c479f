//! The server's render devices: one device and one render thread per adapter the `gpus`
//! setting names (`crate::gpus`), and the router that sends each session's frames to the one
//! device its session is drawn on.
//!
//! [`RenderDevices::start`] opens them all, places every session served at start-up on them in
//! turn (no device has a load yet) and builds each session's renderer on its device alone.
//! Sessions served later (a reload adds them, or the dome output's first frame) are placed as
//! their first frame is routed, by what each device measured (`crate::placement::choose`). All
//! of a session's users go to its device's queue, so its renderer, its people and its users'
//! targets live on that device only.
//!
//! While a device is lost ([`DeviceHealth`]: down until its render thread has opened a new
//! one), the next frame routed (or report read) moves its sessions to the least loaded device
//! left: their waiting users go to the new queue with their frames, and the device builds
//! their renderers and targets as their next frames come, as for a new session. A session
//! stays where it is while no device is left, and its users are told `degraded` as with one
//! device. A device that comes back takes new sessions again; none move back.
//!
//! The supervisor hears the render loops as one ([`AllLoops`]): alive only once every device
//! that is up has turned since it last heard so, so that one wedged render loop stops the
//! health pings while the others turn; each status carries all devices' frame rate.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use crate::backend::RenderBackend;
use crate::clock::Clock;
use crate::frame_slot::{FrameQueue, PendingFrame, UserFrames, UserId};
use crate::gpus::{self, AdapterChoice};
use crate::lifecycle::{Lifecycle, Status};
use crate::metrics::DeviceMetrics;
use crate::placement::{self, Candidate, LoadMeter, Placements};
use crate::render_thread::{
    DeviceHealth, DeviceSpec, DeviceSummary, RenderService, Served, Started, Starting,
};
use crate::world::{World, WorldId, Worlds};

/// One render device, as the router sees it.
#[derive(Debug)]
struct Device {
    summary: DeviceSummary,
    queue: Arc<FrameQueue>,
    load: Arc<Mutex<LoadMeter>>,
    metrics: DeviceMetrics,
}

/// The render devices and where each session is drawn: the render side every session hands
/// its frames to ([`RenderBackend`]).
#[derive(Debug)]
pub struct RenderDevices {
    /// By index.
    devices: Vec<Device>,
    health: DeviceHealth,
    /// The served sessions: their names and users, for placing and reporting.
    worlds: Arc<Worlds>,
    clock: Arc<dyn Clock>,
    placements: Arc<Placements>,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// What the render loops of all devices tell the supervisor, as one.
#[derive(Debug)]
pub struct AllLoops {
    inner: Arc<dyn Lifecycle>,
    health: DeviceHealth,
    /// By device: whether its loop has said it is alive since the supervisor last heard so.
    turned: Mutex<Vec<bool>>,
    /// By device: its frame rate in its last status.
    fps: Mutex<Vec<f64>>,
}

impl AllLoops {
    pub fn new(inner: Arc<dyn Lifecycle>, health: DeviceHealth, devices: usize) -> Arc<Self> {
        Arc::new(Self {
            inner,
            health,
            turned: Mutex::new(vec![false; devices]),
            fps: Mutex::new(vec![0.0; devices]),
        })
    }

    /// Device `index`'s loop is alive: the supervisor hears it once every device up has said so.
    fn alive(&self, index: usize) {
        let mut turned = lock(&self.turned);
        if let Some(slot) = turned.get_mut(index) {
            *slot = true;
        }
        let all = turned
            .iter()
            .enumerate()
            .all(|(i, turned)| *turned || self.health.is_down(i));
        if all {
            turned.fill(false);
            drop(turned);
            self.inner.alive();
        }
    }

    /// Device `index`'s status: the supervisor hears the users and every device's frames.
    fn status(&self, index: usize, status: Status) {
        let fps = {
            let mut fps = lock(&self.fps);
            if let Some(slot) = fps.get_mut(index) {
                *slot = status.fps;
            }
            fps.iter().sum()
        };
        self.inner.status(Status {
            users: status.users,
            fps,
        });
    }
}

/// One device's render loop, as [`AllLoops`] hears it.
#[derive(Debug)]
struct OneLoop {
    index: usize,
    all: Arc<AllLoops>,
}

impl Lifecycle for OneLoop {
    fn ready(&self) {
        self.all.inner.ready();
    }
    fn alive(&self) {
        self.all.alive(self.index);
    }
    fn alive_every(&self) -> Duration {
        self.all.inner.alive_every()
    }
    fn status(&self, status: Status) {
        self.all.status(self.index, status);
    }
    fn reloading(&self) {
        self.all.inner.reloading();
    }
    fn stopping(&self) {
        self.all.inner.stopping();
    }
    fn users(&self, users: u64) {
        self.all.inner.users(users);
    }
    fn sessions(&self, names: &[String]) {
        self.all.inner.sessions(names);
    }
}

/// The devices `served.gpus` asks for, one per entry.
fn choices(served: &Served) -> anyhow::Result<Vec<AdapterChoice>> {
    let Some(asked) = &served.gpus else {
        return Ok(vec![AdapterChoice::Default]);
    };
    let adapters = mrdome_render::adapters();
    for adapter in &adapters {
        tracing::info!(
            index = adapter.index,
            name = %adapter.name,
            backend = %adapter.backend,
            kind = %adapter.device_type,
            "GPU adapter found"
        );
    }
    gpus::resolve(Some(asked), &adapters).map_err(anyhow::Error::msg)
}

impl RenderDevices {
    /// Opens the devices `served.gpus` asks for, each with a render thread, places every
    /// session served now on them and waits until each device and its sessions' renderers are
    /// up. The services are the caller's to shut down.
    ///
    /// # Errors
    /// The setting asks for adapters that are not there, or a device does not open or cannot
    /// upload a session's scene; no device is left running then.
    pub fn start(served: Served) -> anyhow::Result<(Arc<Self>, Vec<RenderService>)> {
        let choices = choices(&served)?;
        served.health.open(choices.len());
        let placements = Arc::new(Placements::new());
        let mut placed: Vec<Vec<Arc<World>>> = vec![Vec::new(); choices.len()];
        {
            // Nothing is measured yet: in turn, fewest users and sessions first.
            let mut table = placements.lock();
            let mut candidates = vec![
                Candidate {
                    up: true,
                    busy: 0.0,
                    users: 0,
                    sessions: 0,
                };
                choices.len()
            ];
            for world in served.worlds.list() {
                let chosen = placement::choose(&candidates).unwrap_or(0);
                candidates[chosen].users += world.user_count();
                candidates[chosen].sessions += 1;
                table.insert(world.id, chosen);
                placed[chosen].push(world);
            }
        }
        let specs: Vec<DeviceSpec> = choices
            .iter()
            .enumerate()
            .map(|(index, adapter)| DeviceSpec {
                index,
                adapter: *adapter,
                load: Arc::default(),
                placements: Arc::clone(&placements),
                queue: FrameQueue::new(),
            })
            .collect();
        let loops = AllLoops::new(
            Arc::clone(&served.lifecycle),
            served.health.clone(),
            specs.len(),
        );
        // Every device opens at once; each is waited for, so none is left behind a failure.
        let starting = specs
            .iter()
            .zip(placed)
            .map(|(spec, worlds)| {
                let served = Served {
                    lifecycle: Arc::new(OneLoop {
                        index: spec.index,
                        all: Arc::clone(&loops),
                    }),
                    ..served.clone()
                };
                RenderService::spawn(served, spec.clone(), worlds)
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let started: Vec<anyhow::Result<Started>> =
            starting.into_iter().map(Starting::wait).collect();
        let mut services = Vec::with_capacity(specs.len());
        let mut devices = Vec::with_capacity(specs.len());
        for (spec, started) in specs.into_iter().zip(started) {
            let Started {
                service,
                summary,
                metrics,
            } = started?;
            services.push(service);
            devices.push(Device {
                summary,
                queue: spec.queue,
                load: spec.load,
                metrics,
            });
        }
        let devices = Arc::new(Self {
            devices,
            health: served.health,
            worlds: served.worlds,
            clock: served.clock,
            placements,
        });
        devices.count_sessions(&devices.placements.lock());
        Ok((devices, services))
    }

    /// How many devices there are.
    pub fn len(&self) -> usize {
        self.devices.len()
    }

    /// Whether there are none (never, once started).
    pub fn is_empty(&self) -> bool {
        self.devices.is_empty()
    }

    /// What device `index` is.
    pub fn summary(&self, index: usize) -> Option<&DeviceSummary> {
        self.devices.get(index).map(|d| &d.summary)
    }

    /// The device session `name` is drawn on, once it is placed; a session on a lost device
    /// is moved first, if another is up.
    pub fn device_of(&self, name: &str) -> Option<usize> {
        let world = self.worlds.get(name)?;
        self.table().get(&world.id).copied()
    }

    /// The adapter world `world` is drawn on, once it is placed.
    pub fn adapter_of(&self, world: WorldId) -> Option<&str> {
        let device = self.placements.device_of(world)?;
        self.summary(device).map(|s| s.adapter.as_str())
    }

    /// The served sessions on device `index`, by name, sorted; a session on a lost device is
    /// moved first, if another is up.
    pub fn sessions_on(&self, index: usize) -> Vec<String> {
        let table = self.table();
        let mut names: Vec<String> = table
            .iter()
            .filter(|(_, on)| **on == index)
            .filter_map(|(world, _)| self.worlds.by_id(*world))
            .map(|world| world.name.clone())
            .collect();
        names.sort_unstable();
        names
    }

    /// What `/readyz` says while a device is up: the device, where there is one (as a server
    /// of one device always said); each device, up or lost, with its sessions, where there
    /// are more.
    pub fn readiness(&self) -> String {
        let name = |s: &DeviceSummary| format!("{} ({}, {})", s.adapter, s.backend, s.device_type);
        if let [only] = self.devices.as_slice() {
            return format!("ready: {}\n", name(&only.summary));
        }
        let states = self.health.devices();
        let up = states.iter().filter(|s| !s.down).count();
        let mut text = format!("ready: {up} of {} render devices up\n", self.devices.len());
        for (index, device) in self.devices.iter().enumerate() {
            let state = match states.get(index) {
                Some(s) if s.down => format!("lost ({})", s.reason.as_deref().unwrap_or("")),
                _ => "up".to_owned(),
            };
            let sessions = self.sessions_on(index);
            let sessions = if sessions.is_empty() {
                "none".to_owned()
            } else {
                sessions.join(", ")
            };
            text.push_str(&format!(
                "device {index}: {}, {state}, sessions: {sessions}\n",
                name(&device.summary)
            ));
        }
        text
    }

    /// The placement table, with every session of a lost device moved to a device left.
    fn table(&self) -> MutexGuard<'_, HashMap<WorldId, usize>> {
        let mut table = self.placements.lock();
        self.settle(&mut table);
        table
    }

    /// Which devices are down now, by index.
    fn down(&self) -> Vec<bool> {
        (0..self.devices.len())
            .map(|i| self.health.is_down(i))
            .collect()
    }

    /// What the policy knows of each device now.
    fn candidates(&self, table: &HashMap<WorldId, usize>, down: &[bool]) -> Vec<Candidate> {
        let now = self.clock.now();
        let mut candidates: Vec<Candidate> = self
            .devices
            .iter()
            .zip(down)
            .map(|(device, down)| Candidate {
                up: !down,
                busy: device
                    .load
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .fraction(now),
                users: 0,
                sessions: 0,
            })
            .collect();
        for (world, on) in table {
            if let Some(candidate) = candidates.get_mut(*on) {
                candidate.sessions += 1;
                candidate.users += self.worlds.by_id(*world).map_or(0, |w| w.user_count());
            }
        }
        candidates
    }

    /// Moves every session of a lost device to the least loaded device up, one at a time (in
    /// order of their ids), each counted where it lands before the next is placed.
    fn settle(&self, table: &mut HashMap<WorldId, usize>) {
        let down = self.down();
        let mut moving: Vec<(WorldId, usize)> = table
            .iter()
            .filter(|(_, on)| down.get(**on).copied().unwrap_or(false))
            .map(|(world, on)| (*world, *on))
            .collect();
        if moving.is_empty() {
            return;
        }
        moving.sort_unstable();
        let mut candidates = self.candidates(table, &down);
        for (world, from) in moving {
            // None left: the session waits for its device, as a server of one device does.
            let Some(to) = placement::choose(&candidates) else {
                break;
            };
            let users = self.worlds.by_id(world).map_or(0, |w| w.user_count());
            candidates[to].users += users;
            candidates[to].sessions += 1;
            table.insert(world, to);
            for user in self.devices[from].queue.withdraw(world) {
                self.devices[to].queue.requeue(&user);
            }
            tracing::warn!(
                session = self.worlds.by_id(world).map(|w| w.name.clone()),
                from,
                to,
                users,
                "render device lost: its session moves to another device"
            );
        }
        self.count_sessions(table);
    }

    /// Places world `world`, not yet placed, on the device the policy chooses (any where none
    /// is up), and forgets sessions no longer served.
    fn place(&self, table: &mut HashMap<WorldId, usize>, world: WorldId) -> usize {
        table.retain(|id, _| *id == world || self.worlds.by_id(*id).is_some());
        let down = self.down();
        let mut candidates = self.candidates(table, &down);
        let chosen = placement::choose(&candidates).unwrap_or_else(|| {
            for candidate in &mut candidates {
                candidate.up = true;
            }
            placement::choose(&candidates).unwrap_or(0)
        });
        table.insert(world, chosen);
        tracing::info!(
            session = self.worlds.by_id(world).map(|w| w.name.clone()),
            device = chosen,
            busy = candidates.get(chosen).map(|c| c.busy),
            "session placed on a render device"
        );
        self.count_sessions(table);
        chosen
    }

    /// Sets each device's session gauge from `table`.
    fn count_sessions(&self, table: &HashMap<WorldId, usize>) {
        for (index, device) in self.devices.iter().enumerate() {
            let count = table.values().filter(|on| **on == index).count();
            device
                .metrics
                .sessions
                .set(i64::try_from(count).unwrap_or(i64::MAX));
        }
    }
}

/// Each frame goes to its session's device, placed (or moved off a lost device) on the way.
impl RenderBackend for RenderDevices {
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        let mut table = self.table();
        let device = match table.get(&user.world) {
            Some(device) => *device,
            None => self.place(&mut table, user.world),
        };
        // Under the table's lock: no session moves off this device while the frame is queued.
        self.devices[device].queue.submit(user, frame)
    }

    /// Every device hears of it: a user's session may have moved, leaving targets behind.
    fn leave(&self, user: UserId) {
        for device in &self.devices {
            device.queue.leave(user);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::Duration;

    use mrdome_model::scene::Scene;
    use tokio::sync::mpsc;

    use super::*;
    use crate::clock::ManualClock;
    use crate::frame_slot::tests::frame;
    use crate::metrics::Metrics;

    /// Counts the pings and keeps the last status.
    #[derive(Debug, Default)]
    struct Pings {
        alive: Mutex<u32>,
        status: Mutex<Option<Status>>,
    }

    impl Lifecycle for Pings {
        fn ready(&self) {}
        fn alive(&self) {
            *lock(&self.alive) += 1;
        }
        fn alive_every(&self) -> Duration {
            Duration::from_millis(100)
        }
        fn status(&self, status: Status) {
            *lock(&self.status) = Some(status);
        }
        fn reloading(&self) {}
        fn stopping(&self) {}
    }

    #[test]
    fn the_supervisor_hears_alive_only_once_every_device_up_has_turned() {
        let pings = Arc::new(Pings::default());
        let health = DeviceHealth::default();
        health.open(2);
        let all = AllLoops::new(Arc::clone(&pings) as Arc<dyn Lifecycle>, health.clone(), 2);
        let loops: Vec<OneLoop> = (0..2)
            .map(|index| OneLoop {
                index,
                all: Arc::clone(&all),
            })
            .collect();
        // Device 1 wedged: device 0 turning alone pings no one.
        for _ in 0..5 {
            loops[0].alive();
        }
        assert_eq!(*lock(&pings.alive), 0);
        loops[1].alive();
        assert_eq!(*lock(&pings.alive), 1);
        loops[1].alive();
        loops[0].alive();
        assert_eq!(*lock(&pings.alive), 2);
        // Device 1 lost (its thread opening another): device 0 alone is enough.
        health.lose(1, "test".into());
        loops[0].alive();
        loops[0].alive();
        assert_eq!(*lock(&pings.alive), 4);
        // Statuses carry both devices' frames.
        loops[0].status(Status {
            users: 3,
            fps: 10.0,
        });
        loops[1].status(Status { users: 3, fps: 5.0 });
        assert_eq!(
            *lock(&pings.status),
            Some(Status {
                users: 3,
                fps: 15.0
            })
        );
    }

    /// Routers over `count` devices without render threads (their queues fill and are read
    /// here), serving worlds 1 to `worlds`, named `w1`, `w2`...
    fn router(count: usize, worlds: u64) -> (RenderDevices, ManualClock) {
        let scene =
            Arc::new(Scene::from_json_str(r#"{"name": "empty"}"#, Path::new(".")).expect("scene"));
        let served = Arc::new(Worlds::default());
        served.set(
            (1..=worlds)
                .map(|id| Arc::new(World::new(&format!("w{id}"), id, Arc::clone(&scene))))
                .collect(),
        );
        let health = DeviceHealth::default();
        health.open(count);
        let metrics = Metrics::new();
        let clock = ManualClock::new();
        let devices = (0..count)
            .map(|index| Device {
                summary: DeviceSummary {
                    index,
                    adapter: "test".into(),
                    backend: "Vulkan".into(),
                    device_type: "Cpu".into(),
                    decode_ahead: false,
                },
                queue: FrameQueue::new(),
                load: Arc::default(),
                metrics: metrics.device(index, "test"),
            })
            .collect();
        let router = RenderDevices {
            devices,
            health,
            worlds: served,
            clock: Arc::new(clock.clone()),
            placements: Arc::new(Placements::new()),
        };
        (router, clock)
    }

    fn user(id: UserId, world: WorldId) -> Arc<UserFrames> {
        let (tx, _rx) = mpsc::channel(1);
        UserFrames::new(id, world, tx)
    }

    /// How many jobs wait on each device.
    fn queued(router: &RenderDevices) -> Vec<usize> {
        router.devices.iter().map(|d| d.queue.len()).collect()
    }

    #[test]
    fn each_session_is_placed_once_and_its_users_share_its_device() {
        let (router, _) = router(2, 3);
        let (ann, bob, cat) = (user(1, 1), user(2, 2), user(3, 1));
        assert!(router.submit(&ann, frame(1)).is_none());
        assert!(router.submit(&bob, frame(1)).is_none());
        router.submit(&cat, frame(1));
        assert_eq!(router.device_of("w1"), Some(0));
        assert_eq!(
            router.device_of("w2"),
            Some(1),
            "the idle device with no session"
        );
        assert_eq!(queued(&router), [2, 1], "w1's two users on w1's device");
        assert_eq!(
            router.device_of("w3"),
            None,
            "not placed before its first frame"
        );
        assert_eq!(router.sessions_on(0), ["w1"]);
        assert_eq!(router.devices[0].metrics.sessions.get(), 1);
    }

    #[test]
    fn a_new_session_goes_to_the_device_that_measured_least_busy() {
        let (router, clock) = router(2, 2);
        // Device 0 spent 600 ms of the last second on frames, device 1 100 ms.
        let now = clock.now();
        for (device, busy) in [(0, 600), (1, 100)] {
            let mut meter = router.devices[device].load.lock().expect("meter");
            meter.record(now, Duration::from_millis(busy));
        }
        clock.advance(Duration::from_millis(400));
        router.submit(&user(1, 1), frame(1));
        assert_eq!(router.device_of("w1"), Some(1));
    }

    #[test]
    fn a_lost_devices_sessions_move_with_their_waiting_frames_and_none_moves_back() {
        let (router, _) = router(2, 3);
        let (ann, bob) = (user(1, 1), user(2, 2));
        router.submit(&ann, frame(1));
        router.submit(&bob, frame(1));
        assert_eq!(queued(&router), [1, 1]);
        router.health.lose(0, "test".into());
        // The next frame routed, anyone's, moves w1: Ann's waiting frame goes with her.
        assert!(
            router.submit(&bob, frame(2)).is_some(),
            "Bob's frame 1 waited"
        );
        assert_eq!(queued(&router), [0, 2]);
        assert_eq!(router.device_of("w1"), Some(1));
        assert!(
            router.submit(&ann, frame(2)).is_some(),
            "Ann's frame 1 still waits"
        );
        assert_eq!(queued(&router), [0, 2], "Ann is queued once");
        let text = router.readiness();
        assert!(
            text.starts_with("ready: 1 of 2 render devices up\n"),
            "{text}"
        );
        assert!(
            text.contains("device 0: test (Vulkan, Cpu), lost (test), sessions: none\n"),
            "{text}"
        );
        assert!(
            text.contains("device 1: test (Vulkan, Cpu), up, sessions: w1, w2\n"),
            "{text}"
        );
        // Back up: it takes the next session, and w1 stays where it went.
        router.health.restore(0);
        router.submit(&user(3, 3), frame(1));
        assert_eq!(router.device_of("w3"), Some(0));
        assert_eq!(router.device_of("w1"), Some(1));
        // With every device lost, sessions stay where they are.
        router.health.lose(0, "again".into());
        router.health.lose(1, "again".into());
        assert!(router.health.lost().is_some());
        assert_eq!(router.device_of("w3"), Some(0));
        // A leave reaches every device.
        router.leave(1);
        assert_eq!(queued(&router), [2, 2]);
    }

    #[test]
    fn one_device_reads_ready_as_it_always_did() {
        let (router, _) = router(1, 1);
        assert_eq!(router.readiness(), "ready: test (Vulkan, Cpu)\n");
    }
}
