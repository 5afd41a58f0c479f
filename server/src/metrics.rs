//! Prometheus metrics: frame counters, per-stage latency histograms and the user gauge, served
//! as text at `/metrics`. One [`Metrics`] per server, shared by every session and the render
//! threads; each render device's own series ([`DeviceMetrics`]) are labelled with its `device`
//! index and its `adapter`'s name. Nothing here is global.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use prometheus::core::Collector;
use prometheus::{
    Encoder, GaugeVec, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge,
    IntGaugeVec, Opts, Registry, TextEncoder,
};

/// Stages measured for every frame, in the order they run. The first six are the ones sent in
/// the rendered-frame header (`mrdome_protocol::STAGES`); `send` and `total` are server-side.
pub const METRIC_STAGES: [&str; 8] = [
    "queue", "decode", "upload", "render", "readback", "encode", "send", "total",
];

/// Why a camera frame was dropped without an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// A newer frame from the same user replaced it before it was rendered.
    Replaced,
    /// It arrived faster than the frame-rate cap.
    RateLimited,
    /// The user's outgoing slot was still full (the client is not reading fast enough).
    Backlog,
    /// Its session moved to another render device (its own was lost) before it was drawn.
    Moved,
}

impl DropReason {
    fn label(self) -> &'static str {
        match self {
            DropReason::Replaced => "replaced",
            DropReason::RateLimited => "rate_limited",
            DropReason::Backlog => "backlog",
            DropReason::Moved => "moved",
        }
    }
}

/// Why the server refused or closed a connection on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Its IP address already had `max_per_ip` connections.
    PerIp,
    /// WebSocket handshakes were coming faster than `max_handshakes_per_s`.
    HandshakeRate,
    /// A browser's `Origin` not among `allowed_origins`.
    Origin,
    /// No message, not even a pong, within `peer_timeout_s`.
    PeerTimeout,
    /// It read slower than its frames were rendered for `slow_client_close_s`.
    SlowClient,
}

impl Refusal {
    pub const ALL: [Refusal; 5] = [
        Self::PerIp,
        Self::HandshakeRate,
        Self::Origin,
        Self::PeerTimeout,
        Self::SlowClient,
    ];

    fn label(self) -> &'static str {
        match self {
            Self::PerIp => "per_ip",
            Self::HandshakeRate => "handshake_rate",
            Self::Origin => "origin",
            Self::PeerTimeout => "peer_timeout",
            Self::SlowClient => "slow_client",
        }
    }
}

#[derive(Debug, Clone)]
pub struct Metrics {
    registry: Registry,
    pub frames_received: IntCounter,
    pub frames_sent: IntCounter,
    frames_dropped: IntCounterVec,
    frame_errors: IntCounterVec,
    refused: IntCounterVec,
    pub users_connected: IntGauge,
    /// Dome MJPEG streams served now, every session's.
    pub mjpeg_readers: IntGauge,
    stage_seconds: HistogramVec,
    /// Per camera frame whose ambiguity was measured, the fraction the key found ambiguous
    /// (`chroma_key::online`).
    key_ambiguous: Histogram,
    /// The render devices' series, labelled by device and adapter.
    devices: DeviceFamilies,
    /// Each render device's series, by index, as [`Metrics::device`] made them.
    opened: Arc<Mutex<BTreeMap<usize, DeviceMetrics>>>,
}

/// The labels of every render device's series.
const DEVICE_LABELS: [&str; 2] = ["device", "adapter"];

/// The families of the render devices' series.
#[derive(Debug, Clone)]
struct DeviceFamilies {
    losses: IntCounterVec,
    frames: IntCounterVec,
    busy: GaugeVec,
    up: IntGaugeVec,
    sessions: IntGaugeVec,
    target_bytes: IntGaugeVec,
    under_load_level: IntGaugeVec,
    under_load_changes: IntCounterVec,
}

/// `collector`, registered with `registry`.
fn registered<C: Collector + Clone + 'static>(registry: &Registry, collector: C) -> C {
    registry
        .register(Box::new(collector.clone()))
        .expect("unique metric");
    collector
}

impl DeviceFamilies {
    fn new(registry: &Registry) -> Self {
        let counter = |name: &str, help: &str| {
            let family = IntCounterVec::new(Opts::new(name, help), &DEVICE_LABELS);
            registered(registry, family.expect("valid metric"))
        };
        let gauge = |name: &str, help: &str| {
            let family = IntGaugeVec::new(Opts::new(name, help), &DEVICE_LABELS);
            registered(registry, family.expect("valid metric"))
        };
        let busy = GaugeVec::new(
            Opts::new(
                "render_busy",
                "The render thread's time on frames over the time passed, over the last one to two seconds: what sessions are placed by",
            ),
            &DEVICE_LABELS,
        );
        let busy = registered(registry, busy.expect("valid metric"));
        let under_load_changes = IntCounterVec::new(
            Opts::new(
                "under_load_changes_total",
                "Changes of under_load_level, by direction",
            ),
            &["direction", "device", "adapter"],
        );
        let under_load_changes = registered(registry, under_load_changes.expect("valid metric"));
        Self {
            losses: counter(
                "device_losses_total",
                "Render devices lost, each replaced by a new one",
            ),
            frames: counter("frames_rendered_total", "Frames the render device drew"),
            busy,
            up: gauge(
                "device_up",
                "1 while the render device is up, 0 while it is lost and a new one is opened",
            ),
            sessions: gauge(
                "device_sessions",
                "Dome sessions drawn on the render device",
            ),
            target_bytes: gauge(
                "gpu_target_bytes",
                "GPU memory users' frame targets hold (render.user_target_mib, target_mib)",
            ),
            under_load_level: gauge(
                "under_load_level",
                "How much cheaper frames are drawn while the render thread is behind: 0 as asked, n: colour statistics up to 2^n times coarser (within each scene's under_load.max_stride)",
            ),
            under_load_changes,
        }
    }
}

/// One render device's series, labelled with its index and its adapter's name.
#[derive(Debug, Clone)]
pub struct DeviceMetrics {
    /// Devices lost (each followed by a new one).
    pub losses: IntCounter,
    /// Frames drawn.
    pub frames_rendered: IntCounter,
    /// The render thread's busy fraction (`placement::LoadMeter`).
    pub busy: prometheus::Gauge,
    /// 1 while the device is up.
    pub up: IntGauge,
    /// Sessions placed on it.
    pub sessions: IntGauge,
    /// GPU memory users' frame targets hold, bytes.
    pub gpu_target_bytes: IntGauge,
    /// How much coarser than asked frames are drawn while the render thread is behind
    /// (`under_load::Level`: 0 as asked).
    pub under_load_level: IntGauge,
    /// Changes of that level: coarser, finer.
    under_load_changes: [IntCounter; 2],
}

impl DeviceMetrics {
    /// The render thread went from one level of `under_load` to another.
    pub fn under_load(&self, from: u32, to: u32) {
        self.under_load_level.set(i64::from(to));
        self.under_load_changes[usize::from(to <= from)].inc();
    }
}

impl Metrics {
    pub fn new() -> Self {
        let registry = Registry::new_custom(Some("mrdome".into()), None)
            .expect("a static prefix is a valid registry");
        let frames_received = IntCounter::new(
            "frames_received_total",
            "Camera frames received and accepted",
        )
        .expect("valid metric");
        let frames_sent =
            IntCounter::new("frames_sent_total", "Rendered frames sent").expect("valid metric");
        let frames_dropped = IntCounterVec::new(
            Opts::new(
                "frames_dropped_total",
                "Camera frames dropped without an answer",
            ),
            &["reason"],
        )
        .expect("valid metric");
        let frame_errors = IntCounterVec::new(
            Opts::new(
                "frame_errors_total",
                "Messages refused with an error, by error code",
            ),
            &["code"],
        )
        .expect("valid metric");
        let refused = IntCounterVec::new(
            Opts::new(
                "connections_refused_total",
                "Connections the server refused or closed on its own, by reason",
            ),
            &["reason"],
        )
        .expect("valid metric");
        let users_connected =
            IntGauge::new("users_connected", "Users with an open session").expect("valid metric");
        let mjpeg_readers = IntGauge::new(
            "mjpeg_readers",
            "Dome MJPEG streams served now (each dome at most its dome.mjpeg_readers)",
        )
        .expect("valid metric");
        // 0.25 ms .. ~1 s: per-stage times on lavapipe run from tens of microseconds to tens of
        // milliseconds; a GPU is faster still.
        let buckets = prometheus::exponential_buckets(0.00025, 2.0, 13).expect("valid buckets");
        let stage_seconds = HistogramVec::new(
            HistogramOpts::new("stage_seconds", "Time per frame in each pipeline stage")
                .buckets(buckets),
            &["stage"],
        )
        .expect("valid metric");
        // A fraction of the frame: a thousandth is a few stray samples, a tenth a whole jacket.
        let key_ambiguous = Histogram::with_opts(
            HistogramOpts::new(
                "key_ambiguous_fraction",
                "Per camera frame, the fraction the chroma key found ambiguous: colours it keys as cloth that the user's cloth does not have (clothes that match their light)",
            )
            .buckets(vec![0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0]),
        )
        .expect("valid metric");
        let key_ambiguous = registered(&registry, key_ambiguous);
        for c in [&frames_received, &frames_sent] {
            registry
                .register(Box::new(c.clone()))
                .expect("unique metric");
        }
        registry
            .register(Box::new(frames_dropped.clone()))
            .expect("unique metric");
        registry
            .register(Box::new(frame_errors.clone()))
            .expect("unique metric");
        registry
            .register(Box::new(refused.clone()))
            .expect("unique metric");
        for refusal in Refusal::ALL {
            refused.with_label_values(&[refusal.label()]);
        }
        for gauge in [&users_connected, &mjpeg_readers] {
            registry
                .register(Box::new(gauge.clone()))
                .expect("unique metric");
        }
        registry
            .register(Box::new(stage_seconds.clone()))
            .expect("unique metric");
        // Touch every label so the series exist (at zero) from the first scrape.
        for reason in [
            DropReason::Replaced,
            DropReason::RateLimited,
            DropReason::Backlog,
            DropReason::Moved,
        ] {
            frames_dropped.with_label_values(&[reason.label()]);
        }
        for stage in METRIC_STAGES {
            stage_seconds.with_label_values(&[stage]);
        }
        let devices = DeviceFamilies::new(&registry);
        Self {
            registry,
            frames_received,
            frames_sent,
            frames_dropped,
            frame_errors,
            refused,
            users_connected,
            mjpeg_readers,
            stage_seconds,
            key_ambiguous,
            devices,
            opened: Arc::default(),
        }
    }

    /// The series of render device `index`, on adapter `adapter`: made (at zero) the first
    /// time, the same ones after.
    pub fn device(&self, index: usize, adapter: &str) -> DeviceMetrics {
        let mut opened = self.opened.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(made) = opened.get(&index) {
            return made.clone();
        }
        let device = index.to_string();
        let labels = [device.as_str(), adapter];
        let f = &self.devices;
        let changes = |direction: &str| {
            f.under_load_changes
                .with_label_values(&[direction, labels[0], labels[1]])
        };
        let made = DeviceMetrics {
            losses: f.losses.with_label_values(&labels),
            frames_rendered: f.frames.with_label_values(&labels),
            busy: f.busy.with_label_values(&labels),
            up: f.up.with_label_values(&labels),
            sessions: f.sessions.with_label_values(&labels),
            gpu_target_bytes: f.target_bytes.with_label_values(&labels),
            under_load_level: f.under_load_level.with_label_values(&labels),
            under_load_changes: [changes("coarser"), changes("finer")],
        };
        opened.insert(index, made.clone());
        made
    }

    /// The series of every render device made so far, by index.
    pub fn devices(&self) -> Vec<DeviceMetrics> {
        self.opened
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .values()
            .cloned()
            .collect()
    }

    /// Render devices lost, every device's.
    pub fn device_losses(&self) -> u64 {
        self.devices().iter().map(|d| d.losses.get()).sum()
    }

    /// GPU memory users' frame targets hold on every device, bytes.
    pub fn gpu_target_bytes(&self) -> i64 {
        self.devices()
            .iter()
            .map(|d| d.gpu_target_bytes.get())
            .sum()
    }

    pub fn refused(&self, why: Refusal) {
        self.refused.with_label_values(&[why.label()]).inc();
    }

    pub fn refused_count(&self, why: Refusal) -> u64 {
        self.refused.with_label_values(&[why.label()]).get()
    }

    pub fn dropped(&self, reason: DropReason) {
        self.frames_dropped
            .with_label_values(&[reason.label()])
            .inc();
    }

    pub fn dropped_count(&self, reason: DropReason) -> u64 {
        self.frames_dropped
            .with_label_values(&[reason.label()])
            .get()
    }

    pub fn error(&self, code: mrdome_protocol::ErrorCode) {
        self.frame_errors.with_label_values(&[code.as_str()]).inc();
    }

    pub fn stage(&self, stage: &str, took: Duration) {
        self.stage_seconds
            .with_label_values(&[stage])
            .observe(took.as_secs_f64());
    }

    /// A camera frame's ambiguous fraction, as its decode measured it.
    pub fn key_ambiguous(&self, fraction: f64) {
        self.key_ambiguous.observe(fraction);
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = Vec::new();
        // Encoding into a Vec cannot fail for metrics we built ourselves.
        if let Err(err) = TextEncoder::new().encode(&self.registry.gather(), &mut out) {
            tracing::error!(cause = %err, "encoding metrics failed");
        }
        String::from_utf8(out).unwrap_or_default()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposition_names_every_series() {
        let m = Metrics::new();
        m.frames_received.inc();
        m.dropped(DropReason::Replaced);
        m.stage("render", Duration::from_millis(3));
        let text = m.render();
        for needle in [
            "mrdome_frames_received_total 1",
            "mrdome_frames_sent_total 0",
            "mrdome_frames_dropped_total{reason=\"replaced\"} 1",
            "mrdome_users_connected 0",
            "mrdome_connections_refused_total{reason=\"slow_client\"} 0",
            "mrdome_stage_seconds_bucket{stage=\"render\"",
            "mrdome_stage_seconds_count{stage=\"decode\"} 0",
        ] {
            assert!(text.contains(needle), "missing {needle} in\n{text}");
        }
    }

    #[test]
    fn each_device_has_its_series_labelled_by_index_and_adapter() {
        let m = Metrics::new();
        let second = m.device(1, "llvmpipe");
        let first = m.device(0, "llvmpipe");
        second.losses.inc();
        second.gpu_target_bytes.set(100);
        first.gpu_target_bytes.set(20);
        first.under_load(0, 1);
        m.device(1, "llvmpipe").frames_rendered.inc_by(3);
        let text = m.render();
        for needle in [
            "mrdome_device_losses_total{adapter=\"llvmpipe\",device=\"1\"} 1",
            "mrdome_device_losses_total{adapter=\"llvmpipe\",device=\"0\"} 0",
            "mrdome_frames_rendered_total{adapter=\"llvmpipe\",device=\"1\"} 3",
            "mrdome_under_load_level{adapter=\"llvmpipe\",device=\"0\"} 1",
            "mrdome_under_load_changes_total{adapter=\"llvmpipe\",device=\"0\",direction=\"coarser\"} 1",
            "mrdome_under_load_changes_total{adapter=\"llvmpipe\",device=\"1\",direction=\"finer\"} 0",
            "mrdome_render_busy{adapter=\"llvmpipe\",device=\"0\"} 0",
            "mrdome_device_up{adapter=\"llvmpipe\",device=\"1\"} 0",
        ] {
            assert!(text.contains(needle), "missing {needle} in\n{text}");
        }
        assert_eq!(m.device_losses(), 1);
        assert_eq!(m.gpu_target_bytes(), 120);
        assert_eq!(m.devices().len(), 2);
    }
}
