//! `mrdome load` against a real server whose render side is [`FakeBackend`] (every frame
//! answered at once, no GPU): thresholds that fail the command, the loss and
//! coordinated-omission figures of a server that drops every second frame, the behaviours, and
//! agents whose merged histograms count exactly what one agent counts.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mrdome::load::{
    Behaviour, ClientRecord, ClientSpec, Executor, Job, LoadArgs, Scenario, Script,
};
use mrdome_server::backend::{FakeBackend, RenderBackend};
use mrdome_server::config::Config;
use mrdome_server::frame_slot::{PendingFrame, UserFrames, UserId};
use mrdome_server::server::{RunningServer, start_on_backend};

use crate::served::MRDOME;

async fn fake_server(backend: Arc<dyn RenderBackend>) -> RunningServer {
    fake_server_with(Config::default(), backend).await
}

async fn fake_server_with(config: Config, backend: Arc<dyn RenderBackend>) -> RunningServer {
    let address = "127.0.0.1:0".parse().expect("valid address");
    start_on_backend(address, config, mrdome_tests::demo_scene(), backend)
        .await
        .expect("server starts")
}

/// Hands on every other frame a user sends and drops the rest, as a server that falls behind
/// would (the session counts each as replaced).
#[derive(Debug, Default)]
struct EverySecondDropped {
    inner: FakeBackend,
    frames: AtomicU64,
}

impl RenderBackend for EverySecondDropped {
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        if self.frames.fetch_add(1, Ordering::Relaxed) % 2 == 1 {
            return Some(frame);
        }
        self.inner.submit(user, frame)
    }

    fn leave(&self, user: UserId) {
        self.inner.leave(user);
    }
}

fn args(url: &str) -> LoadArgs {
    LoadArgs {
        url: Some(url.to_owned()),
        clients: 1,
        seconds: 3.0,
        fps: 10.0,
        size: (160, 120),
        cycle: 4,
        ..LoadArgs::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_that_drops_every_second_frame_loses_half_and_co_latency_shows_it() {
    let server = fake_server(Arc::new(EverySecondDropped::default())).await;
    let (job, _) = mrdome::load::job(&args(&server.ws_url())).expect("a valid run");
    let report = mrdome::load::run_job(&job).await.expect("the run");
    let t = &report.total;
    assert!(t.errors.is_empty(), "{:?}", t.errors);
    assert!(t.sent >= 25, "{t:?}");
    assert!(
        (t.loss - 0.5).abs() <= 1.0 / t.sent as f64,
        "loss {} of {} frames",
        t.loss,
        t.sent
    );
    // Each dropped frame waits for the next one's answer, a period (100 ms) later: the upper
    // half of the coordinated-omission latencies lies a period above the answered ones.
    let period_ms = 100.0;
    assert!(
        t.co_latency_ms.p90 >= t.latency_ms.p50 + period_ms,
        "co {:?} against answered {:?}",
        t.co_latency_ms,
        t.latency_ms
    );
    assert!(t.co_latency_ms.mean >= t.latency_ms.mean + period_ms / 2.0 * 0.9);
    assert!(t.latency_ms.p99 < period_ms, "{:?}", t.latency_ms);
    // Every answer says its statistics' stride; the fake backend runs none (0).
    assert_eq!(
        t.stats_strides,
        std::collections::BTreeMap::from([(0, t.received)])
    );
    server.stop().await.expect("clean stop");
}

/// Runs `mrdome load ARGS` as a process of its own; returns its exit status and stderr.
async fn load_command(args: Vec<String>) -> (bool, String) {
    let output = tokio::task::spawn_blocking(move || {
        std::process::Command::new(MRDOME)
            .arg("load")
            .args(args)
            .output()
    })
    .await
    .expect("join")
    .expect("the command runs");
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_broken_threshold_fails_the_run_naming_it_and_met_ones_pass() {
    let server = fake_server(Arc::new(FakeBackend::default())).await;
    let dir = tempfile::tempdir().expect("temp dir");
    let html = dir.path().join("report.html");
    let common = |extra: &[&str]| {
        let mut a: Vec<String> = [
            "--url",
            &server.ws_url(),
            "--seconds",
            "1.5",
            "--fps",
            "10",
            "--size",
            "160x120",
            "--cycle",
            "3",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        a.extend(extra.iter().map(|s| (*s).to_owned()));
        a
    };
    let (ok, stderr) = load_command(common(&[
        "--threshold",
        "p99_ms<0.001",
        "--threshold",
        "loss<=1",
        "--threshold",
        "fps_min>1000",
    ]))
    .await;
    assert!(!ok, "a threshold that cannot be met passed: {stderr}");
    assert!(stderr.contains("2 threshold(s) broken"), "{stderr}");
    assert!(stderr.contains("p99_ms<0.001 (p99_ms was"), "{stderr}");
    assert!(stderr.contains("fps_min>1000 (fps_min was"), "{stderr}");
    assert!(!stderr.contains("loss<=1 ("), "{stderr}");

    let html_arg = html.display().to_string();
    let (ok, stderr) = load_command(common(&[
        "--threshold",
        "loss<0.5",
        "--threshold",
        "p99_ms<1000",
        "--html",
        &html_arg,
    ]))
    .await;
    assert!(ok, "thresholds that were met failed the run: {stderr}");
    let page = std::fs::read_to_string(&html).expect("the report was written");
    assert!(page.contains("data:image/png;base64,"), "{page}");
    assert!(page.contains("loss&lt;0.5"), "{page}");

    let (ok, stderr) = load_command(common(&["--threshold", "p99<5"])).await;
    assert!(!ok && stderr.contains("unknown metric \"p99\""), "{stderr}");
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn churning_clients_rejoin_and_one_in_flight_loses_nothing() {
    let server = fake_server(Arc::new(FakeBackend::default())).await;
    let client = |behaviour| ClientSpec {
        fps: 20.0,
        size: (96, 72),
        behaviour,
        ..ClientSpec::default()
    };
    let script = Script {
        scenarios: vec![
            Scenario {
                name: "churn".into(),
                start_s: 0.0,
                executor: Executor::ConstantClients {
                    clients: 1,
                    duration_s: 2.0,
                },
                client: client(Behaviour::Churn {
                    connected_s: 0.5,
                    away_s: 0.2,
                }),
            },
            Scenario {
                name: "browser".into(),
                start_s: 0.0,
                executor: Executor::ConstantClients {
                    clients: 1,
                    duration_s: 2.0,
                },
                client: client(Behaviour::OneInFlight),
            },
        ],
        ..Script::default()
    };
    let job = job_of(&server, &script, 3);
    let report = mrdome::load::run_job(&job).await.expect("the run");
    assert!(report.total.errors.is_empty(), "{:?}", report.total.errors);
    let churn = &report.clients[0];
    assert!(churn.connections >= 3, "{churn:?}");
    let browser = &report.clients[1];
    assert_eq!(browser.connections, 1);
    assert_eq!(browser.dropped, 0, "{browser:?}");
    assert!(browser.sent >= 20 && browser.sent <= 41, "{browser:?}");
    server.stop().await.expect("clean stop");
}

/// A slow reader is closed by the server (4412), and the run reports the close as expected,
/// not as an error: the close is read even while the client is busy sending.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_reader_is_closed_as_expected_and_that_is_no_error() {
    let mut config = Config::default();
    config.connections.slow_client_close = std::time::Duration::from_millis(500);
    config.connections.send_buffer_bytes = 16 * 1024;
    let server = fake_server_with(config, Arc::new(FakeBackend::default())).await;
    let script = Script {
        scenarios: vec![Scenario {
            name: "slow".into(),
            start_s: 0.0,
            executor: Executor::ConstantClients {
                clients: 1,
                duration_s: 6.0,
            },
            client: ClientSpec {
                fps: 20.0,
                size: (320, 240),
                output: mrdome_protocol::OutputFormat::Rgba8,
                behaviour: Behaviour::SlowReader { fraction: 0.05 },
                ..ClientSpec::default()
            },
        }],
        ..Script::default()
    };
    let report = mrdome::load::run_job(&job_of(&server, &script, 2))
        .await
        .expect("the run");
    let slow = &report.clients[0];
    assert_eq!(
        slow.closed,
        Some(mrdome_protocol::close::TOO_SLOW),
        "{slow:?}"
    );
    assert!(slow.errors.is_empty(), "{:?}", slow.errors);
    assert_eq!(slow.sent, slow.received + slow.dropped, "{slow:?}");
    server.stop().await.expect("clean stop");
}

fn job_of(server: &RunningServer, script: &Script, cycle: u32) -> Job {
    Job {
        url: server.ws_url(),
        token: None,
        plans: mrdome::load::plans(script, 80).expect("valid plans"),
        cycle,
    }
}

async fn agent() -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let address = listener.local_addr().expect("address").to_string();
    tokio::spawn(mrdome::load::serve_on(listener, false));
    address
}

fn merged(records: &[ClientRecord]) -> ClientRecord {
    let mut all = ClientRecord::named("all");
    for r in records {
        all.merge(r);
    }
    all
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_agents_count_exactly_what_one_agent_counts() {
    let server = fake_server(Arc::new(FakeBackend::default())).await;
    let script = Script {
        scenarios: vec![Scenario {
            name: "fleet".into(),
            start_s: 0.0,
            executor: Executor::ConstantClients {
                clients: 4,
                duration_s: 10.0,
            },
            client: ClientSpec {
                fps: 25.0,
                size: (96, 72),
                behaviour: Behaviour::OneInFlight,
                frames: Some(12),
                ..ClientSpec::default()
            },
        }],
        ..Script::default()
    };
    let job = job_of(&server, &script, 2);
    let (a, b) = (agent().await, agent().await);
    let (two, cost) = mrdome::load::coordinate_records(&[a.clone(), b], &job)
        .await
        .expect("two agents run");
    assert_eq!(cost.agents, 2);
    let (one, _) = mrdome::load::coordinate_records(&[a], &job)
        .await
        .expect("one agent runs");
    for records in [&two, &one] {
        let names: Vec<&str> = records.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["fleet-0", "fleet-1", "fleet-2", "fleet-3"]);
        assert!(records.iter().all(|r| r.errors.is_empty()), "{records:?}");
        assert!(records.iter().all(|r| (r.sent, r.answered) == (12, 12)));
    }
    let (two, one) = (merged(&two), merged(&one));
    assert_eq!((two.sent, two.answered, two.lost), (48, 48, 0));
    assert_eq!((one.sent, one.answered, one.lost), (48, 48, 0));
    assert_eq!(two.answered_us.count(), one.answered_us.count());
    assert_eq!(two.co_us.count(), one.co_us.count());
    assert_eq!(two.stats_strides, [(0, 48)]);
    assert_eq!(one.stats_strides, two.stats_strides);
    for (stage, latency) in &one.stages_us {
        assert_eq!(
            two.stages_us.get(stage).map(|l| l.count()),
            Some(latency.count()),
            "{stage}"
        );
    }
    let per_second = |r: &ClientRecord| r.timeline.iter().map(|s| s.sent).sum::<u64>();
    assert_eq!(per_second(&two), 48);
    // The merge is the histograms' sum: the total's percentiles are every frame's.
    let report = mrdome::load::LoadReport::of(&job.url, std::slice::from_ref(&two), cost);
    assert_eq!(
        report.total.latency_ms.p99,
        two.answered_us.quantile_ms(0.99)
    );
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sample_scenarios_parse_and_plan() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/load-scenarios.json");
    let text = std::fs::read_to_string(&path).expect("the sample exists");
    let script: Script = serde_json::from_str(&text).expect("the sample parses");
    let plans = mrdome::load::plans(&script, 80).expect("the sample plans");
    assert!(plans.len() >= 4);
    assert!(!script.thresholds.is_empty());
    // No two clients connected together (a leave's drain and close included) share a key, or
    // the session would refuse one.
    let pad = std::time::Duration::from_millis(2500);
    for p in &plans {
        for q in plans.iter().filter(|q| q.index != p.index) {
            if p.join < q.leave + pad && q.join < p.leave + pad {
                assert_ne!(p.key_color, q.key_color, "{} and {}", p.name, q.name);
            }
        }
    }
}
