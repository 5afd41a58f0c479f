//! The tools of the `mrdome` command: the one-frame renderer, the key, SH and colour-transfer
//! commands, the capture client, the benchmarks, the load generator and the plots they draw.
//!
//! May depend on every other mrdome crate; nothing depends on this one, so serving code never
//! depends on a benchmark.

pub mod bench;
pub mod capture;
pub mod color;
pub mod key;
pub mod lights_bench;
pub mod load;
pub mod plot;
pub mod render_cmd;
pub mod sh;
