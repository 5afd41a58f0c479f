//! The colour-transfer command (`mrdome color-transfer`) and its benchmark (`mrdome bench color`).

pub mod bench;
pub mod tool;
