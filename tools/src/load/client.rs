//! One synthetic client: joins, sends its prepared frames ([`Cycle`]) from its path as its
//! [`Behaviour`] says, sends its scripted control messages, and checks every rendered frame it
//! gets back against the frames it sent (sequence and size). Each answer is timed from its
//! frame's sending; a frame never answered is counted lost, and in the coordinated-omission
//! histogram at the time from its sending to the next answer.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use mrdome_model::resample::render_size;
use mrdome_protocol::client::{Client, ClientError, ClientSender, ServerEvent};
use mrdome_protocol::synthetic::{SyntheticCamera, SyntheticPath};
use mrdome_protocol::{
    CameraFrameHeader, Hello, Intrinsics, PixelFormat, Pose, STAGES, ServerMessage, Stage, close,
};
use tokio::sync::Notify;
use tokio::time::Instant;

use super::Progress;
use super::executor::Plan;
use super::frames::Cycle;
use super::record::ClientRecord;
use super::script::{Behaviour, ScriptPath, waypoint_pose};

/// How long answers to the last frames may take once sending stops.
pub(super) const DRAIN: Duration = Duration::from_millis(1500);
/// How long a one-in-flight client waits for an answer before it counts the frame lost and
/// sends the next.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the sending half may take to stop once the connection ends (a server that stopped
/// reading can hold a send).
const SEND_STOP: Duration = Duration::from_secs(5);
/// The stages of the rendered-frame header that are times (the rest describe the reference).
const TIMED_STAGES: usize = 6;

/// What every client of a run shares.
#[derive(Debug)]
pub(super) struct RunContext {
    pub url: String,
    pub token: Option<String>,
    /// The run's start: the origin of every timeline.
    pub start: Instant,
    pub progress: Arc<Progress>,
}

/// The client's state shared by its sending and its receiving half.
#[derive(Debug)]
struct Flight {
    record: ClientRecord,
    /// Frames sent and not yet answered or lost: sequence to when it was due and when it was
    /// sent.
    in_flight: BTreeMap<u64, Sent>,
    /// Sending has stopped (its leave time, its frame count, or an error), or must.
    done_sending: bool,
    /// The last sequence number sent, over all the client's connections.
    sequence: u64,
    /// The highest sequence counted lost while its answer could still come (at a timeout, or
    /// the end of a connection): such an answer is late, not foreign.
    given_up: u64,
}

type Shared = Arc<Mutex<Flight>>;

/// When a frame was due (its tick) and when it went out. Answered latency runs from the
/// sending; the coordinated-omission latency from when it was due, as wrk2 measures, so a
/// generator that falls behind cannot hide the wait either.
#[derive(Debug, Clone, Copy)]
struct Sent {
    due: Instant,
    at: Instant,
}

fn lock(shared: &Shared) -> MutexGuard<'_, Flight> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs `plan` (started at its join time) to its leave time, over as many connections as its
/// behaviour makes.
pub(super) async fn run_client(
    ctx: Arc<RunContext>,
    plan: Plan,
    cycle: Arc<Cycle>,
) -> ClientRecord {
    let mut camera = SyntheticCamera::new(plan.seed, plan.size.0, plan.size.1, plan.key_color);
    if let Some(ScriptPath::Orbit(orbit)) = &plan.path {
        camera = camera.with_path(SyntheticPath::from(*orbit));
    }
    let record = ClientRecord::named(&plan.name);
    let client = Arc::new(ClientParts {
        plan,
        camera,
        cycle,
        joined: Instant::now(),
        shared: Arc::new(Mutex::new(Flight {
            record,
            in_flight: BTreeMap::new(),
            done_sending: false,
            sequence: 0,
            given_up: 0,
        })),
    });
    let leave_at = ctx.start + client.plan.leave;
    loop {
        let until = match client.plan.behaviour {
            Behaviour::Churn { connected_s, .. } => {
                leave_at.min(Instant::now() + Duration::from_secs_f64(connected_s))
            }
            _ => leave_at,
        };
        let from = Instant::now();
        let keep_on = connection(&ctx, &client, until).await;
        lock(&client.shared).record.active_s += until.saturating_duration_since(from).as_secs_f64();
        let Behaviour::Churn { away_s, .. } = client.plan.behaviour else {
            break;
        };
        let back = Instant::now() + Duration::from_secs_f64(away_s);
        if !keep_on || back >= leave_at {
            break;
        }
        tokio::time::sleep_until(back).await;
    }
    let mut flight = lock(&client.shared);
    std::mem::take(&mut flight.record)
}

/// What a client is, shared by its connections and their sending halves.
#[derive(Debug)]
struct ClientParts {
    plan: Plan,
    camera: SyntheticCamera,
    cycle: Arc<Cycle>,
    joined: Instant,
    shared: Shared,
}

/// One connection, from the hello to `until`: returns whether the client may go on (false once
/// its frames are all sent, or after an error).
async fn connection(ctx: &RunContext, client: &Arc<ClientParts>, until: Instant) -> bool {
    let (plan, shared) = (&client.plan, &client.shared);
    let mut hello =
        Hello::new(&plan.session, plan.name.clone(), plan.key_color).with_output(plan.output);
    if let Some(token) = &ctx.token {
        hello = hello.with_token(token.clone());
    }
    let (connected, welcome) = match Client::connect(&ctx.url, hello).await {
        Ok(c) => c,
        Err(err) => {
            ctx.progress.errors.fetch_add(1, Ordering::Relaxed);
            lock(shared).record.errors.push(format!("connect: {err}"));
            return false;
        }
    };
    let first_connection = {
        let mut flight = lock(shared);
        flight.record.user_ids.push(welcome.user_id);
        flight.record.connections += 1;
        flight.done_sending = false;
        flight.record.connections == 1
    };
    // A frame with more pixels than the session draws comes back at its drawn size.
    let max_render_pixels = welcome.limits.max_render_pixels.unwrap_or(u32::MAX);
    let (sender, mut receiver) = connected.split();
    // Read in a task of its own, at most one event ahead (so that a slow reader still reads
    // slowly): a read cut short by the select below would lose its event.
    let (events_tx, mut events) = tokio::sync::mpsc::channel(1);
    let reader = tokio::spawn(async move {
        loop {
            let event = receiver.next_event().await;
            let last = matches!(event, Ok(ServerEvent::Closed { .. }) | Err(_));
            if events_tx.send(event).await.is_err() || last {
                return;
            }
        }
    });
    let answered = Arc::new(Notify::new());
    let sent_all = Arc::new(Notify::new());
    let send_task = tokio::spawn(send_loop(
        sender,
        SendState {
            client: Arc::clone(client),
            answered: Arc::clone(&answered),
            sent_all: Arc::clone(&sent_all),
            progress: Arc::clone(&ctx.progress),
            start: ctx.start,
            until,
            first_connection,
        },
    ));
    let mut read_pause = match plan.behaviour {
        Behaviour::SlowReader { fraction } => {
            Some(Duration::from_secs_f64(1.0 / (plan.fps * fraction)))
        }
        _ => None,
    };
    let mut ended_by_server = false;
    loop {
        let deadline = until + DRAIN;
        let event = tokio::select! {
            () = tokio::time::sleep_until(deadline) => break,
            () = sent_all.notified() => {
                // Sending has stopped: wait only for what is still in flight. Stopped early
                // (the server gone, as from a slow reader it closes), read what is left at
                // once, to find the close and its code behind the frames.
                if Instant::now() < until {
                    read_pause = None;
                }
                if lock(shared).in_flight.is_empty() {
                    break;
                }
                continue;
            }
            event = events.recv() => match event {
                Some(event) => event,
                None => break,
            },
        };
        let now = Instant::now();
        match event {
            Ok(ServerEvent::Frame(frame)) => {
                let h = &frame.header;
                let finished = {
                    let mut flight = lock(shared);
                    match flight.in_flight.remove(&h.sequence) {
                        Some(sent) => {
                            let (w, hgt) = plan.size;
                            let since_start = sent.at.saturating_duration_since(ctx.start);
                            if render_size(w, hgt, max_render_pixels) == (h.width, h.height) {
                                flight
                                    .record
                                    .answered(since_start, now - sent.at, now - sent.due);
                                for (i, us) in h.stage_us.iter().take(TIMED_STAGES).enumerate() {
                                    flight.record.stage(STAGES[i], *us);
                                }
                                if let Some(stride) = h.stage(Stage::StatsStride) {
                                    flight.record.stats_stride(stride);
                                }
                                ctx.progress.received.fetch_add(1, Ordering::Relaxed);
                            } else {
                                flight.record.lost(since_start, now - sent.due);
                                flight.record.errors.push(format!(
                                    "frame {} came back {}x{}, sent {w}x{hgt} (drawn at most {} pixels)",
                                    h.sequence, h.width, h.height, max_render_pixels
                                ));
                            }
                        }
                        // Counted lost already; its answer came late.
                        None if h.sequence <= flight.given_up => {}
                        None => flight.record.errors.push(format!(
                            "frame {} answers nothing this client sent",
                            h.sequence
                        )),
                    }
                    // The server answers a user's frames in order: older ones still waiting
                    // were dropped for a newer one, and waited until now.
                    lose_older(&mut flight, h.sequence, now, ctx.start);
                    flight.in_flight.is_empty() && (flight.done_sending || now >= until)
                };
                answered.notify_one();
                if finished {
                    break;
                }
                // A slow reader reads slowly while the run lasts; after it, what is left is
                // read at once, to find what the server said behind the frames (its close).
                if let Some(pause) = read_pause
                    && now < until
                {
                    tokio::time::sleep(pause).await;
                }
            }
            Ok(ServerEvent::Message(ServerMessage::Error(e))) => {
                ctx.progress.errors.fetch_add(1, Ordering::Relaxed);
                let finished = {
                    let mut flight = lock(shared);
                    if let Some(seq) = e.sequence
                        && let Some(sent) = flight.in_flight.remove(&seq)
                    {
                        flight
                            .record
                            .lost(sent.at.saturating_duration_since(ctx.start), now - sent.due);
                    }
                    flight.record.errors.push(format!(
                        "server error {}: {}",
                        e.code.as_str(),
                        e.message
                    ));
                    flight.in_flight.is_empty() && flight.done_sending
                };
                answered.notify_one();
                if finished {
                    break;
                }
            }
            Ok(ServerEvent::Message(_)) => {}
            Ok(ServerEvent::Closed { code, reason }) => {
                ended_by_server = true;
                let mut flight = lock(shared);
                flight.record.closed = code;
                let slow = matches!(plan.behaviour, Behaviour::SlowReader { .. });
                let expected = slow && code == Some(close::TOO_SLOW);
                if now < until && !expected {
                    flight.record.errors.push(format!(
                        "server closed the session early ({code:?} {reason})"
                    ));
                }
                break;
            }
            Err(err) => {
                ended_by_server = true;
                lock(shared).record.errors.push(format!("receive: {err}"));
                break;
            }
        }
    }
    // Sending stops (it checks under the lock before each frame), then whatever is still
    // unanswered waited until now.
    lock(shared).done_sending = true;
    answered.notify_one();
    let mut keep_on = !ended_by_server;
    match tokio::time::timeout(SEND_STOP, send_task).await {
        Ok(Ok((sender, result))) => match result {
            Ok(more) => {
                keep_on &= more;
                if let Err(err) = sender.close().await {
                    tracing::debug!(cause = %err, "close after load");
                }
            }
            Err(err) => {
                keep_on = false;
                if !ended_by_server {
                    lock(shared).record.errors.push(format!("send: {err}"));
                }
            }
        },
        Ok(Err(err)) => {
            keep_on = false;
            lock(shared)
                .record
                .errors
                .push(format!("sender task failed: {err}"));
        }
        Err(_) => {
            // The abandoned task ends with the connection, which the reader's abort drops.
            keep_on = false;
            lock(shared).record.errors.push(format!(
                "a frame could not be sent in {} s: the server stopped reading",
                SEND_STOP.as_secs()
            ));
        }
    }
    reader.abort();
    let mut flight = lock(shared);
    lose_older(&mut flight, u64::MAX, Instant::now(), ctx.start);
    keep_on
}

/// Counts every frame older than `sequence` still in flight as lost at `now`.
fn lose_older(flight: &mut Flight, sequence: u64, now: Instant, start: Instant) {
    let newer = flight.in_flight.split_off(&sequence);
    let older = std::mem::replace(&mut flight.in_flight, newer);
    for (seq, sent) in older {
        flight.given_up = flight.given_up.max(seq);
        flight
            .record
            .lost(sent.at.saturating_duration_since(start), now - sent.due);
    }
}

/// What the sending half owns.
#[derive(Debug)]
struct SendState {
    client: Arc<ClientParts>,
    answered: Arc<Notify>,
    /// Told when sending stops.
    sent_all: Arc<Notify>,
    progress: Arc<Progress>,
    start: Instant,
    until: Instant,
    first_connection: bool,
}

/// Sends until `until`; returns the sender (to close it) and whether the client has frames
/// left to send (or why sending failed).
async fn send_loop(
    mut sender: ClientSender,
    s: SendState,
) -> (ClientSender, Result<bool, ClientError>) {
    let result = send_frames(&mut sender, &s).await;
    lock(&s.client.shared).done_sending = true;
    s.sent_all.notify_one();
    (sender, result)
}

async fn send_frames(sender: &mut ClientSender, s: &SendState) -> Result<bool, ClientError> {
    let (plan, shared) = (&s.client.plan, &s.client.shared);
    let (w, h) = plan.size;
    let period = Duration::from_secs_f64(1.0 / plan.fps);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut controls = plan.controls.clone();
    controls.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    // A churning client back for another connection does not send again what it sent before
    // (nor what fell due while it was away).
    let resumed_at = if s.first_connection {
        0.0
    } else {
        (Instant::now() - s.client.joined).as_secs_f64()
    };
    let mut controls = controls
        .into_iter()
        .filter(|c| c.at_s >= resumed_at)
        .peekable();
    let mut last_tick: Option<Instant> = None;
    loop {
        if plan.frames.is_some_and(|n| lock(shared).sequence >= n) {
            return Ok(false);
        }
        if plan.behaviour == Behaviour::OneInFlight {
            wait_for_answer(s).await;
        }
        let now = tick.tick().await;
        if now >= s.until {
            return Ok(true);
        }
        // With `Skip`, a tick more than one period after the last means ticks were missed.
        if let Some(last) = last_tick {
            let missed = ((now - last).as_secs_f64() / period.as_secs_f64()).round() as u64;
            lock(shared).record.skipped += missed.saturating_sub(1);
        }
        last_tick = Some(now);
        let t = (now - s.client.joined).as_secs_f64();
        while let Some(c) = controls.next_if(|c| c.at_s <= t) {
            sender.send(&c.message).await?;
        }
        let (sequence, jpeg) = {
            let mut flight = lock(shared);
            if flight.done_sending {
                return Ok(true);
            }
            let jpeg = s.client.cycle.frame(flight.sequence);
            flight.sequence += 1;
            let at = Instant::now();
            let sequence = flight.sequence;
            flight.in_flight.insert(sequence, Sent { due: now, at });
            flight.record.sent += 1;
            flight.record.second(at - s.start).sent += 1;
            (sequence, jpeg)
        };
        let header = CameraFrameHeader {
            sequence,
            capture_time_us: u64::try_from((now - s.client.joined).as_micros()).unwrap_or(u64::MAX),
            pose: pose_at(plan, &s.client.camera, t),
            format: PixelFormat::Jpeg,
            width: w,
            height: h,
            payload_len: u32::try_from(jpeg.len()).unwrap_or(u32::MAX),
        };
        sender.send_frame(&header, jpeg).await?;
        s.progress.sent.fetch_add(1, Ordering::Relaxed);
    }
}

/// Waits until nothing is in flight, or the answer timeout has passed (the frame then counts
/// as lost, and its answer, should it come, as late), or sending must stop. At `until` it
/// leaves the frame in flight: the connection's drain waits for its answer.
async fn wait_for_answer(s: &SendState) {
    let deadline = Instant::now() + ANSWER_TIMEOUT;
    loop {
        let notified = s.answered.notified();
        {
            let mut flight = lock(&s.client.shared);
            let now = Instant::now();
            if flight.in_flight.is_empty() || flight.done_sending || now >= s.until {
                return;
            }
            if now >= deadline {
                lose_older(&mut flight, u64::MAX, now, s.start);
                return;
            }
        }
        tokio::select! {
            () = notified => {}
            () = tokio::time::sleep_until(deadline.min(s.until)) => {}
        }
    }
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
