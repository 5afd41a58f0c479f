//! `mrdome load`: synthetic camera clients that drive a server and measure it, as load testers
//! expect of such a tool.
//!
//! - A run's clients come from the flags (N like clients) or a scenario file (`--script`):
//!   listed clients, and scenarios whose executors join and leave clients (constant, ramping
//!   through stages, a constant join rate), each with a behaviour (fixed rate, one frame in
//!   flight, slow reader, churn).
//! - Frames are drawn and JPEG-encoded before the run, a short cycle per camera, so that the
//!   generator costs the server little; its own CPU time is measured and reported.
//! - Latency is kept in HdrHistograms: of answered frames, and with coordinated omission
//!   counted (an unanswered frame waits until the next answer); the loss rate beside them, and
//!   the server's stage times from the frame headers.
//! - Thresholds (`--threshold 'p99_ms<100'`, or the script's) fail the run, naming each one
//!   broken; the report is a table, JSON, or an HTML page with time series.
//! - `--agent` waits for a coordinator; `--agents` splits a run across agents and merges their
//!   histograms exactly.
//!
//! `script` is the scenario file, `executor` turns it into plans and starts them, `frames`
//! prepares the frames, `client` is one client, `record` what it measured, `report` and
//! `threshold` what the run concludes, `html` the report page, `agent` the distributed run.

mod agent;
mod client;
mod executor;
mod frames;
mod html;
mod record;
mod report;
mod script;
mod threshold;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::Context;
use cpu_time::ProcessTime;
use serde::{Deserialize, Serialize};
use tokio::time::Instant;

pub use agent::{coordinate, coordinate_records, serve_on};
pub use executor::{Plan, plans};
use frames::{Cycle, CycleKey};
pub use record::{ClientRecord, Latency};
pub use report::{ClientReport, GeneratorReport, LoadReport, Percentiles, SecondReport};
use script::default_session;
pub use script::{
    Behaviour, ClientSpec, Executor, Orbit, Scenario, Script, ScriptControl, ScriptPath, Stage,
    Waypoint,
};
pub use threshold::{Threshold, ThresholdResult};

/// Where a run goes when neither the flags nor the script say.
pub const DEFAULT_URL: &str = "ws://127.0.0.1:8080/ws";

#[derive(Debug, Clone, clap::Args)]
pub struct LoadArgs {
    /// WebSocket URL of the server: this, else the script's, else ws://127.0.0.1:8080/ws.
    #[arg(long)]
    pub url: Option<String>,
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
    /// Join token, where the session needs one: this, else the script's.
    #[arg(long)]
    pub token: Option<String>,
    /// Seed of the first client; client i uses seed + i.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run the scenario in this JSON file instead (see deploy/load-script.json and
    /// deploy/load-scenarios.json).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Frames prepared per camera before the run, sent in turn.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=3600))]
    pub cycle: u32,
    /// Each client sends its next frame only when the last is answered, as a browser does.
    #[arg(long)]
    pub one_in_flight: bool,
    /// How many of the clients (the first ones) read their rendered frames slowly, at
    /// `--slow-read-fraction` of their frame rate, as a client on a poor link would. The server
    /// closes such a client (4412) once it has been behind for its limit; that close is
    /// reported, not counted as an error.
    #[arg(long, default_value_t = 0)]
    pub slow_readers: usize,
    /// The fraction of its frame rate a slow reader reads at.
    #[arg(long, default_value_t = 0.1)]
    pub slow_read_fraction: f64,
    /// A condition the run must meet, METRIC<VALUE (or <=, >, >=): p50_ms .. p99_ms, max_ms,
    /// mean_ms, the same with co_ (coordinated omission counted), loss, fps_min, fps_mean,
    /// fps_total, errors. Repeatable; added to the script's.
    #[arg(long = "threshold")]
    pub thresholds: Vec<String>,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write the report as an HTML page with time series (no external resources).
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Be an agent: wait for a coordinator on `--listen`, run the clients it hands over, and
    /// send back what they measured.
    #[arg(long, conflicts_with = "agents")]
    pub agent: bool,
    /// Where an agent listens.
    #[arg(long, default_value = "0.0.0.0:7070")]
    pub listen: String,
    /// An agent serves one coordinated run, then exits (as a Kubernetes Job's pod should).
    #[arg(long, requires = "agent")]
    pub once: bool,
    /// Coordinate: split the run's clients across these agents (HOST:PORT,...) and merge what
    /// they measured.
    #[arg(long, value_delimiter = ',')]
    pub agents: Vec<String>,
}

impl Default for LoadArgs {
    fn default() -> Self {
        Self {
            url: None,
            clients: 1,
            seconds: 10.0,
            fps: 15.0,
            size: (640, 480),
            quality: 80,
            session: default_session(),
            token: None,
            seed: 1,
            script: None,
            cycle: 30,
            one_in_flight: false,
            slow_readers: 0,
            slow_read_fraction: 0.1,
            thresholds: Vec::new(),
            json: false,
            html: None,
            agent: false,
            listen: "0.0.0.0:7070".into(),
            once: false,
            agents: Vec::new(),
        }
    }
}

/// What generating a run needs: where, as whom, and every client's plan. A coordinator sends
/// each agent its share.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Job {
    pub url: String,
    pub token: Option<String>,
    pub plans: Vec<Plan>,
    /// Frames prepared per camera.
    pub cycle: u32,
}

/// Counters shared by the clients for the progress line.
#[derive(Debug, Default)]
pub(crate) struct Progress {
    sent: AtomicU64,
    received: AtomicU64,
    errors: AtomicU64,
}

pub async fn run(args: LoadArgs) -> anyhow::Result<()> {
    if args.agent {
        return agent::serve(&args.listen, args.once).await;
    }
    let (job, thresholds) = job(&args)?;
    let mut report = if args.agents.is_empty() {
        run_job(&job).await?
    } else {
        agent::coordinate(&args.agents, &job).await?
    };
    report.thresholds = thresholds.iter().map(|t| t.check(&report)).collect();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    if let Some(path) = &args.html {
        html::write(&report, path)
            .with_context(|| format!("cannot write the report {}", path.display()))?;
        eprintln!("report written to {}", path.display());
    }
    let errors = report.total.errors.len();
    anyhow::ensure!(
        errors == 0,
        "{errors} protocol error(s); first: {}",
        report.total.errors[0]
    );
    let broken: Vec<String> = report
        .thresholds
        .iter()
        .filter(|t| !t.met)
        .map(|t| format!("{} ({} was {:.4})", t.threshold, t.metric, t.value))
        .collect();
    anyhow::ensure!(
        broken.is_empty(),
        "{} threshold(s) broken: {}",
        broken.len(),
        broken.join("; ")
    );
    Ok(())
}

use report::print_table;

/// The run the flags or the script describe, and the thresholds it must meet.
pub fn job(args: &LoadArgs) -> anyhow::Result<(Job, Vec<Threshold>)> {
    let (script, url) = match &args.script {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read script {}", path.display()))?;
            let script: Script = serde_json::from_str(&text)
                .with_context(|| format!("script {} is not valid", path.display()))?;
            let url = args.url.clone().or_else(|| script.url.clone());
            (script, url)
        }
        None => (flag_script(args)?, args.url.clone()),
    };
    let url = url.unwrap_or_else(|| DEFAULT_URL.to_owned());
    let thresholds = script
        .thresholds
        .iter()
        .chain(&args.thresholds)
        .map(|t| t.parse::<Threshold>().map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let plans = executor::plans(&script, args.quality)?;
    let job = Job {
        url,
        token: args.token.clone().or_else(|| script.token.clone()),
        plans,
        cycle: args.cycle,
    };
    Ok((job, thresholds))
}

/// The flags' run as a script: `--clients` like clients, the first `--slow-readers` of them
/// slow readers.
fn flag_script(args: &LoadArgs) -> anyhow::Result<Script> {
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
    anyhow::ensure!(
        !(args.one_in_flight && args.slow_readers > 0),
        "--one-in-flight and --slow-readers are different behaviours; give one"
    );
    let clients = (0..args.clients)
        .map(|i| ClientSpec {
            name: Some(format!("client-{i}")),
            join_s: Some(0.0),
            leave_s: Some(args.seconds),
            fps: args.fps,
            size: args.size,
            seed: Some(args.seed + i as u64),
            behaviour: if i < args.slow_readers {
                Behaviour::SlowReader {
                    fraction: args.slow_read_fraction,
                }
            } else if args.one_in_flight {
                Behaviour::OneInFlight
            } else {
                Behaviour::FixedRate
            },
            ..ClientSpec::default()
        })
        .collect();
    Ok(Script {
        session: args.session.clone(),
        clients,
        ..Script::default()
    })
}

/// A job's frames, prepared.
#[derive(Debug)]
pub(crate) struct Prepared {
    cycles: HashMap<CycleKey, Arc<Cycle>>,
    generator: GeneratorReport,
}

fn cycle_key(plan: &Plan) -> CycleKey {
    CycleKey {
        seed: plan.seed,
        size: plan.size,
        key_color: plan.key_color,
        quality: plan.quality,
    }
}

/// Draws and encodes every camera's frames, on every core, reporting progress.
pub(crate) async fn prepare(job: &Job) -> anyhow::Result<Prepared> {
    let keys: Vec<CycleKey> = job.plans.iter().map(cycle_key).collect();
    let fps = job.plans.iter().map(|p| p.fps).fold(1.0, f64::max);
    let frames = job.cycle as usize;
    let (wall, cpu) = (Instant::now(), ProcessTime::try_now().ok());
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cycles = tokio::task::spawn_blocking(move || {
        let tenth = std::sync::atomic::AtomicUsize::new(0);
        frames::prepare(&keys, frames, fps, threads, &|done, total| {
            let step = done * 10 / total.max(1);
            if tenth.fetch_max(step, Ordering::Relaxed) < step {
                eprintln!("preparing frames: {done} of {total}");
            }
        })
    })
    .await
    .context("preparing the frames panicked")??;
    let generator = GeneratorReport {
        agents: 1,
        prepared_frames: cycles.values().map(|c| c.jpegs.len()).sum(),
        prepare_s: wall.elapsed().as_secs_f64(),
        prepare_cpu_s: cpu_seconds_since(cpu),
        ..GeneratorReport::default()
    };
    Ok(Prepared { cycles, generator })
}

/// Runs a prepared job from now; returns the clients' records (in the plans' order) and what
/// the run cost the generator.
pub(crate) async fn execute(job: &Job, prepared: Prepared) -> (Vec<ClientRecord>, GeneratorReport) {
    let progress = Arc::new(Progress::default());
    let start = Instant::now();
    let cpu = ProcessTime::try_now().ok();
    let ctx = Arc::new(client::RunContext {
        url: job.url.clone(),
        token: job.token.clone(),
        start,
        progress: Arc::clone(&progress),
    });
    let end = job.plans.iter().map(|p| p.leave).max().unwrap_or_default();
    let ticker = tokio::spawn(show_progress(Arc::clone(&progress), start, end));
    let cycles = prepared.cycles;
    let records = executor::launch(job.plans.clone(), start, |plan| {
        let ctx = Arc::clone(&ctx);
        let cycle = cycles.get(&cycle_key(&plan)).cloned();
        async move {
            match cycle {
                Some(cycle) => client::run_client(ctx, plan, cycle).await,
                None => {
                    let mut r = ClientRecord::named(&plan.name);
                    r.errors.push("its frames were not prepared".into());
                    r
                }
            }
        }
    })
    .await;
    ticker.abort();
    let mut generator = prepared.generator;
    generator.run_s = start.elapsed().as_secs_f64();
    generator.cpu_s = cpu_seconds_since(cpu);
    (records, generator)
}

/// This process's CPU seconds since `then` (0 where the clock cannot be read, which the
/// report then shows).
fn cpu_seconds_since(then: Option<ProcessTime>) -> f64 {
    then.and_then(|t| t.try_elapsed().ok())
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Prepares and runs `job` in this process.
pub async fn run_job(job: &Job) -> anyhow::Result<LoadReport> {
    let prepared = prepare(job).await?;
    let (records, generator) = execute(job, prepared).await;
    Ok(LoadReport::of(&job.url, &records, generator))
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

/// Runs a load against `url` from code (tests, benchmarks): `clients` clients for `seconds`
/// at `fps`.
pub async fn run_simple(
    url: &str,
    clients: usize,
    seconds: f64,
    fps: f64,
    size: (u32, u32),
) -> LoadReport {
    run_flags(&LoadArgs {
        url: Some(url.to_owned()),
        clients,
        seconds,
        fps,
        size,
        ..LoadArgs::default()
    })
    .await
}

/// Runs the load `args` describe from code; a run that cannot start is a report with its
/// error.
pub async fn run_flags(args: &LoadArgs) -> LoadReport {
    let ran = match job(args) {
        Ok((job, _)) => run_job(&job).await,
        Err(err) => Err(err),
    };
    ran.unwrap_or_else(|err| {
        let mut failed = ClientRecord::named("load");
        failed.errors.push(format!("{err:#}"));
        let url = args.url.as_deref().unwrap_or(DEFAULT_URL);
        LoadReport::of(url, &[failed], GeneratorReport::default())
    })
}

/// Runs a script file against `url`, with its thresholds checked.
pub async fn run_script(url: &str, script: PathBuf) -> anyhow::Result<LoadReport> {
    let args = LoadArgs {
        url: Some(url.to_owned()),
        script: Some(script),
        ..LoadArgs::default()
    };
    let (job, thresholds) = job(&args)?;
    let mut report = run_job(&job).await?;
    report.thresholds = thresholds.iter().map(|t| t.check(&report)).collect();
    Ok(report)
}
