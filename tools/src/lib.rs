//! The tools of the `mrdome` command: the one-frame renderer, the key, SH and colour-transfer
//! commands, the capture client, the benchmarks, the load generator and the plots they draw.
//!
//! May depend on every other mrdome crate; nothing depends on this one, so serving code never
//! depends on a benchmark.

#[allow(clippy::disallowed_methods)] // benchmarks measure wall time
pub mod bench;
#[allow(clippy::disallowed_methods)] // the benchmark reports how long it took
pub mod capacity_bench;
#[allow(clippy::disallowed_methods)] // the capture client paces its captures by wall time
pub mod capture;
pub mod capture_plane;
#[allow(clippy::disallowed_methods)] // the command and its benchmark report wall time
pub mod color;
#[allow(clippy::disallowed_methods)] // the command and its benchmark report wall time
pub mod dome_cmd;
#[allow(clippy::disallowed_methods)] // benchmarks measure wall time
pub mod edits_bench;
#[allow(clippy::disallowed_methods)] // benchmarks measure wall time
pub mod fisheye_bench;
pub mod fleet;
#[allow(clippy::disallowed_methods)] // the command and its benchmark report wall time
pub mod key;
#[allow(clippy::disallowed_methods)] // benchmarks measure wall time
pub mod lights_bench;
#[allow(clippy::disallowed_methods)] // the load generator paces clients and times answers
pub mod load;
#[allow(clippy::disallowed_methods)] // the benchmark times rounds
pub mod loadgen_bench;
pub mod plot;
#[allow(clippy::disallowed_methods)] // the benchmark times loads side by side
pub mod recording_bench;
pub mod recovery_bench;
pub mod render_cmd;
pub mod replay_cmd;
#[allow(clippy::disallowed_methods)] // its benchmark measures wall time
pub mod sh;
#[allow(clippy::disallowed_methods)] // benchmarks measure wall time
pub mod stage_bench;
