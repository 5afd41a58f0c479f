//! What one client measured, in a form that merges exactly: HdrHistograms of latency in
//! microseconds (answered frames, the coordinated-omission view, and each server stage from the
//! rendered-frame headers), counters, and a timeline of one bucket per second of the run.
//! Agents send these to their coordinator, which adds them ([`ClientRecord::merge`]) rather
//! than averaging percentiles.

use std::collections::BTreeMap;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The largest latency a histogram holds: an hour. Longer ones are recorded as an hour.
const HIGHEST_US: u64 = 3_600_000_000;
/// Three significant digits: a recorded value is within 0.1 % of the one measured.
const SIGNIFICANT_DIGITS: u8 = 3;

/// A latency histogram in microseconds. On the wire it is its recorded values and their
/// counts, so a histogram read back is equal to the one written, count for count.
#[derive(Clone, PartialEq)]
pub struct Latency(Histogram<u64>);

/// A summary: a histogram's buckets are thousands of counts.
impl std::fmt::Debug for Latency {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Latency")
            .field("count", &self.count())
            .field("p50_ms", &self.quantile_ms(0.5))
            .field("max_ms", &self.max_ms())
            .finish()
    }
}

impl Default for Latency {
    fn default() -> Self {
        // Fixed, valid bounds: creation cannot fail.
        Self(
            Histogram::new_with_bounds(1, HIGHEST_US, SIGNIFICANT_DIGITS)
                .unwrap_or_else(|_| unreachable!("valid histogram bounds")),
        )
    }
}

impl Latency {
    pub fn record(&mut self, latency: Duration) {
        let us = u64::try_from(latency.as_micros()).unwrap_or(u64::MAX);
        self.0.saturating_record(us.clamp(1, HIGHEST_US));
    }

    pub fn record_us(&mut self, us: u64) {
        self.0.saturating_record(us.clamp(1, HIGHEST_US));
    }

    /// Adds every count of `other` (both have the same bounds, so nothing is lost).
    pub fn add(&mut self, other: &Latency) {
        if let Err(err) = self.0.add(&other.0) {
            unreachable!("histograms of equal bounds add: {err}");
        }
    }

    pub fn count(&self) -> u64 {
        self.0.len()
    }

    /// The value at quantile `q` in milliseconds (0 for an empty histogram).
    pub fn quantile_ms(&self, q: f64) -> f64 {
        if self.0.is_empty() {
            return 0.0;
        }
        self.0.value_at_quantile(q) as f64 / 1e3
    }

    pub fn max_ms(&self) -> f64 {
        self.0.max() as f64 / 1e3
    }

    pub fn mean_ms(&self) -> f64 {
        if self.0.is_empty() {
            return 0.0;
        }
        self.0.mean() / 1e3
    }

    /// Recorded values (the highest of each bucket) and their counts, lowest first.
    fn counts(&self) -> Vec<(u64, u64)> {
        self.0
            .iter_recorded()
            .map(|v| (v.value_iterated_to(), v.count_at_value()))
            .collect()
    }
}

impl Serialize for Latency {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.counts().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Latency {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let counts = Vec::<(u64, u64)>::deserialize(d)?;
        let mut latency = Latency::default();
        for (value, count) in counts {
            // A value past the histogram's range (an hour, rounded up to its last bucket) is
            // refused here.
            latency
                .0
                .record_n(value, count)
                .map_err(|e| serde::de::Error::custom(format!("latency {value} us: {e:?}")))?;
        }
        Ok(latency)
    }
}

/// One second of a run, counted where each event happened: frames sent in it, frames answered
/// in it (with their latencies), frames sent in it that were never answered, and the
/// coordinated-omission latencies of the waits that ended in it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Second {
    pub sent: u64,
    pub answered: u64,
    pub lost: u64,
    pub latency_us: Latency,
    pub co_us: Latency,
}

impl Second {
    fn add(&mut self, other: &Second) {
        self.sent += other.sent;
        self.answered += other.answered;
        self.lost += other.lost;
        self.latency_us.add(&other.latency_us);
        self.co_us.add(&other.co_us);
    }
}

/// Everything one client (or, merged, several) measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ClientRecord {
    pub name: String,
    /// The user id of each connection, in order (a churning client has several).
    pub user_ids: Vec<u64>,
    pub connections: u64,
    pub sent: u64,
    /// Frames answered with a rendered frame.
    pub answered: u64,
    /// Frames sent that no rendered frame answered: dropped by the server for a newer one,
    /// refused, or unanswered when the client stopped waiting.
    pub lost: u64,
    /// Send ticks missed because the client could not send in time.
    pub skipped: u64,
    /// Seconds the client was meant to be connected, summed over its connections.
    pub active_s: f64,
    /// Send to answer, answered frames only.
    pub answered_us: Latency,
    /// Every frame sent, timed from when it was due (its tick): an answered one until its
    /// answer, an unanswered one until the next answer (or the end of the wait). Coordinated
    /// omission counted, as wrk2 counts it.
    pub co_us: Latency,
    /// Server time per stage, from the rendered-frame headers.
    pub stages_us: BTreeMap<String, Latency>,
    /// Answered frames by the stride their colour statistics sampled at (the header's
    /// `stats_stride`; 0: none ran), as (stride, frames) in order of stride: coarser than asked
    /// while the server was behind. (Pairs, as JSON map keys would be strings.)
    #[serde(default)]
    pub stats_strides: Vec<(u32, u64)>,
    /// One bucket per second since the run started.
    pub timeline: Vec<Second>,
    pub errors: Vec<String>,
    /// The close code of the last connection, where the server closed it.
    pub closed: Option<u16>,
}

impl ClientRecord {
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            ..Self::default()
        }
    }

    /// The timeline's bucket for `at` after the run started.
    pub fn second(&mut self, at: Duration) -> &mut Second {
        let i = usize::try_from(at.as_secs())
            .unwrap_or(usize::MAX)
            .min(86_400);
        if self.timeline.len() <= i {
            self.timeline.resize_with(i + 1, Second::default);
        }
        &mut self.timeline[i]
    }

    /// A frame sent at `sent` (since the run started) was answered `latency` after its
    /// sending and `since_due` after it was due.
    pub fn answered(&mut self, sent: Duration, latency: Duration, since_due: Duration) {
        self.answered += 1;
        self.answered_us.record(latency);
        self.co_us.record(since_due.max(latency));
        let bucket = self.second(sent + latency);
        bucket.answered += 1;
        bucket.latency_us.record(latency);
        bucket.co_us.record(since_due.max(latency));
    }

    /// A frame sent at `sent` will never be answered; `waited` is the time from when it was due
    /// to the next answer, or to when the client stopped waiting.
    pub fn lost(&mut self, sent: Duration, waited: Duration) {
        self.lost += 1;
        self.co_us.record(waited);
        self.second(sent).lost += 1;
        self.second(sent + waited).co_us.record(waited);
    }

    pub fn stage(&mut self, stage: &str, us: u32) {
        self.stages_us
            .entry(stage.to_owned())
            .or_default()
            .record_us(u64::from(us));
    }

    pub fn stats_stride(&mut self, stride: u32) {
        self.stats_strides_add(stride, 1);
    }

    fn stats_strides_add(&mut self, stride: u32, frames: u64) {
        match self
            .stats_strides
            .binary_search_by_key(&stride, |&(s, _)| s)
        {
            Ok(i) => self.stats_strides[i].1 += frames,
            Err(i) => self.stats_strides.insert(i, (stride, frames)),
        }
    }

    /// Adds `other`'s counts, histograms and timeline to this one's; errors are kept with the
    /// name of the client that had them.
    pub fn merge(&mut self, other: &ClientRecord) {
        self.user_ids.extend(&other.user_ids);
        self.connections += other.connections;
        self.sent += other.sent;
        self.answered += other.answered;
        self.lost += other.lost;
        self.skipped += other.skipped;
        self.active_s += other.active_s;
        self.answered_us.add(&other.answered_us);
        self.co_us.add(&other.co_us);
        for (stage, latency) in &other.stages_us {
            self.stages_us
                .entry(stage.clone())
                .or_default()
                .add(latency);
        }
        for &(stride, frames) in &other.stats_strides {
            self.stats_strides_add(stride, frames);
        }
        if self.timeline.len() < other.timeline.len() {
            self.timeline
                .resize_with(other.timeline.len(), Second::default);
        }
        for (mine, theirs) in self.timeline.iter_mut().zip(&other.timeline) {
            mine.add(theirs);
        }
        self.errors
            .extend(other.errors.iter().map(|e| format!("{}: {e}", other.name)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn a_histogram_read_back_equals_the_one_written() -> anyhow::Result<()> {
        let mut h = Latency::default();
        for us in [1, 7, 999, 1_000, 1_001, 12_345, 987_654, 3_600_000_000, 5] {
            h.record_us(us);
        }
        let text = serde_json::to_string(&h)?;
        let back: Latency = serde_json::from_str(&text)?;
        assert_eq!(back, h);
        assert_eq!(back.count(), 9);
        assert_eq!(back.quantile_ms(1.0), h.quantile_ms(1.0));
        Ok(())
    }

    #[test]
    fn merged_records_count_exactly_what_each_counted() {
        let mut a = ClientRecord::named("a");
        let mut b = ClientRecord::named("b");
        for i in 0..100 {
            a.answered(ms(i * 10), ms(5 + i % 7), ms(5 + i % 7));
            b.answered(ms(i * 20), ms(40 + i % 3), ms(40 + i % 3));
        }
        b.lost(ms(100), ms(300));
        let mut together = Latency::default();
        for i in 0..100 {
            together.record(ms(5 + i % 7));
            together.record(ms(40 + i % 3));
        }
        let mut total = ClientRecord::named("total");
        total.merge(&a);
        total.merge(&b);
        assert_eq!(total.answered_us, together);
        assert_eq!((total.answered, total.lost), (200, 1));
        assert_eq!(total.co_us.count(), 201);
        assert_eq!(total.timeline.iter().map(|s| s.answered).sum::<u64>(), 200);
        assert_eq!(total.timeline[0].lost, 1);
    }

    #[test]
    fn a_value_over_the_bounds_is_refused_on_reading() {
        let text = format!("[[{}, 1]]", HIGHEST_US * 4);
        assert!(serde_json::from_str::<Latency>(&text).is_err());
    }
}
