//! wgpu helpers every pass shares: shader modules from the embedded sources, pipeline
//! layouts, a texture with its view, and how long to wait for the GPU.

use std::time::Duration;

/// A WGSL module from one of `mrdome_shaders`' sources, with every runtime check wgpu adds but
/// one: the loop bound. By default wgpu gives every loop a hidden 64-bit counter that breaks
/// out after 2^64 iterations, so that a driver may never meet an infinite loop. On a CPU
/// rasteriser that counter is per-lane SIMD work in every iteration of every loop, and these
/// shaders use loops in place of `if`s (lavapipe skips a loop no lane enters, but runs both
/// sides of an `if`): the colour statistics ran about 9 % slower with it (BENCHMARKS.md).
/// Bounds checks stay on.
#[allow(unsafe_code)]
pub(crate) fn shader_module(
    device: &wgpu::Device,
    label: &str,
    source: &'static str,
) -> wgpu::ShaderModule {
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
pub(crate) fn pipeline_layout(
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
pub(crate) const GPU_WAIT_TIMEOUT: Duration = Duration::from_secs(10);

/// A texture together with the one view every pass uses.
#[derive(Debug)]
pub(crate) struct Target {
    /// Views keep their texture alive on their own; the texture itself is for copies
    /// (preloaded renders are written through it, tests read the render back through it).
    pub texture: wgpu::Texture,
    pub view: wgpu::TextureView,
}
