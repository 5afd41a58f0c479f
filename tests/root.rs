//! End-to-end tests of mrdome, in one binary so they link once. Each starts the server
//! in-process on port 0 with the demo scene and drives it with the protocol crate's client;
//! `durability` runs the `mrdome` command as a process of its own, to kill it; `layers` checks
//! the workspace's structure against `ARCHITECTURE.md`; `manifests` checks the cluster files of
//! `deploy/k8s/` against their vendored schemas.

mod agones;
mod color;
mod deployment;
mod devices;
mod dome;
mod durability;
mod environment;
mod errors;
mod golden;
mod layers;
mod lights;
mod load;
mod manifests;
mod recovery;
mod replay;
mod scenes;
mod served;
mod session;
mod sessions;
mod soak;
mod stages;
mod views;
