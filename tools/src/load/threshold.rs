//! Thresholds a run must meet, as k6 has them: `METRIC OP VALUE`, for example `p99_ms<100`,
//! `loss<0.05` or `fps_min>14`, checked against the run's total. A broken one makes
//! `mrdome load` exit non-zero, naming it.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

use super::report::LoadReport;

/// What a threshold compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Answered frames' latency percentiles, all clients together.
    LatencyMs(Quantile),
    /// The coordinated-omission latency: every frame sent, an unanswered one at the time until
    /// the next answer.
    CoLatencyMs(Quantile),
    /// Frames never answered over frames sent.
    Loss,
    /// The slowest client's answered frames per second.
    FpsMin,
    /// The clients' mean.
    FpsMean,
    /// Their sum.
    FpsTotal,
    /// Protocol errors.
    Errors,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantile {
    P50,
    P90,
    P95,
    P99,
    Max,
    Mean,
}

const QUANTILES: [(&str, Quantile); 6] = [
    ("p50", Quantile::P50),
    ("p90", Quantile::P90),
    ("p95", Quantile::P95),
    ("p99", Quantile::P99),
    ("max", Quantile::Max),
    ("mean", Quantile::Mean),
];

/// The names a threshold may use.
pub fn metric_names() -> Vec<String> {
    let mut names: Vec<String> = QUANTILES.iter().map(|(q, _)| format!("{q}_ms")).collect();
    names.extend(QUANTILES.iter().map(|(q, _)| format!("co_{q}_ms")));
    names.extend(
        ["loss", "fps_min", "fps_mean", "fps_total", "errors"]
            .iter()
            .map(|s| (*s).to_owned()),
    );
    names
}

impl FromStr for Metric {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let quantile = |q: &str| QUANTILES.iter().find(|(n, _)| *n == q).map(|(_, q)| *q);
        let metric = match s {
            "loss" => Some(Metric::Loss),
            "fps_min" => Some(Metric::FpsMin),
            "fps_mean" => Some(Metric::FpsMean),
            "fps_total" => Some(Metric::FpsTotal),
            "errors" => Some(Metric::Errors),
            _ => match s.strip_suffix("_ms") {
                Some(rest) => match rest.strip_prefix("co_") {
                    Some(q) => quantile(q).map(Metric::CoLatencyMs),
                    None => quantile(rest).map(Metric::LatencyMs),
                },
                None => None,
            },
        };
        metric.ok_or_else(|| {
            format!(
                "unknown metric {s:?}; a threshold may name {}",
                metric_names().join(", ")
            )
        })
    }
}

impl Metric {
    pub fn value(self, report: &LoadReport) -> f64 {
        let pick = |p: &super::report::Percentiles, q: Quantile| match q {
            Quantile::P50 => p.p50,
            Quantile::P90 => p.p90,
            Quantile::P95 => p.p95,
            Quantile::P99 => p.p99,
            Quantile::Max => p.max,
            Quantile::Mean => p.mean,
        };
        match self {
            Metric::LatencyMs(q) => pick(&report.total.latency_ms, q),
            Metric::CoLatencyMs(q) => pick(&report.total.co_latency_ms, q),
            Metric::Loss => report.total.loss,
            Metric::FpsMin => report.fps_min,
            Metric::FpsMean => report.fps_mean,
            Metric::FpsTotal => report.total.fps,
            Metric::Errors => report.total.errors.len() as f64,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Less,
    LessOrEqual,
    Greater,
    GreaterOrEqual,
}

impl Op {
    fn holds(self, value: f64, limit: f64) -> bool {
        match self {
            Op::Less => value < limit,
            Op::LessOrEqual => value <= limit,
            Op::Greater => value > limit,
            Op::GreaterOrEqual => value >= limit,
        }
    }
}

/// One condition on the run's total.
#[derive(Debug, Clone, PartialEq)]
pub struct Threshold {
    pub text: String,
    pub metric: Metric,
    pub metric_name: String,
    pub op: Op,
    pub limit: f64,
}

impl FromStr for Threshold {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let shapes = [
            ("<=", Op::LessOrEqual),
            (">=", Op::GreaterOrEqual),
            ("<", Op::Less),
            (">", Op::Greater),
        ];
        let Some((at, sign, op)) = shapes
            .iter()
            .find_map(|(sign, op)| text.find(sign).map(|at| (at, *sign, *op)))
        else {
            return Err(format!(
                "threshold {text:?} needs the form METRIC<VALUE (or <=, >, >=), as p99_ms<100"
            ));
        };
        let name = text[..at].trim();
        let limit = text[at + sign.len()..].trim();
        let metric: Metric = name
            .parse()
            .map_err(|e| format!("threshold {text:?}: {e}"))?;
        let limit: f64 = limit
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| format!("threshold {text:?}: {limit:?} is not a finite number"))?;
        Ok(Threshold {
            text: text.trim().to_owned(),
            metric,
            metric_name: name.to_owned(),
            op,
            limit,
        })
    }
}

impl fmt::Display for Threshold {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

/// A threshold checked against a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ThresholdResult {
    pub threshold: String,
    pub metric: String,
    pub value: f64,
    pub met: bool,
}

impl Threshold {
    pub fn check(&self, report: &LoadReport) -> ThresholdResult {
        let value = self.metric.value(report);
        ThresholdResult {
            threshold: self.text.clone(),
            metric: self.metric_name.clone(),
            value,
            met: self.op.holds(value, self.limit),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::load::record::ClientRecord;
    use crate::load::report::GeneratorReport;

    #[test]
    fn thresholds_parse_and_bad_ones_say_why() -> Result<(), String> {
        let t: Threshold = "p99_ms < 100".parse()?;
        assert_eq!(
            (t.metric, t.op, t.limit),
            (Metric::LatencyMs(Quantile::P99), Op::Less, 100.0)
        );
        let t: Threshold = "co_p95_ms>=2.5".parse()?;
        assert_eq!(
            (t.metric, t.op),
            (Metric::CoLatencyMs(Quantile::P95), Op::GreaterOrEqual)
        );
        assert_eq!("fps_min>14".parse::<Threshold>()?.metric, Metric::FpsMin);
        for (bad, says) in [
            ("p99<100", "unknown metric \"p99\""),
            ("p99_ms=100", "needs the form"),
            ("loss<lots", "not a finite number"),
            ("loss<inf", "not a finite number"),
        ] {
            let err = bad.parse::<Threshold>().err().unwrap_or_default();
            assert!(err.contains(says), "{bad}: {err}");
        }
        Ok(())
    }

    #[test]
    fn a_threshold_is_met_or_broken_by_the_runs_total() -> Result<(), String> {
        let mut r = ClientRecord::named("a");
        r.active_s = 1.0;
        r.sent = 10;
        for _ in 0..8 {
            let l = std::time::Duration::from_millis(20);
            r.answered(std::time::Duration::ZERO, l, l);
        }
        r.lost = 2;
        let report = LoadReport::of("ws://x", &[r], GeneratorReport::default());
        let check = |t: &str| t.parse::<Threshold>().map(|t| t.check(&report).met);
        assert!(check("loss<0.25")?);
        assert!(!check("loss<0.2")?);
        assert!(check("loss<=0.2")?);
        assert!(check("fps_min>7.5")?);
        assert!(!check("p99_ms<20")?);
        assert!(check("p99_ms<20.1")?);
        Ok(())
    }
}
