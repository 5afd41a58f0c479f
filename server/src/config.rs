//! Server configuration: the TOML file an operator edits (`deploy/mrdome.toml` is the sample),
//! merged with command-line overrides, validated once at start-up.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mrdome_protocol::Limits;
use serde::Deserialize;

/// One dome session that users may join: its scene and its optional join token.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub name: String,
    /// When set, a hello must carry exactly this token.
    #[serde(default)]
    pub token: Option<String>,
    /// The session's scene file, relative to the working directory; the top-level `scene`
    /// when unset.
    #[serde(default)]
    pub scene: Option<PathBuf>,
}

impl SessionConfig {
    /// A session anyone may join, serving the top-level scene.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            token: None,
            scene: None,
        }
    }
}

/// The configuration file as written on disk. Every field has a default, so an empty file is a
/// valid configuration.
#[derive(Debug, Clone, Deserialize)]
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
    pub sessions: Vec<SessionConfig>,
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
            sessions: vec![SessionConfig::named("demo")],
        }
    }
}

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
    pub fn validate(self) -> Result<Config, ConfigError> {
        let invalid = |m: &str| Err(ConfigError::Invalid(m.to_owned()));
        if self.max_users == 0 {
            return invalid("max_users must be at least 1");
        }
        let seconds = |s: f64, name: &str| {
            if s.is_finite() && s > 0.0 && s <= 3600.0 {
                Ok(Duration::from_secs_f64(s))
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be between 0 and 3600 seconds"
                )))
            }
        };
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
        if self.sessions.is_empty() {
            return invalid("at least one [[sessions]] entry is needed");
        }
        let mut names: Vec<&str> = self.sessions.iter().map(|s| s.name.as_str()).collect();
        names.sort_unstable();
        if names.windows(2).any(|w| w[0] == w[1]) || names.iter().any(|n| n.is_empty()) {
            return invalid("session names must be non-empty and unique");
        }
        Ok(Config {
            listen: self.listen,
            scene: self.scene,
            max_users: self.max_users,
            handshake_timeout,
            shutdown_grace,
            limits: self.limits,
            sessions: self.sessions,
        })
    }
}

impl Config {
    /// The session a hello names, if this server hosts it.
    pub fn session(&self, name: &str) -> Option<&SessionConfig> {
        self.sessions.iter().find(|s| s.name == name)
    }

    /// The scene file `session` serves: its own, else the top-level one.
    pub fn scene_of<'a>(&'a self, session: &'a SessionConfig) -> &'a Path {
        session.scene.as_deref().unwrap_or(&self.scene)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_defaults() {
        let c: FileConfig = toml::from_str("").expect("parses");
        let c = c.validate().expect("valid");
        assert_eq!(c.listen.port(), 8080);
        assert!(c.session("demo").is_some());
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
    fn bad_values_are_refused() {
        let c: FileConfig = toml::from_str("max_users = 0").expect("parses");
        assert!(c.validate().is_err());
        let c: FileConfig = toml::from_str("handshake_timeout_s = -1").expect("parses");
        assert!(c.validate().is_err());
        assert!(toml::from_str::<FileConfig>("no_such_key = 1").is_err());
    }
}
