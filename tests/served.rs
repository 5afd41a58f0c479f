//! The `mrdome` command run as a process of its own, for the tests that kill it, signal it, or
//! run it as its systemd unit would: started, its log read to the end (the last lines kept for
//! a failure's message), its address taken from its "serving" line, ready once `/readyz` says
//! so; killed when dropped.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use mrdome_server::clock::{Clock, SystemClock};
use mrdome_tests::http_get_at;

/// The `mrdome` command, built from `tools/src/main.rs` for the tests (`tests/Cargo.toml`).
pub const MRDOME: &str = env!("CARGO_BIN_EXE_mrdome-under-test");
/// How long a start may take, device and all.
pub const START_WITHIN: Duration = Duration::from_secs(60);
/// Log lines kept from a server, for a failure's message.
const LOG_LINES: usize = 40;

/// A running `mrdome serve`; killed when dropped.
pub struct Served {
    pub child: Child,
    pub addr: SocketAddr,
    log: Arc<Mutex<VecDeque<String>>>,
}

impl Served {
    /// The `mrdome` command with the log settings these tests read; the caller adds `serve`
    /// and its arguments.
    pub fn command() -> Command {
        let mut command = Command::new(MRDOME);
        command
            .env("RUST_LOG", "info,wgpu_hal=warn,wgpu_core=warn,naga=warn")
            .env("NO_COLOR", "1");
        command
    }

    /// Runs `command` (a `mrdome serve`) and waits until it is ready.
    pub async fn spawn(mut command: Command) -> Self {
        let mut child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|err| panic!("cannot run {MRDOME}: {err}"));
        let stderr = child.stderr.take().expect("stderr is piped");
        let log = Arc::new(Mutex::new(VecDeque::new()));
        let (addr_tx, addr_rx) = tokio::sync::oneshot::channel();
        let lines = Arc::clone(&log);
        // Reads the log to its end, so the server never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut addr_tx = Some(addr_tx);
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let line = strip_ansi(&line);
                if let Some(addr) = serving_addr(&line)
                    && let Some(tx) = addr_tx.take()
                {
                    tx.send(addr).ok();
                }
                let mut lines = lines.lock().unwrap_or_else(PoisonError::into_inner);
                if lines.len() == LOG_LINES {
                    lines.pop_front();
                }
                lines.push_back(line);
            }
        });
        let mut served = Self {
            child,
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            log,
        };
        match tokio::time::timeout(START_WITHIN, addr_rx).await {
            Ok(Ok(addr)) => served.addr = addr,
            _ => panic!("the server logged no address: {}", served.log()),
        }
        let deadline = SystemClock.now() + START_WITHIN;
        loop {
            if let Ok((200, _)) = http_get_at(served.addr, "/readyz").await {
                return served;
            }
            if let Ok(Some(status)) = served.child.try_wait() {
                panic!("the server exited ({status}): {}", served.log());
            }
            assert!(SystemClock.now() < deadline, "not ready: {}", served.log());
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    pub fn url(&self) -> String {
        format!("ws://{}/ws", self.addr)
    }

    /// SIGKILL: no shutdown, no flush, no goodbye.
    pub fn kill(&mut self) {
        self.child.kill().expect("the server can be killed");
        self.child.wait().expect("the server is reaped");
    }

    /// The last lines it logged.
    pub fn log(&self) -> String {
        let lines = self.log.lock().unwrap_or_else(PoisonError::into_inner);
        lines.iter().cloned().collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.kill();
        }
    }
}

/// `line` without ANSI colour sequences.
fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // ESC [ parameters... final letter
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The address in `mrdome serve`'s "serving" line.
fn serving_addr(line: &str) -> Option<SocketAddr> {
    if !line.contains("serving") {
        return None;
    }
    let rest = &line[line.find("addr=")? + "addr=".len()..];
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == ':'))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}
