//! `mrdome bench load-generator`: does `mrdome load` get the frame rate a server can give? It
//! starts `mrdome serve` as a child process, then each round runs, back to back and taking
//! turns at going first, an independent client (one JPEG per client, encoded before the
//! rounds, sent at a fixed rate from the camera's moving pose; written here, sharing nothing with
//! `load`) and `mrdome load` itself (`load::run_job`, its frame cycle one frame long so that
//! both send the same bytes), both with the same clients, rate and size. It reports each one's frames answered a second, the CPU time this process spent
//! while it ran (the server is another process, so that is the generator's own), and the
//! ratio of the two frame rates per round and its median.
//!
//! The child inherits this process's environment: set `WGPU_BACKEND=vulkan` (lavapipe where
//! there is no GPU) as for `mrdome serve`. It serves the scene `serve` serves by default, so
//! run it from the repository root.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::Context;
use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::client::{Client, ClientError, ClientReceiver, ClientSender, ServerEvent};
use mrdome_protocol::synthetic::SyntheticCamera;
use mrdome_protocol::{CameraFrameHeader, Hello, PixelFormat, ServerMessage};
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::watch;

use crate::bench::{median, print_report, process_cpu};
use crate::load::{LoadArgs, LoadReport, run_flags};

/// How long the server may take to open its device and load its scene.
const READY_WITHIN: Duration = Duration::from_secs(60);
/// How long the users of one run may take to be gone before the next run joins.
const IDLE_WITHIN: Duration = Duration::from_secs(15);
/// How long one HTTP request to the server may take.
const HTTP_WITHIN: Duration = Duration::from_secs(5);
/// How long the independent client waits, after it stops sending, for the last answers (as
/// `mrdome load` does).
const DRAIN: Duration = Duration::from_millis(1500);
/// Lines of the server's log kept for an error's message.
const LOG_LINES: usize = 40;
/// The share of the independent client's frame rate `mrdome load` should get.
const TARGET_RATIO: f64 = 0.95;

#[derive(Debug, clap::Args)]
pub struct LoadGeneratorBenchArgs {
    /// Camera clients of each generator (at most one per colour of the default palette).
    #[arg(long, default_value_t = 4)]
    pub clients: usize,
    /// Frames a second each client sends.
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// Camera frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = mrdome_model::scene::parse_frame_size)]
    pub size: (u32, u32),
    /// Seconds each generator streams per round.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Rounds; each runs both generators, taking turns at going first.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// JPEG quality of both generators' frames.
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Dome session both generators join.
    #[arg(long, default_value = "demo")]
    pub session: String,
    /// Seconds of the independent client before the rounds, unmeasured, so that neither
    /// generator's first round pays for the server's first frames (0: none).
    #[arg(long, default_value_t = 2.0)]
    pub warmup: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Which client drove the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Generator {
    /// This benchmark's own client: pre-encoded frames at a fixed rate.
    Independent,
    /// `mrdome load`, run in this process.
    Load,
}

impl Generator {
    fn label(self) -> &'static str {
        match self {
            Self::Independent => "independent",
            Self::Load => "mrdome load",
        }
    }
}

/// One generator's run in one round.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    /// The round, from 1.
    pub round: usize,
    pub generator: Generator,
    /// Whether it went first in its round.
    pub first: bool,
    /// Frames answered a second, per client.
    pub clients_fps: Vec<f64>,
    /// The mean of `clients_fps`.
    pub fps_per_client: f64,
    /// The sum of `clients_fps`.
    pub total_fps: f64,
    /// Frames answered, over every client.
    pub received: u64,
    /// Wall time of the run, connects and the last answers included.
    pub wall_s: f64,
    /// This process's CPU time during the run: the generator's.
    pub cpu_s: f64,
    /// `cpu_s` per answered frame, ms (absent when none was answered).
    pub cpu_ms_per_frame: Option<f64>,
    pub errors: Vec<String>,
}

/// One round's comparison.
#[derive(Debug, Clone, Serialize)]
pub struct RoundRatio {
    pub round: usize,
    /// `mrdome load`'s total fps over the independent client's (absent when the independent
    /// client got no frames).
    pub load_over_independent: Option<f64>,
}

/// The whole benchmark.
#[derive(Debug, Serialize)]
pub struct LoadGeneratorReport {
    /// The server's render adapter, as `/readyz` names it.
    pub adapter: String,
    /// `std::thread::available_parallelism` of this machine.
    pub cores: usize,
    pub clients: usize,
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub seconds: f64,
    pub runs: Vec<Run>,
    pub ratios: Vec<RoundRatio>,
    /// The median over rounds of `load_over_independent`.
    pub median_ratio: Option<f64>,
    pub target_ratio: f64,
    /// Whether the median ratio is at least the target.
    pub meets_target: Option<bool>,
}

pub fn main(args: &LoadGeneratorBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=DEFAULT_PALETTE.len()).contains(&args.clients),
        "--clients must be 1 to {} (one key colour of the default palette each)",
        DEFAULT_PALETTE.len()
    );
    anyhow::ensure!(args.rounds >= 1, "--rounds must be at least 1");
    anyhow::ensure!(
        args.seconds > 0.0 && args.seconds.is_finite(),
        "--seconds must be positive"
    );
    anyhow::ensure!(
        args.fps > 0.0 && args.fps <= 240.0,
        "--fps must be in (0, 240]"
    );
    anyhow::ensure!(
        args.warmup >= 0.0 && args.warmup.is_finite(),
        "--warmup must be zero or more"
    );
    let frames = prepare_frames(args)?;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    // Killed when dropped, on every way out of this function.
    let mut server = ServerProcess::start()?;
    let report = runtime.block_on(measure(args, &mut server, &frames, cores))?;
    drop(server);
    print_report(&report, args.json, || table(&report))?;
    let errors: Vec<String> = report
        .runs
        .iter()
        .flat_map(|r| {
            r.errors
                .iter()
                .map(move |e| format!("round {} {}: {e}", r.round, r.generator.label()))
        })
        .collect();
    if let Some(first) = errors.first() {
        anyhow::bail!("{} error(s) during the runs; first: {first}", errors.len());
    }
    Ok(())
}

/// Waits for the server, warms it up, then runs the rounds.
async fn measure(
    args: &LoadGeneratorBenchArgs,
    server: &mut ServerProcess,
    frames: &[Arc<PreparedFrame>],
    cores: usize,
) -> anyhow::Result<LoadGeneratorReport> {
    let adapter = server.wait_ready(READY_WITHIN).await?;
    let url = format!("ws://{}/ws", server.addr);
    eprintln!("server ready at {url}: {adapter}; {cores} cores here");
    if args.warmup > 0.0 {
        let warm = independent_run(&url, args, frames, args.warmup).await;
        if let Some(err) = warm.iter().flat_map(|c| &c.errors).next() {
            anyhow::bail!("the warm-up failed: {err}");
        }
        server.wait_idle(IDLE_WITHIN).await?;
    }
    let mut runs = Vec::new();
    let mut ratios = Vec::new();
    for round in 1..=args.rounds {
        let mut pair = Vec::new();
        for (i, generator) in order_of_round(round).into_iter().enumerate() {
            let run = timed_run(&url, args, frames, round, generator, i == 0).await?;
            server.wait_idle(IDLE_WITHIN).await?;
            pair.push(run);
        }
        let fps_of = |g: Generator| {
            pair.iter()
                .find(|r| r.generator == g)
                .map_or(0.0, |r| r.total_fps)
        };
        let (independent, load) = (fps_of(Generator::Independent), fps_of(Generator::Load));
        let ratio = ratio(load, independent);
        let cpu_of = |g: Generator| {
            pair.iter()
                .find(|r| r.generator == g)
                .map_or(0.0, |r| r.cpu_s)
        };
        eprintln!(
            "round {round}/{}: independent {independent:.2} fps ({:.2} s CPU), mrdome load \
             {load:.2} fps ({:.2} s CPU), load/independent {}",
            args.rounds,
            cpu_of(Generator::Independent),
            cpu_of(Generator::Load),
            ratio.map_or("-".to_owned(), |r| format!("{r:.3}")),
        );
        ratios.push(RoundRatio {
            round,
            load_over_independent: ratio,
        });
        runs.extend(pair);
    }
    let median_ratio = median(
        ratios
            .iter()
            .filter_map(|r| r.load_over_independent)
            .collect(),
    );
    Ok(LoadGeneratorReport {
        adapter,
        cores,
        clients: args.clients,
        fps: args.fps,
        width: args.size.0,
        height: args.size.1,
        seconds: args.seconds,
        runs,
        ratios,
        median_ratio,
        target_ratio: TARGET_RATIO,
        meets_target: median_ratio.map(|r| r >= TARGET_RATIO),
    })
}

/// Runs `generator` once, with this process's CPU time and the wall time around it.
async fn timed_run(
    url: &str,
    args: &LoadGeneratorBenchArgs,
    frames: &[Arc<PreparedFrame>],
    round: usize,
    generator: Generator,
    first: bool,
) -> anyhow::Result<Run> {
    let cpu_before = process_cpu()?;
    let started = Instant::now();
    let (clients_fps, received, errors): (Vec<f64>, u64, Vec<String>) = match generator {
        Generator::Independent => {
            let clients = independent_run(url, args, frames, args.seconds).await;
            let fps = clients
                .iter()
                .map(|c| c.received as f64 / args.seconds)
                .collect();
            let received = clients.iter().map(|c| c.received).sum();
            let errors = clients
                .into_iter()
                .flat_map(|c| {
                    let name = c.name;
                    c.errors.into_iter().map(move |e| format!("{name}: {e}"))
                })
                .collect();
            (fps, received, errors)
        }
        Generator::Load => {
            let report = load_run(url, args).await;
            let fps = report.clients.iter().map(|c| c.fps).collect();
            (fps, report.total.received, report.total.errors)
        }
    };
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = process_cpu()?.saturating_sub(cpu_before).as_secs_f64();
    let total_fps = clients_fps.iter().sum();
    Ok(Run {
        round,
        generator,
        first,
        fps_per_client: mean(&clients_fps),
        total_fps,
        clients_fps,
        received,
        wall_s,
        cpu_s,
        cpu_ms_per_frame: per_frame_ms(cpu_s, received),
        errors,
    })
}

/// Which generator goes first in `round` (from 1): the independent client in odd rounds.
fn order_of_round(round: usize) -> [Generator; 2] {
    if round % 2 == 1 {
        [Generator::Independent, Generator::Load]
    } else {
        [Generator::Load, Generator::Independent]
    }
}

/// `load / independent`, where the independent client got any frames.
fn ratio(load: f64, independent: f64) -> Option<f64> {
    (independent > 0.0).then(|| load / independent)
}

/// CPU milliseconds per answered frame, where any was answered.
fn per_frame_ms(cpu_s: f64, frames: u64) -> Option<f64> {
    (frames > 0).then(|| cpu_s * 1e3 / frames as f64)
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

fn table(report: &LoadGeneratorReport) -> String {
    let fmt_opt =
        |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
    let rows: String = report
        .runs
        .iter()
        .map(|r| {
            format!(
                "{:<5} {:<12} {:>10.2} {:>9.2} {:>8} {:>7.2} {:>12} {:>6}\n",
                r.round,
                r.generator.label(),
                r.fps_per_client,
                r.total_fps,
                r.received,
                r.cpu_s,
                fmt_opt(r.cpu_ms_per_frame, 2),
                r.errors.len()
            )
        })
        .collect();
    let ratios = report
        .ratios
        .iter()
        .map(|r| fmt_opt(r.load_over_independent, 3))
        .collect::<Vec<_>>()
        .join(" ");
    let verdict = match report.meets_target {
        Some(true) => "met",
        Some(false) => "not met",
        None => "unknown",
    };
    format!(
        "mrdome load against an independent client: {} clients at {} fps, {}x{}, {} s a run\n\
         machine: {}; {} cores\n\
         {:<5} {:<12} {:>10} {:>9} {:>8} {:>7} {:>12} {:>6}\n\
         {rows}\
         load/independent total fps per round: {ratios}; median {} (target {}: {verdict})\n",
        report.clients,
        report.fps,
        report.width,
        report.height,
        report.seconds,
        report.adapter,
        report.cores,
        "round",
        "generator",
        "fps/client",
        "total fps",
        "frames",
        "CPU s",
        "CPU ms/frame",
        "errors",
        fmt_opt(report.median_ratio, 3),
        report.target_ratio,
    )
}

/// `mrdome load` with the independent client's frames: a cycle of one per camera (the
/// picture at t = 0 of the same seed, key colour and quality), so that the two generators send
/// the same bytes and the ratio measures the generators, not the frames.
async fn load_run(url: &str, args: &LoadGeneratorBenchArgs) -> LoadReport {
    run_flags(&LoadArgs {
        url: Some(url.to_owned()),
        clients: args.clients,
        seconds: args.seconds,
        fps: args.fps,
        size: args.size,
        quality: args.quality,
        session: args.session.clone(),
        cycle: 1,
        ..LoadArgs::default()
    })
    .await
}

/// One client's camera frame, encoded once.
#[derive(Debug)]
struct PreparedFrame {
    jpeg: Vec<u8>,
    /// Its poses: the camera's orbit, as `mrdome load`'s clients move, so that the server
    /// draws the same views for both generators.
    camera: SyntheticCamera,
    width: u32,
    height: u32,
}

/// Draws and encodes each client's one frame, in its own key colour, before any round.
fn prepare_frames(args: &LoadGeneratorBenchArgs) -> anyhow::Result<Vec<Arc<PreparedFrame>>> {
    let (width, height) = args.size;
    let mut codec = JpegCodec::new().context("cannot start the JPEG encoder")?;
    let mut rgba = Vec::new();
    (0..args.clients)
        .map(|i| {
            let camera = SyntheticCamera::new(1 + i as u64, width, height, DEFAULT_PALETTE[i]);
            camera.render_into(0.0, &mut rgba);
            let mut jpeg = Vec::new();
            codec
                .encode_rgba(&rgba, width, height, args.quality, &mut jpeg)
                .with_context(|| format!("cannot encode client {i}'s frame"))?;
            Ok(Arc::new(PreparedFrame {
                jpeg,
                camera,
                width,
                height,
            }))
        })
        .collect()
}

/// What one independent client saw.
#[derive(Debug, Default)]
struct ClientOutcome {
    name: String,
    sent: u64,
    received: u64,
    errors: Vec<String>,
}

/// The independent clients, one task each, streaming for `seconds`.
async fn independent_run(
    url: &str,
    args: &LoadGeneratorBenchArgs,
    frames: &[Arc<PreparedFrame>],
    seconds: f64,
) -> Vec<ClientOutcome> {
    let period = Duration::from_secs_f64(1.0 / args.fps);
    let window = Duration::from_secs_f64(seconds);
    let tasks: Vec<_> = frames
        .iter()
        .enumerate()
        .map(|(i, frame)| {
            let name = format!("independent-{i}");
            let hello = Hello::new(args.session.clone(), name.clone(), DEFAULT_PALETTE[i]);
            let (url, frame) = (url.to_owned(), Arc::clone(frame));
            let task = tokio::spawn(async move {
                independent_client(&url, hello, frame, period, window).await
            });
            (name, task)
        })
        .collect();
    let mut outcomes = Vec::new();
    for (name, task) in tasks {
        let mut outcome = task.await.unwrap_or_else(|err| ClientOutcome {
            errors: vec![format!("client task failed: {err}")],
            ..ClientOutcome::default()
        });
        outcome.name = name;
        outcomes.push(outcome);
    }
    outcomes
}

/// Joins, sends `frame` every `period` for `window`, and counts the rendered frames that come
/// back (until the last frame sent is answered, or [`DRAIN`] after sending stopped).
async fn independent_client(
    url: &str,
    hello: Hello,
    frame: Arc<PreparedFrame>,
    period: Duration,
    window: Duration,
) -> ClientOutcome {
    let mut outcome = ClientOutcome::default();
    let client = match Client::connect(url, hello).await {
        Ok((client, _welcome)) => client,
        Err(err) => {
            outcome.errors.push(format!("connect: {err}"));
            return outcome;
        }
    };
    let (sender, receiver) = client.split();
    let joined = Instant::now();
    let end = joined + window;
    let (done_tx, done_rx) = watch::channel(None);
    let send_task = tokio::spawn(send_frames(sender, frame, period, joined, end, done_tx));
    receive_frames(receiver, end, done_rx, &mut outcome).await;
    match send_task.await {
        Ok((sender, sent, result)) => {
            outcome.sent = sent;
            match result {
                Ok(()) => {
                    if let Err(err) = sender.close().await {
                        tracing::debug!(cause = %err, "close after the run");
                    }
                }
                Err(err) => outcome.errors.push(format!("send: {err}")),
            }
        }
        Err(err) => outcome.errors.push(format!("sender task failed: {err}")),
    }
    outcome
}

/// Sends the one frame on each tick until `end`; says the last sequence sent on `done`.
async fn send_frames(
    mut sender: ClientSender,
    frame: Arc<PreparedFrame>,
    period: Duration,
    joined: Instant,
    end: Instant,
    done: watch::Sender<Option<u64>>,
) -> (ClientSender, u64, Result<(), ClientError>) {
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let payload_len = u32::try_from(frame.jpeg.len()).unwrap_or(u32::MAX);
    let mut sent = 0u64;
    let mut result = Ok(());
    loop {
        if tick.tick().await.into_std() >= end {
            break;
        }
        let header = CameraFrameHeader {
            sequence: sent + 1,
            capture_time_us: u64::try_from(joined.elapsed().as_micros()).unwrap_or(u64::MAX),
            pose: frame.camera.pose(joined.elapsed().as_secs_f64()),
            format: PixelFormat::Jpeg,
            width: frame.width,
            height: frame.height,
            payload_len,
        };
        if let Err(err) = sender.send_frame(&header, &frame.jpeg).await {
            result = Err(err);
            break;
        }
        sent += 1;
    }
    done.send_replace(Some(sent));
    (sender, sent, result)
}

/// Counts rendered frames until the last one sent is answered, or [`DRAIN`] after `end`.
async fn receive_frames(
    mut receiver: ClientReceiver,
    end: Instant,
    mut done: watch::Receiver<Option<u64>>,
    outcome: &mut ClientOutcome,
) {
    let deadline = tokio::time::Instant::from_std(end + DRAIN);
    let mut last_sent: Option<u64> = None;
    let mut watching = true;
    let mut newest = 0u64;
    loop {
        if last_sent.is_some_and(|last| newest >= last) {
            break;
        }
        tokio::select! {
            () = tokio::time::sleep_until(deadline) => break,
            changed = done.changed(), if watching => match changed {
                Ok(()) => last_sent = *done.borrow_and_update(),
                // The sender is gone without a word: wait out the drain.
                Err(_) => watching = false,
            },
            event = receiver.next_event() => match event {
                Ok(ServerEvent::Frame(frame)) => {
                    outcome.received += 1;
                    newest = newest.max(frame.header.sequence);
                }
                Ok(ServerEvent::Message(ServerMessage::Error(e))) => outcome
                    .errors
                    .push(format!("server error {}: {}", e.code.as_str(), e.message)),
                Ok(ServerEvent::Message(_)) => {}
                Ok(ServerEvent::Closed { code, reason }) => {
                    outcome
                        .errors
                        .push(format!("the server closed the session ({code:?} {reason})"));
                    break;
                }
                Err(err) => {
                    outcome.errors.push(format!("receive: {err}"));
                    break;
                }
            },
        }
        if last_sent.is_some() {
            watching = false;
        }
    }
}

/// `mrdome serve` as a child process on a free port of 127.0.0.1, with a data directory of
/// its own; killed (and its directory removed) when dropped.
#[derive(Debug)]
struct ServerProcess {
    child: Child,
    addr: SocketAddr,
    log: Arc<Mutex<VecDeque<String>>>,
    /// Dropped after the child is killed (fields drop after `Drop::drop`).
    _data: tempfile::TempDir,
}

impl ServerProcess {
    fn start() -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find this program to run `serve`")?;
        let addr = free_port().context("cannot find a free port on 127.0.0.1")?;
        let data = tempfile::tempdir().context("cannot make the server's data directory")?;
        let mut child = Command::new(&exe)
            .arg("serve")
            .arg("--listen")
            .arg(addr.to_string())
            .arg("--data")
            .arg(data.path())
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot run {} serve", exe.display()))?;
        let log = Arc::new(Mutex::new(VecDeque::new()));
        if let Some(stderr) = child.stderr.take() {
            let lines = Arc::clone(&log);
            // Reads the log to its end, so the server never blocks on a full pipe.
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    let mut lines = lines.lock().unwrap_or_else(PoisonError::into_inner);
                    if lines.len() == LOG_LINES {
                        lines.pop_front();
                    }
                    lines.push_back(line);
                }
            });
        }
        Ok(Self {
            child,
            addr,
            log,
            _data: data,
        })
    }

    /// Waits until `/readyz` answers 200; returns the adapter it names.
    async fn wait_ready(&mut self, within: Duration) -> anyhow::Result<String> {
        let deadline = Instant::now() + within;
        loop {
            let last = match http_get(self.addr, "/readyz").await {
                Ok((200, body)) => return Ok(readyz_adapter(&body)),
                Ok((status, body)) => format!("{status} {}", body.trim()),
                Err(err) => format!("{err:#}"),
            };
            if let Some(status) = self
                .child
                .try_wait()
                .context("cannot ask after the server process")?
            {
                anyhow::bail!(
                    "the server exited ({status}) before it was ready; its last lines:\n{}",
                    self.log_tail()
                );
            }
            if Instant::now() >= deadline {
                anyhow::bail!(
                    "the server at {} was not ready within {} s (last /readyz: {last}); its \
                     last lines:\n{}",
                    self.addr,
                    within.as_secs(),
                    self.log_tail()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Waits until the server has no user connected, so that the next run's key colours are
    /// free.
    async fn wait_idle(&mut self, within: Duration) -> anyhow::Result<()> {
        let deadline = Instant::now() + within;
        loop {
            let (status, body) = http_get(self.addr, "/metrics").await?;
            anyhow::ensure!(status == 200, "/metrics answered {status}");
            let users = gauge(&body, "mrdome_users_connected")
                .context("/metrics has no mrdome_users_connected")?;
            if users == 0.0 {
                return Ok(());
            }
            if let Some(status) = self
                .child
                .try_wait()
                .context("cannot ask after the server process")?
            {
                anyhow::bail!(
                    "the server exited ({status}); its last lines:\n{}",
                    self.log_tail()
                );
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "{users} user(s) still connected {} s after a run",
                within.as_secs()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn log_tail(&self) -> String {
        let lines = self.log.lock().unwrap_or_else(PoisonError::into_inner);
        lines.iter().cloned().collect::<Vec<_>>().join("\n")
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None))
            && let Err(err) = self.child.kill()
        {
            eprintln!("cannot kill the server (pid {}): {err}", self.child.id());
        }
        if let Err(err) = self.child.wait() {
            eprintln!("cannot reap the server (pid {}): {err}", self.child.id());
        }
    }
}

/// A port of 127.0.0.1 nothing listens on now.
fn free_port() -> std::io::Result<SocketAddr> {
    std::net::TcpListener::bind(("127.0.0.1", 0))?.local_addr()
}

/// One HTTP/1.1 GET: the status and the body.
async fn http_get(addr: SocketAddr, path: &str) -> anyhow::Result<(u16, String)> {
    let request = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        let mut response = String::new();
        stream.read_to_string(&mut response).await?;
        Ok::<_, std::io::Error>(response)
    };
    let response = tokio::time::timeout(HTTP_WITHIN, request)
        .await
        .with_context(|| format!("GET {path} took over {} s", HTTP_WITHIN.as_secs()))?
        .with_context(|| format!("GET http://{addr}{path}"))?;
    parse_response(&response).with_context(|| format!("GET {path}: no status line"))
}

/// The status and body of an HTTP response (not chunked).
fn parse_response(response: &str) -> Option<(u16, String)> {
    let status = response.split_whitespace().nth(1)?.parse().ok()?;
    let body = response
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    Some((status, body))
}

/// The adapter in `/readyz`'s `ready: ADAPTER (BACKEND, TYPE)` answer.
fn readyz_adapter(body: &str) -> String {
    let body = body.trim();
    body.strip_prefix("ready:")
        .unwrap_or(body)
        .trim()
        .to_owned()
}

/// The value of an unlabelled metric in Prometheus text.
fn gauge(metrics: &str, name: &str) -> Option<f64> {
    metrics.lines().find_map(|line| {
        let (key, value) = line.split_once(' ')?;
        (key == name).then(|| value.trim().parse().ok()).flatten()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_and_cost_need_frames() {
        assert_eq!(ratio(57.0, 60.0), Some(0.95));
        assert_eq!(ratio(57.0, 0.0), None);
        assert_eq!(per_frame_ms(1.5, 300), Some(5.0));
        assert_eq!(per_frame_ms(1.5, 0), None);
        assert_eq!(mean(&[]), 0.0);
        assert_eq!(mean(&[14.0, 16.0]), 15.0);
    }

    #[test]
    fn rounds_take_turns_at_going_first() {
        assert_eq!(order_of_round(1)[0], Generator::Independent);
        assert_eq!(order_of_round(2)[0], Generator::Load);
        assert_eq!(order_of_round(3)[0], Generator::Independent);
    }

    #[test]
    fn server_answers_are_read() {
        let response = "HTTP/1.1 200 OK\r\ncontent-length: 40\r\n\r\nready: llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu)\n";
        let (status, body) = parse_response(response).unwrap_or_default();
        assert_eq!(status, 200);
        assert_eq!(
            readyz_adapter(&body),
            "llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu)"
        );
        assert_eq!(parse_response("garbage"), None);
        let metrics = "# HELP mrdome_users_connected Users\n# TYPE mrdome_users_connected gauge\n\
                       mrdome_users_connected_total 9\nmrdome_users_connected 3\n";
        assert_eq!(gauge(metrics, "mrdome_users_connected"), Some(3.0));
        assert_eq!(gauge(metrics, "mrdome_missing"), None);
    }
}
