//! The chroma-key command (`mrdome key`), its benchmark (`mrdome bench key`) and FFmpeg's
//! `chromakey` filter, the benchmark's comparison.

pub mod bench;
pub mod cli;
#[cfg(test)]
mod cli_tests;
pub mod ffmpeg;
