//! The render thread: the one owner of the wgpu device, outside the async runtime.
//!
//! It drains the [`FrameQueue`] in order of arrival. For each frame it decodes the camera image,
//! makes sure that user's GPU targets match the frame size (built once per user and size), renders
//! the scene from the frame's pose, composites, reads back, and hands the RGBA result to the
//! user's session through a bounded channel it never waits on. Encoding happens in the session,
//! on the blocking pool, so the next frame's decode and render overlap the previous encode.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::mpsc as std_mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use crate::clock::Clock;

use mrdome_protocol::{ErrorCode, PixelFormat};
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
use mrdome_render::{Frame, FrameTargets, Gpu, People, Renderer};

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

    fn run(mut self, queue: &FrameQueue) {
        while let Some(job) = queue.next() {
            match job {
                Job::Leave(id) => {
                    self.users.remove(&id);
                    self.dome.leave(id);
                }
                Job::Frame(user) => {
                    let Some(frame) = user.take() else { continue };
                    let sequence = frame.header.sequence;
                    // A bug in one frame's path must not take the device away from every user:
                    // catch it, report it to that user, and forget their GPU state.
                    let outcome =
                        std::panic::catch_unwind(AssertUnwindSafe(|| self.process(&user, frame)))
                            .unwrap_or_else(|_| {
                                tracing::error!(
                                    user = user.id,
                                    sequence,
                                    "rendering a frame panicked"
                                );
                                self.users.remove(&user.id);
                                RenderOutcome::Failed {
                                    sequence,
                                    code: ErrorCode::Internal,
                                    message: "the server failed to render this frame".into(),
                                }
                            });
                    self.deliver(&user, outcome);
                }
            }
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

    fn process(&mut self, frames: &UserFrames, frame: PendingFrame) -> RenderOutcome {
        let user = frames.id;
        let PendingFrame {
            header,
            payload,
            received_at,
            color_transfer,
            keyer,
        } = frame;
        let sequence = header.sequence;
        let failed = |code, message: String| RenderOutcome::Failed {
            sequence,
            code,
            message,
        };
        let mut stages = StageTimes {
            queue: self.clock.since(received_at),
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
                    return failed(ErrorCode::Internal, format!("codec unavailable: {err}"));
                }
            },
        };

        let started = self.clock.now();
        let camera: &[u8] = match header.format {
            PixelFormat::Rgba8 => &payload,
            PixelFormat::Jpeg => {
                if let Err(err) = state.jpeg.decode_rgba(
                    &payload,
                    header.width,
                    header.height,
                    &mut state.decoded,
                ) {
                    return failed(ErrorCode::UndecodableImage, err.to_string());
                }
                &state.decoded
            }
        };
        stages.decode = self.clock.since(started);

        let size = (header.width, header.height);
        if state.targets.as_ref().is_none_or(|t| t.size() != size) {
            match self.renderer.targets(header.width, header.height) {
                Ok(t) => state.targets = Some(t),
                Err(err) => {
                    tracing::error!(user, cause = %err, "cannot allocate frame targets");
                    return failed(
                        ErrorCode::Internal,
                        "cannot allocate GPU memory for this frame size".into(),
                    );
                }
            }
        }
        let Some(targets) = state.targets.as_mut() else {
            return failed(ErrorCode::Internal, "no frame targets".into());
        };
        let mut rgba = frames.take_spare();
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
        match self.renderer.render_user_frame(targets, &frame, &mut rgba) {
            Ok(report) => {
                state.color.record(report.transfer.as_ref());
                let t = report.timings;
                stages.upload = t.upload;
                stages.render = t.render;
                stages.readback = t.readback;
            }
            Err(err) => {
                tracing::error!(user, sequence, cause = %err, "render failed");
                return failed(
                    ErrorCode::Internal,
                    "the server failed to render this frame".into(),
                );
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
