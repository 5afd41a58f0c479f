//! `mrdome bench edits`: how long an operator's edit takes to be acknowledged by a running
//! server. The bench joins a session as its operator (`--token`) and sends `set_light` edits
//! one after another, each waiting for the `lights` answer; with a data directory the server
//! answers only once the edit is committed to SQLite (WAL, `synchronous=FULL`), so each round
//! trip is an acknowledged, durable edit. Every edit changes the light, so each writes a
//! revision.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{ClientMessage, Hello, KeyColor, LightSpec, Role, ServerMessage};
use serde::Serialize;

use crate::bench::{ms, percentile, print_report};

#[derive(Debug, clap::Args)]
pub struct EditsBenchArgs {
    /// WebSocket URL of the server.
    #[arg(long, default_value = "ws://127.0.0.1:8080/ws")]
    pub url: String,
    /// Dome session to edit.
    #[arg(long, default_value = "demo")]
    pub session: String,
    /// The session's operator token.
    #[arg(long)]
    pub token: String,
    /// Edits to time.
    #[arg(long, default_value_t = 1000)]
    pub count: usize,
    /// Print one JSON object instead of a line.
    #[arg(long)]
    pub json: bool,
}

/// Round trips of acknowledged edits, in milliseconds.
#[derive(Debug, Serialize)]
pub struct EditsReport {
    pub edits: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub edits_per_s: f64,
}

/// The edit `i`: one spot whose intensity changes every time.
fn edit(i: usize) -> LightSpec {
    LightSpec::Spot {
        id: "bench-spot".into(),
        position: [0.0, 2.5, 1.0],
        direction: [0.0, -1.0, 0.0],
        color: [1.0, 0.95, 0.9],
        intensity: 1.0 + (i % 97) as f32 * 0.01,
        beam_degrees: 40.0,
        softness: 0.2,
        radius: None,
        shadows: false,
        real: false,
    }
}

/// # Errors
/// When the server cannot be joined as operator, or refuses an edit.
pub async fn run(args: &EditsBenchArgs) -> anyhow::Result<EditsReport> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let hello = Hello::new(&args.session, "edits-bench", KeyColor::new(210, 0, 190))
        .with_token(&args.token);
    let (mut client, welcome) = Client::connect(&args.url, hello)
        .await
        .with_context(|| format!("joining {}", args.url))?;
    if welcome.role != Some(Role::Operator) {
        bail!(
            "joined as {:?}, not as the operator: give the session's operator token",
            welcome.role
        );
    }
    let mut times = Vec::with_capacity(args.count);
    let started = Instant::now();
    for i in 0..args.count {
        let sent = Instant::now();
        client
            .send(&ClientMessage::SetLight { light: edit(i) })
            .await?;
        loop {
            let event = tokio::time::timeout(Duration::from_secs(10), client.next_event())
                .await
                .context("no answer to an edit within 10 s")??;
            match event {
                ServerEvent::Message(ServerMessage::Lights { .. }) => break,
                ServerEvent::Message(ServerMessage::Error(error)) => {
                    bail!("edit {i} refused: {}: {}", error.code, error.message)
                }
                ServerEvent::Closed { code, reason } => {
                    bail!("the server closed the session ({code:?} {reason})")
                }
                _ => {}
            }
        }
        times.push(sent.elapsed());
    }
    let elapsed = started.elapsed().as_secs_f64();
    client.close().await.ok();
    times.sort_unstable();
    let at = |q: f64| ms(percentile(&times, q));
    Ok(EditsReport {
        edits: times.len(),
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: at(1.0),
        edits_per_s: times.len() as f64 / elapsed,
    })
}

/// Runs the bench and prints its report.
///
/// # Errors
/// As [`run`].
pub fn main(args: &EditsBenchArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(run(args))?;
    print_report(&report, args.json, || {
        format!(
            "{} acknowledged edits: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, {:.0} edits/s\n",
            report.edits, report.p50_ms, report.p99_ms, report.max_ms, report.edits_per_s
        )
    })
}
