//! `mrdome bench recording`: what `serve --record` costs a loaded server. Rounds alternate a
//! server that does not record and one that records to a temporary directory, each serving the
//! scene in process under the same `mrdome load` (clients, rate and size), so the two are
//! measured side by side on one machine in one run. Each round reports the clients' frame
//! rate and latency percentiles, and the recording's size and write rate.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use mrdome_model::scene::{Scene, parse_frame_size};
use mrdome_server::config::{Config, FileConfig};
use mrdome_server::metrics::Metrics;
use mrdome_server::recording::{RecordSettings, Recorder};
use mrdome_server::state::ServerState;
use serde::Serialize;

use crate::bench::{median, print_report};
use crate::load::run_simple;

#[derive(Debug, clap::Args)]
pub struct RecordingBenchArgs {
    /// The scene served.
    #[arg(long, default_value = "scenes/demo-dome.json")]
    pub scene: std::path::PathBuf,
    /// Camera clients.
    #[arg(long, default_value_t = 4)]
    pub clients: usize,
    /// Frames a second each sends.
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// Camera frame size.
    #[arg(long, default_value = "640x480")]
    pub size: String,
    /// Seconds of load per round.
    #[arg(long, default_value_t = 15.0)]
    pub seconds: f64,
    /// Rounds of each (plain, then recording, alternating).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Every how many sent frames the recording keeps one as an image.
    #[arg(long, default_value_t = 30)]
    pub sample_every: u32,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

/// One round's load, as the clients saw it.
#[derive(Debug, Clone, Serialize)]
pub struct Round {
    pub recording: bool,
    /// Frames received a second, over every client.
    pub fps: f64,
    /// The median over clients of each client's latency percentile, ms.
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub errors: usize,
    /// The recording's bytes, and its write rate over the round.
    pub recorded_mib: f64,
    pub recorded_mib_s: f64,
}

#[derive(Debug, Serialize)]
pub struct RecordingReport {
    pub clients: usize,
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub seconds: f64,
    pub rounds: Vec<Round>,
    /// Medians over the rounds of each kind, and recording / plain.
    pub plain_p50_ms: f64,
    pub recorded_p50_ms: f64,
    pub plain_p99_ms: f64,
    pub recorded_p99_ms: f64,
    pub p50_ratio: f64,
    pub p99_ratio: f64,
    pub fps_ratio: f64,
    pub recorded_mib_s: f64,
}

pub fn main(args: &RecordingBenchArgs) -> anyhow::Result<()> {
    let (width, height) = parse_frame_size(&args.size)?;
    anyhow::ensure!(args.clients >= 1, "--clients must be at least 1");
    anyhow::ensure!(args.rounds >= 1, "--rounds must be at least 1");
    anyhow::ensure!(args.seconds > 0.0, "--seconds must be positive");
    let scene = Arc::new(
        Scene::load(&args.scene)
            .with_context(|| format!("cannot load {}", args.scene.display()))?,
    );
    let runtime = tokio::runtime::Runtime::new()?;
    let mut rounds = Vec::new();
    for round in 0..args.rounds {
        for recording in [false, true] {
            eprintln!(
                "round {}/{}: {}",
                round + 1,
                args.rounds,
                if recording { "recording" } else { "plain" }
            );
            let measured = runtime.block_on(one_round(
                args,
                Arc::clone(&scene),
                (width, height),
                recording,
            ))?;
            rounds.push(measured);
        }
    }
    let median_of = |recording: bool, f: fn(&Round) -> f64| {
        median(
            rounds
                .iter()
                .filter(|r| r.recording == recording)
                .map(f)
                .collect(),
        )
        .unwrap_or(0.0)
    };
    let report = RecordingReport {
        clients: args.clients,
        fps: args.fps,
        width,
        height,
        seconds: args.seconds,
        plain_p50_ms: median_of(false, |r| r.p50_ms),
        recorded_p50_ms: median_of(true, |r| r.p50_ms),
        plain_p99_ms: median_of(false, |r| r.p99_ms),
        recorded_p99_ms: median_of(true, |r| r.p99_ms),
        p50_ratio: median_of(true, |r| r.p50_ms) / median_of(false, |r| r.p50_ms),
        p99_ratio: median_of(true, |r| r.p99_ms) / median_of(false, |r| r.p99_ms),
        fps_ratio: median_of(true, |r| r.fps) / median_of(false, |r| r.fps),
        recorded_mib_s: median_of(true, |r| r.recorded_mib_s),
        rounds,
    };
    print_report(&report, args.json, || {
        let rows: String = report
            .rounds
            .iter()
            .map(|r| {
                format!(
                    "{:<10} {:>7.2} {:>8.1} {:>8.1} {:>6} {:>9.1} {:>8.2}\n",
                    if r.recording { "recording" } else { "plain" },
                    r.fps,
                    r.p50_ms,
                    r.p99_ms,
                    r.errors,
                    r.recorded_mib,
                    r.recorded_mib_s
                )
            })
            .collect();
        format!(
            "{} clients at {} fps, {}x{}, {} s a round\n\
             {:<10} {:>7} {:>8} {:>8} {:>6} {:>9} {:>8}\n\
             {rows}\
             recording / plain, medians over rounds: p50 {:.3}, p99 {:.3}, fps {:.3}; {:.2} MiB/s written\n",
            report.clients,
            report.fps,
            report.width,
            report.height,
            report.seconds,
            "round",
            "fps",
            "p50 ms",
            "p99 ms",
            "errors",
            "MiB",
            "MiB/s",
            report.p50_ratio,
            report.p99_ratio,
            report.fps_ratio,
            report.recorded_mib_s
        )
    })
}

async fn one_round(
    args: &RecordingBenchArgs,
    scene: Arc<Scene>,
    size: (u32, u32),
    recording: bool,
) -> anyhow::Result<Round> {
    let file = FileConfig::default();
    let config: Config = file.clone().validate()?;
    let state = ServerState::new(config, Metrics::new());
    let dir = tempfile::tempdir()?;
    let recorder = if recording {
        let settings = RecordSettings {
            dir: dir.path().to_owned(),
            config: toml::to_string(&file.redacted())?,
            working_dir: std::env::current_dir()?,
            sample_every: args.sample_every,
        };
        let recorder = Recorder::start(settings, Arc::clone(&state.clock), state.started)?;
        if state.record(Arc::clone(&recorder)).is_err() {
            anyhow::bail!("the state already records");
        }
        Some(recorder)
    } else {
        None
    };
    let server = mrdome_server::server::start_state("127.0.0.1:0".parse()?, state, scene).await?;
    let url = format!("ws://{}/ws", server.addr);
    let started = Instant::now();
    let load = run_simple(&url, args.clients, args.seconds, args.fps, size).await;
    let took = started.elapsed().as_secs_f64();
    server.stop().await?;
    let mut bytes = 0u64;
    if let Some(recorder) = recorder {
        let files = tokio::task::spawn_blocking(move || recorder.finish()).await?;
        for file in files {
            bytes += std::fs::metadata(&file)?.len();
        }
    }
    let mib = bytes as f64 / (1024.0 * 1024.0);
    Ok(Round {
        recording,
        fps: load.total.fps,
        p50_ms: median(load.clients.iter().map(|c| c.latency_ms.p50).collect()).unwrap_or(0.0),
        p99_ms: median(load.clients.iter().map(|c| c.latency_ms.p99).collect()).unwrap_or(0.0),
        errors: load.total.errors.len(),
        recorded_mib: mib,
        recorded_mib_s: mib / took,
    })
}
