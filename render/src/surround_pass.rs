//! The surround compute pass (`shaders/src/surround.wgsl`): a scene's 360-degree surround
//! (`mrdome_model::surround`) sampled along every pixel's ray of a pinhole view into the view's
//! backdrop target, which the composite shows in place of the flat backdrop colour.
//!
//! The map is uploaded once per renderer as an f16 texture (values past f16's range clamped);
//! each user's targets hold a backdrop target and a bind group; each view's rays go in its
//! uniform block.

use std::num::NonZeroU64;

use mrdome_model::surround::Surround;
use mrdome_protocol::Pose;

use super::pass::Pass;
use super::plan::{Backdrop, ViewPlan};

/// Workgroup edge of `cs_main`.
const WORKGROUP_SIZE: u32 = 8;
/// The backdrop target's format.
pub(super) const BACKDROP_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;

/// `Params` of `surround.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct SurroundParams {
    base: [f32; 4],
    per_u: [f32; 4],
    per_v: [f32; 4],
    origin: [f32; 4],
    sphere: [f32; 4],
    size: [u32; 2],
    heading: [f32; 2],
    exposure: f32,
    _pad: [f32; 3],
}

/// The pipeline, the map and its sampler, made once per renderer.
#[derive(Debug)]
pub(super) struct SurroundPass {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    map: wgpu::TextureView,
    sampler: wgpu::Sampler,
    heading_degrees: f64,
    exposure: f64,
    /// The scene's surround, with the vehicle at its start.
    surround: Surround,
    /// The sphere's centre as the room sees it (the vehicle's travel taken off), and its
    /// radius (0: infinitely far).
    sphere: [f32; 4],
}

impl SurroundPass {
    /// The pass of `surround`, its map uploaded.
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, surround: &Surround) -> Self {
        let compute = wgpu::ShaderStages::COMPUTE;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("surround"),
            entries: &[
                super::wgpu_util::uniform_entry(0, size_of::<SurroundParams>()),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: compute,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: compute,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 3,
                    visibility: compute,
                    ty: wgpu::BindingType::StorageTexture {
                        access: wgpu::StorageTextureAccess::WriteOnly,
                        format: BACKDROP_FORMAT,
                        view_dimension: wgpu::TextureViewDimension::D2,
                    },
                    count: None,
                },
            ],
        });
        let pipeline = super::wgpu_util::compute_pipeline(
            device,
            "surround",
            mrdome_shaders::SURROUND,
            &layout,
            &[],
        );
        let source = surround.map();
        let (width, height) = (source.width(), source.height());
        // Values past f16's range are clamped rather than stored as infinity.
        let texels: Vec<[f32; 4]> = source
            .texels()
            .iter()
            .map(|t| [t[0], t[1], t[2], 1.0].map(|v| v.min(super::wgpu_util::F16_MAX)))
            .collect();
        let map = super::wgpu_util::Target::new(
            device,
            "surround map",
            super::wgpu_util::TextureLayout {
                format: wgpu::TextureFormat::Rgba16Float,
                width,
                height,
            },
            wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        );
        super::wgpu_util::write_rgba_f16(queue, &map.texture, &texels, width, height);
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("surround"),
            address_mode_u: wgpu::AddressMode::Repeat,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        Self {
            pipeline,
            layout,
            map: map.view,
            sampler,
            heading_degrees: surround.heading_degrees(),
            exposure: surround.exposure(),
            sphere: sphere(surround),
            surround: surround.clone(),
        }
    }

    /// Puts the vehicle at `position` (world metres from its start): every view from now on
    /// sees the surround as [`Surround::with_vehicle_at`] does.
    pub fn set_vehicle(&mut self, position: [f64; 3]) {
        self.sphere = sphere(&self.surround.with_vehicle_at(position));
    }

    /// A view's params: the rays of `pose` (a pinhole) over `size`.
    pub fn params(&self, pose: &Pose, size: (u32, u32)) -> SurroundParams {
        let [origin, base, per_u, per_v] = super::color_stats::pixel_rays(pose);
        let (sin, cos) = self.heading_degrees.to_radians().sin_cos();
        SurroundParams {
            base,
            per_u,
            per_v,
            origin,
            sphere: self.sphere,
            size: [size.0, size.1],
            heading: [sin as f32, cos as f32],
            exposure: self.exposure as f32,
            _pad: [0.0; 3],
        }
    }

    /// One user's bind group: its params at `offset` in `uniforms`, its backdrop target.
    pub fn bind_group(
        &self,
        device: &wgpu::Device,
        uniforms: &wgpu::Buffer,
        offset: u64,
        backdrop: &wgpu::TextureView,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("surround"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: uniforms,
                        offset,
                        size: NonZeroU64::new(size_of::<SurroundParams>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&self.map),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wgpu::BindingResource::TextureView(backdrop),
                },
            ],
        })
    }
}

impl Pass for SurroundPass {
    /// The view's bind group.
    type View<'v> = &'v wgpu::BindGroup;

    /// The surround over the whole view, where the plan draws it.
    fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: &wgpu::BindGroup,
    ) {
        if plan.backdrop != Backdrop::Surround {
            return;
        }
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("surround"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, view, &[]);
        let (width, height) = plan.size;
        pass.dispatch_workgroups(
            width.div_ceil(WORKGROUP_SIZE),
            height.div_ceil(WORKGROUP_SIZE),
            1,
        );
    }
}

/// `SurroundParams::sphere` of `surround`.
fn sphere(surround: &Surround) -> [f32; 4] {
    let [x, y, z] = surround.centre().map(|c| c as f32);
    [x, y, z, surround.radius().unwrap_or(0.0) as f32]
}
