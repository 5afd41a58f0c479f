//! Load from many machines: `mrdome load --agent` waits for a coordinator, and
//! `mrdome load --agents HOST:PORT,...` splits a run's clients across agents (client `i` to
//! agent `i mod n`, so key colours stay as one run assigns them), lets every agent prepare its
//! frames, starts them together, and merges the [`ClientRecord`]s they send back. Histograms
//! are added, so the merged percentiles are those of every frame of every agent.
//!
//! The wire is one JSON object per line over TCP: the coordinator sends `prepare` (the agent's
//! [`Job`]), the agent answers `prepared`; the coordinator sends `start`, the agent answers
//! `done` with its records, or `failed` with why at any step. An agent runs what it is given
//! against the URL it is given: listen where only the coordinator can reach it.

use std::time::Duration;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};

use super::record::ClientRecord;
use super::report::{GeneratorReport, LoadReport};
use super::{Job, execute, prepare};

/// How long the coordinator keeps trying to reach an agent (one still starting, as a pod of
/// a Job may be), once a second.
const AGENT_WAIT: Duration = Duration::from_secs(60);

/// Coordinator to agent.
#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum Request {
    Prepare { job: Job },
    Start,
}

/// Agent to coordinator.
#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum Reply {
    Prepared {
        frames: usize,
    },
    Done {
        records: Vec<ClientRecord>,
        generator: GeneratorReport,
    },
    Failed {
        message: String,
    },
}

/// One line-delimited JSON connection.
#[derive(Debug)]
struct Line {
    reader: BufReader<tokio::net::tcp::OwnedReadHalf>,
    writer: tokio::net::tcp::OwnedWriteHalf,
    peer: String,
}

impl Line {
    fn new(stream: TcpStream, peer: String) -> Self {
        let (read, writer) = stream.into_split();
        Self {
            reader: BufReader::new(read),
            writer,
            peer,
        }
    }

    async fn send<T: Serialize>(&mut self, message: &T) -> anyhow::Result<()> {
        let mut text = serde_json::to_string(message)?;
        text.push('\n');
        self.writer
            .write_all(text.as_bytes())
            .await
            .with_context(|| format!("cannot write to {}", self.peer))
    }

    async fn receive<T: for<'de> Deserialize<'de>>(&mut self) -> anyhow::Result<T> {
        let mut text = String::new();
        let n = self
            .reader
            .read_line(&mut text)
            .await
            .with_context(|| format!("cannot read from {}", self.peer))?;
        anyhow::ensure!(n > 0, "{} closed the connection", self.peer);
        serde_json::from_str(&text)
            .with_context(|| format!("{} sent something that is not its part", self.peer))
    }
}

/// Serves coordinators on `listen`, one run at a time; with `once`, exits after one run.
pub async fn serve(listen: &str, once: bool) -> anyhow::Result<()> {
    let listener = TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot listen on {listen}"))?;
    eprintln!(
        "load agent listening on {}",
        listener
            .local_addr()
            .map_or_else(|_| listen.to_owned(), |a| a.to_string())
    );
    serve_on(listener, once).await
}

/// `mrdome load --agent` on a bound listener (tests bind port 0): serves coordinators one run
/// at a time; with `once`, exits after one run.
pub async fn serve_on(listener: TcpListener, once: bool) -> anyhow::Result<()> {
    loop {
        let (stream, peer) = listener.accept().await.context("cannot accept")?;
        let mut line = Line::new(stream, format!("coordinator {peer}"));
        match agent_run(&mut line).await {
            Ok(()) => eprintln!("run for {peer} done"),
            Err(err) => {
                eprintln!("run for {peer} failed: {err:#}");
                // The coordinator may be gone; its own error says more.
                if let Err(send) = line
                    .send(&Reply::Failed {
                        message: format!("{err:#}"),
                    })
                    .await
                {
                    tracing::debug!(cause = %send, "could not tell the coordinator");
                }
            }
        }
        if once {
            return Ok(());
        }
    }
}

async fn agent_run(line: &mut Line) -> anyhow::Result<()> {
    let Request::Prepare { job } = line.receive().await? else {
        anyhow::bail!("the coordinator started before it sent the job");
    };
    eprintln!(
        "preparing {} client(s) against {}",
        job.plans.len(),
        job.url
    );
    let prepared = prepare(&job).await?;
    line.send(&Reply::Prepared {
        frames: prepared.generator.prepared_frames,
    })
    .await?;
    let Request::Start = line.receive().await? else {
        anyhow::bail!("the coordinator sent a second job");
    };
    let (records, generator) = execute(&job, prepared).await;
    line.send(&Reply::Done { records, generator }).await
}

/// Connects to `agent`, trying again each second for [`AGENT_WAIT`].
async fn reach(agent: &str) -> anyhow::Result<TcpStream> {
    let deadline = tokio::time::Instant::now() + AGENT_WAIT;
    let mut told = false;
    loop {
        let tried = tokio::time::timeout(Duration::from_secs(5), TcpStream::connect(agent)).await;
        let err = match tried {
            Ok(Ok(stream)) => return Ok(stream),
            Ok(Err(err)) => anyhow::Error::from(err),
            Err(_) => anyhow::anyhow!("no answer in 5 s"),
        };
        if tokio::time::Instant::now() + Duration::from_secs(1) >= deadline {
            return Err(err.context(format!(
                "cannot reach agent {agent} (tried for {} s)",
                AGENT_WAIT.as_secs()
            )));
        }
        if !told {
            eprintln!("waiting for agent {agent}: {err:#}");
            told = true;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// Splits `job` across `agents`, runs it, and merges what they measured.
pub async fn coordinate(agents: &[String], job: &Job) -> anyhow::Result<LoadReport> {
    let (records, generator) = coordinate_records(agents, job).await?;
    Ok(LoadReport::of(&job.url, &records, generator))
}

/// [`coordinate`]'s records, one per client in the plans' order, and the agents' costs.
pub async fn coordinate_records(
    agents: &[String],
    job: &Job,
) -> anyhow::Result<(Vec<ClientRecord>, GeneratorReport)> {
    anyhow::ensure!(!agents.is_empty(), "--agents names no agent");
    // An agent serves one coordinator at a time: named twice, it would wait for itself.
    for (k, agent) in agents.iter().enumerate() {
        anyhow::ensure!(!agents[..k].contains(agent), "--agents names {agent} twice");
    }
    let mut lines = Vec::new();
    for (k, agent) in agents.iter().enumerate() {
        let stream = reach(agent).await?;
        let mut line = Line::new(stream, format!("agent {agent}"));
        let share = Job {
            plans: job
                .plans
                .iter()
                .filter(|p| p.index % agents.len() == k)
                .cloned()
                .collect(),
            ..job.clone()
        };
        line.send(&Request::Prepare { job: share }).await?;
        lines.push(line);
    }
    for line in &mut lines {
        match line.receive().await? {
            Reply::Prepared { frames } => eprintln!("{} prepared {frames} frames", line.peer),
            Reply::Failed { message } => anyhow::bail!("{} failed: {message}", line.peer),
            Reply::Done { .. } => anyhow::bail!("{} finished before it started", line.peer),
        }
    }
    for line in &mut lines {
        line.send(&Request::Start).await?;
    }
    eprintln!("{} agent(s) started", lines.len());
    let mut records = Vec::new();
    let mut generator = GeneratorReport::default();
    for line in &mut lines {
        match line.receive().await? {
            Reply::Done {
                records: theirs,
                generator: cost,
            } => {
                records.extend(theirs);
                generator.merge(&cost);
            }
            Reply::Failed { message } => anyhow::bail!("{} failed: {message}", line.peer),
            Reply::Prepared { .. } => anyhow::bail!("{} prepared twice", line.peer),
        }
    }
    // In the plans' order, as one process would report them.
    let order = |r: &ClientRecord| job.plans.iter().position(|p| p.name == r.name);
    records.sort_by_key(order);
    Ok((records, generator))
}
