//! The JSON text messages: what a client may say ([`ClientMessage`]), what the server answers
//! ([`ServerMessage`]), and the parse that turns a client's text into a message the server can
//! act on without further checks. Every message is an object whose `"type"` names it.
//!
//! Client messages are parsed strictly (unknown fields are refused) so that a typo in a client
//! fails loudly instead of being ignored. Server messages are parsed leniently (unknown fields
//! are skipped) so that a server may add informational fields without breaking old clients.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::color_transfer::{ColorTransferSettings, ColorTransferUpdate, ReferenceUsed};
use crate::error::{ErrorCode, Phase, ProtocolError};
use crate::frame::{CameraFrame, FrameError};
use crate::keying::{KeySettings, KeyUpdate};
use crate::lights::{Flashlight, LightSpec, Picked};
use crate::pose::Pose;
use crate::surfaces::{SurfaceRecord, TracedSurface};
use crate::version::check_hello_version;

pub use crate::hello::{Hello, MAX_NAME_BYTES, MAX_TOKEN_BYTES};
pub use crate::key_color::{KeyColor, KeyColorError};
pub use crate::limits::Limits;
pub use crate::output::{DEFAULT_JPEG_QUALITY, OutputFormat};

/// Longest text message the server reads; longer ones are `bad_message` unread.
pub const MAX_TEXT_MESSAGE_BYTES: usize = 64 * 1024;

/// Client to server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    Hello(Hello),
    /// A pose between frames, so the server can re-render with fresh head motion before the
    /// next camera frame arrives.
    Pose {
        pose: Pose,
        capture_time_us: u64,
    },
    /// Change the encoding of rendered frames; answered by [`ServerMessage::Output`].
    SetOutput {
        output: OutputFormat,
    },
    /// Override some of the scene's colour-transfer knobs for this user's frames; answered by
    /// [`ServerMessage::ColorTransfer`] with the settings now in force.
    SetColorTransfer(ColorTransferUpdate),
    /// Change this user's key colour or key settings; answered by [`ServerMessage::Key`].
    SetKey(KeyUpdate),
    /// Estimate this user's key colour and similarity from their next camera frame, which
    /// should show bare cloth; answered by [`ServerMessage::Key`] (or an error).
    CalibrateKey {},
    /// Add a light to the shared scene, or move, re-aim or change the one with its id; every
    /// user's next frame shows it. Answered by [`ServerMessage::Lights`].
    SetLight {
        light: LightSpec,
    },
    /// Remove the light with this id from the shared scene; answered by
    /// [`ServerMessage::Lights`].
    RemoveLight {
        id: String,
    },
    /// Ask for every light users control in the shared scene, changing none; answered by
    /// [`ServerMessage::Lights`].
    GetLights {},
    /// Turn this user's flashlight on (a spot at their camera that follows their pose) or off;
    /// answered by [`ServerMessage::Lights`].
    SetFlashlight(Flashlight),
    /// Point the wand: the nearest virtual object on the ray from this user's camera, through
    /// `pixel` of their last frame or straight ahead; answered by [`ServerMessage::Picked`].
    Pick {
        #[serde(default)]
        pixel: Option<[f32; 2]>,
    },
    /// Capture a real surface from an outline traced on a camera frame (operator or capture
    /// role): the session's phantom with its id becomes the surface, for every user. Answered
    /// by [`ServerMessage::Surface`].
    TraceSurface(TracedSurface),
    /// Answered by [`ServerMessage::Pong`] with the same nonce, so a client can measure the
    /// round trip through the server's message handling.
    Ping {
        nonce: u64,
    },
    /// The client is leaving; the server closes with 1000.
    Bye {},
}

/// What a user may do in their session, decided by the join token they bring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Camera frames, pose, and their own settings (output, key, colour transfer, flashlight,
    /// pick).
    Visitor,
    /// Everything a visitor may, and the session's shared state: its lights.
    Operator,
    /// Receives the session's dome output; sends no camera frames.
    Display,
    /// Sends live environment captures.
    Capture,
}

impl Role {
    pub const ALL: [Role; 4] = [Self::Visitor, Self::Operator, Self::Display, Self::Capture];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Visitor => "visitor",
            Self::Operator => "operator",
            Self::Display => "display",
            Self::Capture => "capture",
        }
    }

    /// Whether this role may send camera frames (and so has a key colour that counts).
    pub fn sends_camera(self) -> bool {
        matches!(self, Self::Visitor | Self::Operator)
    }

    /// Whether this role may change the session's shared lights.
    pub fn edits_shared_state(self) -> bool {
        self == Self::Operator
    }

    /// Whether this role may capture real surfaces (`trace_surface`).
    pub fn captures_surfaces(self) -> bool {
        matches!(self, Self::Capture | Self::Operator)
    }

    /// Whether this role may send live environment captures.
    pub fn sends_environment(self) -> bool {
        matches!(self, Self::Capture | Self::Operator)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The server accepted the hello.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    pub protocol_version: u16,
    /// This user's id within the session, unique while the server runs.
    pub user_id: u64,
    pub session: String,
    pub limits: WelcomeLimits,
    /// The encoding the server will actually send.
    pub output: OutputFormat,
    /// The role the join token gave (protocol version 2; absent for version 1, where every
    /// user is a visitor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub role: Option<Role>,
}

/// The limits a welcome announces: those on each camera frame, and how many users the server
/// takes at once.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WelcomeLimits {
    #[serde(flatten)]
    pub frames: Limits,
    /// Most users connected to the server at once, over all its sessions; the next hello is
    /// refused with `server_full`. Absent from an older server's welcome.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_users: Option<u32>,
    /// The most pixels this session draws a frame at: a larger camera frame is drawn scaled
    /// down to the largest size of its aspect within it, and its rendered frame has that size.
    /// Absent from an older server's welcome (it draws every frame at its own size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_render_pixels: Option<u32>,
}

/// Something the server refused. Fatal errors are followed by a close.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorMessage {
    pub code: ErrorCode,
    /// For people: says what was wrong and with which value; never server internals.
    pub message: String,
    /// True when the server closes the connection after this message.
    pub fatal: bool,
    /// Sequence number of the camera frame this error is about, when it is about one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<u64>,
}

/// Server to client.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    Welcome(Welcome),
    Error(ErrorMessage),
    Pong {
        nonce: u64,
    },
    /// Acknowledges `set_output`: frames from now on use this encoding.
    Output {
        output: OutputFormat,
    },
    /// Acknowledges `set_color_transfer`: frames sent from now on use these settings. Only
    /// ever sent in answer to `set_color_transfer`, so clients that never send it never see it.
    /// `reference` is the reference the user's last rendered frame moved toward (absent before
    /// any frame with a transfer); `set_color_transfer` with no field asks for it.
    ColorTransfer {
        color_transfer: ColorTransferSettings,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reference: Option<ReferenceUsed>,
    },
    /// The key now in force, in answer to `set_key` or `calibrate_key`.
    Key {
        key: KeySettings,
    },
    /// An environment capture was projected and now lights the scene (approached with the
    /// scene's smoothing): its capture time, and the radiance SH coefficients it gave after
    /// the scene's window and intensity, in DESIGN's order.
    Environment {
        capture_time_us: u64,
        order: u8,
        coefficients: Vec<[f32; 3]>,
    },
    /// Every light users control in the shared scene, in answer to `set_light`,
    /// `remove_light`, `set_flashlight` or `get_lights` (the environment's point basis lights
    /// are not among them).
    Lights {
        lights: Vec<LightSpec>,
    },
    /// What `pick`'s ray hit, or `null` for nothing.
    Picked {
        hit: Option<Picked>,
    },
    /// The surface `trace_surface` captured, as the session now holds it.
    Surface {
        surface: SurfaceRecord,
    },
}

const CLIENT_TYPES: [&str; 14] = [
    "hello",
    "pose",
    "set_output",
    "set_color_transfer",
    "set_key",
    "calibrate_key",
    "set_light",
    "remove_light",
    "get_lights",
    "set_flashlight",
    "pick",
    "trace_surface",
    "ping",
    "bye",
];
const SERVER_TYPES: [&str; 10] = [
    "welcome",
    "error",
    "pong",
    "output",
    "color_transfer",
    "key",
    "environment",
    "lights",
    "picked",
    "surface",
];

impl Hello {
    /// Parses the first message of a connection, which must be a hello.
    ///
    /// # Errors
    /// As [`ClientMessage::from_json`], except that any message that is not a hello (another
    /// known type or an unknown one) is `handshake_required`.
    pub fn from_json(text: &str) -> Result<Self, ProtocolError> {
        let refuse = |kind: &str| {
            ProtocolError::new(
                ErrorCode::HandshakeRequired,
                format!("the first message must be a hello, not {kind}"),
            )
        };
        match ClientMessage::from_json(text) {
            Ok(ClientMessage::Hello(hello)) => Ok(hello),
            Ok(other) => Err(refuse(other.kind())),
            Err(e) if e.code() == ErrorCode::UnknownMessage => {
                Err(refuse("an unknown message type"))
            }
            Err(e) => Err(e),
        }
    }
}

impl ClientMessage {
    /// Parses and validates one text message from a client.
    ///
    /// The returned message needs no further checks: a hello has passed [`Hello::validate`],
    /// a pose has passed [`Pose::validated`] and carries the renormalised quaternion.
    ///
    /// # Errors
    /// `bad_message` for text that is too long, not JSON, not an object, or has fields of the
    /// wrong name or type; `unknown_message` for an unknown `"type"`; for a hello,
    /// `unsupported_version` (checked first, so a newer client's hello with new fields gets the
    /// right answer) and otherwise `bad_handshake`; `bad_pose` for a pose that fails
    /// validation.
    pub fn from_json(text: &str) -> Result<Self, ProtocolError> {
        let (kind, value) = parse_envelope(text, &CLIENT_TYPES)?;
        if kind == "hello" {
            check_hello_version(&value)?;
        }
        // serde's deny_unknown_fields does not reach unit variants of a tagged enum.
        if kind == "bye" && value.as_object().is_some_and(|fields| fields.len() > 1) {
            return Err(ProtocolError::new(
                ErrorCode::BadMessage,
                "bye takes no fields",
            ));
        }
        let message = Self::deserialize(value).map_err(|e| {
            let code = if kind == "hello" {
                ErrorCode::BadHandshake
            } else {
                ErrorCode::BadMessage
            };
            ProtocolError::new(code, format!("invalid {kind} message: {e}"))
        })?;
        message.validated()
    }

    fn validated(self) -> Result<Self, ProtocolError> {
        match self {
            Self::Hello(hello) => hello.validate().map(|()| Self::Hello(hello)),
            Self::Pose {
                pose,
                capture_time_us,
            } => match pose.validated() {
                Ok(pose) => Ok(Self::Pose {
                    pose,
                    capture_time_us,
                }),
                Err(e) => Err(ProtocolError::new(ErrorCode::BadPose, e.to_string())),
            },
            Self::SetOutput { output } => match output.validate() {
                Ok(()) => Ok(self),
                Err(e) => Err(ProtocolError::new(ErrorCode::BadMessage, e.message())),
            },
            Self::SetColorTransfer(update) => update.validate().map(|()| self),
            Self::SetKey(update) => update.validate().map(|()| self),
            Self::SetLight { light } => light.validate().map(|()| Self::SetLight { light }),
            // Off, the other fields say nothing and are not checked (PROTOCOL.md).
            Self::SetFlashlight(f) if !f.on => Ok(self),
            Self::SetFlashlight(f) => f.validate().map(|()| self),
            Self::Pick { pixel } => match pixel {
                Some(p) if !p.iter().all(|v| v.is_finite()) => Err(ProtocolError::new(
                    ErrorCode::BadMessage,
                    format!("pick: pixel must be finite, got {p:?}"),
                )),
                _ => Ok(self),
            },
            Self::TraceSurface(ref traced) => traced.validate().map(|()| self),
            Self::CalibrateKey {}
            | Self::RemoveLight { .. }
            | Self::GetLights {}
            | Self::Ping { .. }
            | Self::Bye {} => Ok(self),
        }
    }

    pub fn to_json(&self) -> String {
        to_json(self)
    }

    /// The `"type"` this message has on the wire.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Hello(_) => "hello",
            Self::Pose { .. } => "pose",
            Self::SetOutput { .. } => "set_output",
            Self::SetColorTransfer(_) => "set_color_transfer",
            Self::SetKey(_) => "set_key",
            Self::CalibrateKey {} => "calibrate_key",
            Self::SetLight { .. } => "set_light",
            Self::RemoveLight { .. } => "remove_light",
            Self::GetLights {} => "get_lights",
            Self::SetFlashlight(_) => "set_flashlight",
            Self::Pick { .. } => "pick",
            Self::TraceSurface(_) => "trace_surface",
            Self::Ping { .. } => "ping",
            Self::Bye {} => "bye",
        }
    }
}

impl ServerMessage {
    /// Parses one text message from the server, skipping fields this version does not know.
    ///
    /// # Errors
    /// `bad_message` or `unknown_message`, as for [`ClientMessage::from_json`].
    pub fn from_json(text: &str) -> Result<Self, ProtocolError> {
        let (kind, value) = parse_envelope(text, &SERVER_TYPES)?;
        Self::deserialize(value).map_err(|e| {
            ProtocolError::new(
                ErrorCode::BadMessage,
                format!("invalid {kind} message: {e}"),
            )
        })
    }

    pub fn to_json(&self) -> String {
        to_json(self)
    }
}

impl ErrorMessage {
    /// An error that ends the connection; the server closes with `code.close_code()` next.
    pub fn fatal(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            fatal: true,
            sequence: None,
        }
    }

    /// An error about one frame or message; the session continues.
    pub fn recoverable(code: ErrorCode, message: impl Into<String>, sequence: Option<u64>) -> Self {
        Self {
            code,
            message: message.into(),
            fatal: false,
            sequence,
        }
    }

    /// The answer to a camera frame that [`CameraFrame::parse`] refused: recoverable, with the
    /// frame's sequence number whenever its header got that far.
    pub fn for_frame(error: &FrameError, msg: &[u8]) -> Self {
        Self::recoverable(
            error.code(),
            error.to_string(),
            CameraFrame::peek_sequence(msg),
        )
    }

    /// The answer to a refused client message in the given phase.
    pub fn from_protocol_error(error: &ProtocolError, phase: Phase) -> Self {
        let fatal = error.code().is_fatal_in(phase);
        Self {
            code: error.code(),
            message: error.message().to_owned(),
            fatal,
            sequence: None,
        }
    }
}

impl From<Hello> for ClientMessage {
    fn from(hello: Hello) -> Self {
        Self::Hello(hello)
    }
}

impl From<Welcome> for ServerMessage {
    fn from(welcome: Welcome) -> Self {
        Self::Welcome(welcome)
    }
}

impl From<ErrorMessage> for ServerMessage {
    fn from(error: ErrorMessage) -> Self {
        Self::Error(error)
    }
}

fn to_json<T: Serialize>(message: &T) -> String {
    // Cannot fail: every map key is a string and no Serialize impl here returns an error.
    serde_json::to_string(message).expect("protocol messages always serialise")
}

/// Parses the JSON and finds its `"type"` among `known`, so that an unknown type is told
/// apart from a malformed message before the typed parse muddles the two.
fn parse_envelope(
    text: &str,
    known: &[&'static str],
) -> Result<(&'static str, Value), ProtocolError> {
    let bad = |message: String| ProtocolError::new(ErrorCode::BadMessage, message);
    if text.len() > MAX_TEXT_MESSAGE_BYTES {
        return Err(bad(format!(
            "text message of {} bytes is over the {MAX_TEXT_MESSAGE_BYTES}-byte limit",
            text.len()
        )));
    }
    let value: Value =
        serde_json::from_str(text).map_err(|e| bad(format!("not valid JSON: {e}")))?;
    let kind = match value.get("type") {
        Some(Value::String(kind)) => kind,
        Some(_) => return Err(bad("\"type\" must be a string".to_owned())),
        None if value.is_object() => return Err(bad("message has no \"type\" field".to_owned())),
        None => return Err(bad("a message must be a JSON object".to_owned())),
    };
    if let Some((at, number)) = beyond_f32(&value, String::new()) {
        return Err(bad(format!(
            "{at} is {number:e}, beyond the largest number a message may hold ({:e})",
            f32::MAX
        )));
    }
    match known.iter().find(|k| *k == kind) {
        Some(&kind) => Ok((kind, value)),
        None => {
            let shown: String = kind.chars().take(32).collect();
            Err(ProtocolError::new(
                ErrorCode::UnknownMessage,
                format!("unknown message type {shown:?}"),
            ))
        }
    }
}

/// The first number in `value` that an `f32` cannot hold (it would round to infinity), and
/// where it is (`pose.position[0]`). Every number in a message is an `f32` or an integer of at
/// most 64 bits (under 1.9e19), so such a number would become infinity in an `f32` field, not
/// an error.
fn beyond_f32(value: &Value, at: String) -> Option<(String, f64)> {
    match value {
        Value::Number(n) => n
            .as_f64()
            .filter(|x| (*x as f32).is_infinite())
            .map(|x| (at, x)),
        Value::Array(items) => items
            .iter()
            .enumerate()
            .find_map(|(i, item)| beyond_f32(item, format!("{at}[{i}]"))),
        Value::Object(fields) => fields.iter().find_map(|(name, field)| {
            let at = if at.is_empty() {
                name.clone()
            } else {
                format!("{at}.{name}")
            };
            beyond_f32(field, at)
        }),
        Value::Null | Value::Bool(_) | Value::String(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Intrinsics;

    #[test]
    fn numbers_beyond_f32_are_refused_with_where_they_are() {
        let text = r#"{"type":"pose","capture_time_us":1,"pose":{"position":[1e39,0,0],
            "orientation":[0,0,0,1],"intrinsics":{"fx":500,"fy":500,"cx":320,"cy":240}}}"#;
        let err = ClientMessage::from_json(text).expect_err("1e39 is no f32");
        assert_eq!(err.code(), ErrorCode::BadMessage);
        assert!(
            err.message().contains("pose.position[0] is 1e39"),
            "{}",
            err.message()
        );
        // The largest f32 itself, and the largest u64, are numbers a message may hold.
        let largest = format!(r#"{{"type":"ping","nonce":{}}}"#, u64::MAX);
        assert!(ClientMessage::from_json(&largest).is_ok());
        let value: Value =
            serde_json::from_str(&format!("[{:e}, -3.4e38]", f32::MAX)).expect("JSON");
        assert_eq!(beyond_f32(&value, String::new()), None);
        let value: Value = serde_json::from_str("{\"a\":[{\"b\":-4e38}]}").expect("JSON");
        assert_eq!(
            beyond_f32(&value, String::new()),
            Some(("a[0].b".to_owned(), -4e38))
        );
    }

    fn code_of(text: &str) -> ErrorCode {
        ClientMessage::from_json(text)
            .expect_err("should be refused")
            .code()
    }

    #[test]
    fn malformed_and_unknown_are_told_apart() {
        assert_eq!(code_of("{"), ErrorCode::BadMessage);
        assert_eq!(code_of("[1,2]"), ErrorCode::BadMessage);
        assert_eq!(code_of(r#"{"nonce":1}"#), ErrorCode::BadMessage);
        assert_eq!(code_of(r#"{"type":7}"#), ErrorCode::BadMessage);
        assert_eq!(
            code_of(r#"{"type":"ping","nonce":"x"}"#),
            ErrorCode::BadMessage
        );
        assert_eq!(
            code_of(r#"{"type":"ping","nonce":1,"extra":0}"#),
            ErrorCode::BadMessage
        );
        assert_eq!(
            code_of(r#"{"type":"bye","extra":0}"#),
            ErrorCode::BadMessage
        );
        assert_eq!(code_of(r#"{"type":"teleport"}"#), ErrorCode::UnknownMessage);
        assert_eq!(code_of(r#"{"type":"welcome"}"#), ErrorCode::UnknownMessage);
        let long = format!(
            r#"{{"type":"ping","nonce":1,"pad":"{}"}}"#,
            " ".repeat(MAX_TEXT_MESSAGE_BYTES)
        );
        assert_eq!(code_of(&long), ErrorCode::BadMessage);
    }

    #[test]
    fn pose_messages_are_validated_and_renormalised() {
        let k = Intrinsics::from_vertical_fov(640, 480, 60.0);
        let pose = Pose {
            position: [0.0, 1.6, 2.0],
            orientation: [0.0, 0.0, 0.0, 1.0005],
            intrinsics: k,
            lens: crate::pose::Lens::Pinhole,
        };
        let json = ClientMessage::Pose {
            pose,
            capture_time_us: 5,
        }
        .to_json();
        let Ok(ClientMessage::Pose { pose: parsed, .. }) = ClientMessage::from_json(&json) else {
            panic!("near-unit pose should be accepted");
        };
        assert!((parsed.orientation[3] - 1.0).abs() < 1e-7);
        let zero = ClientMessage::Pose {
            pose: Pose {
                orientation: [0.0; 4],
                ..pose
            },
            capture_time_us: 5,
        };
        assert_eq!(code_of(&zero.to_json()), ErrorCode::BadPose);
    }

    #[test]
    fn kind_matches_the_wire_type() {
        for message in [
            ClientMessage::Ping { nonce: 1 },
            ClientMessage::Bye {},
            ClientMessage::GetLights {},
            ClientMessage::SetOutput {
                output: OutputFormat::Rgba8,
            },
        ] {
            assert!(
                message
                    .to_json()
                    .contains(&format!(r#""type":"{}""#, message.kind()))
            );
        }
    }

    #[test]
    fn messages_without_fields_refuse_unknown_ones_and_an_off_flashlight_is_not_checked() {
        for bad in [
            r#"{"type":"calibrate_key","similarity":0.3}"#,
            r#"{"type":"bye","reason":"done"}"#,
            r#"{"type":"get_lights","id":"lamp"}"#,
        ] {
            let err = ClientMessage::from_json(bad).expect_err("strict");
            assert_eq!(err.code(), ErrorCode::BadMessage, "{bad}");
        }
        assert_eq!(
            ClientMessage::from_json(r#"{"type":"calibrate_key"}"#).expect("plain"),
            ClientMessage::CalibrateKey {}
        );
        // Off, a flashlight's other fields are ignored, as PROTOCOL.md says; on, checked.
        let off = r#"{"type":"set_flashlight","on":false,"intensity":-5}"#;
        assert!(ClientMessage::from_json(off).is_ok());
        let on = r#"{"type":"set_flashlight","on":true,"intensity":-5}"#;
        let err = ClientMessage::from_json(on).expect_err("a negative intensity");
        assert!(err.message().contains("intensity"), "{}", err.message());
    }

    #[test]
    fn set_color_transfer_is_strict_and_validated() {
        let Ok(ClientMessage::SetColorTransfer(update)) = ClientMessage::from_json(
            r#"{"type":"set_color_transfer","variance_blend":0.25,"stride":4}"#,
        ) else {
            panic!("a valid partial update");
        };
        assert_eq!(
            (update.variance_blend, update.stride),
            (Some(0.25), Some(4))
        );
        assert_eq!(update.mean_blend, None);
        for bad in [
            r#"{"type":"set_color_transfer","variance_blend":1.5}"#,
            r#"{"type":"set_color_transfer","mean_blend":-0.1}"#,
            r#"{"type":"set_color_transfer","stride":0}"#,
            r#"{"type":"set_color_transfer","stride":65}"#,
            r#"{"type":"set_color_transfer","smoothing_half_life_s":-2}"#,
            r#"{"type":"set_color_transfer","smoothing_half_life_s":1e39}"#,
            r#"{"type":"set_color_transfer","mode":"video_to_render"}"#,
            r#"{"type":"set_color_transfer","stride":"2"}"#,
        ] {
            assert_eq!(code_of(bad), ErrorCode::BadMessage, "{bad}");
        }
        assert!(
            ClientMessage::SetColorTransfer(update)
                .to_json()
                .contains(r#""type":"set_color_transfer""#)
        );
    }

    #[test]
    fn set_output_range_errors_are_bad_message() {
        assert_eq!(
            code_of(r#"{"type":"set_output","output":{"format":"jpeg","quality":101}}"#),
            ErrorCode::BadMessage
        );
    }

    #[test]
    fn server_messages_skip_unknown_fields() {
        let text = r#"{"type":"pong","nonce":3,"server_time_us":12}"#;
        assert_eq!(
            ServerMessage::from_json(text).expect("lenient"),
            ServerMessage::Pong { nonce: 3 }
        );
        let err = ServerMessage::from_json(r#"{"type":"hello"}"#).expect_err("client type");
        assert_eq!(err.code(), ErrorCode::UnknownMessage);
    }

    #[test]
    fn frame_errors_carry_the_sequence_when_readable() {
        let mut msg = b"MRDF\x07\x00\x54\x00".to_vec();
        msg.extend_from_slice(&33u64.to_le_bytes());
        let error = CameraFrame::parse(&msg, &Limits::default()).expect_err("version 7");
        let reply = ErrorMessage::for_frame(&error, &msg);
        assert_eq!(
            (reply.code, reply.fatal, reply.sequence),
            (ErrorCode::UnsupportedVersion, false, Some(33))
        );
        let reply = ErrorMessage::for_frame(&error, b"JUNKJUNKJUNKJUNK");
        assert_eq!(reply.sequence, None);
    }

    #[test]
    fn error_messages_follow_phase() {
        let e = ProtocolError::new(ErrorCode::BadMessage, "nope");
        assert!(ErrorMessage::from_protocol_error(&e, Phase::Handshake).fatal);
        assert!(!ErrorMessage::from_protocol_error(&e, Phase::Session).fatal);
    }
}
