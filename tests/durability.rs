//! An acknowledged edit survives a crash. The `mrdome` command itself serves as a child
//! process on a data directory; an operator sets a light again and again, each time brighter,
//! until the process is killed (SIGKILL) at a moment a seeded generator draws. Started again on
//! the same directory, the server must show the lights of the last edit whose `lights` answer
//! arrived, or of the one edit in flight when it died, and none of its users' flashlights.
//! Each run's restart is the next run's server, so 20 kills take 21 starts.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    ClientMessage, Flashlight, Hello, KeyColor, LightSpec, OutputFormat, Pose, ServerMessage,
};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::world::operator_lights;
use mrdome_tests::{OPERATOR_TOKEN, next_event, repo_root};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::served::{START_WITHIN, Served};

/// Kills, each after a seeded moment.
const SEEDS: u64 = 20;
/// Most edits one server gets before it is killed.
const MAX_EDITS: u32 = 200;
/// The latest moment of a kill after the operator's first edit is sent.
const KILL_WITHIN: Duration = Duration::from_millis(150);
/// The light the operator edits.
const LAMP: &str = "durable-lamp";

/// Starts `mrdome serve` with `config` on `data` and waits until it is ready.
async fn serve(work: &Path, config: &Path, data: &Path) -> Served {
    let mut command = Served::command();
    command
        .arg("serve")
        .arg("--config")
        .arg(config)
        .arg("--data")
        .arg(data)
        .arg("--scene")
        .arg(repo_root().join("scenes/demo-dome.json"))
        .current_dir(work);
    Served::spawn(command).await
}

/// The operator's light at its `step`th setting: a little brighter each time.
fn lamp(step: u32) -> LightSpec {
    LightSpec::Point {
        id: LAMP.into(),
        position: [0.4, 1.8, 0.6],
        color: [1.0, 0.9, 0.8],
        intensity: 1.0 + step as f32 / 64.0,
        radius: Some(5.0),
        shadows: false,
        real: false,
    }
}

/// `lights` after `set_light` of `light`: replaced where its id is, else added last.
fn with(lights: &[LightSpec], light: LightSpec) -> Vec<LightSpec> {
    let mut next = lights.to_vec();
    match next.iter_mut().find(|l| l.id() == light.id()) {
        Some(slot) => *slot = light,
        None => next.push(light),
    }
    next
}

/// The next `lights` answer; anything else fails the test.
async fn lights(client: &mut Client) -> Vec<LightSpec> {
    match next_event(client).await {
        ServerEvent::Message(ServerMessage::Lights { lights }) => lights,
        other => panic!("expected the lights, got {other:?}"),
    }
}

/// What one server's operator saw before the kill.
#[derive(Debug, Default)]
struct Run {
    /// The lights of the last acknowledged edit (at first, those the server started with).
    acked: Vec<LightSpec>,
    /// The lights the one unanswered edit would make.
    in_flight: Option<Vec<LightSpec>>,
    /// How long each acknowledged edit took, sent to answered.
    edit_times: Vec<Duration>,
}

/// Sets the lamp brighter and brighter, up to [`MAX_EDITS`] times, recording each answer.
async fn edit(operator: &mut Client, run: &mut Run, step: &mut u32) {
    for _ in 0..MAX_EDITS {
        *step += 1;
        let light = lamp(*step);
        run.in_flight = Some(with(&run.acked, light.clone()));
        let sent = SystemClock.now();
        operator
            .send(&ClientMessage::SetLight { light })
            .await
            .expect("send");
        run.acked = lights(operator).await;
        run.edit_times.push(SystemClock.since(sent));
        run.in_flight = None;
    }
}

fn config(dir: &Path) -> PathBuf {
    let path = dir.join("mrdome.toml");
    let text = format!(
        "listen = \"127.0.0.1:0\"\n\n[[sessions]]\nname = \"demo\"\noperator_token = \"{OPERATOR_TOKEN}\"\n"
    );
    std::fs::write(&path, text).expect("writes the config");
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_light_edits_survive_a_kill_and_a_restart() {
    mrdome_tests::skip_without_gpu!();
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let config = config(tmp.path());
    let data = tmp.path().join("data");
    let started = SystemClock.now();
    let mut server = serve(tmp.path(), &config, &data).await;
    let mut starts = vec![SystemClock.since(started)];
    let (mut step, mut edit_times, mut in_flight_restored) = (0, Vec::new(), 0);
    let mut expected: Option<Run> = None;
    let pose = Pose::look_at(
        [0.0, 1.3, 2.6],
        [0.0, 0.35, 0.0],
        mrdome_protocol::Intrinsics::from_vertical_fov(64, 48, 60.0),
    )
    .expect("pose");
    for seed in 0..=SEEDS {
        let hello = Hello::new("demo", "operator", KeyColor::new(0, 200, 60))
            .with_output(OutputFormat::Rgba8)
            .with_token(OPERATOR_TOKEN);
        let (mut operator, _) = Client::connect(&server.url(), hello)
            .await
            .expect("the operator joins");
        // The lights the server restored, read without changing them (no flashlight to turn
        // off); then the operator's own flashlight, which must never come back.
        let off: Flashlight = serde_json::from_str(r#"{"on":false}"#).expect("flashlight");
        operator
            .send(&ClientMessage::SetFlashlight(off))
            .await
            .expect("send");
        let restored = lights(&mut operator).await;
        if let Some(before) = &expected {
            let acked = operator_lights(&before.acked);
            let in_flight = before.in_flight.as_deref().map(operator_lights);
            if in_flight.as_ref() == Some(&restored) {
                in_flight_restored += 1;
            } else {
                assert_eq!(
                    restored, acked,
                    "after kill {seed}: the restored lights are neither those of the last \
                     acknowledged edit nor those of the edit in flight ({in_flight:?})"
                );
            }
        } else {
            assert!(restored.iter().all(|l| l.id() != LAMP), "a fresh store");
        }
        if seed == SEEDS {
            break;
        }
        let on: Flashlight = serde_json::from_str(r#"{"on":true}"#).expect("flashlight");
        operator
            .send(&ClientMessage::SetFlashlight(on))
            .await
            .expect("send");
        lights(&mut operator).await;
        operator
            .send(&ClientMessage::Pose {
                pose,
                capture_time_us: 0,
            })
            .await
            .expect("send");
        operator
            .send(&ClientMessage::SetFlashlight(on))
            .await
            .expect("send");
        let lit = lights(&mut operator).await;
        assert!(
            lit.iter().any(|l| l.id().starts_with("flashlight-")),
            "{lit:?}"
        );

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let kill_at = Duration::from_micros(rng.random_range(0..KILL_WITHIN.as_micros() as u64));
        let mut run = Run {
            acked: lit,
            ..Run::default()
        };
        tokio::select! {
            () = edit(&mut operator, &mut run, &mut step) => {}
            () = tokio::time::sleep(kill_at) => {}
        }
        server.kill();
        drop(operator);
        edit_times.append(&mut run.edit_times);
        expected = Some(run);
        let restart = SystemClock.now();
        server = serve(tmp.path(), &config, &data).await;
        starts.push(SystemClock.since(restart));
    }
    edit_times.sort_unstable();
    starts.sort_unstable();
    let median = |d: &[Duration]| d.get(d.len() / 2).copied().unwrap_or_default();
    eprintln!(
        "{} acknowledged edits over {SEEDS} kills: median {:?}, slowest {:?}; {in_flight_restored} \
         restarts showed the edit in flight; start to ready: median {:?}, slowest {:?}",
        edit_times.len(),
        median(&edit_times),
        edit_times.last().copied().unwrap_or_default(),
        median(&starts),
        starts.last().copied().unwrap_or_default(),
    );
    assert!(!edit_times.is_empty(), "no edit was acknowledged");
}

/// Writes `sessions` (TOML `[[sessions]]` entries) as the config at `path`.
fn write_sessions(path: &Path, sessions: &str) {
    let text = format!("listen = \"127.0.0.1:0\"\n\n{sessions}");
    std::fs::write(path, text).expect("writes the config");
}

/// The role a hello to `session` with `token` is welcomed with, or the code it is refused with.
async fn joined_as(
    server: &Served,
    session: &str,
    token: Option<&str>,
) -> Result<mrdome_protocol::Role, mrdome_protocol::ErrorCode> {
    // Each probe its own key colour (none of them ann's green): a probe that has just closed
    // may still be in its session when the next one joins, and two users of one colour are a
    // key conflict.
    static PROBES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let palette = &mrdome_model::chroma_key::palette::DEFAULT_PALETTE[1..];
    let n = PROBES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut hello = Hello::new(session, "probe", palette[n % palette.len()]);
    hello.token = token.map(str::to_owned);
    match Client::connect(&server.url(), hello).await {
        Ok((client, welcome)) => {
            client.close().await.expect("the probe leaves");
            Ok(welcome.role.expect("a version-2 welcome"))
        }
        Err(mrdome_protocol::client::ClientError::Refused { code, .. }) => Err(code),
        Err(err) => panic!("expected a welcome or a refusal, got {err}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_reloads_sessions_and_tokens_and_keeps_the_users_of_unchanged_ones() {
    use mrdome_protocol::{ErrorCode, Role};
    mrdome_tests::skip_without_gpu!();
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let config = tmp.path().join("mrdome.toml");
    let north =
        |token: &str| format!("[[sessions]]\nname = \"north\"\noperator_token = \"{token}\"\n");
    write_sessions(&config, &north("op-1"));
    let server = serve(tmp.path(), &config, &tmp.path().join("data")).await;
    let hello =
        Hello::new("north", "ann", KeyColor::new(0, 200, 60)).with_output(OutputFormat::Rgba8);
    let (mut ann, _) = Client::connect(&server.url(), hello)
        .await
        .expect("ann joins");
    assert_eq!(
        joined_as(&server, "south", None).await,
        Err(ErrorCode::UnknownSession)
    );

    // A new token for north, a new session, and a reload.
    write_sessions(
        &config,
        &format!("{}\n[[sessions]]\nname = \"south\"\n", north("op-2")),
    );
    let pid = server.child.id().to_string();
    let status = Command::new("kill")
        .args(["-HUP", &pid])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let deadline = SystemClock.now() + START_WITHIN;
    while !server.log().contains("configuration reloaded") {
        assert!(SystemClock.now() < deadline, "no reload: {}", server.log());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(
        server.log().contains(r#"added=["south"]"#),
        "{}",
        server.log()
    );

    // Ann was never dropped.
    ann.send(&ClientMessage::Ping { nonce: 5 })
        .await
        .expect("send");
    match next_event(&mut ann).await {
        ServerEvent::Message(ServerMessage::Pong { nonce: 5 }) => {}
        other => panic!("expected pong 5, got {other:?}"),
    }
    assert_eq!(joined_as(&server, "south", None).await, Ok(Role::Visitor));
    assert_eq!(
        joined_as(&server, "north", Some("op-2")).await,
        Ok(Role::Operator)
    );
    assert_eq!(
        joined_as(&server, "north", Some("op-1")).await,
        Ok(Role::Visitor)
    );

    // A config that does not parse changes nothing, and says so.
    std::fs::write(&config, "[[sessions]]\nname = ").expect("writes");
    Command::new("kill")
        .args(["-HUP", &pid])
        .status()
        .expect("kill runs");
    while !server.log().contains("was not reloaded") {
        assert!(SystemClock.now() < deadline, "no refusal: {}", server.log());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(joined_as(&server, "south", None).await, Ok(Role::Visitor));
}
