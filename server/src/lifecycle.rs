//! What the server tells whatever runs it: ready once the device and every session's scene are
//! up, alive as long as the render loop turns, a status line for operators, reloading, stopping,
//! the users and sessions it holds. One small trait, [`Lifecycle`]; [`Unsupervised`] (nothing
//! to tell) is the default, [`Systemd`] speaks `sd_notify` to a `Type=notify` unit, and
//! `agones::Agones` (the `agones` feature) the Agones SDK.
//!
//! The render thread itself calls [`Lifecycle::alive`], between frames and, with no frames, at
//! least every [`Lifecycle::alive_every`]: a timer elsewhere would go on pinging while a wedged
//! render thread served nobody.

use std::fmt;
use std::time::Duration;

use sd_notify::NotifyState;

/// What the render loop reports with each status: the users connected and the frames it
/// rendered per second since the last status.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub users: u64,
    pub fps: f64,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} users, {:.1} fps rendered", self.users, self.fps)
    }
}

/// The server's side of its supervisor: a service manager, an orchestrator, or nobody.
pub trait Lifecycle: Send + Sync + fmt::Debug {
    /// The render device and every session's scene are up: users may join.
    fn ready(&self);
    /// The render loop is turning. Called from the render thread.
    fn alive(&self);
    /// How often the render loop calls [`Lifecycle::alive`] at least, frames or none.
    fn alive_every(&self) -> Duration;
    /// Users and frame rate, about every [`STATUS_EVERY`]. Called from the render thread.
    fn status(&self, status: Status);
    /// The server is re-reading its configuration (SIGHUP); [`Lifecycle::ready`] follows
    /// when it has, whether or not the reload succeeded.
    fn reloading(&self);
    /// The server has begun to shut down.
    fn stopping(&self);
    /// How many users are connected now; told each time the number changes, in order.
    fn users(&self, _users: u64) {}
    /// The sessions served now, by name; told each time they change (serving starts, a
    /// reload, an allocation).
    fn sessions(&self, _names: &[String]) {}
}

/// How often the render loop reports its [`Status`].
pub const STATUS_EVERY: Duration = Duration::from_secs(5);

/// How often the render loop says it is alive where no watchdog asks for more.
pub const ALIVE_EVERY: Duration = Duration::from_secs(1);

/// Nobody supervises the server: nothing to tell.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unsupervised;

impl Lifecycle for Unsupervised {
    fn ready(&self) {}
    fn alive(&self) {}
    fn alive_every(&self) -> Duration {
        ALIVE_EVERY
    }
    fn status(&self, _: Status) {}
    fn reloading(&self) {}
    fn stopping(&self) {}
}

/// systemd's notify protocol (`sd_notify(3)`): `READY=1`, `WATCHDOG=1` from the render loop at
/// half the unit's `WatchdogSec`, `STATUS=` with users and frame rate, `STOPPING=1`. Outside a
/// `Type=notify` unit (no `NOTIFY_SOCKET`) every message is a no-op.
#[derive(Debug, Clone, Copy)]
pub struct Systemd {
    /// The unit's watchdog timeout (`WATCHDOG_USEC`), where it has one.
    watchdog: Option<Duration>,
}

impl Systemd {
    /// As the environment systemd started the process with says.
    pub fn from_env() -> Self {
        Self {
            watchdog: sd_notify::watchdog_enabled(),
        }
    }

    /// The unit's watchdog timeout, where it has one.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    fn send(state: &[NotifyState]) {
        if let Err(err) = sd_notify::notify(state) {
            tracing::warn!(cause = %err, "cannot notify the service manager");
        }
    }
}

impl Lifecycle for Systemd {
    fn ready(&self) {
        Self::send(&[NotifyState::Ready]);
    }

    fn alive(&self) {
        if self.watchdog.is_some() {
            Self::send(&[NotifyState::Watchdog]);
        }
    }

    fn alive_every(&self) -> Duration {
        // sd_watchdog_enabled(3): ping at half the timeout.
        self.watchdog.map_or(ALIVE_EVERY, |timeout| {
            (timeout / 2).clamp(Duration::from_millis(10), ALIVE_EVERY)
        })
    }

    fn status(&self, status: Status) {
        Self::send(&[NotifyState::Status(&status.to_string())]);
    }

    fn reloading(&self) {
        Self::send(&[NotifyState::Reloading]);
    }

    fn stopping(&self) {
        Self::send(&[NotifyState::Stopping]);
    }
}

/// The render loop's side: calls [`Lifecycle::alive`] once `alive_every` has passed and
/// [`Lifecycle::status`] once [`STATUS_EVERY`] has, counting the frames between.
#[derive(Debug)]
pub struct Heartbeat {
    lifecycle: std::sync::Arc<dyn Lifecycle>,
    last_alive: Option<std::time::Instant>,
    last_status: Option<std::time::Instant>,
    frames: u64,
}

impl Heartbeat {
    pub fn new(lifecycle: std::sync::Arc<dyn Lifecycle>) -> Self {
        Self {
            lifecycle,
            last_alive: None,
            last_status: None,
            frames: 0,
        }
    }

    /// The longest the render loop may wait for work before it must beat.
    pub fn wait(&self) -> Duration {
        self.lifecycle.alive_every()
    }

    /// Counts one rendered frame for the next status.
    pub fn rendered(&mut self) {
        self.frames += 1;
    }

    /// Tells the lifecycle what is due at `now`, with `users` connected.
    pub fn beat(&mut self, now: std::time::Instant, users: u64) {
        let due = |last: Option<std::time::Instant>, every: Duration| {
            last.is_none_or(|last| now.saturating_duration_since(last) >= every)
        };
        if due(self.last_alive, self.lifecycle.alive_every()) {
            self.lifecycle.alive();
            self.last_alive = Some(now);
        }
        match self.last_status {
            None => self.last_status = Some(now),
            Some(last) if due(Some(last), STATUS_EVERY) => {
                let seconds = now.saturating_duration_since(last).as_secs_f64();
                self.lifecycle.status(Status {
                    users,
                    fps: self.frames as f64 / seconds,
                });
                self.frames = 0;
                self.last_status = Some(now);
            }
            Some(_) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// What a lifecycle was told, in order.
    #[derive(Debug, Default)]
    struct Told(Mutex<Vec<String>>);

    impl Lifecycle for Told {
        fn ready(&self) {
            self.0.lock().expect("unpoisoned").push("ready".into());
        }
        fn alive(&self) {
            self.0.lock().expect("unpoisoned").push("alive".into());
        }
        fn alive_every(&self) -> Duration {
            Duration::from_millis(100)
        }
        fn status(&self, status: Status) {
            self.0.lock().expect("unpoisoned").push(status.to_string());
        }
        fn reloading(&self) {
            self.0.lock().expect("unpoisoned").push("reloading".into());
        }
        fn stopping(&self) {
            self.0.lock().expect("unpoisoned").push("stopping".into());
        }
    }

    #[test]
    #[allow(clippy::disallowed_methods)] // any instant will do: the beats are given their times
    fn a_heartbeat_tells_alive_at_its_interval_and_the_status_with_the_frame_rate() {
        let told = Arc::new(Told::default());
        let mut heart = Heartbeat::new(Arc::clone(&told) as Arc<dyn Lifecycle>);
        let start = std::time::Instant::now();
        let at = |ms: u64| start + Duration::from_millis(ms);
        heart.beat(at(0), 2);
        heart.beat(at(50), 2);
        heart.beat(at(100), 2);
        for _ in 0..75 {
            heart.rendered();
        }
        heart.beat(at(5_000), 3);
        heart.beat(at(5_010), 3);
        let told = told.0.lock().expect("unpoisoned").clone();
        assert_eq!(
            told,
            ["alive", "alive", "alive", "3 users, 15.0 fps rendered"]
        );
    }

    #[test]
    fn systemd_pings_at_half_its_watchdog_and_not_at_all_without_one() {
        let with = Systemd {
            watchdog: Some(Duration::from_secs(1)),
        };
        assert_eq!(with.alive_every(), Duration::from_millis(500));
        let long = Systemd {
            watchdog: Some(Duration::from_secs(30)),
        };
        assert_eq!(long.alive_every(), ALIVE_EVERY);
        let without = Systemd { watchdog: None };
        assert_eq!(without.alive_every(), ALIVE_EVERY);
    }
}
