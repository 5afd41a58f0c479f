//! `mrdome bench recovery`: what a lost render device costs the users. The bench serves the
//! demo scene in process, streams `--users` camera clients into it at `--fps`, and takes the
//! device away `--losses` times, as a driver reset would (`DeviceHealth::lose_device`). For
//! each loss it times how long until the render thread has a new device up, and until every
//! user has had a frame rendered on it.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::Context;
use mrdome_model::scene::{Scene, parse_frame_size};
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{CameraFrameHeader, Hello, Intrinsics, OutputFormat, PixelFormat};
use mrdome_protocol::{Pose, ServerMessage};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::Config;
use serde::Serialize;

use crate::bench::{ms, percentile, print_report};

#[derive(Debug, clap::Args)]
pub struct RecoveryBenchArgs {
    /// The scene served.
    #[arg(long, default_value = "scenes/demo-dome.json")]
    pub scene: std::path::PathBuf,
    /// Camera clients streaming while the device is lost.
    #[arg(long, default_value_t = 4)]
    pub users: usize,
    /// Frames a second each sends.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Camera frame size.
    #[arg(long, default_value = "320x240")]
    pub size: String,
    /// Device losses to time.
    #[arg(long, default_value_t = 5)]
    pub losses: usize,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
pub struct RecoveryReport {
    pub users: usize,
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub losses: usize,
    /// From the loss to a new device up, ms: median and largest.
    pub device_up_p50_ms: f64,
    pub device_up_max_ms: f64,
    /// From the loss to every user's first frame on the new device, ms.
    pub all_users_p50_ms: f64,
    pub all_users_max_ms: f64,
    /// Recoverable `internal` errors saying `degraded` the users got, in all: each user's
    /// notice of each loss, and the frames that failed while the device was down.
    pub notices: usize,
}

/// What one user has received: when each frame came, and how many loss notices.
#[derive(Debug, Default)]
struct Received {
    frames: Vec<Instant>,
    notices: usize,
}

pub fn main(args: &RecoveryBenchArgs) -> anyhow::Result<()> {
    let (width, height) = parse_frame_size(&args.size)?;
    anyhow::ensure!(args.users >= 1, "--users must be at least 1");
    anyhow::ensure!(
        args.fps > 0.0 && args.fps <= 120.0,
        "--fps must be in (0, 120]"
    );
    anyhow::ensure!(args.losses >= 1, "--losses must be at least 1");
    let scene = Scene::load(&args.scene)
        .with_context(|| format!("cannot load {}", args.scene.display()))?;
    let runtime = tokio::runtime::Runtime::new()?;
    let report = runtime.block_on(run(args, Arc::new(scene), (width, height)))?;
    print_report(&report, args.json, || {
        format!(
            "device lost {} times under {} users at {} fps, {}x{}:\n\
             a new device up       p50 {:>8.1} ms  max {:>8.1} ms\n\
             every user's frames   p50 {:>8.1} ms  max {:>8.1} ms\n\
             degraded messages     {} (a notice per user and loss, and frames refused while down)\n",
            report.losses,
            report.users,
            report.fps,
            report.width,
            report.height,
            report.device_up_p50_ms,
            report.device_up_max_ms,
            report.all_users_p50_ms,
            report.all_users_max_ms,
            report.notices,
        )
    })
}

async fn run(
    args: &RecoveryBenchArgs,
    scene: Arc<Scene>,
    (width, height): (u32, u32),
) -> anyhow::Result<RecoveryReport> {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    let server = mrdome_server::server::start(addr, Config::default(), scene).await?;
    let pose = Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(width, height, 60.0),
    )
    .context("the bench's camera pose")?;
    let palette = mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
    let mut users = Vec::new();
    let mut tasks = Vec::new();
    for i in 0..args.users {
        let hello = Hello::new("demo", format!("user-{i}"), palette[i % palette.len()])
            .with_output(OutputFormat::default());
        let (client, _) = Client::connect(&server.ws_url(), hello).await?;
        let (mut tx, mut rx) = client.split();
        let received = Arc::new(Mutex::new(Received::default()));
        let log = Arc::clone(&received);
        tasks.push(tokio::spawn(async move {
            while let Ok(event) = rx.next_event().await {
                let mut log = log.lock().unwrap_or_else(PoisonError::into_inner);
                match event {
                    ServerEvent::Frame(_) => log.frames.push(SystemClock.now()),
                    ServerEvent::Message(ServerMessage::Error(e))
                        if e.message.starts_with("degraded") =>
                    {
                        log.notices += 1;
                    }
                    _ => {}
                }
            }
        }));
        let jpeg = grey_jpeg(width, height)?;
        let period = Duration::from_secs_f64(1.0 / args.fps);
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            for sequence in 1.. {
                tick.tick().await;
                let header = CameraFrameHeader {
                    sequence,
                    capture_time_us: sequence * 1000,
                    pose,
                    format: PixelFormat::Jpeg,
                    width,
                    height,
                    payload_len: u32::try_from(jpeg.len()).unwrap_or(u32::MAX),
                };
                if tx.send_frame(&header, &jpeg).await.is_err() {
                    return;
                }
            }
        }));
        users.push(received);
    }
    let everyone_after = |at: Instant| {
        users.iter().all(|u| {
            let log = u.lock().unwrap_or_else(PoisonError::into_inner);
            log.frames.last().is_some_and(|t| *t > at)
        })
    };
    let health = server.state.device_health.clone();
    let metrics = &server.state.metrics;
    let mut up = Vec::new();
    let mut all = Vec::new();
    let streaming = SystemClock.now();
    wait_until(
        "frames",
        || everyone_after(streaming),
        Duration::from_secs(60),
    )
    .await?;
    for n in 1..=args.losses {
        let lost_at = SystemClock.now();
        anyhow::ensure!(health.lose_device(), "no device to lose");
        let done = || metrics.device_losses() >= n as u64 && health.lost().is_none();
        let up_at = wait_until("a new device", done, Duration::from_secs(60)).await?;
        let all_at =
            wait_until("frames", || everyone_after(up_at), Duration::from_secs(60)).await?;
        up.push(up_at.saturating_duration_since(lost_at));
        all.push(all_at.saturating_duration_since(lost_at));
        // Steady streaming again before the next loss.
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    for task in tasks {
        task.abort();
    }
    let notices = users
        .iter()
        .map(|u| u.lock().unwrap_or_else(PoisonError::into_inner).notices)
        .sum();
    server.stop().await?;
    up.sort_unstable();
    all.sort_unstable();
    Ok(RecoveryReport {
        users: args.users,
        fps: args.fps,
        width,
        height,
        losses: args.losses,
        device_up_p50_ms: ms(percentile(&up, 0.5)),
        device_up_max_ms: ms(percentile(&up, 1.0)),
        all_users_p50_ms: ms(percentile(&all, 0.5)),
        all_users_max_ms: ms(percentile(&all, 1.0)),
        notices,
    })
}

/// Waits until `done`, polling; the moment it was, or an error naming `what` after `within`.
async fn wait_until(
    what: &str,
    done: impl Fn() -> bool,
    within: Duration,
) -> anyhow::Result<Instant> {
    let deadline = SystemClock.now() + within;
    while !done() {
        anyhow::ensure!(SystemClock.now() < deadline, "no {what} within {within:?}");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    Ok(SystemClock.now())
}

/// A mid-grey camera frame as JPEG.
fn grey_jpeg(width: u32, height: u32) -> anyhow::Result<Vec<u8>> {
    let rgba = vec![128u8; (width * height * 4) as usize];
    let mut codec = mrdome_model::codec::JpegCodec::new()?;
    let mut jpeg = Vec::new();
    codec.encode_rgba(&rgba, width, height, 80, &mut jpeg)?;
    Ok(jpeg)
}
