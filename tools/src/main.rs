//! The `mrdome` command: `serve`, `replay`, `render`, `load` and `bench`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use mrdome::{bench, load, render_cmd};
use std::sync::Arc;

use mrdome_server::clock::SystemClock;
use mrdome_server::config::FileConfig;
use mrdome_server::metrics::Metrics;
use mrdome_server::recording::{RecordSettings, Recorder};
use mrdome_server::state::ServerState;
use mrdome_server::store::Store;
use mrdome_server::supervisor::{Supervised, Supervisor};
use mrdome_server::world::Scenes;

#[derive(Debug, Parser)]
#[command(
    name = "mrdome",
    version,
    about = "Networked mixed-reality rendering for projection domes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Serve a scene to dome users over WebSocket (`/ws`), with `/healthz`, `/readyz`, `/metrics`.
    Serve(ServeArgs),
    /// Replay a session recorded with `serve --record` through the real session and render
    /// path, and compare every frame with the recorded one.
    Replay(mrdome::replay_cmd::ReplayArgs),
    /// Render one frame of a scene to a PNG, through the same renderer, without a network.
    Render(render_cmd::RenderArgs),
    /// Drive a server with synthetic camera clients and report rates and latencies.
    Load(load::LoadArgs),
    /// Stream an HDR probe to a server as live environment light, turning as it goes.
    Capture(mrdome::capture::CaptureArgs),
    /// A real surface's polygon from an outline traced on a camera frame and its plane:
    /// lifted, cleaned and triangulated, printed as the surface's record (JSON).
    CapturePlane(mrdome::capture_plane::CapturePlaneArgs),
    /// Chroma key one frame to an 8-bit grey matte (255 = real), as the server keys.
    Key(mrdome::key::cli::KeyArgs),
    /// Spherical harmonics of an environment probe: coefficients, irradiance, error.
    Sh(mrdome::sh::cli::ShArgs),
    /// Reinhard colour transfer of a render onto a video frame, offline, GPU or f64 reference.
    ColorTransfer(mrdome::color::tool::ColorTransferArgs),
    /// Fleet size and cost for domes and visitors, from a capacity file: projected, or
    /// simulated beside the projection.
    Fleet(mrdome::fleet::FleetArgs),
    /// Benchmarks: time against error for each knob.
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Per-stage time of the frame pipeline (decode, upload, render, read back, encode).
    Pipeline(bench::PipelineBenchArgs),
    /// Chroma key: matte quality and time per frame, beside FFmpeg's chromakey.
    Key(mrdome::key::bench::KeyBenchArgs),
    /// SH projection, windowing and transfer: time against error.
    Sh(mrdome::sh::bench::ShBenchArgs),
    /// Colour transfer: time and error against the f64 reference per size and stride.
    Color(mrdome::color::bench::ColorBenchArgs),
    /// Shadow maps: time and error against a ray-traced reference per map size and PCF taps.
    Lights(mrdome::lights_bench::LightsBenchArgs),
    /// The dome output: cube faces, warp and JPEG at 1024, 2048 and 4096 square against face
    /// size, each against an f64 ray-cast domemaster.
    Dome(mrdome::dome_cmd::DomeBenchArgs),
    /// A fisheye camera's frame (its cube faces, the warp, the composite) beside a pinhole
    /// frame of the same size, each against the f64 ray cast through its lens.
    Fisheye(mrdome::fisheye_bench::FisheyeBenchArgs),
    /// Operator edits against a running server: acknowledged (durable) round trips.
    Edits(mrdome::edits_bench::EditsBenchArgs),
    /// Scene switches in a session served in process: the answer, and the frames after it.
    Stage(mrdome::stage_bench::StageBenchArgs),
    /// A lost render device under load: until a new one is up, and every user has frames.
    Recovery(mrdome::recovery_bench::RecoveryBenchArgs),
    /// What `serve --record` costs a loaded server: plain and recording rounds side by side.
    Recording(mrdome::recording_bench::RecordingBenchArgs),
    /// `mrdome load` against an independent client of pre-encoded frames, on a server of its
    /// own: the frame rate each gets, and each one's CPU time.
    LoadGenerator(mrdome::loadgen_bench::LoadGeneratorBenchArgs),
    /// Users one render device sustains per shipped scene and frame size, each served in
    /// process: the capacity file `mrdome fleet` reads.
    Capacity(mrdome::capacity_bench::CapacityBenchArgs),
}

#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// Scene file of every session without a scene of its own [default: the config's, else
    /// scenes/demo-dome.json].
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Address to listen on [default: the config's, else 127.0.0.1:8080].
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// TOML configuration file (see deploy/mrdome.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory of the store that keeps each session's shared state (its scene, lights,
    /// phantoms and show) across restarts, made when missing [default: the config's `data`,
    /// else ./mrdome-data].
    #[arg(long)]
    data: Option<PathBuf>,
    /// Record each session to an MCAP file in this directory (made when missing): what its
    /// users sent, when, and what was rendered for them, to replay with `mrdome replay`.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// With --record: keep every Nth frame sent to each user as an image, for comparing a
    /// replay on another adapter (1: every frame).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..))]
    record_sample_every: u32,
    /// What runs the server: `systemd` (a `Type=notify` unit), `agones` (an Agones game
    /// server: needs the `agones` build feature and an `[agones]` table), `none`, or `auto`
    /// (agones where AGONES_SDK_GRPC_PORT is set, systemd where NOTIFY_SOCKET is).
    #[arg(long, default_value_t = Supervisor::Auto)]
    supervisor: Supervisor,
    /// Render devices, one render thread each: `all` (every GPU adapter; lavapipe only where
    /// there is none), N (the first N of those), or adapter indices such as 0,1 (0,0: two
    /// devices on adapter 0) [default: the config's `gpus`, else one on the default adapter].
    #[arg(long, value_name = "all|N|LIST")]
    gpus: Option<mrdome_server::gpus::Gpus>,
}

fn main() -> ExitCode {
    init_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => serve(args),
        Command::Replay(args) => {
            runtime().and_then(|rt| rt.block_on(mrdome::replay_cmd::run(&args)))
        }
        Command::Render(args) => render_cmd::run(&args),
        Command::Load(args) => runtime().and_then(|rt| rt.block_on(load::run(args))),
        Command::Capture(args) => runtime().and_then(|rt| rt.block_on(mrdome::capture::run(&args))),
        Command::CapturePlane(args) => mrdome::capture_plane::run(&args),
        Command::Key(args) => mrdome::key::cli::run(&args),
        Command::Bench {
            which: BenchCommand::Key(args),
        } => mrdome::key::bench::run(&args),
        Command::Sh(args) => mrdome::sh::cli::run(&args),
        Command::ColorTransfer(args) => mrdome::color::tool::run(&args),
        Command::Bench {
            which: BenchCommand::Color(args),
        } => mrdome::color::bench::run(&args),
        Command::Bench {
            which: BenchCommand::Sh(args),
        } => mrdome::sh::bench::run(&args),
        Command::Bench {
            which: BenchCommand::Pipeline(args),
        } => bench::run_pipeline(&args),
        Command::Bench {
            which: BenchCommand::Lights(args),
        } => mrdome::lights_bench::run(&args),
        Command::Bench {
            which: BenchCommand::Dome(args),
        } => mrdome::dome_cmd::run_bench(&args),
        Command::Bench {
            which: BenchCommand::Fisheye(args),
        } => mrdome::fisheye_bench::run(&args),
        Command::Bench {
            which: BenchCommand::Edits(args),
        } => mrdome::edits_bench::main(&args),
        Command::Bench {
            which: BenchCommand::Stage(args),
        } => mrdome::stage_bench::main(&args),
        Command::Bench {
            which: BenchCommand::Recovery(args),
        } => mrdome::recovery_bench::main(&args),
        Command::Bench {
            which: BenchCommand::Recording(args),
        } => mrdome::recording_bench::main(&args),
        Command::Bench {
            which: BenchCommand::LoadGenerator(args),
        } => mrdome::loadgen_bench::main(&args),
        Command::Bench {
            which: BenchCommand::Capacity(args),
        } => mrdome::capacity_bench::main(&args),
        Command::Fleet(args) => mrdome::fleet::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("mrdome: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// The configuration `args` name (the file, then the command line's overrides), validated.
fn serve_config(args: &ServeArgs) -> anyhow::Result<mrdome_server::config::Config> {
    Ok(serve_file_config(args)?.validate()?)
}

/// The configuration `args` name, as the file has it with the command line's overrides.
fn serve_file_config(args: &ServeArgs) -> anyhow::Result<FileConfig> {
    let mut file = match &args.config {
        Some(path) => FileConfig::load(path)?,
        None => FileConfig::default(),
    };
    if let Some(scene) = &args.scene {
        file.scene.clone_from(scene);
    }
    if let Some(listen) = args.listen {
        file.listen = listen;
    }
    if let Some(data) = &args.data {
        file.data.clone_from(data);
    }
    if let Some(gpus) = &args.gpus {
        file.gpus = Some(gpus.clone());
    }
    Ok(file)
}

/// What `serve --record` records with, if asked.
fn record_settings(args: &ServeArgs) -> anyhow::Result<Option<RecordSettings>> {
    let Some(dir) = &args.record else {
        return Ok(None);
    };
    let config = toml::to_string(&serve_file_config(args)?.redacted())
        .context("cannot write the configuration into the recording")?;
    Ok(Some(RecordSettings {
        dir: dir.clone(),
        config,
        working_dir: std::env::current_dir().context("cannot read the working directory")?,
        sample_every: args.record_sample_every,
    }))
}

fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let config = serve_config(&args)?;
    let record = record_settings(&args)?;
    let scenes = Scenes::load(&config)?;
    let store = Store::open(&config.data)?;
    tracing::info!(path = %store.path().display(), "store open");
    let rt = runtime()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .with_context(|| format!("cannot listen on {}", config.listen))?;
        for session in &config.sessions {
            let scene = config.scene_of(session).display();
            tracing::info!(session = %session.name, %scene, "session");
        }
        tracing::info!(addr = %listener.local_addr()?, "serving");
        // Under a `Type=notify` unit: READY, WATCHDOG from the render loop, STATUS, STOPPING.
        // As an Agones game server: Ready, Health from the render loop, its users and
        // sessions, the allocation's sessions, Shutdown once drained.
        let mut supervised = Supervised::start(args.supervisor, &config).await?;
        tracing::info!(supervisor = %supervised.chosen, "supervision");
        let state = ServerState::supervised(
            config,
            Metrics::new(),
            Arc::new(SystemClock),
            Some(Arc::new(store)),
            Arc::clone(&supervised.lifecycle),
        );
        let watching = supervised.watch(&state);
        let recorder = match record {
            Some(settings) => {
                let dir = settings.dir.display().to_string();
                let recorder = Recorder::start(settings, Arc::clone(&state.clock), state.started)
                    .with_context(|| format!("cannot record to {dir}"))?;
                if state.record(Arc::clone(&recorder)).is_err() {
                    anyhow::bail!("the server already records");
                }
                tracing::info!(%dir, "recording every session");
                Some(recorder)
            }
            None => None,
        };
        tokio::spawn(reload_on_hangup(Arc::clone(&state), args));
        let served =
            mrdome_server::server::run_with_state(listener, state, scenes, shutdown_signal()).await;
        // The supervisor hears the server has drained (Agones: Shutdown).
        if let Some(watching) = watching
            && let Err(join) = watching.await
        {
            tracing::error!(cause = %join, "the supervisor's watch failed");
        }
        if let Some(recorder) = recorder {
            let files = tokio::task::spawn_blocking(move || {
                let lost = recorder.lost();
                (recorder.finish(), lost)
            })
            .await?;
            for file in &files.0 {
                tracing::info!(path = %file.display(), lost = files.1, "recording written");
            }
        }
        served
    })
}

/// Reloads the configuration each time the process gets SIGHUP, until it stops.
async fn reload_on_hangup(state: Arc<ServerState>, args: ServeArgs) {
    use tokio::signal::unix::{SignalKind, signal};
    let mut hangups = match signal(SignalKind::hangup()) {
        Ok(hangups) => hangups,
        Err(err) => {
            tracing::error!(cause = %err, "cannot listen for SIGHUP; the configuration cannot be reloaded");
            return;
        }
    };
    let args = Arc::new(args);
    while hangups.recv().await.is_some() {
        tracing::info!("SIGHUP: reloading the configuration");
        let args = Arc::clone(&args);
        let reloaded = mrdome_server::server::reload(&state, move || serve_config(&args)).await;
        match reloaded {
            Ok(r) => tracing::info!(
                added = ?r.added,
                removed = ?r.removed,
                replaced = ?r.replaced,
                kept = ?r.kept,
                "configuration reloaded"
            ),
            Err(err) => {
                tracing::error!(
                    cause = format!("{err:#}"),
                    "the configuration was not reloaded; the sessions are served as they were"
                );
            }
        }
    }
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Resolves on ctrl-c or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(err) = tokio::signal::ctrl_c().await {
            tracing::error!(cause = %err, "cannot listen for ctrl-c");
            std::future::pending::<()>().await;
        }
    };
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(err) => {
                tracing::error!(cause = %err, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        () = ctrl_c => {}
        () = terminate => {}
    }
    tracing::info!("shutdown requested");
}

/// Logs to stderr; `RUST_LOG` overrides. wgpu and naga are noisy at info, so they start at warn.
fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("info,wgpu_hal=warn,wgpu_core=warn,naga=warn")
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}
