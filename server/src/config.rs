//! Server configuration: the TOML file an operator edits (`deploy/mrdome.toml` is the sample),
//! merged with command-line overrides, validated once at start-up.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mrdome_protocol::{KeyColor, Limits, Role};
use serde::{Deserialize, Serialize};

use crate::gpus::Gpus;

/// One dome session that users may join: its scene, its key palette, and the join tokens that
/// give each role.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub name: String,
    /// The visitors' token. When set, a visitor's hello must carry exactly this token; when
    /// unset, anyone may join as a visitor.
    #[serde(default)]
    pub token: Option<String>,
    /// The token that makes a user the session's operator (its shared lights). No operator
    /// can join when unset.
    #[serde(default)]
    pub operator_token: Option<String>,
    /// The token of the session's dome displays.
    #[serde(default)]
    pub display_token: Option<String>,
    /// The token of the session's environment-capture clients.
    #[serde(default)]
    pub capture_token: Option<String>,
    /// Key colours suggested to a user whose colour is too near another's (`"#rrggbb"`);
    /// six hues 60 degrees apart when unset.
    #[serde(default)]
    pub palette: Option<Vec<KeyColor>>,
    /// The session's scene file, relative to the working directory; the top-level `scene`
    /// when unset.
    #[serde(default)]
    pub scene: Option<PathBuf>,
    /// Other scene files the session's operator may switch to, each known by its file name
    /// without the extension (`scenes/bunny-table.json` is `bunny-table`).
    #[serde(default)]
    pub scenes: Vec<PathBuf>,
    /// The most pixels a frame of this session is drawn at: a larger camera frame is drawn at
    /// the largest size of its aspect within it, and its rendered frame has that size. The
    /// top-level `[render] max_pixels` when unset; validation fills it in.
    #[serde(default)]
    pub max_render_pixels: Option<u32>,
    /// The session's dome output, rendered for its displays while one is connected; none
    /// when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dome: Option<DomeConfig>,
}

/// A session's dome output (`[sessions.dome]`): the purely virtual world seen from the dome's
/// eye, as a domemaster (`mrdome_protocol::fisheye::Domemaster`) `size` pixels square, at
/// `fps` frames a second; cropped and its image circle moved within the frame (`crop`,
/// `offset`), or drawn through a projector's mesh warp (`mesh`, at `projector` pixels).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DomeConfig {
    /// The domemaster's side, pixels: 64..=4096.
    #[serde(default = "DomeConfig::default_size")]
    pub size: u32,
    /// The dome's full field of view, degrees: 180..=250.
    #[serde(default = "DomeConfig::default_fov")]
    pub fov_degrees: f64,
    /// The dome's tilt toward the front, degrees: -90..=90.
    #[serde(default)]
    pub tilt_degrees: f64,
    /// Where the dome's front looks, degrees about +y from world -z (positive turns it
    /// toward -x): -360..=360.
    #[serde(default)]
    pub heading_degrees: f64,
    /// The dome eye's position, metres.
    #[serde(default = "DomeConfig::default_eye")]
    pub eye: [f32; 3],
    /// Fractions of the domemaster's side cut off its left, right, bottom and top edges, each
    /// 0 to 0.5 (what is left at least [`DomeConfig::MIN_OUTPUT`] pixels a side).
    #[serde(default)]
    pub crop: [f64; 4],
    /// Moves the image circle's centre within the frame by fractions of the domemaster's side,
    /// right and up, each -0.5 to 0.5.
    #[serde(default)]
    pub offset: [f64; 2],
    /// The colour outside the image circle (and outside the mesh), `"#rrggbb"`.
    #[serde(default = "DomeConfig::default_background")]
    pub background: KeyColor,
    /// A Bourke mesh-warp file for a spherical-mirror projector (`mrdome_model::mesh_warp`),
    /// relative to the working directory: the output is then the projector's image, each pixel
    /// showing the point of the (cropped, offset) domemaster the mesh says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<PathBuf>,
    /// The projector's image, `[width, height]` pixels, with a `mesh`: default `[size, size]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub projector: Option<[u32; 2]>,
    /// Frames a second while a display is connected: 0.5..=30.
    #[serde(default = "DomeConfig::default_fps")]
    pub fps: f64,
    /// MJPEG streams (`dome.mjpeg`) of this dome served at once: 1..=64. One more is refused
    /// with 503 until one ends.
    #[serde(default = "DomeConfig::default_mjpeg_readers")]
    pub mjpeg_readers: u32,
}

impl Default for DomeConfig {
    fn default() -> Self {
        Self {
            size: Self::default_size(),
            fov_degrees: Self::default_fov(),
            tilt_degrees: 0.0,
            heading_degrees: 0.0,
            eye: Self::default_eye(),
            crop: [0.0; 4],
            offset: [0.0; 2],
            background: Self::default_background(),
            mesh: None,
            projector: None,
            fps: Self::default_fps(),
            mjpeg_readers: Self::default_mjpeg_readers(),
        }
    }
}

impl DomeConfig {
    /// The smallest and largest domemaster sides accepted, pixels.
    pub const SIZES: std::ops::RangeInclusive<u32> = 64..=4096;
    /// The lowest and highest frame rates accepted.
    pub const FPS: std::ops::RangeInclusive<f64> = 0.5..=30.0;
    /// The smallest side of the output a crop leaves, or a projector's image, pixels.
    pub const MIN_OUTPUT: u32 = 16;
    /// The fewest and most MJPEG streams a dome may serve at once.
    pub const MJPEG_READERS: std::ops::RangeInclusive<u32> = 1..=64;

    fn default_mjpeg_readers() -> u32 {
        8
    }

    fn default_size() -> u32 {
        1024
    }

    fn default_fov() -> f64 {
        180.0
    }

    fn default_eye() -> [f32; 3] {
        [0.0, 1.3, 0.0]
    }

    fn default_fps() -> f64 {
        10.0
    }

    fn default_background() -> KeyColor {
        KeyColor::new(0, 0, 0)
    }

    /// The dome's image, checked.
    ///
    /// # Errors
    /// What is out of range, in words.
    pub fn domemaster(&self) -> Result<mrdome_protocol::fisheye::Domemaster, String> {
        if !Self::SIZES.contains(&self.size) {
            return Err(format!(
                "dome.size must be {} to {} pixels, not {}",
                Self::SIZES.start(),
                Self::SIZES.end(),
                self.size
            ));
        }
        if !(self.fps.is_finite() && Self::FPS.contains(&self.fps)) {
            return Err(format!(
                "dome.fps must be {} to {}, not {}",
                Self::FPS.start(),
                Self::FPS.end(),
                self.fps
            ));
        }
        if !Self::MJPEG_READERS.contains(&self.mjpeg_readers) {
            return Err(format!(
                "dome.mjpeg_readers must be {} to {}, not {}",
                Self::MJPEG_READERS.start(),
                Self::MJPEG_READERS.end(),
                self.mjpeg_readers
            ));
        }
        if !self.eye.iter().all(|c| c.is_finite()) {
            return Err("dome.eye must be finite".into());
        }
        if !(self.heading_degrees.is_finite() && self.heading_degrees.abs() <= 360.0) {
            return Err(format!(
                "dome.heading_degrees must be -360 to 360, not {}",
                self.heading_degrees
            ));
        }
        if !self
            .crop
            .iter()
            .all(|c| c.is_finite() && (0.0..=0.5).contains(c))
        {
            return Err(format!(
                "dome.crop (left, right, bottom, top) must each be 0 to 0.5, not {:?}",
                self.crop
            ));
        }
        if !self
            .offset
            .iter()
            .all(|c| c.is_finite() && (-0.5..=0.5).contains(c))
        {
            return Err(format!(
                "dome.offset (right, up) must each be -0.5 to 0.5, not {:?}",
                self.offset
            ));
        }
        let [width, height] = self.output();
        let cropped = self.cropped();
        let sides = Self::MIN_OUTPUT..=*Self::SIZES.end();
        if !sides.contains(&cropped[0]) || !sides.contains(&cropped[1]) {
            return Err(format!(
                "dome.crop leaves {}x{} pixels of the domemaster; at least {} a side",
                cropped[0],
                cropped[1],
                Self::MIN_OUTPUT
            ));
        }
        if !sides.contains(&width) || !sides.contains(&height) {
            return Err(format!(
                "dome.projector must be {} to {} pixels a side, not {width}x{height}",
                Self::MIN_OUTPUT,
                Self::SIZES.end()
            ));
        }
        if self.projector.is_some() && self.mesh.is_none() {
            return Err("dome.projector sizes a mesh's image: give dome.mesh too".into());
        }
        mrdome_protocol::fisheye::Domemaster::new(self.size, self.fov_degrees, self.tilt_degrees)
            .map_err(|err| format!("dome: {err}"))
    }

    /// The domemaster after the crop, `[width, height]` pixels.
    pub fn cropped(&self) -> [u32; 2] {
        let side = f64::from(self.size);
        let [l, r, b, t] = self.crop;
        [
            (side * (1.0 - l - r)).round().max(0.0) as u32,
            (side * (1.0 - b - t)).round().max(0.0) as u32,
        ]
    }

    /// The output image, `[width, height]` pixels: the projector's with a mesh, else the
    /// cropped domemaster.
    pub fn output(&self) -> [u32; 2] {
        match (&self.mesh, self.projector) {
            (Some(_), Some(size)) => size,
            (Some(_), None) => [self.size, self.size],
            (None, _) => self.cropped(),
        }
    }

    /// The mesh warp, read and checked, or none.
    ///
    /// # Errors
    /// Why the file was refused, with its path.
    pub fn mesh_warp(&self) -> Result<Option<mrdome_model::mesh_warp::MeshWarp>, String> {
        self.mesh
            .as_deref()
            .map(|path| {
                mrdome_model::mesh_warp::MeshWarp::load(path)
                    .map_err(|err| format!("dome.mesh {}: {err}", path.display()))
            })
            .transpose()
    }
}

impl SessionConfig {
    /// A session anyone may join, serving the top-level scene.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            token: None,
            operator_token: None,
            display_token: None,
            capture_token: None,
            palette: None,
            scene: None,
            scenes: Vec::new(),
            max_render_pixels: None,
            dome: None,
        }
    }

    /// The most pixels this session's frames are drawn at.
    pub fn render_pixels(&self) -> u32 {
        self.max_render_pixels
            .unwrap_or(RenderFile::default().max_pixels)
    }

    /// The role a hello's `token` gives in this session, or `None` when it gives none (the
    /// session needs a visitor token and this is no token of the session's). Every comparison
    /// takes the same time whatever the token.
    pub fn role_for(&self, token: Option<&str>) -> Option<Role> {
        let given = token.unwrap_or("").as_bytes();
        let matches = |t: &Option<String>| {
            t.as_ref()
                .is_some_and(|t| constant_time_eq(t.as_bytes(), given))
        };
        let roles = [
            (Role::Operator, &self.operator_token),
            (Role::Display, &self.display_token),
            (Role::Capture, &self.capture_token),
            (Role::Visitor, &self.token),
        ];
        // Compare against every token, so the time says nothing of which one matched.
        let found = roles.map(|(role, t)| (role, matches(t)));
        found
            .iter()
            .find(|(_, m)| *m)
            .map(|(role, _)| *role)
            .or_else(|| self.token.is_none().then_some(Role::Visitor))
    }

    fn tokens(&self) -> impl Iterator<Item = &String> {
        [
            &self.token,
            &self.operator_token,
            &self.display_token,
            &self.capture_token,
        ]
        .into_iter()
        .flatten()
    }
}

/// Compares two byte strings in time that depends only on their lengths.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether to decode frame n+1 on a thread of its own while frame n renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DecodeAhead {
    /// Where the device is a GPU of its own. On a CPU adapter (lavapipe) the device's work runs
    /// on the same cores as the decode, and decoding ahead measured slower: frames are decoded
    /// on the render thread as it takes them.
    #[default]
    Auto,
    /// Always, on a decode thread.
    On,
    /// Never: the render thread decodes each frame as it takes it.
    Off,
}

impl DecodeAhead {
    /// Whether to decode ahead on a device that does (`device_on_cpu`) or does not run on the
    /// host's cores.
    pub fn on(self, device_on_cpu: bool) -> bool {
        match self {
            Self::Auto => !device_on_cpu,
            Self::On => true,
            Self::Off => false,
        }
    }
}

/// `s` seconds as a duration, where it is in (0, 3600]; `name` says which setting it is.
fn seconds(s: f64, name: &str) -> Result<Duration, ConfigError> {
    if s.is_finite() && s > 0.0 && s <= 3600.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(ConfigError::Invalid(format!(
            "{name} must be between 0 and 3600 seconds, got {s}"
        )))
    }
}

/// The `[connections]` table: what one peer may hold and cost before it is refused or closed.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConnectionsFile {
    /// Seconds a new TCP connection has to send its HTTP request's headers.
    pub header_read_timeout_s: f64,
    /// Most TCP connections open at once from one IP address; more are closed as accepted.
    pub max_per_ip: usize,
    /// WebSocket handshakes the server accepts per second, over all peers (twice that in a
    /// burst); more are answered 503 with `Retry-After`.
    pub max_handshakes_per_s: f64,
    /// The `Origin`s a browser may connect from (`https://dome.example.org`); empty: any. A
    /// client that sends no `Origin` (not a browser) is not checked.
    pub allowed_origins: Vec<String>,
    /// The kernel's send buffer per connection, bytes: with one encoded frame in the WebSocket
    /// layer's buffer, all the server queues for a peer that reads slowly.
    pub send_buffer_bytes: usize,
    /// Seconds between the server's WebSocket pings to a joined user.
    pub ping_interval_s: f64,
    /// Seconds without any message from a peer (a pong counts) before it is closed as dead
    /// (4410).
    pub peer_timeout_s: f64,
    /// Seconds a peer may go on reading slower than its frames are rendered (the newest frame
    /// replacing the one that waits) before it is closed (4412).
    pub slow_client_close_s: f64,
}

impl Default for ConnectionsFile {
    fn default() -> Self {
        Self {
            header_read_timeout_s: 10.0,
            max_per_ip: 32,
            max_handshakes_per_s: 20.0,
            allowed_origins: Vec::new(),
            send_buffer_bytes: 256 * 1024,
            ping_interval_s: 5.0,
            peer_timeout_s: 30.0,
            slow_client_close_s: 10.0,
        }
    }
}

/// The validated `[connections]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct Connections {
    pub header_read_timeout: Duration,
    pub max_per_ip: usize,
    pub max_handshakes_per_s: f64,
    pub allowed_origins: Vec<String>,
    pub send_buffer_bytes: usize,
    pub ping_interval: Duration,
    pub peer_timeout: Duration,
    pub slow_client_close: Duration,
}

impl Default for Connections {
    fn default() -> Self {
        ConnectionsFile::default()
            .validate()
            .expect("the default connection limits are valid")
    }
}

impl ConnectionsFile {
    fn validate(self) -> Result<Connections, ConfigError> {
        let invalid = |m: String| Err(ConfigError::Invalid(format!("connections.{m}")));
        let seconds = |s: f64, name: &str| seconds(s, &format!("connections.{name}"));
        if self.max_per_ip == 0 {
            return invalid("max_per_ip must be at least 1".into());
        }
        let rate = self.max_handshakes_per_s;
        if !(rate.is_finite() && rate > 0.0 && rate <= 100_000.0) {
            return invalid(format!(
                "max_handshakes_per_s must be in (0, 100000], got {rate}"
            ));
        }
        if !(4096..=(64 << 20)).contains(&self.send_buffer_bytes) {
            return invalid(format!(
                "send_buffer_bytes must be between 4096 and 67108864, got {}",
                self.send_buffer_bytes
            ));
        }
        if let Some(bad) = self
            .allowed_origins
            .iter()
            .find(|o| o.is_empty() || o.ends_with('/') || !o.contains("://"))
        {
            return invalid(format!(
                "allowed_origins: {bad:?} is no origin (scheme://host[:port], no path)"
            ));
        }
        let ping_interval = seconds(self.ping_interval_s, "ping_interval_s")?;
        let peer_timeout = seconds(self.peer_timeout_s, "peer_timeout_s")?;
        if peer_timeout <= ping_interval {
            return invalid(format!(
                "peer_timeout_s ({}) must be longer than ping_interval_s ({})",
                self.peer_timeout_s, self.ping_interval_s
            ));
        }
        Ok(Connections {
            header_read_timeout: seconds(self.header_read_timeout_s, "header_read_timeout_s")?,
            max_per_ip: self.max_per_ip,
            max_handshakes_per_s: rate,
            allowed_origins: self.allowed_origins,
            send_buffer_bytes: self.send_buffer_bytes,
            ping_interval,
            peer_timeout,
            slow_client_close: seconds(self.slow_client_close_s, "slow_client_close_s")?,
        })
    }
}

/// The configuration file as written on disk. Every field has a default, so an empty file is a
/// valid configuration.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FileConfig {
    pub listen: SocketAddr,
    pub scene: PathBuf,
    /// Most users connected at once; the next one is refused with `server_full`.
    pub max_users: usize,
    /// How long a new connection may take to send its hello.
    pub handshake_timeout_s: f64,
    /// How long shutdown waits for sessions to close before giving up on them.
    pub shutdown_grace_s: f64,
    pub limits: Limits,
    /// Whether camera frames are decoded on a thread of their own, one ahead of rendering.
    pub decode_ahead: DecodeAhead,
    /// Which adapters get a render device and thread (`crate::gpus`): `"all"`, a number, or
    /// a list of adapter indices; unset, one device on the default adapter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpus: Option<Gpus>,
    /// The directory of the store that keeps each session's operator edits across restarts
    /// (`mrdome.sqlite3` in it), relative to the working directory; made when missing.
    pub data: PathBuf,
    pub connections: ConnectionsFile,
    pub render: RenderFile,
    /// `[agones]`: the server runs as an Agones game server, and its sessions may come from
    /// allocations. Then the file may list no sessions.
    pub agones: Option<AgonesFile>,
    pub sessions: Vec<SessionConfig>,
}

/// `[agones]`: how the server behaves as an Agones game server (`mrdome serve --supervisor
/// agones`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgonesFile {
    /// Seconds between the render loop's health pings.
    pub health_every_s: f64,
    /// Seconds an allocated server goes on with no user before it drains and shuts down.
    pub idle_shutdown_s: f64,
    /// Most sessions the server hosts: the capacity of its Agones list `sessions`.
    pub max_sessions: usize,
}

impl Default for AgonesFile {
    fn default() -> Self {
        Self {
            health_every_s: 2.0,
            idle_shutdown_s: 60.0,
            max_sessions: 8,
        }
    }
}

/// The validated `[agones]` settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgonesSettings {
    pub health_every: Duration,
    pub idle_shutdown: Duration,
    pub max_sessions: usize,
}

impl AgonesFile {
    fn validate(self) -> Result<AgonesSettings, ConfigError> {
        let health_every = seconds(self.health_every_s, "agones.health_every_s")?;
        let idle_shutdown = seconds(self.idle_shutdown_s, "agones.idle_shutdown_s")?;
        // Agones lists hold at most 1000 values.
        if !(1..=1000).contains(&self.max_sessions) {
            return Err(ConfigError::Invalid(
                "agones.max_sessions must be from 1 to 1000".into(),
            ));
        }
        Ok(AgonesSettings {
            health_every,
            idle_shutdown,
            max_sessions: self.max_sessions,
        })
    }
}

/// `[render]`: what one frame, and one user, may cost the render device.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderFile {
    /// The most pixels a frame is drawn at, unless its session says otherwise: the render
    /// thread draws one frame at a time, so this bounds how long any user's frame keeps the
    /// others waiting. A larger camera frame is scaled down (in linear light) to the largest
    /// size of its aspect within it.
    pub max_pixels: u32,
    /// GPU memory, in MiB, that one user's frame targets may take; a frame size that needs
    /// more is refused with `frame_too_large`, before anything is allocated.
    pub user_target_mib: u64,
    /// GPU memory, in MiB, that all users' frame targets together may take; a new frame size
    /// that would take them over is refused with `frame_too_large` until others free theirs.
    pub target_mib: u64,
}

impl Default for RenderFile {
    fn default() -> Self {
        Self {
            max_pixels: 1920 * 1080,
            user_target_mib: 256,
            target_mib: 2048,
        }
    }
}

/// The validated `[render]` settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderLimits {
    pub max_pixels: u32,
    pub user_target_bytes: u64,
    pub target_bytes: u64,
}

impl From<RenderFile> for RenderLimits {
    fn from(file: RenderFile) -> Self {
        Self {
            max_pixels: file.max_pixels,
            user_target_bytes: file.user_target_mib << 20,
            target_bytes: file.target_mib << 20,
        }
    }
}

impl Default for RenderLimits {
    fn default() -> Self {
        RenderFile::default().into()
    }
}

impl Default for FileConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            scene: PathBuf::from("scenes/demo-dome.json"),
            max_users: 16,
            handshake_timeout_s: 10.0,
            shutdown_grace_s: 5.0,
            limits: Limits::default(),
            decode_ahead: DecodeAhead::Auto,
            gpus: None,
            data: PathBuf::from("mrdome-data"),
            connections: ConnectionsFile::default(),
            render: RenderFile::default(),
            agones: None,
            sessions: vec![SessionConfig::named("demo")],
        }
    }
}

/// What a [`FileConfig::redacted`] has in place of each token it had.
pub const REDACTED: &str = "redacted";

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path} is not valid: {source}")]
    Parse {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// The validated configuration the server runs with.
#[derive(Debug, Clone)]
pub struct Config {
    pub listen: SocketAddr,
    pub scene: PathBuf,
    pub max_users: usize,
    pub handshake_timeout: Duration,
    pub shutdown_grace: Duration,
    pub limits: Limits,
    pub decode_ahead: DecodeAhead,
    /// Which adapters get a render device (unset: one, on the default adapter).
    pub gpus: Option<Gpus>,
    /// Where the store is: the binary opens it there (`store::Store::open`) and hands it to
    /// the server.
    pub data: PathBuf,
    pub connections: Connections,
    pub render: RenderLimits,
    /// Present when the server runs as an Agones game server.
    pub agones: Option<AgonesSettings>,
    /// Each with its `max_render_pixels` filled in.
    pub sessions: Vec<SessionConfig>,
}

impl Default for Config {
    fn default() -> Self {
        FileConfig::default()
            .validate()
            .expect("the default configuration is valid")
    }
}

impl FileConfig {
    /// This configuration with every join token replaced by [`REDACTED`], as a recording keeps
    /// it: which roles need a token, and none of the tokens.
    pub fn redacted(&self) -> Self {
        let mut copy = self.clone();
        for session in &mut copy.sessions {
            for token in [
                &mut session.token,
                &mut session.operator_token,
                &mut session.display_token,
                &mut session.capture_token,
            ] {
                if token.is_some() {
                    *token = Some(REDACTED.to_owned());
                }
            }
        }
        copy
    }

    /// Reads a TOML configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_owned(),
            source,
        })
    }

    /// Checks every field and converts to the runtime form.
    pub fn validate(mut self) -> Result<Config, ConfigError> {
        let invalid = |m: &str| Err(ConfigError::Invalid(m.to_owned()));
        if self.max_users == 0 {
            return invalid("max_users must be at least 1");
        }
        let handshake_timeout = seconds(self.handshake_timeout_s, "handshake_timeout_s")?;
        let shutdown_grace = seconds(self.shutdown_grace_s, "shutdown_grace_s")?;
        let l = &self.limits;
        if l.max_width == 0
            || l.max_height == 0
            || l.max_frame_pixels == 0
            || l.max_frame_bytes == 0
        {
            return invalid("limits must all be positive");
        }
        if !(l.max_fps.is_finite() && l.max_fps > 0.0 && l.max_fps <= 1000.0) {
            return invalid("limits.max_fps must be in (0, 1000]");
        }
        if self.data.as_os_str().is_empty() {
            return invalid("data must name a directory");
        }
        if self.sessions.is_empty() && self.agones.is_none() {
            return invalid(
                "at least one [[sessions]] entry is needed (or an [agones] table, whose \
                 allocations bring them)",
            );
        }
        if let Some(gpus) = &self.gpus {
            gpus.validate().map_err(ConfigError::Invalid)?;
        }
        let render = self.render;
        if render.max_pixels == 0 || render.user_target_mib == 0 || render.target_mib == 0 {
            return invalid("render.max_pixels, user_target_mib and target_mib must be positive");
        }
        if render.user_target_mib > render.target_mib {
            return invalid("render.user_target_mib may not be more than render.target_mib");
        }
        if render.target_mib > 1 << 24 {
            return invalid("render.target_mib must be at most 16 TiB");
        }
        let agones = self.agones.map(AgonesFile::validate).transpose()?;
        check_sessions(&mut self.sessions, &self.scene, render.max_pixels)?;
        Ok(Config {
            listen: self.listen,
            scene: self.scene,
            max_users: self.max_users,
            handshake_timeout,
            shutdown_grace,
            limits: self.limits,
            decode_ahead: self.decode_ahead,
            gpus: self.gpus,
            data: self.data,
            connections: self.connections.validate()?,
            render: render.into(),
            agones,
            sessions: self.sessions,
        })
    }
}

/// Checks `sessions` as a configuration's (names unique and non-empty, each role's token its
/// own, scenes with names, palettes, domes) and fills in each one's `max_render_pixels`;
/// `default_scene` is the scene of a session that names none.
fn check_sessions(
    sessions: &mut [SessionConfig],
    default_scene: &Path,
    max_pixels: u32,
) -> Result<(), ConfigError> {
    let invalid = |m: &str| Err(ConfigError::Invalid(m.to_owned()));
    for session in sessions.iter_mut() {
        if session.max_render_pixels == Some(0) {
            return Err(ConfigError::Invalid(format!(
                "session {:?}: max_render_pixels must be positive",
                session.name
            )));
        }
        session.max_render_pixels.get_or_insert(max_pixels);
    }
    let mut names: Vec<&str> = sessions.iter().map(|s| s.name.as_str()).collect();
    names.sort_unstable();
    if names.windows(2).any(|w| w[0] == w[1]) || names.iter().any(|n| n.is_empty()) {
        return invalid("session names must be non-empty and unique");
    }
    for session in sessions.iter() {
        let mut tokens: Vec<&String> = session.tokens().collect();
        if tokens.iter().any(|t| t.is_empty()) {
            return Err(ConfigError::Invalid(format!(
                "session {:?}: a token may not be empty",
                session.name
            )));
        }
        tokens.sort_unstable();
        if tokens.windows(2).any(|w| w[0] == w[1]) {
            return Err(ConfigError::Invalid(format!(
                "session {:?}: each role needs a token of its own",
                session.name
            )));
        }
        let mut names = Vec::new();
        let first = session.scene.as_deref().unwrap_or(default_scene);
        for path in std::iter::once(first).chain(session.scenes.iter().map(PathBuf::as_path)) {
            let Some(name) = scene_name(path) else {
                return Err(ConfigError::Invalid(format!(
                    "session {:?}: scene {} has no file name to know it by",
                    session.name,
                    path.display()
                )));
            };
            if names.contains(&name) {
                return Err(ConfigError::Invalid(format!(
                    "session {:?}: two of its scenes are named {name:?}",
                    session.name
                )));
            }
            names.push(name);
        }
        if session.palette.as_ref().is_some_and(Vec::is_empty) {
            return Err(ConfigError::Invalid(format!(
                "session {:?}: a palette needs at least one colour",
                session.name
            )));
        }
        if let Some(dome) = &session.dome
            && let Err(why) = dome.domemaster().and_then(|_| dome.mesh_warp())
        {
            return Err(ConfigError::Invalid(format!(
                "session {:?}: {why}",
                session.name
            )));
        }
    }
    Ok(())
}

impl Config {
    /// This configuration serving `sessions` in place of its own, checked as the file's are.
    ///
    /// # Errors
    /// What [`FileConfig::validate`] says of sessions like these.
    pub fn with_sessions(&self, mut sessions: Vec<SessionConfig>) -> Result<Config, ConfigError> {
        check_sessions(&mut sessions, &self.scene, self.render.max_pixels)?;
        Ok(Config {
            sessions,
            ..self.clone()
        })
    }

    /// The session a hello names, if this server hosts it.
    pub fn session(&self, name: &str) -> Option<&SessionConfig> {
        self.sessions.iter().find(|s| s.name == name)
    }

    /// The scene file `session` serves: its own, else the top-level one.
    pub fn scene_of<'a>(&'a self, session: &'a SessionConfig) -> &'a Path {
        session.scene.as_deref().unwrap_or(&self.scene)
    }

    /// The settings of `other` that differ from these and take effect only at a restart:
    /// everything but the sessions and the top-level scene.
    pub fn restart_only_changes(&self, other: &Config) -> Vec<&'static str> {
        [
            ("listen", self.listen != other.listen),
            ("max_users", self.max_users != other.max_users),
            (
                "handshake_timeout_s",
                self.handshake_timeout != other.handshake_timeout,
            ),
            (
                "shutdown_grace_s",
                self.shutdown_grace != other.shutdown_grace,
            ),
            ("limits", self.limits != other.limits),
            ("decode_ahead", self.decode_ahead != other.decode_ahead),
            ("gpus", self.gpus != other.gpus),
            ("data", self.data != other.data),
            ("connections", self.connections != other.connections),
            ("agones", self.agones != other.agones),
            (
                "render.user_target_mib and target_mib",
                (self.render.user_target_bytes, self.render.target_bytes)
                    != (other.render.user_target_bytes, other.render.target_bytes),
            ),
        ]
        .into_iter()
        .filter_map(|(name, changed)| changed.then_some(name))
        .collect()
    }

    /// The scenes `session` may serve, by name: the one it starts with, then the others its
    /// operator may switch to.
    pub fn scenes_of<'a>(
        &'a self,
        session: &'a SessionConfig,
    ) -> impl Iterator<Item = (String, &'a Path)> {
        std::iter::once(self.scene_of(session))
            .chain(session.scenes.iter().map(PathBuf::as_path))
            .map(|path| (scene_name(path).unwrap_or_default(), path))
    }
}

/// The name a scene file is known by: its file name without the extension.
pub fn scene_name(path: &Path) -> Option<String> {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .map(str::to_owned)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_defaults() {
        let c: FileConfig = toml::from_str("").expect("parses");
        let c = c.validate().expect("valid");
        assert_eq!(c.listen.port(), 8080);
        assert_eq!(c.data, Path::new("mrdome-data"));
        assert!(c.session("demo").is_some());
    }

    #[test]
    fn an_agones_table_is_checked_and_lets_the_file_list_no_sessions() {
        let none: FileConfig = toml::from_str("sessions = []").expect("parses");
        let err = none.validate().expect_err("no sessions").to_string();
        assert!(err.contains("[agones]"), "{err}");
        let pod: FileConfig =
            toml::from_str("sessions = []\n[agones]\nidle_shutdown_s = 30").expect("parses");
        let pod = pod.validate().expect("valid");
        assert!(pod.sessions.is_empty());
        assert_eq!(
            pod.agones,
            Some(AgonesSettings {
                health_every: Duration::from_secs(2),
                idle_shutdown: Duration::from_secs(30),
                max_sessions: 8,
            })
        );
        for (bad, says) in [
            (
                "health_every_s = 0",
                "agones.health_every_s must be between 0 and 3600",
            ),
            ("idle_shutdown_s = -1", "idle_shutdown_s"),
            ("max_sessions = 0", "max_sessions must be from 1 to 1000"),
            ("max_sessions = 1001", "max_sessions must be from 1 to 1000"),
        ] {
            let file: FileConfig = toml::from_str(&format!("[agones]\n{bad}")).expect(bad);
            let err = file.validate().expect_err(bad).to_string();
            assert!(err.contains(says), "{bad}: {err}");
        }
        let unknown = toml::from_str::<FileConfig>("[agones]\nfleet = \"x\"");
        assert!(unknown.is_err());
    }

    #[test]
    fn sessions_given_later_are_checked_as_the_files_are() {
        let config = Config::default();
        let two = config
            .with_sessions(vec![SessionConfig::named("a"), SessionConfig::named("b")])
            .expect("valid");
        assert_eq!(two.sessions.len(), 2);
        assert_eq!(two.sessions[0].max_render_pixels, Some(1920 * 1080));
        let twice =
            config.with_sessions(vec![SessionConfig::named("a"), SessionConfig::named("a")]);
        assert!(twice.expect_err("same name").to_string().contains("unique"));
        let mut shared = SessionConfig::named("c");
        shared.token = Some("t".into());
        shared.operator_token = Some("t".into());
        let err = config
            .with_sessions(vec![shared])
            .expect_err("one token for two roles");
        assert!(err.to_string().contains("token of its own"), "{err}");
    }

    #[test]
    fn sample_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/mrdome.toml");
        FileConfig::load(&path)
            .expect("parses")
            .validate()
            .expect("valid");
    }

    #[test]
    fn token_comparison() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"ab"));
    }

    #[test]
    fn tokens_give_roles() {
        let open = SessionConfig {
            operator_token: Some("op".into()),
            capture_token: Some("cap".into()),
            ..SessionConfig::named("open")
        };
        assert_eq!(open.role_for(None), Some(Role::Visitor));
        assert_eq!(open.role_for(Some("op")), Some(Role::Operator));
        assert_eq!(open.role_for(Some("cap")), Some(Role::Capture));
        assert_eq!(open.role_for(Some("other")), Some(Role::Visitor));
        let locked = SessionConfig {
            token: Some("v".into()),
            display_token: Some("wall".into()),
            ..SessionConfig::named("locked")
        };
        assert_eq!(locked.role_for(None), None);
        assert_eq!(
            locked.role_for(Some("op")),
            None,
            "no operator token is set"
        );
        assert_eq!(locked.role_for(Some("v")), Some(Role::Visitor));
        assert_eq!(locked.role_for(Some("wall")), Some(Role::Display));
    }

    #[test]
    fn ambiguous_or_empty_tokens_and_empty_palettes_are_refused() {
        let same = r#"[[sessions]]
name = "a"
token = "x"
operator_token = "x""#;
        let err = toml::from_str::<FileConfig>(same)
            .expect("parses")
            .validate();
        assert!(err.is_err_and(|e| e.to_string().contains("a token of its own")));
        let empty = "[[sessions]]\nname = \"a\"\noperator_token = \"\"";
        assert!(
            toml::from_str::<FileConfig>(empty)
                .expect("parses")
                .validate()
                .is_err()
        );
        let palette = "[[sessions]]\nname = \"a\"\npalette = []";
        assert!(
            toml::from_str::<FileConfig>(palette)
                .expect("parses")
                .validate()
                .is_err()
        );
        let good = "[[sessions]]\nname = \"a\"\npalette = [\"#00c83c\", \"#d200be\"]";
        let c = toml::from_str::<FileConfig>(good)
            .expect("parses")
            .validate()
            .expect("valid");
        assert_eq!(c.sessions[0].palette.as_ref().map(Vec::len), Some(2));
    }

    #[test]
    fn a_dome_takes_its_defaults_and_bad_values_are_refused_naming_the_session() {
        let parse = |dome: &str| {
            toml::from_str::<FileConfig>(&format!(
                "[[sessions]]\nname = \"hall\"\n[sessions.dome]\n{dome}"
            ))
            .expect("parses")
            .validate()
        };
        let c = parse("").expect("valid");
        assert_eq!(c.sessions[0].dome, Some(DomeConfig::default()));
        let c =
            parse("size = 512\nfov_degrees = 220\ntilt_degrees = 20\neye = [1, 1.5, 0]\nfps = 2")
                .expect("valid");
        let dome = c.sessions[0].dome.clone().expect("a dome");
        assert_eq!((dome.size, dome.fov_degrees, dome.fps), (512, 220.0, 2.0));
        let c = parse("size = 400\ncrop = [0.1, 0.1, 0.0, 0.25]\noffset = [0.0, -0.1]\nbackground = \"#102030\"")
            .expect("valid");
        let dome = c.sessions[0].dome.clone().expect("a dome");
        assert_eq!(dome.output(), [320, 300]);
        assert_eq!(dome.background, KeyColor::new(0x10, 0x20, 0x30));
        let dir = std::env::temp_dir().join(format!("mrdome-mesh-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a directory");
        let mesh = dir.join("mirror.data");
        std::fs::write(
            &mesh,
            mrdome_model::mesh_warp::MeshWarp::identity(4, 3, 1.6).to_text(),
        )
        .expect("written");
        let c = parse(&format!(
            "mesh = {:?}\nprojector = [640, 400]",
            mesh.display().to_string()
        ))
        .expect("valid");
        assert_eq!(
            c.sessions[0].dome.as_ref().map(DomeConfig::output),
            Some([640, 400])
        );
        std::fs::write(&mesh, "2\n2 2\n0 0 0 0 1\n").expect("written");
        let err = parse(&format!("mesh = {:?}", mesh.display().to_string()))
            .expect_err("a mesh short of nodes")
            .to_string();
        assert!(
            err.contains("mirror.data") && err.contains("has 4 nodes"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
        for (bad, says) in [
            ("fov_degrees = 170", "field of view"),
            ("size = 0", "size"),
            ("size = 5000", "size"),
            ("fps = 0", "fps"),
            ("fps = 31", "fps"),
            ("tilt_degrees = 95", "tilt"),
            ("heading_degrees = nan", "heading"),
            ("mjpeg_readers = 0", "mjpeg_readers"),
            ("mjpeg_readers = 65", "mjpeg_readers"),
            ("crop = [0.6, 0, 0, 0]", "crop"),
            ("crop = [0.5, 0.5, 0, 0]", "crop leaves 0x"),
            ("offset = [0.7, 0]", "offset"),
            ("projector = [640, 480]", "give dome.mesh"),
            (
                "mesh = \"/nonexistent/mirror.data\"",
                "/nonexistent/mirror.data",
            ),
        ] {
            let err = parse(bad).expect_err(bad).to_string();
            assert!(err.contains("session \"hall\""), "{bad}: {err}");
            assert!(err.to_lowercase().contains(says), "{bad}: {err}");
        }
        assert!(
            toml::from_str::<FileConfig>("[[sessions]]\nname = \"a\"\n[sessions.dome]\nsizes = 3")
                .is_err(),
            "unknown dome keys are refused"
        );
        assert!(
            toml::from_str::<FileConfig>(
                "[[sessions]]\nname = \"a\"\n[sessions.dome]\nbackground = \"red\""
            )
            .is_err(),
            "a background that is no #rrggbb"
        );
        assert_eq!(
            toml::from_str::<FileConfig>("[[sessions]]\nname = \"a\"")
                .expect("parses")
                .sessions[0]
                .dome,
            None
        );
    }

    #[test]
    fn bad_values_are_refused() {
        let c: FileConfig = toml::from_str("max_users = 0").expect("parses");
        assert!(c.validate().is_err());
        let c: FileConfig = toml::from_str("handshake_timeout_s = -1").expect("parses");
        assert!(c.validate().is_err());
        let c: FileConfig = toml::from_str("data = \"\"").expect("parses");
        assert!(c.validate().is_err());
        assert!(toml::from_str::<FileConfig>("no_such_key = 1").is_err());
    }

    #[test]
    fn connection_limits_are_checked_and_named_when_wrong() {
        let good =
            "[connections]\nmax_per_ip = 4\nallowed_origins = [\"https://dome.example.org\"]";
        let c = toml::from_str::<FileConfig>(good)
            .expect("parses")
            .validate()
            .expect("valid");
        assert_eq!(c.connections.max_per_ip, 4);
        assert_eq!(c.connections.peer_timeout, Duration::from_secs(30));
        for (bad, named) in [
            ("max_per_ip = 0", "max_per_ip"),
            ("max_handshakes_per_s = 0", "max_handshakes_per_s"),
            ("send_buffer_bytes = 10", "send_buffer_bytes"),
            (
                "allowed_origins = [\"dome.example.org\"]",
                "allowed_origins",
            ),
            ("allowed_origins = [\"https://a.org/\"]", "allowed_origins"),
            (
                "ping_interval_s = 30\npeer_timeout_s = 20",
                "peer_timeout_s",
            ),
            ("slow_client_close_s = -1", "slow_client_close_s"),
            ("header_read_timeout_s = 0", "header_read_timeout_s"),
        ] {
            let text = format!("[connections]\n{bad}");
            let err = toml::from_str::<FileConfig>(&text)
                .expect("parses")
                .validate()
                .expect_err(bad);
            assert!(err.to_string().contains(named), "{bad}: {err}");
        }
    }
}
