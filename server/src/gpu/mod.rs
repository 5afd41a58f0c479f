//! The GPU renderer: one wgpu device for the process, pipelines and scene buffers made once,
//! per-user frame targets made once per size, and one synchronous frame at a time.
//!
//! A frame is, in order on one command buffer: copy the camera frame and uniforms from a mapped
//! upload buffer, the mesh pass (`scene_pass`; skipped for scenes without meshes), the
//! composite compute pass (`composite`) that blends the linear render over the video and
//! encodes sRGB, and a copy of the packed result into a mapped readback buffer. Where later work
//! plugs in:
//!
//! - chroma keying: a compute pass before the composite writes a matte that the composite reads
//!   as a second coverage factor (see `shaders/src/composite.wgsl`);
//! - Reinhard colour transfer (`color_stats`): two statistics dispatches after the mesh pass
//!   reduce the video's and the render's l-alpha-beta statistics into a transfer block that
//!   the composite applies before the blend, in the same submission;
//! - lights, shadows and SH environment light: scene-level bindings in the mesh pass's group 1
//!   (`scene_pass::LightingUniforms`), with shadow-map passes recorded before the mesh pass.
//!
//! [`reference`](mod@reference) is the f64 CPU implementation that the GPU output is tested
//! against (`crate::color_transfer` for the colour transfer); `preloaded` composites a render
//! the caller supplies, through the same passes.

mod camera_texture;
#[cfg(test)]
mod color_hard_cases;
mod color_stats;
mod color_targets;
#[cfg(test)]
mod color_tests;
mod composite;
mod device;
mod fire_pass;
mod frame;
pub mod imposter_pass;
pub mod key_pass;
pub mod lights;
mod phantom_pass;
mod preloaded;
pub mod projection;
pub mod reference;
mod renderer;
mod scene_pass;
#[cfg(test)]
mod shadow_tests;
mod staging;
mod statistics;
mod targets;
#[cfg(test)]
mod tests;
mod transfer;

pub use device::Gpu;
pub use frame::{Frame, FrameReport, RenderTimings};
pub use preloaded::as_stored;
pub use renderer::Renderer;
pub use statistics::StatisticsTargets;
pub use targets::FrameTargets;
pub use transfer::{History, TransferReport, TransferRequest};

use std::time::Duration;

use mrdome_protocol::PoseError;

/// A WGSL module from one of `mrdome_shaders`' sources, with every runtime check wgpu adds but
/// one: the loop bound. By default wgpu gives every loop a hidden 64-bit counter that breaks
/// out after 2^64 iterations, so that a driver may never meet an infinite loop. On a CPU
/// rasteriser that counter is per-lane SIMD work in every iteration of every loop, and these
/// shaders use loops in place of `if`s (lavapipe skips a loop no lane enters, but runs both
/// sides of an `if`): the colour statistics ran about 9 % slower with it (BENCHMARKS.md).
/// Bounds checks stay on.
#[allow(unsafe_code)]
fn shader_module(device: &wgpu::Device, label: &str, source: &'static str) -> wgpu::ShaderModule {
    let checks = wgpu::ShaderRuntimeChecks {
        force_loop_bounding: false,
        ..wgpu::ShaderRuntimeChecks::checked()
    };
    // SAFETY: the only check given up is the loop bound, whose contract is that the shader
    // has no infinite loop. `source` is one of mrdome's own shaders, compiled into the binary
    // (the `&'static str` of `mrdome_shaders`), never text from a client; every loop in them
    // is a `for` over a counter that the body leaves alone, towards a bound it does not
    // change, or the one `while` that clears a bit of a word per pass, and
    // `shaders/tests/validate.rs` (`every_loop_is_counted`) fails on any other loop.
    unsafe {
        device.create_shader_module_trusted(
            wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(std::borrow::Cow::Borrowed(source)),
            },
            checks,
        )
    }
}

/// A pipeline layout of `groups` (group i is `groups[i]`), with no immediates.
fn pipeline_layout(
    device: &wgpu::Device,
    label: &str,
    groups: &[&wgpu::BindGroupLayout],
) -> wgpu::PipelineLayout {
    let groups: Vec<Option<&wgpu::BindGroupLayout>> = groups.iter().copied().map(Some).collect();
    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &groups,
        immediate_size: 0,
    })
}

/// Longest the renderer waits for the GPU to finish a frame or a mapping before giving up on
/// it: far beyond any frame (lavapipe renders 8192x8192 in well under this), short enough that
/// a wedged device is reported instead of hanging the render thread.
const GPU_WAIT_TIMEOUT: Duration = Duration::from_secs(10);

/// Why the GPU, the renderer or a frame's targets could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no suitable GPU adapter: {0}")]
    NoAdapter(#[from] wgpu::RequestAdapterError),
    #[error("the GPU adapter refused to open a device: {0}")]
    RequestDevice(#[from] wgpu::RequestDeviceError),
    #[error("a {width}x{height} frame is not supported by this GPU: {reason}")]
    FrameSize {
        width: u32,
        height: u32,
        reason: String,
    },
    #[error("the scene does not fit the GPU's index ranges: {0}")]
    SceneTooLarge(String),
    #[error("GPU error while {context}: {source}")]
    Wgpu {
        context: &'static str,
        #[source]
        source: wgpu::Error,
    },
    #[error("cannot light the scene's fire: {0}")]
    Fire(String),
}

/// Why one frame could not be rendered. None of these leave the renderer unusable: the next
/// frame with valid inputs renders normally.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("camera frame has {actual} bytes; a {width}x{height} RGBA8 frame has {expected}")]
    CameraFrameSize {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("invalid pose: {0}")]
    Pose(#[from] PoseError),
    #[error("GPU error while rendering: {0}")]
    Wgpu(#[from] wgpu::Error),
    #[error("waiting for the GPU failed: {0}")]
    Poll(#[from] wgpu::PollError),
    #[error("mapping a staging buffer failed: {0}")]
    Map(#[from] wgpu::BufferAsyncError),
    #[error("reading a mapped staging buffer failed: {0}")]
    MappedRange(#[from] wgpu::MapRangeError),
    #[error("the GPU did not finish mapping a staging buffer")]
    MapIncomplete,
    #[error("render has {actual} pixels; a {width}x{height} frame has {expected}")]
    RenderSize {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("render pixel {index} has a value that is not a finite number within +-65504 (f16)")]
    NonFiniteRender { index: usize },
    #[error("these targets have no texture for a caller's render")]
    NoRenderTarget,
    #[error("cannot take this environment light: {0}")]
    Environment(String),
}

/// Error scopes around a block of GPU calls, so a validation or out-of-memory error becomes a
/// returned error instead of a log line (or, without a handler, a panic).
///
/// Fields drop in declaration order, which is the reverse of the order they are pushed in: a
/// scope left by an early return then pops in the order wgpu requires instead of panicking.
struct ErrorScopes {
    validation: wgpu::ErrorScopeGuard,
    out_of_memory: wgpu::ErrorScopeGuard,
}

impl ErrorScopes {
    fn push(device: &wgpu::Device) -> Self {
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        Self {
            validation,
            out_of_memory,
        }
    }

    /// Pops both scopes (innermost first) and returns the first error either caught. On
    /// wgpu-core backends the errors are known synchronously, so this does not wait on the GPU.
    fn pop(self) -> Result<(), wgpu::Error> {
        let validation = pollster::block_on(self.validation.pop());
        let out_of_memory = pollster::block_on(self.out_of_memory.pop());
        validation.or(out_of_memory).map_or(Ok(()), Err)
    }
}
