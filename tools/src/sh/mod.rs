//! The spherical-harmonics command (`mrdome sh`), its benchmarks (`mrdome bench sh`: projection,
//! windowing, transfer, and the per-frame cost of environment light) and its plot.

pub mod bench;
pub mod cli;
#[cfg(test)]
mod cli_tests;
mod font;
pub mod frame_bench;
pub mod plot;
