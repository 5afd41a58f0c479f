//! The chroma key compute pass (`shaders/src/key.wgsl`): the matte and despilled colour of a
//! camera frame, the f32 twin of [`chroma_key::matte`](mrdome_model::chroma_key::matte).
//!
//! [`KeyPass`] holds the two pipelines (matte, speck clean-up), made once per device.
//! [`KeyTargets`] is one user's per-size state: uniforms, the `keyed` output buffer (one u32
//! per pixel: despilled sRGB in bytes 0-2, the matte as unorm8 in byte 3, the camera buffer's
//! layout) and the speck mask, bound to a camera buffer the caller owns. The composite makes
//! its targets over its own camera buffer and records the key pass (its `Pass::record`) in its frame's command
//! encoder right after the camera copy, then reads `keyed` in the same submission. A new key
//! colour or setting (the user's control message) is [`KeyPass::set_keyer`]: one uniform
//! write, nothing per frame. [`StandaloneKey`] owns a camera buffer and a readback buffer too, for the CLI, the tests
//! and the benchmark: [`KeyPass::key_frame`] uploads, keys, and reads back in one call.
//!
//! One invocation keys a 32-pixel run of a row (and writes that run's word of the mask), so a
//! 640x480 frame is 9,600 invocations rather than 307,200: on lavapipe each invocation costs
//! about 7 ns before any arithmetic.

#[cfg(test)]
mod gpu_tests;
mod standalone;

use std::num::NonZeroU64;

pub use self::standalone::{KeyTimings, StandaloneKey};
use mrdome_model::color as reference;

use super::pass::Pass;
use super::plan::{Keying, ViewPlan};
use super::{ErrorScopes, Gpu, GpuError};
use mrdome_model::chroma_key::{Keyer, matte};

/// Pixels of a row per invocation and per mask word.
pub const RUN: u32 = 32;
/// Invocations per workgroup of both entry points.
const WORKGROUP: u32 = 64;
/// `Params::flags` bit: write the mask (speck clean-up follows).
const FLAG_SPECKS: u32 = 1;
/// `Params::flags` bit: also write the finished frame where nothing is drawn.
const FLAG_PLAIN: u32 = 2;

/// `Params` of `key.wgsl`.
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct KeyUniforms {
    size: [u32; 2],
    words_per_row: u32,
    flags: u32,
    keyer: KeyerUniforms,
    keyed_pitch: u32,
    backdrop: u32,
    _pad: [u32; 2],
    /// `exposure` of `key.wgsl`: the light of each brightest-channel code relative to the key's.
    exposure: [[f32; 4]; 64],
    backdrop_linear: [f32; 4],
    srgb_to_linear: [[f32; 4]; 64],
    level_grid: [u32; 2],
    level_scale: [f32; 2],
    levels: [[f32; 4]; 48],
}

/// `Keyer` of `key.wgsl`: a struct member of a uniform takes a multiple of 16 bytes.
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct KeyerUniforms {
    key_chroma: [f32; 2],
    hue: [f32; 2],
    similarity: f32,
    inv_softness: f32,
    bright: f32,
    inv_bright_ramp: f32,
    despill: f32,
    real_below: f32,
    inv_dark_range: f32,
    _pad: u32,
}
const _: () = assert!(size_of::<KeyerUniforms>() == 48);
const _: () = assert!(48 * 4 == matte::MAX_LEVEL_CELLS);

/// The exposure of [`matte::pixel_alpha_lit`] by the code of a pixel's brightest channel, in
/// f64, rounded once: for every `max(R, G, B)` an 8-bit pixel can have, its linear light
/// relative to the key's.
fn exposure(keyer: &Keyer) -> [[f32; 4]; 64] {
    let mut table = [[0.0f32; 4]; 64];
    for code in 0..256usize {
        let hi = code as f64 / 255.0;
        table[code / 4][code % 4] = matte::exposure(hi, keyer.key_level()) as f32;
    }
    table
}

/// The keyer's levels for `width` x `height` frames as `key.wgsl` takes them: the grid, cells
/// per pixel each way, and the values; one cell at 1 where it has none for this size.
fn levels(keyer: &Keyer, width: u32, height: u32) -> ([u32; 2], [f32; 2], [[f32; 4]; 48]) {
    let mut values = [[0.0f32; 4]; 48];
    let Some(levels) = keyer.levels_for(width, height) else {
        values[0][0] = 1.0;
        return ([1, 1], [1.0 / width as f32, 1.0 / height as f32], values);
    };
    for (i, v) in levels.values().iter().enumerate() {
        values[i / 4][i % 4] = *v as f32;
    }
    let grid = [levels.columns(), levels.rows()];
    let scale = [
        (f64::from(grid[0]) / f64::from(width)) as f32,
        (f64::from(grid[1]) / f64::from(height)) as f32,
    ];
    (grid, scale, values)
}

/// Bytes of a buffer of `width` x `height` pixels that the key pass binds: whole vec4s (the
/// shaders read and write four pixels per element), and one more, so that a group of four
/// starting at the last row's last pixels (`color_stats_buffer.wgsl`, widths that are not a
/// multiple of 4) stays in range.
pub fn pixel_buffer_bytes(width: u32, height: u32) -> u64 {
    (u64::from(width) * u64::from(height) * 4).next_multiple_of(16) + 16
}

/// The exact sRGB decode of every 8-bit code, four to an element.
fn srgb_to_linear() -> [[f32; 4]; 64] {
    let mut table = [[0.0f32; 4]; 64];
    for code in 0..=255u8 {
        table[usize::from(code) / 4][usize::from(code) % 4] = reference::decode_srgb8(code) as f32;
    }
    table
}

/// Pixels per row of the keyed buffer: the width rounded up to 64 pixels (256 bytes: every row
/// starts a group of four for the readers that load four pixels at a time, and stays aligned
/// for buffer-to-texture copies).
pub fn keyed_pitch(width: u32) -> u32 {
    width.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT / 4)
}

/// Bytes of each buffer of a user's [`KeyTargets`] for frames of one size: what
/// [`KeyPass::targets`] allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct KeyLayout {
    uniforms: u64,
    /// Rows of [`keyed_pitch`] pixels.
    keyed: u64,
    /// One u32 per [`RUN`] pixels of a row.
    mask: u64,
    /// The stand-in bound where the caller gives no plain-frame buffer.
    no_plain: Option<u64>,
}

impl KeyLayout {
    /// The buffers of key targets for `width` x `height` frames, given a plain-frame buffer of
    /// the caller's or not.
    pub(crate) fn of(width: u32, height: u32, plain: bool) -> Self {
        Self {
            uniforms: size_of::<KeyUniforms>() as u64,
            keyed: u64::from(keyed_pitch(width)) * u64::from(height) * 4,
            mask: u64::from(width.div_ceil(RUN)) * u64::from(height) * 4,
            no_plain: (!plain).then_some(16),
        }
    }

    /// Bytes of all of them.
    pub(crate) fn bytes(&self) -> u64 {
        self.uniforms + self.keyed + self.mask + self.no_plain.unwrap_or(0)
    }
}

impl KeyUniforms {
    /// Everything derived in f64 and rounded once, so the shader's arithmetic differs from the
    /// reference's only by f32 rounding.
    fn new(keyer: &Keyer, width: u32, height: u32) -> Self {
        let p = keyer.params();
        let specks = p.clean_specks && width >= 2 && height >= 2;
        let real_below = matte::DARK_REAL_FRACTION * p.dark;
        let (level_grid, level_scale, levels) = levels(keyer, width, height);
        Self {
            size: [width, height],
            words_per_row: width.div_ceil(RUN),
            flags: if specks { FLAG_SPECKS } else { 0 },
            keyer: KeyerUniforms {
                key_chroma: keyer.key_chroma().map(|v| v as f32),
                hue: keyer.hue().map(|v| v as f32),
                similarity: p.similarity as f32,
                inv_softness: (1.0 / p.softness) as f32,
                bright: p.bright as f32,
                inv_bright_ramp: (1.0 / matte::GUARD_RAMP) as f32,
                despill: p.despill as f32,
                real_below: real_below as f32,
                inv_dark_range: (1.0 / (p.dark - real_below)) as f32,
                _pad: 0,
            },
            keyed_pitch: keyed_pitch(width),
            backdrop: 0,
            _pad: [0; 2],
            exposure: exposure(keyer),
            backdrop_linear: [0.0; 4],
            srgb_to_linear: srgb_to_linear(),
            level_grid,
            level_scale,
            levels,
        }
    }

    /// These uniforms also writing the plain frame over `backdrop` (packed sRGB RGBA8).
    fn with_plain(mut self, backdrop: Option<u32>) -> Self {
        if let Some(b) = backdrop {
            self.flags |= FLAG_PLAIN;
            self.backdrop = b;
            let [r, g, b, _] = b.to_le_bytes().map(|c| reference::decode_srgb8(c) as f32);
            self.backdrop_linear = [r, g, b, 1.0];
        }
        self
    }
}

/// What a user's key uniforms were made from: a keyer, and the backdrop when the plain frame
/// is written.
type KeySource = (Keyer, Option<u32>);

/// The key pipelines; one per device, shared by every user.
#[derive(Debug)]
pub struct KeyPass {
    device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    matte: wgpu::ComputePipeline,
    specks: wgpu::ComputePipeline,
}

/// One user's key state for frames of one size; rebuild when the size changes.
#[derive(Debug)]
pub struct KeyTargets {
    width: u32,
    height: u32,
    uniforms: wgpu::Buffer,
    keyed: wgpu::Buffer,
    /// Bound only; kept so that [`gpu_bytes`](Self::gpu_bytes) counts it.
    mask: wgpu::Buffer,
    /// The stand-in for a plain-frame buffer the caller did not give; bound only.
    no_plain: Option<wgpu::Buffer>,
    bind_group: wgpu::BindGroup,
    /// What the uniform buffer holds (written before the next submission).
    current: KeyUniforms,
    /// What `current` was made from, so that a frame with the same key rebuilds nothing (the
    /// uniforms carry two 256-entry tables computed in f64).
    made_from: Option<KeySource>,
    /// Whether a plain-frame buffer is bound.
    plain: bool,
}

impl KeyTargets {
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The output: per pixel, despilled sRGB in bytes 0-2 and the matte (255 = real) in byte
    /// 3, rows of [`keyed_pitch`] pixels.
    pub fn keyed(&self) -> &wgpu::Buffer {
        &self.keyed
    }

    /// Bytes of GPU memory these targets hold, measured from their buffers (the camera and
    /// plain-frame buffers are the caller's).
    pub fn gpu_bytes(&self) -> u64 {
        [&self.uniforms, &self.keyed, &self.mask]
            .into_iter()
            .chain(&self.no_plain)
            .map(wgpu::Buffer::size)
            .sum()
    }

    fn words(&self) -> u32 {
        self.width.div_ceil(RUN) * self.height
    }

    /// Records a copy of a camera frame without a key colour (the CLI, benchmarks) into
    /// `keyed` unchanged, alpha included, so that the composite and the statistics find it
    /// where they read a keyed frame. `source` holds it from `offset` in tight rows. A buffer
    /// copy, not the pass: on lavapipe a shader moves storage words one lane at a time, and the
    /// copy through the pass took about 4 ms of a 1280x720 frame (BENCHMARKS.md).
    pub fn record_unkeyed_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        source: &wgpu::Buffer,
        offset: u64,
    ) {
        let row = u64::from(self.width) * 4;
        let pitch = u64::from(keyed_pitch(self.width)) * 4;
        if row == pitch {
            encoder.copy_buffer_to_buffer(
                source,
                offset,
                &self.keyed,
                0,
                row * u64::from(self.height),
            );
            return;
        }
        for y in 0..u64::from(self.height) {
            encoder.copy_buffer_to_buffer(source, offset + y * row, &self.keyed, y * pitch, row);
        }
    }
}

impl KeyPass {
    /// Builds both pipelines.
    ///
    /// # Errors
    /// [`GpuError::Wgpu`] when the shader or a pipeline fails to build.
    pub fn new(gpu: &Gpu) -> Result<Self, GpuError> {
        let device = gpu.device().clone();
        let scopes = ErrorScopes::push(&device);
        // Pixel buffers are vec4s (16 bytes an element), the mask u32s.
        let storage = |binding, read_only, min: u64| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: NonZeroU64::new(min),
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("key"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(size_of::<KeyUniforms>() as u64),
                    },
                    count: None,
                },
                storage(1, true, 16),
                storage(2, false, 16),
                storage(3, false, 4),
                storage(4, false, 16),
            ],
        });
        let module = super::shader_module(&device, "key.wgsl", mrdome_shaders::KEY);
        let pipeline_layout = super::pipeline_layout(&device, "key", &[&layout]);
        let pipeline = |entry: &'static str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let matte = pipeline("cs_matte");
        let specks = pipeline("cs_specks");
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "building the key pipelines",
            source,
        })?;
        Ok(Self {
            device,
            queue: gpu.queue().clone(),
            layout,
            matte,
            specks,
        })
    }

    /// One user's targets for `width` x `height` frames read from `camera` (packed sRGB RGBA8,
    /// at least [`pixel_buffer_bytes`] long, usable as a storage buffer), keyed by `keyer` until
    /// [`set_keyer`](Self::set_keyer) changes it; `plain`, when given (as large, storage), is
    /// where [`set_keyer_over`](Self::set_keyer_over) has the pass write the finished frame
    /// where nothing is drawn. Call once per user and size.
    ///
    /// # Errors
    /// [`GpuError::FrameSize`] for sizes the device cannot hold or dispatch,
    /// [`GpuError::Wgpu`] when allocation fails.
    pub fn targets(
        &self,
        camera: &wgpu::Buffer,
        plain: Option<&wgpu::Buffer>,
        width: u32,
        height: u32,
        keyer: &Keyer,
    ) -> Result<KeyTargets, GpuError> {
        self.check_size(width, height)?;
        let pixel_bytes = pixel_buffer_bytes(width, height);
        let layout = KeyLayout::of(width, height, plain.is_some());
        let scopes = ErrorScopes::push(&self.device);
        let buffer = |label, size, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let uniforms = buffer(
            "key uniforms",
            layout.uniforms,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let keyed = buffer(
            "keyed frame",
            layout.keyed,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        );
        let mask = buffer("key mask", layout.mask, wgpu::BufferUsages::STORAGE);
        // Bound in place of a plain buffer the caller does not give; never written then.
        let no_plain = layout
            .no_plain
            .map(|size| buffer("no plain frame", size, wgpu::BufferUsages::STORAGE));
        let plain_buffer = plain.or(no_plain.as_ref()).unwrap_or(&mask);
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("key"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniforms.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: camera,
                        offset: 0,
                        size: NonZeroU64::new(pixel_bytes),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: keyed.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: mask.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: plain_buffer.as_entire_binding(),
                },
            ],
        });
        let current = KeyUniforms::new(keyer, width, height);
        self.queue
            .write_buffer(&uniforms, 0, bytemuck::bytes_of(&current));
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating key targets",
            source,
        })?;
        Ok(KeyTargets {
            width,
            height,
            uniforms,
            keyed,
            mask,
            no_plain,
            bind_group,
            current,
            made_from: Some((*keyer, None)),
            plain: plain.is_some(),
        })
    }

    /// Points `targets` at `keyer`'s colour and settings. Writes the uniform buffer only when
    /// they changed, so it costs nothing per frame; the write lands before the next submission.
    pub fn set_keyer(&self, targets: &mut KeyTargets, keyer: &Keyer) {
        self.set_keyer_over(targets, keyer, None);
    }

    /// [`set_keyer`](Self::set_keyer), and with `backdrop` given (packed sRGB RGBA8) the pass
    /// also writes the finished frame where nothing is drawn into the `plain` buffer the
    /// targets were made with: the video on real pixels, `backdrop` on the cloth.
    pub fn set_keyer_over(&self, targets: &mut KeyTargets, keyer: &Keyer, backdrop: Option<u32>) {
        let backdrop = backdrop.filter(|_| targets.plain);
        let source = (*keyer, backdrop);
        if targets.made_from == Some(source) {
            return;
        }
        targets.made_from = Some(source);
        let uniforms = KeyUniforms::new(keyer, targets.width, targets.height).with_plain(backdrop);
        if targets.current != uniforms {
            self.queue
                .write_buffer(&targets.uniforms, 0, bytemuck::bytes_of(&uniforms));
            targets.current = uniforms;
        }
    }

    /// Records the pass into `encoder`: after it, `targets.keyed()` holds the matte and
    /// despilled colour of the frame the camera buffer holds at that point of the encoder.
    pub fn dispatch(&self, encoder: &mut wgpu::CommandEncoder, targets: &KeyTargets) {
        let groups = targets.words().div_ceil(WORKGROUP);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("key"),
            timestamp_writes: None,
        });
        pass.set_bind_group(0, &targets.bind_group, &[]);
        pass.set_pipeline(&self.matte);
        pass.dispatch_workgroups(groups, 1, 1);
        if targets.current.flags & FLAG_SPECKS != 0 {
            // WebGPU orders the two dispatches' storage accesses: the clean-up sees every word
            // of the mask.
            pass.set_pipeline(&self.specks);
            pass.dispatch_workgroups(groups, 1, 1);
        }
    }

    pub(super) fn check_size(&self, width: u32, height: u32) -> Result<(), GpuError> {
        let refuse = |reason: String| {
            Err(GpuError::FrameSize {
                width,
                height,
                reason,
            })
        };
        if width == 0 || height == 0 {
            return refuse("frames must be at least 1x1".into());
        }
        let limits = self.device.limits();
        let bytes = u64::from(width) * u64::from(height) * 4;
        if bytes > limits.max_storage_buffer_binding_size || bytes > limits.max_buffer_size {
            return refuse(format!(
                "{bytes} bytes per frame exceed the largest storage binding, {}",
                limits.max_storage_buffer_binding_size
            ));
        }
        let groups =
            (u64::from(width.div_ceil(RUN)) * u64::from(height)).div_ceil(u64::from(WORKGROUP));
        if groups > u64::from(limits.max_compute_workgroups_per_dimension) {
            return refuse(format!(
                "the key pass needs {groups} workgroups, more than {}",
                limits.max_compute_workgroups_per_dimension
            ));
        }
        Ok(())
    }
}

/// What the key reads and writes for one view.
#[derive(Debug)]
pub(crate) struct KeyView<'v> {
    pub targets: &'v mut KeyTargets,
    /// The user's key; the plan keys only with one.
    pub keyer: Option<&'v Keyer>,
    /// Packed sRGB RGBA8, written on the cloth where the plan has the key write the frame.
    pub backdrop: u32,
    /// The upload buffer, holding the camera frame from `camera_offset` in tight rows.
    pub upload: &'v wgpu::Buffer,
    pub camera_offset: u64,
}

impl Pass for KeyPass {
    type View<'v> = KeyView<'v>;

    /// The key of the view's camera frame, or the frame copied where a keyed one goes.
    fn prepare(&mut self, encoder: &mut wgpu::CommandEncoder, plan: &ViewPlan, view: KeyView<'_>) {
        match (plan.keying, view.keyer) {
            (Keying::Key { writes_plain }, Some(keyer)) => {
                self.set_keyer_over(view.targets, keyer, writes_plain.then_some(view.backdrop));
                self.dispatch(encoder, view.targets);
            }
            (Keying::Copy, _) => {
                view.targets
                    .record_unkeyed_copy(encoder, view.upload, view.camera_offset)
            }
            (Keying::None | Keying::Key { .. }, _) => {}
        }
    }

    fn record(&mut self, _: &mut wgpu::CommandEncoder, _: &ViewPlan, _: KeyView<'_>) {}
}
