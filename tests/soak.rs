//! Two minutes of a dome that runs unattended. The `mrdome` command serves as a process of its
//! own, so that its memory is measured apart from the test's, and four users stream camera
//! frames (320x240 JPEG, 12 a second) at it while one of them is replaced by a newcomer every
//! 15 s. After a warm-up the server's resident memory must stay flat, and nothing may go wrong:
//! no error message to anyone, no close but the users' own, every user answered throughout its
//! stay, and no increment of the server's `frame_errors_total` or `connections_refused_total`.
//! It asserts correctness, not speed: its floors are what a starved 2-core lavapipe still gives.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::client::{Client, ClientSender, ServerEvent};
use mrdome_protocol::synthetic::SyntheticCamera;
use mrdome_protocol::{ClientMessage, Hello, KeyColor, PixelFormat, ServerMessage, close};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_tests::{http_get_at, repo_root};

use crate::served::Served;

/// Users in the dome at once.
const USERS: usize = 4;
/// How long the load runs.
const RUN: Duration = Duration::from_secs(120);
/// One user leaves and a new one joins this often; each stays at most `USERS` times as long.
const REPLACE_EVERY: Duration = Duration::from_secs(15);
/// Memory before this is the server settling in: pipelines, the first users' targets, the
/// allocator's arenas, the blocking pool's threads.
const WARM_UP: Duration = Duration::from_secs(30);
/// The length of each of the two windows whose median resident sizes are compared.
const WINDOW: Duration = Duration::from_secs(15);
/// Largest growth of resident memory allowed from the first window after the warm-up to the last.
const MAX_GROWTH: f64 = 0.05;
/// Camera frame size and rate of every user.
const SIZE: (u32, u32) = (320, 240);
const FPS: f64 = 12.0;
/// JPEG quality of the camera frames.
const QUALITY: u8 = 80;
/// Rendered frames a second each user must average over its stay, and the longest it may go
/// without one (its join to its first frame included). Far below what an idle machine gives, so
/// that the other tests of the binary, rendering beside this one, cannot fail it.
const MIN_FPS: f64 = 2.0;
const MAX_GAP: Duration = Duration::from_secs(10);
/// How long a leaving user waits for the server's half of the close.
const CLOSE_WITHIN: Duration = Duration::from_secs(10);

/// When one user is in the dome, from the start of the load.
#[derive(Debug, Clone, Copy)]
struct Stay {
    index: usize,
    join: Duration,
    leave: Duration,
}

/// Every user's stay: `USERS` at the start, then one replaced every `REPLACE_EVERY`, the
/// longest-staying first, until the end of the run, when all leave.
fn stays() -> Vec<Stay> {
    let mut stays: Vec<Stay> = (0..USERS)
        .map(|index| Stay {
            index,
            join: Duration::ZERO,
            leave: RUN,
        })
        .collect();
    let mut at = REPLACE_EVERY;
    while at < RUN {
        let oldest = stays.len() - USERS;
        stays[oldest].leave = at;
        stays.push(Stay {
            index: stays.len(),
            join: at,
            leave: RUN,
        });
        at += REPLACE_EVERY;
    }
    stays
}

/// What one user saw.
#[derive(Debug, Default)]
struct Visit {
    name: String,
    stayed: Duration,
    sent: u64,
    received: u64,
    /// The longest wait for a rendered frame: from the join to the first, between two, and from
    /// the last to the leave.
    longest_gap: Duration,
    errors: Vec<String>,
}

impl Visit {
    fn fps(&self) -> f64 {
        self.received as f64 / self.stayed.as_secs_f64().max(1e-9)
    }
}

/// One user's stay: joins at `stay.join` after `start` with key colour `key`, streams until
/// `stay.leave`, checking each rendered frame against what it sent, then says bye and waits for
/// the server's close.
async fn visit(url: String, stay: Stay, key: KeyColor, start: Instant) -> Visit {
    let mut visit = Visit {
        name: format!("user-{}", stay.index),
        stayed: stay.leave - stay.join,
        ..Visit::default()
    };
    tokio::time::sleep_until((start + stay.join).into()).await;
    let hello = Hello::new("demo", visit.name.clone(), key);
    let client = match Client::connect(&url, hello).await {
        Ok((client, _welcome)) => client,
        Err(err) => {
            visit.errors.push(format!("join: {err}"));
            return visit;
        }
    };
    let (sender, mut receiver) = client.split();
    let leave_at = start + stay.leave;
    let newest_sent = Arc::new(AtomicU64::new(0));
    let streaming = tokio::spawn(stream(
        sender,
        stay.index as u64,
        key,
        leave_at,
        Arc::clone(&newest_sent),
    ));

    let (mut last, mut last_sequence) = (SystemClock.now(), 0);
    let mut open = true;
    while open {
        let event = tokio::select! {
            () = tokio::time::sleep_until(leave_at.into()) => break,
            event = receiver.next_event() => event,
        };
        match event {
            Ok(ServerEvent::Frame(frame)) => {
                let h = &frame.header;
                if h.sequence <= last_sequence || h.sequence > newest_sent.load(Ordering::Acquire) {
                    visit.errors.push(format!(
                        "frame {} after {last_sequence} answers no new frame sent",
                        h.sequence
                    ));
                }
                if (h.width, h.height) != SIZE
                    || h.format != PixelFormat::Jpeg
                    || !frame.payload.starts_with(&[0xFF, 0xD8])
                {
                    visit.errors.push(format!(
                        "frame {} is a {}x{} {:?}, not a {}x{} JPEG",
                        h.sequence, h.width, h.height, h.format, SIZE.0, SIZE.1
                    ));
                }
                last_sequence = h.sequence;
                visit.received += 1;
                visit.longest_gap = visit.longest_gap.max(SystemClock.since(last));
                last = SystemClock.now();
            }
            Ok(ServerEvent::Message(ServerMessage::Error(e))) => {
                visit
                    .errors
                    .push(format!("error {}: {}", e.code.as_str(), e.message))
            }
            Ok(ServerEvent::Message(_)) => {}
            Ok(ServerEvent::Closed { code, reason }) => {
                visit
                    .errors
                    .push(format!("closed by the server ({code:?} {reason})"));
                open = false;
            }
            Err(err) => {
                visit.errors.push(format!("receive: {err}"));
                open = false;
            }
        }
    }
    visit.longest_gap = visit.longest_gap.max(SystemClock.since(last));
    let mut sender = match streaming.await {
        Ok((sent, sender, result)) => {
            visit.sent = sent;
            if let Err(err) = result {
                visit.errors.push(err);
            }
            sender
        }
        Err(err) => {
            visit.errors.push(format!("the sender failed: {err}"));
            return visit;
        }
    };
    if !open {
        return visit;
    }
    // Leaving as PROTOCOL.md says: bye, then the server's close 1000, which the client
    // answers. Answers to the last frames may still arrive before it.
    if let Err(err) = sender.send(&ClientMessage::Bye {}).await {
        visit.errors.push(format!("bye: {err}"));
        return visit;
    }
    let closed = async {
        loop {
            match receiver.next_event().await {
                Ok(ServerEvent::Closed {
                    code: Some(close::NORMAL),
                    ..
                }) => return Ok(()),
                Ok(ServerEvent::Closed { code, reason }) => {
                    return Err(format!("closed after bye with {code:?} {reason}"));
                }
                Ok(ServerEvent::Message(ServerMessage::Error(e))) => {
                    return Err(format!(
                        "error after bye {}: {}",
                        e.code.as_str(),
                        e.message
                    ));
                }
                Ok(_) => {}
                Err(err) => return Err(format!("no close after bye: {err}")),
            }
        }
    };
    match tokio::time::timeout(CLOSE_WITHIN, closed).await {
        Ok(Ok(())) => {}
        Ok(Err(err)) => visit.errors.push(err),
        Err(_) => visit
            .errors
            .push(format!("no close within {CLOSE_WITHIN:?} of bye")),
    }
    visit
}

/// Streams a synthetic camera's frames, drawn and encoded for the moment they are sent, at
/// `FPS` until `leave_at`; `newest_sent` is the sequence of the last one sent. Returns how many
/// it sent, the sender, and why it stopped early, if it did.
async fn stream(
    mut sender: ClientSender,
    seed: u64,
    key: KeyColor,
    leave_at: Instant,
    newest_sent: Arc<AtomicU64>,
) -> (u64, ClientSender, Result<(), String>) {
    let camera = SyntheticCamera::new(seed, SIZE.0, SIZE.1, key);
    let mut codec = match JpegCodec::new() {
        Ok(codec) => codec,
        Err(err) => return (0, sender, Err(format!("no JPEG codec: {err}"))),
    };
    let (mut rgba, mut jpeg) = (Vec::new(), Vec::new());
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / FPS));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let started = SystemClock.now();
    let mut sequence = 0;
    loop {
        tick.tick().await;
        if SystemClock.now() >= leave_at {
            return (sequence, sender, Ok(()));
        }
        let t = SystemClock.since(started).as_secs_f64();
        camera.render_into(t, &mut rgba);
        if let Err(err) = codec.encode_rgba(&rgba, SIZE.0, SIZE.1, QUALITY, &mut jpeg) {
            return (sequence, sender, Err(format!("cannot encode: {err}")));
        }
        sequence += 1;
        let mut header = camera.frame_header(sequence, t);
        header.format = PixelFormat::Jpeg;
        header.payload_len = u32::try_from(jpeg.len()).expect("a 320x240 JPEG fits in u32");
        // Before the send, so that no answer can arrive ahead of it.
        newest_sent.store(sequence, Ordering::Release);
        if let Err(err) = sender.send_frame(&header, &jpeg).await {
            return (sequence - 1, sender, Err(format!("send: {err}")));
        }
    }
}

/// The server's resident memory in KiB (`VmRSS` in `/proc/PID/status`).
fn resident_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_else(|err| panic!("cannot read the server's status: {err}"));
    status
        .lines()
        .find_map(|line| line.strip_prefix("VmRSS:"))
        .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("no VmRSS in the server's status:\n{status}"))
}

/// The sum over every label of counter `name` in the server's `/metrics` text.
fn counter_sum(metrics: &str, name: &str) -> u64 {
    metrics
        .lines()
        .filter(|line| {
            line.strip_prefix(name)
                .is_some_and(|rest| rest.starts_with([' ', '{']))
        })
        .filter_map(|line| line.rsplit(' ').next()?.parse::<f64>().ok())
        .sum::<f64>() as u64
}

async fn metrics(addr: SocketAddr) -> String {
    match http_get_at(addr, "/metrics").await {
        Ok((200, body)) => body,
        other => panic!("/metrics answered {other:?}"),
    }
}

/// The median of `values` (the upper one of an even count).
fn median(mut values: Vec<u64>) -> u64 {
    values.sort_unstable();
    values.get(values.len() / 2).copied().unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_users_with_churn_for_two_minutes_keep_the_servers_memory_flat_and_see_no_error() {
    mrdome_tests::skip_without_gpu!();
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let mut command = Served::command();
    command
        .arg("serve")
        .arg("--listen")
        .arg("127.0.0.1:0")
        .arg("--data")
        .arg(tmp.path().join("data"))
        .arg("--scene")
        .arg(repo_root().join("scenes/demo-dome.json"))
        .current_dir(tmp.path());
    let mut server = Served::spawn(command).await;
    let pid = server.child.id();
    let before = metrics(server.addr).await;

    let start = SystemClock.now();
    let stays = stays();
    let visits: Vec<_> = stays
        .iter()
        .map(|&stay| {
            // Users present at once are at most `USERS + 1` apart (one leaving as the next joins),
            // fewer than the palette's colours, so no two of them ever share a key.
            let key = DEFAULT_PALETTE[stay.index % DEFAULT_PALETTE.len()];
            tokio::spawn(visit(server.url(), stay, key, start))
        })
        .collect();

    // One sample a second, each with its time since the start.
    let mut samples: Vec<(Duration, u64)> = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    while SystemClock.since(start) < RUN {
        tick.tick().await;
        if let Ok(Some(status)) = server.child.try_wait() {
            panic!("the server exited ({status}): {}", server.log());
        }
        samples.push((SystemClock.since(start), resident_kib(pid)));
    }
    let mut reports = Vec::new();
    for task in visits {
        reports.push(task.await.expect("a user's task ends"));
    }
    let after = metrics(server.addr).await;

    // Resident memory moves by a few per cent with each join and leave (targets made and freed,
    // allocator arenas, blocking threads that come and go), so single samples are noise. The
    // median of the first `WINDOW` of samples after the warm-up against the median of the last
    // `WINDOW`: each window holds a replacement, so both see the same churn, and a median ignores
    // the spikes of the moments a user's targets are made. A leak of a user's state or of a
    // frame's buffers grows with each of the run's hundreds of frames and its replacements, and
    // shows as the later median standing above the earlier.
    let in_window = |from: Duration, to: Duration| {
        samples
            .iter()
            .filter(|(at, _)| *at >= from && *at < to)
            .map(|&(_, kib)| kib)
            .collect::<Vec<_>>()
    };
    let settled = median(in_window(WARM_UP, WARM_UP + WINDOW));
    let end = median(in_window(RUN - WINDOW, Duration::MAX));
    let growth = end as f64 / settled.max(1) as f64 - 1.0;
    let peak = samples
        .iter()
        .map(|&(_, kib)| kib)
        .max()
        .unwrap_or_default();

    let mut summary = format!(
        "soak: {USERS} users, {} in all, {:?}: server RSS {settled} KiB after the warm-up, \
         {end} KiB at the end ({:+.2} %), peak {peak} KiB; frames sent {}, rendered {}\n",
        reports.len(),
        RUN,
        growth * 100.0,
        counter_sum(&after, "mrdome_frames_received_total")
            - counter_sum(&before, "mrdome_frames_received_total"),
        counter_sum(&after, "mrdome_frames_sent_total")
            - counter_sum(&before, "mrdome_frames_sent_total"),
    );
    for v in &reports {
        summary += &format!(
            "  {:<8} {:>3.0} s, sent {:>4}, received {:>4} ({:.1} fps), longest wait {:.2} s\n",
            v.name,
            v.stayed.as_secs_f64(),
            v.sent,
            v.received,
            v.fps(),
            v.longest_gap.as_secs_f64()
        );
    }
    // Straight to stderr, past the test harness's capture, so that the log shows it whether the
    // test passes or not.
    std::io::stderr()
        .write_all(summary.as_bytes())
        .expect("writes the summary");

    let errors: Vec<String> = reports
        .iter()
        .flat_map(|v| v.errors.iter().map(move |e| format!("{}: {e}", v.name)))
        .collect();
    assert!(
        errors.is_empty(),
        "{} error(s):\n{}\n{}",
        errors.len(),
        errors.join("\n"),
        server.log()
    );
    for name in [
        "mrdome_frame_errors_total",
        "mrdome_connections_refused_total",
    ] {
        assert_eq!(
            counter_sum(&after, name),
            counter_sum(&before, name),
            "{name} moved:\n{after}"
        );
    }
    for v in &reports {
        assert!(
            v.fps() >= MIN_FPS && v.longest_gap <= MAX_GAP,
            "{} got {} frames in {:?} ({:.1} a second, at least {MIN_FPS}), its longest wait \
             {:?} (at most {MAX_GAP:?})",
            v.name,
            v.received,
            v.stayed,
            v.fps(),
            v.longest_gap,
        );
    }
    assert!(
        growth < MAX_GROWTH,
        "the server's resident memory grew {:.1} % after the warm-up ({settled} KiB at {:?}, \
         {end} KiB at the end; at most {:.0} %); every sample (s, KiB): {samples:?}",
        growth * 100.0,
        WARM_UP,
        MAX_GROWTH * 100.0,
    );
}
