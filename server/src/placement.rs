//! Which render device draws each session: the policy, the load it reads, and the table it
//! fills.
//!
//! A session (a world) is drawn on one device, so that its renderer and its users' targets are
//! made once and its users' frames share one fair queue. [`choose`] is the policy, a pure
//! function of what each device measured: of the devices up, the one whose render thread was
//! least busy ([`LoadMeter`]: its time on frames over the time passed, over the last one to two
//! [`WINDOW`]s), in steps of [`LOAD_STEP`] so that noise in the measure does not decide; ties
//! go to the device with the fewest users, then the fewest sessions, then the lowest index.
//! [`Placements`] is the table of where each session is, which the router
//! (`crate::devices`) fills and changes and each render thread reads.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use crate::world::WorldId;

use crate::under_load::WINDOW;

/// Loads closer than this are the same load to [`choose`].
pub const LOAD_STEP: f64 = 0.05;

/// What [`choose`] knows of one device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Whether it can take a session now (not lost).
    pub up: bool,
    /// Its render thread's busy fraction ([`LoadMeter::fraction`]), 0 to 1.
    pub busy: f64,
    /// Users of the sessions on it.
    pub users: usize,
    /// Sessions on it.
    pub sessions: usize,
}

/// `busy` in whole [`LOAD_STEP`]s; a measure that is not a number counts as fully busy.
fn steps(busy: f64) -> u32 {
    let busy = if busy.is_nan() {
        1.0
    } else {
        busy.clamp(0.0, 1.0)
    };
    (busy / LOAD_STEP).round() as u32
}

/// The device to put a session on: the index into `devices` of the least loaded one that is
/// up (ties: fewest users, fewest sessions, lowest index); `None` when none is up.
pub fn choose(devices: &[Candidate]) -> Option<usize> {
    devices
        .iter()
        .enumerate()
        .filter(|(_, d)| d.up)
        .min_by_key(|(i, d)| (steps(d.busy), d.users, d.sessions, *i))
        .map(|(i, _)| i)
}

/// A render thread's busy fraction over the last one to two [`WINDOW`]s: the time it spent on
/// frames (what `under_load` reads too) over the time that passed. Windows follow each other
/// from the first frame on, whether frames come or not, so an idle device reads idle within
/// two windows.
#[derive(Debug, Clone, Default)]
pub struct LoadMeter {
    /// When the first window began: as the first frame did.
    origin: Option<Instant>,
    /// The latest two windows with frames: each one's number from the origin and the time
    /// spent on frames in it, the later first.
    windows: [(u64, Duration); 2],
}

impl LoadMeter {
    pub fn new() -> Self {
        Self::default()
    }

    /// The number of the window `now` falls in.
    fn window(origin: Instant, now: Instant) -> u64 {
        let since = now.saturating_duration_since(origin).as_nanos();
        u64::try_from(since / WINDOW.as_nanos()).unwrap_or(u64::MAX)
    }

    /// One frame ended at `now`, having taken `busy` of the thread.
    pub fn record(&mut self, now: Instant, busy: Duration) {
        let origin = *self
            .origin
            .get_or_insert_with(|| now.checked_sub(busy).unwrap_or(now));
        let at = Self::window(origin, now);
        if self.windows[0].0 == at {
            self.windows[0].1 += busy;
        } else {
            self.windows = [(at, busy), self.windows[0]];
        }
    }

    /// The share of the time since the previous window began that went on frames, at `now`:
    /// 0 before any frame, at most 1.
    pub fn fraction(&self, now: Instant) -> f64 {
        let Some(origin) = self.origin else {
            return 0.0;
        };
        let at = Self::window(origin, now);
        let spent: Duration = self
            .windows
            .iter()
            .filter(|(window, _)| *window == at || window.saturating_add(1) == at)
            .map(|(_, spent)| *spent)
            .sum();
        let from = at.saturating_sub(1);
        let start = origin
            + Duration::from_nanos(
                u64::try_from(WINDOW.as_nanos())
                    .unwrap_or(u64::MAX)
                    .saturating_mul(from),
            );
        let elapsed = now.saturating_duration_since(start);
        if elapsed.is_zero() {
            return if spent.is_zero() { 0.0 } else { 1.0 };
        }
        (spent.as_secs_f64() / elapsed.as_secs_f64()).min(1.0)
    }
}

/// Where each session is drawn: world id to device index. Its lock is held while a frame is
/// routed and while sessions move, so no frame is queued on a device its session has left.
#[derive(Debug, Default)]
pub struct Placements {
    table: Mutex<HashMap<WorldId, usize>>,
}

impl Placements {
    pub fn new() -> Self {
        Self::default()
    }

    /// The table, locked.
    pub fn lock(&self) -> MutexGuard<'_, HashMap<WorldId, usize>> {
        self.table.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The device world `world` is drawn on, once it is placed.
    pub fn device_of(&self, world: WorldId) -> Option<usize> {
        self.lock().get(&world).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    fn device(busy: f64, users: usize, sessions: usize) -> Candidate {
        Candidate {
            up: true,
            busy,
            users,
            sessions,
        }
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn the_least_busy_device_up_is_chosen() {
        assert_eq!(
            choose(&[device(0.6, 1, 1), device(0.2, 4, 3), device(0.4, 0, 0)]),
            Some(1)
        );
        let lost = Candidate {
            up: false,
            ..device(0.0, 0, 0)
        };
        assert_eq!(choose(&[lost, device(0.9, 8, 2)]), Some(1));
        assert_eq!(choose(&[lost, lost]), None);
        assert_eq!(choose(&[]), None);
    }

    #[test]
    fn loads_within_a_step_tie_and_fewer_users_then_sessions_then_the_lower_index_win() {
        // 0.31 and 0.29 are one load: the device with fewer users wins.
        assert_eq!(choose(&[device(0.31, 1, 1), device(0.29, 3, 1)]), Some(0));
        assert_eq!(choose(&[device(0.0, 2, 2), device(0.0, 2, 1)]), Some(1));
        assert_eq!(choose(&[device(0.0, 0, 0), device(0.0, 0, 0)]), Some(0));
        // A step apart is a difference.
        assert_eq!(choose(&[device(0.31, 0, 0), device(0.2, 9, 9)]), Some(1));
    }

    #[test]
    fn a_measure_out_of_range_or_not_a_number_is_clamped() {
        assert_eq!(
            choose(&[device(f64::NAN, 0, 0), device(0.95, 5, 5)]),
            Some(1)
        );
        assert_eq!(choose(&[device(7.0, 0, 0), device(1.0, 5, 5)]), Some(0));
        assert_eq!(choose(&[device(-3.0, 5, 5), device(0.0, 0, 0)]), Some(1));
    }

    #[test]
    fn sessions_placed_one_by_one_spread_over_idle_devices() {
        let mut devices = [device(0.0, 0, 0); 3];
        let mut placed = Vec::new();
        for users in [2, 1, 1, 3] {
            let Some(chosen) = choose(&devices) else {
                panic!("a device is up")
            };
            devices[chosen].users += users;
            devices[chosen].sessions += 1;
            placed.push(chosen);
        }
        // The fourth goes where one user is, beside the others' two.
        assert_eq!(placed, [0, 1, 2, 1]);
    }

    #[test]
    fn the_meter_reads_the_busy_share_of_the_last_windows_and_falls_when_idle() {
        let start = ManualClock::new().now();
        let mut meter = LoadMeter::new();
        assert_eq!(meter.fraction(start), 0.0);
        // 25 ms frames every 50 ms for two seconds: half busy.
        let mut now = start;
        for _ in 0..40 {
            now += 25 * MS;
            meter.record(now, 25 * MS);
            now += 25 * MS;
        }
        let half = meter.fraction(now);
        assert!((half - 0.5).abs() < 0.05, "{half}");
        // Half a second with nothing: a third of the last second and a half.
        let idle = meter.fraction(now + WINDOW / 2);
        assert!((idle - 0.33).abs() < 0.05, "{idle}");
        // Two windows with nothing: idle, and busy again from the next frame.
        assert_eq!(meter.fraction(now + 2 * WINDOW), 0.0);
        meter.record(now + 2 * WINDOW + 10 * MS, 10 * MS);
        assert!(meter.fraction(now + 2 * WINDOW + 10 * MS) > 0.0);
        // Busy all the time: 1, never more.
        let mut busy = LoadMeter::new();
        let mut now = start;
        for _ in 0..30 {
            now += 100 * MS;
            busy.record(now, 120 * MS);
        }
        assert_eq!(busy.fraction(now), 1.0);
    }

    #[test]
    fn the_table_says_where_each_world_is() {
        let placements = Placements::new();
        assert_eq!(placements.device_of(7), None);
        placements.lock().insert(7, 1);
        assert_eq!(placements.device_of(7), Some(1));
    }
}
