//! The error vocabulary shared by server and clients: stable [`ErrorCode`] strings, which of
//! them end a connection and with which WebSocket close code, and [`ProtocolError`], the
//! code-plus-message that parsing a JSON message yields. Codes are part of the wire format: a
//! client may branch on them, so a code is never renamed or reused.
//!
//! The rule that decides fatality is phase, not code: every error in the handshake ends the
//! connection (error message, then close); after the welcome, errors about one frame or one
//! control message are answered with `"fatal": false` and the session continues. Only
//! `shutting_down` (and an `internal` failure the server cannot recover from) ends a session.

use std::fmt;

use serde::{Deserialize, Serialize};

/// WebSocket close codes the server uses. 1000 to 1009 are RFC 6455's; the 44xx/45xx codes
/// are in the private-use range and mirror the HTTP status a web developer would expect.
pub mod close {
    /// The client said bye (or closed first); nothing went wrong.
    pub const NORMAL: u16 = 1000;
    /// The server is shutting down.
    pub const GOING_AWAY: u16 = 1001;
    /// The peer broke WebSocket framing (RFC 6455): an unmasked client frame, a reserved
    /// opcode or bit.
    pub const PROTOCOL_ERROR: u16 = 1002;
    /// A text message that is not UTF-8 (RFC 6455).
    pub const INVALID_PAYLOAD: u16 = 1007;
    /// A message over the WebSocket layer's size limit (RFC 6455): see
    /// `Limits::max_camera_message_bytes`.
    pub const MESSAGE_TOO_BIG: u16 = 1009;
    /// The handshake failed on the client's input: `bad_handshake`, `handshake_required`,
    /// `bad_message` or `unknown_message` before the welcome.
    pub const BAD_REQUEST: u16 = 4400;
    /// `unauthorized`: the join token was missing or wrong.
    pub const UNAUTHORIZED: u16 = 4401;
    /// `unknown_session`.
    pub const UNKNOWN_SESSION: u16 = 4404;
    /// `unsupported_version`.
    pub const UNSUPPORTED_VERSION: u16 = 4406;
    /// `handshake_timeout`: no valid hello in time.
    pub const HANDSHAKE_TIMEOUT: u16 = 4408;
    /// `removed`: the session's operator removed this user.
    pub const REMOVED: u16 = 4403;
    /// `server_full`: try again later.
    pub const SERVER_FULL: u16 = 4429;
    /// The peer sent nothing, not even a pong to the server's pings, for the server's peer
    /// timeout: taken for gone. No error message precedes it.
    pub const PEER_TIMEOUT: u16 = 4410;
    /// The peer read its rendered frames slower than they came (each replaced by the next
    /// before it went out) for the server's limit. No error message precedes it: ask for
    /// smaller frames (`set_output`) or send fewer.
    pub const TOO_SLOW: u16 = 4412;
    /// `internal`: the server failed and cannot continue this connection.
    pub const INTERNAL: u16 = 4500;
}

/// A stable, client-visible error code. Serialised as its snake_case name (`"bad_header"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// A text message that is not valid JSON, or has a field of the wrong type or name.
    BadMessage,
    /// A JSON message whose `type` this server does not know.
    UnknownMessage,
    /// The first message was not a hello.
    HandshakeRequired,
    /// A hello whose fields are invalid (key colour syntax, output format, user name, ...).
    BadHandshake,
    /// A protocol version (hello) or header version (camera frame) this server cannot read.
    UnsupportedVersion,
    /// The join token was missing or wrong.
    Unauthorized,
    /// The hello named a session that does not exist.
    UnknownSession,
    /// No room for another user; retry later.
    ServerFull,
    /// No valid hello arrived in time.
    HandshakeTimeout,
    /// A camera-frame header that is truncated, has the wrong magic, a bad header length,
    /// non-zero reserved bytes or an unknown pixel format.
    BadHeader,
    /// A frame over `max_frame_pixels` or `max_frame_bytes`.
    FrameTooLarge,
    /// Width or height zero or over `max_width` / `max_height`.
    BadDimensions,
    /// The payload length disagrees with the message length or with the pixel format.
    PayloadMismatch,
    /// The pose in a frame or pose message is not finite, not a unit quaternion, or has
    /// impossible intrinsics.
    BadPose,
    /// The payload parsed as a frame but the image inside does not decode.
    UndecodableImage,
    /// A message that the server takes only so often (environment captures) came too soon
    /// after the last ones and was dropped.
    RateLimited,
    /// The server failed; the message says nothing more about why.
    Internal,
    /// The server is stopping; the connection closes with 1001.
    ShuttingDown,
    /// The user's role may not send this message (a visitor's `set_light`, a display's camera
    /// frame). Nothing changed. Since protocol version 2.
    Forbidden,
    /// The key colour is within keying distance of another user's in the same session; the
    /// message names the nearest free colour of the session's palette. Since protocol
    /// version 2.
    KeyConflict,
    /// The session's operator removed this user; close 4403 follows. Since protocol version 2.
    Removed,
}

/// Where in a connection's life an error happens, which decides whether it ends the connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// From the WebSocket upgrade until the welcome is sent.
    Handshake,
    /// After the welcome.
    Session,
}

impl ErrorCode {
    /// Every code, in documentation order.
    pub const ALL: [ErrorCode; 21] = [
        Self::BadMessage,
        Self::UnknownMessage,
        Self::HandshakeRequired,
        Self::BadHandshake,
        Self::UnsupportedVersion,
        Self::Unauthorized,
        Self::UnknownSession,
        Self::ServerFull,
        Self::HandshakeTimeout,
        Self::BadHeader,
        Self::FrameTooLarge,
        Self::BadDimensions,
        Self::PayloadMismatch,
        Self::BadPose,
        Self::UndecodableImage,
        Self::RateLimited,
        Self::Internal,
        Self::ShuttingDown,
        Self::Forbidden,
        Self::KeyConflict,
        Self::Removed,
    ];

    /// The wire string, identical to the serde form.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::BadMessage => "bad_message",
            Self::UnknownMessage => "unknown_message",
            Self::HandshakeRequired => "handshake_required",
            Self::BadHandshake => "bad_handshake",
            Self::UnsupportedVersion => "unsupported_version",
            Self::Unauthorized => "unauthorized",
            Self::UnknownSession => "unknown_session",
            Self::ServerFull => "server_full",
            Self::HandshakeTimeout => "handshake_timeout",
            Self::BadHeader => "bad_header",
            Self::FrameTooLarge => "frame_too_large",
            Self::BadDimensions => "bad_dimensions",
            Self::PayloadMismatch => "payload_mismatch",
            Self::BadPose => "bad_pose",
            Self::UndecodableImage => "undecodable_image",
            Self::RateLimited => "rate_limited",
            Self::Internal => "internal",
            Self::ShuttingDown => "shutting_down",
            Self::Forbidden => "forbidden",
            Self::KeyConflict => "key_conflict",
            Self::Removed => "removed",
        }
    }

    /// The first protocol version with this code.
    pub fn since_version(self) -> u16 {
        match self {
            Self::Forbidden | Self::KeyConflict | Self::Removed => 2,
            _ => 1,
        }
    }

    /// This code as a peer speaking `version` knows it: a code newer than the peer becomes the
    /// older code it would have had (`forbidden` a `bad_message`, `key_conflict` a
    /// `bad_handshake` in the handshake and a `bad_message` after it, `removed` an `internal`).
    pub fn for_version(self, version: u16, phase: Phase) -> Self {
        if version >= self.since_version() {
            return self;
        }
        match (self, phase) {
            (Self::KeyConflict, Phase::Handshake) => Self::BadHandshake,
            (Self::Removed, _) => Self::Internal,
            _ => Self::BadMessage,
        }
    }

    /// Whether an error with this code ends the connection when it happens in `phase`.
    ///
    /// `internal` after the handshake is recoverable by default (one frame is lost); a server
    /// that cannot go on sends it with `fatal: true` instead and closes with 4500.
    pub fn is_fatal_in(self, phase: Phase) -> bool {
        match phase {
            Phase::Handshake => true,
            Phase::Session => matches!(self, Self::ShuttingDown | Self::Removed),
        }
    }

    /// Whether this code only ever arises before the welcome.
    pub fn is_handshake_only(self) -> bool {
        matches!(
            self,
            Self::HandshakeRequired
                | Self::BadHandshake
                | Self::Unauthorized
                | Self::UnknownSession
                | Self::ServerFull
                | Self::HandshakeTimeout
        )
    }

    /// The WebSocket close code that follows this error when it ends the connection, or
    /// `None` for codes that are only ever sent as recoverable frame errors.
    pub fn close_code(self) -> Option<u16> {
        match self {
            Self::BadMessage
            | Self::UnknownMessage
            | Self::HandshakeRequired
            | Self::BadHandshake
            | Self::KeyConflict => Some(close::BAD_REQUEST),
            Self::UnsupportedVersion => Some(close::UNSUPPORTED_VERSION),
            Self::Unauthorized => Some(close::UNAUTHORIZED),
            Self::UnknownSession => Some(close::UNKNOWN_SESSION),
            Self::ServerFull => Some(close::SERVER_FULL),
            Self::HandshakeTimeout => Some(close::HANDSHAKE_TIMEOUT),
            Self::Internal => Some(close::INTERNAL),
            Self::Removed => Some(close::REMOVED),
            Self::ShuttingDown => Some(close::GOING_AWAY),
            Self::BadHeader
            | Self::FrameTooLarge
            | Self::BadDimensions
            | Self::PayloadMismatch
            | Self::BadPose
            | Self::UndecodableImage
            | Self::RateLimited
            | Self::Forbidden => None,
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A JSON message that was refused: the code to send back and a message that is safe to show
/// the client (it names the offending field or value, never server internals).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ProtocolError {
    code: ErrorCode,
    message: String,
}

impl ProtocolError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }

    pub fn code(&self) -> ErrorCode {
        self.code
    }

    /// The client-safe explanation, without the code.
    pub fn message(&self) -> &str {
        &self.message
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn as_str_matches_serde() {
        for code in ErrorCode::ALL {
            let json = serde_json::to_string(&code).expect("serialise");
            assert_eq!(json, format!("\"{}\"", code.as_str()));
            let back: ErrorCode = serde_json::from_str(&json).expect("deserialise");
            assert_eq!(back, code);
        }
    }

    #[test]
    fn every_handshake_code_has_a_close_code() {
        for code in ErrorCode::ALL.into_iter().filter(|c| c.is_handshake_only()) {
            let close = code.close_code().expect("handshake codes close");
            assert!((4400..4500).contains(&close), "{code} -> {close}");
        }
        assert_eq!(
            ErrorCode::ShuttingDown.close_code(),
            Some(close::GOING_AWAY)
        );
        assert_eq!(ErrorCode::BadPose.close_code(), None);
    }

    #[test]
    fn a_version_1_peer_hears_every_newer_code_as_an_old_one_of_the_same_fatality() {
        for code in ErrorCode::ALL {
            for phase in [Phase::Handshake, Phase::Session] {
                let old = code.for_version(1, phase);
                assert_eq!(old.since_version(), 1, "{code} -> {old}");
                // `removed` is sent fatal, as `internal` can be after the welcome.
                if code != ErrorCode::Removed {
                    assert_eq!(old.is_fatal_in(phase), code.is_fatal_in(phase));
                }
                assert_eq!(code.for_version(2, phase), code);
                if code.since_version() == 1 {
                    assert_eq!(old, code);
                }
            }
        }
        let (key, forbidden) = (ErrorCode::KeyConflict, ErrorCode::Forbidden);
        assert_eq!(
            key.for_version(1, Phase::Handshake),
            ErrorCode::BadHandshake
        );
        assert_eq!(key.for_version(1, Phase::Session), ErrorCode::BadMessage);
        assert_eq!(
            forbidden.for_version(1, Phase::Session),
            ErrorCode::BadMessage
        );
        // A refusal in the handshake closes alike in either version.
        assert_eq!(key.close_code(), ErrorCode::BadHandshake.close_code());
    }

    #[test]
    fn only_shutdown_and_removal_are_fatal_after_the_handshake() {
        for code in ErrorCode::ALL {
            assert!(code.is_fatal_in(Phase::Handshake));
            assert_eq!(
                code.is_fatal_in(Phase::Session),
                matches!(code, ErrorCode::ShuttingDown | ErrorCode::Removed)
            );
        }
    }
}
