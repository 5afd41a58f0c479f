//! The fuzz targets of every decoder that reads untrusted bytes, as plain functions: each takes
//! any bytes, decodes them as the server or the client would, and panics only where a decoder
//! breaks its contract (a panic inside it, or a result that contradicts what it checked).
//!
//! Owns: the targets ([`targets`]) and their table ([`TARGETS`]), one per decoder: the binary
//! frame headers ([`frames`]), the JSON messages ([`messages`]), the image decoders
//! ([`images`]), the scene file ([`scene`]) and traced outlines ([`outline`]); the seeds of each target's corpus, made with
//! the real encoders ([`seeds`]). libFuzzer drives these functions from `fuzz/libfuzzer/`
//! (`deploy/fuzz.sh`); `cargo test` replays every input under `fuzz/corpus/` and
//! `fuzz/regressions/` through them.
//!
//! May not depend on: wgpu, tokio, axum, or the GPU, serving and tools crates.

pub mod frames;
pub mod images;
pub mod messages;
pub mod outline;
pub mod scene;
pub mod seeds;
pub mod targets;

pub use targets::{TARGETS, Target, target};
