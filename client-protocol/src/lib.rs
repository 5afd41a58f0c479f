//! The mrdome wire protocol. See `PROTOCOL.md` beside this crate for every byte.
//!
//! Clients stream camera frames tagged with a pose over a WebSocket; the server answers each
//! with a rendered frame. This crate is the one place both sides take the format from:
//! JSON control messages ([`messages`]), binary frame headers ([`frame`]), the error codes
//! ([`error`]), limits and versions, plus the async [`client`] and the [`synthetic`] camera
//! that test clients and the load generator use. It has no GPU code and depends on nothing
//! else in the workspace.
//!
//! The server's side of a connection in a few lines:
//!
//! ```
//! use mrdome_protocol::{CameraFrame, ClientMessage, ErrorCode, ErrorMessage, Hello, KeyColor};
//! use mrdome_protocol::{Limits, SyntheticCamera};
//!
//! // The first text message must be a hello; every refusal carries a stable code.
//! let hello = Hello::new("demo", "Ann", KeyColor::new(0x00, 0xff, 0x40));
//! let text = ClientMessage::Hello(hello.clone()).to_json();
//! assert_eq!(Hello::from_json(&text), Ok(hello));
//! let refused = Hello::from_json(r#"{"type":"ping","nonce":1}"#).expect_err("not a hello");
//! assert_eq!(refused.code(), ErrorCode::HandshakeRequired);
//!
//! // Binary messages are camera frames, checked against the limits sent in the welcome.
//! let camera = SyntheticCamera::new(7, 64, 48, KeyColor::new(0x00, 0xff, 0x40));
//! let mut rgba = Vec::new();
//! camera.render_into(0.5, &mut rgba);
//! let msg = camera.frame_header(1, 0.5).encode_message(&rgba);
//! let frame = CameraFrame::parse(&msg, &Limits::default()).expect("valid frame");
//! assert_eq!(frame.payload.len(), 64 * 48 * 4);
//!
//! // A bad frame is answered, not fatal, and names the frame it is about.
//! let error = CameraFrame::parse(&msg[..100], &Limits::default()).expect_err("truncated");
//! let reply = ErrorMessage::for_frame(&error, &msg[..100]);
//! assert_eq!((reply.code, reply.fatal, reply.sequence), (ErrorCode::PayloadMismatch, false, Some(1)));
//! ```

pub mod client;
mod color_transfer;
pub mod error;
pub mod fisheye;
pub mod frame;
mod hello;
#[cfg(test)]
mod hello_tests;
mod key_color;
mod keying;
mod lights;
mod limits;
pub mod messages;
mod output;
pub mod pose;
pub mod surfaces;
pub mod synthetic;
pub mod version;

#[cfg(test)]
mod wire_properties;
#[cfg(test)]
mod wire_tests;

pub use client::{
    Client, ClientConfig, ClientError, ClientReceiver, ClientSender, OwnedRenderedFrame,
    ServerEvent,
};
pub use color_transfer::{
    ColorTransferMode, ColorTransferSettings, ColorTransferUpdate, DEFAULT_MEAN_BLEND,
    DEFAULT_MIN_REAL_FRACTION, DEFAULT_MIN_REFERENCE_PIXELS, DEFAULT_SMOOTHING_HALF_LIFE_S,
    DEFAULT_VARIANCE_BLEND, MAX_MIN_REFERENCE_PIXELS, MAX_STATS_STRIDE, ReferenceFallback,
    ReferenceKind, ReferenceRegion, ReferenceSettings, ReferenceUsed,
};
pub use error::{ErrorCode, Phase, ProtocolError, close};
pub use frame::{
    AMBIGUITY_NOT_MEASURED, CameraFrame, CameraFrameHeader, EnvironmentFormat, EnvironmentFrame,
    EnvironmentFrameHeader, FrameError, MAX_ENVIRONMENT_TEXELS, PixelFormat, RenderedFrame,
    RenderedFrameHeader, STAGES, Stage,
};
pub use keying::{KeyModel, KeyModelPhase, KeySettings, KeyUpdate, MIN_KEY_SOFTNESS};
pub use lights::{DEFAULT_SPOT_SOFTNESS, Flashlight, LightSpec, MAX_LIGHT_ID_BYTES, Picked};
pub use messages::{
    ClientMessage, ErrorMessage, Hello, KeyColor, KeyColorError, Limits, OutputFormat, Role,
    ServerMessage, Welcome, WelcomeLimits,
};
pub use pose::{Intrinsics, Lens, Pose, PoseError};
pub use surfaces::{SurfaceRecord, TracedSurface};
pub use synthetic::{SyntheticCamera, SyntheticPath};
pub use version::PROTOCOL_VERSION;
