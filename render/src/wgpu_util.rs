//! wgpu helpers every pass shares: shader modules from the embedded sources, pipeline
//! layouts, a texture with its view (and its size in bytes, before and after it is made), and
//! how long to wait for the GPU.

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

/// A compute pipeline of `source`'s `cs_main` over one bind group of `layout`, with its
/// pipeline constants set.
pub(crate) fn compute_pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &'static str,
    layout: &wgpu::BindGroupLayout,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    let [pipeline] = compute_pipelines(
        device,
        label,
        source,
        [(label, "cs_main")],
        layout,
        constants,
    );
    pipeline
}

/// The same for each of `entries` (its label and entry point: a shader with one entry point per
/// variant, each compiled into its own pipeline), from one shader module and pipeline layout.
pub(crate) fn compute_pipelines<const N: usize>(
    device: &wgpu::Device,
    label: &str,
    source: &'static str,
    entries: [(&str, &str); N],
    layout: &wgpu::BindGroupLayout,
    constants: &[(&str, f64)],
) -> [wgpu::ComputePipeline; N] {
    let module = shader_module(device, label, source);
    let pipeline_layout = pipeline_layout(device, label, &[layout]);
    entries.map(|(label, entry_point)| {
        device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(label),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some(entry_point),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                ..Default::default()
            },
            cache: None,
        })
    })
}

/// A compute shader's uniform buffer of at least `min_bytes` at `binding`.
pub(crate) fn uniform_entry(binding: u32, min_bytes: usize) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: std::num::NonZeroU64::new(min_bytes as u64),
        },
        count: None,
    }
}

/// A 1x1 texture's view, bound where a user has no such target.
pub(crate) fn one_texel(
    device: &wgpu::Device,
    label: &str,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::TextureView {
    device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width: 1,
                height: 1,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
        .create_view(&Default::default())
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

impl Target {
    /// A texture of `layout` (one mip level, one sample) for `usage`, and its view.
    pub fn new(
        device: &wgpu::Device,
        label: &str,
        layout: TextureLayout,
        usage: wgpu::TextureUsages,
    ) -> Self {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: layout.extent(),
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: layout.format,
            usage,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        Self { texture, view }
    }

    /// Bytes the texture holds, measured from the texture itself.
    pub fn gpu_bytes(&self) -> u64 {
        texture_bytes(&self.texture)
    }
}

/// The format and size of a 2D texture of one layer, one mip level and one sample: what
/// [`Target::new`] makes, so that its bytes are known before it is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct TextureLayout {
    pub format: wgpu::TextureFormat,
    pub width: u32,
    pub height: u32,
}

impl TextureLayout {
    fn extent(&self) -> wgpu::Extent3d {
        wgpu::Extent3d {
            width: self.width,
            height: self.height,
            depth_or_array_layers: 1,
        }
    }

    /// Bytes of the texture [`Target::new`] makes of this layout.
    pub fn bytes(&self) -> u64 {
        extent_bytes(self.format, self.extent())
    }
}

/// Bytes `texture` holds: every layer of every mip level, at its format's texel (or block)
/// size, times its samples. What wgpu sizes it at; a driver may round an allocation up.
pub(crate) fn texture_bytes(texture: &wgpu::Texture) -> u64 {
    let levels: u64 = (0..texture.mip_level_count())
        .map(|level| {
            let extent = texture.size().mip_level_size(level, texture.dimension());
            extent_bytes(texture.format(), extent)
        })
        .sum();
    levels * u64::from(texture.sample_count())
}

/// Bytes of one mip level of `extent` texels of `format`.
///
/// # Panics
/// For a format whose texels have no fixed size (`Depth24Plus`, combined depth-stencil):
/// frame targets use none of them.
fn extent_bytes(format: wgpu::TextureFormat, extent: wgpu::Extent3d) -> u64 {
    let (block_width, block_height) = format.block_dimensions();
    let block_bytes = format
        .block_copy_size(None)
        .expect("a frame target's format has a fixed texel size");
    u64::from(extent.width.div_ceil(block_width))
        * u64::from(extent.height.div_ceil(block_height))
        * u64::from(extent.depth_or_array_layers)
        * u64::from(block_bytes)
}

/// The largest magnitude an f16 value holds; past it a texture would store infinity.
pub(crate) const F16_MAX: f32 = 65504.0;

/// Writes RGBA texels into a whole `Rgba16Float` texture of `w` x `h`, each value rounded to
/// f16 (a preloaded render, the surround's map).
pub(crate) fn write_rgba_f16(
    queue: &wgpu::Queue,
    texture: &wgpu::Texture,
    render: &[[f32; 4]],
    w: u32,
    h: u32,
) {
    let halves: Vec<u16> = render
        .iter()
        .flatten()
        .map(|v| half::f16::from_f32(*v).to_bits())
        .collect();
    write_f16_bits(queue, texture, &halves, w, h);
}

/// Writes f16 bit patterns (RGBA, row by row) into a whole `Rgba16Float` texture of `w` x `h`.
pub(crate) fn write_f16_bits(
    queue: &wgpu::Queue,
    texture: &wgpu::Texture,
    halves: &[u16],
    w: u32,
    h: u32,
) {
    queue.write_texture(
        texture.as_image_copy(),
        bytemuck::cast_slice(halves),
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(w * 8),
            rows_per_image: Some(h),
        },
        wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        },
    );
}
