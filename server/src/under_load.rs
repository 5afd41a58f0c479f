//! Quality under load: while the render thread is behind, frames get cheaper before any is
//! dropped, within each scene's limits ([`mrdome_model::scene::UnderLoad`]), and they get their
//! full quality back once it has caught up.
//!
//! The render thread is one resource shared by every user, so there is one [`Level`] for all of
//! them: level `n` lets each frame's colour statistics sample every `stride * 2^n`-th pixel, up
//! to its scene's `max_stride`. The statistics are the knob because their cost is a fixed share
//! of every frame (they read the whole frame) and their error is measured against the f64
//! reference at each stride (`mrdome bench color`).
//!
//! [`UnderLoad`] decides once a [`WINDOW`] from the render thread's own measure of itself: the
//! time it spent on frames over the time that passed. At or above [`BEHIND`] the thread has no
//! slack left, and frames start to wait on each other: one level coarser, where any frame of
//! the window could still get cheaper. Back one level only when the load measured at this
//! level, scaled by what a frame cost at the finer level against this one, predicts no more
//! than [`CAUGHT_UP`]: so a steady load that needed the coarser level stays there, rather than
//! stepping back and forth.

use std::time::{Duration, Instant};

/// How often the level is reconsidered.
pub const WINDOW: Duration = Duration::from_secs(1);

/// The share of a window the render thread spent on frames at which it is behind.
pub const BEHIND: f64 = 0.9;

/// The share of a window the finer level is predicted to take at which it is restored.
pub const CAUGHT_UP: f64 = 0.75;

/// The coarsest level: 2^6 = 64, the protocol's largest stride.
pub const MAX_LEVEL: u32 = 6;

/// How much coarser than asked frames are drawn: 0 as asked.
pub type Level = u32;

/// The stride a frame's colour statistics sample at: the `asked` stride (the scene's, or the
/// user's own) made `2^level` times coarser, but never past the scene's `max_stride`, nor finer
/// than asked.
pub fn stride(asked: u32, level: Level, max_stride: u32) -> u32 {
    let coarser = asked.saturating_mul(1 << level.min(MAX_LEVEL));
    coarser.min(max_stride).max(asked)
}

/// A change of level, for the log and the metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Change {
    pub from: Level,
    pub to: Level,
    /// The share of the window the render thread spent on frames.
    pub load: f64,
}

/// The render thread's level, and what it has measured.
#[derive(Debug, Clone)]
pub struct UnderLoad {
    level: Level,
    window: Option<Window>,
    /// The mean time a frame took at each level, as last measured there.
    cost: [Option<f64>; MAX_LEVEL as usize + 1],
}

#[derive(Debug, Clone, Copy)]
struct Window {
    start: Instant,
    busy: Duration,
    frames: u32,
    /// Whether any frame of the window was still finer than its scene allows.
    could_coarsen: bool,
}

impl Default for UnderLoad {
    fn default() -> Self {
        Self::new()
    }
}

impl UnderLoad {
    pub fn new() -> Self {
        Self {
            level: 0,
            window: None,
            cost: [None; MAX_LEVEL as usize + 1],
        }
    }

    pub fn level(&self) -> Level {
        self.level
    }

    /// One frame done at `now`: it took `busy` of the render thread, and `could_coarsen` says
    /// whether its stride was still finer than its scene's `max_stride`. Returns the change of
    /// level when this frame closes a window that calls for one.
    pub fn frame(&mut self, now: Instant, busy: Duration, could_coarsen: bool) -> Option<Change> {
        let Some(window) = &mut self.window else {
            // The first window starts as this frame began.
            self.window = Some(Window {
                start: now.checked_sub(busy).unwrap_or(now),
                busy,
                frames: 1,
                could_coarsen,
            });
            return None;
        };
        window.busy += busy;
        window.frames += 1;
        window.could_coarsen |= could_coarsen;
        let elapsed = now.saturating_duration_since(window.start);
        if elapsed < WINDOW {
            return None;
        }
        let window = *window;
        self.window = Some(Window {
            start: now,
            busy: Duration::ZERO,
            frames: 0,
            could_coarsen: false,
        });
        let load = window.busy.as_secs_f64() / elapsed.as_secs_f64();
        let cost = window.busy.as_secs_f64() / f64::from(window.frames);
        let from = self.level;
        self.cost[from as usize] = Some(cost);
        let to = if elapsed >= 2 * WINDOW && load < CAUGHT_UP {
            // Idle for a while (the window ran long for want of frames): start afresh.
            0
        } else if load >= BEHIND {
            if window.could_coarsen && from < MAX_LEVEL {
                from + 1
            } else {
                from
            }
        } else if from > 0 {
            // What the finer level would take of the window, at this window's frame rate.
            let finer = self.cost[from as usize - 1].unwrap_or(f64::INFINITY);
            if load * finer / cost <= CAUGHT_UP {
                from - 1
            } else {
                from
            }
        } else {
            0
        };
        self.level = to;
        (to != from).then_some(Change { from, to, load })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    const MS: Duration = Duration::from_millis(1);

    /// Frames of `cost(level)` each, `fps` a second, for `seconds`, from `*now`; the changes.
    fn run(
        under: &mut UnderLoad,
        now: &mut Instant,
        fps: u32,
        seconds: u32,
        cost: impl Fn(Level) -> Duration,
        could_coarsen: impl Fn(Level) -> bool,
    ) -> Vec<Change> {
        let gap = Duration::from_secs(1) / fps;
        let mut changes = Vec::new();
        for _ in 0..fps * seconds {
            let level = under.level();
            // A frame whose cost exceeds the gap starts as soon as the last one ends.
            let took = cost(level);
            *now += took.max(gap);
            changes.extend(under.frame(*now, took, could_coarsen(level)));
        }
        changes
    }

    /// The default scene's frame on this kind of machine: 16 ms, of which the statistics take
    /// 5 ms at stride 1 and a quarter of that each time the stride doubles.
    fn frame_cost(level: Level) -> Duration {
        let stats = 5000.0 / 4f64.powi(level as i32);
        Duration::from_micros(11_000 + stats as u64)
    }

    /// The default scene asks for stride 1 and allows 4.
    fn below_4(level: Level) -> bool {
        stride(1, level, 4) < 4
    }

    #[test]
    fn the_stride_grows_by_powers_of_two_within_the_scene_limit_and_never_below_the_ask() {
        assert_eq!(stride(1, 0, 4), 1);
        assert_eq!(stride(1, 1, 4), 2);
        assert_eq!(stride(1, 2, 4), 4);
        assert_eq!(stride(1, 3, 4), 4, "capped by the scene");
        assert_eq!(stride(3, 1, 4), 4);
        assert_eq!(stride(8, 2, 4), 8, "a user's own coarser stride stands");
        assert_eq!(stride(1, 6, 1), 1, "max_stride 1: never coarser");
        assert_eq!(stride(64, MAX_LEVEL, 64), 64);
        assert_eq!(stride(u32::MAX, 99, 64), u32::MAX);
    }

    #[test]
    fn a_saturated_thread_coarsens_one_level_a_window_and_holds_while_the_load_lasts() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        // 4 users at 15 fps: 60 frames a second offered against 16 ms each (0.96).
        let changes = run(&mut under, &mut now, 60, 10, frame_cost, below_4);
        let levels: Vec<_> = changes.iter().map(|c| (c.from, c.to)).collect();
        assert_eq!(levels, [(0, 1)], "{changes:?}");
        assert!(changes[0].load >= BEHIND);
        // At level 1 a frame takes 12.25 ms (0.735 of the second): no slack is wanted back,
        // since level 0 would take 0.96 again.
        assert_eq!(under.level(), 1);
    }

    #[test]
    fn frames_that_can_get_no_cheaper_leave_the_level_alone() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        let changes = run(&mut under, &mut now, 60, 5, |_| 20 * MS, |_| false);
        assert!(changes.is_empty(), "{changes:?}");
        assert_eq!(under.level(), 0);
    }

    #[test]
    fn an_overload_coarsens_to_the_scene_limit_and_no_further() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        // Frames far over what the thread can do at any stride.
        let changes = run(&mut under, &mut now, 120, 6, frame_cost, below_4);
        let levels: Vec<_> = changes.iter().map(|c| c.to).collect();
        assert_eq!(levels, [1, 2], "{changes:?}");
        assert_eq!(stride(1, under.level(), 4), 4);
    }

    #[test]
    fn when_the_load_falls_the_level_steps_back_to_full_quality() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        run(&mut under, &mut now, 120, 3, frame_cost, below_4);
        assert_eq!(under.level(), 2);
        // Two users at 15 fps: 30 frames a second, 0.48 even at level 0.
        let changes = run(&mut under, &mut now, 30, 4, frame_cost, below_4);
        let levels: Vec<_> = changes.iter().map(|c| (c.from, c.to)).collect();
        assert_eq!(levels, [(2, 1), (1, 0)], "{changes:?}");
    }

    #[test]
    fn a_load_just_under_behind_never_flaps() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        // 55 frames a second at 16 ms: 0.88, under BEHIND: nothing changes.
        let changes = run(&mut under, &mut now, 55, 20, frame_cost, |_| true);
        assert!(changes.is_empty(), "{changes:?}");
        // Pushed over, it coarsens once, and at 0.96 / 0.735 it stays.
        let changes = run(&mut under, &mut now, 60, 20, frame_cost, |_| true);
        assert_eq!(changes.len(), 1, "{changes:?}");
    }

    #[test]
    fn an_idle_thread_starts_again_at_full_quality() {
        let mut under = UnderLoad::new();
        let mut now = ManualClock::new().now();
        run(&mut under, &mut now, 120, 3, frame_cost, |_| true);
        assert!(under.level() > 0);
        now += Duration::from_secs(30);
        let change = under.frame(now, 16 * MS, true).expect("a change");
        assert_eq!((change.to, under.level()), (0, 0));
    }
}
