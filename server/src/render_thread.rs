//! The render thread: the one owner of the wgpu device, outside the async runtime.
//!
//! It drains the [`FrameQueue`] in order of arrival. For each frame it decodes the camera image,
//! makes sure that user's GPU targets match the frame size (built once per user and size),
//! submits the scene from the frame's pose and the composite (`Renderer::submit`), then reads the
//! frame back (`Renderer::finish`) and hands the RGBA result to the user's session through a
//! bounded channel it never waits on. At most one frame is in flight while the next job's frame
//! is decoded; when that is another user's, it is uploaded and submitted too before the frame
//! in flight is waited for, and a user's own next frame waits for their previous one, so each
//! user's frames are read back and handed back in order. Encoding
//! happens in the session, on the blocking pool, so the next frame's decode and render overlap
//! the previous encode.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::mpsc as std_mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use crate::clock::Clock;

use mrdome_protocol::{CameraFrameHeader, ErrorCode, PixelFormat};
use tokio::sync::mpsc::error::TrySendError;

use crate::frame_slot::{
    FrameQueue, Job, PendingFrame, RenderOutcome, RenderedRgba, StageTimes, UserFrames, UserId,
};
use crate::metrics::{DropReason, Metrics};
use crate::people::Dome;
use mrdome_model::codec::JpegCodec;
use mrdome_model::color_transfer::smoothing::{FrameTime, Smoothing};
use mrdome_model::lights::SceneLights;
use mrdome_model::scene::Scene;
use mrdome_model::sh::ShCoefficients;
use mrdome_model::sh::live::{EnvironmentFeed, LiveLight};
use mrdome_render::{Frame, FrameTargets, Gpu, People, Renderer, Submitted};

/// What the device turned out to be, for logs and `/readyz`.
#[derive(Debug, Clone)]
pub struct DeviceSummary {
    pub adapter: String,
    pub backend: String,
    pub device_type: String,
}

/// Every tracked user's id and latest pose (from their frames and pose messages), asked once
/// per frame for the imposters of the other people in the dome.
pub type TrackedPoses = Arc<dyn Fn() -> Vec<(UserId, mrdome_protocol::Pose)> + Send + Sync>;

/// Handle to the running render thread.
#[derive(Debug)]
pub struct RenderService {
    queue: Arc<FrameQueue>,
    thread: Option<JoinHandle<()>>,
}

impl RenderService {
    /// Starts the render thread and waits until its device and pipelines are up. The thread
    /// reads the time from `clock`.
    ///
    /// # Errors
    /// When no adapter is found or the scene cannot be uploaded.
    pub fn start(
        scene: Arc<Scene>,
        metrics: Metrics,
        tracked: TrackedPoses,
        environment: Arc<EnvironmentFeed>,
        lights: Arc<SceneLights>,
        clock: Arc<dyn Clock>,
    ) -> anyhow::Result<(Self, DeviceSummary)> {
        let queue = FrameQueue::new();
        let (ready_tx, ready_rx) = std_mpsc::sync_channel(1);
        let thread_queue = Arc::clone(&queue);
        let thread = std::thread::Builder::new()
            .name("mrdome-render".into())
            .spawn(move || {
                let started = Gpu::new_headless()
                    .map_err(anyhow::Error::from)
                    .and_then(|gpu| {
                        let renderer = Renderer::new(&gpu, &scene)?;
                        Ok((gpu, renderer))
                    });
                match started {
                    Ok((gpu, renderer)) => {
                        let info = gpu.adapter_info();
                        let summary = DeviceSummary {
                            adapter: info.name.clone(),
                            backend: format!("{:?}", info.backend),
                            device_type: format!("{:?}", info.device_type),
                        };
                        if ready_tx.send(Ok(summary)).is_ok() {
                            let dome = Dome::new(scene.floor_y);
                            let live = LiveEnvironment::new(&scene, environment);
                            RenderLoop::new(renderer, metrics, dome, tracked, live, lights, clock)
                                .run(&thread_queue);
                        }
                    }
                    Err(err) => {
                        // The receiver reports it; nothing else to do on this thread.
                        if ready_tx.send(Err(err)).is_err() {
                            tracing::error!("render thread failed to start and nobody was waiting");
                        }
                    }
                }
            })?;
        let summary = ready_rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the render thread exited during start-up"))??;
        Ok((
            Self {
                queue,
                thread: Some(thread),
            },
            summary,
        ))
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

/// What the render thread keeps per user: GPU targets for the current frame size and the
/// decoder with its output buffer, all reused from frame to frame, and the user's smoothed
/// colour statistics.
struct UserGpu {
    targets: Option<FrameTargets>,
    jpeg: JpegCodec,
    decoded: Vec<u8>,
    color: Smoothing,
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

struct RenderLoop {
    renderer: Renderer,
    metrics: Metrics,
    users: HashMap<UserId, UserGpu>,
    dome: Dome,
    tracked: TrackedPoses,
    environment: Option<LiveEnvironment>,
    /// The lights users control, and the version last drawn.
    lights: Arc<SceneLights>,
    lights_seen: u64,
    /// Where the frame times, the light's smoothing and the people's ages come from.
    clock: Arc<dyn Clock>,
    /// The fire's clock: its flames are a function of the time since the thread started.
    started: Instant,
}

impl RenderLoop {
    fn new(
        renderer: Renderer,
        metrics: Metrics,
        dome: Dome,
        tracked: TrackedPoses,
        environment: Option<LiveEnvironment>,
        lights: Arc<SceneLights>,
        clock: Arc<dyn Clock>,
    ) -> Self {
        Self {
            renderer,
            metrics,
            users: HashMap::new(),
            dome,
            tracked,
            environment,
            lights,
            lights_seen: 0,
            started: clock.now(),
            clock,
        }
    }

    /// Takes jobs in order, with at most one frame on the GPU while the next is decoded: a
    /// frame is submitted, the next job's frame decoded, and uploaded and submitted too (into
    /// the next staging slot of its user's targets) before the first is waited for and read
    /// back. A user's next frame waits for their previous one to be read back first (its
    /// colour transfer smooths toward that frame's statistics), so each user's frames are
    /// finished and handed back in order. With no job waiting, the frame in flight is finished
    /// at once.
    fn run(mut self, queue: &FrameQueue) {
        let mut in_flight: Option<InFlight> = None;
        loop {
            let job = if in_flight.is_some() {
                match queue.try_next() {
                    Some(job) => job,
                    None => {
                        self.finish_in_flight(&mut in_flight);
                        continue;
                    }
                }
            } else {
                match queue.next() {
                    Some(job) => job,
                    None => break,
                }
            };
            match job {
                Job::Leave(id) => {
                    self.finish_in_flight(&mut in_flight);
                    self.users.remove(&id);
                    self.dome.leave(id);
                }
                Job::Frame(user) => {
                    let Some(frame) = user.take() else { continue };
                    let sequence = frame.header.sequence;
                    // The decode overlaps the GPU work of the frame in flight.
                    let decoded = self.guarded(&user, sequence, |this| this.decode(&user, frame));
                    if in_flight.as_ref().is_some_and(|f| f.user.id == user.id) {
                        self.finish_in_flight(&mut in_flight);
                    }
                    let submitted = decoded.and_then(|decoded| {
                        self.guarded(&user, sequence, |this| this.submit(&user, decoded))
                    });
                    match submitted {
                        Ok(next) => {
                            self.finish_in_flight(&mut in_flight);
                            in_flight = Some(next);
                        }
                        Err(failure) => self.deliver(&user, failure.outcome(sequence)),
                    }
                }
            }
        }
        self.finish_in_flight(&mut in_flight);
    }

    /// Runs one step of a frame's path. A bug in it must not take the device away from every
    /// user: catch it, report it to that user, and forget their GPU state.
    fn guarded<T>(
        &mut self,
        user: &UserFrames,
        sequence: u64,
        step: impl FnOnce(&mut Self) -> Result<T, Failure>,
    ) -> Result<T, Failure> {
        std::panic::catch_unwind(AssertUnwindSafe(|| step(self))).unwrap_or_else(|_| {
            tracing::error!(user = user.id, sequence, "rendering a frame panicked");
            self.users.remove(&user.id);
            Err(Failure {
                code: ErrorCode::Internal,
                message: "the server failed to render this frame".into(),
            })
        })
    }

    /// Waits for the frame in flight, if there is one, and hands it back to its user.
    fn finish_in_flight(&mut self, in_flight: &mut Option<InFlight>) {
        if let Some(frame) = in_flight.take() {
            let user = Arc::clone(&frame.user);
            let sequence = frame.header.sequence;
            let outcome = self
                .guarded(&user, sequence, |this| Ok(this.finish(frame)))
                .unwrap_or_else(|failure| failure.outcome(sequence));
            self.deliver(&user, outcome);
        }
    }

    fn deliver(&self, user: &UserFrames, outcome: RenderOutcome) {
        match user.outcomes.try_send(outcome) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.metrics.dropped(DropReason::Backlog),
            // The session has ended; its Leave job follows.
            Err(TrySendError::Closed(_)) => {}
        }
    }

    /// Takes the user's GPU state (made on their first frame) and decodes the camera image
    /// into its buffer.
    fn decode(&mut self, frames: &UserFrames, frame: PendingFrame) -> Result<Decoded, Failure> {
        let user = frames.id;
        let failed = |code, message: String| Failure { code, message };
        let mut stages = StageTimes {
            queue: self.clock.since(frame.received_at),
            ..StageTimes::default()
        };
        let state = match self.users.entry(user) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => match JpegCodec::new() {
                Ok(jpeg) => e.insert(UserGpu {
                    targets: None,
                    jpeg,
                    decoded: Vec::new(),
                    color: Smoothing::default(),
                }),
                Err(err) => {
                    return Err(failed(
                        ErrorCode::Internal,
                        format!("codec unavailable: {err}"),
                    ));
                }
            },
        };
        let started = self.clock.now();
        let header = &frame.header;
        if header.format == PixelFormat::Jpeg
            && let Err(err) = state.jpeg.decode_rgba(
                &frame.payload,
                header.width,
                header.height,
                &mut state.decoded,
            )
        {
            return Err(failed(ErrorCode::UndecodableImage, err.to_string()));
        }
        stages.decode = self.clock.since(started);
        Ok(Decoded { frame, stages })
    }

    /// Makes sure the user's targets match the frame size (built once per user and size),
    /// updates the scene's light and fire and the frame's people, and submits the frame.
    fn submit(&mut self, frames: &Arc<UserFrames>, decoded: Decoded) -> Result<InFlight, Failure> {
        let user = frames.id;
        let Decoded {
            frame:
                PendingFrame {
                    header,
                    payload,
                    received_at,
                    color_transfer,
                    keyer,
                },
            stages,
        } = decoded;
        let sequence = header.sequence;
        let failed = |code, message: String| Failure { code, message };
        let Some(state) = self.users.get_mut(&user) else {
            return Err(failed(ErrorCode::Internal, "no GPU state".into()));
        };
        let size = (header.width, header.height);
        if state.targets.as_ref().is_none_or(|t| t.size() != size) {
            match self.renderer.targets(header.width, header.height) {
                Ok(t) => state.targets = Some(t),
                Err(err) => {
                    tracing::error!(user, cause = %err, "cannot allocate frame targets");
                    return Err(failed(
                        ErrorCode::Internal,
                        "cannot allocate GPU memory for this frame size".into(),
                    ));
                }
            }
        }
        let Some(targets) = state.targets.as_mut() else {
            return Err(failed(ErrorCode::Internal, "no frame targets".into()));
        };
        let camera: &[u8] = match header.format {
            PixelFormat::Rgba8 => &payload,
            PixelFormat::Jpeg => &state.decoded,
        };
        let time = FrameTime {
            capture_us: header.capture_time_us,
            arrival: received_at,
        };
        let transfer = state.color.request(&color_transfer, time);
        if let Some(live) = &mut self.environment {
            live.update(&mut self.renderer, self.clock.now());
        }
        if let Some(lights) = self.lights.newer_than(&mut self.lights_seen)
            && let Err(err) = self.renderer.set_scene_lights(&lights)
        {
            tracing::error!(cause = %err, "cannot update the scene's lights");
        }
        if let Err(err) = self
            .renderer
            .advance_fire(self.clock.since(self.started).as_secs_f64())
        {
            tracing::error!(cause = %err, "cannot move the fire");
        }
        let tracked = (self.tracked)();
        let now = self.clock.now();
        let people = self.dome.frame(user, &header.pose, size, &tracked, now);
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
        match self.renderer.submit(targets, &frame) {
            Ok(submitted) => Ok(InFlight {
                user: Arc::clone(frames),
                header,
                received_at,
                stages,
                submitted,
            }),
            Err(err) => {
                tracing::error!(user, sequence, cause = %err, "render failed");
                Err(failed(
                    ErrorCode::Internal,
                    "the server failed to render this frame".into(),
                ))
            }
        }
    }

    /// Waits for a submitted frame and reads it back into a buffer the session hands round.
    fn finish(&mut self, frame: InFlight) -> RenderOutcome {
        let InFlight {
            user: frames,
            header,
            received_at,
            mut stages,
            submitted,
        } = frame;
        let user = frames.id;
        let sequence = header.sequence;
        let failed = |message: &str| RenderOutcome::Failed {
            sequence,
            code: ErrorCode::Internal,
            message: message.into(),
        };
        let Some(state) = self.users.get_mut(&user) else {
            return failed("no GPU state");
        };
        let Some(targets) = state.targets.as_mut() else {
            return failed("no frame targets");
        };
        let mut rgba = frames.take_spare();
        match self.renderer.finish(targets, submitted, &mut rgba) {
            Ok(report) => {
                state.color.record(report.transfer.as_ref());
                let t = report.timings;
                stages.upload = t.upload;
                stages.render = t.render;
                stages.readback = t.readback;
            }
            Err(err) => {
                tracing::error!(user, sequence, cause = %err, "render failed");
                return failed("the server failed to render this frame");
            }
        }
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
            received_at,
        })
    }
}

/// Why a frame failed, as its user is told.
struct Failure {
    code: ErrorCode,
    message: String,
}

impl Failure {
    fn outcome(self, sequence: u64) -> RenderOutcome {
        RenderOutcome::Failed {
            sequence,
            code: self.code,
            message: self.message,
        }
    }
}

/// A frame whose camera image is decoded (into its user's buffer, for JPEG), not yet submitted.
struct Decoded {
    frame: PendingFrame,
    stages: StageTimes,
}

/// A frame submitted to the GPU and not yet read back.
struct InFlight {
    user: Arc<UserFrames>,
    header: CameraFrameHeader,
    received_at: Instant,
    /// Queue and decode so far; the rest when it is finished.
    stages: StageTimes,
    submitted: Submitted,
}
