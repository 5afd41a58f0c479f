//! One synthetic client: joins, streams frames drawn by [`SyntheticCamera`] at its frame rate
//! from its path, sends its scripted control messages, and checks every rendered frame it gets
//! back against the frames it sent (sequence and size), timing each round trip.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use mrdome_model::resample::render_size;
use mrdome_protocol::client::{Client, ClientError, ClientSender, ServerEvent};
use mrdome_protocol::synthetic::{SyntheticCamera, SyntheticPath};
use mrdome_protocol::{
    CameraFrameHeader, Hello, Intrinsics, PixelFormat, Pose, ServerMessage, close,
};

use super::report::{ClientReport, Percentiles};
use super::script::{ScriptPath, waypoint_pose};
use super::{Plan, Progress};
use mrdome_model::codec::JpegCodec;

/// Frames in flight: sequence number to send time and size.
type InFlight = Arc<Mutex<HashMap<u64, (Instant, u32, u32)>>>;

pub(super) async fn run_client(
    url: &str,
    session: &str,
    token: Option<String>,
    plan: Plan,
    start: Instant,
    progress: &Arc<Progress>,
) -> ClientReport {
    let mut report = ClientReport {
        name: plan.name.clone(),
        ..ClientReport::default()
    };
    tokio::time::sleep_until((start + plan.join).into()).await;
    let mut hello = Hello::new(session, plan.name.clone(), plan.key_color).with_output(plan.output);
    if let Some(token) = token {
        hello = hello.with_token(token);
    }
    let (client, welcome) = match Client::connect(url, hello).await {
        Ok(c) => c,
        Err(err) => {
            progress.errors.fetch_add(1, Ordering::Relaxed);
            report.errors.push(format!("connect: {err}"));
            return report;
        }
    };
    report.user_id = Some(welcome.user_id);
    // A frame with more pixels than the session draws comes back at its drawn size.
    let max_render_pixels = welcome.limits.max_render_pixels.unwrap_or(u32::MAX);
    let (sender, mut receiver) = client.split();
    let in_flight: InFlight = Arc::new(Mutex::new(HashMap::new()));
    let joined = Instant::now();
    let leave_at = start + plan.leave;

    let send_task = {
        let in_flight = Arc::clone(&in_flight);
        let (plan, progress) = (plan.clone(), Arc::clone(progress));
        tokio::spawn(send_loop(
            sender, plan, joined, leave_at, in_flight, progress,
        ))
    };

    let mut latencies = Vec::new();
    // Answers to the last frames may still be on the way when sending stops.
    let drain = Duration::from_millis(1500);
    loop {
        let deadline = tokio::time::Instant::from_std(leave_at + drain);
        let event = tokio::select! {
            () = tokio::time::sleep_until(deadline) => break,
            event = receiver.next_event() => event,
        };
        match event {
            Ok(ServerEvent::Frame(frame)) => {
                let h = &frame.header;
                let sent = in_flight
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .remove(&h.sequence);
                match sent {
                    Some((at, w, hgt))
                        if render_size(w, hgt, max_render_pixels) == (h.width, h.height) =>
                    {
                        latencies.push(at.elapsed().as_secs_f64() * 1e3);
                        report.received += 1;
                        progress.received.fetch_add(1, Ordering::Relaxed);
                    }
                    Some((_, w, hgt)) => report.errors.push(format!(
                        "frame {} came back {}x{}, sent {w}x{hgt} (drawn at most {} pixels)",
                        h.sequence, h.width, h.height, max_render_pixels
                    )),
                    None => report.errors.push(format!(
                        "frame {} answers nothing this client sent",
                        h.sequence
                    )),
                }
                if in_flight
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .is_empty()
                    && Instant::now() >= leave_at
                {
                    break;
                }
                if let Some(pause) = plan.read_pause {
                    tokio::time::sleep(pause).await;
                }
            }
            Ok(ServerEvent::Message(ServerMessage::Error(e))) => {
                progress.errors.fetch_add(1, Ordering::Relaxed);
                report
                    .errors
                    .push(format!("server error {}: {}", e.code.as_str(), e.message));
            }
            Ok(ServerEvent::Message(_)) => {}
            Ok(ServerEvent::Closed { code, reason }) => {
                report.closed = code;
                let expected = plan.read_pause.is_some() && code == Some(close::TOO_SLOW);
                if Instant::now() < leave_at && !expected {
                    report.errors.push(format!(
                        "server closed the session early ({code:?} {reason})"
                    ));
                }
                break;
            }
            Err(err) => {
                report.errors.push(format!("receive: {err}"));
                break;
            }
        }
    }
    match send_task.await {
        Ok((stats, sender, result)) => {
            // What was sent counts even when sending stopped early.
            report.sent = stats.sent;
            report.skipped = stats.skipped;
            match result {
                Ok(()) => {
                    if let Err(err) = sender.close().await {
                        tracing::debug!(cause = %err, "close after load");
                    }
                }
                Err(err) => report.errors.push(format!("send: {err}")),
            }
        }
        Err(err) => report.errors.push(format!("sender task failed: {err}")),
    }
    report.dropped = report.sent.saturating_sub(report.received);
    report.seconds = plan.leave.saturating_sub(plan.join).as_secs_f64();
    report.fps = report.received as f64 / report.seconds.max(1e-9);
    report.latency_ms = Percentiles::of(&mut latencies);
    report
}

#[derive(Debug, Default)]
struct SendStats {
    sent: u64,
    skipped: u64,
}

/// Draws and encodes one client's frames; moved onto the blocking pool for each frame and back.
struct Producer {
    camera: SyntheticCamera,
    codec: JpegCodec,
    rgba: Vec<u8>,
    jpeg: Vec<u8>,
    quality: u8,
}

impl Producer {
    /// Draws the frame for time `t` and encodes it, off the runtime's worker threads.
    async fn produce(mut self, t: f64) -> Result<Self, ClientError> {
        let joined = tokio::task::spawn_blocking(move || {
            let (w, h) = (self.camera.width(), self.camera.height());
            self.camera.render_into(t, &mut self.rgba);
            let result = self
                .codec
                .encode_rgba(&self.rgba, w, h, self.quality, &mut self.jpeg);
            result.map(|()| self)
        })
        .await;
        match joined {
            Ok(Ok(p)) => Ok(p),
            Ok(Err(e)) => Err(ClientError::Protocol(format!("cannot encode a frame: {e}"))),
            Err(e) => Err(ClientError::Protocol(format!(
                "frame generator failed: {e}"
            ))),
        }
    }
}

/// Streams frames until `leave_at`; returns what it sent, the sender (to close it), and why it
/// stopped early, if it did.
async fn send_loop(
    mut sender: ClientSender,
    plan: Plan,
    joined: Instant,
    leave_at: Instant,
    in_flight: InFlight,
    progress: Arc<Progress>,
) -> (SendStats, ClientSender, Result<(), ClientError>) {
    let mut stats = SendStats::default();
    let result = send_frames(
        &mut sender,
        &plan,
        joined,
        leave_at,
        &in_flight,
        &progress,
        &mut stats,
    )
    .await;
    (stats, sender, result)
}

async fn send_frames(
    sender: &mut ClientSender,
    plan: &Plan,
    joined: Instant,
    leave_at: Instant,
    in_flight: &InFlight,
    progress: &Progress,
    stats: &mut SendStats,
) -> Result<(), ClientError> {
    let (w, h) = plan.size;
    let codec = JpegCodec::new().map_err(|e| ClientError::Protocol(e.to_string()))?;
    let mut camera = SyntheticCamera::new(plan.seed, w, h, plan.key_color);
    if let Some(ScriptPath::Orbit(orbit)) = &plan.path {
        camera = camera.with_path(SyntheticPath::from(*orbit));
    }
    let mut producer = Producer {
        camera,
        codec,
        rgba: Vec::new(),
        jpeg: Vec::new(),
        quality: plan.quality,
    };
    let period = Duration::from_secs_f64(1.0 / plan.fps);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut controls = plan.controls.clone();
    controls.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut controls = controls.into_iter().peekable();
    let mut sequence = 0u64;
    let mut last_tick: Option<Instant> = None;
    loop {
        let now = tick.tick().await.into_std();
        if now >= leave_at {
            break;
        }
        // With `Skip`, a tick more than one period after the last means frames were skipped.
        if let Some(last) = last_tick {
            let missed = (now.saturating_duration_since(last).as_secs_f64() / period.as_secs_f64())
                .round() as u64;
            stats.skipped += missed.saturating_sub(1);
        }
        last_tick = Some(now);
        let t = joined.elapsed().as_secs_f64();
        while let Some(c) = controls.next_if(|c| c.at_s <= t) {
            sender.send(&c.message).await?;
        }
        let pose = pose_at(plan, &producer.camera, t);
        producer = producer.produce(t).await?;
        sequence += 1;
        let header = CameraFrameHeader {
            sequence,
            capture_time_us: u64::try_from(joined.elapsed().as_micros()).unwrap_or(u64::MAX),
            pose,
            format: PixelFormat::Jpeg,
            width: w,
            height: h,
            payload_len: u32::try_from(producer.jpeg.len()).unwrap_or(u32::MAX),
        };
        in_flight
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(sequence, (Instant::now(), w, h));
        sender.send_frame(&header, &producer.jpeg).await?;
        stats.sent += 1;
        progress.sent.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

/// The client's pose at `t` seconds after it joined.
fn pose_at(plan: &Plan, camera: &SyntheticCamera, t: f64) -> Pose {
    let (w, h) = plan.size;
    let intrinsics = Intrinsics::from_vertical_fov(w, h, 60.0);
    match &plan.path {
        None | Some(ScriptPath::Orbit(_)) => camera.pose(t),
        Some(ScriptPath::Waypoints(points)) => {
            waypoint_pose(points, t, intrinsics).unwrap_or_else(|| camera.pose(t))
        }
    }
}
