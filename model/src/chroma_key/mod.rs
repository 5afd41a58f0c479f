//! Chroma keying: the silhouette of everything real in a user's camera frame, as a soft matte
//! (1 = real, 0 = the user's key colour, soft in between; `../shared/DESIGN.md`).
//!
//! A [`Keyer`] is a key colour checked against its [`KeyParams`] (the server's defaults are
//! `KeyParams::default()`); colours without chroma are refused with a [`KeyError`] whose
//! message can be shown to the user. [`matte`] is the f64 reference and documents every
//! formula (normalised chroma, dark and bright guards, spill suppression, speck clean-up);
//! `mrdome_render::key_pass` is its GPU twin, tested against it. [`calibrate::calibrate`] estimates a
//! user's key colour and settings from one frame of bare cloth; [`online`] learns them, and how
//! the cloth's light varies across the frame ([`matte::ClothLevels`]), from a session's own frames. [`synth`] generates frames with
//! exact ground truth, [`data`] reads the real green-screen frame, [`quality`] scores mattes.
//! `mrdome key` and `mrdome bench key` (beside FFmpeg) are the tools crate's.

pub mod calibrate;
pub mod data;
pub mod matte;
pub mod online;
pub mod palette;
pub mod params;
pub mod quality;
pub mod synth;
#[cfg(test)]
mod tests;

pub use matte::{ClothLevels, KeyedFrame, key_frame};
pub use params::{KeyError, KeyParams, Keyer};
pub use quality::MatteQuality;
