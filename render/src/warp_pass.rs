//! The fisheye warp compute pass (`shaders/src/warp.wgsl`): a fisheye camera's cube faces,
//! drawn as views of the same frame plan, resampled through the lens into the camera's own
//! render target (and, where the scene has phantoms, its shadow and light targets), which the
//! colour statistics and the composite then read as they read a pinhole frame's.
//!
//! A fisheye camera's [`WarpTargets`] hold the taps of its [`FisheyeLayout`] on the GPU and
//! array textures that its faces' targets are copied into, one layer per face, so that one
//! bind group reads any number of faces; the faces' own frame targets are held beside them
//! (`targets::FisheyeTargets`).

use std::num::NonZeroU64;

use mrdome_protocol::Pose;

use super::fisheye::FisheyeLayout;
use super::plan::{Render, ViewPlan};

/// Workgroup edge of `cs_main`.
const WORKGROUP_SIZE: u32 = 8;
/// The format of the render and phantom targets the warp reads and writes.
const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;

/// `Params` of `warp.wgsl`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct Params {
    size: [u32; 2],
    face: u32,
    drawn: u32,
}

/// The pipeline and its layout, made once per device.
#[derive(Debug)]
pub(super) struct WarpPass {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    phantoms: bool,
    surround: bool,
}

impl WarpPass {
    /// The pass; `phantoms` compiles in the resampling of the phantoms' shadow and light,
    /// `surround` that of the backdrop.
    pub fn new(device: &wgpu::Device, phantoms: bool, surround: bool) -> Self {
        let compute = wgpu::ShaderStages::COMPUTE;
        let array = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: compute,
            ty: wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Float { filterable: false },
                view_dimension: wgpu::TextureViewDimension::D2Array,
                multisampled: false,
            },
            count: None,
        };
        let storage = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: compute,
            ty: wgpu::BindingType::StorageTexture {
                access: wgpu::StorageTextureAccess::WriteOnly,
                format: FORMAT,
                view_dimension: wgpu::TextureViewDimension::D2,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("fisheye warp"),
            entries: &[
                super::wgpu_util::uniform_entry(0, size_of::<Params>()),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: compute,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: NonZeroU64::new(8),
                    },
                    count: None,
                },
                array(2),
                array(3),
                array(4),
                storage(5),
                storage(6),
                storage(7),
                array(8),
                storage(9),
            ],
        });
        let flag = |on: bool| if on { 1.0 } else { 0.0 };
        let constants = [("PHANTOMS", flag(phantoms)), ("SURROUND", flag(surround))];
        let pipeline = super::wgpu_util::compute_pipeline(
            device,
            "fisheye warp",
            mrdome_shaders::WARP,
            &layout,
            &constants,
        );
        Self {
            pipeline,
            layout,
            phantoms,
            surround,
        }
    }

    /// Records the warp of `plan` (a fisheye camera's view): each face slot drawn this frame
    /// ([`FisheyeTargets::set_drawn`]) copied into its layer, then the resampling into the camera's
    /// targets. Nothing for a plan whose render is not warped.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        targets: &WarpTargets,
        faces: &[FaceTextures<'_>],
    ) {
        let drawn = targets.drawn;
        if !matches!(plan.render, Render::Warped(_)) {
            return;
        }
        let side = targets.layout.target_side();
        let extent = wgpu::Extent3d {
            width: side,
            height: side,
            depth_or_array_layers: 1,
        };
        let copy = |encoder: &mut wgpu::CommandEncoder, from: &wgpu::Texture, to, slot| {
            encoder.copy_texture_to_texture(
                from.as_image_copy(),
                wgpu::TexelCopyTextureInfo {
                    texture: to,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: 0,
                        z: slot,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                extent,
            );
        };
        for (slot, face) in faces.iter().enumerate() {
            // Every face draws the surround, whatever meshes it sees.
            if let (true, Some(backdrop), Some(layers)) =
                (self.surround, face.backdrop, &targets.backdrops)
            {
                copy(encoder, backdrop, layers, slot as u32);
            }
            if drawn >> slot & 1 == 0 {
                continue;
            }
            let slot = slot as u32;
            copy(encoder, face.colour, &targets.colour, slot);
            if let (true, Some((shadow, light)), Some(arrays)) =
                (self.phantoms, face.phantoms, &targets.phantoms)
            {
                copy(encoder, shadow, &arrays.0, slot);
                copy(encoder, light, &arrays.1, slot);
            }
        }
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("fisheye warp"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &targets.bind_group, &[]);
        let (width, height) = plan.size;
        pass.dispatch_workgroups(
            width.div_ceil(WORKGROUP_SIZE),
            height.div_ceil(WORKGROUP_SIZE),
            1,
        );
    }
}

/// What the warp copies out of one face's targets.
#[derive(Debug, Clone, Copy)]
pub(super) struct FaceTextures<'a> {
    /// The face's render.
    pub colour: &'a wgpu::Texture,
    /// Its phantoms' shadow and light, where the scene has phantoms.
    pub phantoms: Option<(&'a wgpu::Texture, &'a wgpu::Texture)>,
    /// Its backdrop, where the scene has a surround.
    pub backdrop: Option<&'a wgpu::Texture>,
}

/// What the warp writes: a fisheye camera's own targets.
#[derive(Debug, Clone, Copy)]
pub(super) struct WarpOutputs<'a> {
    pub size: (u32, u32),
    pub render: &'a wgpu::TextureView,
    /// Its phantoms' shadow and light, where the scene has phantoms.
    pub phantoms: Option<(&'a wgpu::TextureView, &'a wgpu::TextureView)>,
    /// Its backdrop, where the scene has a surround.
    pub backdrop: Option<&'a wgpu::TextureView>,
}

/// One fisheye camera's warp, for one lens at one frame size.
#[derive(Debug)]
pub struct WarpTargets {
    pub(super) layout: FisheyeLayout,
    params: wgpu::Buffer,
    /// The lens's taps, which `warp_people` reads too.
    taps: wgpu::Buffer,
    colour: wgpu::Texture,
    /// The phantoms' shadow and light layers, where the scene has phantoms.
    phantoms: Option<(wgpu::Texture, wgpu::Texture)>,
    /// The faces' backdrop layers, where the scene has a surround.
    backdrops: Option<wgpu::Texture>,
    bind_group: wgpu::BindGroup,
    /// Bytes of GPU memory it holds.
    own_bytes: u64,
    /// The face slots this frame draws, a bit a slot.
    drawn: u32,
}

impl WarpTargets {
    /// The warp of `layout` into `outputs` (a fisheye camera's own render, shadow and light).
    pub(super) fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        pass: &WarpPass,
        layout: FisheyeLayout,
        outputs: WarpOutputs<'_>,
    ) -> Self {
        use wgpu::util::DeviceExt;
        let side = layout.target_side();
        let layers = layout.face_count().max(1) as u32;
        let array = |label, layers| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width: side,
                    height: side,
                    depth_or_array_layers: layers,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            })
        };
        let array_view = |texture: &wgpu::Texture| {
            texture.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        // Bound where the scene has no phantoms: a layer read, a target written.
        let no_layers = array("no fisheye phantoms", 1);
        let no_target = |label| {
            let usage = wgpu::TextureUsages::STORAGE_BINDING;
            super::wgpu_util::one_texel(device, label, FORMAT, usage)
        };
        let colour = array("fisheye faces", layers);
        let phantoms = (pass.phantoms && outputs.phantoms.is_some()).then(|| {
            (
                array("fisheye shadows", layers),
                array("fisheye lights", layers),
            )
        });
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fisheye warp params"),
            size: size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let (width, height) = outputs.size;
        queue.write_buffer(
            &params,
            0,
            bytemuck::bytes_of(&Params {
                size: [width, height],
                face: side,
                drawn: 0,
            }),
        );
        let taps = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("fisheye taps"),
            contents: bytemuck::cast_slice(layout.taps()),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let render = outputs.render;
        let backdrops = (pass.surround && outputs.backdrop.is_some())
            .then(|| array("fisheye backdrops", layers));
        let backdrop_in = match &backdrops {
            Some(layers) => array_view(layers),
            None => array_view(&no_layers),
        };
        let backdrop_out = match (&backdrops, outputs.backdrop) {
            (Some(_), Some(view)) => view.clone(),
            _ => no_target("no fisheye backdrop"),
        };
        let in_views = match &phantoms {
            Some((shadows, lights)) => [array_view(shadows), array_view(lights)],
            None => [array_view(&no_layers), array_view(&no_layers)],
        };
        let out_views = match (&phantoms, outputs.phantoms) {
            (Some(_), Some((shadow, light))) => [shadow.clone(), light.clone()],
            _ => [
                no_target("no fisheye shadow"),
                no_target("no fisheye light"),
            ],
        };
        let colour_view = array_view(&colour);
        let entry = |binding, resource| wgpu::BindGroupEntry { binding, resource };
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("fisheye warp"),
            layout: &pass.layout,
            entries: &[
                entry(0, params.as_entire_binding()),
                entry(1, taps.as_entire_binding()),
                entry(2, wgpu::BindingResource::TextureView(&colour_view)),
                entry(3, wgpu::BindingResource::TextureView(&in_views[0])),
                entry(4, wgpu::BindingResource::TextureView(&in_views[1])),
                entry(5, wgpu::BindingResource::TextureView(render)),
                entry(6, wgpu::BindingResource::TextureView(&out_views[0])),
                entry(7, wgpu::BindingResource::TextureView(&out_views[1])),
                entry(8, wgpu::BindingResource::TextureView(&backdrop_in)),
                entry(9, wgpu::BindingResource::TextureView(&backdrop_out)),
            ],
        });
        let texture_bytes = super::wgpu_util::texture_bytes;
        let own_bytes = taps.size()
            + params.size()
            + texture_bytes(&colour)
            + phantoms
                .as_ref()
                .map_or(0, |(s, l)| texture_bytes(s) + texture_bytes(l))
            + backdrops.as_ref().map_or(0, texture_bytes);
        Self {
            layout,
            params,
            taps,
            colour,
            phantoms,
            backdrops,
            bind_group,
            own_bytes,
            drawn: 0,
        }
    }

    /// Whether this is the warp for `pose`'s lens at `size`.
    pub fn made_for(&self, pose: &Pose, size: (u32, u32)) -> bool {
        self.layout.made_for(pose, size)
    }

    /// Sets which face slots this frame draws (a bit a slot), before the frame is submitted.
    pub(super) fn set_drawn(&mut self, queue: &wgpu::Queue, drawn: u32) {
        self.drawn = drawn;
        let offset = std::mem::offset_of!(Params, drawn) as u64;
        queue.write_buffer(&self.params, offset, bytemuck::bytes_of(&drawn));
    }

    /// The lens's taps.
    pub(super) fn taps(&self) -> &wgpu::Buffer {
        &self.taps
    }

    /// The face slots drawn this frame.
    pub(super) fn drawn(&self) -> u32 {
        self.drawn
    }

    /// Bytes of GPU memory it holds: its taps, its params and the faces' layers.
    pub fn gpu_bytes(&self) -> u64 {
        self.own_bytes
    }
}
