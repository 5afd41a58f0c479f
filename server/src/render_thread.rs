//! The render thread, the one owner of the wgpu device, and the decode thread that feeds it,
//! both outside the async runtime.
//!
//! Frames are taken from the [`FrameQueue`], which gives each user a fair share of this
//! thread's time (each frame is charged what its decode and render took), and each camera
//! image is decoded with that user's decoder (`DecodeLoop`), and scaled down in linear light
//! when it has more pixels than its session draws (`max_render_pixels`). Where the device is a GPU of its own, a decode
//! thread does this and hands the pixels to the render thread through a rendezvous channel, so
//! it decodes frame n+1 while the render thread uploads, renders and reads back frame n, and is
//! never more than that one frame ahead. On a CPU adapter the device's work takes the same cores,
//! so the render thread decodes each frame itself ([`DecodeAhead`]). The render thread makes sure
//! the user's GPU targets match the frame size (built once per user and size), renders the scene
//! from the frame's pose, composites, reads back, and hands the RGBA result to the user's session
//! through a bounded channel it never waits on. Encoding happens in the session, on the blocking
//! pool, so it overlaps the next frame's decode and render too.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use axum::body::Bytes;

use crate::clock::Clock;
use crate::config::{DecodeAhead, RenderLimits};

use mrdome_protocol::{CameraFrameHeader, ColorTransferSettings, ErrorCode, PixelFormat};
use tokio::sync::mpsc::error::TrySendError;

use crate::frame_slot::{
    FrameQueue, Job, PendingFrame, RenderOutcome, RenderedRgba, StageTimes, UserFrames, UserId,
    Waited,
};
use crate::gpus::{AdapterChoice, Gpus};
use crate::lifecycle::{Heartbeat, Lifecycle};
use crate::metrics::{DeviceMetrics, DropReason, Metrics};
use crate::people::Dome;
use crate::placement::{LoadMeter, Placements};
use crate::store::Show;
use crate::under_load::{self, UnderLoad};
use crate::world::{World, WorldId, Worlds};
use mrdome_model::chroma_key::online::{self, Observation};
use mrdome_model::codec::JpegCodec;
use mrdome_model::color_transfer::smoothing::{FrameTime, Smoothing};
use mrdome_model::resample::{Downscaler, scaled_pose};
use mrdome_model::scene::Scene;
use mrdome_model::sh::ShCoefficients;
use mrdome_model::sh::live::{EnvironmentFeed, LiveLight};
use mrdome_render::{Frame, FrameTargets, Gpu, LossHandle, People, Renderer};

/// What a device turned out to be, for logs and `/readyz`.
#[derive(Debug, Clone)]
pub struct DeviceSummary {
    /// Its place among the server's devices (the `device` label of its metrics).
    pub index: usize,
    pub adapter: String,
    pub backend: String,
    pub device_type: String,
    /// Whether camera frames are decoded on a thread of their own, one frame ahead.
    pub decode_ahead: bool,
}

/// Whether the render devices are up: each render thread reports its device's loss and its
/// recovery; the router (`crate::devices`) reads each device's, `/readyz` and every session
/// (which tells its user) the server's as a whole, which is down while no device is up.
#[derive(Debug, Clone)]
pub struct DeviceHealth {
    /// The server's: `losses` counts the times the last device up was lost.
    state: Arc<tokio::sync::watch::Sender<DeviceState>>,
    /// Each device's, by index, from when the devices start.
    devices: Arc<std::sync::Mutex<Vec<OneDevice>>>,
}

/// A render device's state.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeviceState {
    /// Devices lost since serving began.
    pub losses: u64,
    /// Why the last was lost.
    pub reason: Option<String>,
    /// Whether the render thread is still opening its replacement.
    pub down: bool,
}

/// What [`DeviceHealth`] keeps of one device.
#[derive(Debug, Default)]
struct OneDevice {
    state: DeviceState,
    /// What takes the device in use away, for tests of a loss.
    handle: Option<LossHandle>,
    /// While set, a lost device is not reopened (for tests of the devices left).
    kept_down: bool,
}

impl Default for DeviceHealth {
    fn default() -> Self {
        Self {
            state: Arc::new(tokio::sync::watch::Sender::new(DeviceState::default())),
            devices: Arc::default(),
        }
    }
}

impl DeviceHealth {
    /// Why the last device up was lost, while none is up.
    pub fn lost(&self) -> Option<String> {
        let state = self.state.borrow();
        state.down.then(|| state.reason.clone().unwrap_or_default())
    }

    /// The server's state now, and each change from now on.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<DeviceState> {
        self.state.subscribe()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<OneDevice>> {
        self.devices.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Each device's state, by index.
    pub fn devices(&self) -> Vec<DeviceState> {
        self.lock().iter().map(|d| d.state.clone()).collect()
    }

    /// Whether device `index` is lost and not yet replaced.
    pub fn is_down(&self, index: usize) -> bool {
        self.lock().get(index).is_some_and(|d| d.state.down)
    }

    /// Starts keeping `count` devices' states.
    pub(crate) fn open(&self, count: usize) {
        let mut devices = self.lock();
        devices.clear();
        devices.resize_with(count, OneDevice::default);
    }

    pub(crate) fn lose(&self, index: usize, reason: String) {
        let mut devices = self.lock();
        if let Some(device) = devices.get_mut(index) {
            device.state.losses += 1;
            device.state.reason = Some(reason.clone());
            device.state.down = true;
        }
        if devices.iter().all(|d| d.state.down) {
            self.state.send_modify(|state| {
                state.losses += 1;
                state.reason = Some(reason);
                state.down = true;
            });
        }
    }

    pub(crate) fn restore(&self, index: usize) {
        if let Some(device) = self.lock().get_mut(index) {
            device.state.down = false;
        }
        self.state
            .send_if_modified(|state| std::mem::replace(&mut state.down, false));
    }

    fn use_device(&self, index: usize, handle: LossHandle) {
        if let Some(device) = self.lock().get_mut(index) {
            device.handle = Some(handle);
        }
    }

    fn kept_down(&self, index: usize) -> bool {
        self.lock().get(index).is_some_and(|d| d.kept_down)
    }

    /// Takes every device in use away, as a driver reset would; `false` before there is one.
    /// What a test of the recovery uses.
    pub fn lose_device(&self) -> bool {
        let count = self.lock().len();
        // Every one, not only up to the first taken.
        let taken: Vec<bool> = (0..count).map(|i| self.lose_device_at(i)).collect();
        taken.contains(&true)
    }

    /// Takes device `index` away; `false` before it is up.
    pub fn lose_device_at(&self, index: usize) -> bool {
        let devices = self.lock();
        let handle = devices.get(index).and_then(|d| d.handle.as_ref());
        handle.map(LossHandle::lose).is_some()
    }

    /// While `keep` holds, device `index`, once lost, is not reopened: for tests of the
    /// devices left serving its sessions. Released, it is reopened within a moment.
    pub fn keep_down(&self, index: usize, keep: bool) {
        if let Some(device) = self.lock().get_mut(index) {
            device.kept_down = keep;
        }
    }
}

/// Where the render thread takes its next frame from.
enum Feed {
    /// From the decode thread, which decodes one frame ahead; joined when the feed ends.
    Ahead {
        staged: std_mpsc::Receiver<Staged>,
        thread: Option<JoinHandle<()>>,
    },
    /// Decoded on the render thread itself, as each frame is taken from the queue.
    Inline {
        queue: Arc<FrameQueue>,
        decoder: Box<DecodeLoop>,
    },
}

impl Feed {
    fn new(ahead: bool, decoder: DecodeLoop, queue: Arc<FrameQueue>) -> anyhow::Result<Self> {
        if !ahead {
            return Ok(Self::Inline {
                queue,
                decoder: Box::new(decoder),
            });
        }
        // Rendezvous: the decode thread waits with frame n+1 until the render thread takes it.
        let (staged_tx, staged) = std_mpsc::sync_channel::<Staged>(0);
        let thread = std::thread::Builder::new()
            .name("mrdome-decode".into())
            .spawn(move || decoder.run(&queue, &staged_tx))?;
        Ok(Self::Ahead {
            staged,
            thread: Some(thread),
        })
    }

    /// Whether frames are decoded on the render thread itself.
    fn decodes_inline(&self) -> bool {
        matches!(self, Self::Inline { .. })
    }

    /// The next frame, failure or leave in the queue's order, waiting up to `wait` for it.
    fn next(&mut self, wait: Duration) -> Next {
        match self {
            Self::Ahead { staged, thread } => match staged.recv_timeout(wait) {
                Ok(next) => Next::Staged(next),
                Err(std_mpsc::RecvTimeoutError::Timeout) => Next::Idle,
                Err(std_mpsc::RecvTimeoutError::Disconnected) => {
                    if let Some(thread) = thread.take()
                        && thread.join().is_err()
                    {
                        tracing::error!("decode thread panicked");
                    }
                    Next::Ended
                }
            },
            Self::Inline { queue, decoder } => match queue.next_within(wait) {
                Waited::Job(job) => decoder.stage(job).map_or(Next::Idle, Next::Staged),
                Waited::Idle => Next::Idle,
                Waited::Closed => Next::Ended,
            },
        }
    }
}

/// What the render loop's wait for work found.
// One a frame, matched at once: boxing the frame would allocate per frame for nothing.
#[allow(clippy::large_enum_variant)]
enum Next {
    Staged(Staged),
    /// Nothing within the wait: the loop says it is alive and waits again.
    Idle,
    /// The queue is closed and drained.
    Ended,
}

/// What a user is told while the render device is down.
pub fn degraded(reason: &str) -> String {
    format!(
        "degraded: the render device was lost ({reason}); the server is opening a new one, and \
         frames resume on their own"
    )
}

/// One render device of the server's: which it is, what it is opened on, and what its render
/// thread shares with the router (`crate::devices`).
#[derive(Debug, Clone)]
pub struct DeviceSpec {
    pub index: usize,
    pub adapter: AdapterChoice,
    /// Its render thread's busy fraction, which the router places sessions by.
    pub load: Arc<std::sync::Mutex<LoadMeter>>,
    /// Where each session is drawn: a frame of a session placed elsewhere is not drawn here.
    pub placements: Arc<Placements>,
    /// Its queue, made before the thread so that the router can hold it.
    pub queue: Arc<FrameQueue>,
}

/// Opens a device on `adapter`.
fn open(adapter: AdapterChoice) -> Result<Gpu, mrdome_render::GpuError> {
    match adapter {
        AdapterChoice::Default => Gpu::new_headless(),
        AdapterChoice::Index(index) => Gpu::on_adapter(index),
    }
}

/// A device that is up, its render thread serving, as [`Starting::wait`] hands it over.
#[derive(Debug)]
pub struct Started {
    pub service: RenderService,
    pub summary: DeviceSummary,
    pub metrics: DeviceMetrics,
}

/// A render thread opening its device and its worlds' renderers.
#[derive(Debug)]
pub struct Starting {
    queue: Arc<FrameQueue>,
    thread: JoinHandle<()>,
    ready: std_mpsc::Receiver<anyhow::Result<(DeviceSummary, DeviceMetrics)>>,
}

impl Starting {
    /// Waits until the device and every world's renderer are up.
    ///
    /// # Errors
    /// When the device does not open or a world's scene cannot be uploaded.
    pub fn wait(self) -> anyhow::Result<Started> {
        let (summary, metrics) = self
            .ready
            .recv()
            .map_err(|_| anyhow::anyhow!("the render thread exited during start-up"))??;
        Ok(Started {
            service: RenderService {
                queue: self.queue,
                thread: Some(self.thread),
            },
            summary,
            metrics,
        })
    }
}

/// Handle to the running decode and render threads of one device.
#[derive(Debug)]
pub struct RenderService {
    queue: Arc<FrameQueue>,
    /// The render thread; it ends (after the decode thread, where there is one) once the queue
    /// is closed and drained.
    thread: Option<JoinHandle<()>>,
}

impl RenderService {
    /// Starts the render thread of `device`, with a renderer for each of `worlds` (those
    /// placed on it now); [`Starting::wait`] waits until they are up. A world placed on it
    /// later (a reload adds it, or its own device was lost) gets its renderer with its first
    /// frame; a retired one's is freed with the next frame or leave. The threads read the
    /// time from `served.clock`.
    ///
    /// # Errors
    /// When the thread cannot be started.
    pub fn spawn(
        served: Served,
        device: DeviceSpec,
        worlds: Vec<Arc<World>>,
    ) -> anyhow::Result<Starting> {
        let (ready_tx, ready) = std_mpsc::sync_channel(1);
        let queue = Arc::clone(&device.queue);
        let thread = std::thread::Builder::new()
            .name(format!("mrdome-render-{}", device.index))
            .spawn(move || {
                let started = open(device.adapter)
                    .map_err(|err| {
                        anyhow::Error::from(err)
                            .context(format!("cannot open render device {}", device.index))
                    })
                    .and_then(|gpu| {
                        let built = worlds
                            .into_iter()
                            .map(|world| Ok((world.id, WorldGpu::new(&gpu, world)?)))
                            .collect::<anyhow::Result<HashMap<_, _>>>()?;
                        Ok((gpu, built))
                    });
                let (gpu, built) = match started {
                    Ok(started) => started,
                    Err(err) => {
                        // The receiver reports it; nothing else to do on this thread.
                        if ready_tx.send(Err(err)).is_err() {
                            tracing::error!("render thread failed to start and nobody was waiting");
                        }
                        return;
                    }
                };
                let info = gpu.adapter_info();
                let ahead = served.decode_ahead.on(gpu.runs_on_cpu());
                let summary = DeviceSummary {
                    index: device.index,
                    adapter: info.name.clone(),
                    backend: format!("{:?}", info.backend),
                    device_type: format!("{:?}", info.device_type),
                    decode_ahead: ahead,
                };
                let metrics = served.metrics.device(device.index, &info.name);
                metrics.up.set(1);
                let (spare_tx, spare_rx) = std_mpsc::channel();
                let decoder = DecodeLoop::new(Arc::clone(&served.clock), spare_rx);
                let feed = match Feed::new(ahead, decoder, Arc::clone(&device.queue)) {
                    Ok(feed) => feed,
                    Err(err) => {
                        drop(ready_tx.send(Err(err.context("cannot start the decode thread"))));
                        return;
                    }
                };
                served.health.use_device(device.index, gpu.loss_handle());
                if ready_tx.send(Ok((summary, metrics.clone()))).is_ok() {
                    RenderLoop::new(gpu, built, served, device, metrics).run(feed, &spare_tx);
                }
            })?;
        Ok(Starting {
            queue,
            thread,
            ready,
        })
    }

    pub fn queue(&self) -> Arc<FrameQueue> {
        Arc::clone(&self.queue)
    }

    /// Finishes the frames already queued, then stops the thread and frees the device.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.queue.close();
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            tracing::error!("render thread panicked");
        }
    }
}

impl Drop for RenderService {
    fn drop(&mut self) {
        self.stop();
    }
}

/// What the render thread keeps per user: GPU targets for the current frame size and their
/// world's renderer, reused from frame to frame, and the user's smoothed colour statistics.
struct UserGpu {
    targets: Option<FrameTargets>,
    /// The world and stage version of the renderer the targets were made by.
    made_by: (WorldId, u64),
    color: Smoothing,
}

/// A frame's camera pixels on their way to the render thread: as they came (RGBA8), or decoded
/// into a buffer that goes back to the decode thread once uploaded.
enum Camera {
    Raw(Bytes),
    Decoded(Vec<u8>),
}

impl Camera {
    fn rgba(&self) -> &[u8] {
        match self {
            Self::Raw(bytes) => bytes,
            Self::Decoded(pixels) => pixels,
        }
    }
}

/// What `rgba`, `frame`'s pixels at its render size, shows of the user's cloth, where their
/// session asks (`chroma_key::online::observe`, with the keyer the frame is keyed by); part of
/// the frame's decode, so off the render thread.
fn observe_cloth(frame: &PendingFrame, rgba: &[u8]) -> Option<Observation> {
    if !frame.learn_cloth {
        return None;
    }
    let (width, height) = frame.render_size;
    match online::observe(&frame.keyer, frame.cloth_spread, rgba, width, height) {
        Ok(seen) => Some(seen),
        Err(err) => {
            tracing::error!(cause = %err, "cannot observe a decoded frame's cloth");
            None
        }
    }
}

/// A frame the decode thread has made ready, with the time its decode took.
struct DecodedFrame {
    user: Arc<UserFrames>,
    frame: PendingFrame,
    camera: Camera,
    /// What the frame shows of the user's cloth and of ambiguous colours, where their session
    /// learns the cloth.
    cloth: Option<Observation>,
    decode: Duration,
    /// When it was taken from the user's slot (the decode began).
    taken_at: Instant,
}

/// What the decode thread hands the render thread, in the order of the queue.
// One a frame, moved through a channel: boxing the frame (its keyer carries the cloth's light,
// about 1.5 KB) would allocate for each.
#[allow(clippy::large_enum_variant)]
enum Staged {
    Frame(DecodedFrame),
    /// The frame could not be decoded: the render thread delivers this in its turn, so a user's
    /// outcomes stay in the order of their frames.
    Failed(Arc<UserFrames>, RenderOutcome),
    Leave(UserId),
}

/// How many decoded buffers a user keeps for reuse: one being decoded into, one being uploaded.
const SPARE_BUFFERS: usize = 2;

/// What the decode thread keeps per user: the decoder, buffers to decode into, and for frames
/// drawn smaller than they came, the scaler and the full-size decode it reads.
struct UserDecoder {
    jpeg: Option<JpegCodec>,
    spare: Vec<Vec<u8>>,
    downscaler: Option<Box<Downscaler>>,
    full: Vec<u8>,
}

/// The decode thread: takes each user's latest frame in order of arrival, decodes it, and waits
/// for the render thread to take it.
struct DecodeLoop {
    users: HashMap<UserId, UserDecoder>,
    /// Buffers the render thread has uploaded, coming back for reuse.
    returned: std_mpsc::Receiver<(UserId, Vec<u8>)>,
    clock: Arc<dyn Clock>,
}

impl DecodeLoop {
    fn new(clock: Arc<dyn Clock>, returned: std_mpsc::Receiver<(UserId, Vec<u8>)>) -> Self {
        Self {
            users: HashMap::new(),
            returned,
            clock,
        }
    }

    /// Decodes every frame of `queue` in turn and waits for the render thread to take each.
    fn run(mut self, queue: &FrameQueue, staged: &std_mpsc::SyncSender<Staged>) {
        while let Some(next) = self.next(queue) {
            if staged.send(next).is_err() {
                tracing::error!("the render thread has gone; the decode thread stops");
                return;
            }
        }
    }

    /// The next job of `queue`, its frame decoded; `None` once the queue is closed and drained.
    fn next(&mut self, queue: &FrameQueue) -> Option<Staged> {
        loop {
            if let Some(staged) = self.stage(queue.next()?) {
                return Some(staged);
            }
        }
    }

    /// `job` with its frame decoded; `None` when its slot emptied since it was queued.
    fn stage(&mut self, job: Job) -> Option<Staged> {
        let user = match job {
            Job::Leave(id) => {
                self.users.remove(&id);
                return Some(Staged::Leave(id));
            }
            Job::Frame(user) => user,
        };
        let frame = user.take()?;
        let sequence = frame.header.sequence;
        let decoded = std::panic::catch_unwind(AssertUnwindSafe(|| self.decode(&user, frame)))
            .unwrap_or_else(|_| {
                tracing::error!(user = user.id, sequence, "decoding a frame panicked");
                self.users.remove(&user.id);
                Err((
                    ErrorCode::Internal,
                    "the server failed to decode this frame".into(),
                ))
            });
        Some(match decoded {
            Ok(frame) => Staged::Frame(frame),
            Err((code, message)) => Staged::Failed(
                user,
                RenderOutcome::Failed {
                    sequence,
                    code,
                    message,
                },
            ),
        })
    }

    /// Decodes `frame`'s pixels into `pixels` at the size it is drawn at: a JPEG decoded, and
    /// a frame drawn smaller than it came scaled down in linear light.
    fn decode_into(
        decoder: &mut UserDecoder,
        frame: &PendingFrame,
        pixels: &mut Vec<u8>,
    ) -> Result<(), (ErrorCode, String)> {
        let header = &frame.header;
        let size = (header.width, header.height);
        let scaled = frame.render_size != size;
        let source: &[u8] = match header.format {
            PixelFormat::Rgba8 => &frame.payload,
            PixelFormat::Jpeg => {
                let jpeg = match &mut decoder.jpeg {
                    Some(jpeg) => jpeg,
                    None => {
                        let codec = JpegCodec::new().map_err(|err| {
                            (ErrorCode::Internal, format!("codec unavailable: {err}"))
                        })?;
                        decoder.jpeg.insert(codec)
                    }
                };
                let into = if scaled {
                    &mut decoder.full
                } else {
                    &mut *pixels
                };
                jpeg.decode_rgba(&frame.payload, size.0, size.1, into)
                    .map_err(|err| (ErrorCode::UndecodableImage, err.to_string()))?;
                if !scaled {
                    return Ok(());
                }
                &decoder.full
            }
        };
        decoder
            .downscaler
            .get_or_insert_with(Box::default)
            .downscale(source, size, frame.render_size, pixels)
            .map_err(|err| {
                tracing::error!(cause = %err, "cannot scale a camera frame down");
                (
                    ErrorCode::Internal,
                    "the server failed to scale this frame down".to_owned(),
                )
            })
    }

    /// Decodes `frame`, or says why it cannot be (the error's code and message for the user).
    fn decode(
        &mut self,
        user: &Arc<UserFrames>,
        frame: PendingFrame,
    ) -> Result<DecodedFrame, (ErrorCode, String)> {
        while let Ok((id, buffer)) = self.returned.try_recv() {
            if let Some(decoder) = self.users.get_mut(&id)
                && decoder.spare.len() < SPARE_BUFFERS
            {
                decoder.spare.push(buffer);
            }
        }
        let started = self.clock.now();
        let header = &frame.header;
        let size = (header.width, header.height);
        let scaled = frame.render_size != size;
        if header.format == PixelFormat::Rgba8 && !scaled {
            let camera = Camera::Raw(frame.payload.clone());
            return Ok(DecodedFrame {
                cloth: observe_cloth(&frame, camera.rgba()),
                camera,
                user: Arc::clone(user),
                frame,
                decode: self.clock.since(started),
                taken_at: started,
            });
        }
        let decoder = self.users.entry(user.id).or_insert_with(|| UserDecoder {
            jpeg: None,
            spare: Vec::new(),
            downscaler: None,
            full: Vec::new(),
        });
        let mut pixels = decoder.spare.pop().unwrap_or_default();
        let decoded = Self::decode_into(decoder, &frame, &mut pixels);
        if let Err(failed) = decoded {
            decoder.spare.push(pixels);
            return Err(failed);
        }
        let camera = Camera::Decoded(pixels);
        Ok(DecodedFrame {
            user: Arc::clone(user),
            cloth: observe_cloth(&frame, camera.rgba()),
            frame,
            camera,
            decode: self.clock.since(started),
            taken_at: started,
        })
    }
}

/// The scene's environment light as live captures move it: the feed the sessions publish
/// to, the smoothed light, and the last capture taken from the feed.
struct LiveEnvironment {
    feed: Arc<EnvironmentFeed>,
    light: LiveLight,
    seen: u64,
}

impl LiveEnvironment {
    /// `None` for a scene without environment light (sessions refuse captures then).
    fn new(scene: &Scene, feed: Arc<EnvironmentFeed>) -> Option<Self> {
        let env = scene.environment.as_ref()?;
        let initial = ShCoefficients::new(env.order, env.radiance.clone()).ok()?;
        Some(Self {
            feed,
            light: LiveLight::new(&initial, env.smoothing_half_life_s),
            seen: 0,
        })
    }

    /// Takes the newest capture, moves the light one frame toward it, and gives the renderer
    /// the result when it changed.
    fn update(&mut self, renderer: &mut Renderer, now: Instant) {
        if let Some(target) = self.feed.newer_than(&mut self.seen) {
            if !self.light.retarget(&target.radiance) {
                tracing::error!("an environment capture of another SH order reached the renderer");
            }
            // The point basis lights jump to each capture; their shadow maps are redrawn.
            if !target.lights.is_empty()
                && let Err(err) = renderer.set_environment_lights(&target.lights)
            {
                tracing::error!(cause = %err, "cannot update the environment's lights");
            }
        }
        if let Some(radiance) = self.light.advance(now)
            && let Err(err) = renderer.set_environment(radiance)
        {
            tracing::error!(cause = %err, "cannot update the environment light");
        }
    }
}

/// What the render thread keeps per world: its renderer (its own passes' state on the shared
/// device) for the stage it was made for, the people in its dome, its live environment light,
/// and the version of its lights last drawn.
struct WorldGpu {
    world: Arc<World>,
    /// The version of the world's stage the renderer draws.
    stage: u64,
    renderer: Renderer,
    dome: Dome,
    environment: Option<LiveEnvironment>,
    lights_seen: u64,
}

impl WorldGpu {
    fn new(gpu: &Gpu, world: Arc<World>) -> anyhow::Result<Self> {
        let stage = world.stage();
        let renderer = Renderer::new(gpu, &stage.scene)
            .map_err(|err| anyhow::anyhow!("session {:?}: {err}", world.name))?;
        Ok(Self {
            stage: stage.version,
            renderer,
            dome: Dome::new(stage.scene.floor_y),
            environment: LiveEnvironment::new(&stage.scene, Arc::clone(&stage.environment)),
            lights_seen: 0,
            world,
        })
    }
}

/// The device and the GPU state of every world drawn on it.
struct WorldsGpu {
    gpu: Gpu,
    /// The served worlds, where a frame's world is found when there is no renderer for it.
    served: Arc<Worlds>,
    /// By world id.
    made: HashMap<WorldId, WorldGpu>,
    /// The stage version whose renderer could not be made, by world id: not tried again on
    /// every frame, but with the world's next stage.
    failed: HashMap<WorldId, u64>,
}

impl WorldsGpu {
    /// Frees the GPU state of every world no longer served, and forgets its failures.
    fn free_retired(&mut self) {
        self.made.retain(|_, w| !w.world.is_retired());
        let served = &self.served;
        self.failed.retain(|id, _| served.by_id(*id).is_some());
    }

    /// The GPU state of world `id` for its current stage: made for a world served since
    /// start-up, remade when its stage has moved on; every retired world's is freed.
    fn get(&mut self, id: WorldId, clock: &dyn Clock) -> Result<&mut WorldGpu, String> {
        self.made.retain(|_, w| !w.world.is_retired());
        // The served list is read only for a world this thread has not drawn yet.
        let world = match self.made.get(&id) {
            Some(made) => Arc::clone(&made.world),
            None => self
                .served
                .by_id(id)
                .ok_or_else(|| "the session was closed".to_owned())?,
        };
        let version = world.stage().version;
        if self.made.get(&id).is_none_or(|made| made.stage != version) {
            let cannot = || "the server cannot draw this session's scene".to_owned();
            if self.failed.get(&id) == Some(&version) {
                return Err(cannot());
            }
            let started = clock.now();
            let made = WorldGpu::new(&self.gpu, world).map_err(|err| {
                tracing::error!(cause = %err, stage = version, "cannot make the session's renderer");
                self.failed.insert(id, version);
                cannot()
            })?;
            tracing::info!(
                session = %made.world.name,
                stage = made.stage,
                took_ms = clock.since(started).as_secs_f64() * 1e3,
                "renderer made for the session's stage"
            );
            self.made.insert(id, made);
        }
        self.made
            .get_mut(&id)
            .ok_or_else(|| "no renderer for this session".to_owned())
    }
}

struct RenderLoop {
    worlds: WorldsGpu,
    metrics: Metrics,
    /// This device's own series.
    device_metrics: DeviceMetrics,
    /// Which device this is, what it is opened on, and what it shares with the router.
    device: DeviceSpec,
    users: HashMap<UserId, UserGpu>,
    /// Where the frame times, the light's smoothing and the people's ages come from.
    clock: Arc<dyn Clock>,
    /// When serving began ([`ServerState::started`]): the fire's clock for a show that has run
    /// since then, as its flames are a function of the time since the show started.
    started: Instant,
    /// Tells the server's supervisor that this loop turns, and how fast.
    heartbeat: Heartbeat,
    /// Where a loss of the device and its recovery are told.
    health: DeviceHealth,
    /// The GPU memory users' frame targets may take (`user_target_bytes`, `target_bytes`).
    budget: RenderLimits,
    /// How much cheaper frames are drawn while this thread is behind.
    under_load: UnderLoad,
    /// Whether the frame in hand could be drawn cheaper than it is (set by `process`).
    could_coarsen: bool,
}

/// Why targets of `need` bytes for a `size` frame may not be made while other users hold
/// `others` bytes, if the budget (each user's, and everyone's) says they may not.
fn budget_refusal(
    budget: &RenderLimits,
    size: (u32, u32),
    need: u64,
    others: u64,
) -> Option<String> {
    let mib = |bytes: u64| bytes as f64 / f64::from(1 << 20);
    let pixels = u64::from(size.0) * u64::from(size.1);
    if need > budget.user_target_bytes {
        // Targets grow with pixels: the largest frame that fits, near enough.
        let fits = (budget.user_target_bytes as f64 / need as f64 * pixels as f64) as u64;
        return Some(format!(
            "a {}x{} frame needs {:.0} MiB of GPU memory, and a user may have {:.0} MiB: \
                 send frames of at most about {fits} pixels",
            size.0,
            size.1,
            mib(need),
            mib(budget.user_target_bytes)
        ));
    }
    (others + need > budget.target_bytes).then(|| {
        format!(
            "the server's GPU memory for frames is taken: a {}x{} frame needs {:.0} MiB, \
                 and {:.0} of {:.0} MiB are in use; send smaller frames, or try again later",
            size.0,
            size.1,
            mib(need),
            mib(others),
            mib(budget.target_bytes)
        )
    })
}

/// The GPU memory every user's frame targets hold but `except`'s.
fn held_bytes(users: &HashMap<UserId, UserGpu>, except: Option<UserId>) -> u64 {
    users
        .iter()
        .filter(|(id, _)| Some(**id) != except)
        .filter_map(|(_, user)| user.targets.as_ref())
        .map(FrameTargets::gpu_bytes)
        .sum()
}

/// How often a device kept down ([`DeviceHealth::keep_down`]) looks again.
const KEPT_DOWN_POLL: Duration = Duration::from_millis(20);

/// A poisoned lock only means another thread panicked while holding it: the meter is still
/// whole.
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Bytes as a gauge's value, saturating.
fn gauge(bytes: u64) -> i64 {
    i64::try_from(bytes).unwrap_or(i64::MAX)
}

/// What the render threads serve, and with what: the server state's parts they read
/// (`ServerState::served`).
#[derive(Debug, Clone)]
pub struct Served {
    pub worlds: Arc<Worlds>,
    pub metrics: Metrics,
    pub clock: Arc<dyn Clock>,
    /// When serving began.
    pub since: Instant,
    pub lifecycle: Arc<dyn Lifecycle>,
    pub health: DeviceHealth,
    pub decode_ahead: DecodeAhead,
    /// The GPU memory budget of users' frame targets, on each device.
    pub budget: RenderLimits,
    /// Which adapters get a device (unset: one, on the default adapter).
    pub gpus: Option<Gpus>,
}

impl RenderLoop {
    fn new(
        gpu: Gpu,
        worlds: HashMap<WorldId, WorldGpu>,
        served: Served,
        device: DeviceSpec,
        device_metrics: DeviceMetrics,
    ) -> Self {
        Self {
            device,
            device_metrics,
            budget: served.budget,
            heartbeat: Heartbeat::new(served.lifecycle),
            health: served.health,
            worlds: WorldsGpu {
                gpu,
                served: served.worlds,
                made: worlds,
                failed: HashMap::new(),
            },
            metrics: served.metrics,
            users: HashMap::new(),
            started: served.since,
            clock: served.clock,
            under_load: UnderLoad::new(),
            could_coarsen: false,
        }
    }

    fn run(mut self, mut feed: Feed, spare: &std_mpsc::Sender<(UserId, Vec<u8>)>) {
        loop {
            if let Some(reason) = self.worlds.gpu.lost()
                && !self.recover(reason)
            {
                return;
            }
            let now = self.clock.now();
            self.device_metrics
                .busy
                .set(lock(&self.device.load).fraction(now));
            self.heartbeat.beat(
                self.clock.now(),
                u64::try_from(self.metrics.users_connected.get()).unwrap_or(0),
            );
            let next = match feed.next(self.heartbeat.wait()) {
                Next::Staged(next) => next,
                Next::Idle => continue,
                Next::Ended => return,
            };
            match next {
                Staged::Leave(id) => {
                    self.users.remove(&id);
                    self.device_metrics
                        .gpu_target_bytes
                        .set(gauge(held_bytes(&self.users, None)));
                    // The users of a retired world leave last: its GPU state goes with them.
                    self.worlds.free_retired();
                    for world in self.worlds.made.values_mut() {
                        world.dome.leave(id);
                    }
                }
                Staged::Failed(user, outcome) => self.deliver(&user, outcome),
                // Taken before its session moved to another device (this one was lost): the
                // user's newer frames are drawn there.
                Staged::Frame(decoded)
                    if self
                        .device
                        .placements
                        .device_of(decoded.user.world)
                        .is_some_and(|on| on != self.device.index) =>
                {
                    self.metrics.dropped(DropReason::Moved);
                    if let Camera::Decoded(buffer) = decoded.camera {
                        drop(spare.send((decoded.user.id, buffer)));
                    }
                }
                Staged::Frame(decoded) => {
                    let DecodedFrame {
                        user,
                        frame,
                        camera,
                        cloth,
                        decode,
                        taken_at,
                    } = decoded;
                    let sequence = frame.header.sequence;
                    let started = self.clock.now();
                    // A bug in one frame's path must not take the device away from every user:
                    // catch it, report it to that user, and forget their GPU state.
                    self.could_coarsen = false;
                    let mut outcome = std::panic::catch_unwind(AssertUnwindSafe(|| {
                        self.process(&user, frame, camera.rgba(), (taken_at, decode))
                    }))
                    .unwrap_or_else(|_| {
                        tracing::error!(user = user.id, sequence, "rendering a frame panicked");
                        self.users.remove(&user.id);
                        RenderOutcome::Failed {
                            sequence,
                            code: ErrorCode::Internal,
                            message: "the server failed to render this frame".into(),
                        }
                    });
                    if let RenderOutcome::Frame(rendered) = &mut outcome {
                        rendered.cloth = cloth;
                    }
                    self.heartbeat.rendered();
                    self.device_metrics.frames_rendered.inc();
                    let took = self.clock.since(started);
                    // The user's share: what their frame took of the decode and this thread.
                    self.device.queue.charge(user.id, decode + took);
                    // This thread's own time: the decode too where it decoded the frame.
                    let busy = took
                        + if feed.decodes_inline() {
                            decode
                        } else {
                            Duration::ZERO
                        };
                    let now = self.clock.now();
                    lock(&self.device.load).record(now, busy);
                    if let Some(change) = self.under_load.frame(now, busy, self.could_coarsen) {
                        tracing::info!(
                            from = change.from,
                            to = change.to,
                            load = change.load,
                            "render thread {}: colour statistics up to {}x coarser than asked",
                            if change.to > change.from {
                                "behind"
                            } else {
                                "caught up"
                            },
                            under_load::stride(1, change.to, u32::MAX)
                        );
                        self.device_metrics.under_load(change.from, change.to);
                    }
                    if let Camera::Decoded(buffer) = camera {
                        // The decode thread outlives this loop; if it has gone, so has the buffer.
                        drop(spare.send((user.id, buffer)));
                    }
                    self.deliver(&user, outcome);
                }
            }
        }
    }

    /// The device was lost: a new one is opened on the same adapter (tried again each second
    /// until one opens), and every world's renderer and every user's targets are made again
    /// on it as their next frames come. Meanwhile the router moves this device's sessions to
    /// the devices left, if any; where none is left, sessions carry on and `/readyz` says
    /// `degraded`. Returns `false` when the queue closed before a new device opened: the
    /// server is stopping.
    fn recover(&mut self, reason: String) -> bool {
        let index = self.device.index;
        self.device_metrics.losses.inc();
        self.device_metrics.up.set(0);
        tracing::error!(device = index, %reason, "a render device was lost; opening a new one");
        self.health.lose(index, reason);
        let started = self.clock.now();
        let gpu = loop {
            if self.device.queue.is_closed() {
                return false;
            }
            if self.health.kept_down(index) {
                std::thread::sleep(KEPT_DOWN_POLL);
                continue;
            }
            match open(self.device.adapter) {
                Ok(gpu) => break gpu,
                Err(err) => {
                    // No pings meanwhile from this thread: a server whose devices never come
                    // back is the supervisor's to restart.
                    tracing::error!(device = index, cause = %err, "cannot open a render device; trying again");
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        };
        self.health.use_device(index, gpu.loss_handle());
        self.worlds.gpu = gpu;
        self.worlds.made.clear();
        self.worlds.failed.clear();
        self.users.clear();
        self.device_metrics.gpu_target_bytes.set(0);
        tracing::info!(device = index, took = ?self.clock.since(started), "a new render device is up");
        self.device_metrics.up.set(1);
        self.health.restore(index);
        true
    }

    fn deliver(&self, user: &UserFrames, outcome: RenderOutcome) {
        match user.outcomes.try_send(outcome) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.metrics.dropped(DropReason::Backlog),
            // The session has ended; its Leave job follows.
            Err(TrySendError::Closed(_)) => {}
        }
    }

    /// Renders one frame. Sets `could_coarsen` where its colour statistics could have been
    /// coarser than they were, within its scene's `under_load` limit.
    fn process(
        &mut self,
        frames: &UserFrames,
        frame: PendingFrame,
        camera: &[u8],
        (taken_at, decode): (Instant, Duration),
    ) -> RenderOutcome {
        let user = frames.id;
        let PendingFrame {
            header,
            payload: _,
            received_at,
            color_transfer,
            keyer,
            learn_cloth: _,
            cloth_spread: _,
            render_size,
        } = frame;
        // Drawn at its render size: the camera's pixels were scaled to it, and its pose's
        // intrinsics scale with them. The rendered frame says that size.
        let header = if render_size == (header.width, header.height) {
            header
        } else {
            CameraFrameHeader {
                width: render_size.0,
                height: render_size.1,
                pose: scaled_pose(&header.pose, (header.width, header.height), render_size),
                ..header
            }
        };
        let sequence = header.sequence;
        let failed = |code, message: String| RenderOutcome::Failed {
            sequence,
            code,
            message,
        };
        // Queue time is everything before the upload that was not the decode: waiting for the
        // decode thread, and for the render thread to take the decoded frame.
        let mut stages = StageTimes {
            queue: self.clock.since(received_at).saturating_sub(decode),
            decode,
            ..StageTimes::default()
        };

        let clock = Arc::clone(&self.clock);
        let started = self.started;
        // The frame's one reading of the time: the live light's blend, the fire and the
        // people's ages all take it, so a replay that sets it draws the same frame.
        let now = clock.now();
        let world = match self.worlds.get(frames.world, &*clock) {
            Ok(world) => world,
            Err(message) => {
                tracing::warn!(user, world = frames.world, %message, "frame not drawn");
                return failed(ErrorCode::Internal, message);
            }
        };
        let show = world.world.show();
        if show.show == Show::Stopped {
            // Between shows the dome shows the room as it is: the camera frame as it came.
            let mut rgba = frames.take_spare();
            rgba.clear();
            rgba.extend_from_slice(camera);
            return RenderOutcome::Frame(RenderedRgba {
                header,
                rgba,
                stages,
                reference: None,
                stats_stride: 0,
                cloth: None,
                received_at,
                taken_at,
                rendered_at: now,
            });
        }
        let made_by = (world.world.id, world.stage);
        let size = (header.width, header.height);
        // A new lens adds its cube faces to the user's targets.
        let fresh = self.users.get(&user).is_none_or(|state| {
            state.made_by != made_by
                || state
                    .targets
                    .as_ref()
                    .is_none_or(|t| t.size() != size || !t.holds_lens(&header.pose))
        });
        if fresh {
            // Checked before anything is allocated: the user's targets now (freed for these)
            // do not count, everyone else's do.
            let need = world
                .renderer
                .target_bytes_for(&header.pose, size.0, size.1);
            let others = held_bytes(&self.users, Some(user));
            if let Some(message) = budget_refusal(&self.budget, size, need, others) {
                tracing::warn!(
                    user,
                    width = size.0,
                    height = size.1,
                    need,
                    others,
                    "frame size over the GPU memory budget"
                );
                return failed(ErrorCode::FrameTooLarge, message);
            }
        }
        let state = self.users.entry(user).or_insert_with(|| UserGpu {
            targets: None,
            made_by,
            color: Smoothing::default(),
        });
        if state.made_by != made_by {
            // Another stage may take its reference from other phantoms: start afresh.
            state.color = Smoothing::default();
        }
        if state.made_by != made_by || state.targets.as_ref().is_none_or(|t| t.size() != size) {
            state.targets = None;
            state.made_by = made_by;
            match world.renderer.targets(header.width, header.height) {
                Ok(t) => {
                    state.targets = Some(t);
                    self.device_metrics
                        .gpu_target_bytes
                        .set(gauge(held_bytes(&self.users, None)));
                }
                Err(err) => {
                    tracing::error!(user, cause = %err, "cannot allocate frame targets");
                    return failed(
                        ErrorCode::Internal,
                        "cannot allocate GPU memory for this frame size".into(),
                    );
                }
            }
        }
        let Some(state) = self.users.get_mut(&user) else {
            return failed(ErrorCode::Internal, "no frame targets".into());
        };
        let Some(targets) = state.targets.as_mut() else {
            return failed(ErrorCode::Internal, "no frame targets".into());
        };
        let mut rgba = frames.take_spare();
        let time = FrameTime {
            capture_us: header.capture_time_us,
            arrival: received_at,
        };
        // While this thread is behind, the statistics sample more coarsely, within the scene's
        // limit.
        let max_stride = world.world.stage().scene.under_load.max_stride;
        let asked = color_transfer.stride;
        let color_transfer = ColorTransferSettings {
            stride: under_load::stride(asked, self.under_load.level(), max_stride),
            ..color_transfer
        };
        self.could_coarsen = color_transfer.enabled
            && color_transfer.stride < max_stride
            && self.under_load.level() < under_load::MAX_LEVEL;
        let transfer = state.color.request(&color_transfer, time);
        if let Some(live) = &mut world.environment {
            live.update(&mut world.renderer, now);
        }
        if let Some(lights) = world.world.lights.newer_than(&mut world.lights_seen)
            && let Err(err) = world.renderer.set_scene_lights(&lights)
        {
            tracing::error!(cause = %err, "cannot update the scene's lights");
        }
        let vehicle = world.world.vehicle().position.map(f64::from);
        world.renderer.set_vehicle(vehicle);
        let show_time = now.saturating_duration_since(show.since.unwrap_or(started));
        if let Err(err) = world.renderer.advance_fire(show_time.as_secs_f64()) {
            tracing::error!(cause = %err, "cannot move the fire");
        }
        let tracked = world.world.poses();
        let people = world.dome.frame(user, &header.pose, size, &tracked, now);
        let frame = Frame {
            camera_rgba: Some(camera),
            pose: &header.pose,
            keyer: Some(&keyer),
            people: People {
                imposters: &people.imposters,
                captures: &people.captures,
                casters: &people.casters,
                seen_at: Some(now),
            },
            transfer: &transfer,
        };
        let stats_stride;
        let reference = match world.renderer.render_user_frame(targets, &frame, &mut rgba) {
            Ok(report) => {
                state.color.record(report.transfer.as_ref());
                let t = report.timings;
                stages.upload = t.upload;
                stages.render = t.render;
                stages.readback = t.readback;
                stats_stride = if report.transfer.is_some() {
                    transfer.stride
                } else {
                    0
                };
                report
                    .transfer
                    .and_then(|t| t.reference_used(transfer.stride))
            }
            // A lens the renderer does not draw is the client's pose, not the server's fault.
            Err(err @ mrdome_render::RenderError::Lens { .. }) => {
                return failed(ErrorCode::BadPose, err.to_string());
            }
            Err(err) => {
                tracing::error!(user, sequence, cause = %err, "render failed");
                let message = match self.worlds.gpu.lost() {
                    Some(reason) => degraded(&reason),
                    None => "the server failed to render this frame".into(),
                };
                return failed(ErrorCode::Internal, message);
            }
        };
        for (name, took) in [
            ("queue", stages.queue),
            ("decode", stages.decode),
            ("upload", stages.upload),
            ("render", stages.render),
            ("readback", stages.readback),
        ] {
            self.metrics.stage(name, took);
        }
        RenderOutcome::Frame(RenderedRgba {
            header,
            rgba,
            stages,
            reference,
            stats_stride,
            cloth: None,
            received_at,
            taken_at,
            rendered_at: now,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use mrdome_model::chroma_key::{KeyParams, Keyer};
    use mrdome_protocol::{
        CameraFrameHeader, ColorTransferSettings, Intrinsics, KeyColor, PixelFormat, Pose,
    };
    use tokio::sync::mpsc;

    const SIZE: u32 = 8;

    fn jpeg(shade: u8) -> Bytes {
        let rgba = vec![shade; (SIZE * SIZE * 4) as usize];
        let mut out = Vec::new();
        JpegCodec::new()
            .expect("codec")
            .encode_rgba(&rgba, SIZE, SIZE, 90, &mut out)
            .expect("encodes");
        Bytes::from(out)
    }

    fn frame(sequence: u64, payload: Bytes, clock: &ManualClock) -> PendingFrame {
        PendingFrame {
            header: CameraFrameHeader {
                sequence,
                capture_time_us: 0,
                pose: Pose {
                    position: [0.0; 3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    intrinsics: Intrinsics::from_vertical_fov(SIZE, SIZE, 60.0),
                    lens: mrdome_protocol::Lens::Pinhole,
                },
                format: PixelFormat::Jpeg,
                width: SIZE,
                height: SIZE,
                payload_len: payload.len() as u32,
            },
            payload,
            received_at: clock.now(),
            color_transfer: ColorTransferSettings::default(),
            keyer: Keyer::new(KeyColor::new(0, 255, 0), KeyParams::default()).expect("keys"),
            learn_cloth: false,
            cloth_spread: None,
            render_size: (SIZE, SIZE),
        }
    }

    fn user(id: UserId) -> Arc<UserFrames> {
        let (tx, _rx) = mpsc::channel(1);
        UserFrames::new(id, 0, tx)
    }

    /// A running decode thread, what it stages, and where uploaded buffers go back to it.
    type DecodeThread = (
        JoinHandle<()>,
        std_mpsc::Receiver<Staged>,
        std_mpsc::Sender<(UserId, Vec<u8>)>,
    );

    /// The decode thread of a real [`DecodeLoop`] over `queue`.
    fn decode_thread(queue: &Arc<FrameQueue>, clock: Arc<ManualClock>) -> DecodeThread {
        let (staged_tx, staged_rx) = std_mpsc::sync_channel(0);
        let (spare_tx, spare_rx) = std_mpsc::channel();
        let queue = Arc::clone(queue);
        let thread =
            std::thread::spawn(move || DecodeLoop::new(clock, spare_rx).run(&queue, &staged_tx));
        (thread, staged_rx, spare_tx)
    }

    #[test]
    fn the_target_budget_refuses_a_user_over_theirs_and_a_frame_over_everyones() {
        let budget = RenderLimits {
            max_pixels: 1920 * 1080,
            user_target_bytes: 256 << 20,
            target_bytes: 1024 << 20,
        };
        let mib = |m: u64| m << 20;
        assert_eq!(
            budget_refusal(&budget, (1920, 1080), mib(75), mib(900)),
            None
        );
        let user =
            budget_refusal(&budget, (3840, 2160), mib(297), 0).expect("over a user's budget");
        // The largest frame that fits, near enough: 256/297 of 3840x2160.
        assert!(user.contains("297 MiB") && user.contains("7149"), "{user}");
        let everyone = budget_refusal(&budget, (1920, 1080), mib(75), mib(960))
            .expect("over everyone's budget");
        assert!(everyone.contains("960 of 1024 MiB"), "{everyone}");
    }

    #[test]
    fn decode_thread_stages_leaves_first_then_frames_and_failures_in_queue_order() {
        let clock = Arc::new(ManualClock::new());
        let queue = FrameQueue::new();
        let (a, b) = (user(1), user(2));
        queue.submit(&a, frame(1, jpeg(200), &clock));
        queue.submit(&b, frame(1, Bytes::from_static(b"not a jpeg"), &clock));
        queue.leave(3);
        queue.close();
        let (thread, staged, _spare) = decode_thread(&queue, Arc::clone(&clock));

        // A leave goes before any frame.
        assert!(matches!(staged.recv(), Ok(Staged::Leave(3))));
        let Ok(Staged::Frame(first)) = staged.recv() else {
            panic!("user 1's frame comes first, decoded")
        };
        assert_eq!(first.user.id, 1);
        let Camera::Decoded(pixels) = &first.camera else {
            panic!("a JPEG frame is decoded")
        };
        assert_eq!(pixels.len(), (SIZE * SIZE * 4) as usize);
        assert!(
            pixels
                .chunks_exact(4)
                .all(|p| p[0].abs_diff(200) <= 2 && p[3] == 255)
        );
        let Ok(Staged::Failed(second, outcome)) = staged.recv() else {
            panic!("user 2's undecodable frame is staged as a failure, in its turn")
        };
        assert_eq!(second.id, 2);
        assert!(matches!(
            outcome,
            RenderOutcome::Failed {
                sequence: 1,
                code: ErrorCode::UndecodableImage,
                ..
            }
        ));
        // The queue closed and drained: the thread ends and the channel with it.
        assert!(staged.recv().is_err());
        thread.join().expect("the decode thread ends cleanly");
    }

    #[test]
    fn decode_thread_is_one_frame_ahead_and_reuses_uploaded_buffers() {
        let clock = Arc::new(ManualClock::new());
        let queue = FrameQueue::new();
        let a = user(1);
        let (thread, staged, spare) = decode_thread(&queue, Arc::clone(&clock));

        queue.submit(&a, frame(1, jpeg(50), &clock));
        let Ok(Staged::Frame(first)) = staged.recv() else {
            panic!("frame 1 is staged")
        };
        // While frame 1 is "rendered", frame 2 is decoded and waits; frame 3 then stays in the
        // slot, where frame 4 replaces it: the decode thread is one frame ahead, never more.
        queue.submit(&a, frame(2, jpeg(100), &clock));
        while !queue.is_empty() || a.is_waiting() {
            std::thread::yield_now();
        }
        queue.submit(&a, frame(3, jpeg(150), &clock));
        assert!(
            queue.submit(&a, frame(4, jpeg(250), &clock)).is_some(),
            "frame 3 still waits in the slot behind the decoded frame 2"
        );
        let Camera::Decoded(buffer) = first.camera else {
            panic!("decoded")
        };
        let address = buffer.as_ptr();
        spare.send((1, buffer)).expect("the decode thread is alive");

        let Ok(Staged::Frame(second)) = staged.recv() else {
            panic!("frame 2 is staged")
        };
        assert_eq!(second.frame.header.sequence, 2);
        let Ok(Staged::Frame(fourth)) = staged.recv() else {
            panic!("frame 4 is staged")
        };
        assert_eq!(fourth.frame.header.sequence, 4);
        let Camera::Decoded(pixels) = &fourth.camera else {
            panic!("decoded")
        };
        assert_eq!(
            pixels.as_ptr(),
            address,
            "frame 4 is decoded into frame 1's returned buffer"
        );
        queue.close();
        assert!(staged.recv().is_err());
        thread.join().expect("the decode thread ends cleanly");
    }
}
