//! The server as its systemd unit runs it, and its side of the unit's supervision.
//!
//! `deploy/mrdome.service` is read for its working directory, command line, environment,
//! `Type` and `WatchdogSec`; the repository's `scenes/` and `deploy/mrdome.toml` are laid out
//! where the unit's comments say, under a temporary root; the command runs there with a notify
//! socket of the test's, which must hear `READY=1`, `WATCHDOG=1`, `STATUS=` and, on SIGTERM,
//! `STOPPING=1`, while every shipped session serves. In process, a render thread wedged in its
//! clock must stop the pings, and they must come back when it is freed.

use std::collections::HashMap;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use mrdome_protocol::{Client, Hello, Intrinsics, KeyColor, OutputFormat, Pose, ServerEvent};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::lifecycle::{Lifecycle, Status};
use mrdome_tests::{WedgingClock, demo_scene, next_event, repo_root};

use crate::served::Served;

/// What a unit file's `[Service]` section says, key by key (a repeated key, such as
/// `Environment`, keeps every value).
fn service_section(unit: &str) -> HashMap<String, Vec<String>> {
    let mut keys: HashMap<String, Vec<String>> = HashMap::new();
    let mut in_service = false;
    for line in unit.lines().map(str::trim) {
        if line.starts_with('[') {
            in_service = line == "[Service]";
        } else if in_service
            && !line.starts_with('#')
            && let Some((key, value)) = line.split_once('=')
        {
            keys.entry(key.to_owned())
                .or_default()
                .push(value.to_owned());
        }
    }
    keys
}

/// `path` (absolute, as the unit names it) under `root`.
fn under(root: &Path, path: &str) -> PathBuf {
    root.join(path.trim_start_matches('/'))
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("makes the directory");
    for entry in std::fs::read_dir(from).expect("reads the directory") {
        let entry = entry.expect("an entry");
        let target = to.join(entry.file_name());
        if entry.file_type().expect("a file type").is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).expect("copies a file");
        }
    }
}

/// Datagrams on the notify socket, each split into its `KEY=value` lines, until `want` says
/// the list is complete or `within` passes.
fn notifications(
    socket: &UnixDatagram,
    within: Duration,
    mut want: impl FnMut(&[String]) -> bool,
) -> Vec<String> {
    let deadline = SystemClock.now() + within;
    let mut heard = Vec::new();
    let mut buffer = [0u8; 4096];
    while !want(&heard) {
        let left = deadline.saturating_duration_since(SystemClock.now());
        assert!(
            !left.is_zero(),
            "not all heard within {within:?}: {heard:?}"
        );
        socket.set_read_timeout(Some(left)).expect("a timeout");
        if let Ok(n) = socket.recv(&mut buffer) {
            let text = String::from_utf8_lossy(&buffer[..n]);
            heard.extend(text.lines().map(str::to_owned));
        }
    }
    heard
}

fn count(heard: &[String], line: &str) -> usize {
    heard.iter().filter(|l| *l == line).count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_unit_serves_every_shipped_session_from_its_own_paths_and_tells_systemd() {
    mrdome_tests::skip_without_gpu!();
    let unit = std::fs::read_to_string(repo_root().join("deploy/mrdome.service")).expect("unit");
    let service = service_section(&unit);
    let one = |key: &str| -> &str {
        match service.get(key).map(Vec::as_slice) {
            Some([value]) => value,
            other => panic!("the unit should set {key} once, has {other:?}"),
        }
    };
    assert_eq!(one("Type"), "notify");
    let watchdog_s: u64 = one("WatchdogSec").parse().expect("WatchdogSec in seconds");

    // The layout the unit's comments ask for, under a temporary root.
    let root = tempfile::tempdir().expect("a temporary root");
    let work = under(root.path(), one("WorkingDirectory"));
    copy_dir(&repo_root().join("scenes"), &work.join("scenes"));
    let exec: Vec<&str> = one("ExecStart").split_whitespace().collect();
    let config_at = exec
        .iter()
        .position(|a| *a == "--config")
        .expect("--config")
        + 1;
    let config = under(root.path(), exec[config_at]);
    std::fs::create_dir_all(config.parent().expect("a directory")).expect("makes /etc/mrdome");
    std::fs::copy(repo_root().join("deploy/mrdome.toml"), &config).expect("copies the config");

    let notify = root.path().join("notify.sock");
    let socket = UnixDatagram::bind(&notify).expect("binds the notify socket");
    let mut command = Served::command();
    for arg in &exec[1..] {
        if arg.starts_with('/') {
            command.arg(under(root.path(), arg));
        } else {
            command.arg(arg);
        }
    }
    // The shipped config listens on 8080; the test takes any free port.
    command.args(["--listen", "127.0.0.1:0"]).current_dir(&work);
    for assignment in &service["Environment"] {
        let (key, value) = assignment.split_once('=').expect("KEY=value");
        match key {
            // The test's own private runtime directory stands for /run/mrdome.
            "XDG_RUNTIME_DIR" | "RUST_LOG" => {}
            _ if value.starts_with('/') => {
                command.env(key, under(root.path(), value));
            }
            _ => {
                command.env(key, value);
            }
        }
    }
    command
        .env("NOTIFY_SOCKET", &notify)
        .env("WATCHDOG_USEC", (watchdog_s * 1_000_000).to_string());
    let mut served = Served::spawn(command).await;

    // Every shipped session serves a frame of its scene.
    for session in ["demo", "museum"] {
        let hello = Hello::new(session, "kiosk", KeyColor::new(0, 200, 60))
            .with_output(OutputFormat::Rgba8);
        let (mut client, _) = Client::connect(&served.url(), hello)
            .await
            .unwrap_or_else(|err| panic!("joins {session}: {err}: {}", served.log()));
        let pose = Pose::look_at(
            [0.0, 1.2, 2.6],
            [0.0, 0.35, 0.0],
            Intrinsics::from_vertical_fov(64, 48, 60.0),
        )
        .expect("a pose");
        let video = vec![128u8; 64 * 48 * 4];
        let header = mrdome_tests::rgba_header(1, pose, (64, 48));
        client.send_frame(&header, &video).await.expect("sends");
        assert!(
            matches!(next_event(&mut client).await, ServerEvent::Frame(_)),
            "{session} renders"
        );
        client.close().await.expect("closes");
    }

    // READY once; the render loop's pings (which may start before it) and, within its
    // period, a status.
    let heard = notifications(&socket, Duration::from_secs(15), |heard| {
        count(heard, "WATCHDOG=1") >= 2 && heard.iter().any(|l| l.starts_with("STATUS="))
    });
    assert_eq!(count(&heard, "READY=1"), 1, "{heard:?}");
    let status = heard
        .iter()
        .find(|l| l.starts_with("STATUS="))
        .expect("a status");
    assert!(
        status.contains("users") && status.contains("fps"),
        "{status}"
    );

    // SIGTERM: STOPPING=1, and a clean exit.
    let pid = served.child.id().to_string();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill runs");
    assert!(killed.success());
    notifications(&socket, Duration::from_secs(15), |heard| {
        heard.iter().any(|l| l == "STOPPING=1")
    });
    let exit = served.child.wait().expect("the server exits");
    assert!(exit.success(), "{exit}: {}", served.log());
}

/// Counts what the server tells it.
#[derive(Debug, Default)]
struct Supervisor {
    ready: Mutex<u32>,
    alive: Mutex<u32>,
}

impl Supervisor {
    fn alive(&self) -> u32 {
        *self.alive.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Lifecycle for Supervisor {
    fn ready(&self) {
        *self.ready.lock().unwrap_or_else(PoisonError::into_inner) += 1;
    }
    fn alive(&self) {
        *self.alive.lock().unwrap_or_else(PoisonError::into_inner) += 1;
    }
    fn alive_every(&self) -> Duration {
        Duration::from_millis(20)
    }
    fn status(&self, _: Status) {}
    fn reloading(&self) {}
    fn stopping(&self) {}
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wedged_render_thread_stops_its_pings_and_they_resume_when_it_turns_again() {
    mrdome_tests::skip_without_gpu!();
    let clock = Arc::new(WedgingClock::default());
    let supervisor = Arc::new(Supervisor::default());
    let server = mrdome_server::server::start_supervised(
        "127.0.0.1:0".parse().expect("an address"),
        mrdome_server::config::Config::default(),
        demo_scene(),
        Arc::clone(&clock) as Arc<dyn Clock>,
        Arc::clone(&supervisor) as Arc<dyn Lifecycle>,
    )
    .await
    .expect("the server starts");
    assert_eq!(*supervisor.ready.lock().expect("ready"), 1);

    // Idle, the render loop pings every 20 ms.
    let wait_for = |more: u32| {
        let supervisor = Arc::clone(&supervisor);
        async move {
            let from = supervisor.alive();
            let deadline = SystemClock.now() + Duration::from_secs(10);
            while supervisor.alive() < from + more {
                assert!(SystemClock.now() < deadline, "no {more} pings in 10 s");
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        }
    };
    wait_for(5).await;

    // Wedged, it pings no more (one may have been on its way).
    clock.hold(true);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let wedged = supervisor.alive();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        supervisor.alive() <= wedged + 1,
        "{} pings while wedged",
        supervisor.alive() - wedged
    );
    clock.hold(false);
    wait_for(5).await;
    server.stop().await.expect("stops");
}
