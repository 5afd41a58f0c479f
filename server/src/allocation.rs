//! Sessions that arrive with an allocation: an orchestrator (Agones) hands the server the
//! sessions to host in the allocated game server's metadata, and the server serves them
//! through the same path a reload of its configuration takes. Also when an allocated server
//! has had no user long enough to drain and give itself back ([`IdleShutdown`]).
//!
//! The metadata is the annotation [`SESSIONS_ANNOTATION`]: a JSON array of sessions, each with
//! the keys of a `[[sessions]]` table of the configuration file.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::{Config, SessionConfig};
use crate::state::{Reloaded, ServerState};
use crate::world::Scenes;

/// The annotation of an allocated game server that names the sessions to host.
pub const SESSIONS_ANNOTATION: &str = "mrdome.dev/sessions";

/// Why an allocation's sessions were not hosted.
#[derive(Debug, thiserror::Error)]
pub enum AllocationError {
    #[error(
        "annotation {SESSIONS_ANNOTATION} is not a JSON array of sessions (the keys of a \
         [[sessions]] table): {0}"
    )]
    Parse(#[from] serde_json::Error),
    #[error("annotation {SESSIONS_ANNOTATION} names no session")]
    Empty,
    #[error("{wanted} sessions would be hosted, and the server hosts at most {max}")]
    TooMany { wanted: usize, max: usize },
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("{0}")]
    Scenes(#[from] crate::world::ScenesError),
    #[error("{0}")]
    Serve(#[from] crate::state::ServeError),
    #[error("loading the scenes panicked: {0}")]
    Panicked(String),
}

/// The sessions an annotation's text names.
///
/// # Errors
/// Text that is not a JSON array of sessions, or an empty one.
pub fn sessions_from_annotation(text: &str) -> Result<Vec<SessionConfig>, AllocationError> {
    let sessions: Vec<SessionConfig> = serde_json::from_str(text)?;
    if sessions.is_empty() {
        return Err(AllocationError::Empty);
    }
    Ok(sessions)
}

/// Serves `sessions` beside those served now, as a reload of the configuration would: a
/// session of the same name is replaced by the allocation's (its users are removed if its
/// scenes change), every other session goes on as it is. The scenes load on the blocking pool.
/// The server keeps the allocation's sessions through later reloads of its configuration
/// ([`with_allocated`]).
///
/// # Errors
/// Sessions the configuration's checks refuse, more than `max_sessions` in all, or a scene
/// that does not load; nothing changes then.
pub async fn host(
    state: &Arc<ServerState>,
    sessions: Vec<SessionConfig>,
    max_sessions: usize,
) -> Result<Reloaded, AllocationError> {
    let mut hosted = state.hosted.lock().await;
    let base = hosted.config.as_ref().unwrap_or(&state.config);
    let mut all: Vec<SessionConfig> = state
        .worlds()
        .iter()
        .map(|world| world.config())
        .filter(|served| !sessions.iter().any(|s| s.name == served.name))
        .collect();
    all.extend(sessions.iter().cloned());
    if all.len() > max_sessions {
        return Err(AllocationError::TooMany {
            wanted: all.len(),
            max: max_sessions,
        });
    }
    let config = base.with_sessions(all)?;
    let (config, scenes) = tokio::task::spawn_blocking(move || {
        let scenes = Scenes::load(&config)?;
        Ok::<_, AllocationError>((config, scenes))
    })
    .await
    .map_err(|join| AllocationError::Panicked(join.to_string()))??;
    let reloaded = state.reload(config, scenes).await?;
    hosted
        .allocated
        .retain(|kept| !sessions.iter().any(|s| s.name == kept.name));
    hosted.allocated.extend(sessions);
    Ok(reloaded)
}

/// `config` (read again from its file) with the sessions allocations have handed the server:
/// an allocated session replaces the file's session of its name, and `shadowed` names those.
///
/// # Errors
/// What the configuration's checks refuse in the sessions together, or more of them than
/// `max_sessions` (the Agones List's capacity) where the server has one.
pub fn with_allocated(
    config: &Config,
    allocated: &[SessionConfig],
    max_sessions: Option<usize>,
) -> Result<(Config, Vec<String>), AllocationError> {
    if allocated.is_empty() {
        return Ok((config.clone(), Vec::new()));
    }
    let (shadowed, mut sessions): (Vec<SessionConfig>, Vec<SessionConfig>) = config
        .sessions
        .iter()
        .cloned()
        .partition(|file| allocated.iter().any(|a| a.name == file.name));
    sessions.extend(allocated.iter().cloned());
    if let Some(max) = max_sessions
        && sessions.len() > max
    {
        return Err(AllocationError::TooMany {
            wanted: sessions.len(),
            max,
        });
    }
    let merged = config.with_sessions(sessions)?;
    Ok((merged, shadowed.into_iter().map(|s| s.name).collect()))
}

/// When an allocated server has been empty long enough to drain: `after` with no user, counted
/// from the allocation or from the last user's leaving, whichever came later. An unallocated
/// server is never drained for being empty: it waits, ready, for its allocation.
#[derive(Debug, Clone)]
pub struct IdleShutdown {
    after: Duration,
    /// Since when the allocated server has had no user.
    empty_since: Option<Instant>,
    allocated: bool,
}

impl IdleShutdown {
    pub fn new(after: Duration) -> Self {
        Self {
            after,
            empty_since: None,
            allocated: false,
        }
    }

    /// The server was allocated at `now` (again: nothing changes).
    pub fn allocated(&mut self, now: Instant) {
        if !self.allocated {
            self.allocated = true;
            self.empty_since = Some(now);
        }
    }

    /// Whether the server is allocated.
    pub fn is_allocated(&self) -> bool {
        self.allocated
    }

    /// Whether the server, with `users` connected at `now`, should drain and shut down.
    pub fn due(&mut self, now: Instant, users: u64) -> bool {
        if !self.allocated {
            return false;
        }
        if users > 0 {
            self.empty_since = None;
            return false;
        }
        let since = *self.empty_since.get_or_insert(now);
        now.saturating_duration_since(since) >= self.after
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    #[test]
    fn an_annotation_is_a_json_array_of_session_tables() {
        let sessions = sessions_from_annotation(
            r#"[{"name": "north", "scene": "scenes/fire.json", "token": "v", "operator_token": "o"},
                {"name": "south"}]"#,
        )
        .expect("parses");
        assert_eq!(sessions.len(), 2);
        assert_eq!(sessions[0].operator_token.as_deref(), Some("o"));
        assert_eq!(sessions[1].name, "south");
        for (bad, says) in [
            ("", "not a JSON array"),
            ("{\"name\": \"x\"}", "not a JSON array"),
            ("[]", "names no session"),
            (
                "[{\"name\": \"x\", \"colour\": 1}]",
                "unknown field `colour`",
            ),
            ("[{\"token\": \"t\"}]", "missing field `name`"),
        ] {
            let err = sessions_from_annotation(bad).expect_err(bad).to_string();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn a_reloaded_configuration_keeps_the_allocated_sessions_over_the_files_of_their_names() {
        let file = crate::config::Config::default()
            .with_sessions(vec![SessionConfig::named("a"), SessionConfig::named("b")])
            .expect("valid");
        let mut b = SessionConfig::named("b");
        b.token = Some("allocated".into());
        let (merged, shadowed) =
            with_allocated(&file, &[b, SessionConfig::named("c")], None).expect("valid");
        let names: Vec<&str> = merged.sessions.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert_eq!(
            merged.session("b").and_then(|s| s.token.as_deref()),
            Some("allocated")
        );
        assert_eq!(shadowed, ["b"]);
        let (same, none) = with_allocated(&file, &[], None).expect("valid");
        assert_eq!(same.sessions.len(), 2);
        assert!(none.is_empty());
        // Allocated sessions the file's checks refuse together are refused.
        let err = with_allocated(
            &file,
            &[SessionConfig::named("c"), SessionConfig::named("c")],
            None,
        );
        assert!(err.is_err(), "two allocated sessions named c");
        // The Agones List holds at most `max_sessions`: a file that would pass it is refused.
        let one = [SessionConfig::named("c")];
        assert!(with_allocated(&file, &one, Some(3)).is_ok());
        let err = with_allocated(&file, &one, Some(2)).expect_err("three sessions, two fit");
        assert!(err.to_string().contains("at most 2"), "{err}");
    }

    #[test]
    fn an_allocated_server_drains_once_empty_for_long_enough_and_never_before_allocation() {
        let clock = ManualClock::new();
        let at = |s: u64| clock.now() + Duration::from_secs(s);
        let mut idle = IdleShutdown::new(Duration::from_secs(60));
        // Ready and empty for an hour: it waits for its allocation.
        assert!(!idle.due(at(3600), 0));
        idle.allocated(at(3600));
        assert!(idle.is_allocated());
        assert!(!idle.due(at(3659), 0), "59 s after the allocation");
        // A visitor comes, stays, leaves: the minute counts from the leaving.
        assert!(!idle.due(at(3650), 1));
        assert!(!idle.due(at(4000), 2));
        assert!(!idle.due(at(4010), 0));
        idle.allocated(at(4011));
        assert!(!idle.due(at(4069), 0));
        assert!(idle.due(at(4070), 0));
    }

    #[test]
    fn an_allocation_no_one_joins_drains_after_the_wait() {
        let clock = ManualClock::new();
        let mut idle = IdleShutdown::new(Duration::from_secs(5));
        idle.allocated(clock.now());
        assert!(idle.due(clock.now() + Duration::from_secs(5), 0));
    }
}
