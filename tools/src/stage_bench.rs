//! `mrdome bench stage`: what an operator's scene switch costs. The bench serves a session of
//! the configuration in process, on the one device and a store in a temporary directory,
//! streams one camera client into it, and switches the session between its first two scenes
//! again and again, as the operator API's `PUT .../scene` does (`World::switch_scene`). It
//! times each switch's answer (the new stage made, the state committed), the round trip of the
//! first frame after it (which waits for the render thread to make the session's renderer for
//! the new stage), and the frames between switches. The renderer is made on the render thread,
//! so what the first frame waits beyond the others is what every session's frames wait then.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use mrdome_model::scene::parse_frame_size;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{CameraFrameHeader, Hello, KeyColor, PixelFormat, Pose};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::FileConfig;
use mrdome_server::metrics::Metrics;
use mrdome_server::state::ServerState;
use mrdome_server::store::Store;
use mrdome_server::world::Scenes;
use serde::Serialize;

use crate::bench::{ms, percentile, print_report};

#[derive(Debug, clap::Args)]
pub struct StageBenchArgs {
    /// The configuration whose session to switch.
    #[arg(long, default_value = "deploy/mrdome.toml")]
    pub config: PathBuf,
    /// The session: it needs at least two scenes (`scene` and `scenes`).
    #[arg(long, default_value = "museum")]
    pub session: String,
    /// Switches to time.
    #[arg(long, default_value_t = 20)]
    pub switches: usize,
    /// Frames timed between two switches.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Camera frame size.
    #[arg(long, default_value = "640x480")]
    pub size: String,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

/// Milliseconds: the median and the largest of some round trips.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Times {
    pub p50_ms: f64,
    pub max_ms: f64,
}

impl Times {
    fn of(mut samples: Vec<Duration>) -> Self {
        samples.sort_unstable();
        Self {
            p50_ms: ms(percentile(&samples, 0.5)),
            max_ms: ms(percentile(&samples, 1.0)),
        }
    }
}

#[derive(Debug, Serialize)]
pub struct StageReport {
    pub session: String,
    pub scenes: [String; 2],
    pub switches: usize,
    pub width: u32,
    pub height: u32,
    /// A switch's answer: the new stage made and the state committed.
    pub switch: Times,
    /// The round trip of the first frame after a switch.
    pub first_frame: Times,
    /// The round trips of the frames between switches.
    pub steady_frame: Times,
}

/// Sends frame `sequence` and waits for its rendered frame: the round trip.
async fn round_trip(
    client: &mut Client,
    sequence: u64,
    pose: Pose,
    (width, height): (u32, u32),
    video: &[u8],
) -> anyhow::Result<Duration> {
    let header = CameraFrameHeader {
        sequence,
        capture_time_us: sequence,
        pose,
        format: PixelFormat::Rgba8,
        width,
        height,
        payload_len: u32::try_from(video.len()).context("frame too large")?,
    };
    let sent = Instant::now();
    client.send_frame(&header, video).await?;
    loop {
        let event = tokio::time::timeout(Duration::from_secs(30), client.next_event())
            .await
            .context("no rendered frame within 30 s")??;
        match event {
            ServerEvent::Frame(frame) if frame.header.sequence == sequence => {
                return Ok(sent.elapsed());
            }
            ServerEvent::Closed { code, reason } => {
                bail!("the server closed the session ({code:?} {reason})")
            }
            _ => {}
        }
    }
}

/// # Errors
/// A configuration that does not load, a session without two scenes, or a server that fails.
pub async fn run(args: &StageBenchArgs) -> anyhow::Result<StageReport> {
    let (width, height) = parse_frame_size(&args.size)?;
    let data = std::env::temp_dir().join(format!("mrdome-bench-stage-{}", std::process::id()));
    let mut file = FileConfig::load(&args.config)?;
    file.listen = "127.0.0.1:0".parse()?;
    file.data.clone_from(&data);
    let config = file.validate()?;
    let scenes = tokio::task::block_in_place(|| Scenes::load(&config))?;
    let Some(choices) = scenes.of(&args.session) else {
        bail!(
            "{} has no session {:?}",
            args.config.display(),
            args.session
        );
    };
    let [first, second] = match &choices[..] {
        [a, b, ..] => [a.clone(), b.clone()],
        _ => bail!(
            "session {:?} has one scene: give it others to switch to (`scenes = [...]`)",
            args.session
        ),
    };
    let store = Arc::new(Store::open(&data)?);
    let state = ServerState::with_store(
        config,
        Metrics::new(),
        Arc::new(SystemClock),
        Some(Arc::clone(&store)),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("ws://{}/ws", listener.local_addr()?);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(mrdome_server::server::run_with_state(
        listener,
        Arc::clone(&state),
        scenes,
        async move {
            let _stopped = stopped.await;
        },
    ));
    state.wait_ready().await;
    let world = state
        .world(&args.session)
        .context("the session has no world")?;
    let hello = Hello::new(&args.session, "stage-bench", KeyColor::new(0, 200, 60));
    let (mut client, _) = Client::connect(&url, hello).await?;
    let video: Vec<u8> = [0u8, 200, 60, 255].repeat((width * height) as usize);
    let pose = first.scene.default_pose(width, height);

    let mut sequence = 0;
    for _ in 0..10 {
        sequence += 1;
        round_trip(&mut client, sequence, pose, (width, height), &video).await?;
    }
    let (mut switches, mut firsts, mut steady) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..args.switches {
        for _ in 0..args.frames {
            sequence += 1;
            steady.push(round_trip(&mut client, sequence, pose, (width, height), &video).await?);
        }
        let to = if i % 2 == 0 { &second } else { &first };
        let started = Instant::now();
        world
            .switch_scene(Some(Arc::clone(&store)), None, SystemClock.now(), &to.name)
            .await
            .with_context(|| format!("switching to {}", to.name))?;
        switches.push(started.elapsed());
        sequence += 1;
        firsts.push(round_trip(&mut client, sequence, pose, (width, height), &video).await?);
    }
    client.close().await.ok();
    stop.send(()).ok();
    server.await??;
    drop(store);
    if let Err(err) = std::fs::remove_dir_all(&data) {
        tracing::warn!(dir = %data.display(), cause = %err, "cannot remove the bench's store");
    }
    Ok(StageReport {
        session: args.session.clone(),
        scenes: [first.name, second.name],
        switches: args.switches,
        width,
        height,
        switch: Times::of(switches),
        first_frame: Times::of(firsts),
        steady_frame: Times::of(steady),
    })
}

/// Runs the bench and prints its report.
///
/// # Errors
/// As [`run`].
pub fn main(args: &StageBenchArgs) -> anyhow::Result<()> {
    if args.switches == 0 {
        bail!("--switches must be at least 1");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(run(args))?;
    print_report(&report, args.json, || {
        let line = |name: &str, t: Times| {
            format!(
                "{name:<22} p50 {:>8.2} ms  max {:>8.2} ms\n",
                t.p50_ms, t.max_ms
            )
        };
        format!(
            "session {} switched {} times between {} and {} ({}x{}):\n{}{}{}",
            report.session,
            report.switches,
            report.scenes[0],
            report.scenes[1],
            report.width,
            report.height,
            line("switch answered", report.switch),
            line("first frame after it", report.first_frame),
            line("frames between", report.steady_frame),
        )
    })
}
