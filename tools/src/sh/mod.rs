//! The spherical-harmonics command (`mrdome sh`), its benchmarks (`mrdome bench sh`: projection,
//! windowing, transfer, and the per-frame cost of environment light).

pub mod bench;
pub mod cli;
#[cfg(test)]
mod cli_tests;
pub mod frame_bench;
