//! What a load run measured, summarised from the clients' [`ClientRecord`]s: per client and in
//! total (the total's histograms are the clients' added, never averaged percentiles), a
//! timeline of one row per second, what the generator itself cost, and the thresholds checked.
//! Printed as a table, or as one JSON object.

use std::collections::BTreeMap;

use serde::Serialize;

use super::record::{ClientRecord, Latency};
use super::threshold::ThresholdResult;

/// Latency percentiles in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
}

impl Percentiles {
    pub fn of(latency: &Latency) -> Self {
        Self {
            p50: latency.quantile_ms(0.50),
            p90: latency.quantile_ms(0.90),
            p95: latency.quantile_ms(0.95),
            p99: latency.quantile_ms(0.99),
            max: latency.max_ms(),
            mean: latency.mean_ms(),
        }
    }
}

/// One server stage's time, from the rendered-frame headers, in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageSummary {
    pub mean: f64,
    pub p50: f64,
    pub p99: f64,
}

/// What one client saw (or, for the total, all of them).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClientReport {
    pub name: String,
    /// The first connection's user id.
    pub user_id: Option<u64>,
    pub connections: u64,
    pub sent: u64,
    /// Frames answered with a rendered frame.
    pub received: u64,
    /// Frames sent and never answered.
    pub dropped: u64,
    /// `dropped / sent`.
    pub loss: f64,
    /// Send ticks missed because the client could not send in time.
    pub skipped: u64,
    /// Seconds connected (the longest client's, for the total).
    pub seconds: f64,
    /// Answered frames per second connected (the clients' sum, for the total).
    pub fps: f64,
    /// Answered frames, from sending to answer.
    pub latency_ms: Percentiles,
    /// Every frame sent, an unanswered one at the time until the next answer: the latency a
    /// user waited, coordinated omission included.
    pub co_latency_ms: Percentiles,
    /// Server stages from the rendered-frame headers: queue, decode, upload, render,
    /// readback, encode.
    pub stages_ms: BTreeMap<String, StageSummary>,
    /// Answered frames by the stride their colour statistics sampled at (the header's
    /// `stats_stride`; 0: none ran). More than one stride: the server was behind for a while
    /// and drew frames cheaper.
    pub stats_strides: BTreeMap<u32, u64>,
    pub errors: Vec<String>,
    /// The close code, where the server closed the session (4412: a slow reader's).
    pub closed: Option<u16>,
}

impl ClientReport {
    fn of(r: &ClientRecord, seconds: f64, fps: f64) -> Self {
        Self {
            name: r.name.clone(),
            user_id: r.user_ids.first().copied(),
            connections: r.connections,
            sent: r.sent,
            received: r.answered,
            dropped: r.lost,
            loss: r.lost as f64 / r.sent.max(1) as f64,
            skipped: r.skipped,
            seconds,
            fps,
            latency_ms: Percentiles::of(&r.answered_us),
            co_latency_ms: Percentiles::of(&r.co_us),
            stages_ms: r
                .stages_us
                .iter()
                .map(|(stage, l)| {
                    let summary = StageSummary {
                        mean: l.mean_ms(),
                        p50: l.quantile_ms(0.5),
                        p99: l.quantile_ms(0.99),
                    };
                    (stage.clone(), summary)
                })
                .collect(),
            stats_strides: r.stats_strides.iter().copied().collect(),
            errors: r.errors.clone(),
            closed: r.closed,
        }
    }
}

/// One second of the whole run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SecondReport {
    /// Seconds since the run started (the start of this second).
    pub t_s: f64,
    pub sent: u64,
    /// Frames answered in this second: the run's frame rate then.
    pub answered: u64,
    /// Of the frames sent in this second, the fraction never answered.
    pub loss: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    /// The p99 of the coordinated-omission latencies of the waits that ended in this second.
    pub co_p99_ms: f64,
}

/// What generating the load cost, measured by the generator itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct GeneratorReport {
    /// Processes that generated the load: 1, or the agents of a coordinated run.
    pub agents: usize,
    /// JPEGs drawn and encoded before the run (each distinct camera's cycle).
    pub prepared_frames: usize,
    /// Wall and CPU seconds spent preparing them.
    pub prepare_s: f64,
    pub prepare_cpu_s: f64,
    /// Wall seconds of the run, and the generator's CPU seconds during it (all agents').
    pub run_s: f64,
    pub cpu_s: f64,
    /// CPU milliseconds per frame sent.
    pub cpu_ms_per_frame: f64,
}

impl GeneratorReport {
    /// Two generators' costs as one run's: wall times are the longest, CPU times add.
    pub fn merge(&mut self, other: &GeneratorReport) {
        self.agents += other.agents;
        self.prepared_frames += other.prepared_frames;
        self.prepare_s = self.prepare_s.max(other.prepare_s);
        self.prepare_cpu_s += other.prepare_cpu_s;
        self.run_s = self.run_s.max(other.run_s);
        self.cpu_s += other.cpu_s;
    }
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    pub url: String,
    pub clients: Vec<ClientReport>,
    pub total: ClientReport,
    /// The slowest client's frame rate, and the clients' mean.
    pub fps_min: f64,
    pub fps_mean: f64,
    pub timeline: Vec<SecondReport>,
    pub generator: GeneratorReport,
    pub thresholds: Vec<ThresholdResult>,
}

impl LoadReport {
    /// Summarises the clients' records; the total adds their histograms and timelines.
    pub fn of(url: &str, records: &[ClientRecord], mut generator: GeneratorReport) -> Self {
        let clients: Vec<ClientReport> = records
            .iter()
            .map(|r| ClientReport::of(r, r.active_s, r.answered as f64 / r.active_s.max(1e-9)))
            .collect();
        let mut all = ClientRecord::named("total");
        for r in records {
            all.merge(r);
        }
        let seconds = records.iter().map(|r| r.active_s).fold(0.0, f64::max);
        let fps: f64 = clients.iter().map(|c| c.fps).sum();
        let mut total = ClientReport::of(&all, seconds, fps);
        total.user_id = None;
        let fps_min = clients
            .iter()
            .map(|c| c.fps)
            .reduce(f64::min)
            .unwrap_or(0.0);
        let fps_mean = fps / clients.len().max(1) as f64;
        let timeline = all
            .timeline
            .iter()
            .enumerate()
            .map(|(i, s)| SecondReport {
                t_s: i as f64,
                sent: s.sent,
                answered: s.answered,
                loss: if s.sent == 0 {
                    0.0
                } else {
                    s.lost as f64 / s.sent as f64
                },
                p50_ms: s.latency_us.quantile_ms(0.5),
                p95_ms: s.latency_us.quantile_ms(0.95),
                p99_ms: s.latency_us.quantile_ms(0.99),
                co_p99_ms: s.co_us.quantile_ms(0.99),
            })
            .collect();
        generator.cpu_ms_per_frame = generator.cpu_s * 1e3 / all.sent.max(1) as f64;
        Self {
            url: url.to_owned(),
            clients,
            total,
            fps_min,
            fps_mean,
            timeline,
            generator,
            thresholds: Vec::new(),
        }
    }
}

pub(super) fn print_table(report: &LoadReport) {
    println!("load against {}", report.url);
    println!(
        "{:<14} {:>6} {:>8} {:>6} {:>7} {:>7} {:>8} {:>8} {:>8} {:>10} {:>6}",
        "client",
        "sent",
        "received",
        "loss",
        "skipped",
        "fps",
        "p50 ms",
        "p95 ms",
        "p99 ms",
        "co p99 ms",
        "errors"
    );
    for c in report.clients.iter().chain(std::iter::once(&report.total)) {
        println!(
            "{:<14} {:>6} {:>8} {:>6.3} {:>7} {:>7.2} {:>8.1} {:>8.1} {:>8.1} {:>10.1} {:>6}",
            c.name,
            c.sent,
            c.received,
            c.loss,
            c.skipped,
            c.fps,
            c.latency_ms.p50,
            c.latency_ms.p95,
            c.latency_ms.p99,
            c.co_latency_ms.p99,
            c.errors.len()
        );
    }
    println!(
        "fps per client: min {:.2}, mean {:.2}",
        report.fps_min, report.fps_mean
    );
    let stages: Vec<String> = report
        .total
        .stages_ms
        .iter()
        .map(|(stage, s)| format!("{stage} {:.2}/{:.2}", s.mean, s.p99))
        .collect();
    if !stages.is_empty() {
        println!("server stages, mean/p99 ms: {}", stages.join(", "));
    }
    let strides: Vec<String> = report
        .total
        .stats_strides
        .iter()
        .map(|(stride, frames)| format!("{stride}: {frames}"))
        .collect();
    if !strides.is_empty() {
        println!(
            "frames by colour-statistics stride (coarser while the server was behind): {}",
            strides.join(", ")
        );
    }
    let g = &report.generator;
    println!(
        "generator: {} process(es), {} frames prepared in {:.2} s; {:.2} CPU s over {:.1} s of run ({:.3} ms per frame sent)",
        g.agents, g.prepared_frames, g.prepare_s, g.cpu_s, g.run_s, g.cpu_ms_per_frame
    );
    for c in &report.clients {
        if let Some(code) = c.closed {
            println!("{} was closed by the server ({code})", c.name);
        }
    }
    for e in &report.total.errors {
        println!("error: {e}");
    }
    for t in &report.thresholds {
        let verdict = if t.met { "met" } else { "BROKEN" };
        println!(
            "threshold {}: {verdict} ({} = {:.4})",
            t.threshold, t.metric, t.value
        );
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn the_total_adds_the_clients_and_the_timeline_counts_each_second() {
        let ms = Duration::from_millis;
        let mut a = ClientRecord::named("a");
        let mut b = ClientRecord::named("b");
        for (r, latency) in [(&mut a, 10), (&mut b, 30)] {
            r.active_s = 2.0;
            for i in 0..20 {
                r.sent += 1;
                r.second(ms(i * 100)).sent += 1;
                r.answered(ms(i * 100), ms(latency), ms(latency));
            }
        }
        b.sent += 1;
        b.second(ms(1950)).sent += 1;
        b.lost(ms(1950), ms(100));
        let report = LoadReport::of("ws://x", &[a, b], GeneratorReport::default());
        assert_eq!(report.total.sent, 41);
        assert_eq!(report.total.received, 40);
        assert!((report.total.fps - 20.0).abs() < 1e-9);
        assert!((report.fps_min - 10.0).abs() < 1e-9);
        assert!((report.total.latency_ms.p50 - 10.0).abs() < 0.02);
        assert!((report.total.latency_ms.p99 - 30.0).abs() < 0.05);
        assert!((report.total.co_latency_ms.max - 100.0).abs() < 0.1);
        assert_eq!(report.timeline.len(), 3);
        assert_eq!(report.timeline[1].sent, 21);
        assert!((report.timeline[1].loss - 1.0 / 21.0).abs() < 1e-9);
        // The lost frame waited until 2.05 s: its wait ends in the third second.
        assert!((report.timeline[2].co_p99_ms - 100.0).abs() < 0.1);
        assert!((report.timeline[1].co_p99_ms - 30.0).abs() < 0.05);
    }
}
