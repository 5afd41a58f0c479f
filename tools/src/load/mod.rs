//! `mrdome load`: synthetic camera clients that drive a server and measure it.
//!
//! Each client streams procedurally generated frames (a key-coloured backdrop with a moving
//! person-like shape, seeded per client) from a smoothly moving pose, receives the rendered
//! frames, and checks that each answers a frame it sent. A `--script` file describes clients that
//! join and leave at given times, follow given paths and send control messages, so load tests can
//! be kept in the repository and repeated. The run fails on any protocol error.

//!
//! `script` is the scenario file format, `client` one synthetic client, `report` what the
//! run measured.

mod client;
mod report;
mod script;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use mrdome_protocol::{KeyColor, OutputFormat};

use client::run_client;
pub use report::{ClientReport, LoadReport, Percentiles};
use report::{print_table, total};
pub use script::{Orbit, Script, ScriptClient, ScriptControl, ScriptPath, Waypoint};
use script::{default_key, default_session};

#[derive(Debug, clap::Args)]
pub struct LoadArgs {
    /// WebSocket URL of the server.
    #[arg(long, default_value = "ws://127.0.0.1:8080/ws")]
    pub url: String,
    /// Number of synthetic clients.
    #[arg(long, default_value_t = 1)]
    pub clients: usize,
    /// How long each client streams.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Frames per second each client sends.
    #[arg(long, default_value_t = 15.0)]
    pub fps: f64,
    /// Camera frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = mrdome_model::scene::parse_frame_size)]
    pub size: (u32, u32),
    /// JPEG quality of the frames sent (1-100).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Dome session to join.
    #[arg(long, default_value = "demo")]
    pub session: String,
    /// Join token, where the session needs one.
    #[arg(long)]
    pub token: Option<String>,
    /// Seed of the first client; client i uses seed + i.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run the scenario in this JSON file instead (see deploy/load-script.json).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// How many of the clients (the first ones) read their rendered frames slowly, at
    /// `--slow-read-fraction` of their frame rate, as a client on a poor link would. The server
    /// closes such a client (4412) once it has been behind for its limit; that close is
    /// reported, not counted as an error.
    #[arg(long, default_value_t = 0)]
    pub slow_readers: usize,
    /// The fraction of its frame rate a slow reader reads at.
    #[arg(long, default_value_t = 0.1)]
    pub slow_read_fraction: f64,
}

/// A client's plan, from the flags or from a script.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    name: String,
    /// The session it joins, where not the run's.
    session: Option<String>,
    join: Duration,
    leave: Duration,
    fps: f64,
    size: (u32, u32),
    seed: u64,
    key_color: KeyColor,
    output: OutputFormat,
    quality: u8,
    path: Option<ScriptPath>,
    controls: Vec<ScriptControl>,
    /// A slow reader's pause after each frame it reads.
    read_pause: Option<Duration>,
}

/// Counters shared by the clients for the progress line.
#[derive(Debug, Default)]
pub(crate) struct Progress {
    sent: AtomicU64,
    received: AtomicU64,
    errors: AtomicU64,
}

pub async fn run(args: LoadArgs) -> anyhow::Result<()> {
    let (url, session, token, plans) = plans(&args)?;
    let report = run_plans(&url, &session, token.as_deref(), plans).await;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    let errors = report.total.errors.len();
    anyhow::ensure!(
        errors == 0,
        "{errors} protocol error(s); first: {}",
        report.total.errors[0]
    );
    Ok(())
}

fn plans(args: &LoadArgs) -> anyhow::Result<(String, String, Option<String>, Vec<Plan>)> {
    let Some(path) = &args.script else {
        anyhow::ensure!(args.clients >= 1, "--clients must be at least 1");
        anyhow::ensure!(
            args.fps > 0.0 && args.fps <= 240.0,
            "--fps must be in (0, 240]"
        );
        anyhow::ensure!(
            args.seconds > 0.0 && args.seconds.is_finite(),
            "--seconds must be positive"
        );
        anyhow::ensure!(
            args.slow_readers <= args.clients,
            "--slow-readers must be at most --clients"
        );
        anyhow::ensure!(
            args.slow_read_fraction > 0.0 && args.slow_read_fraction <= 1.0,
            "--slow-read-fraction must be in (0, 1]"
        );
        let slow_pause = Duration::from_secs_f64(1.0 / (args.fps * args.slow_read_fraction));
        let plans = (0..args.clients)
            .map(|i| Plan {
                name: format!("client-{i}"),
                session: None,
                join: Duration::ZERO,
                leave: Duration::from_secs_f64(args.seconds),
                fps: args.fps,
                size: args.size,
                seed: args.seed + i as u64,
                key_color: default_key(i),
                output: OutputFormat::default(),
                quality: args.quality,
                path: None,
                controls: Vec::new(),
                read_pause: (i < args.slow_readers).then_some(slow_pause),
            })
            .collect();
        return Ok((
            args.url.clone(),
            args.session.clone(),
            args.token.clone(),
            plans,
        ));
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read script {}", path.display()))?;
    let script: Script = serde_json::from_str(&text)
        .with_context(|| format!("script {} is not valid", path.display()))?;
    anyhow::ensure!(!script.clients.is_empty(), "the script has no clients");
    let mut plans = Vec::new();
    for (index, c) in script.clients.into_iter().enumerate() {
        anyhow::ensure!(
            c.join_s >= 0.0 && c.leave_s > c.join_s && c.leave_s.is_finite(),
            "client {}: need 0 <= join_s < leave_s",
            c.name
        );
        anyhow::ensure!(
            c.fps > 0.0 && c.fps <= 240.0,
            "client {}: fps must be in (0, 240]",
            c.name
        );
        plans.push(Plan {
            name: c.name,
            session: c.session,
            join: Duration::from_secs_f64(c.join_s),
            leave: Duration::from_secs_f64(c.leave_s),
            fps: c.fps,
            size: c.size,
            seed: c.seed,
            key_color: c.key_color.unwrap_or_else(|| default_key(index)),
            output: c.output,
            quality: args.quality,
            path: c.path,
            controls: c.controls,
            read_pause: None,
        });
    }
    let url = script.url.unwrap_or_else(|| args.url.clone());
    Ok((
        url,
        script.session,
        script.token.or_else(|| args.token.clone()),
        plans,
    ))
}

async fn run_plans(url: &str, session: &str, token: Option<&str>, plans: Vec<Plan>) -> LoadReport {
    let progress = Arc::new(Progress::default());
    let start = Instant::now();
    let end = plans.iter().map(|p| p.leave).max().unwrap_or_default();
    let tasks: Vec<_> = plans
        .into_iter()
        .map(|plan| {
            let session = plan.session.clone().unwrap_or_else(|| session.to_owned());
            let (url, token) = (url.to_owned(), token.map(str::to_owned));
            let progress = Arc::clone(&progress);
            tokio::spawn(
                async move { run_client(&url, &session, token, plan, start, &progress).await },
            )
        })
        .collect();
    let ticker = tokio::spawn(show_progress(Arc::clone(&progress), start, end));
    let mut clients = Vec::new();
    for task in tasks {
        match task.await {
            Ok(report) => clients.push(report),
            Err(err) => clients.push(ClientReport {
                name: "?".into(),
                errors: vec![format!("client task failed: {err}")],
                ..ClientReport::default()
            }),
        }
    }
    ticker.abort();
    let total = total(&clients);
    LoadReport {
        url: url.to_owned(),
        clients,
        total,
    }
}

async fn show_progress(progress: Arc<Progress>, start: Instant, end: Duration) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.tick().await;
    loop {
        tick.tick().await;
        eprintln!(
            "[{:5.1}/{:.0} s] sent {} received {} errors {}",
            start.elapsed().as_secs_f64(),
            end.as_secs_f64(),
            progress.sent.load(Ordering::Relaxed),
            progress.received.load(Ordering::Relaxed),
            progress.errors.load(Ordering::Relaxed),
        );
    }
}

/// Runs a load against `url` from code (tests): `clients` clients for `seconds` at `fps`.
pub async fn run_simple(
    url: &str,
    clients: usize,
    seconds: f64,
    fps: f64,
    size: (u32, u32),
) -> LoadReport {
    let args = LoadArgs {
        url: url.to_owned(),
        clients,
        seconds,
        fps,
        size,
        quality: 80,
        session: default_session(),
        token: None,
        seed: 1,
        script: None,
        json: false,
        slow_readers: 0,
        slow_read_fraction: 0.1,
    };
    match plans(&args) {
        Ok((url, session, token, plans)) => {
            run_plans(&url, &session, token.as_deref(), plans).await
        }
        Err(err) => LoadReport {
            url: url.to_owned(),
            clients: Vec::new(),
            total: ClientReport {
                errors: vec![err.to_string()],
                ..ClientReport::default()
            },
        },
    }
}

/// Runs a script file against its URL (or `url` where the script names none).
pub async fn run_script(url: &str, script: PathBuf) -> anyhow::Result<LoadReport> {
    let args = LoadArgs {
        url: url.to_owned(),
        clients: 1,
        seconds: 1.0,
        fps: 1.0,
        size: (640, 480),
        quality: 80,
        session: default_session(),
        token: None,
        seed: 1,
        script: Some(script),
        json: false,
        slow_readers: 0,
        slow_read_fraction: 0.1,
    };
    let (url, session, token, plans) = plans(&args)?;
    Ok(run_plans(&url, &session, token.as_deref(), plans).await)
}
