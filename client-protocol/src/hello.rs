//! The hello: the first message of every connection, naming the session, the user, their key
//! colour and the output they want. Its checks live here because they decide the handshake's
//! answer: the protocol version is read before anything else, so that a newer client is told
//! `unsupported_version` rather than that its (newer) fields are wrong.

use serde::{Deserialize, Serialize};

use crate::error::{ErrorCode, ProtocolError};
use crate::key_color::KeyColor;
use crate::output::OutputFormat;
use crate::version::{self, PROTOCOL_VERSION};

/// Longest `user_name` and `session`, in UTF-8 bytes.
pub const MAX_NAME_BYTES: usize = 64;
/// Longest join `token`, in UTF-8 bytes.
pub const MAX_TOKEN_BYTES: usize = 1024;

/// The first message on every connection: who the user is and what they want back.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    /// Must be one the server supports ([`PROTOCOL_VERSION`]).
    pub protocol_version: u16,
    /// The dome session to join, 1..=64 bytes, no control characters.
    pub session: String,
    /// Join token, if the session requires one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
    /// Shown to other users and in server logs, 1..=64 bytes, no control characters.
    pub user_name: String,
    /// The colour the cloth has in this user's camera.
    pub key_color: KeyColor,
    /// Encoding of rendered frames; JPEG quality 85 when omitted.
    #[serde(default)]
    pub output: OutputFormat,
}

impl Hello {
    /// A hello for the current protocol version with no token and the default output.
    pub fn new(
        session: impl Into<String>,
        user_name: impl Into<String>,
        key_color: KeyColor,
    ) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            session: session.into(),
            token: None,
            user_name: user_name.into(),
            key_color,
            output: OutputFormat::default(),
        }
    }

    pub fn with_token(self, token: impl Into<String>) -> Self {
        Self {
            token: Some(token.into()),
            ..self
        }
    }

    pub fn with_output(self, output: OutputFormat) -> Self {
        Self { output, ..self }
    }

    /// Checks what the JSON types cannot: version, name lengths, output ranges.
    ///
    /// # Errors
    /// `unsupported_version`, or `bad_handshake` naming the field.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if !version::is_supported(self.protocol_version) {
            return Err(ProtocolError::new(
                ErrorCode::UnsupportedVersion,
                version::unsupported_version_message(self.protocol_version),
            ));
        }
        check_text("session", &self.session, 1, MAX_NAME_BYTES)?;
        check_text("user_name", &self.user_name, 1, MAX_NAME_BYTES)?;
        if let Some(token) = &self.token {
            check_text("token", token, 0, MAX_TOKEN_BYTES)?;
        }
        self.output.validate()
    }
}

fn check_text(field: &str, value: &str, min: usize, max: usize) -> Result<(), ProtocolError> {
    let refuse =
        |why: String| ProtocolError::new(ErrorCode::BadHandshake, format!("{field} {why}"));
    if value.len() < min || value.len() > max {
        return Err(refuse(format!(
            "must be {min}..={max} bytes, got {}",
            value.len()
        )));
    }
    if value.chars().any(char::is_control) {
        return Err(refuse("must not contain control characters".to_owned()));
    }
    Ok(())
}
