//! mrdome server: the dome session server, its per-user frame pipeline and its GPU renderer.
//!
//! Data flow for one camera frame: [`session`] reads it off the user's WebSocket and validates
//! it, [`frame_slot`] keeps only the newest unprocessed frame per user and queues users in order
//! of arrival, the [`render_thread`] (the only owner of the wgpu device) decodes, renders with
//! [`gpu`], reads back, and hands the RGBA result to the session, which encodes it off the async
//! runtime and sends it. [`http`] builds the router; [`server::run`] serves it until shutdown.

pub mod bench;
pub mod capture;
pub mod chroma_key;
pub mod codec;
pub mod color_transfer;
pub mod config;
pub mod fire;
pub mod frame_slot;
pub mod gpu;
pub mod http;
pub mod imposter;
pub mod lights;
pub mod lights_bench;
pub mod load;
pub mod metrics;
pub mod people;
pub mod plot;
pub mod raytrace;
pub mod render_cmd;
pub mod render_thread;
pub mod scene;
pub mod server;
pub mod session;
pub mod sh;
