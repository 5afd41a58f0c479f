//! mrdome's models and their f64 references: everything a frame computes, written on the CPU
//! simply enough to trust, and the scene that says what a dome shows.
//!
//! Owns: colour maths ([`color`]), the chroma key ([`chroma_key`]), Reinhard colour transfer
//! ([`color_transfer`]), spherical harmonics and precomputed transfer ([`sh`]), lights
//! ([`lights`]) and the ray-traced light reference ([`raytrace`]), the imposter model
//! ([`imposter`]), the fire ([`fire`]), traced outlines of real surfaces ([`outline`]), the
//! scene model and its file ([`scene`]), and the
//! image codecs ([`codec`]), the projectors' mesh warp ([`mesh_warp`]), and the one seeded
//! random stream ([`rng`]).
//!
//! May not depend on: wgpu, tokio, axum, or any other mrdome crate but the wire protocol.
//! The GPU renderer (`mrdome-render`) is tested against what lives here.

pub mod chroma_key;
pub mod codec;
pub mod color;
pub mod color_transfer;
pub mod fire;
pub mod imposter;
pub mod lights;
pub mod mesh_warp;
pub mod outline;
pub mod raytrace;
pub mod resample;
pub mod rng;
pub mod scene;
pub mod sh;
pub mod surround;
