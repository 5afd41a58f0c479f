//! What a load run measured, per client and in total, as a table or as JSON.

use serde::Serialize;

/// What one client saw.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClientReport {
    pub name: String,
    pub user_id: Option<u64>,
    pub sent: u64,
    pub received: u64,
    /// Sent frames that were never answered (the server keeps only the newest per user).
    pub dropped: u64,
    /// Ticks skipped because the client could not produce a frame in time.
    pub skipped: u64,
    pub seconds: f64,
    pub fps: f64,
    pub latency_ms: Percentiles,
    pub errors: Vec<String>,
    /// The close code, where the server closed the session (4412: a slow reader's).
    pub closed: Option<u16>,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

impl Percentiles {
    pub(super) fn of(samples: &mut [f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| {
            let i = ((q * samples.len() as f64).ceil() as usize).clamp(1, samples.len()) - 1;
            samples[i]
        };
        Self {
            p50: at(0.50),
            p95: at(0.95),
            p99: at(0.99),
            max: samples[samples.len() - 1],
        }
    }
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    pub url: String,
    pub clients: Vec<ClientReport>,
    pub total: ClientReport,
}

pub(super) fn total(clients: &[ClientReport]) -> ClientReport {
    let mut t = ClientReport {
        name: "total".into(),
        ..ClientReport::default()
    };
    for c in clients {
        t.sent += c.sent;
        t.received += c.received;
        t.dropped += c.dropped;
        t.skipped += c.skipped;
        t.seconds = t.seconds.max(c.seconds);
        t.fps += c.fps;
        t.errors
            .extend(c.errors.iter().map(|e| format!("{}: {e}", c.name)));
        // The worst client's latencies stand for the total: a mean would hide a starved user.
        if c.latency_ms.p99 > t.latency_ms.p99 {
            t.latency_ms = c.latency_ms;
        }
    }
    t
}

pub(super) fn print_table(report: &LoadReport) {
    println!("load against {}", report.url);
    println!(
        "{:<12} {:>6} {:>8} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6}",
        "client",
        "sent",
        "received",
        "dropped",
        "skipped",
        "fps",
        "p50 ms",
        "p95 ms",
        "p99 ms",
        "errors"
    );
    for c in report.clients.iter().chain(std::iter::once(&report.total)) {
        println!(
            "{:<12} {:>6} {:>8} {:>7} {:>7} {:>7.2} {:>8.1} {:>8.1} {:>8.1} {:>6}",
            c.name,
            c.sent,
            c.received,
            c.dropped,
            c.skipped,
            c.fps,
            c.latency_ms.p50,
            c.latency_ms.p95,
            c.latency_ms.p99,
            c.errors.len()
        );
    }
    for c in &report.clients {
        if let Some(code) = c.closed {
            println!("{} was closed by the server ({code})", c.name);
        }
    }
    for e in &report.total.errors {
        println!("error: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_pick_ranked_samples() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!((p.p50, p.p95, p.p99, p.max), (50.0, 95.0, 99.0, 100.0));
        assert_eq!(Percentiles::of(&mut []).p99, 0.0);
    }
}
