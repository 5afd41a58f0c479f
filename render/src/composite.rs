//! The composite compute pass: the render blended over the camera frame in linear light, sRGB
//! encoded, packed RGBA8 out (`shaders/src/composite.wgsl`).
//!
//! It reads and writes storage buffers of one u32 per pixel, rows tightly packed, so the result
//! copies straight into a mapped buffer in the layout the JPEG encoder takes: no 256-byte row
//! padding to strip, no format conversion on the CPU. The pipeline and the sRGB decode table
//! are made once; each user's frame targets hold their own bind group.

use std::num::NonZeroU64;

use super::pass::Pass;
use super::plan::{Backdrop, Phantoms, Render, Transfer as PlannedTransfer, Video, ViewPlan};
use super::projection::PixelRect;
use mrdome_model::color as reference;

/// Workgroup edge of `cs_main`; frames of any size are covered by rounding the dispatch up.
pub(super) const WORKGROUP_SIZE: u32 = 16;

/// `Params::flags` bit: the mesh pass ran and the render texture holds this frame.
pub(super) const FLAG_RENDER: u32 = 1;
/// `Params::flags` bit: the camera buffer holds this frame's video.
pub(super) const FLAG_CAMERA: u32 = 2;
/// `Params::flags` bit: the chroma key ran, so byte 3 of each camera pixel is its matte.
pub(super) const FLAG_KEYED: u32 = 4;
/// `Params::flags` bit: the real-depth target holds this frame's imposters and the scene depth
/// this frame's meshes, so real pixels behind a virtual surface show it.
pub(super) const FLAG_PEOPLE: u32 = 8;
/// `Params::flags` bit: the shadow target holds this frame's phantom shadows.
pub(super) const FLAG_SHADOW: u32 = 16;
/// `Params::flags` bit: the backdrop target holds this frame's surround.
pub(super) const FLAG_SURROUND: u32 = 32;
/// `Params::flags` bit: the phantom-depth target holds this frame's phantoms, which give the
/// real surfaces they stand for a depth the meshes' is compared with.
pub(super) const FLAG_PHANTOM_DEPTH: u32 = 64;

/// Which colour transfer a composite applies; each is its own pipeline (the shader's
/// `TRANSFER` constant), so frames without a transfer run none of its per-pixel code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Transfer {
    None = 0,
    /// The render moves toward the video's statistics.
    Render = 1,
    /// The video's real pixels move toward the render's statistics.
    Video = 2,
    /// The render moves toward the video's, each object by its own map (`OBJECTS`).
    RenderObjects = 3,
}

/// `Params::flags` of a view as its plan has it.
pub(super) fn flags(plan: &ViewPlan) -> u32 {
    let mut flags = 0;
    if plan.render != Render::None {
        flags |= FLAG_RENDER;
    }
    if plan.video == Video::Camera {
        flags |= FLAG_CAMERA;
    }
    if plan.keyed() {
        flags |= FLAG_KEYED;
    }
    if plan.people == super::plan::People::CaptureAndDraw {
        flags |= FLAG_PEOPLE;
    }
    if plan.phantom_depth {
        flags |= FLAG_PHANTOM_DEPTH;
    }
    if plan.phantoms == Phantoms::Drawn || plan.lights_people {
        flags |= FLAG_SHADOW;
    }
    if plan.backdrop != Backdrop::Flat {
        flags |= FLAG_SURROUND;
    }
    flags
}

/// `Params` of `composite.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct CompositeParams {
    pub size: [u32; 2],
    pub flags: u32,
    /// Packed sRGB RGBA8, used for every pixel when there is no camera frame.
    pub backdrop: u32,
    /// First pixel (x, y) of the region the pass covers; the rest of the output already holds
    /// the video.
    pub region_origin: [u32; 2],
    /// Width and height of that region.
    pub region_size: [u32; 2],
    /// Pixels per row of the camera buffer (the keyed buffer's rows are padded).
    pub camera_pitch: u32,
    pub _pad: [u32; 3],
}

/// Pixels of a row each invocation composites (`PIXELS_PER_INVOCATION` in the shader): on
/// lavapipe an invocation costs about 7 ns before any work, as much as a plain pixel.
pub(super) const PIXELS_PER_INVOCATION: u32 = 4;

/// Workgroups needed to cover a `width` x `height` frame.
pub(super) fn workgroups(width: u32, height: u32) -> (u32, u32) {
    (
        width.div_ceil(WORKGROUP_SIZE * PIXELS_PER_INVOCATION),
        height.div_ceil(WORKGROUP_SIZE),
    )
}

/// What one user's composite bind group binds.
#[derive(Debug, Clone, Copy)]
pub(super) struct CompositeInputs<'a> {
    /// The params live at `params_offset` in `uniforms`.
    pub uniforms: &'a wgpu::Buffer,
    pub params_offset: u64,
    pub camera: &'a wgpu::Buffer,
    /// The mesh pass's colour target, a preloaded render, or [`CompositePass::no_render`].
    pub render: &'a wgpu::TextureView,
    pub output: &'a wgpu::Buffer,
    /// The user's colour-transfer block.
    pub transfer: &'a wgpu::Buffer,
    /// The mesh pass's depth, the imposters' and the phantoms' (each or
    /// [`CompositePass::no_depth`]).
    pub scene_depth: &'a wgpu::TextureView,
    pub real_depth: &'a wgpu::TextureView,
    pub phantom_depth: &'a wgpu::TextureView,
    /// The phantoms' shadow (or [`CompositePass::no_render`]).
    pub shadow: &'a wgpu::TextureView,
    /// The virtual lights' light on the phantoms (or [`CompositePass::no_render`]).
    pub phantom_light: &'a wgpu::TextureView,
    /// The render's objects, or a 1x1 stand-in.
    pub objects: &'a wgpu::TextureView,
    /// The view's backdrop, where the scene has a surround (or [`CompositePass::no_render`]).
    pub backdrop: &'a wgpu::TextureView,
}

/// A 1x1 texture's view, bound where a user has no such target.
fn one_texel(device: &wgpu::Device, label: &str, format: wgpu::TextureFormat) -> wgpu::TextureView {
    let usage = wgpu::TextureUsages::TEXTURE_BINDING;
    super::wgpu_util::one_texel(device, label, format, usage)
}

fn texture_entry(binding: u32, sample_type: wgpu::TextureSampleType) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Texture {
            sample_type,
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

fn depth_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    texture_entry(binding, wgpu::TextureSampleType::Depth)
}

/// An unfiltered float texture (render, phantom targets), read with `textureLoad`.
fn float_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    texture_entry(
        binding,
        wgpu::TextureSampleType::Float { filterable: false },
    )
}

#[derive(Debug)]
pub(super) struct CompositePass {
    /// One pipeline per [`Transfer`], in its order.
    pipelines: [wgpu::ComputePipeline; 4],
    layout: wgpu::BindGroupLayout,
    srgb_to_linear: wgpu::Buffer,
    /// Bound in place of the render for scenes without a mesh pass (`FLAG_RENDER` clear), so
    /// those users do not pay for a full-size colour target nobody draws into.
    no_render: wgpu::TextureView,
    /// Bound in place of depth targets a user does not have (`FLAG_PEOPLE` clear).
    no_depth: wgpu::TextureView,
    /// Bound in place of an object target a user does not have.
    no_objects: wgpu::TextureView,
}

impl CompositePass {
    /// The pipelines; `phantoms` compiles in the phantom-shadow lookup and `surround` the
    /// per-pixel backdrop (scenes without them do not pay for them).
    pub fn new(
        device: &wgpu::Device,
        render_format: wgpu::TextureFormat,
        phantoms: bool,
        surround: bool,
    ) -> Self {
        use wgpu::util::DeviceExt;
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
            label: Some("composite"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(size_of::<CompositeParams>() as u64),
                    },
                    count: None,
                },
                storage(1, true, 4),
                float_entry(2),
                storage(3, false, 4),
                wgpu::BindGroupLayoutEntry {
                    binding: 4,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: super::color_stats::buffer_type(wgpu::BufferBindingType::Uniform, 256 * 4),
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 5,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: super::color_stats::buffer_type(
                        wgpu::BufferBindingType::Uniform,
                        super::color_stats::TRANSFER_BYTES,
                    ),
                    count: None,
                },
                depth_entry(6),
                depth_entry(7),
                float_entry(8),
                float_entry(9),
                texture_entry(10, wgpu::TextureSampleType::Uint),
                float_entry(11),
                depth_entry(12),
            ],
        });
        let module = super::shader_module(device, "composite.wgsl", mrdome_shaders::COMPOSITE);
        let pipeline_layout = super::pipeline_layout(device, "composite", &[&layout]);
        let lab = super::color_stats::color_space_constants();
        let pipelines = [
            Transfer::None,
            Transfer::Render,
            Transfer::Video,
            Transfer::RenderObjects,
        ]
        .map(|t| {
            let mut constants: Vec<(&str, f64)> =
                lab.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            let (transfer, objects) = match t {
                Transfer::RenderObjects => (Transfer::Render, true),
                t => (t, false),
            };
            constants.push(("TRANSFER", f64::from(transfer as u32)));
            constants.push(("OBJECTS", if objects { 1.0 } else { 0.0 }));
            constants.push(("PHANTOMS", if phantoms { 1.0 } else { 0.0 }));
            constants.push(("SURROUND", if surround { 1.0 } else { 0.0 }));
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some("composite"),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some("cs_main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    ..Default::default()
                },
                cache: None,
            })
        });
        let table: Vec<f32> = (0..=255u8)
            .map(|code| reference::decode_srgb8(code) as f32)
            .collect();
        let srgb_to_linear = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("srgb to linear"),
            contents: bytemuck::cast_slice(&table),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let no_render = one_texel(device, "no render", render_format);
        let no_depth = one_texel(device, "no depth", super::scene_pass::DEPTH_FORMAT);
        let no_objects = one_texel(device, "no objects", super::scene_pass::OBJECT_FORMAT);
        Self {
            pipelines,
            layout,
            srgb_to_linear,
            no_render,
            no_depth,
            no_objects,
        }
    }

    /// The 1x1 depth texture bound where a user has no depth target.
    pub fn no_depth(&self) -> &wgpu::TextureView {
        &self.no_depth
    }

    /// The 1x1 object texture bound where a user has no object target.
    pub fn no_objects(&self) -> &wgpu::TextureView {
        &self.no_objects
    }

    /// The 1x1 texture bound where a user has no render.
    pub fn no_render(&self) -> &wgpu::TextureView {
        &self.no_render
    }

    /// The exact sRGB decode table, which the colour statistics read too.
    pub fn srgb_to_linear(&self) -> &wgpu::Buffer {
        &self.srgb_to_linear
    }

    /// One user's bind group.
    pub fn bind_group(
        &self,
        device: &wgpu::Device,
        inputs: &CompositeInputs<'_>,
    ) -> wgpu::BindGroup {
        let CompositeInputs {
            uniforms,
            params_offset,
            camera,
            render,
            output,
            transfer,
            scene_depth,
            real_depth,
            phantom_depth,
            shadow,
            phantom_light,
            objects,
            backdrop,
        } = *inputs;
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("composite"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: uniforms,
                        offset: params_offset,
                        size: NonZeroU64::new(size_of::<CompositeParams>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: camera.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(render),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: output.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: self.srgb_to_linear.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: transfer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: wgpu::BindingResource::TextureView(scene_depth),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: wgpu::BindingResource::TextureView(real_depth),
                },
                wgpu::BindGroupEntry {
                    binding: 8,
                    resource: wgpu::BindingResource::TextureView(shadow),
                },
                wgpu::BindGroupEntry {
                    binding: 9,
                    resource: wgpu::BindingResource::TextureView(phantom_light),
                },
                wgpu::BindGroupEntry {
                    binding: 10,
                    resource: wgpu::BindingResource::TextureView(objects),
                },
                wgpu::BindGroupEntry {
                    binding: 11,
                    resource: wgpu::BindingResource::TextureView(backdrop),
                },
                wgpu::BindGroupEntry {
                    binding: 12,
                    resource: wgpu::BindingResource::TextureView(phantom_depth),
                },
            ],
        })
    }

    fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        bind_group: &wgpu::BindGroup,
        region: PixelRect,
        transfer: Transfer,
    ) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("composite"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipelines[transfer as usize]);
        pass.set_bind_group(0, bind_group, &[]);
        let (x, y) = workgroups(region.width, region.height);
        pass.dispatch_workgroups(x, y, 1);
    }
}

impl Pass for CompositePass {
    /// The view's composite bind group (its targets and uniforms).
    type View<'v> = &'v wgpu::BindGroup;

    /// The composite over the plan's region, with the pipeline of its colour transfer.
    fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: &wgpu::BindGroup,
    ) {
        let Some(region) = plan.composite.rect(plan.size) else {
            return;
        };
        let transfer = match plan.transfer {
            PlannedTransfer::Off => Transfer::None,
            PlannedTransfer::RenderToVideo(_) if plan.matches_objects() => Transfer::RenderObjects,
            PlannedTransfer::RenderToVideo(_) => Transfer::Render,
            PlannedTransfer::VideoToRender(_) => Transfer::Video,
        };
        self.dispatch(encoder, view, region, transfer);
    }
}
