//! mrdome's serving layer: dome sessions over WebSocket, each in a [`world`] of its own, the
//! HTTP endpoints, per-user frame slots, the render thread that owns the GPU, configuration and
//! metrics.
//!
//! Data flow for one camera frame: [`session`] reads it off the user's [`transport`] (the
//! WebSocket) and validates it, and hands it to the render [`backend`]: [`frame_slot`] keeps
//! only the newest unprocessed frame per user and queues users in order of arrival, on the one
//! of the server's [`devices`] its session is placed on ([`placement`]), whose
//! [`render_thread`] (the only owner of that wgpu device) decodes, renders with `mrdome_render`,
//! reads back, and hands the RGBA result to the session, which encodes it off the async runtime
//! and sends it. [`http`] builds the router; [`server::run`] serves it until shutdown. Every
//! reading of the time goes through the state's [`clock`]; what runs the server hears of it
//! through its [`lifecycle`] (systemd's notify protocol when it is a unit; the Agones SDK, with
//! the `agones` feature, when it is a game server, whose sessions then come with its [`allocation`]). An operator's edits of a session's
//! lights are committed to the [`store`] before they are answered, and restored at start-up.
//!
//! May depend on: the protocol, the models (`mrdome-model`) and the renderer (`mrdome-render`).
//! May not depend on: the tools (`mrdome`: the CLI, benchmarks, load generator and plots).

#[cfg(feature = "agones")]
pub mod agones;
pub mod allocation;
pub mod api;
pub mod backend;
pub mod clock;
pub mod config;
pub mod devices;
pub mod dome;
pub mod dome_camera;
pub mod frame_slot;
pub mod gpus;
pub mod http;
pub mod lifecycle;
pub mod listener;
pub mod metrics;
pub mod mjpeg;
pub mod outbox;
pub mod people;
pub mod placement;
pub mod recording;
pub mod render_thread;
pub mod replay;
pub mod server;
pub mod session;
#[cfg(test)]
mod session_tests;
pub mod state;
pub mod store;
pub mod supervisor;
pub mod tokens;
pub mod transport;
pub mod under_load;
pub mod web;
pub mod world;
