//! The server as an Agones game server, against a mock SDK server (`mrdome-agones-mock`: tonic
//! serving the agones crate's own protos on 127.0.0.1) that records every call: Ready once the
//! device is up, Health at its interval from the render loop, an allocation's annotation
//! creating two sessions (a bad one refused on the game server, and nothing served from it),
//! the Counter `users` as visitors join and leave, the List `sessions`, and Shutdown only after
//! the last visitor has gone, the idle wait has passed and the server has drained. A wedged
//! render loop stops the Health pings.

use std::sync::Arc;
use std::time::Duration;

use mrdome_agones_mock::{Call, Mock, Recorded};
use mrdome_protocol::{Client, Hello, KeyColor, OutputFormat, Pose, ServerEvent};
use mrdome_server::allocation::SESSIONS_ANNOTATION;
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::{AgonesFile, Config, FileConfig};
use mrdome_server::lifecycle::Lifecycle;
use mrdome_server::server::RunningServer;
use mrdome_tests::{WedgingClock, demo_scene, next_event, repo_root, rgba_header};

const HEALTH_EVERY_S: f64 = 0.1;
const IDLE_S: f64 = 4.0;
const WAIT: Duration = Duration::from_secs(20);

/// A pod's configuration: no session of its own, Agones with quick pings and a short idle.
fn pod_config() -> Config {
    let file = FileConfig {
        sessions: Vec::new(),
        agones: Some(AgonesFile {
            health_every_s: HEALTH_EVERY_S,
            idle_shutdown_s: IDLE_S,
            max_sessions: 4,
        }),
        ..FileConfig::default()
    };
    file.validate().expect("a pod's configuration is valid")
}

/// Starts the mock (the Fleet's Counter and List declared) and a server under it on `clock`.
async fn start(clock: Arc<dyn Clock>) -> (Mock, RunningServer, mrdome_server::agones::Allocations) {
    let mock = Mock::start(&[("users", 0)], &[("sessions", 0)])
        .await
        .expect("the mock SDK server starts");
    let config = pod_config();
    let settings = config.agones.expect("an [agones] table");
    let (lifecycle, allocations) =
        mrdome_server::agones::connect(Some(mock.port()), settings, config.max_users)
            .await
            .expect("the SDK connects");
    let server = mrdome_server::server::start_supervised(
        "127.0.0.1:0".parse().expect("an address"),
        config,
        demo_scene(),
        clock,
        lifecycle as Arc<dyn Lifecycle>,
    )
    .await
    .expect("the server starts");
    (mock, server, allocations)
}

async fn wait_for(mock: &Mock, what: &str, matches: impl Fn(&Call) -> bool) -> Recorded {
    match mock.wait_for(WAIT, matches).await {
        Ok(found) => found,
        Err(calls) => panic!("no {what} within {WAIT:?}; the calls: {calls:#?}"),
    }
}

/// The first call `matches` accepts, with its place among the calls.
fn first(calls: &[Recorded], matches: impl Fn(&Call) -> bool) -> (usize, &Recorded) {
    calls
        .iter()
        .enumerate()
        .find(|(_, r)| matches(&r.call))
        .unwrap_or_else(|| panic!("no such call in {calls:#?}"))
}

fn users_set_to(count: i64) -> impl Fn(&Call) -> bool {
    move |call| matches!(call, Call::UpdateCounter { name, count: Some(c), .. } if name == "users" && *c == count)
}

/// A visitor of `session` with `token`, one rendered frame in and out.
async fn visit(server: &RunningServer, session: &str, token: &str, key: [u8; 3]) -> Client {
    let mut hello = Hello::new(session, "visitor", KeyColor::new(key[0], key[1], key[2]))
        .with_output(OutputFormat::Rgba8);
    hello.token = Some(token.to_owned());
    let (mut client, _) = Client::connect(&server.ws_url(), hello)
        .await
        .expect("joins the allocated session");
    let (width, height) = (64, 48);
    let pose = Pose::look_at(
        [0.0, 1.5, 2.5],
        [0.0, 0.8, 0.0],
        mrdome_protocol::Intrinsics::from_vertical_fov(width, height, 60.0),
    )
    .expect("a pose");
    let video = [key[0], key[1], key[2], 255].repeat((width * height) as usize);
    client
        .send_frame(&rgba_header(1, pose, (width, height)), &video)
        .await
        .expect("sends");
    loop {
        match next_event(&mut client).await {
            ServerEvent::Frame(frame) => {
                assert_eq!((frame.header.width, frame.header.height), (width, height));
                return client;
            }
            ServerEvent::Message(_) => {}
            other => panic!("expected a rendered frame, got {other:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agones_game_server_is_ready_healthy_allocated_counted_and_shut_down_in_order() {
    mrdome_tests::skip_without_gpu!();
    let (mock, server, allocations) = start(Arc::new(SystemClock)).await;
    let watching = tokio::spawn(allocations.run(Arc::clone(&server.state)));
    let ready = wait_for(&mock, "Ready", |c| *c == Call::Ready).await;
    assert_eq!(mock.state(), "Ready");
    assert_eq!(mock.counter("users").map(|c| c.capacity), Some(16));
    assert_eq!(mock.list("sessions").map(|l| l.capacity), Some(4));

    // Health, from the render loop, at about its interval.
    let from = mock.calls().len();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let pings = mock.calls()[from..]
        .iter()
        .filter(|r| r.call == Call::Health)
        .count();
    assert!(
        (5..=15).contains(&pings),
        "{pings} Health pings in 1 s at 0.1 s"
    );

    // An allocation whose annotation is not sessions: said on the game server, nothing hosted,
    // and the name the allocation put in the List taken out again.
    mock.allocate(
        &[(
            SESSIONS_ANNOTATION,
            "[{\"name\": \"north\", \"colour\": 1}]",
        )],
        &[("sessions", "north")],
    );
    wait_for(&mock, "the error annotation", |c| {
        matches!(c, Call::SetAnnotation(key, value) if key == "mrdome-error" && value.contains("unknown field `colour`"))
    })
    .await;
    wait_for(&mock, "north unlisted", |c| {
        *c == Call::RemoveListValue("sessions".into(), "north".into())
    })
    .await;
    assert!(server.state.worlds().is_empty());

    // The allocation names two sessions: both are hosted, through the reload's path.
    let scene = repo_root().join("scenes/demo-dome.json");
    let sessions = serde_json::json!([
        {"name": "north", "scene": scene, "token": "north-visitors"},
        {"name": "south", "scene": scene, "token": "south-visitors", "operator_token": "south-op"},
    ]);
    // The allocation lists one of them itself, as deploy/k8s's does; the server the other.
    mock.allocate(
        &[(SESSIONS_ANNOTATION, &sessions.to_string())],
        &[("sessions", "north")],
    );
    wait_for(&mock, "south listed", |c| {
        *c == Call::AddListValue("sessions".into(), "south".into())
    })
    .await;
    let mut listed = mock.list("sessions").expect("the list").values;
    listed.sort();
    assert_eq!(listed, ["north", "south"]);
    assert_eq!(server.state.worlds().len(), 2);
    assert!(
        !mock
            .calls()
            .iter()
            .any(|r| r.call == Call::AddListValue("sessions".into(), "north".into())),
        "north was listed already"
    );

    // Visitors join both; the Counter follows them in and out.
    let north = visit(&server, "north", "north-visitors", [0, 200, 60]).await;
    let south = visit(&server, "south", "south-visitors", [210, 0, 190]).await;
    wait_for(&mock, "users 2", users_set_to(2)).await;

    // A reload of the pod's configuration (SIGHUP), which names no session, keeps both, users
    // and all.
    let reloaded = mrdome_server::server::reload(&server.state, || Ok(pod_config()))
        .await
        .expect("reloads");
    assert_eq!(reloaded.kept, ["north", "south"]);
    assert!(reloaded.removed.is_empty(), "{:?}", reloaded.removed);
    let users: Vec<usize> = server
        .state
        .worlds()
        .iter()
        .map(|w| w.user_count())
        .collect();
    assert_eq!(users, [1, 1], "each session keeps its visitor");
    drop(north);
    wait_for(&mock, "users 1", users_set_to(1)).await;
    drop(south);
    let empty = wait_for(&mock, "users 0", users_set_to(0)).await;

    // Idle for IDLE_S: the server drains and then calls Shutdown; its task ends.
    let shutdown = wait_for(&mock, "Shutdown", |c| *c == Call::Shutdown).await;
    assert!(
        shutdown.at >= empty.at + Duration::from_secs_f64(IDLE_S),
        "Shutdown {:?} after the last visitor left",
        shutdown.at - empty.at
    );
    tokio::time::timeout(WAIT, watching)
        .await
        .expect("the watch ends")
        .expect("the watch task")
        .expect("the watch");
    assert!(
        server.state.stop.is_cancelled(),
        "the server stopped itself"
    );
    tokio::time::timeout(WAIT, server.stop())
        .await
        .expect("the server has stopped")
        .expect("and cleanly");
    assert_eq!(mock.state(), "Shutdown");

    // The order, call by call.
    let calls = mock.calls();
    let (capacity, _) = first(&calls, |c| {
        matches!(
            c,
            Call::UpdateCounter {
                capacity: Some(16),
                ..
            }
        )
    });
    let (readied, _) = first(&calls, |c| *c == Call::Ready);
    let (north_listed, _) = first(&calls, |c| {
        *c == Call::AddListValue("sessions".into(), "south".into())
    });
    let (one, _) = first(&calls, users_set_to(1));
    let (two, _) = first(&calls, users_set_to(2));
    let (zero, _) = first(&calls, users_set_to(0));
    let (shut, _) = first(&calls, |c| *c == Call::Shutdown);
    assert!(
        capacity < readied && readied < north_listed && north_listed < one,
        "{calls:#?}"
    );
    assert!(one < two && two < zero && zero < shut, "{calls:#?}");
    assert_eq!(
        shut,
        calls.len() - 1,
        "Shutdown is the last call: {calls:#?}"
    );
    assert_eq!(calls.iter().filter(|r| r.call == Call::Ready).count(), 1);
    assert!(ready.at <= shutdown.at);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wedged_render_loop_stops_the_agones_health_pings() {
    mrdome_tests::skip_without_gpu!();
    let clock = Arc::new(WedgingClock::default());
    let (mock, server, _allocations) = start(Arc::clone(&clock) as Arc<dyn Clock>).await;
    let pings = || {
        mock.calls()
            .iter()
            .filter(|r| r.call == Call::Health)
            .count()
    };
    wait_for(&mock, "Health", |c| *c == Call::Health).await;
    clock.hold(true);
    // One may have been on its way.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let wedged = pings();
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        pings() <= wedged + 1,
        "{} pings while wedged",
        pings() - wedged
    );
    clock.hold(false);
    let freed = pings();
    let deadline = SystemClock.now() + WAIT;
    while pings() < freed + 3 {
        assert!(SystemClock.now() < deadline, "no pings once freed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.stop().await.expect("stops");
}
