//! mrdome's GPU renderer: a wgpu device per render thread (on the default adapter, or on one
//! chosen by its index), pipelines and scene buffers made once, per-user frame targets made once
//! per size, and one synchronous frame at a time.
//!
//! A frame is planned first (`plan`: plain data computed on the CPU from the frame's inputs and
//! what the scene and targets can do), then run: in order on one command buffer, copy the camera
//! frame and uniforms from a mapped upload buffer, the mesh pass (`scene_pass`; skipped for
//! scenes without meshes), the composite compute pass (`composite`) that blends the linear
//! render over the video and encodes sRGB, and a copy of the packed result into a mapped
//! readback buffer. Each pass records its part of each view of the plan through one trait
//! (`pass::Pass`), so a view of several cameras is several views of one plan. Where the passes
//! plug in:
//!
//! - chroma keying: a compute pass before the composite writes a matte that the composite reads
//!   as a second coverage factor (see `shaders/src/composite.wgsl`);
//! - Reinhard colour transfer (`color_stats`): two statistics dispatches after the mesh pass
//!   reduce the video's and the render's l-alpha-beta statistics into a transfer block that
//!   the composite applies before the blend, in the same submission;
//! - lights, shadows and SH environment light: scene-level bindings in the mesh pass's group 1
//!   (`scene_pass::LightingUniforms`), with shadow-map passes recorded before the mesh pass.
//!
//! Every pass is tested against its f64 twin in `mrdome_model` (`color` for the composite,
//! `color_transfer`, `chroma_key::matte`, `lights` and `raytrace`); `preloaded` composites a
//! render the caller supplies, through the same passes.
//!
//! May depend on: the protocol, the models (`mrdome-model`), the shaders, wgpu. May not depend
//! on: tokio, axum, the serving layer or the tools.

mod camera_texture;
#[cfg(test)]
mod color_hard_cases;
mod color_stats;
mod color_targets;
#[cfg(test)]
mod color_tests;
mod composite;
mod device;
mod error;
mod fire_pass;
pub mod fisheye;
#[cfg(test)]
mod fisheye_tests;
mod frame;
pub mod imposter_pass;
#[cfg(test)]
mod imposter_tests;
pub mod key_pass;
pub mod lights;
mod pass;
mod phantom_pass;
mod plan;
mod preloaded;
pub mod projection;
#[cfg(test)]
mod real_tests;
#[cfg(test)]
mod reference_tests;
mod renderer;
mod scene_pass;
mod shadow_layer;
#[cfg(test)]
mod shadow_tests;
mod staging;
mod statistics;
mod surround_pass;
#[cfg(test)]
mod surround_tests;
mod targets;
pub mod test_gpu;
#[cfg(test)]
mod tests;
mod transfer;
#[cfg(test)]
mod view_tests;
mod warp_pass;
mod warp_people;
mod wgpu_util;

pub use device::{AdapterSummary, Gpu, LossHandle, adapters};
pub use error::{GpuError, RenderError};
pub use frame::{Frame, FrameReport, Imposter, MAX_CARDS, People, RenderTimings, ViewReport};
pub use mrdome_model::color_transfer::{History, TransferReport, TransferRequest};
pub use plan::MAX_VIEWS;
pub use preloaded::as_stored;
pub use renderer::Renderer;
pub use statistics::StatisticsTargets;
pub use targets::FrameTargets;

use error::ErrorScopes;
use wgpu_util::{GPU_WAIT_TIMEOUT, pipeline_layout, shader_module};
