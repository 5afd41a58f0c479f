//! The scenario file of `mrdome load --script`: clients that join and leave at given times,
//! move along orbits or timed waypoints, and send control messages at given times. Sample:
//! `deploy/load-script.json`; a short one the tests run: `tests/scripts/short.json`.

use mrdome_protocol::synthetic::SyntheticPath;
use mrdome_protocol::{ClientMessage, Intrinsics, KeyColor, OutputFormat, Pose};
use serde::{Deserialize, Serialize};

use mrdome_model::scene::parse_frame_size;

/// A scripted load scenario: clients listed one by one, scenarios whose executors make them,
/// or both, and the thresholds the run must meet.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Script {
    #[serde(default)]
    pub url: Option<String>,
    #[serde(default = "default_session")]
    pub session: String,
    #[serde(default)]
    pub token: Option<String>,
    /// Clients with their own join and leave times.
    #[serde(default)]
    pub clients: Vec<ClientSpec>,
    /// Groups of like clients, joined and left by an executor.
    #[serde(default)]
    pub scenarios: Vec<Scenario>,
    /// Conditions the run must meet, as `--threshold` takes them (`"p99_ms<100"`).
    #[serde(default)]
    pub thresholds: Vec<String>,
}

impl Default for Script {
    fn default() -> Self {
        Self {
            url: None,
            session: default_session(),
            token: None,
            clients: Vec::new(),
            scenarios: Vec::new(),
            thresholds: Vec::new(),
        }
    }
}

pub(super) fn default_session() -> String {
    "demo".into()
}

/// One client of a script, or (in a scenario) the template of its clients, which then sets no
/// name, join or leave time: the executor gives those.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClientSpec {
    #[serde(default)]
    pub name: Option<String>,
    /// Seconds after the start at which it joins.
    #[serde(default)]
    pub join_s: Option<f64>,
    /// Seconds after the start at which it leaves.
    #[serde(default)]
    pub leave_s: Option<f64>,
    #[serde(default = "default_fps")]
    pub fps: f64,
    #[serde(
        default = "default_size",
        deserialize_with = "size_from_str",
        serialize_with = "size_to_str"
    )]
    pub size: (u32, u32),
    /// The first client's seed; a scenario's `i`-th client takes `seed + i`.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The session this client joins, where not the script's.
    #[serde(default)]
    pub session: Option<String>,
    /// The cloth's colour in this client's camera; unset, the `i`-th client of the run takes
    /// the `i`-th colour of the default palette, so that keys do not conflict.
    #[serde(default)]
    pub key_color: Option<KeyColor>,
    #[serde(default)]
    pub output: OutputFormat,
    #[serde(default)]
    pub path: Option<ScriptPath>,
    /// Control messages to send, at seconds after the client joined. A churning client sends
    /// each once; those that fall due while it is away are not sent.
    #[serde(default)]
    pub controls: Vec<ScriptControl>,
    #[serde(default)]
    pub behaviour: Behaviour,
    /// Stop sending after this many frames (and leave once they are answered).
    #[serde(default)]
    pub frames: Option<u64>,
}

impl Default for ClientSpec {
    fn default() -> Self {
        Self {
            name: None,
            join_s: None,
            leave_s: None,
            fps: default_fps(),
            size: default_size(),
            seed: None,
            session: None,
            key_color: None,
            output: OutputFormat::default(),
            path: None,
            controls: Vec::new(),
            behaviour: Behaviour::default(),
            frames: None,
        }
    }
}

/// How a client sends and reads, as the real clients it stands for do.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Behaviour {
    /// A frame every `1/fps` seconds whatever comes back, as a camera does.
    #[default]
    FixedRate,
    /// The next frame only once the last is answered (and no faster than `fps`), as a browser
    /// client does.
    OneInFlight,
    /// A fixed rate, reading its rendered frames at `fraction` of it, as a client on a poor
    /// link would. The server closes such a client (4412) once it has been behind for its
    /// limit; that close is reported, not counted as an error.
    SlowReader { fraction: f64 },
    /// A fixed rate, connected for `connected_s`, then away for `away_s`, then back as a new
    /// user, until its leave time.
    Churn { connected_s: f64, away_s: f64 },
}

/// A group of like clients, joined and left by its executor from `start_s` on.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    /// Seconds after the run's start at which the executor starts.
    #[serde(default)]
    pub start_s: f64,
    pub executor: Executor,
    /// What each client is and does.
    #[serde(default)]
    pub client: ClientSpec,
}

/// When a scenario's clients join and leave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Executor {
    /// `clients` clients for `duration_s`, all from the start.
    ConstantClients { clients: usize, duration_s: f64 },
    /// The number of clients moves linearly from `start_clients` to each stage's `target`
    /// over the stage's `duration_s`; client `i` is connected while the count is above `i`
    /// (so the last to join is the first to leave).
    RampingClients {
        #[serde(default)]
        start_clients: usize,
        stages: Vec<Stage>,
    },
    /// A new client every `1 / rate_per_s` seconds for `duration_s`, each staying `stay_s`.
    JoinRate {
        rate_per_s: f64,
        duration_s: f64,
        stay_s: f64,
    },
}

/// One stage of a ramp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    pub duration_s: f64,
    pub target: usize,
}

fn default_fps() -> f64 {
    15.0
}
fn default_size() -> (u32, u32) {
    (640, 480)
}
/// The `i`-th client's key colour where none is given: the default palette's colours in turn
/// (a session refuses a key colour too near another user's).
pub(super) fn default_key(i: usize) -> KeyColor {
    use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
    DEFAULT_PALETTE[i % DEFAULT_PALETTE.len()]
}
fn size_from_str<'de, D: serde::Deserializer<'de>>(d: D) -> Result<(u32, u32), D::Error> {
    let s = String::deserialize(d)?;
    parse_frame_size(&s).map_err(serde::de::Error::custom)
}
fn size_to_str<S: serde::Serializer>(size: &(u32, u32), s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&format!("{}x{}", size.0, size.1))
}

/// How a scripted client moves.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum ScriptPath {
    /// Circles `centre` at `radius` and `height`, looking at the centre.
    Orbit(Orbit),
    /// Moves linearly between timed waypoints, each looking at its target.
    Waypoints(Vec<Waypoint>),
}

/// A circular orbit at constant height, always looking at its centre.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orbit {
    pub centre: [f32; 3],
    /// Horizontal distance from the centre, metres.
    pub radius: f32,
    /// World y of the camera, metres.
    pub height: f32,
    /// Radians per second, counter-clockwise seen from above.
    pub speed: f32,
    /// Angle at t = 0, radians; 0 is on the +z side of the centre.
    #[serde(default)]
    pub phase: f32,
}

impl From<Orbit> for SyntheticPath {
    fn from(o: Orbit) -> Self {
        SyntheticPath {
            target: o.centre,
            radius: o.radius,
            eye_height: o.height,
            angular_speed: o.speed,
            phase: o.phase,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub t_s: f64,
    pub position: [f32; 3],
    pub target: [f32; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptControl {
    pub at_s: f64,
    pub message: ClientMessage,
}

/// Linear interpolation between the waypoints around `t`, held at the ends.
pub(super) fn waypoint_pose(points: &[Waypoint], t: f64, intrinsics: Intrinsics) -> Option<Pose> {
    let first = points.first()?;
    let last = points.last()?;
    let (a, b, s) = if t <= first.t_s {
        (first, first, 0.0)
    } else if t >= last.t_s {
        (last, last, 0.0)
    } else {
        let i = points
            .windows(2)
            .position(|w| t >= w[0].t_s && t < w[1].t_s)?;
        let (a, b) = (&points[i], &points[i + 1]);
        (a, b, ((t - a.t_s) / (b.t_s - a.t_s).max(1e-9)) as f32)
    };
    let lerp = |p: [f32; 3], q: [f32; 3]| {
        [
            p[0] + s * (q[0] - p[0]),
            p[1] + s * (q[1] - p[1]),
            p[2] + s * (q[2] - p[2]),
        ]
    };
    Pose::look_at(
        lerp(a.position, b.position),
        lerp(a.target, b.target),
        intrinsics,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_script_parses() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/load-script.json");
        let text = std::fs::read_to_string(path).expect("sample script exists");
        let script: Script = serde_json::from_str(&text).expect("sample script parses");
        assert!(script.clients.len() >= 2);
    }

    #[test]
    fn a_client_may_join_a_session_of_its_own() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/load-two-sessions.json");
        let text = std::fs::read_to_string(path).expect("sample script exists");
        let script: Script = serde_json::from_str(&text).expect("sample script parses");
        let sessions: Vec<&str> = script
            .clients
            .iter()
            .map(|c| c.session.as_deref().unwrap_or(&script.session))
            .collect();
        assert_eq!(sessions, ["demo", "demo", "museum", "museum"]);
    }

    #[test]
    fn waypoints_interpolate_and_hold() {
        let k = Intrinsics::from_vertical_fov(64, 48, 60.0);
        let pts = vec![
            Waypoint {
                t_s: 0.0,
                position: [0.0, 1.5, 3.0],
                target: [0.0, 0.3, 0.0],
            },
            Waypoint {
                t_s: 10.0,
                position: [2.0, 1.5, 3.0],
                target: [0.0, 0.3, 0.0],
            },
        ];
        let mid = waypoint_pose(&pts, 5.0, k).expect("pose");
        assert!((mid.position[0] - 1.0).abs() < 1e-6);
        let after = waypoint_pose(&pts, 99.0, k).expect("pose");
        assert!((after.position[0] - 2.0).abs() < 1e-6);
    }
}
