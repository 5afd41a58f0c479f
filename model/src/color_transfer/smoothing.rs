//! Temporal smoothing of one user's colour statistics, kept on the render thread.
//!
//! Camera noise, people walking through the frame and auto-exposure make a frame's statistics
//! jitter, and an object matched to them frame by frame flickers. So the statistics the transfer
//! pulls *toward* (the video's, or the render's in video-to-render mode) are smoothed
//! exponentially with a half-life h: each frame's weight is `w = 1 - 2^(-dt / h)`, where dt is
//! the time since the last frame that entered the history, and the history becomes
//! `old + w (new - old)` for every mean and variance. The image being adjusted is still
//! normalised by its own current statistics, so a render that changes (an object walks into
//! view) lands exactly on the smoothed target rather than lagging behind it.
//!
//! dt comes from the frames' capture times (the client's clock: no network jitter) while they
//! increase, else from arrival times. The blend itself runs on the GPU in `color_reduce.wgsl`;
//! this module keeps what it read back and works out the next weight.

use std::time::Instant;

use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};

use super::{ChannelStats, History, TransferReport, TransferRequest};

/// When a frame was captured (client clock) and arrived (server clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    pub capture_us: u64,
    pub arrival: Instant,
}

impl FrameTime {
    /// Seconds from `earlier` to `self`: by capture time if it increased, else by arrival.
    fn since(&self, earlier: &FrameTime) -> f64 {
        if self.capture_us > earlier.capture_us {
            (self.capture_us - earlier.capture_us) as f64 * 1e-6
        } else {
            self.arrival
                .saturating_duration_since(earlier.arrival)
                .as_secs_f64()
        }
    }
}

/// The weight of a new frame `dt` seconds after the last one, for half-life `half_life_s`.
pub fn weight(dt: f64, half_life_s: f64) -> f64 {
    if half_life_s <= 0.0 || !dt.is_finite() {
        return 1.0;
    }
    1.0 - (-dt.max(0.0) / half_life_s).exp2()
}

/// `old + w (new - old)` for every mean and variance: the f64 twin of the blend
/// `color_reduce.wgsl` makes; the count is the new statistics'.
pub fn blend(old: &ChannelStats, new: &ChannelStats, w: f64) -> ChannelStats {
    let mix = |a: f64, b: f64| a + w * (b - a);
    ChannelStats {
        count: new.count,
        mean: std::array::from_fn(|c| mix(old.mean[c], new.mean[c])),
        variance: std::array::from_fn(|c| mix(old.variance[c], new.variance[c])),
    }
}

/// How long after a step change of the light the smoothed reference has covered `fraction` of
/// it: `h log2(1 / (1 - fraction))`, 3.32 half-lives for 90 %. A change spread over a ramp is
/// followed that long after the ramp ends.
pub fn settle_time_s(half_life_s: f64, fraction: f64) -> f64 {
    half_life_s * (1.0 / (1.0 - fraction)).log2()
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Smoothed {
    mean: [f32; 3],
    variance: [f32; 3],
    time: FrameTime,
    mode: ColorTransferMode,
}

/// One user's smoothed reference statistics.
#[derive(Debug, Clone, Default)]
pub struct Smoothing {
    history: Option<Smoothed>,
    /// The frame whose request was made last, committed by [`record`](Self::record).
    pending: Option<(FrameTime, ColorTransferMode)>,
}

impl Smoothing {
    /// The transfer for a frame with these settings, captured and arriving at `time`.
    pub fn request(
        &mut self,
        settings: &ColorTransferSettings,
        time: FrameTime,
    ) -> TransferRequest {
        let mut request = TransferRequest::from_settings(settings);
        let half_life = f64::from(settings.smoothing_half_life_s);
        if !settings.enabled || half_life <= 0.0 {
            // Off: a later switch back on starts from that frame, not from stale statistics.
            self.history = None;
            self.pending = None;
            return request;
        }
        self.pending = Some((time, settings.mode));
        request.history = self
            .history
            .filter(|h| h.mode == settings.mode)
            .map(|h| History {
                mean: h.mean,
                variance: h.variance,
                weight: weight(time.since(&h.time), half_life) as f32,
            });
        request
    }

    /// Takes in what the GPU made of the frame last passed to [`request`](Self::request): its
    /// smoothed reference statistics become the history, unless the frame had none (nothing
    /// in view, no transfer).
    pub fn record(&mut self, report: Option<&TransferReport>) {
        let Some((time, mode)) = self.pending.take() else {
            return;
        };
        let Some(report) = report.filter(|r| r.reference.count > 0) else {
            return;
        };
        self.history = Some(Smoothed {
            mean: report.reference.mean.map(|x| x as f32),
            variance: report.reference.variance.map(|x| x as f32),
            time,
            mode,
        });
    }
}

#[cfg(test)]
// A base instant; the tests move time by adding to it.
#[allow(clippy::disallowed_methods)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn report(mean: f64) -> TransferReport {
        TransferReport {
            reference: ChannelStats {
                count: 10,
                mean: [mean; 3],
                variance: [mean / 10.0; 3],
            },
            ..Default::default()
        }
    }

    #[test]
    fn weight_halves_the_history_after_one_half_life() {
        assert_eq!(weight(0.5, 0.5), 0.5);
        assert!((weight(1.0, 0.5) - 0.75).abs() < 1e-15);
        assert_eq!(weight(0.0, 0.5), 0.0);
        assert_eq!(weight(1.0, 0.0), 1.0);
        assert_eq!(weight(f64::INFINITY, 0.5), 1.0);
        assert_eq!(weight(-3.0, 0.5), 0.0);
    }

    #[test]
    fn history_follows_capture_times_then_arrival_times() {
        let t0 = Instant::now();
        let settings = ColorTransferSettings {
            smoothing_half_life_s: 0.1,
            ..Default::default()
        };
        let mut s = Smoothing::default();
        let at = |capture_us, ms| FrameTime {
            capture_us,
            arrival: t0 + Duration::from_millis(ms),
        };
        assert_eq!(s.request(&settings, at(1_000_000, 0)).history, None);
        s.record(Some(&report(-1.0)));
        // 100 ms later by the client's clock (the arrival gap of 300 ms is network jitter).
        let h = s
            .request(&settings, at(1_100_000, 300))
            .history
            .expect("history");
        assert_eq!((h.mean, h.weight), ([-1.0; 3], 0.5));
        s.record(Some(&report(-2.0)));
        // A client whose capture times do not advance: arrival times, 200 ms.
        let h = s
            .request(&settings, at(1_100_000, 500))
            .history
            .expect("history");
        assert_eq!(h.mean, [-2.0; 3]);
        assert!((h.weight - 0.75).abs() < 1e-6, "{}", h.weight);
    }

    #[test]
    fn frames_without_statistics_do_not_enter_the_history() {
        let settings = ColorTransferSettings {
            smoothing_half_life_s: 1.0,
            ..Default::default()
        };
        let time = FrameTime {
            capture_us: 5,
            arrival: Instant::now(),
        };
        let mut s = Smoothing::default();
        s.request(&settings, time);
        s.record(None);
        s.request(&settings, time);
        s.record(Some(&TransferReport::default()));
        assert_eq!(s.request(&settings, time).history, None);
        s.record(Some(&report(-3.0)));
        assert!(s.request(&settings, time).history.is_some());
        // Turning smoothing (or the transfer) off forgets the history.
        let off = ColorTransferSettings {
            smoothing_half_life_s: 0.0,
            ..settings
        };
        assert_eq!(s.request(&off, time).history, None);
        s.record(Some(&report(-3.0)));
        assert_eq!(s.request(&settings, time).history, None);
    }
}
