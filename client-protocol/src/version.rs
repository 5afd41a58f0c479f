//! What two peers must agree on before anything else: the protocol version, the WebSocket
//! path, and how long the server waits for a hello. The version is checked once, in the
//! handshake (`hello.protocol_version`, answered by `welcome.protocol_version`); the binary
//! headers carry their own layout versions (see [`crate::frame`]) so that a header can grow
//! without a new protocol version.
//!
//! Versioning rules (also in `PROTOCOL.md`): the protocol version changes whenever a change
//! would make an existing peer misread something: a field that changes meaning or type, a
//! field or message that is removed or becomes required, a new message type, error code or
//! pixel format. Additions that old peers skip safely keep the version: new optional fields in
//! server messages (clients ignore unknown fields), stage timings appended to the rendered-frame
//! header, and bytes appended to either binary header (readers honour the header length).

use std::fmt;
use std::time::Duration;

use serde_json::Value;

use crate::error::{ErrorCode, ProtocolError};

/// The protocol version this crate speaks, sent in `hello` and `welcome`. Version 2 added
/// roles (`welcome.role`) and the error codes `forbidden` and `key_conflict`.
pub const PROTOCOL_VERSION: u16 = 2;

/// Protocol versions a server built from this crate accepts in a hello. It answers each client
/// in the client's version: a version-1 client joins as a visitor and never sees a code
/// version 1 lacks ([`crate::ErrorCode::for_version`]).
pub const SUPPORTED_VERSIONS: &[u16] = &[1, PROTOCOL_VERSION];

/// Path of the WebSocket endpoint: clients connect to `ws://HOST:PORT/ws`.
pub const WS_PATH: &str = "/ws";

/// How long the server waits, from the WebSocket upgrade, for a valid hello before it sends
/// `handshake_timeout` and closes with 4408. Clients use the same figure as their default
/// wait for the welcome.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Whether a hello's `protocol_version` is one this crate can serve.
pub fn is_supported(version: u16) -> bool {
    SUPPORTED_VERSIONS.contains(&version)
}

/// The client-safe text that goes with `unsupported_version`, naming what is supported so that
/// the person reading a client's log knows which build to fetch.
pub fn unsupported_version_message(version: impl fmt::Display) -> String {
    let supported: Vec<String> = SUPPORTED_VERSIONS.iter().map(u16::to_string).collect();
    format!(
        "protocol version {version} is not supported; this server speaks version {}",
        supported.join(", ")
    )
}

/// Refuses a hello whose `protocol_version` is present but unsupported, before the typed parse.
pub(crate) fn check_hello_version(hello: &Value) -> Result<(), ProtocolError> {
    match hello.get("protocol_version").and_then(Value::as_u64) {
        Some(v) if !u16::try_from(v).is_ok_and(is_supported) => Err(ProtocolError::new(
            ErrorCode::UnsupportedVersion,
            unsupported_version_message(v),
        )),
        // Missing or not an integer: the typed parse reports it as bad_handshake.
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_current_version_and_version_1_are_supported() {
        assert!(is_supported(PROTOCOL_VERSION));
        assert!(is_supported(1));
        assert!(!is_supported(0));
        assert!(!is_supported(PROTOCOL_VERSION + 1));
    }

    #[test]
    fn refusal_names_the_supported_versions() {
        let text = unsupported_version_message(7);
        assert!(
            text.contains('7') && text.contains(&PROTOCOL_VERSION.to_string()),
            "{text}"
        );
    }
}
