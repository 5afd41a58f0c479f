//! Which [`Lifecycle`] `mrdome serve` runs under: nobody's, systemd's, or Agones' (with the
//! `agones` feature), chosen by name or found from the environment.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use crate::config::Config;
use crate::lifecycle::{Lifecycle, Systemd, Unsupervised};
use crate::state::ServerState;

/// What supervises the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Supervisor {
    /// Agones where the process was started as a game server (`AGONES_SDK_GRPC_PORT` set, and
    /// the binary built with the `agones` feature), else systemd where it runs as a
    /// `Type=notify` unit (`NOTIFY_SOCKET` set), else nobody.
    #[default]
    Auto,
    None,
    Systemd,
    Agones,
}

impl FromStr for Supervisor {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "none" => Ok(Self::None),
            "systemd" => Ok(Self::Systemd),
            "agones" => Ok(Self::Agones),
            other => Err(format!(
                "unknown supervisor {other:?}: auto, none, systemd or agones"
            )),
        }
    }
}

impl fmt::Display for Supervisor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::None => "none",
            Self::Systemd => "systemd",
            Self::Agones => "agones",
        })
    }
}

impl Supervisor {
    /// This choice with `Auto` resolved from the environment.
    fn resolve(self) -> Self {
        match self {
            Self::Auto
                if cfg!(feature = "agones")
                    && std::env::var_os("AGONES_SDK_GRPC_PORT").is_some() =>
            {
                Self::Agones
            }
            Self::Auto if std::env::var_os("NOTIFY_SOCKET").is_some() => Self::Systemd,
            Self::Auto => Self::None,
            chosen => chosen,
        }
    }
}

/// The lifecycle a server runs under, and what it needs to watch besides: an Agones game
/// server's allocations.
#[derive(Debug)]
pub struct Supervised {
    pub lifecycle: Arc<dyn Lifecycle>,
    pub chosen: Supervisor,
    #[cfg(feature = "agones")]
    allocations: Option<crate::agones::Allocations>,
}

impl Supervised {
    /// Starts supervision as `choice` says, for a server with `config`: for Agones, connects to
    /// the SDK server.
    ///
    /// # Errors
    /// Agones asked of a binary built without it, Agones without an `[agones]` table in the
    /// configuration, or an SDK server that does not answer.
    pub async fn start(choice: Supervisor, config: &Config) -> anyhow::Result<Self> {
        let chosen = choice.resolve();
        let lifecycle: Arc<dyn Lifecycle> = match chosen {
            Supervisor::Auto | Supervisor::None => Arc::new(Unsupervised),
            Supervisor::Systemd => {
                let systemd = Systemd::from_env();
                if let Some(timeout) = systemd.watchdog() {
                    tracing::info!(?timeout, "the service manager's watchdog is on");
                }
                Arc::new(systemd)
            }
            Supervisor::Agones => return Self::agones(config).await,
        };
        Ok(Self {
            lifecycle,
            chosen,
            #[cfg(feature = "agones")]
            allocations: None,
        })
    }

    #[cfg(feature = "agones")]
    async fn agones(config: &Config) -> anyhow::Result<Self> {
        let Some(settings) = config.agones else {
            anyhow::bail!(
                "--supervisor agones needs an [agones] table in the configuration (see \
                 deploy/mrdome.toml)"
            );
        };
        let (lifecycle, allocations) =
            crate::agones::connect(None, settings, config.max_users).await?;
        tracing::info!("an Agones game server");
        Ok(Self {
            lifecycle,
            chosen: Supervisor::Agones,
            allocations: Some(allocations),
        })
    }

    #[cfg(not(feature = "agones"))]
    #[allow(clippy::unused_async)] // the same signature as with the feature
    async fn agones(_: &Config) -> anyhow::Result<Self> {
        anyhow::bail!(
            "this mrdome was built without Agones: build it with `cargo build --release -p \
             mrdome --features agones` (which needs protoc)"
        )
    }

    /// Starts watching what the supervisor hands the server (an Agones game server's
    /// allocations) now that its state exists; the task ends once the server has stopped and
    /// told the supervisor so. `None` where there is nothing to watch.
    pub fn watch(&mut self, state: &Arc<ServerState>) -> Option<tokio::task::JoinHandle<()>> {
        #[cfg(feature = "agones")]
        if let Some(allocations) = self.allocations.take() {
            let state = Arc::clone(state);
            return Some(tokio::spawn(async move {
                if let Err(err) = allocations.run(state).await {
                    tracing::error!(cause = %err, "the Agones game server is not watched");
                }
            }));
        }
        let _ = state;
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn supervisors_are_named_and_a_wrong_name_says_the_right_ones() {
        for name in ["auto", "none", "systemd", "agones"] {
            let parsed: Supervisor = name.parse().expect(name);
            assert_eq!(parsed.to_string(), name);
        }
        let err = "k8s".parse::<Supervisor>().expect_err("unknown");
        assert!(err.contains("auto, none, systemd or agones"), "{err}");
        assert_eq!(Supervisor::Systemd.resolve(), Supervisor::Systemd);
    }

    #[cfg(not(feature = "agones"))]
    #[tokio::test]
    async fn agones_asked_of_a_build_without_it_says_how_to_build_it() {
        let err = Supervised::start(Supervisor::Agones, &Config::default())
            .await
            .expect_err("not built");
        assert!(err.to_string().contains("--features agones"), "{err}");
    }

    #[cfg(feature = "agones")]
    #[tokio::test]
    async fn agones_without_its_table_is_refused_before_connecting() {
        let err = Supervised::start(Supervisor::Agones, &Config::default())
            .await
            .expect_err("no table");
        assert!(err.to_string().contains("[agones] table"), "{err}");
    }
}
