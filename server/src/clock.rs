//! The server's one source of wall-clock time. Sessions (the frame-rate and environment token
//! buckets, each frame's arrival time, the stage times they measure) and the render thread (the
//! queue stage, the colour transfer's smoothing, the live environment light, the people's
//! silhouette ages, the fire's show time) read the [`Clock`] the server state was made with,
//! never `Instant::now()`: [`SystemClock`] when serving, a [`ManualClock`] that moves only when
//! told in tests.

use std::fmt::Debug;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Where the server reads the time. Monotonic, like [`Instant`].
pub trait Clock: Debug + Send + Sync {
    /// The time now.
    fn now(&self) -> Instant;

    /// How long since `earlier` (zero when `earlier` is later than now).
    fn since(&self, earlier: Instant) -> Duration {
        self.now().saturating_duration_since(earlier)
    }
}

/// The machine's monotonic clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    #[allow(clippy::disallowed_methods)] // The one place the server reads the real clock.
    fn now(&self) -> Instant {
        Instant::now()
    }
}

/// A clock that stands still until [`ManualClock::advance`] moves it: rate limits and
/// smoothing tested in microseconds, without sleeping.
#[derive(Debug, Clone)]
pub struct ManualClock {
    now: Arc<Mutex<Instant>>,
}

impl ManualClock {
    /// A clock standing at the machine's time now; clones share the time.
    pub fn new() -> Self {
        Self {
            now: Arc::new(Mutex::new(SystemClock.now())),
        }
    }

    /// Moves the clock (and every clone of it) forward by `by`.
    pub fn advance(&self, by: Duration) {
        *self.now.lock().unwrap_or_else(PoisonError::into_inner) += by;
    }

    /// Sets the clock to `at`, earlier or later. Each reader still sees its own readings go
    /// forward where the caller gives it the times it once read: a replay sets each reading
    /// as it was recorded, interleaved across the threads that read them.
    pub fn set(&self, at: Instant) {
        *self.now.lock().unwrap_or_else(PoisonError::into_inner) = at;
    }
}

impl Default for ManualClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        *self.now.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// A token bucket: `rate` takes a second, up to `burst` saved up. For a rate cap that lets a
/// client sending at exactly the cap through despite its jitter, and a handshake rate.
#[derive(Debug)]
pub struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl TokenBucket {
    /// `rate` a second with a burst of a quarter second's worth, at least 3.
    pub fn for_rate(rate: f64) -> Self {
        Self::new(rate, (rate / 4.0).max(3.0))
    }

    /// `rate` a second, up to `burst` at once; full at first.
    pub fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            last: None,
        }
    }

    /// Takes a token at `now`, if there is one.
    pub fn take(&mut self, now: Instant) -> bool {
        if let Some(last) = self.last {
            let elapsed = now.saturating_duration_since(last).as_secs_f64();
            self.tokens = (self.tokens + elapsed * self.rate).min(self.burst);
        }
        self.last = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_advanced_and_clones_share_it() {
        let clock = ManualClock::new();
        let twin = clock.clone();
        let t0 = clock.now();
        assert_eq!(clock.now(), t0);
        twin.advance(Duration::from_millis(250));
        assert_eq!(clock.since(t0), Duration::from_millis(250));
        assert_eq!(clock.since(t0 + Duration::from_secs(1)), Duration::ZERO);
    }

    #[test]
    fn the_system_clock_does_not_go_back() {
        let t0 = SystemClock.now();
        assert!(SystemClock.now() >= t0);
    }
}
