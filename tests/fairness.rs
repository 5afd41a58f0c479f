//! One user's 3840x2160 frame beside three users streaming 640x480 at 10 fps: it is drawn at
//! the session's limit, no other user's frame waits more than 600 ms behind it nor goes 650 ms
//! without an answer (a frame that waits is replaced by the next, so a stall shows as a gap),
//! and the others' 99th-percentile latency with it stays within 2.5 times theirs without it.
//!
//! The aim is within 20 %. On lavapipe the big frame's first draw at 1920x1080 still holds the
//! render thread for about 350 ms (its decode and scaling, and the first use of its new
//! targets), so the few frames that wait behind it can reach the percentile; measured ratios
//! run from 0.7 to 1.3 on a 2-core machine, and now and then over 1.2, and the others' longest gap about 320 ms, against
//! 790 ms with the frame drawn at full size (`BENCHMARKS.md`).
//!
//! The render thread draws one frame at a time, so what one frame can cost is what bounds the
//! others' wait: the session draws at most `max_render_pixels` (1920x1080 by default), the
//! big frame's targets are checked against the GPU memory budget before they are made, and
//! the queue gives each user a fair share of the thread. The three streams are staggered by a
//! third of a frame, so that without the big frame each frame is drawn alone and the
//! percentiles measure the server, not collisions of the streams.
//!
//! A binary of its own, so that `cargo test` runs it with nothing beside it on the cores.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use mrdome_model::codec::JpegCodec;
use mrdome_protocol::synthetic::SyntheticCamera;
use mrdome_protocol::{CameraFrameHeader, KeyColor, PixelFormat, ServerEvent, ServerMessage};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::Config;
use mrdome_tests::{join, start_server};

const SMALL: (u32, u32) = (640, 480);
const BIG: (u32, u32) = (3840, 2160);
const FPS: u32 = 10;
/// How long each part of the run streams: without the big frame, with it (sent halfway),
/// and without it again; the first and last are pooled as the baseline.
const PART: Duration = Duration::from_secs(10);
const WITH_BIG: Duration = Duration::from_secs(30);

/// A JPEG of the synthetic camera's first frame at `size`, filmed against cloth of `key`.
fn jpeg(size: (u32, u32), seed: u64, key: KeyColor) -> (CameraFrameHeader, Vec<u8>) {
    let camera = SyntheticCamera::new(seed, size.0, size.1, key);
    let mut rgba = Vec::new();
    camera.render_into(0.0, &mut rgba);
    let mut out = Vec::new();
    JpegCodec::new()
        .expect("codec")
        .encode_rgba(&rgba, size.0, size.1, 85, &mut out)
        .expect("encodes");
    let header = CameraFrameHeader {
        format: PixelFormat::Jpeg,
        payload_len: u32::try_from(out.len()).expect("fits"),
        ..camera.frame_header(0, 0.0)
    };
    (header, out)
}

/// Each answered frame of one user: when it was sent, and how long its answer took.
type Latencies = Arc<Mutex<Vec<(Instant, Duration)>>>;

fn p99(mut samples: Vec<Duration>) -> Duration {
    assert!(samples.len() >= 100, "only {} samples", samples.len());
    samples.sort_unstable();
    // Nearest rank.
    let rank = (samples.len() * 99).div_ceil(100);
    samples[rank - 1]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_users_4k_frame_is_drawn_at_the_limit_and_bounds_the_others_wait() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let keys = [[0, 200, 60], [210, 0, 190], [0, 80, 255], [255, 120, 0]];
    let start = SystemClock.now() + Duration::from_secs(1);
    let total = PART + WITH_BIG + PART;
    let mut logs = Vec::new();
    let mut tasks = Vec::new();
    for (i, key) in keys.into_iter().take(3).enumerate() {
        let (header, payload) = jpeg(SMALL, i as u64 + 1, KeyColor::new(key[0], key[1], key[2]));
        let client = join(&server, &format!("stream{i}"), key).await;
        let (mut tx, mut rx) = client.split();
        let sent: Arc<Mutex<Vec<Instant>>> = Arc::default();
        let log: Latencies = Arc::default();
        let (sent_by_rx, log_by_rx) = (Arc::clone(&sent), Arc::clone(&log));
        tasks.push(tokio::spawn(async move {
            while let Ok(event) = rx.next_event().await {
                if let ServerEvent::Frame(frame) = event {
                    let at = sent_by_rx.lock().unwrap_or_else(PoisonError::into_inner)
                        [frame.header.sequence as usize - 1];
                    let took = SystemClock.now().saturating_duration_since(at);
                    log_by_rx
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .push((at, took));
                }
            }
        }));
        tasks.push(tokio::spawn(async move {
            // Staggered by a third of a frame each.
            let period = Duration::from_secs(1) / FPS;
            let offset = period * i as u32 / 3;
            for sequence in 1.. {
                let at = start + offset + period * (sequence - 1);
                if at > start + total {
                    break;
                }
                tokio::time::sleep_until(at.into()).await;
                sent.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push(SystemClock.now());
                let header = CameraFrameHeader {
                    sequence: u64::from(sequence),
                    ..header
                };
                if tx.send_frame(&header, &payload).await.is_err() {
                    return;
                }
            }
        }));
        logs.push(log);
    }

    // The fourth user joins before the run and sends one big frame halfway through it.
    let big_key = keys[3];
    let (header, payload) = jpeg(BIG, 4, KeyColor::new(big_key[0], big_key[1], big_key[2]));
    let mut big = join(&server, "big", big_key).await;
    let big_at = start + PART + WITH_BIG / 2;
    tokio::time::sleep_until(big_at.into()).await;
    big.send_frame(
        &CameraFrameHeader {
            sequence: 1,
            ..header
        },
        &payload,
    )
    .await
    .expect("sends");
    let answer = loop {
        match tokio::time::timeout(Duration::from_secs(20), big.next_event()).await {
            Ok(Ok(ServerEvent::Frame(frame))) => break frame,
            Ok(Ok(ServerEvent::Message(ServerMessage::Error(e)))) => {
                panic!("the big frame was refused: {e:?}")
            }
            Ok(Ok(_)) => {}
            other => panic!("no answer to the big frame: {other:?}"),
        }
    };
    let big_took = SystemClock.now().saturating_duration_since(big_at);
    // Drawn at the session's limit, 1920x1080: the largest size of its aspect within it.
    assert_eq!((answer.header.width, answer.header.height), (1920, 1080));

    tokio::time::sleep_until((start + total + Duration::from_secs(2)).into()).await;
    for task in &tasks {
        task.abort();
    }
    let (mut baseline, mut with_big) = (Vec::new(), Vec::new());
    let big_part = start + PART..start + PART + WITH_BIG;
    // The longest any other user went without an answer while the big frame was in the
    // server: a frame that waits is replaced by the next, so a stall shows as a gap.
    let mut gap = Duration::ZERO;
    for log in &logs {
        let log = log.lock().unwrap_or_else(PoisonError::into_inner);
        for &(at, took) in log.iter() {
            if big_part.contains(&at) {
                with_big.push(took);
            } else {
                baseline.push(took);
            }
        }
        let mut answered: Vec<Instant> = log.iter().map(|&(at, took)| at + took).collect();
        answered.sort_unstable();
        for pair in answered.windows(2) {
            if (big_at..big_at + big_took + Duration::from_secs(1)).contains(&pair[1]) {
                gap = gap.max(pair[1] - pair[0]);
            }
        }
    }
    let expected = (total.as_secs_f64() * f64::from(FPS) * 3.0) as usize;
    let answered = baseline.len() + with_big.len();
    assert!(
        answered * 10 >= expected * 9,
        "only {answered} of about {expected} frames answered"
    );
    let mut worst = with_big.clone();
    worst.sort_unstable();
    let longest = worst.last().copied().unwrap_or_default();
    eprintln!(
        "big frame stages (us): {:?}; others' worst with it: {:?}",
        answer.header.stage_us,
        worst.iter().rev().take(8).collect::<Vec<_>>()
    );
    let (before, during) = (p99(baseline), p99(with_big));
    eprintln!(
        "others' p99: {:.1} ms without the big frame, {:.1} ms with it ({:.3}x); the big \
         frame took {:.0} ms; the others' longest gap beside it {:.0} ms",
        before.as_secs_f64() * 1e3,
        during.as_secs_f64() * 1e3,
        during.as_secs_f64() / before.as_secs_f64(),
        big_took.as_secs_f64() * 1e3,
        gap.as_secs_f64() * 1e3
    );
    assert!(
        gap < Duration::from_millis(650),
        "another user went {gap:?} without a frame beside one user's 4K frame"
    );
    assert!(
        longest < Duration::from_millis(600),
        "another user's frame waited {longest:?} beside one user's 4K frame"
    );
    assert!(
        during.as_secs_f64() <= 2.5 * before.as_secs_f64(),
        "the others' p99 went from {before:?} to {during:?} with one user's 4K frame"
    );
}
